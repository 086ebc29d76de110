"""Tests of lae_jax.profiles: exact truth, the random family, jit/vmap/float32, input errors."""
import contextlib
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.integrate import quad  # noqa: E402

from lae_jax import profiles

DT = 40e-6  # the sub-step grid the library uses
T_FINE = np.linspace(0.0, 1.0, 25001)  # 1 s at 40 us
# Shorter grid for the jit/vmap/determinism checks; one shape and batch size throughout so the
# library's compiled functions are reused between tests.
T_SMALL = T_FINE[:2501]
N_SMALL = 4
EPS = np.finfo(float).eps


def _x64_off():
    """Context in which jax_enable_x64 is off (the name moved between JAX versions)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(False)
    from jax.experimental import enable_x64  # older JAX

    return enable_x64(False)


def central_diff(f, h):
    """Central difference of samples ``f`` (time on axis 0) on a uniform grid of step h."""
    return (f[2:] - f[:-2]) / (2 * h)


def central_diff_bound(third_derivative_max, h, value_max):
    """Error bound of a central difference: truncation h^2/6 * max|f'''| plus rounding."""
    return h**2 / 6 * third_derivative_max + 4 * EPS * value_max / h


def longest_run(t, mask):
    """Longest duration (s) of a contiguous run of True in ``mask``."""
    best, start = 0.0, None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if start is not None and (not m or i == len(mask) - 1):
            end = i if m else i - 1
            best = max(best, t[end] - t[start])
            start = None
    return best


@pytest.fixture(scope="module")
def family():
    """A family of 32 default profiles on the 1 s, 40 us grid."""
    return profiles.random_family(jax.random.key(7), 32, T_FINE)


# --- sine --------------------------------------------------------------------------------------


def test_sine_matches_closed_form():
    amplitude, f, x0 = 0.03, 1.7, 0.25
    w = 2 * np.pi * f
    tr = profiles.sine(T_FINE, amplitude, f, x0)
    np.testing.assert_allclose(tr.t, T_FINE)
    np.testing.assert_allclose(tr.x, x0 + amplitude / w * np.sin(w * T_FINE), rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.v, amplitude * np.cos(w * T_FINE), rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.a, -amplitude * w * np.sin(w * T_FINE), rtol=0, atol=1e-13)
    assert tr.x[0] == pytest.approx(x0, abs=1e-15)


def test_sine_defaults_are_paper_eq3():
    tr = profiles.sine(T_FINE)
    w = 2 * np.pi * 1.0
    np.testing.assert_allclose(tr.v, 0.04 * np.cos(w * T_FINE), atol=1e-15)


def test_sine_derivatives_match_finite_differences():
    amplitude, f = 0.04, 1.0
    w = 2 * np.pi * f
    tr = profiles.sine(T_FINE, amplitude, f)
    x, v, a = (np.asarray(q) for q in (tr.x, tr.v, tr.a))
    # |x'''| <= V w^2, |v'''| <= V w^3
    tol_v = central_diff_bound(amplitude * w**2, DT, np.abs(x).max())
    tol_a = central_diff_bound(amplitude * w**3, DT, np.abs(v).max())
    assert np.abs(central_diff(x, DT) - v[1:-1]).max() <= tol_v
    assert np.abs(central_diff(v, DT) - a[1:-1]).max() <= tol_a


# --- eq12 --------------------------------------------------------------------------------------


def eq12_v(t):
    return 0.08 * np.sin(2 * np.pi * t) + 0.16 * np.exp(-100 * (t - 0.5) ** 2) * np.sin(
        20 * np.pi * t + 1
    )


def eq12_a(t):
    """Hand-written derivative of eq. (12)."""
    g = np.exp(-100 * (t - 0.5) ** 2)
    return 0.16 * np.pi * np.cos(2 * np.pi * t) + 0.16 * g * (
        -200 * (t - 0.5) * np.sin(20 * np.pi * t + 1) + 20 * np.pi * np.cos(20 * np.pi * t + 1)
    )


def test_eq12_velocity_and_acceleration():
    tr = profiles.eq12(T_FINE)
    np.testing.assert_allclose(tr.v, eq12_v(T_FINE), rtol=0, atol=1e-14)
    np.testing.assert_allclose(tr.a, eq12_a(T_FINE), rtol=0, atol=1e-12)


def test_eq12_position_matches_quadrature():
    x0 = -0.01
    tr = profiles.eq12(T_FINE, x0=x0)
    assert tr.x[0] == x0
    for i in (1, 2500, 12500, 13789, 20000, 25000):
        ref = quad(eq12_v, 0.0, T_FINE[i], epsabs=1e-14, epsrel=1e-14, limit=500)[0]
        assert abs(float(tr.x[i]) - (x0 + ref)) < 1e-10


# --- from_velocity ------------------------------------------------------------------------------


def test_from_velocity_non_uniform_grid_and_exact_integral():
    rng = np.random.default_rng(0)
    t = np.concatenate([[0.0], np.sort(rng.uniform(0.0, 1.0, 3000)), [1.0]])
    t = np.unique(t)
    tr = profiles.from_velocity(lambda s: 0.05 * jnp.cos(3.0 * s), t, x0=0.2)
    np.testing.assert_allclose(tr.v, 0.05 * np.cos(3 * t), atol=1e-15)
    np.testing.assert_allclose(tr.a, -0.15 * np.sin(3 * t), atol=1e-15)
    np.testing.assert_allclose(tr.x, 0.2 + 0.05 / 3 * np.sin(3 * t), rtol=0, atol=1e-12)


def test_from_velocity_vector_valued():
    tr = profiles.from_velocity(lambda s: jnp.stack([s, s**2]), T_FINE)
    assert tr.x.shape == tr.v.shape == tr.a.shape == (T_FINE.size, 2)
    np.testing.assert_allclose(tr.x, np.stack([T_FINE**2 / 2, T_FINE**3 / 3], 1), atol=1e-13)
    np.testing.assert_allclose(tr.a, np.stack([np.ones_like(T_FINE), 2 * T_FINE], 1), atol=1e-15)


# --- random family ------------------------------------------------------------------------------


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_family_shape_and_determinism(family):
    assert family.t.shape == T_FINE.shape
    for q in (family.x, family.v, family.a):
        assert q.shape == (T_FINE.size, 32)
        assert np.isfinite(np.asarray(q)).all()
    a = profiles.random_family(jax.random.key(3), N_SMALL, T_SMALL)
    b = profiles.random_family(jax.random.key(3), N_SMALL, T_SMALL)
    c = profiles.random_family(jax.random.key(4), N_SMALL, T_SMALL)
    for qa, qb in zip(a, b):
        np.testing.assert_array_equal(qa, qb)
    assert not np.allclose(a.v, c.v)
    # Profiles inside one family differ from each other.
    assert not np.allclose(a.v[:, 0], a.v[:, 1])
    np.testing.assert_array_equal(family.x[0], 0.0)


def test_family_column_is_random_profile():
    t = T_SMALL
    key = jax.random.key(11)
    fam = profiles.random_family(key, N_SMALL, t)
    keys = jax.random.split(key, N_SMALL)
    one = profiles.random_profile(keys[2], t)
    np.testing.assert_allclose(fam.v[:, 2], one.v, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fam.x[:, 2], one.x, rtol=1e-12, atol=1e-15)


def test_family_peak_speed(family):
    peak = np.abs(np.asarray(family.v)).max(axis=0)
    assert (peak <= 0.1 * (1 + 1e-12)).all()
    assert (peak >= 0.02 * (1 - 1e-12)).all()
    assert peak.std() > 0  # the peak speed is drawn, not fixed
    small = profiles.random_family(jax.random.key(1), N_SMALL, T_SMALL, vmax=0.01)
    assert (np.abs(np.asarray(small.v)).max(axis=0) <= 0.01 * (1 + 1e-12)).all()


def test_family_derivatives_match_finite_differences(family):
    x, v, a = (np.asarray(q) for q in (family.x, family.v, family.a))
    # Third derivatives estimated from the truth itself: x''' = a', v''' = a''.
    x3 = np.abs(np.diff(a, axis=0) / DT).max(axis=0)
    v3 = np.abs(np.diff(a, 2, axis=0) / DT**2).max(axis=0)
    tol_v = 2 * central_diff_bound(x3, DT, np.abs(x).max(axis=0))
    tol_a = 2 * central_diff_bound(v3, DT, np.abs(v).max(axis=0))
    assert (np.abs(central_diff(x, DT) - v[1:-1]).max(axis=0) <= tol_v).all()
    assert (np.abs(central_diff(v, DT) - a[1:-1]).max(axis=0) <= tol_a).all()


def test_family_has_reversals_and_dwells(family):
    v = np.asarray(family.v)
    reverses = [(col > 1e-9).any() and (col < -1e-9).any() for col in v.T]
    assert sum(reverses) > v.shape[1] // 2
    dwells = [longest_run(T_FINE, np.abs(col) < 1e-6) >= 0.05 for col in v.T]
    assert 0 < sum(dwells) < v.shape[1]  # some, not all


def test_family_accepts_legacy_uint32_key():
    tr = profiles.random_profile(jax.random.PRNGKey(0), T_SMALL)
    assert np.isfinite(np.asarray(tr.v)).all()


# --- jit, vmap, float32 -------------------------------------------------------------------------


def test_jit_matches_eager():
    t = T_SMALL
    key = jax.random.key(5)
    eager = profiles.random_family(key, N_SMALL, t)
    jitted = jax.jit(profiles.random_family, static_argnums=1)(key, N_SMALL, t)
    for qe, qj in zip(eager, jitted):
        np.testing.assert_allclose(qj, qe, rtol=0, atol=1e-12 * np.abs(np.asarray(qe)).max())
    s = jax.jit(profiles.sine)(t, 0.05, 2.0, 0.1)
    np.testing.assert_allclose(s.v, profiles.sine(t, 0.05, 2.0, 0.1).v, atol=1e-15)
    e = jax.jit(profiles.eq12)(t)
    np.testing.assert_allclose(e.x, profiles.eq12(t).x, rtol=1e-12, atol=1e-15)


def test_vmap_over_keys_and_parameters():
    t = T_SMALL
    keys = jax.random.split(jax.random.key(2), N_SMALL)
    batched = jax.vmap(profiles.random_profile, in_axes=(0, None))(keys, t)
    assert batched.v.shape == (N_SMALL, t.size)
    for i in range(N_SMALL):
        np.testing.assert_allclose(
            batched.v[i], profiles.random_profile(keys[i], t).v, rtol=1e-12, atol=1e-15
        )
    amplitudes = jnp.array([0.01, 0.02, 0.04])
    v = jax.vmap(lambda amp: profiles.sine(t, amp).v)(amplitudes)
    expected = np.asarray(amplitudes)[:, None] * np.cos(2 * np.pi * t)
    np.testing.assert_allclose(v, expected, atol=1e-15)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("mode", ["x64_off", "float32_grid"])
def test_float32(mode):
    t64 = T_SMALL
    ctx = _x64_off() if mode == "x64_off" else contextlib.nullcontext()
    with ctx:
        t32 = jnp.asarray(t64, dtype=jnp.float32)
        outs = {
            "sine": profiles.sine(t32),
            "eq12": profiles.eq12(t32),
            "family": profiles.random_family(jax.random.key(0), N_SMALL, t32),
        }
        for tr in outs.values():
            for q in tr:
                assert q.dtype == jnp.float32
                assert np.isfinite(np.asarray(q)).all()
    # float32 truth agrees with float64 truth to float32 accuracy.
    ref = profiles.eq12(t64)
    np.testing.assert_allclose(outs["eq12"].v, ref.v, atol=1e-6 * np.abs(ref.v).max())
    np.testing.assert_allclose(outs["eq12"].x, ref.x, atol=1e-5 * np.abs(ref.x).max())
    # A key draws the same profile whatever the precision.
    fam = profiles.random_family(jax.random.key(0), N_SMALL, t64)
    for q32, q64 in zip(outs["family"][1:], fam[1:]):
        np.testing.assert_allclose(q32, q64, rtol=0, atol=1e-4 * np.abs(np.asarray(q64)).max())


# --- validation --------------------------------------------------------------------------------

BAD_GRIDS = {
    "2-D": np.zeros((3, 3)),
    "scalar": np.float64(0.0),
    "single": np.array([0.0]),
    "nan": np.array([0.0, np.nan, 2.0]),
    "inf": np.array([0.0, 1.0, np.inf]),
    "decreasing": np.array([0.0, 2.0, 1.0]),
    "repeated": np.array([0.0, 1.0, 1.0, 2.0]),
}


@pytest.mark.parametrize("name", sorted(BAD_GRIDS))
@pytest.mark.parametrize(
    "call",
    [
        lambda t: profiles.sine(t),
        lambda t: profiles.eq12(t),
        lambda t: profiles.from_velocity(jnp.sin, t),
        lambda t: profiles.random_profile(jax.random.key(0), t),
        lambda t: profiles.random_family(jax.random.key(0), 2, t),
    ],
    ids=["sine", "eq12", "from_velocity", "random_profile", "random_family"],
)
def test_bad_time_grid(call, name):
    with pytest.raises(ValueError, match=r"^t must"):
        call(BAD_GRIDS[name])


@pytest.mark.parametrize("value", [0.0, -0.04, math.nan, math.inf])
def test_bad_amplitude(value):
    with pytest.raises(ValueError, match="amplitude"):
        profiles.sine(T_FINE[:10], amplitude=value)


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_bad_freq(value):
    with pytest.raises(ValueError, match=rf"freq_hz.*> 0.*{value!r}"):
        profiles.sine(T_FINE[:10], freq_hz=value)


@pytest.mark.parametrize("value", [0.0, -0.1])
def test_bad_vmax(value):
    with pytest.raises(ValueError, match=rf"vmax.*> 0.*{value!r}"):
        profiles.random_profile(jax.random.key(0), T_FINE[:10], vmax=value)
    with pytest.raises(ValueError, match=rf"vmax.*> 0.*{value!r}"):
        profiles.random_family(jax.random.key(0), 2, T_FINE[:10], vmax=value)


@pytest.mark.parametrize("value", [0, -3, 2.5, True])
def test_bad_n_profiles(value):
    with pytest.raises(ValueError, match="n_profiles.*>= 1"):
        profiles.random_family(jax.random.key(0), value, T_FINE[:10])


def test_traced_inputs_are_not_validated():
    # Inside jit the values are unknown; the checks must not trip on tracers.
    out = jax.jit(lambda amp, f: profiles.sine(T_FINE[:10], amp, f).v)(0.04, 1.0)
    assert out.shape == (10,)


def test_public_names_have_docstrings():
    for name in profiles.__all__:
        assert getattr(profiles, name).__doc__, name
