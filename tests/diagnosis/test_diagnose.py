"""Diagnosis end to end: hidden effects are named and recovered, EMPS names coulomb then offset,
report files, and bad input."""
import csv
import json
import math
import os
from functools import cache

import numpy as np
import pytest

from lae_jax.io.logs import Log, emps_model_path, emps_path, read_log
from lae_jax.io.model_file import check_model, read_model
from lae_jax import diagnosis as dg
from lae_jax.diagnosis import TOLERANCE, parameter_errors
from lae_jax.diagnosis.synthetic import EFFECTS, PARAMETER_TOLERANCE, hidden_case
from lae_jax.diagnosis.search import STAGE_STEPS
from tuning.diagnose.bench import summarise
from tuning.diagnose.run import diagnose as diagnose_to_files

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SEED = 0
#: Effects that look alike: the one hidden must be named, never its look-alike.
LOOK_ALIKE = {"cogging": "encoder_cyclic", "encoder_cyclic": "cogging", "offset": "input_disturbance",
              "input_disturbance": "offset", "coulomb": "stribeck", "mass": "input_delay"}


class Steps:
    """Records what a diagnosis reports to its progress callback."""

    def __init__(self):
        self.calls = []

    def __call__(self, text, steps):
        assert isinstance(text, str) and text and isinstance(steps, int) and steps >= 0, (text, steps)
        self.calls.append((text, steps))

    def total(self):
        return sum(s for _, s in self.calls)


#: The progress of each hidden case's diagnosis.
STEPS = {}


@cache
def _case(effect):
    case = hidden_case(SEED, effect)
    STEPS[effect] = Steps()
    return case, dg.diagnose(case.log, check_model(case.model), seed=SEED, parameter_tolerance=PARAMETER_TOLERANCE,
                             progress=STEPS[effect])


@pytest.mark.parametrize("effect", [e for e in EFFECTS if e != "none"])
def test_a_hidden_effect_is_named_and_its_parameters_recovered(effect):
    case, report = _case(effect)
    assert 0.05 <= case.fraction <= 0.30
    assert report["cause"] == effect, [(e["name"], e["gain"]) for e in report["effects"]]
    assert report["named"] == [effect], report["named"]
    errors = parameter_errors(effect, case.params, report["cause_params"])
    for key, err in errors.items():
        assert err <= TOLERANCE[effect][key], (key, err, case.params, report["cause_params"])
    assert report["gain"] > 0.1
    assert report["verdict"] == "explained", report["summary"]
    if effect in LOOK_ALIKE:
        assert LOOK_ALIKE[effect] not in [e["name"] for e in report["effects"] if e["significant"]]


def test_nothing_hidden_gives_none():
    _, report = _case("none")
    assert report["cause"] == "none" and report["named"] == []
    assert not any(e["significant"] for e in report["effects"])
    assert report["verdict"] == "explained", report["summary"]


def test_bench_plan_hides_each_effect_in_turn_beside_a_none_log():
    from tuning.diagnose.bench import plan

    logs = plan(range(18))
    assert len(logs) == 36 and sum(e == "none" for _, e in logs) == 18
    assert {e for _, e in logs if e != "none"} == set(EFFECTS) - {"none"}
    assert len(plan(range(2), every_effect=True)) == 2 * len(EFFECTS)


def test_bench_summary_counts_rates():
    rows = [{"effect": "coulomb", "named": "coulomb", "correct": True, "errors": {"coulomb": 0.01},
             "within_tolerance": True, "all_named": ["coulomb", "offset"]},
            {"effect": "coulomb", "named": "viscous", "correct": False, "all_named": ["viscous"]},
            {"effect": "none", "named": "none", "correct": True, "all_named": []},
            {"effect": "none", "named": "offset", "correct": False, "all_named": ["offset"]}]
    s = summarise(rows)
    assert s["correct_rate"] == 0.5 and s["false_alarm_rate"] == 0.5 and s["within_tolerance_rate"] == 0.5
    assert s["extra_effect_rate"] == 0.5
    assert parameter_errors("cogging", {"amplitude": 1, "period": 1, "phase": 3.1},
                            {"amplitude": 1.1, "period": 1, "phase": -3.1})["phase"] == pytest.approx(2 * math.pi - 6.2)


@pytest.fixture(scope="module")
def emps(tmp_path_factory):
    out = tmp_path_factory.mktemp("emps")
    model = read_model(emps_model_path())
    log = read_log(emps_path(), resolution=model["encoder"]["resolution"])
    steps = Steps()
    report = diagnose_to_files(log, model, out, cutoff_hz=20.0, max_effects=2, progress=steps)
    return out, report, steps


def test_emps_names_coulomb_then_offset_and_recovers_the_reference_model(emps):
    _, report, _ = emps
    kept = [e["name"] for e in report["effects"] if e["significant"]]
    assert kept[:2] == ["coulomb", "offset"]
    fit = next(f for f in report["whole_record_fits"] if f["effects"] == ["coulomb", "offset"])
    reference = {"mass": 95.1089, "viscous": 203.5034, "coulomb": 20.3935, "offset": -3.1648}  # Janot et al. 2019
    for key, tol in (("mass", 0.03), ("viscous", 0.03), ("coulomb", 0.03), ("offset", 0.10)):
        assert abs(fit[key] / reference[key] - 1) <= tol, (key, fit[key])
    assert report["gain"] > 0.5
    assert report["simulation"] == "closed_loop"
    assert report["position_rmse_after"] < report["position_rmse_before"]


def test_emps_report_files(emps):
    out, report, _ = emps
    on_disk = json.loads((out / "diagnosis.json").read_text())
    for key in ("cause", "effects", "rmse_before", "rmse_after", "gain", "position_rmse_before", "position_rmse_after"):
        assert key in on_disk
    for e in on_disk["effects"]:
        assert {"name", "params", "significant", "rmse_before", "rmse_after", "gain"} <= set(e)
    with open(out / "residual.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 24841 and {"t", "residual_before", "residual_after"} <= set(rows[0])
    extended = read_model(out / "extended_model.toml")
    assert {"coulomb", "offset"} <= set(extended["effects"])
    assert extended["plant"]["coulomb"] == pytest.approx(report["model_after"]["coulomb"])
    assert "coulomb" in (out / "summary.txt").read_text()
    umask = os.umask(0)
    os.umask(umask)
    assert (out / "diagnosis.json").stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would make it
    for png in ("simulation.png", "residual.png", "controller_residual.png"):
        assert (out / png).stat().st_size > 10_000


def test_the_progress_total_is_known_before_the_start_and_reached_exactly(emps):
    from tuning.diagnose.run import total_steps

    _, report, steps = emps  # both rounds searched, files and plots written
    assert steps.total() == total_steps(2) and steps.calls[-1] == ("written", STAGE_STEPS)
    assert {t for t, _ in steps.calls if t.startswith("round")} >= {
        f"round {i + 1}: {row['name']}" for i, rnd in enumerate(report["rounds"]) for row in rnd}
    # a search that stops at the noise floor after one effect gives the rounds it skips at once
    _, offset = _case("offset")
    assert len(offset["rounds"]) < dg.MAX_EFFECTS
    assert STEPS["offset"].total() == dg.progress_steps()
    assert ("search done", STAGE_STEPS * (dg.MAX_EFFECTS - len(offset["rounds"]))) in STEPS["offset"].calls


def _log(case, **changes):
    return case.log._replace(**changes)


def test_bad_logs_are_refused_with_the_reason():
    case, _ = _case("none")
    model = check_model(case.model)
    with pytest.raises(ValueError, match="sampling period"):
        dg.diagnose(_log(case, t=case.log.t * 2, Ts=case.log.Ts * 2), model)
    with pytest.raises(ValueError, match="ms instead of s"):
        dg.check_log_against_model(_log(case, Ts=case.log.Ts * 1000), model)
    with pytest.raises(ValueError, match="encoder grid"):
        dg.diagnose(_log(case, x=case.log.x * 1000 + 1.3e-7), model)
    with pytest.raises(ValueError, match="u_max"):
        dg.diagnose(_log(case, u=case.log.u * 100), model)
    still = Log(case.log.t, np.zeros_like(case.log.x), case.log.u, None, case.log.x_ref, case.log.Ts, {})
    with pytest.raises(ValueError, match="nothing to diagnose"):
        dg.diagnose(still, model)
    # positions logged in mm sit on the same grid; the mass they imply does not fit the model
    with pytest.raises(ValueError, match=r"imply a mass of .* 0.001\d*x the model's .*positions in mm instead of m"):
        dg.diagnose(_log(case, x=case.log.x * 1000, x_ref=case.log.x_ref * 1000), model)
    with pytest.raises(ValueError, match="negative mass.*sign of u"):
        dg.diagnose(_log(case, u=-case.log.u), model)


def test_bad_models_and_settings_are_refused():
    case, _ = _case("none")
    model = check_model(case.model)
    with pytest.raises(ValueError, match="unknown effect"):
        dg.diagnose(case.log, {**model, "effects": {"backlash": {"size": 1.0}}})
    with pytest.raises(ValueError, match="min_gain"):
        dg.diagnose(case.log, model, min_gain=1.5)


def test_cli_diagnose_needs_a_model_for_a_log_file(tmp_path, capsys):
    from tuning.cli import main

    assert main(["diagnose", str(tmp_path / "log.npz"), "--out", str(tmp_path / "out")]) == 2
    assert "--model" in capsys.readouterr().err


def test_cli_diagnose_and_bench_end_to_end(tmp_path, capsys):
    from tuning.cli import main
    from lae_jax.diagnosis.synthetic import write_case

    log_path, model_path = write_case(hidden_case(SEED, "offset"), tmp_path / "case")
    assert main(["diagnose", str(log_path), "--model", str(model_path), "--out", str(tmp_path / "d"), "--quiet"]) == 0
    assert json.loads((tmp_path / "d" / "diagnosis.json").read_text())["cause"] == "offset"
    assert "offset" in capsys.readouterr().out
    assert main(["diagnose-bench", "--seeds", "1", "--effects", "none", "--out", str(tmp_path / "b"), "--quiet"]) == 0
    bench = json.loads((tmp_path / "b" / "bench.json").read_text())
    assert bench["summary"]["none_logs"] == 1 and bench["summary"]["false_alarm_rate"] == 0.0
    assert main(["diagnose-bench", "--effects", "backlash", "--out", str(tmp_path / "c"), "--quiet"]) == 2


def test_a_log_without_a_controller_is_diagnosed_open_loop_over_restarted_windows():
    case, _ = _case("offset")
    model = {k: v for k, v in check_model(case.model).items() if k != "controller"}
    report = dg.diagnose(case.log._replace(x_ref=None), model)
    assert report["cause"] == "offset" and report["simulation"] == "open_loop_windows"
    assert not report["settings"]["controller_residual"]
    assert report["position_rmse_after"] < report["position_rmse_before"]


def test_bench_refuses_no_seeds_and_unknown_effects(tmp_path):
    from tuning.diagnose.bench import bench

    with pytest.raises(ValueError, match="at least one seed"):
        bench(tmp_path, seeds=[], progress=False)
    with pytest.raises(ValueError, match="unknown effect"):
        bench(tmp_path, seeds=[0], effects=("none", "backlash"), progress=False)


def test_a_second_record_cross_validates_the_extended_model():
    from lae_jax.diagnosis.synthetic import case_with_truth

    case, _ = _case("offset")
    second = case_with_truth(SEED + 1, "offset", case.truth, 6.0).log  # the same rig on another reference
    model = check_model(case.model)
    steps = Steps()
    report = dg.diagnose(case.log, model, seed=SEED, max_effects=1, validation_log=second, progress=steps)
    assert steps.total() == dg.progress_steps(1, validation=True)
    cv = report["cross_validation"]
    assert report["cause"] == "offset"
    assert cv["rmse_after"] < 0.2 * cv["rmse_before"] and cv["gain"] == pytest.approx(1 - cv["rmse_after"] / cv["rmse_before"])
    assert "Cross-validation on the second record" in report["summary"]
    with pytest.raises(ValueError, match="validation log"):
        dg.diagnose(case.log, model, max_effects=1, validation_log=_log(case, t=case.log.t * 2, Ts=case.log.Ts * 2))


def test_with_no_effect_searched_the_residual_is_reported_without_a_verdict_of_fit():
    case = hidden_case(SEED, "coulomb", 4.0)  # a Coulomb force the nominal model lacks
    steps = Steps()
    report = dg.diagnose(case.log, check_model(case.model), seed=SEED, max_effects=0,
                         parameter_tolerance=PARAMETER_TOLERANCE, progress=steps)
    assert steps.total() == dg.progress_steps(0)
    assert report["verdict"] == "not_searched" and report["effects"] == []
    floor = report["noise_floor"]
    assert floor["ratio"] > floor["factor"]  # the left-out force is far above the floor, and it is said
    assert "NO EFFECT SEARCHED" in report["summary"] and f"{floor['ratio']:.1f}x the noise" in report["summary"]
    for claim in ("explains the log", "No new effect of the vocabulary"):
        assert claim not in report["summary"], report["summary"]


def test_the_residual_plot_correlates_by_fft_and_thins_long_clouds():
    from tuning.diagnose.plots import cross_correlation, thinned

    rng = np.random.default_rng(3)
    r, u = rng.normal(size=501) + 0.3, np.cumsum(rng.normal(size=501))
    lags = np.arange(-40, 41)
    r0, u0 = (r - r.mean()) / r.std(), (u - u.mean()) / u.std()
    direct = np.correlate(r0, u0, "full")[r.size - 1 + lags] / r.size  # the quadratic definition
    np.testing.assert_allclose(cross_correlation(r, u, lags), direct, rtol=1e-9, atol=1e-12)
    index = np.arange(300_000)
    kept = thinned(index, 50_000)
    assert kept.size <= 50_000 and kept[0] == 0 and np.all(np.diff(kept) == 6)
    assert thinned(index[:10], 50_000).tolist() == list(range(10))


@pytest.mark.parametrize("effect, shown", [
    ("cogging", [r"amplitude = [-\d.e]+ N", r"period = [\d.e-]+ m", r"phase = [-\d.e]+ rad"]),
    ("encoder_cyclic", [r"amplitude = [-\d.e]+ m,", r"period = [\d.e-]+ m"]),
    ("input_delay", [r"delay = [\d.e-]+ s"]),
])
def test_the_summary_gives_every_fitted_parameter_with_its_unit_and_the_whole_record_refit(effect, shown):
    import re

    _, report = _case(effect)
    text = report["summary"]
    for pattern in shown:
        assert re.search(pattern, text), (pattern, text)
    assert re.search(r"Model after: +mass [\d.e+-]+ kg, viscous [\d.e+-]+ N s/m", text), text
    assert "Whole-record refit" in text
