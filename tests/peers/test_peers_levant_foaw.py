"""Peers: Levant's second-order differentiator and first-order adaptive windowing (FOAW)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.params import encoder_spec
from lae_jax.peers import PeerResult
from lae_jax.peers import foaw as pf
from lae_jax.peers import levant as pl
from lae_jax.reference import foaw as ref_foaw
from lae_jax.reference import levant as ref_levant

jax.config.update("jax_enable_x64", True)

SPEC = encoder_spec()
R, TS = SPEC.resolution, SPEC.Ts
K = 400  # one record length for every random profile: read_encoder compiles once


def _random(seed, n_periods=K, spec=SPEC):
    m = profiles.random_profile(jax.random.PRNGKey(seed), substep_times(n_periods, spec))
    return m, read_encoder(m.x, m.v, spec)


def _sine(n_periods, spec=SPEC, freq_hz=5.0, amplitude=0.04):
    m = profiles.sine(substep_times(n_periods, spec), amplitude=amplitude, freq_hz=freq_hz)
    return m, read_encoder(m.x, m.v, spec)


def _at_samples(arr, spec=SPEC):
    return np.asarray(arr)[:-1:spec.substeps]


def _float32(rd):
    return rd._replace(counts=jnp.asarray(np.asarray(rd.counts), jnp.float32))


# -- Levant ------------------------------------------------------------------------------------

# Well-conditioned settings: on the paper's encoder at L ~ 100-300 m/s^3 the differentiator can
# stay out of its sliding set for hundreds of samples, and over such stretches the effect of a
# rounding error (or of a change of L) grows geometrically until the next sliding phase resets
# it; there two correct float64 implementations drift apart by up to 1e-3 of the peak.
@pytest.mark.parametrize("seed, L, n_sub", [(0, 3000.0, 1), (1, 1e4, 1), (2, 30.0, 1), (3, 30.0, 3)])
def test_levant_matches_reference(seed, L, n_sub):
    _, rd = _random(seed)
    got = pl.levant(rd, pl.levant_params(L), SPEC, n_sub=n_sub)
    a, v = ref_levant.levant(rd, L, SPEC, n_sub=n_sub)
    assert isinstance(got, PeerResult)
    np.testing.assert_allclose(np.asarray(got.a), a, rtol=0, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(got.v), v, rtol=0, atol=1e-9 * np.abs(v).max())


def test_levant_float32():
    m, rd = _random(0)
    a_true = _at_samples(m.a)
    for L, bound in ((3000.0, 2e-5), (300.0, None)):
        r64 = pl.levant(rd, pl.levant_params(L), SPEC)
        r32 = pl.levant(_float32(rd), pl.LevantParams(jnp.float32(L)), SPEC)
        assert r32.a.dtype == jnp.float32 and r32.v.dtype == jnp.float32
        a64, a32 = np.asarray(r64.a), np.asarray(r32.a, np.float64)
        assert np.isfinite(a32).all() and np.isfinite(np.asarray(r32.v)).all()
        if bound is not None:  # measured 1.2e-6 of the peak
            assert np.abs(a32 - a64).max() < bound * np.abs(a64).max()
            assert np.abs(np.asarray(r32.v) - np.asarray(r64.v)).max() < bound * np.abs(np.asarray(r64.v)).max()
        # where rounding errors grow (see above) the runs drift apart, the accuracy does not
        rms64 = np.sqrt(np.mean((a64 - a_true)[125:] ** 2))
        rms32 = np.sqrt(np.mean((a32 - a_true)[125:] ** 2))
        assert abs(rms32 - rms64) < 0.05 * rms64


def test_levant_jit_does_not_recompile_and_vmaps():
    _, rd = _random(4)
    traces = []

    def run(readings, L):
        traces.append(1)
        return pl.levant(readings, pl.LevantParams(L), SPEC).a

    fn = jax.jit(run)
    a1 = fn(rd, jnp.asarray(100.0))
    a2 = fn(rd, jnp.asarray(2000.0))
    assert len(traces) == 1 and fn._cache_size() == 1
    batch = jax.vmap(lambda L: pl.levant(rd, pl.LevantParams(L), SPEC).a)(jnp.asarray([100.0, 2000.0]))
    np.testing.assert_allclose(np.asarray(batch), np.stack([a1, a2]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed, L", [(0, 3000.0), (1, 30.0)])
def test_levant_gradient_matches_finite_differences(seed, L):
    m, rd = _random(seed)
    a_true = jnp.asarray(_at_samples(m.a))

    def loss(L):
        return jnp.mean((pl.levant(rd, pl.LevantParams(L), SPEC).a - a_true)[50:] ** 2)

    loss = jax.jit(loss)
    g = float(jax.grad(loss)(L))
    h = 1e-6 * L
    fd = (float(loss(L + h)) - float(loss(L - h))) / (2 * h)
    assert np.isfinite(g)
    assert abs(g - fd) < 1e-5 * abs(fd)


@pytest.mark.parametrize("L", [1.0, 10.0, 100.0, 1e3, 1e4, 1e6])
def test_levant_stays_bounded_on_the_paper_sine(L):
    """Implicit Euler at Ts = 400 us: no divergence and no numerical chattering at any L."""
    V = 0.04
    m, rd = _sine(500)
    out = pl.levant(rd, pl.levant_params(L), SPEC)
    a, v = np.asarray(out.a), np.asarray(out.v)
    assert np.isfinite(a).all() and np.isfinite(v).all()
    a_peak = np.abs(_at_samples(m.a)).max()
    # the start from z1 = 0 at v = V costs at most one backward difference V/Ts
    assert np.abs(a).max() <= V / TS + 2 * R / TS**2
    # after 50 ms: the true peak plus the second difference of two quantisation steps
    assert np.abs(a[125:]).max() <= a_peak + 2 * R / TS**2
    assert np.abs(v).max() <= 1.5 * V and np.abs(v[125:]).max() <= 1.1 * V


@pytest.mark.parametrize("L", [100.0, 1000.0])
def test_levant_converges_without_quantisation(L):
    """With 1e-12 m counts and L above the jerk bound, only the sliding lag of Ts remains."""
    fine = encoder_spec(resolution=1e-12)
    m, rd = _sine(500, fine)
    out = pl.levant(rd, pl.levant_params(L), fine)
    a_true, v_true = _at_samples(m.a, fine), _at_samples(m.v, fine)
    jerk = 0.04 * (2 * np.pi * 5.0) ** 2  # 39.5 m/s^3, peak of the 5 Hz sine
    a_peak = np.abs(a_true).max()
    # backward differences: a lags by Ts (error <= jerk*Ts, 1.3 % of the peak), v by Ts/2
    assert np.abs(np.asarray(out.a) - a_true)[125:].max() < 1.5 * jerk * TS
    assert np.abs(np.asarray(out.v) - v_true)[125:].max() < 1.5 * a_peak * TS / 2


def test_levant_rejects_bad_input():
    _, rd = _random(5)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="L must be"):
            pl.levant_params(bad)
    with pytest.raises(ValueError, match="L must be finite and > 0"):
        pl.levant(rd, pl.LevantParams(0.0), SPEC)
    for bad in (0, -2, 1.5):
        with pytest.raises(ValueError, match="n_sub must be an integer >= 1"):
            pl.levant(rd, pl.levant_params(100.0), SPEC, n_sub=bad)
    with pytest.raises(ValueError, match="L must be"):
        ref_levant.levant(rd, 0.0, SPEC)


def test_levant_cubic_root_is_exact_with_implicit_gradient():
    b = jnp.logspace(-14, 14, 301)
    rho = pl._cubic_root(b)
    np.testing.assert_allclose(np.asarray(pl._cubic(rho)), np.asarray(b), rtol=1e-13)
    slope = jax.vmap(jax.grad(pl._cubic_root))(b)
    np.testing.assert_allclose(np.asarray(slope), np.asarray(1 / jax.vmap(jax.grad(pl._cubic))(rho)), rtol=1e-12)
    assert float(jax.grad(pl._cubic_root)(0.0)) == pytest.approx(1 / pl._L1)


# -- FOAW --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed, d, n_max", [(0, R / 2, 16), (1, R, 16), (2, 0.8 * R, 3), (3, R, 1)])
def test_foaw_matches_reference(seed, d, n_max):
    _, rd = _random(seed)
    got = pf.foaw(rd, pf.foaw_params(d), SPEC, n_max=n_max)
    a, v = ref_foaw.foaw(rd, d, SPEC, n_max=n_max)
    assert isinstance(got, PeerResult)
    np.testing.assert_allclose(np.asarray(got.a), a, rtol=0, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(got.v), v, rtol=0, atol=1e-9 * np.abs(v).max())


def test_foaw_float32_same_windows():
    _, rd = _random(0)
    for d in (R / 2, R):
        r64 = pf.foaw_windows(rd, pf.foaw_params(d), SPEC)
        r32 = pf.foaw_windows(_float32(rd), pf.FOAWParams(jnp.float32(d)), SPEC)
        assert r32.a.dtype == jnp.float32 and r32.v.dtype == jnp.float32
        assert np.isfinite(np.asarray(r32.a)).all()
        # whole-count differences make the position test exact: the same windows
        np.testing.assert_array_equal(np.asarray(r32.n_v), np.asarray(r64.n_v))
        np.testing.assert_array_equal(np.asarray(r32.n_a), np.asarray(r64.n_a))
        # measured about 5e-8 of the peak for both (K = 400)
        a64, v64 = np.asarray(r64.a), np.asarray(r64.v)
        assert np.abs(np.asarray(r32.a, np.float64) - a64).max() < 1e-5 * np.abs(a64).max()
        assert np.abs(np.asarray(r32.v, np.float64) - v64).max() < 1e-6 * np.abs(v64).max()


def test_foaw_jit_does_not_recompile_and_vmaps():
    _, rd = _random(4)
    traces = []

    def run(readings, d):
        traces.append(1)
        return pf.foaw(readings, pf.FOAWParams(d), SPEC, n_max=8).a

    fn = jax.jit(run)
    a1 = fn(rd, jnp.asarray(R / 2))
    a2 = fn(rd, jnp.asarray(R))
    assert len(traces) == 1 and fn._cache_size() == 1
    batch = jax.vmap(lambda d: pf.foaw(rd, pf.FOAWParams(d), SPEC, n_max=8).a)(jnp.asarray([R / 2, R]))
    np.testing.assert_allclose(np.asarray(batch), np.stack([a1, a2]), rtol=1e-12, atol=1e-12)


def test_foaw_gradient_is_zero_where_the_windows_hold():
    """d acts only through the windows (piecewise constant): gradient 0, finite, = central FD."""
    m, rd = _random(0)
    a_true = jnp.asarray(_at_samples(m.a))

    def loss(d):
        return jnp.mean((pf.foaw(rd, pf.FOAWParams(d), SPEC).a - a_true)[50:] ** 2)

    d = 0.77 * R
    g = float(jax.grad(loss)(d))
    h = 1e-6 * d
    same = [np.array_equal(pf.foaw_windows(rd, pf.FOAWParams(x), SPEC).n_v,
                           pf.foaw_windows(rd, pf.FOAWParams(d), SPEC).n_v) for x in (d - h, d + h)]
    assert all(same)
    fd = (float(loss(d + h)) - float(loss(d - h))) / (2 * h)
    assert np.isfinite(g) and g == 0.0 and fd == 0.0


def test_foaw_long_windows_at_low_speed_short_where_velocity_changes_fast():
    n_max = 16
    t = substep_times(K, SPEC)
    # 0.4 count per period: the end points carry the only error, at most R/(n*Ts)
    slow = read_encoder(0.2e-6 + 5e-4 * t, jnp.full_like(t, 5e-4), SPEC)
    out = pf.foaw_windows(slow, pf.foaw_params(R), SPEC, n_max=n_max)
    assert (np.asarray(out.n_v)[n_max:] == n_max).all()
    assert np.abs(np.asarray(out.v)[n_max:] - 5e-4).max() <= R / (n_max * TS) * (1 + 1e-9)
    # 0.1 -> 1.7 m/s at 10 m/s^2: the chord leaves the band after one or two periods
    fast = read_encoder(0.2e-6 + 0.1 * t + 5.0 * t**2, 0.1 + 10.0 * t, SPEC)
    out = pf.foaw_windows(fast, pf.foaw_params(R), SPEC, n_max=n_max)
    assert np.asarray(out.n_v)[n_max:].max() <= 2
    # the quantiser's own bound d = R/2 is too tight for the end-fit test (the chord through two
    # samples each off by up to R/2 misses a third by up to R): short windows even at low speed
    out = pf.foaw_windows(slow, pf.foaw_params(R / 2), SPEC, n_max=n_max)
    assert np.mean(np.asarray(out.n_v)[n_max:]) < n_max / 2


def test_foaw_rejects_bad_input():
    _, rd = _random(5)
    rd = jax.tree_util.tree_map(lambda z: z[:20], rd)  # a record of 20 samples
    for bad in (0.0, -R, float("nan")):
        with pytest.raises(ValueError, match="d must be"):
            pf.foaw_params(bad)
    with pytest.raises(ValueError, match="d must be finite and > 0"):
        pf.foaw(rd, pf.FOAWParams(-R), SPEC)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_max must be an integer >= 1"):
            pf.foaw(rd, pf.foaw_params(R), SPEC, n_max=bad)
    with pytest.raises(ValueError, match=r"n_max must be at most K - 1 = 19 .* got n_max = 20"):
        pf.foaw(rd, pf.foaw_params(R), SPEC, n_max=20)
    pf.foaw(rd, pf.foaw_params(R), SPEC, n_max=19)  # the longest window the record holds
    with pytest.raises(ValueError, match="d must be"):
        ref_foaw.foaw(rd, 0.0, SPEC)
