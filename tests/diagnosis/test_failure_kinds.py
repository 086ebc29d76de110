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
