"""``diagnose``: what a rig model gets wrong on a measured log, why, and the gain of fixing it.

1. The log is checked against the model (:mod:`lae_jax.diagnosis.checks`).
2. The nominal model's force residual is computed from zero-phase velocity and acceleration
   estimates (:mod:`lae_jax.diagnosis.identify`); for a closed-loop log the controller law gives a
   second residual, ``Kf (u_logged - u_law)``, read first by one rule
   (:mod:`lae_jax.diagnosis.command`): a disturbance, or wrong gains, velocity or controller (then
   ``input_disturbance`` is no cause).
3. The plain refit of the nominal parameters is the baseline; the greedy search
   (:mod:`lae_jax.diagnosis.search`) adds the effects whose held-out residual reduction against it
   is significant (:mod:`lae_jax.diagnosis.significance`).  The ``cause`` is the first kept effect,
   else a nominal parameter changed beyond the tolerance, else ``none``.
4. The final residual is compared with the noise floor of the log (:mod:`lae_jax.diagnosis.floor`):
   ``explained`` or ``unexplained``.
5. Both models are re-simulated (:mod:`lae_jax.diagnosis.resimulate`) and the gain reported.

Nothing is written here; ``lae-tune diagnose`` writes the report files.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from lae_jax.diagnosis import command
from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import lowspeed
from lae_jax.diagnosis.checks import check_log_against_model, check_units
from lae_jax.diagnosis.floor import UNEXPLAINED_FACTOR, residual_shape, verdict
from lae_jax.diagnosis.resimulate import controller_of, controller_output, reference_of, resimulate
from lae_jax.diagnosis.search import (EFFECT_PARAMS, MAX_EFFECTS, MIN_GAIN, PARAMETER_TOLERANCE, STAGE_STEPS, cause_params,
                                      search)
from lae_jax.diagnosis.significance import BLOCK_S, BOOTSTRAP
from lae_jax.diagnosis.summary import summary_text
from lae_jax.io.model_file import model_tables, rig_model
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs


class Diagnosis(NamedTuple):
    """A diagnosis with what its report files and plots are made of.

    Attributes
    ----------
    report : dict
        Content of ``diagnosis.json`` (see :func:`diagnose`).
    prep : Prepared
        Estimates and sample masks of the log.
    before, after : Fit
        The nominal and the extended model's fits.
    x_before, x_after : numpy.ndarray [T]
        Their re-simulated measured positions.
    extended : dict
        Model-file tables of the extended model (the kept effects added).
    """

    report: dict
    prep: idf.Prepared
    before: idf.Fit
    after: idf.Fit
    x_before: np.ndarray
    x_after: np.ndarray
    extended: dict


def plant_summary(rig: ef.RigModel) -> dict:
    """The nominal parameters of a rig model as floats (``model_before`` / ``model_after``).

    Parameters
    ----------
    rig : RigModel

    Returns
    -------
    dict
        ``mass``, ``viscous``, ``coulomb``, ``offset``.
    """
    return {"mass": float(rig.mass), "viscous": float(rig.viscous), "coulomb": float(rig.coulomb),
            "offset": float(rig.offset)}


def _prepared(log, model: dict, cutoff_hz: float) -> idf.Prepared:
    controller = controller_of(model)
    u_max = math.inf if controller is None else controller.u_max
    return idf.prepare(log.t, log.x, log.u, log.Ts, u_law=controller_output(log, model), cutoff_hz=cutoff_hz,
                       u_max=u_max)


def _controller_residual_after(analysis, log, prep: idf.Prepared) -> idf.Prepared:
    """The controller residual the search sees, once the logged command has been read.

    After wrong gains or a wrong velocity the residual is taken against the refitted law (what the
    drive runs), so that it does not swamp the force residual; when no reading of the model's
    controller makes the logged u, there is no controller residual at all.
    """
    if analysis is None or analysis.verdict in ("consistent", "disturbance"):
        return prep
    if analysis.verdict == "controller_mismatch":
        none = np.zeros_like(np.asarray(prep.train_u, bool))
        return prep._replace(u_law=None, train_u=none, held_u=none)
    gains, law = command.refitted_controller(analysis)
    ref = reference_of(log, gains)
    u_law = np.asarray(rs.controller_law(gains, log.x, ref, log.Ts, gains.u_max, law))
    return prep._replace(u_law=u_law)


def _add_low_speed_hump(found: dict, hump: ef.RigModel, prep: idf.Prepared, evidence: dict, n_kept: int):
    """Keep a Stribeck hump that the force residual missed but the held-out reversals confirm.

    The hump is entered as the last kept effect (named after the search's effects, before the
    changed nominal parameters); its test is the reversal windows' ratio, not the force residual,
    which leaves the slow samples out."""
    base = found["final"]
    fit = idf.evaluate(prep, hump)
    found["effects"].append({"name": "stribeck", "params": EFFECT_PARAMS["stribeck"](hump), "significant": True,
                             "rig": hump, "rmse_before": base.rmse_held, "rmse_after": fit.rmse_held,
                             "gain": 1.0 - fit.rmse_held / base.rmse_held, "ratio_ci95": list(evidence["ratio_ci95"]),
                             "test": "low_speed_reversals"})
    found["named"].insert(n_kept, "stribeck")
    found["final"] = fit


def cross_validation(log, model: dict, nominal: ef.RigModel, extended: ef.RigModel, cutoff_hz: float) -> dict:
    """Force residual of the nominal and the extended model on a second record, nothing refitted.

    Parameters
    ----------
    log : Log
        A record the diagnosis did not see (checked against ``model``).
    model : dict
        The model tables (controller, encoder, sampling).
    nominal, extended : RigModel
        The model as given and the diagnosed one.
    cutoff_hz : float

    Returns
    -------
    dict
        ``rmse_before``, ``rmse_after`` (N, RMS over every usable sample of the record) and ``gain``.
    """
    prep = _prepared(log, model, cutoff_hz)
    prep = prep._replace(held=prep.train | prep.held, held_u=prep.train_u | prep.held_u)
    before, after = idf.evaluate(prep, nominal).rmse_held, idf.evaluate(prep, extended).rmse_held
    return {"rmse_before": before, "rmse_after": after, "gain": 1.0 - after / before, "samples": int(prep.held.sum())}


def progress_steps(max_effects: int = MAX_EFFECTS, validation: bool = False) -> int:
    """Steps a diagnosis reports to its ``progress`` callback: the whole bar, known before it starts.

    Parameters
    ----------
    max_effects : int
    validation : bool
        Whether a validation log is given.

    Returns
    -------
    int
        :data:`~lae_jax.diagnosis.search.STAGE_STEPS` for the refit, each search round, the
        low-speed evidence and whole-record refit, the re-simulation, the report and the validation log.
    """
    return STAGE_STEPS * (1 + max_effects + 3 + bool(validation))


def run_diagnosis(log, model: dict, cutoff_hz: float = idf.CUTOFF_HZ, min_gain: float = MIN_GAIN,
                  max_effects: int = MAX_EFFECTS, seed: int = 0, progress=None,
                  parameter_tolerance: float = PARAMETER_TOLERANCE, validation_log=None) -> Diagnosis:
    """Diagnose a log against a model, keeping the fits and re-simulations.

    Parameters
    ----------
    log, model, cutoff_hz, min_gain, max_effects, seed, progress, parameter_tolerance, validation_log
        As in :func:`diagnose`.

    Returns
    -------
    Diagnosis
    """
    progress = progress or (lambda text, steps: None)
    progress("estimates and the controller's law", 0)
    check_log_against_model(log, model)
    if validation_log is not None:
        check_log_against_model(validation_log, model, "validation log")
    rig = rig_model(model)
    prep = _prepared(log, model, cutoff_hz)
    check_units(prep, model)
    analysis = command.analyse_command(log, model, prep)
    prep = _controller_residual_after(analysis, log, prep)
    exclude = () if command.disturbance_allowed(analysis) else ("input_disturbance",)
    found = search(prep, rig, min_gain, max_effects, seed=seed, progress=progress,
                   parameter_tolerance=parameter_tolerance, exclude=exclude,
                   resolution=float(model["encoder"]["resolution"]))
    kept = [e["name"] for e in found["effects"] if e["significant"]]
    progress("reversals and stops", 0)
    low, hump = lowspeed.low_speed_report(log, model, prep, rig, found["final"].rig, min_gain, seed,
                                          fit_hump=len(kept) < max_effects and ef.has_effect(found["final"].rig, "coulomb"))
    if hump is not None:
        _add_low_speed_hump(found, hump, prep, low["stribeck_lowspeed"], len(kept))
        kept.append("stribeck")
    progress("whole-record refit", STAGE_STEPS)
    before, final = found["before"], found["final"]
    named = found["named"]
    rejected = [e["name"] for e in found["effects"] if not e["significant"]]
    judged = verdict(prep, final, float(model["encoder"]["resolution"]), rejected[0] if rejected else None, seed)
    if max_effects == 0:  # nothing was searched: the residual and its floor are reported, no verdict of fit
        judged = {**judged, "verdict": "not_searched", "shape": judged.get("shape") or residual_shape(prep, final)}
    # each step's model refitted on every usable sample (to compare with a published model)
    everything = prep._replace(train=prep.train | prep.held, train_u=prep.train_u | prep.held_u)
    whole = []
    for e in found["effects"]:
        if e["significant"]:
            f = idf.fit(everything, e["rig"])
            whole.append({"effects": [w["name"] for w in found["effects"][:len(whole) + 1]], **plant_summary(f.rig),
                          **EFFECT_PARAMS[e["name"]](f.rig)})
    progress("re-simulation", STAGE_STEPS)
    x_before, mode = resimulate(log, model, rig, prep)
    x_after, _ = resimulate(log, model, final.rig, prep)
    progress("report", STAGE_STEPS)
    held = np.arange(log.t.shape[0]) >= int(round(idf.TRAIN_FRACTION * log.t.shape[0]))
    pos = lambda xs: float(np.sqrt(np.mean((xs - log.x)[held] ** 2)))  # noqa: E731
    report = {
        "cause": named[0] if named else "none",
        "cause_params": cause_params(named[0], found) if named else {},
        "named": named,
        "verdict": judged["verdict"],
        "noise_floor": judged,
        "refit": {"significant": found["refit_significant"], "rmse_held": found["refit"].rmse_held,
                  "ratio_ci95": found["refit_ratio_ci95"]},
        "changed_parameters": found["changed"],
        "controller": None if analysis is None else command.analysis_report(analysis),
        "observable_periods": idf.observable_report(prep),
        "low_speed": low,
        "effects": [{k: v for k, v in e.items() if k != "rig"} for e in found["effects"]],
        "rmse_before": before.rmse_held,
        "rmse_after": final.rmse_held,
        "gain": 1.0 - final.rmse_held / before.rmse_held,
        "position_rmse_before": pos(x_before),
        "position_rmse_after": pos(x_after),
        "simulation": mode,
        "model_before": plant_summary(rig),
        "model_after": plant_summary(final.rig),
        "whole_record_fits": whole,
        "settings": {"cutoff_hz": cutoff_hz, "min_gain": min_gain, "parameter_tolerance": parameter_tolerance,
                     "unexplained_factor": UNEXPLAINED_FACTOR, "train_fraction": idf.TRAIN_FRACTION,
                     "bootstrap": BOOTSTRAP, "block_s": BLOCK_S, "moving_fraction": idf.MOVING_FRACTION,
                     "controller_residual": prep.u_law is not None},
        "rounds": found["rounds"],
        "units": {"rmse": "N (held-out block, the last 30 % of the log)", "position_rmse": "m"},
    }
    if validation_log is not None:
        report["cross_validation"] = cross_validation(validation_log, model, rig, final.rig, cutoff_hz)
        progress("validation log", STAGE_STEPS)
    report["summary"] = summary_text(report)
    return Diagnosis(report, prep, before, final, x_before, x_after, model_tables(final.rig, model, kept))


def diagnose(log, model: dict, cutoff_hz: float = idf.CUTOFF_HZ, min_gain: float = MIN_GAIN,
             max_effects: int = MAX_EFFECTS, seed: int = 0, progress=None,
             parameter_tolerance: float = PARAMETER_TOLERANCE, validation_log=None) -> dict:
    """Diagnose a log against a model: the report, without writing files.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
        Measured record.
    model : dict
        Checked model tables (:func:`lae_jax.io.model_file.read_model`).
    cutoff_hz : float
        Low-pass cut-off of the estimates.
    min_gain : float
        Significance threshold (see :func:`lae_jax.diagnosis.search.search`).
    max_effects : int
        Most effects added.
    seed : int
        Bootstrap seed.
    progress : callable, optional
        ``progress(text, steps)`` after each piece of work, :func:`progress_steps` steps in all.
    parameter_tolerance : float
        Relative change of a nominal parameter beyond which it is named as a cause; smaller
        significant changes are listed in ``changed_parameters`` only.
    validation_log : Log, optional
        A second record of the same rig: the report's ``cross_validation`` gives the nominal and the
        extended model's force residual on it (:func:`cross_validation`).

    Returns
    -------
    dict
        Content of ``diagnosis.json``: ``cause``, ``cause_params``, ``named``, ``verdict``,
        ``noise_floor``, ``refit``, ``changed_parameters``, ``effects``, ``rmse_before/after``, ``gain``,
        ``position_rmse_before/after``, ``simulation``, ``model_before/after``,
        ``whole_record_fits``, ``settings``, ``rounds``, ``units``, ``summary``.
    """
    return run_diagnosis(log, model, cutoff_hz, min_gain, max_effects, seed, progress, parameter_tolerance,
                         validation_log).report
