import numpy as np
import pytest

from helpers import ramp, random_motion, sine_motion
from lae_jax import reference
from lae_jax.encoder.edges import read_encoder
from lae_jax.encoder.mt import mt_velocity


@pytest.mark.parametrize("stale_bound", [False, True])
@pytest.mark.parametrize("seed", [10, 11, 12])
def test_mt_matches_reference(seed, stale_bound, spec):
    m = random_motion(seed, 300, spec)
    readings = read_encoder(m.x, m.v, spec, offset=0.21e-6)
    got = mt_velocity(readings, spec, stale_bound=stale_bound)
    want = reference.mt_velocity(readings, spec, stale_bound=stale_bound)
    assert np.asarray(want.published).sum() > 50
    for name in got._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(got, name), float), np.asarray(getattr(want, name), float),
            rtol=1e-12, atol=1e-15, err_msg=name,
        )


def test_constant_speed_within_one_tick_latch_error(spec):
    speed = 0.0123
    x, v = ramp(speed, 100, spec, x0=0.1e-6)
    mt = mt_velocity(read_encoder(x, v, spec), spec)
    pub = np.asarray(mt.published)
    vmt = np.asarray(mt.v)[pub]
    ticks = np.asarray(mt.window_ticks)[pub]
    # the latch moves each end by less than one tick: relative error below 1/(ticks - 1)
    assert np.all(np.abs(vmt / speed - 1) <= 1.0 / (ticks - 1))
    # T_v = Ts - dT(previous) + dT(now): within one edge spacing of Ts either way
    spacing = spec.resolution / speed / spec.clock_period
    assert np.all(np.abs(ticks - spec.ticks_per_period) <= spacing + 1)


def _glitch_windows(mt):
    pub = np.asarray(mt.published)
    pulses = np.asarray(mt.pulses)
    before = np.concatenate([[0.0], pulses[:-1]])
    return np.nonzero(pub & (pulses == -1))[0], before


def test_zero_velocity_glitch_has_no_displacement(spec):
    """Paper Fig. 7: the window straddling the reversal counts -1 pulse over zero displacement."""
    m = sine_motion(5.0, 250, spec)
    readings = read_encoder(m.x, m.v, spec)
    mt = mt_velocity(readings, spec)
    k = np.nonzero(np.asarray(mt.published) & (np.asarray(mt.pulses) < 0))[0][0]  # first negative
    assert float(mt.pulses[k]) == -1
    # opening and closing edges: the last edge before the reversal and the first one after it
    k_close = k - 1  # the closing edge lies in the period before the publication
    t_close = (k_close * spec.ticks_per_period + float(readings.edge_tick[k_close])) * spec.clock_period
    t_open = t_close - float(mt.window_ticks[k]) * spec.clock_period
    x = lambda tt: np.interp(tt, np.asarray(m.t), np.asarray(m.x))  # noqa: E731
    # both edges lie on the same count boundary: no displacement over the window
    assert abs(x(t_close) - x(t_open)) < 0.02 * spec.resolution
    t_rev = 0.05  # the 5 Hz sine reverses at t = 1/(4 f)
    assert t_open < t_rev < t_close
    assert np.sign(float(mt.v[k])) < 0 and np.sign(float(mt.v[k - 1])) > 0


def test_window_grows_to_several_periods_at_reversal(spec):
    m = sine_motion(1.0, 1000, spec)  # reversal at 0.25 s
    mt = mt_velocity(read_encoder(m.x, m.v, spec), spec)
    ticks = np.asarray(mt.window_ticks)
    assert ticks.max() >= 4 * spec.ticks_per_period
    t_peak = np.argmax(ticks) * spec.Ts
    assert abs(t_peak - 0.25) < 0.01
    # the open window keeps growing while no edge comes (paper Fig. 3)
    assert np.asarray(mt.open_ticks).max() >= 4 * spec.ticks_per_period


def test_stale_bound_makes_a_stopped_mover_read_towards_zero(spec):
    x, v = ramp(0.004, 60, spec, x0=0.05e-6)
    x = np.asarray(x).copy()
    v = np.asarray(v).copy()
    stop = 30 * spec.substeps
    x[stop:] = x[stop]  # stops dead at sample 30
    v[stop:] = 0.0
    readings = read_encoder(x, v, spec)
    held = mt_velocity(readings, spec)
    bounded = mt_velocity(readings, spec, stale_bound=True)
    assert float(held.v[-1]) == pytest.approx(float(held.v[33]))  # held value, forever
    tail = np.asarray(bounded.v)[40:]
    assert np.all(np.diff(tail) <= 0) and tail[-1] < 0.1 * float(held.v[-1])
    R = spec.resolution
    open_s = np.asarray(bounded.open_ticks)[-1] * spec.clock_period
    assert tail[-1] == pytest.approx(R / open_s)
