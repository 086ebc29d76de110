"""The noise floor against Monte-Carlo references, and the verdict on residuals of known make-up."""
import math

import numpy as np
import pytest

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis.floor import UNEXPLAINED_FACTOR, noise_floor, residual_shape, verdict
from lae_jax.plant import effects as ef

TS, CUTOFF, Q = 4e-4, 40.0, 5e-7
N = 20_000
RIG = ef.RigModel(mass=5.0, force_constant=2.0, viscous=20.0, coulomb=0.2)


@pytest.fixture(scope="module")
def prep():
    t = np.arange(N) * TS
    x = 0.04 * np.sin(2 * math.pi * 0.3 * t) + 0.01 * np.sin(2 * math.pi * 1.1 * t)
    x = np.round(x / Q) * Q
    return idf.prepare(t, x, np.zeros(N), TS, cutoff_hz=CUTOFF)


def _fit(prep, residual):
    r = np.asarray(residual, float)
    return idf.Fit(RIG, (), r, None, idf._rmse(prep, r, None, "train"), idf._rmse(prep, r, None, "held"), 0)


def _quantisation(rng):
    """A white rounding error through the estimates, as the force residual sees it."""
    e = rng.uniform(-Q / 2, Q / 2, N)
    v = np.asarray(idf.derivative(idf.lowpass(e, TS, CUTOFF), TS))
    a = np.asarray(idf.derivative(v, TS))
    return np.asarray(idf.lowpass(RIG.mass * a + RIG.viscous * v, TS, CUTOFF))


def test_quantisation_part_matches_a_monte_carlo_of_the_estimate_chain(prep):
    rng = np.random.default_rng(0)
    rms = [np.sqrt(np.mean(_quantisation(rng)[2000:-2000] ** 2)) for _ in range(4)]
    floor = noise_floor(prep, _fit(prep, np.zeros(N)), Q)
    assert floor["quantisation"] == pytest.approx(np.mean(rms), rel=0.05)
    assert floor["broadband"] == 0.0  # nothing beyond the quantisation in a zero residual


def test_broadband_part_finds_a_white_force_under_a_slow_model_error(prep):
    rng = np.random.default_rng(1)
    for sigma in (0.005, 0.02, 0.08):  # N per sample: below, near and above the quantisation's part
        noise = _quantisation(rng) + np.asarray(idf.lowpass(rng.normal(0, sigma, N), TS, CUTOFF))
        slow = 0.01 * np.sin(2 * math.pi * 0.7 * prep.t)  # a model error far below the cut-off
        floor = noise_floor(prep, _fit(prep, noise + slow), Q)
        expected = math.sqrt(np.mean(noise[np.asarray(prep.held)] ** 2))
        assert floor["floor"] == pytest.approx(expected, rel=0.15), sigma


def test_a_noise_only_residual_is_explained_and_a_position_force_is_not(prep):
    rng = np.random.default_rng(2)
    noise = _quantisation(rng) + np.asarray(idf.lowpass(rng.normal(0, 0.02, N), TS, CUTOFF))
    assert verdict(prep, _fit(prep, noise), Q)["verdict"] == "explained"
    force = 0.05 * np.asarray(idf.lowpass(np.cos(2 * math.pi * prep.x / 0.03), TS, CUTOFF))
    judged = verdict(prep, _fit(prep, noise + force), Q, closest="cogging")
    assert judged["verdict"] == "unexplained" and judged["ratio"] > UNEXPLAINED_FACTOR
    assert judged["rmse_ci95"][0] > UNEXPLAINED_FACTOR * judged["floor"]["floor"]
    assert judged["closest_candidate"] == "cogging"
    assert judged["shape"]["dominant"] == "position"
    assert residual_shape(prep, _fit(prep, noise + 0.05 * np.tanh(prep.v / 0.01)))["dominant"] == "velocity"


def test_floor_refuses_a_bad_resolution(prep):
    with pytest.raises(ValueError, match="resolution"):
        noise_floor(prep, _fit(prep, np.zeros(N)), 0.0)
