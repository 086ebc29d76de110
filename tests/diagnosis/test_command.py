"""The rule for the controller residual: logs of the paper-like axis simulated with a known command path.

Each log is the PD position loop of :mod:`lae_jax.diagnosis.synthetic` run by
:func:`lae_jax.plant.rigsim.simulate_closed_loop`, with one change to what makes the logged u (a
square-wave disturbance, the backward velocity) or to what the model says (textbook gains).
"""
import copy
import json
import math

import numpy as np
import pytest

from lae_jax.control.law import ControllerLaw
from lae_jax.diagnosis import command as cmd
from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import synthetic as syn
from lae_jax.diagnosis import waveform as wf
from lae_jax.diagnosis.resimulate import controller_output
from lae_jax.io.logs import Log
from lae_jax.io.model_file import check_model, rig_model
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs

DURATION_S = 6.0
#: A 0/5 V square wave on the command: bias 2.5, amplitude 2.5 (high half of each period).
SQUARE = ef.Disturbance(2.5, 2.5, 1.3, 0.4, 1.0, 0.5)


def simulate(seed=3, disturbance=None, law=None):
    """A log of the paper-like PD loop and its nominal model (the truth without the disturbance)."""
    T = round(DURATION_S / syn.PAPER_TS)
    t = np.arange(T) * syn.PAPER_TS
    ref_seq, noise_seq = np.random.SeedSequence(seed).spawn(2)
    x_ref = syn.reference_profile(np.random.default_rng(ref_seq), t)
    noise = syn.NOISE_SIGMA * np.random.default_rng(noise_seq).standard_normal(T)
    tables = syn.nominal_tables()
    truth = rig_model(check_model(copy.deepcopy(tables)))
    if disturbance is not None:
        truth = truth._replace(input_disturbance=disturbance)
    spec = rs.sim_spec(syn.PAPER_TS, syn.PAPER_RESOLUTION, syn.SUBSTEPS, syn.U_MAX)
    trace = rs.simulate_closed_loop(truth, rs.PDPosition(syn.KP, syn.KV), spec, x_ref, noise, law=law)
    assert np.max(np.abs(trace.u)) < syn.U_MAX  # the loop never saturates: every sample is usable
    log = Log(t, np.asarray(trace.x_m), np.asarray(trace.u), None, x_ref, syn.PAPER_TS, {})
    return log, tables, truth


def analyse(log, tables):
    model = check_model(copy.deepcopy(tables))
    prep = idf.prepare(log.t, log.x, log.u, log.Ts, u_law=controller_output(log, model),
                       u_max=model["controller"]["u_max"])
    return cmd.analyse_command(log, model, prep), prep


def held_rms(residual, prep):
    return math.sqrt(float(np.mean(residual[prep.held_u] ** 2)))


@pytest.fixture(scope="module")
def square_case():
    log, tables, truth = simulate(disturbance=SQUARE)
    return log, tables, truth, *analyse(log, tables)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_square_wave_on_the_command_is_a_square_disturbance(square_case):
    _, _, _, analysis, _ = square_case
    assert analysis.verdict == "disturbance" and cmd.disturbance_allowed(analysis)
    assert analysis.chosen.waveform == "square" and not analysis.chosen.refit
    got = cmd.disturbance_params(analysis.chosen)
    for key, tol in (("bias", 0.05), ("amplitude", 0.05), ("frequency", 0.01)):
        assert abs(got[key] / getattr(SQUARE, key) - 1) < tol, (key, got)
    assert abs(got["duty"] - SQUARE.duty) < 0.05
    # the square leaves the remainder at a small part of what it was (it was bigger than u's own spread)
    assert analysis.model.rms_law > analysis.rms_u and analysis.chosen.rms < 0.2 * analysis.rms_u
    report = cmd.analysis_report(analysis)
    assert json.loads(json.dumps(report))["disturbance"]["waveform"] == "square"


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_the_disturbance_candidate_fits_the_square_wave(square_case):
    _, tables, truth, _, prep = square_case
    nominal = rig_model(check_model(copy.deepcopy(tables)))
    fitted = idf.fit(prep, nominal, "input_disturbance")
    assert float(fitted.rig.input_disturbance.square) == 1.0
    truth_fit = idf.evaluate(prep, truth)
    # The log samples the wave, and the training block pins its period only so far: each edge in the
    # held-out block is known to a sample at best, so one sample per held-out edge (a step of 2 A)
    # may differ.  A sine leaves about sqrt(1 - 8/pi^2) = 0.44 A everywhere, far above.
    d = wf.evaluate(prep.t, SQUARE)
    edges = int(np.sum(np.diff(d)[prep.held_u[1:]] != 0))
    per_edge = syn.FORCE_CONSTANT * 2 * SQUARE.amplitude * math.sqrt(edges / prep.held_u.sum())
    assert held_rms(fitted.residual_u, prep) <= 1.5 * held_rms(truth_fit.residual_u, prep) + per_edge
    assert fitted.rmse_held <= 1.5 * math.hypot(truth_fit.rmse_held, per_edge)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_textbook_gains_are_a_gains_mismatch_and_never_a_disturbance():
    log, tables, _ = simulate(seed=4)
    textbook = copy.deepcopy(tables)
    textbook["controller"]["kp"] = syn.KP * syn.KV  # the stiffness kp*kv read as kp
    analysis, _ = analyse(log, textbook)
    assert analysis.verdict in ("gains_mismatch", "controller_mismatch")
    assert not cmd.disturbance_allowed(analysis)
    assert analysis.chosen.refit and analysis.chosen.explained > 0.99 > analysis.model.explained
    for key, true in (("kp", syn.KP), ("kv", syn.KV)):
        assert abs(analysis.chosen.gains[key] / true - 1) < 0.02
    gains, law = cmd.refitted_controller(analysis)
    assert (law.velocity, gains.u_max) == ("central", syn.U_MAX)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_backward_velocity_log_against_a_central_model_is_a_velocity_mismatch():
    log, tables, _ = simulate(seed=5, law=ControllerLaw("backward", "measured"))
    analysis, _ = analyse(log, tables)
    assert analysis.verdict == "velocity_mismatch" and not cmd.disturbance_allowed(analysis)
    assert analysis.chosen.velocity == "backward" and "backward" in analysis.message
    # the model's law leaves the velocity's difference; the right one leaves nothing
    assert analysis.chosen.rms < 1e-6 * analysis.model.rms_law


def test_a_law_on_another_reference_is_a_controller_mismatch():
    log, tables, _ = simulate(seed=8)
    lag = round(0.25 / log.Ts)  # the drive tracked the logged reference a quarter second late
    late = log._replace(x_ref=np.r_[np.full(lag, log.x_ref[0]), log.x_ref[:-lag]])
    analysis, _ = analyse(late, tables)
    assert analysis.verdict == "controller_mismatch" and not cmd.disturbance_allowed(analysis)
    assert analysis.chosen.explained < cmd.EXPLAINED_MIN


def test_a_clean_log_is_consistent():
    log, tables, _ = simulate(seed=6)
    analysis, _ = analyse(log, tables)
    assert analysis.verdict == "consistent" and cmd.disturbance_allowed(analysis)
    assert analysis.chosen.waveform == "none" and analysis.chosen.explained > 0.999


def test_regressors_reproduce_the_rig_simulation_law():
    log, tables, _ = simulate(seed=7, law=ControllerLaw("backward", "measured", 150.0))
    for kind, gains, ref in (("pd_position", rs.PDPosition(syn.KP, syn.KV, 0.02), log.x_ref),
                             ("pi_velocity", rs.PIVelocity(60.0, 2000.0, 0.02), np.gradient(log.x_ref, log.Ts))):
        for velocity, f in (("central", 0.0), ("backward", 150.0)):
            law = ControllerLaw(velocity, "measured", f)
            want = np.asarray(rs.controller_law(gains, log.x, ref, log.Ts, math.inf, law))
            X = cmd.regressors(kind, log.x, ref, log.u, log.Ts, math.inf, velocity, f, True)
            got = X @ cmd._coefficients(kind, gains, True)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.max(np.abs(want)))


def test_waveform_fits_recover_a_pulse_train_and_a_sine_and_choose_between_them():
    Ts = 4e-4
    t = np.arange(15000) * Ts
    train, held = t < 4.2, t >= 4.2
    rng = np.random.default_rng(0)
    for true in (ef.Disturbance(-0.4, 1.5, 3.1, 2.0, 1.0, 0.3), ef.Disturbance(0.2, 0.8, 5.5, -1.0)):
        r = wf.evaluate(t, true) + 0.02 * rng.standard_normal(t.size)
        fits = wf.fit_all(t, r, train, Ts)
        name = wf.choose(fits, r, held)
        assert name == ("square" if true.square else "sine")
        d = fits[name].disturbance
        assert abs(d.frequency / true.frequency - 1) < 1e-3 and abs(d.amplitude / true.amplitude - 1) < 0.02
        assert abs(math.remainder(d.phase - true.phase, 2 * math.pi)) < 0.05 and abs(d.duty - true.duty) < 0.01


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="name must be one of"):
        wf.columns(np.zeros(3), "triangle", ef.Disturbance())
    with pytest.raises(ValueError, match="at least 10 samples"):
        wf.fit(np.arange(5.0), np.zeros(5), np.ones(5, bool), 1.0, "sine")
