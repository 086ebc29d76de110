"""The observable period range of a log and the period search over it: longer than the travel, and short."""
import json
import math

import numpy as np
import pytest

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import synthetic as hd
from lae_jax.diagnosis.resimulate import controller_output
from lae_jax.io.model_file import check_model, rig_model
from lae_jax.plant import effects as ef

DURATION = 4.0


def _triangle(speed, travel, Ts=1e-3, n=8000):
    """Constant-speed back-and-forth motion: every moving sample at ``speed``."""
    t = np.arange(n) * Ts
    phase = (speed * t / travel) % 2.0
    x = travel * np.where(phase < 1.0, phase, 2.0 - phase)
    x = np.round(x / 1e-7) * 1e-7
    return idf.prepare(t, x, np.zeros(n), Ts, cutoff_hz=40.0)


def test_observable_range_is_two_samples_per_period_up_to_two_travels():
    speed, travel, Ts = 0.05, 0.04, 1e-3
    prep = _triangle(speed, travel, Ts)
    p_min, p_max = idf.observable_periods(prep)
    assert p_min == pytest.approx(2 * speed * Ts, rel=0.01)
    assert p_max == pytest.approx(2 * travel, rel=0.01)
    report = idf.observable_report(prep)
    assert json.loads(json.dumps(report)) == report
    assert (report["shortest_observable_m"], report["longest_m"]) == (p_min, p_max) and report["reason"]
    grid = idf._grid(prep, "cogging")
    assert grid[0] == pytest.approx(p_min) and grid[-1] == pytest.approx(p_max)
    assert np.all(np.diff(grid) > 0) and grid.size <= idf.GRID_MAX_POINTS
    # steps in 1/period no coarser than a quarter of the peak width (1 / the training block's span), nor than 2 %
    span = float(np.ptp(prep.x[prep.train]))
    assert 0.8 * travel < span <= travel
    k = 1 / grid[::-1]
    assert np.all(np.diff(k) <= np.minimum(1 / (idf.GRID_PER_PEAK * span), idf.GRID_MAX_STEP * k[:-1]) * 1.001)


def _fit_cogging(seed, period, amplitude=0.3, phase=1.0):
    nominal = rig_model(check_model(hd.nominal_tables()))
    case = hd.case_with_truth(seed, "cogging", nominal._replace(cogging=ef.Periodic(amplitude, period, phase)), DURATION)
    model = check_model(case.model)
    prep = idf.prepare(case.log.t, case.log.x, case.log.u, case.log.Ts, u_law=controller_output(case.log, model),
                       u_max=model["controller"]["u_max"])
    return prep, idf.fit(prep, nominal, "cogging"), idf.fit(prep, nominal)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_cogging_period_longer_than_the_travel_is_found():
    _, x_ref, _ = hd.seed_signals(0, DURATION)
    period = 1.2 * float(np.ptp(x_ref))
    prep, fit, base = _fit_cogging(0, period, amplitude=2.2)
    assert period <= idf.observable_periods(prep)[1]
    c = fit.rig.cogging
    assert c.period == pytest.approx(period, rel=0.01) and c.amplitude == pytest.approx(2.2, rel=0.05)
    assert abs(math.remainder(float(c.phase) - 1.0, 2 * math.pi)) < 0.1
    assert fit.rmse_held < 0.05 * base.rmse_held


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_period_shorter_than_the_residual_band_at_speed_is_found_on_the_slow_samples():
    """0.6 mm passes the 40 Hz low-pass only below 24 mm/s: a third of the old grid's shortest period."""
    period = 6e-4
    prep, fit, base = _fit_cogging(1, period)
    assert idf.observable_periods(prep)[0] < period < np.median(np.abs(prep.v[prep.train])) / prep.cutoff_hz
    assert fit.rig.cogging.period == pytest.approx(period, rel=0.002)
    assert fit.rig.cogging.amplitude == pytest.approx(0.3, rel=0.1)
    # the held-out block crawls little, and at speed the period is filtered out of the residual
    assert fit.rmse_train < 0.5 * base.rmse_train and fit.rmse_held < base.rmse_held
