"""The library parts of the diagnosis: block bootstrap, search candidates, re-simulation, checks."""
import numpy as np
import pytest

from lae_jax import diagnosis as dg
from lae_jax.diagnosis import identify as idf
from lae_jax.io.model_file import check_model, rig_model
from lae_jax.diagnosis.synthetic import hidden_case

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`


@pytest.fixture(scope="module")
def case():
    c = hidden_case(0, "coulomb", duration_s=4.0)
    model = check_model(c.model)
    prep = idf.prepare(c.log.t, c.log.x, c.log.u, c.log.Ts, u_law=dg.controller_output(c.log, model),
                       u_max=model["controller"]["u_max"])
    return c, model, prep


def test_a_fit_against_itself_has_ratio_one_and_a_better_fit_a_ratio_below(case):
    c, model, prep = case
    rig = rig_model(model)
    base = idf.evaluate(prep, rig)
    assert dg.bootstrap_ratio(prep, base, base, n_boot=50) == (1.0, 1.0, 1.0)
    better = idf.fit(prep, rig, "coulomb")
    ratio, lo, hi = dg.bootstrap_ratio(prep, better, base, n_boot=50)
    assert lo <= ratio <= hi < 1.0
    assert dg.bootstrap_ratio(prep, better, base, n_boot=50, seed=3) == dg.bootstrap_ratio(prep, better, base, n_boot=50, seed=3)


def test_candidates_add_stribeck_only_on_a_coulomb_level(case):
    _, model, prep = case
    rig = rig_model(model)._replace(coulomb=0.0)
    assert None not in dg.candidates(prep, rig)  # the plain refit is the baseline, never a candidate
    assert "input_disturbance" not in dg.candidates(prep, rig, exclude=("input_disturbance",))
    assert "stribeck" not in dg.candidates(prep, rig) and "coulomb" in dg.candidates(prep, rig)
    assert "stribeck" in dg.candidates(prep, rig._replace(coulomb=0.2))
    assert "mass" not in dg.candidates(prep, rig)
    with pytest.raises(ValueError, match="name"):
        dg.effect_params("backlash", rig)
    assert dg.effect_params("coulomb", rig._replace(coulomb=0.3)) == {"coulomb": 0.3}


def test_resimulation_follows_the_controller_and_the_library_report_matches_the_files(case, tmp_path):
    import json

    from tuning.diagnose.run import diagnose as diagnose_to_files

    c, model, prep = case
    assert np.array_equal(dg.reference_of(c.log, dg.controller_of(model)), c.log.x_ref)
    assert dg.controller_of({k: v for k, v in model.items() if k != "controller"}) is None
    x_sim, mode = dg.resimulate(c.log, model, c.truth, prep)
    assert mode == "closed_loop" and x_sim.shape == c.log.x.shape
    assert np.sqrt(np.mean((x_sim - c.log.x) ** 2)) < 1e-4
    report = dg.diagnose(c.log, model, max_effects=1)
    assert report["cause"] == "coulomb"
    diagnose_to_files(c.log, model, tmp_path, max_effects=1, plots=False)
    assert json.loads((tmp_path / "diagnosis.json").read_text())["rmse_after"] == report["rmse_after"]
    assert dg.summary_text(report) == report["summary"]
    assert report["model_before"] == dg.plant_summary(rig_model(model))
    assert all(isinstance(v, float) for v in report["model_before"].values())
