"""The blended edge LAE as the default run's estimation design, exported where validation says so.

``lae-tune tune`` tunes the paper's system and chooses between its combined rule and its LAE on
validation motion (:func:`tuning.optim.generalise.validation_stage`).  Neither meets the targets on
motion of other kinds (docs/tuning.md): at constant speed with ripple the M/T LAE's error is
several times the paper's.  The blend (:mod:`lae_jax.peers.lae_edge_blend`) is tuned beside it on
the same training set with the same budget (:func:`tuning.optim.compare.tune_entry`, its rule on
the same validation set) and replaces the M/T design as the reported acceleration by the rule that
admits the combined estimator (:func:`lae_jax.selection.select_estimator`): at least 3 % below the
design's validation RMS with the bootstrap interval of the ratio below 1.  The loop keeps its LAE
and Ka: the blend is what the firmware reports, the M/T LAE what Ka multiplies.

Its noise gain is bounded as the M/T LAE's is: the fast LAE may sit above the 3 dB bound on the
peak of ``|a_e/a|`` (its damping is on its box, docs/generalisation.md), so the blend is admitted
only where it passes none of the fast LAE's noise on motion without acceleration
(:func:`noise_check`: constant speeds over two and a half decades, three encoder phases), where
its output must be the slow LAE's, whose peak is within the bound.
"""
from __future__ import annotations

import numpy as np

from lae_jax.estimators.response import PEAK_LIMIT_DB
from lae_jax.selection import profile_sums, select_estimator

from tuning.optim import objectives as obj
from tuning.optim.gainsfile import BLEND


def _entry():
    from tuning.optim import registry

    return registry.get(BLEND)


def blend_steps(budget: int, grad_steps: int) -> int:
    """Units of work :func:`tune_blend` reports to its progress bar.

    Parameters
    ----------
    budget, grad_steps : int
        As in :func:`tune_blend`.

    Returns
    -------
    int
    """
    from tuning.optim.compare import tune_entry_steps

    return tune_entry_steps(_entry(), budget, grad_steps)


def tune_blend(training, spec, seed: int, budget: int, grad_steps: int, vmax: float, progress=None) -> dict:
    """Tune the blend on the training set: its fast LAE by search, its rule on validation motion.

    Parameters
    ----------
    training : EstimationSet
        The run's training set.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed (searches, and the validation key of :func:`lae_jax.motion_kinds.validation_key`).
    budget, grad_steps : int
        As in :func:`tuning.optim.compare.tune_entry`.
    vmax : float
        Peak speed of the validation motions in m/s.
    progress : tqdm, optional
        Progress bar, advanced by :func:`blend_steps` in all.

    Returns
    -------
    dict
        :func:`tuning.optim.compare.tune_entry`'s report (``values`` by name, ``validation_choice``).
    """
    from tuning.optim import registry
    from tuning.optim.compare import tune_entry

    entry = _entry()
    return tune_entry(entry, registry.prepare(entry, training, spec), spec, seed, budget, grad_steps,
                      progress=progress, vmax=vmax)


def blend_estimate(values: dict, data, spec):
    """The blend's acceleration on a set (hard encoder).

    Parameters
    ----------
    values : dict
        Its seven values (:data:`tuning.optim.blend_rule.PARAMS`).
    data : EstimationSet
        The set.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    jax.Array
        ``a`` [K, B].
    """
    from tuning.optim import registry

    return registry.estimate_set(_entry(), values, data, spec)


def blend_or_design(values: dict, design, estimator: str, validation, spec, mapping: str = "pole_matched"):
    """The blend if it is significantly better than the M/T design on validation, else the design.

    Parameters
    ----------
    values : dict
        The blend's values.
    design : TunableGains
        The M/T design chosen on validation.
    estimator : {"lae", "combined"}
        Its estimator.
    validation : EstimationSet
        The validation set.
    spec : EncoderSpec
        Encoder and sampling.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    lae_jax.selection.Selection
        ``estimator`` is ``"lae_edge_blend"`` or ``estimator``.
    """
    ss_blend, n = profile_sums(blend_estimate(values, validation, spec), validation.a_true, validation.keep)
    a, _ = obj.estimate(design, validation, spec, estimator, "hard", mapping=mapping)
    ss_design, _ = profile_sums(a, validation.a_true, validation.keep)
    return select_estimator(ss_blend, ss_design, n, names=(BLEND, estimator))


def blend_stage(training, validation, design, estimator: str, spec, seed: int, budget: int, grad_steps: int,
                vmax: float, mapping: str = "pole_matched", progress=None) -> tuple:
    """:func:`tune_blend`, then :func:`blend_or_design` and :func:`noise_check`: the blend or the design.

    Parameters
    ----------
    training, validation : EstimationSet
        The run's training and validation sets.
    design : TunableGains
        The M/T design chosen on validation.
    estimator : {"lae", "combined"}
        Its estimator.
    spec : EncoderSpec
        Encoder and sampling.
    seed, budget, grad_steps : int
        As in :func:`tune_blend`.
    vmax : float
        Peak speed of the validation motions in m/s.
    mapping : str
        LAE gain mapping.
    progress : tqdm, optional
        Progress bar.

    Returns
    -------
    tuple
        ``(values or None, report)``: the blend's values when it is exported (preferred on
        validation and its noise gain bounded), and the stage's report (its tuning, values, the
        selection, ``noise_gain``, ``exported`` and, for a blend preferred but refused,
        ``why_not``).
    """
    tuned = tune_blend(training, spec, seed, budget, grad_steps, vmax, progress)
    sel = blend_or_design(tuned["values"], design, estimator, validation, spec, mapping)
    noise = noise_check(tuned["values"], spec, vmax)
    exported = sel.estimator == BLEND and noise["bounded"]
    report = {"tuning": tuned, "values": tuned["values"], "selection": sel._asdict(), "noise_gain": noise,
              "exported": exported}
    if sel.estimator == BLEND and not noise["bounded"]:
        report["why_not"] = "the fast LAE's noise reaches the output at constant speed (noise_gain)"
    return (tuned["values"] if exported else None), report


#: Constant speeds of :func:`noise_check`, as fractions of the rig's peak speed.
NOISE_SPEEDS = (1 / 300, 1 / 100, 1 / 30, 1 / 10, 1 / 3, 1.0)
#: Encoder phases of :func:`noise_check`, as fractions of a count.
NOISE_PHASES = (0.2, 0.46, 0.82)
#: Periods left out at the start of :func:`noise_check`'s runs (both LAEs settling from rest).
NOISE_SETTLE = 500


def noise_check(values: dict, spec, vmax: float, n_periods: int = 2500) -> dict:
    """Whether the blend passes its fast LAE's noise on motion without acceleration.

    At constant speed the encoder's counts and latched ticks are the only input and the true
    acceleration is zero, so whatever the estimator outputs is its noise.  The blend's weight
    ``w`` should stay 0 there, its output the slow LAE's; its noise gain is then the slow LAE's
    peak ``|a_e/a|``, which must lie within :data:`lae_jax.estimators.response.PEAK_LIMIT_DB`.

    Parameters
    ----------
    values : dict
        The blend's values.
    spec : EncoderSpec
        Encoder and sampling.
    vmax : float
        The rig's peak speed in m/s (the speeds are :data:`NOISE_SPEEDS` of it).
    n_periods : int
        Periods of each run (more than :data:`NOISE_SETTLE`; whatever the training's length).

    Returns
    -------
    dict
        ``fast_peak_db``, ``slow_peak_db``, ``limit_db``; ``fast_fraction`` (samples after the
        settling where the output is not the slow LAE's, i.e. ``w > 0``) and ``rms_over_slow`` (the blend's RMS output over the slow LAE's, the
        largest over the runs); ``noise_gain_db`` (the slow LAE's peak plus the excess
        ``20 log10(rms_over_slow)``) and ``bounded`` (it is within the limit).
    """
    import jax.numpy as jnp

    from lae_jax.encoder.edges import substep_times
    from lae_jax.estimation_set import estimation_set_from_motion
    from lae_jax.estimators.gains import lae_gains
    from lae_jax.estimators.response import peak_gain_db
    from lae_jax.peers.lae_edge import LAEEdge
    from lae_jax.peers.lae_edge_blend import LAEEdgeBlend
    from lae_jax.profiles import Trajectory
    from tuning.optim import blend_rule, registry

    if n_periods <= NOISE_SETTLE:
        raise ValueError(f"n_periods must exceed the {NOISE_SETTLE} settling periods, got {n_periods}")
    t = substep_times(n_periods, spec)
    speeds = np.repeat(np.asarray(NOISE_SPEEDS) * vmax, len(NOISE_PHASES))
    phases = np.tile(np.asarray(NOISE_PHASES), len(NOISE_SPEEDS)) * spec.resolution
    v = jnp.broadcast_to(jnp.asarray(speeds, t.dtype), (t.shape[0], speeds.size))
    motion = Trajectory(t, t[:, None] * v, v, jnp.zeros_like(v))
    entry = _entry()
    data = registry.prepare(entry, estimation_set_from_motion(motion, jnp.asarray(phases, t.dtype), spec), spec)
    p = blend_rule.params_from(values, spec)
    blend = registry.batch_estimate(LAEEdgeBlend(spec), p, data, spec)
    slow = registry.batch_estimate(LAEEdge(spec), p.slow, data, spec)
    fast = registry.batch_estimate(LAEEdge(spec), p.fast, data, spec)
    b, s, f = (np.asarray(a)[NOISE_SETTLE:] for a in (blend, slow, fast))
    rms = lambda a: np.sqrt(np.mean(a * a, axis=0))  # noqa: E731
    ratio = float(np.max(rms(b) / np.maximum(rms(s), np.finfo(float).tiny)))
    slow_db = float(peak_gain_db(lae_gains(values["slow_wb_hz"], values["slow_zeta"], spec.Ts), spec.Ts))
    fast_db = float(peak_gain_db(lae_gains(values["wb_hz"], values["zeta"], spec.Ts), spec.Ts))
    gain_db = slow_db + 20.0 * np.log10(max(ratio, 1.0))
    return {"speeds_m_s": [float(x) for x in np.asarray(NOISE_SPEEDS) * vmax], "phases_counts": list(NOISE_PHASES),
            "fast_peak_db": fast_db, "slow_peak_db": slow_db, "limit_db": PEAK_LIMIT_DB,
            "fast_fraction": float(np.mean(np.abs(b - s) > 0)), "rms_over_slow": ratio,
            "fast_rms_over_slow": float(np.max(rms(f) / np.maximum(rms(s), np.finfo(float).tiny))),
            "noise_gain_db": float(gain_db), "bounded": bool(gain_db <= PEAK_LIMIT_DB)}


def run_generalisation(gains, estimator: str, blend, training, validation, spec, seed: int, vmax: float,
                       mapping: str = "pole_matched", bounds=None, noise=None) -> dict:
    """A run's generalisation block: the M/T design's, or the blend's with the design's beside it.

    Parameters
    ----------
    gains : TunableGains
        The M/T design.
    estimator : {"lae", "combined"}
        Its estimator.
    blend : dict or None
        The blend's values where it is exported.
    training : EstimationSet
        Training set.
    validation : lae_jax.motion_kinds.KindSet
        Validation set.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed.
    vmax : float
        Peak speed of the test suite in m/s.
    mapping : str
        LAE gain mapping.
    bounds : dict, optional
        Search bounds of the M/T design.
    noise : dict, optional
        The blend's :func:`noise_check` (the blend stage's; default: run it).

    Returns
    -------
    dict
        The M/T design's :func:`tuning.optim.generalise.generalisation_report`; with a blend, the
        blend's ``sets``, ``targets`` and ``noise_gain``, ``bounds`` of the M/T design,
        ``blend_bounds`` of the blend's search and ``lae_design`` (the M/T design's estimator, sets,
        targets and noise gain).
    """
    from tuning.optim import registry
    from tuning.optim.generalise import box_report, generalisation_report, peer_generalisation

    design = generalisation_report(gains, estimator, training, validation, spec, vmax, mapping, bounds)
    if blend is None:
        return design
    entry = _entry()
    out = peer_generalisation(entry, registry.estimate_values(entry, blend), training, spec, seed, vmax,
                              validation=validation)
    out["bounds"] = design["bounds"]
    out["noise_gain"] = noise if noise is not None else noise_check(blend, spec, vmax)
    out["blend_bounds"] = box_report(blend, entry.bounds, [p for p in entry.params if p not in entry.held])
    out["lae_design"] = {k: design[k] for k in ("exported_estimator", "sets", "targets", "noise_gain")}
    return out


def reported(estimator: str, gains, blend):
    """What a run reports: the M/T design, or the blend with the paper's inert thresholds.

    Parameters
    ----------
    estimator : {"lae", "combined"}
        The M/T design's estimator.
    gains : TunableGains
        Its gains (and Ka).
    blend : dict or None
        The blend's values where it is exported.

    Returns
    -------
    tuple
        ``(estimator, gains)`` for the gains file and the held-out evaluation.
    """
    if blend is None:
        return estimator, gains
    from tuning.optim.space import PAPER

    return BLEND, gains._replace(vmin=PAPER.vmin, C=PAPER.C)
