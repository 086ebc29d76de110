"""Choosing between the combined estimator and its own LAE on validation motion.

The combined rule switches samples from the LAE to ND; it is worth exporting only when it is
clearly better on motion it was not tuned on.  The rule (docs/tuning.md, "Generalisation"):
the combined estimator is chosen when its pooled RMS error on the validation set is at least
``min_gain`` (3 %) below that of its own LAE (same bandwidth and damping, no switching) *and* the
upper end of a paired bootstrap interval of the ratio ``rms_combined / rms_lae`` (95 %, profiles
resampled with replacement, 1000 resamples, fixed seed) is below 1; otherwise the plain LAE.
The same rule decides whether ``lae-tune tune`` exports the blended edge LAE instead of the chosen
M/T design (``names``).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

MIN_GAIN = 0.03
N_BOOT = 1000
LEVEL = 0.95
BOOT_SEED = 0


class Selection(NamedTuple):
    """Outcome of :func:`select_estimator`.

    Attributes
    ----------
    estimator : str
        The chosen one of ``candidate`` and ``incumbent``.
    candidate, incumbent : str
        The estimator that must prove itself (``"combined"``) and the one kept otherwise (``"lae"``).
    rms_candidate, rms_incumbent : float
        Pooled RMS errors (m/s^2).
    ratio : float
        ``rms_candidate / rms_incumbent``.
    ci_low, ci_high : float
        Bootstrap interval of the ratio.
    reason : str
        Why, with the numbers.
    """

    estimator: str
    candidate: str
    incumbent: str
    rms_candidate: float
    rms_incumbent: float
    ratio: float
    ci_low: float
    ci_high: float
    reason: str


def profile_sums(a, a_true, mask):
    """Per-profile sum of squared errors and sample count over ``mask``.

    Parameters
    ----------
    a, a_true : array [K, B]
        Estimate and truth.
    mask : bool array [K, B]
        Samples that count (e.g. ``EstimationSet.keep``).

    Returns
    -------
    tuple of numpy.ndarray
        ``(ss, n)``, each [B].
    """
    err = jnp.where(mask, jnp.asarray(a) - jnp.asarray(a_true), 0.0)
    return np.asarray(jnp.sum(err * err, axis=0), float), np.asarray(jnp.sum(mask, axis=0), float)


def bootstrap_ratio(ss_num, ss_den, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = BOOT_SEED):
    """Pooled RMS ratio of two estimators on the same profiles and its paired bootstrap interval.

    Both estimators are scored on the same samples, so the pooled RMS ratio is
    ``sqrt(sum ss_num / sum ss_den)``; each resample draws profiles with replacement and uses
    the same draw for both (paired).

    Parameters
    ----------
    ss_num, ss_den : array_like [B]
        Per-profile sums of squared errors (:func:`profile_sums`), B >= 2.
    n_boot : int
        Resamples, >= 1.
    level : float
        Coverage of the percentile interval, in (0, 1).
    seed : int
        Seed of the resampling (NumPy's ``default_rng``).

    Returns
    -------
    tuple of float
        ``(ratio, low, high)``.

    Raises
    ------
    ValueError
        For mismatched or too short inputs, non-finite or negative sums, or bad settings.
    """
    num, den = np.asarray(ss_num, float), np.asarray(ss_den, float)
    if num.ndim != 1 or num.shape != den.shape or num.size < 2:
        raise ValueError(f"ss_num and ss_den must be 1-D of the same length >= 2, got {num.shape} and {den.shape}")
    for name, arr in (("ss_num", num), ("ss_den", den)):
        if not np.isfinite(arr).all() or (arr < 0).any():
            raise ValueError(f"{name} must be finite and >= 0")
    if den.sum() <= 0:
        raise ValueError("ss_den sums to 0: the reference estimator has no error to compare with")
    if not isinstance(n_boot, int) or isinstance(n_boot, bool) or n_boot < 1:
        raise ValueError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    if not 0 < level < 1:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    idx = np.random.default_rng(seed).integers(0, num.size, (n_boot, num.size))
    boot = np.sqrt(num[idx].sum(axis=1) / np.maximum(den[idx].sum(axis=1), np.finfo(float).tiny))
    tail = 100 * (1 - level) / 2
    return float(np.sqrt(num.sum() / den.sum())), float(np.percentile(boot, tail)), float(np.percentile(boot, 100 - tail))


def select_estimator(ss_combined, ss_lae, n, min_gain: float = MIN_GAIN, n_boot: int = N_BOOT,
                     level: float = LEVEL, seed: int = BOOT_SEED, names=("combined", "lae")) -> Selection:
    """The combined estimator if it is significantly better than its own LAE, else the LAE.

    Parameters
    ----------
    ss_combined, ss_lae : array_like [B]
        Per-profile sums of squared errors of the two on the same validation samples (the
        candidate's, then the incumbent's).
    n : array_like [B]
        Samples per profile (the same for both).
    min_gain : float
        Required relative reduction of the pooled RMS, in [0, 1).
    n_boot, level, seed
        Bootstrap settings (:func:`bootstrap_ratio`).
    names : tuple of str
        ``(candidate, incumbent)``.

    Returns
    -------
    Selection

    Raises
    ------
    ValueError
        For bad inputs (see :func:`bootstrap_ratio`) or ``min_gain`` outside [0, 1).
    """
    if not 0 <= min_gain < 1:
        raise ValueError(f"min_gain must lie in [0, 1), got {min_gain!r}")
    counts = np.asarray(n, float)
    if counts.shape != np.shape(ss_combined) or counts.sum() <= 0:
        raise ValueError(f"n must give the samples of each of the {np.size(ss_combined)} profiles, got shape {counts.shape}")
    ratio, lo, hi = bootstrap_ratio(ss_combined, ss_lae, n_boot, level, seed)
    total = counts.sum()
    rms_c = float(np.sqrt(np.sum(ss_combined) / total))
    rms_l = float(np.sqrt(np.sum(ss_lae) / total))
    better = ratio <= 1.0 - min_gain
    significant = hi < 1.0
    cand, inc = names
    numbers = (f"validation pooled RMS {rms_c:.4g} ({cand}) against {rms_l:.4g} m/s^2 ({inc}), ratio "
               f"{ratio:.4f}, {100 * level:.0f} % bootstrap interval [{lo:.4f}, {hi:.4f}]")
    if better and significant:
        return Selection(cand, cand, inc, rms_c, rms_l, ratio, lo, hi,
                         f"{cand}: {numbers}; at least {100 * min_gain:.0f} % below and the interval below 1")
    why = []
    if not better:
        why.append(f"not {100 * min_gain:.0f} % below {inc}")
    if not significant:
        why.append("the interval reaches 1")
    return Selection(inc, cand, inc, rms_c, rms_l, ratio, lo, hi, f"{inc}: {numbers}; " + " and ".join(why))
