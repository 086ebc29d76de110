"""The residual a perfect model would still leave, and the verdict on the final one.

A model that explains a log leaves the force residual of its measurement: the encoder's
quantisation, carried into the acceleration estimate by the low-pass and two differences, and a
broadband force (process noise, noise on the logged ``u``).  Both are estimated here from the log
itself:

* quantisation: exact for a white rounding error of variance ``q^2 / 12`` through the linear chain
  of the estimates (``lowpass`` -> central difference twice -> ``mass a + viscous v`` -> ``lowpass``
  again, :mod:`lae_jax.diagnosis.identify`), integrated on the FFT grid;
* the broadband force: from the residual's own lagged differences.  A model error varies with the
  motion, slowly beside the filter's cut-off, so it barely changes over a lag of a quarter cut-off
  period, while a broadband force decorrelates over it with the known autocorrelation of the
  filter.  ``E[(r[k+L] - r[k])^2] = 2 (C(0) - C(L))`` is fitted with the quantisation's
  autocorrelation (known) plus ``sigma^2`` times the filtered white force's (known shape).

The floor is ``sqrt(C_q(0) + sigma^2 c_w(0))`` (plus the controller residual's own broadband part,
from its lag-1 differences).  A final held-out residual whose 95 % lower bound (block bootstrap)
is above :data:`UNEXPLAINED_FACTOR` times the floor is *unexplained*; one whose upper bound is
within it is *explained*; between the two (a residual carried by a few blocks) it is
*undecided*.  For the last two the report gives its size, its shape against time, velocity and
position, and the closest candidate.
"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.diagnosis import identify as idf

UNEXPLAINED_FACTOR = 1.5  # a final residual above 1.5x the floor at 95 % confidence is unexplained
LAG_CYCLES = 0.25  # lag of the differences, in cut-off periods
SHAPE_BINS = 24  # bins of the shape of an unexplained residual
BOOT = 400


def _responses(n: int, Ts: float, cutoff_hz: float, mass: float, viscous: float):
    """Frequencies and squared gains of the quantisation and of a white force to the force residual."""
    f = np.fft.rfftfreq(n, Ts)
    h = 1.0 / (1.0 + (f / cutoff_hz) ** (2 * idf.FILTER_ORDER))  # one zero-phase low-pass
    d1 = np.sin(2 * math.pi * f * Ts) / Ts  # |central difference|
    g_q = (h * h) ** 2 * ((mass * d1 * d1) ** 2 + (viscous * d1) ** 2)  # LP, D, D, then the column LP
    g_w = h * h  # a force reaches the residual through the target's low-pass
    return f, g_q, g_w


def _autocovariance(f, s, lags_s):
    """``C(tau) = int S(f) cos(2 pi f tau) df`` for a one-sided density ``S`` on the grid ``f``."""
    df = f[1] - f[0]
    return np.array([np.sum(s * np.cos(2 * math.pi * f * tau)) * df for tau in np.atleast_1d(lags_s)])


def _lagged_msd(r, mask, lag: int) -> float:
    """Mean squared difference at ``lag`` over pairs of used samples."""
    r, mask = np.asarray(r, float), np.asarray(mask, bool)
    ok = mask[lag:] & mask[:-lag]
    if ok.sum() < 10:
        return math.nan
    return float(np.mean((r[lag:] - r[:-lag])[ok] ** 2))


def noise_floor(prep: idf.Prepared, fit: idf.Fit, resolution: float) -> dict:
    """The RMS force residual expected from quantisation and broadband noise alone.

    Parameters
    ----------
    prep : Prepared
    fit : Fit
        The final model's fit (its held-out residual gives the broadband level).
    resolution : float
        Encoder resolution in m.

    Returns
    -------
    dict
        ``floor`` (N, RMS, force and controller residual together as ``rmse_held``),
        ``quantisation`` and ``broadband`` (N, RMS parts of the force residual), ``controller`` (N,
        the controller residual's broadband part), ``lag_s``.
    """
    if not resolution > 0:
        raise ValueError(f"resolution must be > 0, got {resolution!r}")
    n = max(4096, int(2 ** math.ceil(math.log2(prep.t.shape[0]))))
    mass, viscous = float(fit.rig.mass), float(fit.rig.viscous)
    f, g_q, g_w = _responses(n, prep.Ts, prep.cutoff_hz, mass, viscous)
    s_x = (resolution ** 2 / 12.0) / (0.5 / prep.Ts)  # one-sided density of a white rounding error
    lag = max(1, int(round(LAG_CYCLES / (prep.cutoff_hz * prep.Ts))))
    c_q = _autocovariance(f, s_x * g_q, [0.0, lag * prep.Ts])
    c_w = _autocovariance(f, g_w, [0.0, lag * prep.Ts])  # per unit one-sided density of the force
    msd = _lagged_msd(fit.residual, prep.held, lag)
    d_q, d_w = 2 * (c_q[0] - c_q[1]), 2 * (c_w[0] - c_w[1])
    density = max(0.0, (msd - d_q) / d_w) if math.isfinite(msd) else 0.0
    quant, broad = math.sqrt(max(c_q[0], 0.0)), math.sqrt(density * c_w[0])
    ctrl = 0.0
    if fit.residual_u is not None and np.any(prep.held_u):
        m = _lagged_msd(fit.residual_u, prep.held_u, 1)
        ctrl = math.sqrt(0.5 * m) if math.isfinite(m) else 0.0
    return {"floor": math.sqrt(quant ** 2 + broad ** 2 + ctrl ** 2), "quantisation": quant, "broadband": broad,
            "controller": ctrl, "lag_s": lag * prep.Ts}


def rmse_interval(prep: idf.Prepared, fit: idf.Fit, n_boot: int = BOOT, seed: int = 0, block_s: float = 0.1):
    """95 % block-bootstrap interval of the held-out RMS residual of ``fit``.

    Parameters
    ----------
    prep : Prepared
    fit : Fit
    n_boot : int
        Bootstrap resamples.
    seed : int
        Resampling seed.
    block_s : float
        Block length in s.

    Returns
    -------
    tuple of float
        ``(low, high)`` in N.
    """
    from lae_jax.diagnosis.significance import _mse_from, held_out_blocks

    blocks = held_out_blocks(prep, fit, max(1, int(round(block_s / prep.Ts))))
    used = np.where((blocks[0][1] + blocks[1][1]) > 0)[0]
    rng = np.random.default_rng(seed)
    idx = used[rng.integers(0, used.size, (n_boot, used.size))]
    lo, hi = np.percentile(np.sqrt(_mse_from(blocks, idx)), [2.5, 97.5])
    return float(lo), float(hi)


def residual_shape(prep: idf.Prepared, fit: idf.Fit) -> dict:
    """How much of the held-out force residual's variance follows time, velocity or position.

    Each is the share of the variance explained by the residual's means in :data:`SHAPE_BINS`
    equally populated bins of that variable (an analysis of variance).

    Parameters
    ----------
    prep : Prepared
    fit : Fit

    Returns
    -------
    dict
        ``time``, ``velocity``, ``position`` (fractions in [0, 1]) and ``dominant`` (the largest).
    """
    w = np.asarray(prep.held, bool)
    r = np.asarray(fit.residual, float)[w]
    out = {}
    for name, z in (("time", prep.t), ("velocity", prep.v), ("position", prep.x)):
        z = np.asarray(z, float)[w]
        edges = np.quantile(z, np.linspace(0, 1, SHAPE_BINS + 1)[1:-1])
        ids = np.searchsorted(edges, z)
        counts = np.bincount(ids, minlength=SHAPE_BINS)
        means = np.bincount(ids, r, SHAPE_BINS) / np.maximum(counts, 1)
        total = float(np.sum((r - r.mean()) ** 2))
        out[name] = float(np.sum(counts * (means - r.mean()) ** 2) / total) if total > 0 else 0.0
    out["dominant"] = max(("time", "velocity", "position"), key=out.get)
    return out


def verdict(prep: idf.Prepared, fit: idf.Fit, resolution: float, closest: str | None = None, seed: int = 0) -> dict:
    """``explained``, ``unexplained`` or ``undecided``: the final held-out residual against the noise floor.

    Parameters
    ----------
    prep : Prepared
    fit : Fit
        The final model's fit.
    resolution : float
        Encoder resolution in m.
    closest : str, optional
        The best candidate that was not significant (reported with an unexplained residual).
    seed : int
        Bootstrap seed.

    Returns
    -------
    dict
        ``verdict``, ``rmse_held``, ``rmse_ci95``, ``floor`` (see :func:`noise_floor`), ``ratio``
        (``rmse_held / floor``), ``factor``; unless explained also ``shape``
        (:func:`residual_shape`) and ``closest_candidate``.
    """
    floor = noise_floor(prep, fit, resolution)
    lo, hi = rmse_interval(prep, fit, seed=seed)
    limit = UNEXPLAINED_FACTOR * floor["floor"]
    out = {"verdict": "explained", "rmse_held": fit.rmse_held, "rmse_ci95": [lo, hi], "floor": floor,
           "ratio": fit.rmse_held / floor["floor"] if floor["floor"] > 0 else math.inf,
           "factor": UNEXPLAINED_FACTOR}
    if lo > limit:
        out.update(verdict="unexplained", shape=residual_shape(prep, fit), closest_candidate=closest)
    elif hi > limit:  # neither shown within the limit nor above it: a residual in a few blocks
        out.update(verdict="undecided", shape=residual_shape(prep, fit), closest_candidate=closest)
    return out
