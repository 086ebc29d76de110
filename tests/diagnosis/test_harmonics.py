"""The harmonics disturbance: a periodic wave that is neither a sine nor a square, from the effect
kernel (against per-sample NumPy) through the waveform fit, the command analysis and the force
search's disturbance fit, to the model file."""
import copy
import json
import math
from functools import cache

import numpy as np
import pytest

from lae_jax.diagnosis import command as cmd
from lae_jax.diagnosis import floor as fl
from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import synthetic as syn
from lae_jax.diagnosis import waveform as wf
from lae_jax.diagnosis.recovery import TOLERANCE
from lae_jax.diagnosis.resimulate import controller_output
from lae_jax.io.model_file import check_model, model_tables, read_model, rig_model, write_model
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs
from lae_jax.reference import rigsim as rr

#: A sawtooth-like wave on the command: a fundamental at 1.3 Hz with its 2nd and 3rd harmonics.
SAW = ef.Disturbance(1.0, 2.0, 1.3, 0.4, harmonics=ef.Harmonics(s2=-0.8, c2=0.5, s3=0.5, c3=-0.3))
TS = 1e-3


def per_sample(t, d):
    """The disturbance one sample at a time, written from the :class:`Disturbance` docstring."""
    f, out = float(d.frequency), []
    h = [float(c) for c in d.harmonics]
    for tk in t:
        high = (f * tk + d.phase / (2 * math.pi)) % 1.0 < d.duty
        wave = (1 - d.square) * math.sin(2 * math.pi * f * tk + d.phase) + d.square * (1.0 if high else -1.0)
        value = d.bias + d.amplitude * wave
        for i, k in enumerate(ef.HARMONIC_ORDERS):
            value += h[2 * i] * math.sin(2 * math.pi * k * f * tk) + h[2 * i + 1] * math.cos(2 * math.pi * k * f * tk)
        out.append(value)
    return np.asarray(out)


def linear_coefficients(d):
    """``[bias, s1, c1, s2, c2, .., s5, c5]`` of a disturbance (the coefficients of ``columns``)."""
    fundamental = [d.amplitude * math.cos(d.phase), d.amplitude * math.sin(d.phase)]
    return np.array([d.bias, *fundamental, *map(float, d.harmonics)])


def harmonic_rms(d):
    return math.sqrt(sum(float(c) ** 2 for c in d.harmonics) / 2)


# -- the effect ------------------------------------------------------------------------------


@pytest.mark.parametrize("square", [0.0, 1.0])
def test_the_disturbance_with_harmonics_matches_a_per_sample_formula(square):
    d = SAW._replace(square=square, duty=0.3)
    t = 0.05 + np.arange(3000) * 7e-4
    np.testing.assert_allclose(np.asarray(ef.disturbance(t, d)), per_sample(t, d), rtol=0, atol=1e-12)
    # the harmonics are a real part of it: without them the same comparison fails
    assert np.max(np.abs(np.asarray(ef.disturbance(t, d._replace(harmonics=ef.Harmonics()))) - per_sample(t, d))) > 0.1


def test_float32_times_keep_float32_and_float64_parameters_do_not_promote():
    t32 = (np.arange(2000) * TS).astype(np.float32)
    d64 = SAW._replace(harmonics=ef.Harmonics(*np.asarray(SAW.harmonics, np.float64)))
    got = ef.disturbance(t32, d64)
    assert got.dtype == np.float32
    want = per_sample(t32.astype(float), SAW)
    assert np.max(np.abs(np.asarray(got, float) - want)) < 1e-4 * np.max(np.abs(want))


def test_the_closed_loop_simulation_carries_the_harmonics_like_the_per_sample_reference():
    spec = rs.sim_spec(4e-4, 5e-7, 4, 10.0)
    t = np.arange(1000) * 4e-4
    x_ref = 0.012 * np.sin(2 * np.pi * 1.2 * t) * np.clip(t / 0.15, 0, 1) ** 2 + 0.02
    noise = 0.02 * np.random.default_rng(5).standard_normal(t.size)
    model = ef.RigModel(mass=5.0, force_constant=2.0, coulomb=0.3,
                        input_disturbance=ef.Disturbance(0.1, 0.3, 13.0, 0.4, harmonics=ef.Harmonics(0.2, -0.1, 0.05)))
    ctrl = rs.PDPosition(30.0, 215.0)
    trace = rs.simulate_closed_loop(model, ctrl, spec, x_ref, noise)
    want = rr.closed_loop(model, ctrl, spec, x_ref, noise)
    for field in rr.FIELDS:
        got = np.asarray(getattr(trace, field))
        assert np.max(np.abs(got - want[field])) <= 1e-9 * max(1.0, np.max(np.abs(want[field]))), field
    np.testing.assert_allclose(np.asarray(trace.u) - np.asarray(trace.u_law),
                               per_sample(t, model.input_disturbance), rtol=0, atol=1e-12)


def test_has_effect_and_amplitudes_see_the_harmonics():
    only = ef.Disturbance(harmonics=ef.Harmonics(c3=0.4))
    assert ef.has_effect(ef.RigModel(1.0, 1.0, input_disturbance=only), "input_disturbance")
    amplitudes = ef.harmonic_amplitudes(SAW.harmonics)
    h = SAW.harmonics
    assert amplitudes[2] == pytest.approx(math.hypot(h.s2, h.c2)) and amplitudes[3] == pytest.approx(math.hypot(h.s3, h.c3))
    assert amplitudes[4] == amplitudes[5] == 0.0


# -- the waveform fit ------------------------------------------------------------------------


def _times(seconds=4.0):
    t = np.arange(round(seconds / TS)) * TS
    return t, t < 0.7 * seconds


def test_the_harmonics_fit_recovers_a_noise_free_sawtooth():
    t, train = _times()
    fitted = wf.fit(t, wf.evaluate(t, SAW), train, TS, "harmonics")
    d = fitted.disturbance
    assert fitted.name == "harmonics" and fitted.n_params == wf.N_PARAMS["harmonics"] == 12
    assert abs(d.frequency / SAW.frequency - 1) < 1e-3
    np.testing.assert_allclose(linear_coefficients(d), linear_coefficients(SAW), rtol=0, atol=1e-3 * SAW.amplitude)


def test_a_fundamental_weaker_than_its_second_harmonic_is_still_the_fundamental():
    t, train = _times()
    true = ef.Disturbance(0.0, 0.3, 1.3, 0.2, harmonics=ef.Harmonics(s2=1.0, s3=0.4))
    d = wf.fit(t, wf.evaluate(t, true), train, TS, "harmonics").disturbance
    assert abs(d.frequency / true.frequency - 1) < 1e-3  # not the 2.6 Hz of the largest spectral peak
    np.testing.assert_allclose(linear_coefficients(d), linear_coefficients(true), rtol=0, atol=1e-3)


def test_a_pure_sine_fitted_as_harmonics_keeps_its_frequency_not_half_of_it():
    t, train = _times()
    sine = ef.Disturbance(0.2, 0.8, 1.3, -1.0)
    d = wf.fit(t, wf.evaluate(t, sine), train, TS, "harmonics").disturbance
    assert abs(d.frequency / sine.frequency - 1) < 1e-3 and abs(d.amplitude / sine.amplitude - 1) < 1e-3
    assert max(abs(float(c)) for c in d.harmonics) < 1e-3 * sine.amplitude


@pytest.mark.parametrize("true, name", [
    (SAW, "harmonics"),
    (ef.Disturbance(0.2, 0.8, 1.3, -1.0), "sine"),
    (ef.Disturbance(2.5, 2.5, 1.3, 0.4, 1.0, 0.3), "square"),  # a 0/5 V pulse train
])
def test_choose_takes_harmonics_only_for_a_wave_that_is_neither_a_sine_nor_a_square(true, name):
    t, train = _times()
    r = wf.evaluate(t, true) + 0.01 * np.random.default_rng(1).standard_normal(t.size)
    fits = wf.fit_all(t, r, train, TS)
    assert set(fits) == {"none", *wf.WAVEFORMS} and wf.WAVEFORMS[-1] == "harmonics"
    assert wf.choose(fits, r, ~train) == name


def test_columns_and_coefficients_describe_the_same_wave():
    t, _ = _times(1.0)
    coef = linear_coefficients(SAW)
    X = wf.columns(t, "harmonics", SAW)
    assert X.shape == (t.size, 11)
    d = wf.from_coefficients("harmonics", SAW, coef)
    np.testing.assert_allclose(wf.evaluate(t, d), X @ coef, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wf.evaluate(t, d), per_sample(t, SAW), rtol=0, atol=1e-12)
    p = wf.disturbance_params(d)
    assert p["waveform"] == "harmonics" and [p[k] for k in ef.Harmonics._fields] == pytest.approx(list(SAW.harmonics))
    assert "waveform" not in wf.disturbance_params(SAW._replace(harmonics=ef.Harmonics()))


# -- a closed-loop log -----------------------------------------------------------------------


@cache
def _closed_loop():
    """The paper-like PD loop whose logged command carries the sawtooth-like wave."""
    nominal = rig_model(check_model(syn.nominal_tables()))
    case = syn.case_with_truth(5, "input_disturbance", nominal._replace(input_disturbance=SAW), 5.0)
    model = check_model(case.model)
    log = case.log
    prep = idf.prepare(log.t, log.x, log.u, log.Ts, u_law=controller_output(log, model),
                       u_max=model["controller"]["u_max"])
    return case, model, nominal, prep, cmd.analyse_command(log, model, prep)


def _assert_recovered(p, scale):
    for key in ("bias", "amplitude", "frequency"):
        assert abs(p[key] / getattr(SAW, key) - 1) < TOLERANCE["input_disturbance"][key], (key, p)
    assert abs(math.remainder(p["phase"] - SAW.phase, 2 * math.pi)) < TOLERANCE["input_disturbance"]["phase"]
    for key, true in zip(ef.Harmonics._fields, SAW.harmonics):
        assert abs(p[key] - true) < TOLERANCE["input_disturbance"]["amplitude"] * scale, (key, p)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_harmonic_wave_on_the_command_is_a_harmonics_disturbance():
    _, _, _, _, analysis = _closed_loop()
    assert analysis.verdict == "disturbance" and cmd.disturbance_allowed(analysis)
    assert analysis.chosen.waveform == "harmonics" and not analysis.chosen.refit
    p = cmd.disturbance_params(analysis.chosen)
    _assert_recovered(p, SAW.amplitude)
    report = json.loads(json.dumps(cmd.analysis_report(analysis)))
    amplitudes = report["disturbance"]["harmonic_amplitudes"]
    for k, a in ef.harmonic_amplitudes(SAW.harmonics).items():
        assert abs(amplitudes[str(k)] - a) < TOLERANCE["input_disturbance"]["amplitude"] * SAW.amplitude
    assert "fundamental 1.3 Hz" in analysis.message and "harmonic amplitudes 2: " in analysis.message
    assert analysis.chosen.rms < 0.01 * harmonic_rms(SAW)  # the harmonics are gone from the remainder


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_the_force_search_fits_the_harmonics_and_the_residual_falls_to_the_floor_where_a_sine_leaves_it_above():
    case, model, nominal, prep, _ = _closed_loop()
    resolution = model["encoder"]["resolution"]
    ratio = lambda fit: fit.rmse_held / fl.noise_floor(prep, fit, resolution)["floor"]  # noqa: E731
    fitted = idf.fit(prep, nominal, "input_disturbance")
    p = wf.disturbance_params(fitted.rig.input_disturbance)
    assert p["waveform"] == "harmonics"
    _assert_recovered(p, SAW.amplitude)
    assert ratio(fitted) < 1.5  # the square-wave test's criterion (failure kind 5)
    # the failure this fixes: the best sine leaves the harmonics, far above the floor
    t, e = np.asarray(prep.t), np.asarray(prep.u - prep.u_law)
    sine = wf.fit(t, e, prep.train_u, prep.Ts, "sine").disturbance
    sine_only = idf.fit(prep, nominal._replace(input_disturbance=sine))
    assert not ef.has_harmonics(sine_only.rig.input_disturbance)
    held = lambda r: math.sqrt(float(np.mean(np.asarray(r)[prep.held_u] ** 2)))  # noqa: E731
    assert held(sine_only.residual_u) > 0.5 * syn.FORCE_CONSTANT * harmonic_rms(SAW)
    assert ratio(sine_only) > 10 * 1.5
    # refit at the fixed frequency (a later search round): every linear column solved again, 11 counted
    off = fitted.rig._replace(input_disturbance=fitted.rig.input_disturbance._replace(harmonics=ef.Harmonics(s2=0.1)))
    refit, n = idf._fit_disturbance(prep, off, search=False)
    assert n == wf.N_PARAMS["harmonics"] - 1  # the frequency is kept
    _assert_recovered(wf.disturbance_params(refit.input_disturbance), SAW.amplitude)


# -- the model file --------------------------------------------------------------------------

GOOD = """
[plant]
mass = 95.0
force_constant = 35.15
viscous = 200.0
coulomb = 0.0
offset = 0.0
[encoder]
resolution = 5e-8
[sampling]
Ts = 1e-3
"""
TABLE = "[effects.input_disturbance]\nbias = 0.0\namplitude = 1.0\nfrequency = 2.0\nphase = 0.0\n"


def test_the_model_file_keys_are_the_harmonics_fields():
    from lae_jax.io.model_file import HARMONIC_KEYS

    assert HARMONIC_KEYS == ef.Harmonics._fields


def test_a_harmonics_disturbance_round_trips_through_the_model_file(tmp_path):
    (tmp_path / "base.toml").write_text(GOOD)
    base = read_model(tmp_path / "base.toml")
    rig = rig_model(base)._replace(input_disturbance=SAW)
    tables = model_tables(rig, base, ["input_disturbance"])
    assert tables["effects"]["input_disturbance"]["waveform"] == "harmonics"
    back = rig_model(read_model(write_model(tmp_path / "harmonics.toml", tables)))
    assert back.input_disturbance == SAW
    # missing harmonic keys are zero
    (tmp_path / "partial.toml").write_text(GOOD + TABLE + 'waveform = "harmonics"\nc4 = 0.25\n')
    assert rig_model(read_model(tmp_path / "partial.toml")).input_disturbance.harmonics == ef.Harmonics(c4=0.25)


def test_the_file_the_diagnosis_writes_reads_back_equal(tmp_path):
    _, model, _, prep, _ = _closed_loop()
    fitted = idf.fit(prep, rig_model(model), "input_disturbance")
    tables = model_tables(fitted.rig, copy.deepcopy(model), ["input_disturbance"])
    back = rig_model(read_model(write_model(tmp_path / "extended.toml", tables)))
    assert back.input_disturbance == fitted.rig.input_disturbance
    assert ef.has_harmonics(back.input_disturbance)


@pytest.mark.parametrize("keys, match", [
    ("s2 = 0.1\n", r"\['s2'\] are the harmonics' coefficients: they need waveform = 'harmonics'"),
    ('waveform = "square"\nc3 = 0.1\n', "need waveform = 'harmonics'"),
    ('waveform = "harmonics"\nduty = 0.3\n', "needs waveform = 'square'"),
    ('waveform = "harmonics"\ns5 = nan\n', "s5 must be a finite number"),
    ('waveform = "harmonics"\ns5 = "big"\n', "s5 must be a finite number"),
    ('waveform = "harmonics"\ns6 = 0.1\n', "unknown key 's6'"),
])
def test_bad_harmonic_keys_raise(tmp_path, keys, match):
    (tmp_path / "bad.toml").write_text(GOOD + TABLE + keys)
    with pytest.raises(ValueError, match=match):
        rig_model(read_model(tmp_path / "bad.toml"))


def test_a_square_wave_with_harmonics_is_no_model_file(tmp_path):
    (tmp_path / "base.toml").write_text(GOOD)
    base = read_model(tmp_path / "base.toml")
    rig = rig_model(base)._replace(input_disturbance=SAW._replace(square=1.0))
    with pytest.raises(ValueError, match="harmonics on a sine fundamental"):
        model_tables(rig, base, ["input_disturbance"])
