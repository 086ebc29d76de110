"""Tests of lae_jax.estimators.response: the LAE's true-to-estimated acceleration response."""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lae_jax.estimators.gains import lae_gains  # noqa: E402
from lae_jax.estimators.paper import lae  # noqa: E402
from lae_jax.estimators.response import acceleration_response, frequency_grid, peak_gain, peak_gain_db  # noqa: E402
from lae_jax.params import encoder_spec  # noqa: E402

SPEC = encoder_spec()
TS = SPEC.Ts


def _simulated_ratio(gains, f_hz, n=6000):
    """Steady-state complex ratio a_e/a of the LAE run on an unquantised sampled sine."""
    k = np.arange(n)
    w = 2 * np.pi * f_hz
    x = 1e-3 * np.sin(w * k * TS)
    a_e = np.asarray(lae(jnp.asarray(x / SPEC.resolution), gains, SPEC).a)
    tail = slice(n // 2, n)  # the start-up transient has decayed
    basis = np.c_[np.cos(w * k[tail] * TS), np.sin(w * k[tail] * TS)]
    c_est = np.linalg.lstsq(basis, a_e[tail], rcond=None)[0]
    c_true = np.linalg.lstsq(basis, -w**2 * x[tail], rcond=None)[0]
    return (c_est[0] - 1j * c_est[1]) / (c_true[0] - 1j * c_true[1])


@pytest.mark.parametrize("wb_hz, zeta", [(50.0, 0.707), (88.0, 0.3), (30.0, 1.5)])
def test_response_matches_simulation(wb_hz, zeta):
    g = lae_gains(wb_hz, zeta, TS)
    for f in (2.0, wb_hz, 2.5 * wb_hz, 600.0):
        sim = _simulated_ratio(g, f)
        np.testing.assert_allclose(complex(acceleration_response(g, TS, f)), sim, rtol=1e-8, atol=1e-10)


def test_static_gain_and_peak():
    g = lae_gains(50.0, 0.707, TS)
    assert complex(acceleration_response(g, TS, 0.0)) == pytest.approx(1.0, abs=1e-12)
    f = frequency_grid(TS)
    assert float(f[0]) == pytest.approx(0.1) and float(f[-1]) == pytest.approx(0.5 / TS)
    # the simulated response at the grid's peak frequency is the peak
    light = lae_gains(88.0, 0.2, TS)
    f_peak = float(f[int(jnp.argmax(jnp.abs(acceleration_response(light, TS, f))))])
    assert abs(_simulated_ratio(light, f_peak)) == pytest.approx(float(peak_gain(light, TS)), rel=1e-8)
    # lighter damping rings more; the well damped paper design stays within 0.01 dB of its static gain
    peaks = [float(peak_gain_db(lae_gains(88.0, z, TS), TS)) for z in (0.1, 0.3, 0.5, 0.707)]
    assert all(a > b for a, b in zip(peaks, peaks[1:]))
    assert peaks[0] > 10.0 and abs(float(peak_gain_db(g, TS))) < 0.01


def test_peak_is_differentiable():
    d = jax.grad(lambda z: peak_gain(lae_gains(88.0, z, TS), TS))(0.3)
    assert np.isfinite(d) and d < 0


def test_bad_input():
    g = lae_gains(50.0, 0.707, TS)
    with pytest.raises(ValueError, match="Ts"):
        acceleration_response(g, 0.0, 1.0)
    with pytest.raises(ValueError, match="n must"):
        frequency_grid(TS, n=1)
