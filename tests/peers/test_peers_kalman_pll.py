"""Peer estimators: constant-acceleration Kalman filters and the third-order tracking loop."""
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.params import encoder_spec
from lae_jax.peers.kalman import KalmanParams, kalman, kalman_edges, kalman_params
from lae_jax.peers.pll import PLLParams, pll, pll_params
from lae_jax.encoder.readings import EncoderReadings

# by module path: a package re-exporting the functions would shadow these submodules
kalman_mod = importlib.import_module("lae_jax.peers.kalman")
pll_mod = importlib.import_module("lae_jax.peers.pll")
ref_kalman = importlib.import_module("lae_jax.reference.kalman")
ref_pll = importlib.import_module("lae_jax.reference.pll")

jax.config.update("jax_enable_x64", True)

SPEC = encoder_spec()
SKIP = 125  # the first 50 ms, left out of every metric (docs/design.md section 4)


def _motion(seed, K, spec=SPEC):
    return profiles.random_profile(jax.random.PRNGKey(seed), substep_times(K, spec))


def _readings(motion, spec=SPEC):
    return read_encoder(motion.x, motion.v, spec, offset=0.21e-6)


def _true_a(motion, spec=SPEC):
    return np.asarray(motion.a)[:: spec.substeps][:-1]


def _float32(readings):
    return EncoderReadings(*(jnp.asarray(f, jnp.float32) if f.dtype != bool else jnp.asarray(f)
                             for f in readings))


ESTIMATORS = {
    "kalman": (kalman, lambda p: kalman_params(p), lambda r, p: ref_kalman.kalman(r, p, SPEC)),
    "kalman_edges": (kalman_edges, lambda p: kalman_params(p),
                     lambda r, p: ref_kalman.kalman(r, p, SPEC, edges=True)),
    "pll": (pll, lambda p: pll_params(p, SPEC.Ts), lambda r, p: ref_pll.pll(r, p, SPEC)),
}


@pytest.mark.parametrize("name, value, seed", [
    ("kalman", 10.0, 1), ("kalman", 1e4, 2), ("kalman_edges", 10.0, 3), ("kalman_edges", 1e3, 4),
    ("pll", 20.0, 5), ("pll", 150.0, 6),
])
def test_kernel_matches_numpy_reference(name, value, seed):
    fn, make, ref = ESTIMATORS[name]
    r = _readings(_motion(seed, 600))
    got = fn(r, make(value), SPEC)
    a, v = ref(r, value)
    np.testing.assert_allclose(np.asarray(got.a), a, rtol=0, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(got.v), v, rtol=0, atol=1e-9 * np.abs(v).max())


def test_kalman_r_extra_matches_reference():
    r = _readings(_motion(7, 500))
    for edges, fn in ((False, kalman), (True, kalman_edges)):
        got = fn(r, kalman_params(100.0, 1e-14), SPEC)
        a, _ = ref_kalman.kalman(r, 100.0, SPEC, r_extra=1e-14, edges=edges)
        np.testing.assert_allclose(np.asarray(got.a), a, rtol=0, atol=1e-9 * np.abs(a).max())


def test_reference_constants_agree_with_kernel():
    assert (ref_kalman._V0_STD, ref_kalman._A0_STD, ref_kalman._EDGE_FLOOR) == (
        kalman_mod.V0_STD, kalman_mod.A0_STD, kalman_mod.EDGE_FLOOR)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name, value", [("kalman", 10.0), ("kalman_edges", 10.0), ("pll", 20.0)])
def test_float32_runs_and_stays_close_to_float64(name, value, strict_promotion):
    fn, make, _ = ESTIMATORS[name]
    r = _readings(_motion(11, 2500))
    a64 = np.asarray(fn(r, make(value), SPEC).a)
    out = fn(_float32(r), make(value), SPEC)
    assert out.a.dtype == jnp.float32 and out.v.dtype == jnp.float32
    a32 = np.asarray(out.a)
    assert np.all(np.isfinite(a32)) and np.all(np.isfinite(np.asarray(out.v)))
    err = np.abs(a32 - a64) / np.abs(a64).max()
    # measured over 12 seeds: Kalman <= 9e-4 in the first few samples (the diffuse prior's
    # covariance cancels in float32), <= 2.2e-5 after 50 ms; the PLL <= 6e-6 throughout
    if name == "pll":
        assert err.max() < 2e-5
    else:
        assert err.max() < 3e-3
        assert err[SKIP:].max() < 1e-4


@pytest.mark.parametrize("name, jitted, first, second", [
    ("kalman", kalman_mod._kalman, 10.0, 30.0),
    ("kalman_edges", kalman_mod._kalman_edges, 10.0, 30.0),
    ("pll", pll_mod._pll, 20.0, 35.0),
])
def test_new_params_do_not_recompile(name, jitted, first, second):
    fn, make, _ = ESTIMATORS[name]
    r = _readings(_motion(12, 333))  # a length no other test uses: the first call traces
    before = jitted._cache_size()
    a1 = fn(r, make(first), SPEC).a
    traced = jitted._cache_size()
    a2 = fn(r, make(second), SPEC).a
    assert traced == before + 1 and jitted._cache_size() == traced
    assert not np.allclose(np.asarray(a1), np.asarray(a2))


def test_vmap_over_parameters():
    r = _readings(_motion(13, 300))
    qs = jnp.array([3.0, 300.0])
    batch = jax.vmap(lambda q: kalman(r, KalmanParams(q), SPEC).a)(qs)
    for i, q in enumerate([3.0, 300.0]):
        np.testing.assert_allclose(np.asarray(batch[i]), np.asarray(kalman(r, kalman_params(q), SPEC).a),
                                   rtol=1e-12, atol=1e-12)
    bws = jnp.array([10.0, 40.0])
    batch = jax.vmap(lambda b: pll(r, PLLParams(b), SPEC).a)(bws)
    np.testing.assert_allclose(np.asarray(batch[1]), np.asarray(pll(r, pll_params(40.0, SPEC.Ts), SPEC).a),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name, value, wrap", [
    ("kalman", 30.0, KalmanParams), ("kalman_edges", 30.0, KalmanParams), ("pll", 25.0, PLLParams),
])
def test_gradient_matches_central_differences(name, value, wrap):
    fn = ESTIMATORS[name][0]
    m = _motion(14, 500)
    r, a_true = _readings(m), jnp.asarray(_true_a(m))

    def loss(p):
        a = fn(r, wrap(p), SPEC).a
        return jnp.mean((a[SKIP:] - a_true[SKIP:]) ** 2)

    g = float(jax.jit(jax.grad(loss))(value))
    h = 1e-5 * value
    fd = (float(loss(value + h)) - float(loss(value - h))) / (2 * h)
    assert g != 0.0
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def _constant_acceleration(acc, K, spec):
    """Counts of x = acc*t^2/2 at the sampling instants (only counts are read by these peers)."""
    t = np.arange(K) * spec.Ts
    counts = jnp.asarray(np.floor(0.5 * acc * t**2 / spec.resolution))
    return EncoderReadings(counts, jnp.zeros(K, bool), jnp.zeros(K), counts)


def test_type3_tracks_constant_acceleration():
    fine = encoder_spec(resolution=1e-12)
    acc, K = 0.37, 2500
    r = _constant_acceleration(acc, K, fine)
    t = np.arange(K) * fine.Ts
    k_est = kalman(r, kalman_params(1e2), fine)
    p_est = pll(r, pll_params(20.0, fine.Ts), fine)
    # forward Euler makes the PLL's v the mean velocity over the next period: a half-period lead
    for est, lead in ((k_est, 0.0), (p_est, fine.Ts / 2)):
        np.testing.assert_allclose(np.asarray(est.a)[-200:], acc, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(est.v)[-200:], acc * (t[-200:] + lead), rtol=1e-6)


def test_edge_times_beat_counts_at_low_speed():
    """Slow sine (0.2 Hz, 0.01 m/s): few edges per period, where the latched times carry most."""
    K = 5000  # 2 s, through the reversal at 1.25 s
    m = profiles.sine(substep_times(K, SPEC), amplitude=0.01, freq_hz=0.2)
    r, a_true = _readings(m), _true_a(m)
    for q in (0.1, 10.0):
        p = kalman_params(q)
        plain = np.sqrt(np.mean((np.asarray(kalman(r, p, SPEC).a) - a_true)[SKIP:] ** 2))
        edges = np.sqrt(np.mean((np.asarray(kalman_edges(r, p, SPEC).a) - a_true)[SKIP:] ** 2))
        assert edges < 0.6 * plain, (q, plain, edges)


@pytest.mark.parametrize("call, match", [
    (lambda: kalman_params(0.0), r"q must be finite and > 0 m\^2/s\^5, got 0\.0"),
    (lambda: kalman_params(-1.0), r"q must be .*> 0.*got -1\.0"),
    (lambda: kalman_params(1.0, -1e-15), r"r_extra must be finite and >= 0 m\^2, got -1e-15"),
    (lambda: kalman(_constant_acceleration(1.0, 10, SPEC), KalmanParams(-2.0), SPEC), r"q must .*-2\.0"),
    (lambda: kalman_edges(_constant_acceleration(1.0, 10, SPEC), KalmanParams(1.0, -1.0), SPEC),
     r"r_extra must"),
    (lambda: pll_params(0.0, SPEC.Ts), r"bw_hz must be finite and > 0 Hz, got 0\.0"),
    (lambda: pll_params(-5.0, SPEC.Ts), r"bw_hz must .*-5\.0"),
    (lambda: pll_params(1000.0, SPEC.Ts),
     (r"unstable observer gains k1 = .* k2 = .* k3 = .*spectral radius .* must be < 1; "
      r"bw_hz must lie in \(0, 795\.77\d*\) Hz")),
    (lambda: pll(_constant_acceleration(1.0, 10, SPEC), PLLParams(900.0), SPEC), r"unstable observer gains"),
])
def test_invalid_parameters_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_stability_limit_is_the_forward_euler_bound():
    limit = 1.0 / (np.pi * SPEC.Ts)  # triple pole at z = 1 - w*Ts
    pll_params(0.99 * limit, SPEC.Ts)
    with pytest.raises(ValueError, match="unstable"):
        pll_params(1.01 * limit, SPEC.Ts)
    rho = np.max(np.abs(np.linalg.eigvals(pll_mod.closed_loop_matrix(50.0, SPEC.Ts))))
    np.testing.assert_allclose(rho, 1.0 - 2 * np.pi * 50.0 * SPEC.Ts, rtol=1e-4)


def test_traced_parameters_are_not_validated():
    r = _constant_acceleration(1.0, 20, SPEC)
    assert np.all(np.isfinite(np.asarray(jax.jit(lambda q: kalman(r, KalmanParams(q), SPEC).a)(-1.0))))
    assert np.all(np.isfinite(np.asarray(jax.jit(lambda b: pll(r, PLLParams(b), SPEC).a)(5.0))))
