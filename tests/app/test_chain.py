"""The whole chain (tuning.chain): the diagnosis names the hidden effect, the true-rig evaluation runs
over the requested draws along the loop's own trajectories, and the paired bootstrap is honest."""
import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from lae_jax.diagnosis import run_diagnosis  # noqa: E402
from lae_jax.diagnosis.synthetic import hidden_case  # noqa: E402
from lae_jax.rig_setup import rig_setup  # noqa: E402
from tuning import chain as ch  # noqa: E402
from tuning.cli import build_parser  # noqa: E402
from tuning.optim import objectives as obj  # noqa: E402

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`


@pytest.fixture(scope="module")
def case():
    return hidden_case(0, "stribeck", 8.0, 0.3)


def test_strong_hump_named_by_the_diagnosis(case):
    assert case.effect == "stribeck" and abs(case.fraction - 0.3) < 0.3 * 0.05
    report = run_diagnosis(case.log, ch.tuning_tables(case.model), seed=0).report
    assert report["cause"] == "stribeck", report["summary"]


def test_true_rig_run_over_the_requested_draws(case):
    setup = rig_setup(ch.tuning_tables(case.model), "nominal")
    assert setup.spec.substeps == ch.SUBSTEPS and setup.spec.clock_period == ch.CLOCK_PERIOD
    paper = {"estimator": "combined", **{k: float(v) for k, v in obj.baseline_gains(setup)._asdict().items()}}
    run = ch.true_rig_run(paper, setup, case.truth, 3, seed=0)
    assert all(np.shape(v) == (3,) for v in run.values())
    assert np.max(run["reintegration_error_m"]) < 1e-9  # the re-integrated plant is the loop's own
    assert np.all(run["n_low"] > 0) and np.all(run["n_low"] < run["n_all"])
    assert np.all(np.isfinite(run["sq_all"])) and np.all(run["sq_all"] > 0)
    same = ch.paired_bootstrap(run, run, n=50)
    assert all(r["ratio"] == 1.0 and not r["better"] for r in same.values())
    with pytest.raises(ValueError, match="n_draws"):
        ch.true_rig_run(paper, setup, case.truth, 1, seed=0)


def test_chain_command_and_refusals(tmp_path):
    args = build_parser().parse_args(["chain", "--out", str(tmp_path), "--draws", "2"])
    assert args.draws == 2 and args.budget == 128
    with pytest.raises(ValueError, match="effect"):
        ch.chain(tmp_path, effect="none")
    with pytest.raises(ValueError, match="fraction"):
        hidden_case(0, "stribeck", 8.0, 0.9)
