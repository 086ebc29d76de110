"""The controller stage of ``lae-tune tune --tune-controller`` (tuning.optim.controller_stage)."""
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.control.law import PAPER_LAW, ControllerLaw, PDPosition
from lae_jax.control.linear import margins
from lae_jax.control.loop import EstimatorGains, LoopConfig, closed_loop
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import encoder_spec
from lae_jax.plant.axis import plant_params
from lae_jax.plant.rig import Reference, paper_controller, paper_rig
from lae_jax.rig_setup import controller_kind
from tuning.optim import controller_stage as cs
from tuning.optim import objectives as obj

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SPEC = encoder_spec()


def _short_problem(n_plants=2):
    """One reversal after the 2 s settling time in 2.3 s (the calibration profile takes 4 s)."""
    t = jnp.arange(5750) * SPEC.Ts
    w = 2 * np.pi / (4 * 2.1)
    ref = Reference(t, 0.04 * jnp.cos(w * t), -0.04 * w * jnp.sin(w * t))
    draws = obj.draw_plants(jax.random.PRNGKey(3), n_plants, SPEC)
    return cs.ControllerProblem(SPEC, paper_rig(), paper_controller(25.0), (50.0, 0.707), PAPER_LAW, draws, ref, chunk=4)


def test_unknown_controller_kind_is_refused():
    with pytest.raises(ValueError, match="PIVelocity or PDPosition"):
        controller_kind(obj.TunableGains(50.0, 0.7, 1e-3, 0.05, 25.0))
    problem = _short_problem()._replace(nominal=(60.0, 2000.0, 25.0, 10.0))
    with pytest.raises(ValueError, match="PIVelocity or PDPosition"):
        cs.controller_stage(problem, budget=4, population=4, grad_steps=0)
    with pytest.raises(ValueError, match="controller.kv must be finite and > 0"):
        cs.decode(jnp.zeros(5), PDPosition(kp=30.0, kv=0.0))


@pytest.mark.parametrize("nominal", [paper_controller(25.0), PDPosition(kp=40.0, kv=150.0, Ka=5.0, u_max=10.0)])
def test_decode_stays_in_the_bounds_and_encode_inverts_it(nominal):
    theta = jax.random.normal(jax.random.PRNGKey(0), (200, 5)) * 20
    c = cs.decode(theta, nominal)
    for name in cs.KIND_GAINS[cs.controller_kind(nominal)]:
        ratio = np.asarray(getattr(c.controller, name)) / getattr(nominal, name)
        assert np.all((ratio >= cs.GAIN_RATIO[0] * (1 - 1e-12)) & (ratio <= cs.GAIN_RATIO[1] * (1 + 1e-12)))
    assert np.all((np.asarray(c.controller.Ka) >= 0) & (np.asarray(c.controller.Ka) <= cs.KA_RANGE[1]))
    assert np.all(np.asarray(c.controller.u_max) == nominal.u_max)
    one = cs.decode(jnp.asarray([0.3, -1.2, 0.5, 0.1, -0.4]), nominal)
    back = cs.decode(jnp.asarray(cs.encode(one, nominal)), nominal)
    numbers = lambda c: {k: v for k, v in cs.describe(c).items() if k != "kind"}  # noqa: E731
    assert numbers(back) == pytest.approx(numbers(one), rel=1e-9)


def test_pd_margins_predict_the_simulated_loop():
    """The PD loop's linearised gain margin, on either difference, bounds the kv the simulated loop survives."""
    plant = plant_params(0.05, 2.0, 0.2)  # a light mover: near its critical kv a count of noise is far from saturating u
    g = lae_gains(50.0, 0.707, SPEC.Ts)
    for velocity in ("central", "backward"):
        law = ControllerLaw(velocity, "reference")
        m = lambda kv: margins(plant, PDPosition(30.0, kv, 0.0, 10.0), float(g.KD1), float(g.KD2), SPEC.Ts,  # noqa: E731
                               velocity=velocity)
        lo, hi = 10.0, 1e5  # bisection on the linear model's stability
        assert m(lo).stable and not m(hi).stable
        for _ in range(40):
            mid = np.sqrt(lo * hi)
            lo, hi = (mid, hi) if m(mid).stable else (lo, mid)
        for kv, stable in ((0.7 * lo, True), (1.4 * lo, False)):
            assert m(kv).stable == stable
            r = closed_loop(jnp.full(2500, 0.01), jnp.zeros(2500), plant, PDPosition(30.0, kv, 0.0, 10.0),
                            EstimatorGains(g), SPEC, config=LoopConfig(law=law))
            saturating = float(jnp.mean(r.saturated[-1000:])) > 0.05
            assert saturating == (not stable), (velocity, kv)
            if stable:  # and the stable loop tracks the ramp
                assert abs(float(r.v[-1]) - 0.01) < 2e-3


def test_infeasible_candidates_rank_behind_feasible_ones():
    scores = {"stop_region_ms": np.array([6.0, 7.0]), "rms_velocity_error": np.array([1e-4, 1e-4]),
              "ripple_rms_v": np.array([0.1, 0.1]), "saturation_fraction": np.zeros(2)}
    good = margins(paper_rig(), paper_controller(0.0), 1.0, 1.0, SPEC.Ts)
    feasible, v = cs.constrained_objective(scores, good, rms_cap=2e-4)
    assert not any(v.values()) and feasible == pytest.approx(np.percentile([6.0, 7.0], 95))
    fast_but_sloppy = {**scores, "stop_region_ms": np.array([1.0, 1.0])}
    value, v = cs.constrained_objective(fast_but_sloppy, good, rms_cap=0.99e-4)
    assert v["rms_velocity_error"] > 0 and value > cs.INFEASIBLE > feasible
    none = {**scores, "stop_region_ms": np.array([np.nan, np.nan])}
    assert cs.constrained_objective(none, good, 2e-4)[0] == np.inf


def test_refinement_is_kept_only_when_the_hard_objective_improves():
    problem = _short_problem()
    start = cs.nominal_theta(problem)
    # a surrogate that pulls Kp up: the run moves, but what is kept depends on the hard objective only
    pull = lambda th, t: (th[0] - 2.0) ** 2  # noqa: E731
    never = cs.refine(problem, start, -np.inf, 1.0, 2, surrogate=pull)
    assert not never["kept"] and np.array_equal(never["theta"], start) and never["value"] == -np.inf
    hard_start = cs.score_candidates(problem, start[None], 1.0)[0][0]
    always = cs.refine(problem, start, np.inf, 1.0, 2, surrogate=pull)
    assert always["kept"] and always["value"] == pytest.approx(min(h[2] for h in always["history"]))
    assert always["value"] <= hard_start
    moved = cs.refine(problem, start, hard_start, 1.0, 2, surrogate=pull)
    assert moved["kept"] == (moved["best_objective"] < hard_start)
    if not moved["kept"]:
        assert np.array_equal(moved["theta"], start)


def test_stage_is_never_worse_than_the_nominal_controller():
    problem = _short_problem()
    chosen, stage = cs.controller_stage(problem, seed=0, budget=4, population=4, grad_steps=0)
    assert stage["tuned"]["objective"] <= stage["nominal"]["objective"]
    assert stage["rms_velocity_cap"] == stage["nominal"]["rms_velocity_error_mean"]
    if stage["tuned"]["feasible"]:
        assert stage["tuned"]["rms_velocity_error_mean"] <= stage["rms_velocity_cap"]
    assert cs.controller_kind(chosen.controller) == "pi_velocity"


def test_tune_controller_end_to_end_small(tmp_path):
    from tuning.cli import main
    from tuning.optim.gainsfile import read_gains

    args = ["tune", "--tune-controller", "--out", str(tmp_path), "--quiet", "--profiles", "3", "--duration", "0.2",
            "--budget", "8", "--grad-steps", "2", "--plants", "2", "--ka-steps", "1", "--eval-profiles", "3",
            "--eval-plants", "3"]
    assert main(args) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    gains = read_gains(tmp_path / "gains.json")
    ctrl = report["controller"]
    block = gains["controller"]
    assert block["kind"] == ctrl["kind"] == "pi_velocity"
    assert (block["Kp"], block["Ki"], gains["Ka"]) == pytest.approx((ctrl["Kp"], ctrl["Ki"], ctrl["Ka"]), rel=1e-12)
    header = (tmp_path / "lae_gains.h").read_text()
    assert re.search(rf"#define LAE_KP +{re.escape(repr(block['Kp']))}\n", header)
    held = report["held_out"]
    # the held-out closed loop is the tuned controller's, beside the paper's on the same draws
    assert held["tuned"]["closed_loop"]["controller"]["Kp"] == pytest.approx(ctrl["Kp"])
    assert held["paper"]["closed_loop"]["stop_region_ms"]["p95"] == pytest.approx(
        report["targets"]["stop_region_p95"]["nominal_ms"], rel=1e-12)
    t = report["targets"]
    assert t["n_plants"] == 3 and t["enough_plants"] is False
    for key in ("stop_region_p95", "rms_velocity_error"):
        assert t[key]["met"] == (t[key]["ratio"] <= float(t[key]["target"].split()[-1]))


def test_tune_controller_refusals_and_its_eval_default(tmp_path):
    from tuning.cli import _eval_plants, build_parser, main
    from tuning.optim.tune import tune

    with pytest.raises(SystemExit):
        main(["tune", "--tune-controller", "--estimator", "nd", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["tune", "--tune-controller", "--target", "loop", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="tune_controller needs estimator"):
        tune(tmp_path, estimator="nd", tune_controller=True)
    parser = build_parser()
    assert _eval_plants(parser.parse_args(["tune", "--tune-controller"])) == cs.TARGET_PLANTS == 128
    assert _eval_plants(parser.parse_args(["tune"])) == 32
    assert _eval_plants(parser.parse_args(["tune", "--tune-controller", "--eval-plants", "5"])) == 5
    assert not any(tmp_path.iterdir())  # nothing written
