"""Gains that hold beyond the training family: validation choice, noise-gain bound, bounds and test report.

Three disjoint sets (docs/tuning.md, "Generalisation"):

* training: the embedded family (:func:`lae_jax.profiles.random_family`), searched on;
* validation: other kinds of motion (:func:`lae_jax.motion_kinds.motion_set` from
  :func:`lae_jax.motion_kinds.validation_key`), on which the exported design is chosen among the
  open-loop stage's candidates, and the combined rule is kept only when it is significantly
  better than its own LAE (:func:`lae_jax.selection.select_estimator`);
* test: the fixed :func:`lae_jax.motion_kinds.test_suite`, used for nothing but the report.

The open-loop objective carries a bound on the LAE's noise gain: the peak of ``|a_e/a|``
(:func:`lae_jax.estimators.response.peak_gain_db`) above :data:`NOISE_LIMIT_DB` multiplies the
objective by ``1 + NOISE_PENALTY_PER_DB * excess``, so the damping is decided by the bound, not by
the search box.
"""
from __future__ import annotations

import jax
import numpy as np

from lae_jax.estimation_set import pooled_errors
from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.response import PEAK_LIMIT_DB, peak_gain_db
from lae_jax.selection import profile_sums, select_estimator

from tuning.optim import objectives as obj
from tuning.optim.space import BOUNDS, ESTIMATOR_PARAMS, PAPER, TunableGains

NOISE_LIMIT_DB = PEAK_LIMIT_DB
#: Relative increase of the objective per dB of peak above the limit: a near-hard constraint
#: (0.1 dB over the limit costs as much as doubling the error).
NOISE_PENALTY_PER_DB = 10.0
#: A parameter within this fraction of its box (in the normalised coordinate the sigmoid gives,
#: log-scaled for log parameters) sits on a bound.
BOUND_TOLERANCE = 0.01
#: The targets on the test suite: tuned over paper pooled, and in each kind.
TARGET_POOLED = 0.30
TARGET_PER_KIND = 0.40
#: Validation motions of each kind drawn by ``lae-tune tune`` (48 motions in all).
VALIDATION_PER_KIND = 16


def noise_gain_db(gains: TunableGains, spec, mapping: str = "pole_matched"):
    """Peak of ``|a_e/a|`` of the LAE with these gains, in dB (differentiable).

    Parameters
    ----------
    gains : TunableGains
        Bandwidth and damping (the rest is unused).
    spec : EncoderSpec
        Sampling.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    jax.Array
    """
    return peak_gain_db(lae_gains(gains.wb_hz, gains.zeta, spec.Ts, mapping), spec.Ts)


def bounded_objective(gains: TunableGains, data, spec, *args, mapping: str = "pole_matched",
                      limit_db: float = NOISE_LIMIT_DB, **kwargs):
    """:func:`tuning.optim.objectives.open_loop_objective` with the noise-gain bound as a penalty.

    Parameters
    ----------
    gains : TunableGains
        Gains (traced or concrete).
    data : EstimationSet
        Batch.
    spec : EncoderSpec
        Encoder and sampling.
    *args, **kwargs
        Passed on to :func:`tuning.optim.objectives.open_loop_objective`.
    mapping : str
        LAE gain mapping.
    limit_db : float
        Bound on the peak of ``|a_e/a|`` in dB.

    Returns
    -------
    jax.Array
        The objective times ``1 + NOISE_PENALTY_PER_DB * max(0, peak_db - limit_db)``.
    """
    value = obj.open_loop_objective(gains, data, spec, *args, mapping=mapping, **kwargs)
    excess = jax.nn.relu(noise_gain_db(gains, spec, mapping) - limit_db)
    return value * (1.0 + NOISE_PENALTY_PER_DB * excess)


def choose_on_validation(stage: dict, shortlist, val_data, spec, estimator: str, mapping: str = "pole_matched",
                         bounds=None):
    """Pick the open-loop stage's candidate with the best validation objective.

    Parameters
    ----------
    stage : dict
        The open-loop stage's report (``methods[name]["gains"]``).
    shortlist : list of (theta, value)
        The shortlist (unconstrained points).
    val_data : EstimationSet
        Validation set.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : {"lae", "combined"}
        Estimator tuned.
    mapping : str
        LAE gain mapping.
    bounds : dict, optional
        Search bounds (default :data:`tuning.optim.space.BOUNDS`).

    Returns
    -------
    tuple
        ``(gains, table)``: the chosen :class:`TunableGains` and, per candidate, its training
        and validation objectives.
    """
    from tuning.optim.search import describe

    cands = [(name, TunableGains(**m["gains"]), m["best_objective"]) for name, m in stage["methods"].items()]
    cands += [(f"shortlist_{i}", TunableGains(**describe(th, bounds)), v) for i, (th, v) in enumerate(shortlist)]
    hard = jax.jit(lambda g: bounded_objective(g, val_data, spec, estimator, mapping=mapping))
    rows = []
    for name, g, train_value in cands:
        rows.append({"candidate": name, "training_objective": float(train_value),
                     "validation_objective": float(hard(g)), "noise_gain_db": float(noise_gain_db(g, spec, mapping)),
                     **{k: float(v) for k, v in g._asdict().items()}})
    best = min(range(len(rows)), key=lambda i: rows[i]["validation_objective"])
    return cands[best][1], {"candidates": rows, "chosen": rows[best]["candidate"],
                            "paper_validation_objective": float(hard(PAPER))}


def combined_or_lae(gains: TunableGains, val_data, spec, mapping: str = "pole_matched", **rule):
    """Apply the selection rule to the combined estimator with ``gains`` and its own LAE.

    Parameters
    ----------
    gains : TunableGains
        Tuned gains of the combined estimator.
    val_data : EstimationSet
        Validation set.
    spec : EncoderSpec
        Encoder and sampling.
    mapping : str
        LAE gain mapping.
    **rule
        Settings of :func:`lae_jax.selection.select_estimator`.

    Returns
    -------
    lae_jax.selection.Selection
    """
    ss = {}
    for est in ("combined", "lae"):
        a, _ = obj.estimate(gains, val_data, spec, est, "hard", mapping=mapping)
        ss[est], n = profile_sums(a, val_data.a_true, val_data.keep)
    return select_estimator(ss["combined"], ss["lae"], n, **rule)


def bounds_report(gains: TunableGains, estimator: str, bounds=None, tol: float = BOUND_TOLERANCE) -> dict:
    """Which tuned parameters sit on a search bound.

    A parameter sits on a bound when its normalised coordinate in the box (``sigmoid(theta)``:
    0 at the lower bound, 1 at the upper, in log space for log parameters) is within ``tol`` of
    0 or 1.

    Parameters
    ----------
    gains : TunableGains
        Tuned gains.
    estimator : {"lae", "combined"}
        Which parameters were tuned (:data:`tuning.optim.space.ESTIMATOR_PARAMS`).
    bounds : dict, optional
        Search bounds (default :data:`tuning.optim.space.BOUNDS`).
    tol : float
        Tolerance in the normalised coordinate, in (0, 0.5).

    Returns
    -------
    dict
        Per tuned parameter ``{value, lo, hi, fraction, on_bound}`` (``on_bound`` is
        ``"lower"``, ``"upper"`` or None), and ``on_bound``: the names that sit on one.
    """
    names = ESTIMATOR_PARAMS[estimator]
    return box_report({n: float(getattr(gains, n)) for n in names}, bounds or BOUNDS, names, tol)


def box_report(values: dict, bounds: dict, names, tol: float = BOUND_TOLERANCE) -> dict:
    """:func:`bounds_report` of any tuned values in their boxes (a peer's, for instance).

    Parameters
    ----------
    values : dict
        Tuned values by name.
    bounds : dict
        ``name -> (lo, hi, log)``.
    names : sequence of str
        The parameters the search tuned.
    tol : float
        Tolerance in the normalised coordinate, in (0, 0.5).

    Returns
    -------
    dict
        As :func:`bounds_report`.
    """
    if not 0 < tol < 0.5:
        raise ValueError(f"tol must lie in (0, 0.5), got {tol!r}")
    out = {}
    for name in names:
        lo, hi, log = bounds[name]
        value = float(values[name])
        frac = (np.log(value / lo) / np.log(hi / lo)) if log else (value - lo) / (hi - lo)
        side = "lower" if frac <= tol else "upper" if frac >= 1 - tol else None
        out[name] = {"value": value, "lo": lo, "hi": hi, "fraction": float(frac), "on_bound": side}
    return {"parameters": out, "on_bound": [k for k, v in out.items() if v["on_bound"]], "tolerance": tol}


def set_scores(gains: TunableGains, estimator: str, data, spec, kind=None, kinds=(), mapping: str = "pole_matched") -> dict:
    """Pooled RMS of the tuned and the paper's estimator on one set, overall and per kind.

    The paper's gains run in the paper's combined estimator, whatever is tuned.

    Parameters
    ----------
    gains : TunableGains
        Tuned gains.
    estimator : {"lae", "combined"}
        Exported estimator.
    data : EstimationSet
        The set.
    spec : EncoderSpec
        Encoder and sampling.
    kind : array [B], optional
        Kind index of each profile.
    kinds : tuple of str
        Names of the kinds.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    dict
        ``{"pooled": {tuned, paper, ratio}, "per_kind": {name: {...}}, "profiles": B}``.
    """
    a_t, _ = obj.estimate(gains, data, spec, estimator, "hard", mapping=mapping)
    return scores_against_paper(a_t, data, spec, kind, kinds, mapping)


def paper_estimate(data, spec, mapping: str = "pole_matched"):
    """The baseline of every ratio: the paper's gains in the paper's combined estimator, hard rule.

    Parameters
    ----------
    data : EstimationSet
        The set.
    spec : EncoderSpec
        Encoder and sampling.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    jax.Array
        ``a`` [K, B].
    """
    return obj.estimate(PAPER, data, spec, "combined", "hard", mapping=mapping)[0]


def scores_against_paper(a_t, data, spec, kind=None, kinds=(), mapping: str = "pole_matched", a_paper=None) -> dict:
    """:func:`set_scores` of given estimates ``a_t`` (any estimator's, e.g. a peer's).

    Parameters
    ----------
    a_t : array [K, B]
        The tuned estimator's accelerations on ``data``.
    data, spec, kind, kinds, mapping
        As in :func:`set_scores`.
    a_paper : array [K, B], optional
        :func:`paper_estimate` of ``data``, for callers scoring many estimates on one set.

    Returns
    -------
    dict
    """
    a_p = paper_estimate(data, spec, mapping) if a_paper is None else a_paper

    def score(cols):
        sub = data._replace(a_true=data.a_true[:, cols], keep=data.keep[:, cols], low_vel=data.low_vel[:, cols],
                            low_acc=data.low_acc[:, cols])
        t, p = float(pooled_errors(a_t[:, cols], sub)[0]), float(pooled_errors(a_p[:, cols], sub)[0])
        return {"tuned_rms": t, "paper_rms": p, "ratio": t / p}

    out = {"pooled": score(np.arange(data.a_true.shape[1])), "profiles": int(data.a_true.shape[1])}
    if kind is not None:
        out["per_kind"] = {name: score(np.nonzero(np.asarray(kind) == i)[0]) for i, name in enumerate(kinds)}
    return out


def peer_generalisation(entry, values, training, spec, seed: int, vmax: float = 0.1,
                        per_kind: int = VALIDATION_PER_KIND, validation=None) -> dict:
    """Training, validation and test side by side for a peer estimator (nothing is chosen on validation).

    Parameters
    ----------
    entry : tuning.optim.registry.Entry
        The peer.
    values : dict or array
        Its tuned values (as ``entry.estimate`` takes them).
    training : EstimationSet
        Its training set.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed (the validation key is :func:`lae_jax.motion_kinds.validation_key`).
    vmax : float
        Peak speed of the validation motions and the test suite in m/s.
    per_kind : int
        Validation motions of each kind.
    validation : lae_jax.motion_kinds.KindSet, optional
        The validation set already drawn (that of ``seed`` and ``per_kind``).

    Returns
    -------
    dict
        As the ``generalisation`` block of the LAE's report, without bounds and noise gain.
    """
    from lae_jax.motion_kinds import motion_set, test_suite, validation_key
    from tuning.optim import registry

    n_periods = int(training.a_true.shape[0])
    val = motion_set(validation_key(seed), per_kind, n_periods, spec, vmax) if validation is None else validation
    test = test_suite(spec, n_periods=n_periods, vmax=vmax)

    def estimate(data):
        return entry.estimate(values, registry.prepare(entry, data, spec), spec, None)

    sets = {"training": scores_against_paper(estimate(training), training, spec),
            "validation": scores_against_paper(estimate(val.data), val.data, spec, val.kind, val.kinds),
            "test": scores_against_paper(estimate(test.data), test.data, spec, test.kind, test.kinds)}
    sets["training"]["set"] = "the tuning's training set"
    sets["validation"]["set"] = "lae_jax.motion_kinds.motion_set(validation_key(seed)), reported only"
    sets["test"]["set"] = "lae_jax.motion_kinds.test_suite (fixed key)"
    return {"baseline": "the paper's gains in the paper's combined estimator", "exported_estimator": entry.name,
            "sets": sets, "targets": targets(sets["test"])}


def targets(test: dict, pooled: float = TARGET_POOLED, per_kind: float = TARGET_PER_KIND) -> dict:
    """Whether the test-suite targets are met, with the numbers.

    Parameters
    ----------
    test : dict
        :func:`set_scores` on the test suite.
    pooled, per_kind : float
        Targets on the ratio tuned / paper.

    Returns
    -------
    dict
    """
    worst = max(test["per_kind"], key=lambda k: test["per_kind"][k]["ratio"])
    return {"pooled": {"ratio": test["pooled"]["ratio"], "target": pooled, "met": test["pooled"]["ratio"] <= pooled},
            "per_kind": {"worst_kind": worst, "ratio": test["per_kind"][worst]["ratio"], "target": per_kind,
                         "met": all(v["ratio"] <= per_kind for v in test["per_kind"].values())}}


def validation_stage(stage: dict, shortlist, spec, estimator: str, seed: int, n_periods: int, vmax: float = 0.1,
                     mapping: str = "pole_matched", bounds=None, per_kind: int = VALIDATION_PER_KIND):
    """Draw the validation set, choose the design on it and apply the combined-or-LAE rule.

    Parameters
    ----------
    stage : dict
        The open-loop stage's report; ``stage["validation"]`` is filled in.
    shortlist : list of (theta, value)
        The open-loop shortlist.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : {"lae", "combined"}
        Estimator tuned.
    seed : int
        Run seed (the validation key is :func:`lae_jax.motion_kinds.validation_key`).
    n_periods : int
        Periods per motion.
    vmax : float
        Peak speed of the motions in m/s.
    mapping : str
        LAE gain mapping.
    bounds : dict, optional
        Search bounds.
    per_kind : int
        Validation motions of each kind.

    Returns
    -------
    tuple
        ``(gains, exported_estimator, validation_set)``.
    """
    from lae_jax.motion_kinds import motion_set, validation_key

    val = motion_set(validation_key(seed), per_kind, n_periods, spec, vmax)
    gains, table = choose_on_validation(stage, shortlist, val.data, spec, estimator, mapping, bounds)
    exported = estimator
    if estimator == "combined":
        sel = combined_or_lae(gains, val.data, spec, mapping)
        table["selection"] = sel._asdict()
        exported = sel.estimator
    table["set"] = {"generator": "lae_jax.motion_kinds.motion_set", "key": "validation_key(seed)",
                    "kinds": list(val.kinds), "per_kind": per_kind, "vmax": vmax}
    stage["validation"] = table
    return gains, exported, val


def generalisation_report(gains: TunableGains, estimator: str, training, validation, spec, vmax: float = 0.1,
                          mapping: str = "pole_matched", bounds=None) -> dict:
    """Training, validation and test side by side, the bounds the result sits on and its noise gain.

    Parameters
    ----------
    gains : TunableGains
        Exported gains.
    estimator : {"lae", "combined"}
        Exported estimator.
    training : EstimationSet
        Training batch.
    validation : lae_jax.motion_kinds.KindSet
        Validation set.
    spec : EncoderSpec
        Encoder and sampling.
    vmax : float
        Peak speed of the test suite in m/s.
    mapping : str
        LAE gain mapping.
    bounds : dict, optional
        Search bounds.

    Returns
    -------
    dict
    """
    from lae_jax.motion_kinds import test_suite

    n_periods = int(training.a_true.shape[0])
    test = test_suite(spec, n_periods=n_periods, vmax=vmax)
    sets = {"training": set_scores(gains, estimator, training, spec, mapping=mapping),
            "validation": set_scores(gains, estimator, validation.data, spec, validation.kind, validation.kinds, mapping),
            "test": set_scores(gains, estimator, test.data, spec, test.kind, test.kinds, mapping)}
    sets["training"]["set"] = "lae_jax.profiles.random_family"
    sets["validation"]["set"] = "lae_jax.motion_kinds.motion_set(validation_key(seed))"
    sets["test"]["set"] = "lae_jax.motion_kinds.test_suite (fixed key)"
    return {"baseline": "the paper's gains in the paper's combined estimator", "exported_estimator": estimator,
            "sets": sets, "targets": targets(sets["test"]),
            "bounds": bounds_report(gains, estimator, bounds),
            "noise_gain": {"peak_db": float(noise_gain_db(gains, spec, mapping)), "limit_db": NOISE_LIMIT_DB,
                           "penalty_per_db": NOISE_PENALTY_PER_DB}}
