import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.estimators.gains import bandwidth_from_gains, check_bandwidth, check_jury, closed_loop_poles, lae_gains
from lae_jax.params import LAEGains

TS = 400e-6


@pytest.mark.parametrize("zeta", [0.3, 0.707, 1.0, 1.0 + 1e-7, 1.5, 3.0])
@pytest.mark.parametrize("wb_hz", [5.0, 50.0, 150.0, 600.0])
def test_pole_matched_eigenvalues_are_exp_sTs(wb_hz, zeta):
    g = lae_gains(wb_hz, zeta, TS)
    wb = 2 * np.pi * wb_hz
    s = np.roots([1.0, 2 * zeta * wb, wb * wb])
    want = np.sort_complex(np.exp(s * TS))
    got = np.sort_complex(closed_loop_poles(g, TS))
    # a double pole (zeta = 1) splits by sqrt(eps) under any eigenvalue solver
    tol = 1e-6 if abs(zeta - 1) < 1e-3 else 1e-12
    np.testing.assert_allclose(got, want, atol=tol)


def test_roundtrip_bandwidth_from_gains():
    for mapping in ("pole_matched", "continuous"):
        g = lae_gains(73.0, 0.6, TS, mapping)
        wb_hz, zeta = bandwidth_from_gains(g, TS, mapping)
        assert wb_hz == pytest.approx(73.0, rel=1e-9)
        assert zeta == pytest.approx(0.6, rel=1e-9)


def test_continuous_mapping_and_its_distance_from_pole_matched():
    g_c = lae_gains(50.0, 0.707, TS, "continuous")
    wb = 2 * np.pi * 50
    assert float(g_c.KD1) == pytest.approx(wb * wb)
    assert float(g_c.KD2) == pytest.approx(2 * 0.707 * wb)
    g_p = lae_gains(50.0, 0.707, TS)
    # the two mappings differ by several percent at 50 Hz (DESIGN: about 8 % and 4 %)
    assert 0.05 < float(g_c.KD1 / g_p.KD1) - 1 < 0.12
    assert 0.02 < float(g_c.KD2 / g_p.KD2) - 1 < 0.06


@pytest.mark.parametrize("zeta", [1.0, 0.999999, 1.000001])
def test_value_and_gradient_finite_and_continuous_at_critical_damping(zeta):
    f = lambda w, z: jnp.stack(lae_gains(w, z, TS))  # noqa: E731
    val = f(50.0, zeta)
    jac = jax.jacobian(f, argnums=(0, 1))(50.0, zeta)
    assert np.all(np.isfinite(val)) and all(np.all(np.isfinite(j)) for j in jac)
    # gradient against central finite differences straddling zeta = 1
    h = 1e-4
    fd = (f(50.0, zeta + h) - f(50.0, zeta - h)) / (2 * h)
    np.testing.assert_allclose(jac[1], fd, rtol=1e-6)


def test_float32_keeps_digits():
    with jax.enable_x64(False):
        g32 = lae_gains(jnp.float32(50.0), jnp.float32(0.707), TS)
        assert g32.KD1.dtype == jnp.float32
        jac = jax.grad(lambda z: lae_gains(jnp.float32(50.0), z, TS).KD2)(jnp.float32(1.0))
        assert np.isfinite(jac)
    g64 = lae_gains(50.0, 0.707, TS)
    np.testing.assert_allclose(float(g32.KD1), float(g64.KD1), rtol=1e-5)
    np.testing.assert_allclose(float(g32.KD2), float(g64.KD2), rtol=1e-5)


def test_gradient_against_finite_differences():
    f = lambda p: jnp.stack(lae_gains(p[0], p[1], TS))  # noqa: E731
    p = jnp.array([80.0, 0.5])
    jac = jax.jacobian(f)(p)
    for i, h in enumerate((1e-4, 1e-7)):
        dp = jnp.zeros(2).at[i].set(h)
        fd = (f(p + dp) - f(p - dp)) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-6)


def test_pole_matched_gains_lie_in_jury_region():
    for wb_hz in (1.0, 50.0, 500.0):
        for zeta in (0.2, 1.0, 4.0):
            check_jury(lae_gains(wb_hz, zeta, TS), TS)


@pytest.mark.parametrize(
    "args, match",
    [
        ((0.0, 0.7, TS), "wb_hz must be finite and > 0"),
        ((-5.0, 0.7, TS), "wb_hz"),
        ((50.0, 0.0, TS), "zeta must be finite and > 0"),
        ((50.0, -1.0, TS), "zeta"),
        ((50.0, 0.7, 0.0), "Ts must be finite and > 0"),
        ((1500.0, 0.5, TS), "aliasing limit"),
        ((float("nan"), 0.7, TS), "wb_hz"),
    ],
)
def test_bad_bandwidth_raises(args, match):
    with pytest.raises(ValueError, match=match):
        lae_gains(*args)


def test_aliasing_limit_is_wb_ts_sqrt_one_minus_zeta2_below_pi():
    zeta = 0.5
    limit = np.pi / (TS * np.sqrt(1 - zeta**2)) / (2 * np.pi)
    check_bandwidth(0.999 * limit, zeta, TS)
    with pytest.raises(ValueError, match="aliasing"):
        check_bandwidth(1.001 * limit, zeta, TS)
    check_bandwidth(5 * limit, 1.2, TS)  # over-damped poles are real: no aliasing limit


def test_unknown_mapping_raises():
    with pytest.raises(ValueError, match="mapping must be one of"):
        lae_gains(50.0, 0.7, TS, "tustin")


@pytest.mark.parametrize(
    "kd1, kd2, match",
    [
        (-1.0, 100.0, "KD1 must be finite and > 0"),
        (0.0, 100.0, "KD1"),
        (1e5, 10.0, "KD2 must lie in the Jury region"),  # below KD1*Ts/2 = 20
        (1e5, 5000.0, "KD2 must lie in the Jury region"),  # above 2/Ts = 5000
        (1e5, float("nan"), "KD2"),
    ],
)
def test_jury_rejects_unstable_gains(kd1, kd2, match):
    with pytest.raises(ValueError, match=match):
        check_jury(LAEGains(kd1, kd2), TS)


def test_jury_region_matches_eigenvalues():
    rng = np.random.default_rng(0)
    for _ in range(300):
        kd1 = 10 ** rng.uniform(2, 7)
        kd2 = rng.uniform(-100, 6000)
        stable = np.max(np.abs(closed_loop_poles(LAEGains(kd1, kd2), TS))) < 1
        try:
            check_jury(LAEGains(kd1, kd2), TS)
            accepted = True
        except ValueError:
            accepted = False
        assert accepted == stable
