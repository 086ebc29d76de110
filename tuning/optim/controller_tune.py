"""``lae-tune tune --tune-controller``: the run after the open-loop stage, with the controller stage.

The estimation LAE is the open-loop stage's (:mod:`tuning.optim.tune`); the controller gains, Ka and
the loop LAE come from :func:`tuning.optim.controller_stage.controller_stage` instead of the Ka
stage.  Everything is re-evaluated with the hard quantiser on held-out work: the open loop by
:func:`tuning.optim.evaluate.evaluate`, the closed loop of the tuned controller beside the rig's
own on the same held-out plant draws (:func:`tuning.optim.controller_stage.held_out_targets`),
and ``report.json`` states both targets of docs/tuning.md with numbers, met or not.
"""
from __future__ import annotations

import time
from pathlib import Path

import jax

from lae_jax.devices import device_report
from lae_jax.io.atomic import write_json_atomic

from tuning.progress import stage_bar
from tuning.optim import blend_stage as bs
from tuning.optim import controller_stage as cs
from tuning.optim import objectives as obj
from tuning.optim.evaluate import evaluate
from tuning.optim.gainsfile import make_gains, write_gains
from tuning.optim.search import cross_entropy_plan, describe
from tuning.optim.space import PAPER, TunableGains

MAPPING = "pole_matched"


def tune_controller_run(out_dir, estimator: str, setup, best, ol_stage: dict, seed: int, n_periods: int,
                        n_plants: int, budget: int, grad_steps: int, eval_profiles: int, eval_plants: int,
                        progress: bool, started: float, bounds=None, settings=None, exported: str | None = None,
                        training=None, validation=None, held_out=None, blend=None) -> dict:
    """Controller stage, held-out evaluation and export; write the files of ``lae-tune tune``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder.
    estimator : {"lae", "combined"}
        Estimator of the open-loop stage.
    setup : lae_jax.rig_setup.RigSetup
        The rig (its controller is the nominal one).
    best : array [5]
        The open-loop stage's best unconstrained point (the estimation gains).
    ol_stage : dict
        The open-loop stage's report.
    seed : int
        Run seed (the training plants use the tuning key; the held-out ones never do).
    n_periods : int
        Periods per held-out profile.
    n_plants : int
        Training plant draws.
    budget : int
        Random-search candidates of the controller stage (the cross-entropy method gets as many).
    grad_steps : int
        Gradient steps of its refinement.
    eval_profiles, eval_plants : int
        Size of the held-out evaluation.
    progress : bool
        Show the progress bars of stages 3 and 4 of ``tune`` (controller stage, held-out evaluation).
    started : float
        ``time.perf_counter()`` at the start of the run.
    bounds : dict, optional
        Bounds of the estimator's search space (:func:`tuning.optim.space.bounds_for`).
    settings : dict, optional
        Run settings to record in ``report.json``.
    exported : {"lae", "combined"}, optional
        The estimator the validation stage chose to export (default ``estimator``).
    training, validation : optional
        The open-loop training set and the validation :class:`lae_jax.motion_kinds.KindSet`: with
        both, ``report.json`` gets the generalisation report (training, validation, test suite).
    held_out : tuple, optional
        ``(EstimationSet, label)`` of the user's held-out windows (``--motion``), which replace
        the held-out family in the open-loop evaluation.
    blend : dict, optional
        The blend's values where validation chose it over the M/T design
        (:mod:`tuning.optim.blend_stage`): the reported estimator.

    Returns
    -------
    dict
        The report.
    """
    from tuning.optim.export import write_header
    from tuning.optim.tune import _plots, same_design

    out_dir = Path(out_dir)
    estimator = exported or estimator  # what validation chose: the combined rule only where it earns its place
    _, k_plants = jax.random.split(jax.random.PRNGKey(seed))
    draws = obj.draw_plants(k_plants, n_plants, setup.spec, nominal=setup.rig, spread=setup.spread)
    problem = cs.setup_problem(setup, draws, MAPPING)
    population = 32  # at most: a small budget gets smaller generations (cross_entropy_plan)
    iterations, size = cross_entropy_plan(budget, population)
    bar = stage_bar("tune", 3, 4, "controller stage", budget + iterations * size + grad_steps, not progress)
    chosen, stage = cs.controller_stage(problem, seed, budget, population, grad_steps, progress=bar)
    bar.close()
    tuned = TunableGains(**describe(best, bounds))._replace(Ka=float(chosen.controller.Ka))
    if estimator == "lae":
        tuned = tuned._replace(vmin=PAPER.vmin, C=PAPER.C)
    design, design_gains = estimator, tuned  # the M/T design; the reported estimator may be the blend
    estimator, tuned = bs.reported(design, design_gains, blend)
    loop = tuned._replace(wb_hz=chosen.wb_hz, zeta=chosen.zeta)
    loop_lae = None if same_design(loop, tuned) else (float(chosen.wb_hz), float(chosen.zeta))
    held = evaluate(tuned, estimator, seed, eval_profiles, n_periods, eval_plants, MAPPING, progress,
                    setup.spec, loop_lae=loop_lae, setup=setup, desc="tune 4/4: held-out evaluation", held_out=held_out,
                    blend=blend)
    comparison = cs.held_out_targets(setup, chosen, seed, eval_plants, MAPPING)
    cs.merge_held_out(held, comparison)
    report = {
        "estimator": estimator,
        "lae_design": design,
        "target": "both",
        "tune_controller": True,
        "tuned": {k: float(v) for k, v in tuned._asdict().items()},
        "paper": {k: float(v) for k, v in obj.baseline_gains(setup)._asdict().items()},
        "controller": cs.describe(chosen),
        "loop_lae": {"wb_hz": float(chosen.wb_hz), "zeta": float(chosen.zeta), "Ka": float(tuned.Ka),
                     "separate": loop_lae is not None, "origin": "controller_stage"},
        "setup": {**(settings or {}), "seed": seed, "n_plants": n_plants, "budget": budget, "grad_steps": grad_steps,
                  "mapping": MAPPING, "rig_setup": setup.describe()},
        "open_loop_stage": ol_stage,
        "controller_stage": stage,
        "held_out": held,
        "targets": {**comparison["targets"], "n_plants": comparison["n_plants"],
                    "enough_plants": comparison["enough_plants"]},
        "devices": device_report(),
        "seconds": time.perf_counter() - started,
    }
    if training is not None and validation is not None:
        report["generalisation"] = bs.run_generalisation(design_gains, design, blend, training, validation, setup.spec,
                                                         seed, setup.vmax, MAPPING, bounds,
                                                         ol_stage.get("blend", {}).get("noise_gain"))
    gains = make_gains(
        estimator, setup.spec, tuned.wb_hz, tuned.zeta, tuned.vmin, tuned.C, tuned.Ka, mapping=MAPPING,
        controller=chosen.controller, law=setup.law,
        loop_wb_hz=None if loop_lae is None else loop_lae[0], loop_zeta=None if loop_lae is None else loop_lae[1],
        blend=blend,
        provenance={"seed": seed, "target": "both", "tune_controller": True,
                    "objective": {"open_loop": ol_stage["objective"], "closed_loop": stage["objective"]},
                    "metrics": {"held_out_ratios": held["ratios"],
                                "held_out_pooled_rms": held["tuned"]["open_loop"]["pooled"],
                                "held_out_stop_region_ms": held["tuned"]["closed_loop"]["stop_region_ms"],
                                "targets": comparison["targets"]}},
    )
    write_gains(out_dir / "gains.json", gains)
    write_header(out_dir / "lae_gains.h", {**gains, "stale_bound": True})
    write_json_atomic(out_dir / "report.json", report)
    _plots(out_dir, report, held, setup.spec, estimator, tuned, seed, setup.vmax,
           held_data=None if held_out is None else held_out[0], held_shape=(eval_profiles, n_periods), blend=blend)
    return report
