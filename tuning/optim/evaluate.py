"""Monte-Carlo evaluation with the hard quantiser and hard switching (``lae-tune evaluate``).

Held-out profiles come from a key that tuning never uses; perturbed plants are drawn within
:data:`tuning.optim.objectives.PLANT_RANGES` with a random encoder phase.  Every metric is reported as
mean, median and 95th percentile over profiles (open loop) or plant draws (closed loop), for the
given gains beside the paper's.

The firmware may run two LAEs on the same counts (``gains.json``'s optional ``loop`` block): the
estimation LAE, whose gains the open-loop part evaluates, and a loop LAE, whose output Ka
multiplies.  The closed-loop part (and the linearised margins) then run the loop LAE; without a
loop LAE both parts run the estimation gains.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax.control.linear import lae_margins
from lae_jax.control.scores import SCORED_FIELDS, loop_scores
from lae_jax.estimation_set import estimation_set, pooled_errors
from lae_jax.rig_setup import paper_setup

from tuning.optim import objectives as obj
from tuning.optim.space import TunableGains

HELD_OUT_SALT = 1_000_003  # held-out keys are PRNGKey(seed + HELD_OUT_SALT): never a tuning key


def held_out_key(seed: int):
    """PRNG key of the held-out profiles and plants for ``seed``.

    Parameters
    ----------
    seed : int
        The run's seed.

    Returns
    -------
    jax.Array
    """
    return jax.random.PRNGKey(seed + HELD_OUT_SALT)


def summarise(values) -> dict:
    """Mean, median and 95th percentile of per-profile or per-draw values.

    Parameters
    ----------
    values : array
        Values (NaN entries are ignored).

    Returns
    -------
    dict
    """
    v = np.asarray(values, float)
    return {"mean": float(np.nanmean(v)), "median": float(np.nanmedian(v)), "p95": float(np.nanpercentile(v, 95))}


def open_loop_report(gains: TunableGains, data, spec, estimator: str, mapping="pole_matched") -> dict:
    """Per-profile region errors of the hard estimator, summarised, plus the pooled RMS.

    Parameters
    ----------
    gains : TunableGains
        Gains to evaluate.
    data : EstimationSet
        Held-out batch.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : {"lae", "combined"}
        Estimator.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    dict
    """
    a, use = obj.estimate(gains, data, spec, estimator, "hard", mapping=mapping)
    out = error_report(a, data, spec)
    out["lae_fraction"] = float(jnp.mean(jnp.where(data.keep, use, 0)) / jnp.mean(data.keep))
    return out


def error_report(a, data, spec) -> dict:
    """Per-profile region errors of an estimate, summarised, plus the pooled RMS.

    Parameters
    ----------
    a : array [K, B]
        Any estimator's acceleration on ``data``.
    data : EstimationSet
        The set.
    spec : EncoderSpec
        Sampling.

    Returns
    -------
    dict
    """
    err = metrics.region_errors(a, data.a_true, data.v_true, spec.Ts)
    out = {name: summarise(getattr(err, name)) for name in err._fields}
    out["pooled"] = dict(zip(("rms_all", "rms_low_velocity", "rms_low_acceleration"), map(float, pooled_errors(a, data))))
    return out


def closed_loop_report(gains: TunableGains, draws, spec, estimator: str, mapping="pole_matched", setup=None,
                       reference=None) -> dict:
    """Closed-loop metrics over plant draws, summarised, with the nominal loop's margins.

    Parameters
    ----------
    gains : TunableGains
        Gains of the LAE that Ka multiplies (the loop LAE, see :func:`loop_gains`) and Ka.
    draws : PlantDraws
        Perturbed plants.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : {"lae", "combined"}
        Estimator the gains were tuned for (Ka always acts on their LAE, see
        :data:`tuning.optim.objectives.LOOP_ESTIMATOR`).
    mapping : str
        LAE gain mapping.
    setup : lae_jax.rig_setup.RigSetup, optional
        The rig (default: the paper setup on ``spec``).
    reference : dict, optional
        Normalisers of the objective (:func:`tuning.optim.objectives.reference_scores`); None:
        these gains are the reference.

    Returns
    -------
    dict
    """
    del estimator
    setup = setup or paper_setup(spec)
    ref = obj.calibration(spec, vmax=setup.vmax)
    res = obj.loop_batch(gains, draws, ref.v, ref.a, spec, obj.loop_config(setup), mapping, controller=setup.controller,
                         fields=SCORED_FIELDS)
    scores = loop_scores(res, ref.v, spec, ripple_window=setup.ripple_window)
    margin = lae_margins(gains.wb_hz, gains.zeta, gains.Ka, spec, plant=setup.rig, mapping=mapping,
                         controller=setup.controller, law=setup.law)
    reference = reference or obj.reference_scores(scores, spec.Ts)
    score, violations = obj.closed_loop_score(scores, margin, setup.limits, reference)
    out = {name: summarise(v) for name, v in scores.items()}
    out["margins"] = {"gain_margin_db": margin.gain_margin_db, "phase_margin_deg": margin.phase_margin_deg,
                      "stable": margin.stable}
    out["objective"] = score
    out["objective_reference"] = reference
    out["limit_violations"] = violations
    return out


def loop_gains(gains: TunableGains, loop_lae=None) -> TunableGains:
    """The gains the closed loop runs: ``gains`` with the loop LAE's bandwidth and damping.

    Parameters
    ----------
    gains : TunableGains
        Estimation gains and Ka.
    loop_lae : tuple of float or dict, optional
        ``(wb_hz, zeta)`` or a ``{"wb_hz", "zeta", ...}`` mapping (the ``loop`` block of
        ``gains.json``) of the LAE that Ka multiplies; None: the estimation LAE.

    Returns
    -------
    TunableGains
        ``gains`` unchanged when ``loop_lae`` is None.
    """
    if loop_lae is None:
        return gains
    wb_hz, zeta = (loop_lae["wb_hz"], loop_lae["zeta"]) if isinstance(loop_lae, dict) else loop_lae
    return gains._replace(wb_hz=float(wb_hz), zeta=float(zeta))


def evaluate(gains: TunableGains, estimator: str, seed: int = 0, n_profiles: int = 64, n_periods: int = 2500,
             n_plants: int = 32, mapping: str = "pole_matched", progress: bool = False, spec=None,
             loop_lae=None, setup=None, held_out=None, desc: str = "evaluate", blend=None) -> dict:
    """Evaluate ``gains`` and the paper's gains on held-out profiles and perturbed plants.

    Parameters
    ----------
    gains : TunableGains
        Gains to evaluate.
    estimator : {"lae", "combined", "lae_edge_blend"}
        Estimator the gains belong to (``"lae_edge_blend"`` with ``blend``: the paper's gains then
        run the paper's combined estimator).
    seed : int
        Run seed (the held-out key is derived from it, never used in tuning).
    n_profiles : int
        Held-out profiles.
    n_periods : int
        Periods per profile.
    n_plants : int
        Plant draws.
    mapping : str
        LAE gain mapping of ``gains`` (the paper's gains use the same one).
    progress : bool
        Show a progress bar.
    spec : EncoderSpec, optional
        Encoder (default: the setup's); it must be the setup's when both are given.
    loop_lae : tuple of float or dict, optional
        ``(wb_hz, zeta)`` of the loop LAE (the one Ka multiplies), or the ``loop`` block of
        ``gains.json``; None: Ka acts on the estimation LAE of ``gains``.  The open loop always
        evaluates ``gains``; the paper's gains have one LAE.
    setup : lae_jax.rig_setup.RigSetup, optional
        The rig: encoder, plant and its draws, controller, limits, profile speed (default: the
        paper setup on ``spec``).  The "paper" row runs the paper's estimator gains with the rig's
        own Ka (:func:`tuning.optim.objectives.baseline_gains`) and is the objective's reference.
    held_out : tuple, optional
        ``(EstimationSet, description)``: the open-loop held-out set to use instead of
        ``n_profiles`` profiles of the family (the user's held-out windows,
        :func:`lae_jax.motion_files.motion_sets`); the closed loop is unchanged.
    desc : str
        Label of the progress bar.
    blend : dict, optional
        The blend's values (a loop file's ``blend`` block): the tuned row's open loop is the
        blend's (:mod:`tuning.optim.blend_stage`), its closed loop unchanged.

    Returns
    -------
    dict
        ``{"tuned": {...}, "paper": {...}, "ratios": {...}, "setup": {...}}``; ``tuned`` and
        ``paper`` each carry ``loop_lae``, the LAE that drove the closed loop.
    """
    from tqdm import tqdm

    from tuning.optim.blend_stage import blend_estimate

    setup = setup or paper_setup(spec)
    if spec is not None and spec != setup.spec:
        raise ValueError(f"spec {spec} is not the setup's {setup.spec}")
    spec = setup.spec
    k_prof, k_plant = jax.random.split(held_out_key(seed))
    bar = tqdm(total=5, desc=desc, disable=not progress)
    if held_out is None:
        data = estimation_set(k_prof, n_profiles, n_periods, spec, vmax=setup.vmax)
        profiles = f"lae_jax.profiles.random_family (vmax {setup.vmax:g} m/s), key {HELD_OUT_SALT} + seed"
    else:  # the user's held-out windows
        data, profiles = held_out
        n_profiles, n_periods = int(data.a_true.shape[1]), int(data.a_true.shape[0])
    bar.update()
    draws = obj.draw_plants(k_plant, n_plants, spec, nominal=setup.rig, spread=setup.spread)
    out = {"setup": {"seed": seed, "held_out_key": f"PRNGKey(seed + {HELD_OUT_SALT})", "n_profiles": n_profiles,
                     "n_periods": n_periods, "n_plants": n_plants, "open_loop_profiles": profiles,
                     "plant_ranges": obj.PLANT_RANGES if setup.spread is None else {"relative_spread": setup.spread},
                     "limits": setup.limits, "quantiser": "hard", "switching": "hard", "estimator": estimator,
                     "rig": setup.describe()}}
    reference = None
    mt_estimator = "combined" if blend is not None else estimator  # beside a blend: the paper's own system
    for name, g, lae_loop in (("paper", obj.baseline_gains(setup), None), ("tuned", gains, loop_lae)):
        g_loop = loop_gains(g, lae_loop)
        out[name] = {"gains": {k: float(v) for k, v in g._asdict().items()},
                     "loop_lae": {"wb_hz": float(g_loop.wb_hz), "zeta": float(g_loop.zeta),
                                  "source": "estimation" if lae_loop is None else "loop"},
                     "open_loop": (open_loop_report(g, data, spec, mt_estimator, mapping) if name == "paper" or blend is None
                                   else error_report(blend_estimate(blend, data, spec), data, spec))}
        bar.update()
        out[name]["closed_loop"] = closed_loop_report(g_loop, draws, spec, estimator, mapping, setup, reference)
        reference = out[name]["closed_loop"]["objective_reference"]  # the paper row normalises both
        bar.update()
    bar.close()
    out = {"setup": out["setup"], "tuned": out["tuned"], "paper": out["paper"]}
    t, p = out["tuned"]["open_loop"]["pooled"], out["paper"]["open_loop"]["pooled"]
    out["ratios"] = {f"{k}_tuned_over_paper": t[k] / p[k] for k in t}
    tc, pc = out["tuned"]["closed_loop"], out["paper"]["closed_loop"]
    paper_stop = pc["stop_region_ms"]["p95"]  # 0 on a rig that never sticks (no Coulomb friction): no ratio
    out["ratios"]["stop_region_p95_tuned_over_paper"] = (tc["stop_region_ms"]["p95"] / paper_stop if paper_stop > 0
                                                         else None)
    return out
