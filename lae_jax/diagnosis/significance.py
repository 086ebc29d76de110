"""Block bootstrap of a held-out RMS ratio: is one fit's residual significantly lower than another's?"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.diagnosis import identify as idf

BOOTSTRAP = 400
BLOCK_S = 0.1  # bootstrap block length: a few times the filter memory (1/cutoff), so blocks are nearly independent


def held_out_blocks(prep: idf.Prepared, fit: idf.Fit, block: int) -> list:
    """Per-block sums of squared held-out residuals and sample counts.

    Parameters
    ----------
    prep : Prepared
    fit : Fit
    block : int
        Samples per block.

    Returns
    -------
    list of tuple
        ``[(sums, counts) of the force residual, (sums, counts) of the controller residual]``,
        arrays over the blocks (zeros where a residual is absent).
    """
    n = prep.t.shape[0]
    ids = np.arange(n) // block
    nb = ids[-1] + 1
    out = []
    for r, w in ((fit.residual, prep.held), (fit.residual_u, prep.held_u)):
        if r is None or not np.any(w):
            out.append((np.zeros(nb), np.zeros(nb)))
            continue
        w = np.asarray(w, float)
        out.append((np.bincount(ids, w * r * r, nb), np.bincount(ids, w, nb)))
    return out


def _mse_from(blocks, idx):
    total = 0.0
    for s, c in blocks:
        cs = c[idx].sum(axis=-1)
        total = total + np.where(cs > 0, s[idx].sum(axis=-1) / np.maximum(cs, 1e-300), 0.0)
    return total


def bootstrap_ratio(prep: idf.Prepared, fit: idf.Fit, base: idf.Fit, n_boot: int = BOOTSTRAP, seed: int = 0,
                    block_s: float = BLOCK_S):
    """Held-out ``rmse(fit) / rmse(base)`` and its 95 % block-bootstrap interval.

    Parameters
    ----------
    prep : Prepared
    fit, base : Fit
    n_boot : int
        Bootstrap resamples.
    seed : int
        Resampling seed.
    block_s : float
        Block length in s.

    Returns
    -------
    tuple of float
        ``(ratio, low, high)``.
    """
    block = max(1, int(round(block_s / prep.Ts)))
    a, b = held_out_blocks(prep, fit, block), held_out_blocks(prep, base, block)
    used = np.where((a[0][1] + a[1][1]) > 0)[0]
    rng = np.random.default_rng(seed)
    idx = used[rng.integers(0, used.size, (n_boot, used.size))]
    ratio = np.sqrt(_mse_from(a, idx) / _mse_from(b, idx))
    point = math.sqrt(float(_mse_from(a, used[None])[0]) / float(_mse_from(b, used[None])[0]))
    lo, hi = np.percentile(ratio, [2.5, 97.5])
    return point, float(lo), float(hi)
