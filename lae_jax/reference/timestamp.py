"""Plain-NumPy reference of the time-stamping estimator (float64, per-sample loop).

Written from the method (Merry, van de Molengraft and Steinbuch, Mechatronics 20:20-26, 2010),
not from :mod:`lae_jax.peers.timestamp`:

1. every edge from the fine-grid oracle :func:`lae_jax.reference.core.find_edges`, latched at
   tick ``L = floor(t_e/clock_period) + 1`` and stamped ``L*clock_period``; its position is the
   count boundary crossed (the larger of the counts before and after it) times R;
2. at each ``t_k`` the edges with ``L <= k*N`` (latched at or before ``t_k``); the latest, the
   ``skip``-th before it, ..., ``n_edges`` in all;
3. ``numpy.polyfit`` of order ``order`` on (stamp - t_k, position), ``v = p'(0)``,
   ``a = p''(0)``.

Outputs 0 while fewer than ``(n_edges - 1)*skip + 1`` edges are latched, and where the window
holds fewer than ``order + 1`` distinct stamps.
"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.reference.core import find_edges

__all__ = ["timestamp"]


def timestamp(x, v, spec, n_edges=8, order=2, skip=1, offset=0.0):
    """Time-stamping estimator, per-sample loop with ``numpy.polyfit``.

    Parameters
    ----------
    x, v : array [K*substeps + 1]
        Position (m) and velocity (m/s) on the sub-step grid.
    spec : EncoderSpec
        Encoder, clock and sub-step configuration.
    n_edges : int, optional
        Edges in each fit.
    order : int, optional
        Polynomial order.
    skip : int, optional
        Use every ``skip``-th edge counting back from the latest.
    offset : float, optional
        Encoder phase in metres (count ``floor((x + offset)/R)``).

    Returns
    -------
    a, v_est : float64 arrays [K]
        Acceleration (m/s^2) and velocity (m/s) at the sampling instants ``t_k = k*Ts``.
    """
    x = np.asarray(x, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    R, c = spec.resolution, spec.clock_period
    N, S = spec.ticks_per_period, spec.substeps
    K = (x.size - 1) // S
    times, after = find_edges(x, v, spec, offset=offset)
    latch = np.floor(times / c) + 1.0
    boundary = np.zeros(times.size)
    count = math.floor((x[0] + offset) / R)
    for i in range(times.size):
        boundary[i] = max(count, after[i])
        count = after[i]
    span = (n_edges - 1) * skip + 1
    a_out, v_out = np.zeros(K), np.zeros(K)
    for k in range(K):
        seen = np.nonzero(latch <= k * N)[0]
        if seen.size < span:
            continue
        use = seen[::-1][::skip][:n_edges]
        if np.unique(latch[use]).size < order + 1:
            continue
        t_rel = (latch[use] - k * N) * c  # seconds before t_k (whole ticks: exact)
        coef = np.polyfit(t_rel, boundary[use] * R, order)
        p = np.poly1d(coef)
        v_out[k] = p.deriv(1)(0.0)
        a_out[k] = p.deriv(2)(0.0) if order >= 2 else 0.0
    return a_out, v_out
