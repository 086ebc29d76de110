"""Greedy search for the effects a rig model misses on a measured log.

The baseline is the plain refit of the model's own parameters on the training block (the first
70 % of the log): whatever a refit explains is a *changed parameter* (listed with its change),
never the credit of a new effect.  In each round every effect the current model lacks is fitted
together with the model's own parameters, and the candidate with the lowest held-out RMS residual
is kept when its reduction against the current model is *significant*: the upper end of a 95 %
block-bootstrap interval of ``rmse_candidate / rmse_current`` on the held-out block lies below
``1 - min_gain`` (:func:`lae_jax.diagnosis.significance.bootstrap_ratio`).  A candidate with
fewer parameters that the best one does not beat significantly is preferred (ties go to the
simpler explanation, and so do candidates that all bring the residual within the log's noise
floor).  The search stops when nothing significant is left, or when the current
model's held-out residual is within the log's noise floor
(:mod:`lae_jax.diagnosis.floor`): below it, a further fit would name the measurement's own noise.

A changed nominal parameter (``mass``, ``viscous``, ``coulomb``, ``offset``) is *named* as a
cause, after the new effects, when its change is significant (the final model with that one
parameter put back to the model's value is significantly worse on the held-out block) and larger
than ``parameter_tolerance`` (relative): smaller changes are what a nominal model is expected to
be off by, and are listed as changed parameters only.
"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.diagnosis import floor
from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import waveform as wf
from lae_jax.diagnosis.significance import BOOTSTRAP, bootstrap_ratio
from lae_jax.plant import effects as ef

MIN_GAIN = 0.02  # a kept effect lowers the held-out RMS residual by at least 2 % (95 % bootstrap bound)
MAX_EFFECTS = 4
#: Progress steps of one stage of the diagnosis (a search round, the refit...): divisible by every
#: count of candidates a round can offer up to 4 and by 6 and 12, so a round's share is exact.
STAGE_STEPS = 12
#: A nominal parameter changed by more than this (relative) is named as a cause (see the module docstring).
PARAMETER_TOLERANCE = 0.2
#: Parameters of the ``[plant]`` table every fit refits; a change of one is a changed parameter.
NOMINAL_PARAMETERS = ef.NOMINAL

#: Parameters reported for each effect, as in the ``[effects.NAME]`` tables.
EFFECT_PARAMS = {
    "coulomb": lambda r: {"coulomb": float(r.coulomb)},
    "viscous": lambda r: {"viscous": float(r.viscous)},
    "mass": lambda r: {"mass": float(r.mass)},
    "offset": lambda r: {"offset": float(r.offset)},
    "stribeck": lambda r: {"static": float(r.stribeck.static), "velocity": float(r.stribeck.velocity)},
    "cogging": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.cogging))),
    "encoder_cyclic": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.encoder_cyclic))),
    "position_force": lambda r: ef.position_force_summary(r.position_force),
    "input_delay": lambda r: {"delay": float(r.input_delay)},
    "input_disturbance": lambda r: wf.disturbance_params(r.input_disturbance),
}


def effect_params(name: str, rig: ef.RigModel) -> dict:
    """The parameters of effect ``name`` in ``rig``, by their model-file names.

    Parameters
    ----------
    name : str
        A name of :data:`lae_jax.plant.effects.VOCABULARY`.
    rig : RigModel

    Returns
    -------
    dict
    """
    if name not in EFFECT_PARAMS:
        raise ValueError(f"name must be an effect of {tuple(EFFECT_PARAMS)}, got {name!r}")
    return EFFECT_PARAMS[name](rig)


def candidates(prep: idf.Prepared, rig: ef.RigModel, exclude=()) -> list:
    """The effects one search round tries on ``rig``.

    Parameters
    ----------
    prep : Prepared
    rig : RigModel
        The current model.
    exclude : iterable of str
        Effects not to offer (e.g. ``input_disturbance`` when the logged command shows that the
        model's controller is wrong, :mod:`lae_jax.diagnosis.command`).

    Returns
    -------
    list of str
        Names of :data:`lae_jax.plant.effects.VOCABULARY` that ``rig`` lacks.
    """
    out = []
    for name in ef.VOCABULARY:
        if name == "mass" or ef.has_effect(rig, name) or name in exclude:
            continue  # what the model has is refitted, and reported as a changed parameter
        if name == "input_disturbance" and prep.u_law is None:
            continue
        if name == "stribeck" and not ef.has_effect(rig, "coulomb"):
            continue  # a Stribeck hump sits on a Coulomb level: add coulomb first
        out.append(name)
    return out


def _force_scale(prep: idf.Prepared) -> dict:
    """Force per unit of each nominal parameter (RMS over the training block)."""
    w = np.asarray(prep.train)
    return {"mass": float(np.sqrt(np.mean(prep.a[w] ** 2))), "viscous": float(np.sqrt(np.mean(prep.v[w] ** 2))),
            "coulomb": 1.0, "offset": 1.0}


def changed_parameters(before: ef.RigModel, after: ef.RigModel, prep: idf.Prepared) -> list:
    """The nominal parameters a refit moved, and the parameters of the effects the model already had.

    Parameters
    ----------
    before : RigModel
        The model as given.
    after : RigModel
        The final model.
    prep : Prepared

    Returns
    -------
    list of dict
        ``name`` (``mass``, ... or ``effect.parameter``), ``before``, ``after``, ``relative``
        (change over ``|before|``; inf from zero) and, for the nominal parameters, ``force`` (N
        moved, RMS over the training block), largest force first; :func:`search` adds
        ``significant`` and ``ratio_ci95`` (the final model against itself with this parameter put
        back).
    """
    scale, out = _force_scale(prep), []
    for name in NOMINAL_PARAMETERS:
        if name != "mass" and not ef.has_effect(before, name):
            continue
        b, a = float(getattr(before, name)), float(getattr(after, name))
        out.append({"name": name, "before": b, "after": a, "relative": abs(a - b) / abs(b) if b else math.inf,
                    "force": abs(a - b) * scale[name]})
    out.sort(key=lambda c: -c["force"])
    for effect in EFFECT_PARAMS:
        if effect in NOMINAL_PARAMETERS or not ef.has_effect(before, effect):
            continue
        old, new = EFFECT_PARAMS[effect](before), EFFECT_PARAMS[effect](after)
        for k in old:
            if isinstance(old[k], str) or isinstance(new.get(k), str) or k not in new:
                continue  # a waveform name, not a number
            out.append({"name": f"{effect}.{k}", "before": old[k], "after": new[k],
                        "relative": abs(new[k] - old[k]) / abs(old[k]) if old[k] else math.inf})
    return out


def search(prep: idf.Prepared, rig: ef.RigModel, min_gain: float = MIN_GAIN, max_effects: int = MAX_EFFECTS,
           n_boot: int = BOOTSTRAP, seed: int = 0, progress=None, parameter_tolerance: float = PARAMETER_TOLERANCE,
           exclude=(), resolution: float | None = None):
    """Greedy search for the effects a model misses (see the module docstring).

    Parameters
    ----------
    prep : Prepared
    rig : RigModel
        Nominal model.
    min_gain : float
        Smallest significant fractional reduction of the held-out RMS residual.
    max_effects : int
        Most effects added.
    n_boot, seed : int
        Bootstrap resamples and seed.
    progress : callable, optional
        ``progress(text, steps)`` after each piece of work, :data:`STAGE_STEPS` ``* (1 + max_effects)``
        steps in all: the refit's, then each round's shared by its candidates; the rounds the search
        does not need are given at once when it stops.
    parameter_tolerance : float
        Relative change of a nominal parameter beyond which it is named as a cause.
    exclude : iterable of str
        Effects not to offer (:func:`candidates`).
    resolution : float, optional
        Encoder resolution in m: when given, the search stops as soon as the current model's
        held-out residual is within the log's noise floor (:func:`at_floor`).

    Returns
    -------
    dict
        ``before`` (Fit of the model as given), ``refit`` (Fit of the plain refit, the baseline),
        ``refit_ratio_ci95``, ``refit_significant``, ``final`` (Fit), ``effects`` (list of dicts,
        kept new effects first, then the best rejected candidate of the last round),
        ``changed`` (:func:`changed_parameters` of the final model), ``named`` (causes in order:
        the kept effects, then the nominal parameters changed beyond the tolerance), ``rounds``
        (every candidate of every round).
    """
    if not 0 < min_gain < 1:
        raise ValueError(f"min_gain must lie in (0, 1), got {min_gain!r}")
    if not (isinstance(max_effects, int) and max_effects >= 0):
        raise ValueError(f"max_effects must be an integer >= 0, got {max_effects!r}")
    if not (math.isfinite(parameter_tolerance) and parameter_tolerance >= 0):
        raise ValueError(f"parameter_tolerance must be a finite number >= 0, got {parameter_tolerance!r}")
    before = idf.evaluate(prep, rig)
    refit = idf.fit(prep, rig)
    if not physical(refit.rig):  # a refit into negative friction or mass is no baseline: keep the model
        refit = before
    refit_stat = bootstrap_ratio(prep, refit, before, n_boot, seed)
    progress = progress or (lambda text, steps: None)
    progress("refit of the nominal parameters", STAGE_STEPS)
    current, effects, rounds, advanced = refit, [], [], 0
    for r in range(max_effects):
        if resolution is not None and at_floor(prep, current, resolution):
            break  # what is left is the measurement's own residual: a further fit would name noise
        fits = {}
        offered = candidates(prep, current.rig, exclude)
        if not offered:
            break
        advanced += 1
        for i, add in enumerate(offered):
            f = idf.fit(prep, current.rig, add)
            progress(f"round {r + 1}: {add}", STAGE_STEPS * (i + 1) // len(offered) - STAGE_STEPS * i // len(offered))
            if add == "stribeck" and not ef.has_effect(f.rig, "stribeck"):
                continue  # the best fit is friction that *falls* at low speed: not a Stribeck hump
            if not physical(f.rig):
                continue  # negative friction or mass: no rig can be simulated or written with it
            fits[add] = f
        if not fits:
            break
        stats = {n: bootstrap_ratio(prep, f, current, n_boot, seed + r) for n, f in fits.items()}
        rounds.append([{"name": n, "rmse_held": f.rmse_held, "ratio": stats[n][0], "ci": stats[n][1:],
                        "n_params": f.n_params} for n, f in fits.items()])
        significant = [n for n in fits if stats[n][2] < 1 - min_gain]
        best = min(fits, key=lambda n: fits[n].rmse_held)
        if not significant:
            effects.append(_entry(best, fits[best], current, stats[best], False))
            break
        best = min(significant, key=lambda n: fits[n].rmse_held)
        if resolution is not None:  # candidates that all reach the noise floor tie: the simplest is named
            level = floor.noise_floor(prep, fits[best], resolution)["floor"]
            reach = [n for n in significant if fits[n].rmse_held <= level]
            if reach:
                best = min(reach, key=lambda n: (fits[n].n_params, fits[n].rmse_held))
        for simpler in sorted(significant, key=lambda n: fits[n].n_params):
            if fits[simpler].n_params >= fits[best].n_params:
                break
            _, _, hi = bootstrap_ratio(prep, fits[best], fits[simpler], n_boot, seed + 100 + r)
            if hi >= 1 - min_gain:  # the richer model is not significantly better: keep the simpler
                best = simpler
                break
        effects.append(_entry(best, fits[best], current, stats[best], True))
        current = fits[best]
    if advanced < max_effects:
        progress("search done", STAGE_STEPS * (max_effects - advanced))
    refit_significant = refit_stat[2] < 1 - min_gain
    if current is refit and not refit_significant:
        current = before  # nothing resolvable to change: the model stays as given
    changed = changed_parameters(rig, current.rig, prep)
    for k, c in enumerate(changed):
        if c["name"] in NOMINAL_PARAMETERS and c["before"] == c["after"]:
            c.update(significant=False, ratio_ci95=[1.0, 1.0])
        elif c["name"] in NOMINAL_PARAMETERS:  # can the test resolve this change? put it back and compare
            back = idf.evaluate(prep, current.rig._replace(**{c["name"]: c["before"]}))
            _, lo, hi = bootstrap_ratio(prep, current, back, n_boot, seed + 200 + k)
            c.update(significant=bool(hi < 1 - min_gain), ratio_ci95=[lo, hi])
    named = [e["name"] for e in effects if e["significant"]]
    named += [c["name"] for c in changed if c.get("significant") and c["relative"] > parameter_tolerance]
    return {"before": before, "refit": refit, "refit_ratio_ci95": [refit_stat[1], refit_stat[2]],
            "refit_significant": bool(refit_significant), "final": current, "effects": effects,
            "changed": changed, "named": named, "rounds": rounds}


def physical(rig: ef.RigModel) -> bool:
    """Whether a fitted model is a rig: positive mass, friction and Stribeck level not negative.

    Parameters
    ----------
    rig : RigModel

    Returns
    -------
    bool
    """
    return (float(rig.mass) > 0 and float(rig.viscous) >= 0 and float(rig.coulomb) >= 0
            and float(rig.stribeck.static) >= 0)


def at_floor(prep: idf.Prepared, fit: idf.Fit, resolution: float) -> bool:
    """Whether a fit's held-out residual is within the log's noise floor.

    True when the held-out RMS residual is at or below the floor
    (:func:`lae_jax.diagnosis.floor.noise_floor`): nothing is left that the measurement itself does
    not explain.  The point value, not an interval's end: a residual carried by a few blocks has a
    wide interval and must still be searched.

    Parameters
    ----------
    prep : Prepared
    fit : Fit
    resolution : float
        Encoder resolution in m.

    Returns
    -------
    bool
    """
    return fit.rmse_held <= floor.noise_floor(prep, fit, resolution)["floor"]


def cause_params(name: str, found: dict) -> dict:
    """The parameters of a named cause: a kept effect's fit, or a changed parameter's final value.

    Parameters
    ----------
    name : str
        A name of ``found["named"]``.
    found : dict
        Output of :func:`search`.

    Returns
    -------
    dict
    """
    for e in found["effects"]:
        if e["name"] == name and e["significant"]:
            return dict(e["params"])
    return EFFECT_PARAMS[name](found["final"].rig)


def _entry(name, fit: idf.Fit, base: idf.Fit, stat, significant: bool) -> dict:
    return {"name": name, "params": EFFECT_PARAMS[name](fit.rig), "significant": bool(significant), "rig": fit.rig,
            "rmse_before": base.rmse_held, "rmse_after": fit.rmse_held, "gain": 1.0 - fit.rmse_held / base.rmse_held,
            "ratio_ci95": [stat[1], stat[2]]}
