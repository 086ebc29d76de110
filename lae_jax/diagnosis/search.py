"""Greedy search for the effects a rig model misses on a measured log.

In each round every effect the current model lacks is fitted together with the model's own
parameters on the training block (the first 70 % of the log), plus a plain refit (named after
the nominal parameter it moves most: ``mass``, ``viscous``, ...).  The candidate with the lowest
held-out RMS residual is kept when its reduction is *significant*: the upper end of a 95 %
block-bootstrap interval of ``rmse_candidate / rmse_current`` on the held-out block lies below
``1 - min_gain`` (:func:`lae_jax.diagnosis.significance.bootstrap_ratio`).  A candidate with
fewer parameters that the best one does not beat significantly is preferred (parsimony).  The
search stops when nothing significant is left.
"""
from __future__ import annotations

import numpy as np

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis.significance import BOOTSTRAP, bootstrap_ratio
from lae_jax.plant import effects as ef

MIN_GAIN = 0.02  # a kept effect lowers the held-out RMS residual by at least 2 % (95 % bootstrap bound)
MAX_EFFECTS = 4
#: Nominal parameters a plain refit can be named after.
REFIT_NAMES = ("mass", "viscous", "coulomb", "offset")

#: Parameters reported for each effect, as in the ``[effects.NAME]`` tables.
EFFECT_PARAMS = {
    "coulomb": lambda r: {"coulomb": float(r.coulomb)},
    "viscous": lambda r: {"viscous": float(r.viscous)},
    "mass": lambda r: {"mass": float(r.mass)},
    "offset": lambda r: {"offset": float(r.offset)},
    "stribeck": lambda r: {"static": float(r.stribeck.static), "velocity": float(r.stribeck.velocity)},
    "cogging": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.cogging))),
    "encoder_cyclic": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.encoder_cyclic))),
    "input_delay": lambda r: {"delay": float(r.input_delay)},
    "input_disturbance": lambda r: dict(zip(("bias", "amplitude", "frequency", "phase"), map(float, r.input_disturbance))),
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


def refit_name(before: ef.RigModel, after: ef.RigModel, prep: idf.Prepared) -> str:
    """The nominal parameter whose change moves the most force (RMS over the training block).

    Parameters
    ----------
    before, after : RigModel
        The model before and after a plain refit.
    prep : Prepared

    Returns
    -------
    str
        A name of :data:`REFIT_NAMES`.
    """
    w = np.asarray(prep.train)
    scale = {"mass": np.sqrt(np.mean(prep.a[w] ** 2)), "viscous": np.sqrt(np.mean(prep.v[w] ** 2)),
             "coulomb": 1.0, "offset": 1.0}
    moved = {k: abs(float(getattr(after, k)) - float(getattr(before, k))) * scale[k] for k in REFIT_NAMES
             if k == "mass" or ef.has_effect(before, k)}
    return max(moved, key=moved.get)


def candidates(prep: idf.Prepared, rig: ef.RigModel) -> list:
    """The effects one search round tries on ``rig`` (None: the plain refit).

    Parameters
    ----------
    prep : Prepared
    rig : RigModel
        The current model.

    Returns
    -------
    list
        None, then names of :data:`lae_jax.plant.effects.VOCABULARY` that ``rig`` lacks.
    """
    out = [None]  # the plain refit
    for name in ef.VOCABULARY:
        if name == "mass" or ef.has_effect(rig, name):
            continue
        if name == "input_disturbance" and prep.u_law is None:
            continue
        if name == "stribeck" and not ef.has_effect(rig, "coulomb"):
            continue  # a Stribeck hump sits on a Coulomb level: add coulomb first
        out.append(name)
    return out


def search(prep: idf.Prepared, rig: ef.RigModel, min_gain: float = MIN_GAIN, max_effects: int = MAX_EFFECTS,
           n_boot: int = BOOTSTRAP, seed: int = 0, progress=None):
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
        Called with a short text after each fit.

    Returns
    -------
    dict
        ``before`` (Fit of the model as given), ``final`` (Fit), ``effects`` (list of dicts,
        kept ones first, then the best rejected candidate of the last round), ``rounds``
        (every candidate of every round).
    """
    if not 0 < min_gain < 1:
        raise ValueError(f"min_gain must lie in (0, 1), got {min_gain!r}")
    before = idf.evaluate(prep, rig)
    current, effects, rounds = before, [], []
    for r in range(max_effects):
        fits = {}
        for add in candidates(prep, current.rig):
            f = idf.fit(prep, current.rig, add)
            if add == "stribeck" and not ef.has_effect(f.rig, "stribeck"):
                continue  # the best fit is friction that *falls* at low speed: not a Stribeck hump
            name = add if add is not None else refit_name(current.rig, f.rig, prep)
            if name in fits and fits[name][0].rmse_held <= f.rmse_held:
                continue
            fits[name] = (f, add)
            if progress:
                progress(f"round {r + 1}: {name}")
        stats = {n: bootstrap_ratio(prep, f, current, n_boot, seed + r) for n, (f, _) in fits.items()}
        rounds.append([{"name": n, "rmse_held": f.rmse_held, "ratio": stats[n][0], "ci": stats[n][1:],
                        "n_params": f.n_params} for n, (f, _) in fits.items()])
        significant = [n for n in fits if stats[n][2] < 1 - min_gain]
        best = min(fits, key=lambda n: fits[n][0].rmse_held)
        if not significant:
            effects.append(_entry(best, fits[best][0], current, stats[best], False))
            break
        best = min(significant, key=lambda n: fits[n][0].rmse_held)
        for simpler in sorted(significant, key=lambda n: fits[n][0].n_params):
            if fits[simpler][0].n_params >= fits[best][0].n_params:
                break
            _, _, hi = bootstrap_ratio(prep, fits[best][0], fits[simpler][0], n_boot, seed + 100 + r)
            if hi >= 1 - min_gain:  # the richer model is not significantly better: keep the simpler
                best = simpler
                break
        effects.append(_entry(best, fits[best][0], current, stats[best], True))
        current = fits[best][0]
    return {"before": before, "final": current, "effects": effects, "rounds": rounds}


def _entry(name, fit: idf.Fit, base: idf.Fit, stat, significant: bool) -> dict:
    return {"name": name, "params": EFFECT_PARAMS[name](fit.rig), "significant": bool(significant), "rig": fit.rig,
            "rmse_before": base.rmse_held, "rmse_after": fit.rmse_held, "gain": 1.0 - fit.rmse_held / base.rmse_held,
            "ratio_ci95": [stat[1], stat[2]]}
