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
"""
from __future__ import annotations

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

    entry = _entry()
    return entry.estimate(registry.estimate_values(entry, values), registry.prepare(entry, data, spec), spec, None)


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
    """:func:`tune_blend`, then :func:`blend_or_design`.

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
        ``(values or None, report)``: the blend's values when it is exported, and the stage's
        report (its tuning, values and the selection).
    """
    tuned = tune_blend(training, spec, seed, budget, grad_steps, vmax, progress)
    sel = blend_or_design(tuned["values"], design, estimator, validation, spec, mapping)
    report = {"tuning": tuned, "values": tuned["values"], "selection": sel._asdict(),
              "exported": sel.estimator == BLEND}
    return (tuned["values"] if sel.estimator == BLEND else None), report


def blend_generalisation(values: dict, design_report: dict, training, validation, spec, seed: int,
                         vmax: float) -> dict:
    """The generalisation block of a run that exports the blend: its sets, with the M/T design's beside.

    Parameters
    ----------
    values : dict
        The blend's values.
    design_report : dict
        :func:`tuning.optim.generalise.generalisation_report` of the M/T design.
    training : EstimationSet
        Training set.
    validation : lae_jax.motion_kinds.KindSet
        Validation set.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed.
    vmax : float
        Peak speed of the validation motions and the test suite in m/s.

    Returns
    -------
    dict
        The blend's ``sets`` and ``targets``; ``bounds`` and ``noise_gain`` of the M/T design and
        ``blend_bounds`` of the blend's search; ``lae_design``: the M/T design's estimator, sets
        and targets.
    """
    from tuning.optim import registry
    from tuning.optim.generalise import box_report, peer_generalisation

    entry = _entry()
    out = peer_generalisation(entry, registry.estimate_values(entry, values), training, spec, seed, vmax,
                              validation=validation)
    out["bounds"], out["noise_gain"] = design_report["bounds"], design_report["noise_gain"]
    out["blend_bounds"] = box_report(values, entry.bounds, [p for p in entry.params if p not in entry.held])
    out["lae_design"] = {k: design_report[k] for k in ("exported_estimator", "sets", "targets")}
    return out


def run_generalisation(gains, estimator: str, blend, training, validation, spec, seed: int, vmax: float,
                       mapping: str = "pole_matched", bounds=None) -> dict:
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

    Returns
    -------
    dict
    """
    from tuning.optim.generalise import generalisation_report

    design = generalisation_report(gains, estimator, training, validation, spec, vmax, mapping, bounds)
    if blend is None:
        return design
    return blend_generalisation(blend, design, training, validation, spec, seed, vmax)
