"""The rig simulation kernel against its NumPy reference, and a few physical facts it must obey."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs
from lae_jax.reference import rigsim as rr

TS, R = 4e-4, 5e-7
SPEC = rs.sim_spec(TS, R, 4, 10.0)
T = 1500
t = np.arange(T) * TS
RAMP = np.clip(t / 0.15, 0, 1) ** 2
X_REF = 0.012 * np.sin(2 * np.pi * 1.2 * t) * RAMP + 0.02  # reversals and slow motion near them
V_REF = 0.05 * np.sin(2 * np.pi * 1.5 * t) * RAMP
NOISE = 0.02 * np.random.default_rng(3).standard_normal(T)
PD, PI = rs.PDPosition(30.0, 215.0), rs.PIVelocity(60.0, 2000.0, 0.3)

BASE = ef.RigModel(mass=5.0, force_constant=2.0)
ALONE = {
    "none": {},
    "coulomb": {"coulomb": 0.3},
    "viscous": {"viscous": 20.5},
    "stribeck": {"stribeck": ef.Stribeck(0.6, 4e-3)},
    "offset": {"offset": -0.25},
    "cogging": {"cogging": ef.Periodic(0.3, 6e-3, 0.7)},
    "encoder_cyclic": {"encoder_cyclic": ef.Periodic(3e-5, 8e-3, 2.1)},
    "input_delay": {"input_delay": 2.37 * TS},
    "input_disturbance": {"input_disturbance": ef.Disturbance(0.05, 0.1, 13.0, 0.4)},
    "mass": {"mass": 6.5},
    # half_range below the travel of X_REF: the series is held at its ends beyond it
    "position_force": {"position_force": ef.position_force_params((0.3, -0.2, 0.15, 0.1), 0.021, 0.009)},
}
ALL = BASE._replace(**{k: v for change in ALONE.values() for k, v in change.items()})
CASES = {**{name: BASE._replace(**change) for name, change in ALONE.items()}, "all": ALL}


def assert_matches(trace, ref, exact_grid=True):
    for field in rr.FIELDS:
        got, want = np.asarray(getattr(trace, field)), ref[field]
        if field == "x_m" and exact_grid:
            np.testing.assert_array_equal(got, want)
        else:
            scale = max(1.0, float(np.max(np.abs(want))))
            assert np.max(np.abs(got - want)) <= 1e-9 * scale, field


@pytest.mark.parametrize("name", list(CASES))
def test_closed_loop_pd_matches_reference(name):
    model = CASES[name]
    trace = rs.simulate_closed_loop(model, PD, SPEC, X_REF, NOISE)
    assert_matches(trace, rr.closed_loop(model, PD, SPEC, X_REF, NOISE))
    assert trace.x[0] == X_REF[0] and trace.v[0] == 0


@pytest.mark.parametrize("name", ["none", "coulomb", "input_delay", "input_disturbance", "all"])
def test_closed_loop_pi_matches_reference(name):
    model = CASES[name]
    trace = rs.simulate_closed_loop(model, PI, SPEC, V_REF, NOISE, x0=0.01, t0=0.3)
    assert_matches(trace, rr.closed_loop(model, PI, SPEC, V_REF, NOISE, x0=0.01, t0=0.3))


@pytest.mark.parametrize("name", ["none", "stribeck", "cogging", "encoder_cyclic", "position_force", "input_delay", "all"])
def test_open_loop_matches_reference(name):
    model = CASES[name]
    u = np.asarray(rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE).u)
    trace = rs.simulate_open_loop(model, SPEC, u, 0.02, 0.01, t0=1.0, noise=NOISE)
    assert_matches(trace, rr.open_loop(model, SPEC, u, 0.02, 0.01, t0=1.0, noise=NOISE))
    np.testing.assert_array_equal(trace.u_law, u)


def test_controller_law_reproduces_the_logged_law():
    for ctrl, ref in ((PD, X_REF), (PI, V_REF)):
        trace = rs.simulate_closed_loop(ALL, ctrl, SPEC, ref, NOISE)
        law = rs.controller_law(ctrl, trace.x_m, ref, TS, SPEC.u_max)
        np.testing.assert_allclose(law, trace.u_law, rtol=0, atol=1e-10)
        # the logged u is the law plus the input disturbance (never saturated here)
        np.testing.assert_allclose(trace.u - trace.u_law, ef.disturbance(trace.t, ALL.input_disturbance), atol=1e-12)


@pytest.mark.parametrize("window", [1, 333, T])
def test_open_loop_windows_match_reference_and_restart_at_window_starts(window):
    trace = rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE)
    x_sim = rs.open_loop_windows(ALL, SPEC, trace.u, trace.x_m, trace.v, window)
    assert x_sim.shape == (T,)
    want = rr.open_loop_windows(ALL, SPEC, np.asarray(trace.u), np.asarray(trace.x_m), np.asarray(trace.v), window)
    np.testing.assert_allclose(x_sim, want, rtol=0, atol=1e-12)
    starts = np.arange(0, T, window)
    np.testing.assert_allclose(x_sim[starts], trace.x_m[starts], rtol=0, atol=1e-15)
    assert np.all(np.isfinite(x_sim))  # the last, partial window is simulated too


def test_windows_started_on_the_true_state_reproduce_the_whole_run():
    """With the true state at each start, the windows (delay history included) are one run."""
    model = ALL._replace(input_delay=5.5 * TS)
    u = np.asarray(rs.simulate_closed_loop(model, PD, SPEC, X_REF, NOISE).u)
    run = rs.simulate_open_loop(model, SPEC, u, 0.02, 0.0)
    measured = run.x + ef.periodic(run.x, model.encoder_cyclic)
    x_sim = rs.open_loop_windows(model, SPEC, u, measured, run.v, 200)
    np.testing.assert_allclose(x_sim, measured, rtol=0, atol=1e-12)
    quantized = rs.open_loop_windows(model, SPEC, u, measured, run.v, 200, quantize=True)
    np.testing.assert_array_equal(quantized, run.x_m)


def test_window_gradients_match_finite_differences():
    """d/d(mass, delay, cogging amplitude) of the windowed prediction, where it is smooth (no friction)."""
    import jax

    model = ALL._replace(coulomb=0.0, stribeck=ef.Stribeck(0.0, 4e-3), input_delay=2.37 * TS)
    trace = rs.simulate_closed_loop(model, PD, SPEC, X_REF, NOISE)
    u, x_m, v = trace.u, trace.x_m, trace.v
    weights = np.random.default_rng(0).standard_normal(T)

    def f(mass, delay, amplitude):
        m = model._replace(mass=mass, input_delay=delay, cogging=model.cogging._replace(amplitude=amplitude))
        return jnp.sum(weights * rs.open_loop_windows(m, SPEC, u, x_m, v, 300))

    point = (6.5, 2.37 * TS, 0.3)
    grads = jax.grad(f, argnums=(0, 1, 2))(*point)
    for i, g in enumerate(grads):
        eps = 1e-6 * point[i]
        hi, lo = list(point), list(point)
        hi[i] += eps
        lo[i] -= eps
        fd = (f(*hi) - f(*lo)) / (2 * eps)
        assert float(g) == pytest.approx(float(fd), rel=1e-5), i


def test_new_model_values_do_not_recompile():
    rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE)
    n = rs._closed_core._cache_size()
    other = ALL._replace(mass=7.0, input_delay=1.1 * TS, cogging=ef.Periodic(0.1, 3e-3, 0.0))
    rs.simulate_closed_loop(other, rs.PDPosition(25, 200), SPEC, X_REF, NOISE)
    rs.simulate_closed_loop(BASE, PD, SPEC, X_REF)
    assert rs._closed_core._cache_size() == n
    rs.open_loop_windows(ALL, SPEC, NOISE, X_REF, NOISE, 100)
    m = rs._windows_core._cache_size()
    rs.open_loop_windows(other, SPEC, NOISE, X_REF, NOISE, 100)
    assert rs._windows_core._cache_size() == m


def test_float32_in_float32_out():
    x32, n32 = X_REF.astype(np.float32), NOISE.astype(np.float32)
    trace = rs.simulate_closed_loop(ALL, PD, SPEC, x32, n32)
    assert all(f.dtype == jnp.float32 for f in trace)
    assert np.all(np.isfinite(np.asarray(trace.x)))
    open_ = rs.simulate_open_loop(ALL, SPEC, trace.u, 0.02, 0.0)
    assert all(f.dtype == jnp.float32 for f in open_)
    assert rs.open_loop_windows(ALL, SPEC, trace.u, trace.x_m, trace.v, 100).dtype == jnp.float32
    assert rs.controller_law(PI, trace.x_m, V_REF.astype(np.float32), TS).dtype == jnp.float32
    trace64 = rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE)
    assert np.max(np.abs(np.asarray(trace.x, float) - trace64.x)) < 1e-4  # same motion, float32 rounding


def test_pd_sticks_with_friction_balancing_the_offset():
    """At rest, friction holds Kf u - offset within +-Fc, u = kp kv (x_ref - x_m): a stuck PD error."""
    model = ef.RigModel(5.0, 2.0, viscous=20.5, coulomb=0.05, offset=0.5)
    x_ref = np.full(T, 0.01)
    trace = rs.simulate_closed_loop(model, PD, SPEC, x_ref)
    tail = slice(-500, None)
    assert np.all(trace.v[tail] == 0) and np.ptp(trace.x_m[tail]) == 0
    force = 2.0 * PD.kp * PD.kv * (x_ref[-1] - trace.x_m[-1])
    assert 0.5 - 0.05 <= force <= 0.5 + 0.05
    assert trace.x_m[-1] < 0.01  # the offset pushes towards -x


def test_open_loop_constant_input_reaches_the_terminal_velocity():
    model = ef.RigModel(0.5, 2.0, viscous=20.5, coulomb=0.18, offset=0.1)
    trace = rs.simulate_open_loop(model, SPEC, np.full(T, 1.5), 0.0, 0.0)  # 25 time constants m/Fv
    assert trace.v[-1] == pytest.approx((2.0 * 1.5 - 0.18 - 0.1) / 20.5, rel=1e-9)


def test_sign_conventions_of_cogging_offset_and_encoder():
    period = 4e-3
    x0 = period / 4  # sin(2 pi x0 / period) = 1: cogging pushes +A
    cog = ef.RigModel(5.0, 2.0, cogging=ef.Periodic(0.5, period, 0.0))
    tr = rs.simulate_open_loop(cog, SPEC, np.zeros(T), x0, 0.0)
    assert tr.a[0] == pytest.approx(0.5 / 5.0, rel=1e-3)
    tr = rs.simulate_open_loop(ef.RigModel(5.0, 2.0, offset=0.5), SPEC, np.zeros(T), 0.0, 0.0)
    assert tr.a[0] == pytest.approx(-0.5 / 5.0, rel=1e-12)
    enc = ef.RigModel(5.0, 2.0, encoder_cyclic=ef.Periodic(2e-5, period, 0.0))
    tr = rs.simulate_open_loop(enc, SPEC, np.zeros(T), x0, 0.0)
    assert tr.x_m[0] == pytest.approx(round((x0 + 2e-5) / R) * R, abs=1e-15)


def test_sign_and_ends_of_the_position_force():
    """A force on the mover like cogging; P_k(1) = 1, P_k(-1) = (-1)^k, held beyond the ends; P_k(0)."""
    at_zero = (0.0, -0.5, 0.0, 0.375)
    for k in range(4):
        coefficients = [0.0] * 4
        coefficients[k] = 0.4
        model = ef.RigModel(5.0, 2.0, position_force=ef.position_force_params(coefficients, 0.01, 0.005))
        for x0, p in ((0.0151, 1.0), (0.0049, (-1.0) ** (k + 1)), (0.03, 1.0), (-0.02, (-1.0) ** (k + 1))):
            tr = rs.simulate_open_loop(model, SPEC, np.zeros(20), x0, 0.0)
            assert tr.a[0] == pytest.approx(0.4 * p / 5.0, rel=1e-12), (k, x0)
        tr = rs.simulate_open_loop(model, SPEC, np.zeros(20), 0.01, 0.0)
        assert tr.a[0] == pytest.approx(0.4 * at_zero[k] / 5.0, rel=1e-4, abs=1e-9), k


def test_integer_delay_shifts_the_input():
    """A delay of n periods is the input shifted by n samples (u[0] before the log starts)."""
    u = np.asarray(rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE).u)
    model = BASE._replace(viscous=20.5, coulomb=0.2)
    delayed = rs.simulate_open_loop(model._replace(input_delay=3 * TS), SPEC, u, 0.02, 0.0)
    shifted = rs.simulate_open_loop(model, SPEC, np.r_[np.full(3, u[0]), u[:-3]], 0.02, 0.0)
    np.testing.assert_allclose(delayed.x, shifted.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(delayed.u_plant, shifted.u, rtol=0, atol=1e-12)


def test_saturation():
    trace = rs.simulate_closed_loop(BASE, PD, SPEC._replace(u_max=0.5), X_REF)
    assert np.max(np.abs(trace.u)) <= 0.5 and np.max(np.abs(trace.u_law)) <= 0.5
    assert np.max(np.abs(trace.u)) == 0.5


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: rs.sim_spec(0.0, R), "Ts must be finite and > 0"),
        (lambda: rs.sim_spec(TS, -1.0), "resolution must be finite and > 0"),
        (lambda: rs.sim_spec(TS, R, substeps=0), "substeps must be an integer >= 1"),
        (lambda: rs.sim_spec(TS, R, u_max=math.nan), "u_max must be > 0"),
        (lambda: rs.simulate_closed_loop(ALL, PD, SPEC, np.r_[X_REF[:-1], np.nan]), "ref must be finite"),
        (lambda: rs.simulate_closed_loop(ALL, PD, SPEC, X_REF[None]), "ref must be a 1-D array"),
        (lambda: rs.simulate_closed_loop(ALL, PD, SPEC, X_REF, NOISE[:-1]), r"noise must have shape \(1500,\)"),
        (lambda: rs.simulate_closed_loop(ALL, PD, (TS, R, 4, 10.0), X_REF), "spec must be a SimSpec"),
        (lambda: rs.simulate_closed_loop(ALL, (30.0, 215.0), SPEC, X_REF), "controller must be PDPosition"),
        (lambda: rs.simulate_closed_loop(ALL, rs.PDPosition(np.nan, 1.0), SPEC, X_REF), "controller.kp must be a number, got NaN"),
        (lambda: rs.simulate_closed_loop(ALL._replace(mass=-1.0), PD, SPEC, X_REF), "model.mass must be finite and > 0"),
        (lambda: rs.simulate_closed_loop(ALL._replace(input_delay=17 * TS), PD, SPEC, X_REF), "exceeds max_delay_periods"),
        (lambda: rs.simulate_closed_loop(ALL._replace(input_delay=-TS), PD, SPEC, X_REF), "input_delay must be finite and >= 0"),
        (lambda: rs.simulate_closed_loop(ALL._replace(encoder_cyclic=ef.Periodic(1e-3, 5e-3, 0.0)), PD, SPEC, X_REF),
         "not monotonic"),
        (lambda: rs.simulate_closed_loop(ALL._replace(cogging=ef.Periodic(0.1, 0.0, 0.0)), PD, SPEC, X_REF),
         "model.cogging.period"),
        (lambda: rs.simulate_closed_loop(ALL._replace(coulomb=np.ones(2)), PD, SPEC, X_REF), "model.coulomb must be a scalar"),
        (lambda: rs.simulate_closed_loop(ALL._replace(position_force=ef.PositionForce(half_range=0.0)), PD, SPEC, X_REF),
         "model.position_force.half_range"),
        (lambda: ef.position_force_params((1.0,) * 5), "at most 4 numbers"),
        (lambda: ef.position_force_params((1.0, np.nan)), r"coefficients\[1\] must be finite"),
        (lambda: rs.simulate_closed_loop({"mass": 5.0}, PD, SPEC, X_REF), "model must be a lae_jax.plant.effects.RigModel"),
        (lambda: rs.simulate_open_loop(ALL, SPEC, NOISE, np.nan, 0.0), "x0 must be finite"),
        (lambda: rs.open_loop_windows(ALL, SPEC, NOISE, X_REF[:-1], NOISE, 10), r"x_start must have shape \(1500,\)"),
        (lambda: rs.open_loop_windows(ALL, SPEC, NOISE, X_REF, NOISE, 0), "window must be an integer >= 1"),
        (lambda: rs.controller_law(PD, X_REF, X_REF[:10], TS), r"ref must have shape \(1500,\)"),
    ],
)
def test_bad_inputs_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()
