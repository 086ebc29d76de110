"""The five ways the diagnosis used to fail, each on a log made to show it.

1. the refit of the nominal parameters credited to another effect (a mass error named
   ``input_delay``);
2. an effect the model already has named as a new cause (an encoder error named ``coulomb`` on a
   model with Coulomb friction);
3. an unexplained residual called explained (a cogging force whose period is longer than the
   travel);
4. a Stribeck hump missed (break-away well above the Coulomb level);
5. a square-wave disturbance of the command fitted as a sine.
"""
import math
from functools import cache

import pytest

from lae_jax import diagnosis as dg
from lae_jax.diagnosis import synthetic as syn
from lae_jax.io.model_file import check_model, rig_model
from lae_jax.plant import effects as ef

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`


@cache
def _square_case():
    """The paper-like PD loop whose logged command carries a 0/5 V square wave at 1.3 Hz."""
    nominal = rig_model(check_model(syn.nominal_tables()))
    truth = nominal._replace(input_disturbance=ef.Disturbance(2.5, 2.5, 1.3, 0.4, square=1.0, duty=0.5))
    case = syn.case_with_truth(5, "input_disturbance", truth, 6.0)
    return case, dg.diagnose(case.log, check_model(case.model), seed=0,
                             parameter_tolerance=syn.PARAMETER_TOLERANCE)


def test_a_square_wave_on_the_command_is_found_as_a_square_wave_and_the_residual_falls_to_the_floor():
    case, report = _square_case()
    assert report["controller"]["verdict"] == "disturbance" and report["controller"]["waveform"] == "square"
    assert report["cause"] == "input_disturbance", report["summary"]
    p = report["cause_params"]
    assert p["waveform"] == "square"
    assert p["bias"] == pytest.approx(2.5, rel=0.05) and p["amplitude"] == pytest.approx(2.5, rel=0.05)
    assert p["frequency"] == pytest.approx(1.3, rel=0.01) and p["duty"] == pytest.approx(0.5, abs=0.05)
    assert report["verdict"] == "explained", report["summary"]
    assert report["noise_floor"]["ratio"] < 1.5


@cache
def _independent(effect, seed):
    from lae_jax.diagnosis.independent_rig import independent_case

    case = independent_case(seed, effect)
    model = check_model(case.model)
    return case, model, dg.diagnose(case.log, model, seed=0)


def test_a_mass_error_is_a_changed_parameter_not_the_credit_of_another_effect():
    case, model, report = _independent("mass", 0)
    assert report["cause"] == "mass" and report["named"] == ["mass"], report["summary"]
    err = dg.parameter_errors("mass", case.params, report["cause_params"])["mass"]
    assert err <= dg.TOLERANCE["mass"]["mass"]
    # the old rule compared each candidate, refit included, with the model as given: every candidate
    # then "explains" the mass error; against the refit baseline none of them does
    from lae_jax.diagnosis import identify as idf
    from lae_jax.diagnosis.api import _prepared

    prep = _prepared(case.log, model, idf.CUTOFF_HZ)
    rig = rig_model(model)
    before, refit, delay = idf.evaluate(prep, rig), idf.fit(prep, rig), idf.fit(prep, rig, "input_delay")
    assert dg.bootstrap_ratio(prep, delay, before)[2] < 1 - dg.MIN_GAIN  # what the old rule credited
    assert dg.bootstrap_ratio(prep, delay, refit)[2] >= 1 - dg.MIN_GAIN  # nothing of it is the delay's


def test_an_encoder_error_on_a_model_with_coulomb_friction_is_not_named_coulomb():
    case, model, report = _independent("encoder_cyclic", 0)
    assert model["plant"]["coulomb"] > 0
    assert report["cause"] == "encoder_cyclic", report["summary"]
    assert "coulomb" not in report["named"]
    assert any(c["name"] == "coulomb" for c in report["changed_parameters"])  # reported as a change only
    errors = dg.parameter_errors("encoder_cyclic", case.params, report["cause_params"])
    assert all(errors[k] <= dg.TOLERANCE["encoder_cyclic"][k] for k in errors), errors


@cache
def _long_cogging():
    """Cogging of the paper-like axis whose period is 1.2x the travel."""
    t, x_ref, _ = syn.seed_signals(7, 8.0)
    nominal = rig_model(check_model(syn.nominal_tables()))
    truth = nominal._replace(cogging=ef.Periodic(0.3, 1.2 * float(x_ref.max() - x_ref.min()), 0.7))
    return syn.case_with_truth(7, "cogging", truth, 8.0)


def test_a_residual_far_above_the_floor_is_never_called_explained(monkeypatch):
    from lae_jax.diagnosis import api

    case = _long_cogging()
    model = check_model(case.model)
    stopped = dg.diagnose(case.log, model, seed=0, max_effects=0)  # nothing searched: no verdict of fit
    assert stopped["verdict"] == "not_searched" and stopped["noise_floor"]["ratio"] > 10
    assert stopped["noise_floor"]["shape"]["dominant"] == "position"
    assert "NO EFFECT SEARCHED" in stopped["summary"] and "explains the log" not in stopped["summary"]
    # a search that cannot offer a position force: the residual stays far above the floor and is said so
    real = api.search
    monkeypatch.setattr(api, "search", lambda *a, exclude=(), **k: real(
        *a, exclude=(*exclude, "cogging", "encoder_cyclic", "position_force"), **k))
    blind = dg.diagnose(case.log, model, seed=0, parameter_tolerance=syn.PARAMETER_TOLERANCE)
    assert blind["verdict"] == "unexplained" and blind["noise_floor"]["ratio"] > 10, blind["summary"]
    assert blind["noise_floor"]["shape"]["dominant"] == "position"
    assert "UNEXPLAINED" in blind["summary"] and "explains the log" not in blind["summary"]
    monkeypatch.undo()
    found = dg.diagnose(case.log, model, seed=0, parameter_tolerance=syn.PARAMETER_TOLERANCE)
    assert found["cause"] == "cogging" and found["verdict"] == "explained", found["summary"]
    assert found["cause_params"]["period"] == pytest.approx(case.params["period"], rel=0.01)


def test_a_stribeck_hump_well_above_the_coulomb_level_is_named():
    nominal = rig_model(check_model(syn.nominal_tables()))
    static = nominal.coulomb * 13.0 / 6.0  # the break-away over the Coulomb level of the failing rig
    truth = nominal._replace(stribeck=ef.Stribeck(static, 3.7e-3))
    case = syn.case_with_truth(3, "stribeck", truth, 8.0)
    report = dg.diagnose(case.log, check_model(case.model), seed=0, parameter_tolerance=syn.PARAMETER_TOLERANCE)
    assert report["cause"] == "stribeck", report["summary"]
    errors = dg.parameter_errors("stribeck", case.params, report["cause_params"])
    assert all(errors[k] <= dg.TOLERANCE["stribeck"][k] for k in errors), errors


def test_a_fit_into_negative_friction_is_no_candidate_and_no_crash():
    from lae_jax.diagnosis.independent_rig import independent_case
    from lae_jax.diagnosis.search import physical

    nominal = rig_model(check_model(syn.nominal_tables()))
    assert physical(nominal) and not physical(nominal._replace(coulomb=-0.1))
    assert not physical(nominal._replace(stribeck=ef.Stribeck(-0.2, 1e-3)))
    case = independent_case(0, "offset", 3.0)  # a short log whose plain refit turns Coulomb friction negative
    report = dg.diagnose(case.log, check_model(case.model), seed=0)
    assert report["model_after"]["coulomb"] >= 0 and report["model_after"]["viscous"] >= 0
