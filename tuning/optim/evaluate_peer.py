"""Held-out evaluation of a peer estimator's gains file (``lae-tune evaluate`` on a peer's gains).

A peer (:mod:`tuning.optim.registry`) has no Ka and no controller in its gains file, so its
evaluation is the open-loop part of :mod:`tuning.optim.evaluate`: held-out profiles (or every
window of the user's logs) read with the hard encoder, each region's RMS error summarised over
profiles beside the paper's LAE, and the fixed test suite's motion kinds
(:func:`lae_jax.motion_kinds.test_suite`) against the paper's gains with the targets of
:func:`tuning.optim.generalise.targets`.
"""
from __future__ import annotations

import jax

from lae_jax import metrics
from lae_jax.estimation_set import estimation_set, pooled_errors

from tuning.optim.evaluate import held_out_key, summarise

_POOLED = ("rms_all", "rms_low_velocity", "rms_low_acceleration")


def peer_held_out(entry, values, held, spec) -> dict:
    """The peer and the paper's LAE on the held-out set: pooled RMS and per-profile summaries.

    Parameters
    ----------
    entry : tuning.optim.registry.Entry
        The peer.
    values : dict
        Its values by name.
    held : EstimationSet
        Held-out set (prepared for the peer by :func:`tuning.optim.registry.prepare`).
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    dict
        ``{"tuned": ..., "paper_lae": ...}``, each with ``params``, ``pooled`` and every region
        error of :func:`lae_jax.metrics.region_errors` summarised by :func:`summarise`.
    """
    from tuning.optim import registry

    out = {}
    paper = registry.get("lae")
    for label, est, vals in (("tuned", entry, values), ("paper_lae", paper, paper.start)):
        a = est.estimate(registry.estimate_values(est, vals), held, spec, None)
        err = metrics.region_errors(a, held.a_true, held.v_true, spec.Ts)
        out[label] = {"params": vals, "pooled": dict(zip(_POOLED, map(float, pooled_errors(a, held)))),
                      **{k: summarise(getattr(err, k)) for k in err._fields}}
    return out


def evaluate_peer(gains: dict, setup, seed: int = 0, n_profiles: int = 64, n_periods: int = 2500,
                  held_out=None) -> dict:
    """Evaluate a peer's gains file on held-out motion and on the test suite.

    Parameters
    ----------
    gains : dict
        Checked content of a peer's ``gains.json``.
    setup : lae_jax.rig_setup.RigSetup
        The rig (its spec must be the file's: :func:`peer_setup`).
    seed : int
        Seed of the held-out profiles (:func:`tuning.optim.evaluate.held_out_key`, never a tuning key).
    n_profiles, n_periods : int
        Held-out profiles and their length.
    held_out : tuple, optional
        ``(EstimationSet, label)`` of the user's windows, replacing the profiles.

    Returns
    -------
    dict
        ``estimator``, ``setup``, ``held_out`` (:func:`peer_held_out`), ``test_suite`` (pooled and
        per kind against the paper's gains, with ``targets``).
    """
    from lae_jax.motion_kinds import test_suite
    from tuning.optim import registry
    from tuning.optim.generalise import scores_against_paper, targets

    for label, val in (("n_profiles", n_profiles), ("n_periods", n_periods)):
        if isinstance(val, bool) or not isinstance(val, int) or val < 1:
            raise ValueError(f"{label} must be an integer >= 1, got {val!r}")
    entry = registry.get(gains["estimator"])
    spec, vmax = setup.spec, setup.vmax
    if held_out is None:
        held = estimation_set(jax.random.split(held_out_key(seed))[0], n_profiles, n_periods, spec, vmax=vmax)
        family = f"lae_jax.profiles.random_family (vmax {vmax:g} m/s), held-out key of seed {seed}"
    else:
        held, family = held_out
    values = gains["params"]
    out = peer_held_out(entry, values, registry.prepare(entry, held, spec), spec)
    test = test_suite(spec, n_periods=n_periods, vmax=vmax)
    a = registry.estimate_set(entry, values, test.data, spec)
    suite = scores_against_paper(a, test.data, spec, test.kind, test.kinds)
    suite["set"] = "lae_jax.motion_kinds.test_suite (fixed key)"
    suite["targets"] = targets(suite)
    return {"estimator": entry.name, "setup": {"rig": setup.describe(), "profiles": family, "seed": seed,
                                               "quantiser": "hard"},
            "held_out": out, "test_suite": suite}


def peer_setup(gains: dict, model=None):
    """The rig of a peer's gains file: the paper-like rig on its spec, or ``model`` if they agree.

    Parameters
    ----------
    gains : dict
        Checked content of a peer's ``gains.json``.
    model : lae_jax.rig_setup.RigSetup, optional
        The rig of ``--model``.

    Returns
    -------
    lae_jax.rig_setup.RigSetup

    Raises
    ------
    ValueError
        Where the file's ``Ts``, ``resolution``, ``clock_period`` or ``substeps`` disagrees with
        the model's (named).
    """
    from lae_jax.rig_setup import paper_setup
    from tuning.optim.gainsfile import check_agrees, gains_spec

    spec = gains_spec(gains)
    if model is None:
        return paper_setup(spec)
    check_agrees([(k, getattr(spec, k), getattr(model.spec, k)) for k in ("Ts", "resolution", "clock_period", "substeps")],
                 model.name)
    return model
