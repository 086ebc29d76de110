"""The filtered velocity of the controller law and the square-wave input disturbance, against per-sample NumPy."""
import math

import numpy as np
import pytest

from lae_jax.control.law import ControllerLaw
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs
from lae_jax.reference import rigsim as rr

TS, R = 4e-4, 5e-7
SPEC = rs.sim_spec(TS, R, 4, 10.0)
T = 1200
t = np.arange(T) * TS
RAMP = np.clip(t / 0.15, 0, 1) ** 2
X_REF = 0.012 * np.sin(2 * np.pi * 1.2 * t) * RAMP + 0.02
V_REF = 0.05 * np.sin(2 * np.pi * 1.5 * t) * RAMP
NOISE = 0.02 * np.random.default_rng(5).standard_normal(T)
PD, PI = rs.PDPosition(30.0, 215.0), rs.PIVelocity(60.0, 2000.0, 0.0)
SQUARE = ef.Disturbance(0.1, 0.3, 13.0, 0.4, 1.0, 0.3)
MODEL = ef.RigModel(mass=5.0, force_constant=2.0, coulomb=0.3, input_disturbance=SQUARE)


def law_per_sample(ctrl, x_m, ref, law):
    """The controller law one sample at a time, written from the ControllerLaw docstring."""
    alpha = 1 - math.exp(-2 * math.pi * law.velocity_filter_hz * TS)
    v_f, integ, out = 0.0, 0.0, []
    for k in range(len(x_m)):
        x1, x2 = x_m[max(k - 1, 0)], x_m[max(k - 2, 0)]
        v_d = (x_m[k] - x2) / (2 * TS) if law.velocity == "central" else (x_m[k] - x1) / TS
        v_f = v_f + alpha * (v_d - v_f) if law.velocity_filter_hz else v_d
        if hasattr(ctrl, "kp"):
            out.append(ctrl.kp * ctrl.kv * (ref[k] - x_m[k]) - ctrl.kv * v_f)
        else:
            out.append(ctrl.Kp * (ref[k] - v_f) + ctrl.Ki * integ)
            integ += TS * (ref[k] - v_f)
    return np.asarray(out)


@pytest.mark.parametrize("velocity, f_hz", [("backward", 150.0), ("central", 300.0), ("backward", 0.0)])
@pytest.mark.parametrize("which", ["pd", "pi"])
def test_filtered_law_matches_a_per_sample_loop(which, velocity, f_hz):
    ctrl, ref = (PD, X_REF) if which == "pd" else (PI, V_REF)
    law = ControllerLaw(velocity, "measured", f_hz)
    x_m = np.asarray(rs.simulate_closed_loop(MODEL, ctrl, SPEC, ref, NOISE).x_m)
    got = np.asarray(rs.controller_law(ctrl, x_m, ref, TS, math.inf, law))
    want = law_per_sample(ctrl, x_m, ref, law)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.max(np.abs(want)))
    if f_hz:  # the filter changes the law by more than rounding: the comparison can fail
        unfiltered = law_per_sample(ctrl, x_m, ref, law._replace(velocity_filter_hz=0.0))
        assert np.max(np.abs(unfiltered - want)) > 1e-3 * np.max(np.abs(want))


@pytest.mark.parametrize("which", ["pd", "pi"])
def test_closed_loop_with_a_filtered_velocity_and_a_square_disturbance_matches_the_reference(which):
    ctrl, ref = (PD, X_REF) if which == "pd" else (PI, V_REF)
    law = ControllerLaw("backward", "measured", 200.0)
    trace = rs.simulate_closed_loop(MODEL, ctrl, SPEC, ref, NOISE, law=law)
    want = rr.closed_loop(MODEL, ctrl, SPEC, ref, NOISE, law=law)
    for field in rr.FIELDS:
        got = np.asarray(getattr(trace, field))
        assert np.max(np.abs(got - want[field])) <= 1e-9 * max(1.0, np.max(np.abs(want[field]))), field
    # the law the diagnosis evaluates on the log is the one the loop ran
    u_law = rs.controller_law(ctrl, trace.x_m, ref, TS, SPEC.u_max, law)
    np.testing.assert_allclose(u_law, trace.u_law, rtol=0, atol=1e-10)


def test_square_disturbance_levels_duty_and_phase():
    d = ef.Disturbance(2.5, 2.5, 1.3, 0.7, 1.0, 0.3)  # a 0/5 V pulse train, high 30 % of each period
    tt = np.arange(200000) * 1e-4
    got = np.asarray(ef.disturbance(tt, d))
    cycles = (1.3 * tt + 0.7 / (2 * math.pi)) % 1.0
    np.testing.assert_array_equal(got, np.where(cycles < 0.3, 5.0, 0.0))
    assert abs(np.mean(got == 5.0) - 0.3) < 1e-3
    # square = 0 is the sine of before
    sine = d._replace(square=0.0)
    np.testing.assert_allclose(ef.disturbance(tt, sine), 2.5 + 2.5 * np.sin(2 * math.pi * 1.3 * tt + 0.7), atol=1e-12)


@pytest.mark.parametrize("law, match", [
    (ControllerLaw("central", "measured", -1.0), "velocity_filter_hz must be a finite number >= 0"),
    (ControllerLaw("central", "measured", math.nan), "velocity_filter_hz must be a finite number >= 0"),
    (ControllerLaw("central", "measured", 1250.0), "below the Nyquist frequency"),
])
def test_bad_velocity_filters_raise(law, match):
    with pytest.raises(ValueError, match=match):
        rs.controller_law(PD, X_REF, X_REF, TS, math.inf, law)


def test_a_filter_on_the_mt_velocity_is_refused():
    from lae_jax.control.law import check_law

    check_law(ControllerLaw("mt", "measured"))
    with pytest.raises(ValueError, match="needs velocity 'central' or 'backward'"):
        check_law(ControllerLaw("mt", "measured", 100.0))


@pytest.mark.parametrize("change, match", [
    ({"square": 1.5}, r"square must lie in \[0, 1\]"),
    ({"duty": 1.0}, r"duty must lie in \(0, 1\)"),
])
def test_bad_square_disturbances_raise(change, match):
    model = MODEL._replace(input_disturbance=SQUARE._replace(**change))
    with pytest.raises(ValueError, match=match):
        rs.simulate_closed_loop(model, PD, SPEC, X_REF)


def test_the_tuning_loop_refuses_a_velocity_filter(spec):
    from lae_jax.control.loop import EstimatorGains, LoopConfig, closed_loop
    from lae_jax.estimators.gains import lae_gains
    from lae_jax.params import SwitchParams
    from lae_jax.plant.rig import paper_controller, paper_rig

    est = EstimatorGains(lae_gains(50.0, 0.707, spec.Ts), SwitchParams(0.0012, 0.05))
    v = np.zeros(8)
    closed_loop(v, v, paper_rig(), paper_controller(), est, spec,  # the same call without the filter runs
                config=LoopConfig(law=ControllerLaw("backward", "measured")))
    with pytest.raises(ValueError, match="feeds back the unfiltered difference only"):
        closed_loop(v, v, paper_rig(), paper_controller(), est, spec,
                    config=LoopConfig(law=ControllerLaw("backward", "measured", 100.0)))
