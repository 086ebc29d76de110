"""One-instant step API of the peer estimators: scanning the step reproduces the kernel."""
import functools
import importlib
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.params import encoder_spec
from lae_jax.encoder.readings import EncoderReadings

# by module path: a package re-exporting the functions would shadow these submodules
pk = importlib.import_module("lae_jax.peers.kalman")
pl = importlib.import_module("lae_jax.peers.levant")
pf = importlib.import_module("lae_jax.peers.foaw")
pp = importlib.import_module("lae_jax.peers.pll")

jax.config.update("jax_enable_x64", True)

SPEC = encoder_spec()
K = 200


@functools.cache
def _readings(seed, n_periods=K, spec=SPEC):
    motion = profiles.random_profile(jax.random.PRNGKey(seed), substep_times(n_periods, spec))
    return read_encoder(motion.x, motion.v, spec, offset=0.21e-6)


def _float32(readings):
    return EncoderReadings(*(jnp.asarray(f, jnp.float32) if f.dtype != bool else jnp.asarray(f)
                             for f in readings))


def _pll_init(count0, params, spec):
    return pp.pll_init(count0)


def _pll_step(state, count, edge, params, spec):
    """The PLL's own step, in m/s^2 and m/s (it takes ``Ts`` and returns per-period units)."""
    state, (acc, vel) = pp.pll_step(state, count, params, spec.Ts)
    R, Ts = spec.resolution, spec.Ts
    return state, (acc * (R / Ts**2), vel * (R / Ts))


# name: (kernel(readings, params) -> PeerResult, init, step, params, static keywords)
CASES = {
    "kalman": (lambda r, p: pk.kalman(r, p, SPEC), pk.kalman_init, pk.kalman_step, pk.KalmanParams(30.0), {}),
    "kalman_r": (lambda r, p: pk.kalman(r, p, SPEC), pk.kalman_init, pk.kalman_step,
                 pk.KalmanParams(1e4, 1e-15), {}),
    "kalman_edges": (lambda r, p: pk.kalman_edges(r, p, SPEC), pk.kalman_edges_init, pk.kalman_edges_step,
                     pk.KalmanParams(300.0), {}),
    "kalman_edges_r": (lambda r, p: pk.kalman_edges(r, p, SPEC), pk.kalman_edges_init, pk.kalman_edges_step,
                       pk.KalmanParams(1e4, 1e-15), {}),
    "levant": (lambda r, p: pl.levant(r, p, SPEC), pl.levant_init, pl.levant_step, pl.LevantParams(1e3), {}),
    "levant_nsub3": (lambda r, p: pl.levant(r, p, SPEC, n_sub=3), pl.levant_init, pl.levant_step,
                     pl.LevantParams(30.0), {"n_sub": 3}),
    "foaw": (lambda r, p: pf.foaw(r, p, SPEC), pf.foaw_init, pf.foaw_step, pf.FOAWParams(SPEC.resolution), {}),
    "foaw_nmax5": (lambda r, p: pf.foaw(r, p, SPEC, n_max=5), partial(pf.foaw_init, n_max=5), pf.foaw_step,
                   pf.FOAWParams(SPEC.resolution / 2), {"n_max": 5}),
    "pll": (lambda r, p: pp.pll(r, p, SPEC), _pll_init, _pll_step, pp.PLLParams(40.0), {}),
}


#: one case per estimator and static choice (the noise variants only in the exact comparison)
MAIN = [name for name in CASES if not name.endswith("_r")]


def _shifted(readings):
    """Rows of the previous period, built here independently of ``previous_rows``."""
    counts = np.asarray(readings.counts)
    first = (counts[0], False, 0.0, counts[0])
    return EncoderReadings(*(jnp.asarray(np.concatenate([np.asarray([f0], np.asarray(f).dtype),
                                                         np.asarray(f)[:-1]]))
                             for f, f0 in zip(readings, first)))


def _scan_steps(init, step, readings, params, kw):
    counts = jnp.asarray(readings.counts)

    @jax.jit
    def run(counts, rows, params):
        body = lambda state, xs: step(state, xs[0], xs[1], params, SPEC, **kw)  # noqa: E731
        return jax.lax.scan(body, init(counts[0], params, SPEC), (counts, rows))[1]

    return run(counts, _shifted(readings), params)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("seed", [1, 2])
def test_scanned_step_reproduces_kernel(name, seed):
    kernel, init, step, params, kw = CASES[name]
    r = _readings(seed)
    want = kernel(r, params)
    a, v = _scan_steps(init, step, r, params, kw)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(want.a))
    np.testing.assert_array_equal(np.asarray(v), np.asarray(want.v))
    assert np.any(np.asarray(want.a) != 0) and np.all(np.isfinite(np.asarray(want.a)))


@pytest.mark.parametrize("name", MAIN)
def test_step_one_instant_at_a_time_under_jit_with_traced_params(name):
    """A Python loop over a jitted step (params traced) follows the kernel, as a loop would run it."""
    kernel, init, step, params, kw = CASES[name]
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), params)
    n_periods = 120
    r = _readings(3)
    want = jax.tree_util.tree_map(lambda x: x[:n_periods], kernel(r, params))
    traces = []

    @jax.jit
    def jstep(state, count, edge, params):
        traces.append(1)
        return step(state, count, edge, params, SPEC, **kw)

    counts = jnp.asarray(r.counts)
    state = init(counts[0], params, SPEC)
    edge = pk.empty_row(counts[0])
    a, v = [], []
    for k in range(n_periods):
        state, (ak, vk) = jstep(state, counts[k], edge, params)
        a.append(ak)
        v.append(vk)
        edge = EncoderReadings(*(f[k] for f in r))  # known once period k is over
    a, v = np.asarray(a), np.asarray(v)
    scale_a, scale_v = np.max(np.abs(want.a)), np.max(np.abs(want.v))
    np.testing.assert_allclose(a, np.asarray(want.a), rtol=1e-12, atol=1e-12 * scale_a)
    np.testing.assert_allclose(v, np.asarray(want.v), rtol=1e-12, atol=1e-12 * scale_v)
    # other parameter values reuse the trace
    other = jax.tree_util.tree_map(lambda x: 1.5 * x, params)
    jstep(init(counts[0], params, SPEC), counts[0], pk.empty_row(counts[0]), other)
    assert len(traces) == 1


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name", MAIN)
def test_float32_step(name):
    kernel, init, step, params, kw = CASES[name]
    r = _float32(_readings(4))
    state0 = init(jnp.asarray(r.counts)[0], params, SPEC)
    leaves = jax.tree_util.tree_leaves(state0)
    assert all(jnp.asarray(x).dtype in (jnp.float32, jnp.int32, jnp.int64, bool) for x in leaves)
    # lax.scan refuses a carry whose dtype changes: the step keeps float32 throughout
    a, v = _scan_steps(init, step, r, params, kw)
    assert a.dtype == v.dtype == jnp.float32
    want = kernel(r, params)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(want.a))
    np.testing.assert_array_equal(np.asarray(v), np.asarray(want.v))
    assert np.all(np.isfinite(np.asarray(a)))


def test_kalman_first_step_outputs_the_prior_and_anchors_it():
    params = pk.KalmanParams(30.0)
    for init, step in ((pk.kalman_init, pk.kalman_step), (pk.kalman_edges_init, pk.kalman_edges_step)):
        state0 = init(jnp.asarray(7.0), params, SPEC)
        assert not bool(state0.started)
        state, (a, v) = jax.jit(step, static_argnames="spec")(state0, jnp.asarray(7.0), pk.empty_row(7.0), params, SPEC)
        assert float(a) == float(v) == 0.0
        assert bool(state.started) and float(state.last) == 7.0
        np.testing.assert_array_equal(state.u, state0.u)
        np.testing.assert_array_equal(state.P, state0.P)


def test_foaw_state_holds_the_windows_of_foaw_windows():
    r = _readings(5)
    params = pf.FOAWParams(jnp.asarray(SPEC.resolution))
    want = pf.foaw_windows(r, params, SPEC, n_max=8)
    state = pf.foaw_init(r.counts[0], params, SPEC, n_max=8)
    step = jax.jit(partial(pf.foaw_step, spec=SPEC, n_max=8))
    nv, na = [], []
    for k in range(K):
        state, _ = step(state, r.counts[k], None, params)
        nv.append(int(state.n_v))
        na.append(int(state.n_a))
    np.testing.assert_array_equal(nv, np.asarray(want.n_v))
    np.testing.assert_array_equal(na, np.asarray(want.n_a))


def test_previous_rows_shift_by_one_period():
    r = _readings(6)
    prev = pk.previous_rows(r)
    for got, f, want in zip(prev, r, _shifted(r)):
        assert got.dtype == jnp.asarray(f).dtype and got.shape == jnp.asarray(f).shape
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert not bool(prev.has_edge[0])


def test_step_rejects_bad_static_arguments():
    params = pf.FOAWParams(SPEC.resolution)
    state = pf.foaw_init(0.0, params, SPEC, n_max=4)
    with pytest.raises(ValueError, match="n_max"):
        pf.foaw_step(state, 1.0, None, params, SPEC, n_max=5)
    with pytest.raises(ValueError, match="n_max"):
        pf.foaw_init(0.0, params, SPEC, n_max=0)
    lstate = pl.levant_init(0.0, pl.LevantParams(1e3), SPEC)
    with pytest.raises(ValueError, match="n_sub"):
        pl.levant_step(lstate, 1.0, None, pl.LevantParams(1e3), SPEC, n_sub=0)
