"""NumPy reference of the edge-interpolated LAE (:mod:`lae_jax.peers.lae_edge`)."""
from __future__ import annotations

import numpy as np

from lae_jax.reference.core import mt_velocity


def lae_edge(readings, KD1, KD2, spec, stale_bound=True):
    """Edge-interpolated LAE, as per-sample loops in metres.

    Parameters
    ----------
    readings : EncoderReadings
        Counts and first latched edges per period.
    KD1, KD2 : float
        LAE gains.
    spec : EncoderSpec
        Encoder and sampling.
    stale_bound : bool
        M/T stale bound.

    Returns
    -------
    tuple of numpy.ndarray
        ``(a, v)`` at each instant.
    """
    mt = mt_velocity(readings, spec, stale_bound)
    counts = np.asarray(readings.counts, float)
    has_edge = np.asarray(readings.has_edge, bool)
    edge_count = np.asarray(readings.edge_count, float)
    R, Ts, dt = spec.resolution, spec.Ts, spec.clock_period
    K = counts.size
    a = np.zeros(K)
    v_out = np.zeros(K)
    boundary = None
    x1 = x2 = None
    for k in range(K):
        n = counts[k]
        if boundary is None:
            x = (n + 0.5) * R
        else:
            x = boundary * R + float(mt.v[k]) * float(mt.open_ticks[k]) * dt
            x = min(max(x, n * R), (n + 1) * R)
        if x1 is None:
            x1, x2 = x, 0.0
        a[k] = KD1 * (x - x1) - KD2 * x2
        v_out[k] = x2
        x1, x2 = x1 + Ts * x2 + Ts * Ts / 2 * a[k], x2 + Ts * a[k]
        if has_edge[k]:
            boundary = edge_count[k] if edge_count[k] > n else edge_count[k] + 1
    return a, v_out


def lae_edge_blend(readings, fast, slow, speed_scale, floor, smoothing, spec, stale_bound=True):
    """The blend of a fast and a slow edge-interpolated LAE (:mod:`lae_jax.peers.lae_edge_blend`).

    Parameters
    ----------
    readings : EncoderReadings
        Counts and first latched edges per period.
    fast, slow : tuple of float
        ``(KD1, KD2)`` of the two LAEs.
    speed_scale, floor, smoothing : float
        The blend's noise level per unit speed (1/s), at rest (m/s^2) and the low-pass weight.
    spec : EncoderSpec
        Encoder and sampling.
    stale_bound : bool
        M/T stale bound.

    Returns
    -------
    tuple of numpy.ndarray
        ``(a, v, w)`` at each instant, ``w`` the fast LAE's weight.
    """
    a_f, v_f = lae_edge(readings, *fast, spec, stale_bound)
    a_s, v_s = lae_edge(readings, *slow, spec, stale_bound)
    speed = np.abs(np.asarray(mt_velocity(readings, spec, stale_bound).v, float))
    a, v, w = np.zeros_like(a_f), np.zeros_like(a_f), np.zeros_like(a_f)
    f = 0.0
    for k in range(a_f.size):
        f += smoothing * (abs(a_f[k] - a_s[k]) - f)
        w[k] = min(max(f / (speed_scale * speed[k] + floor) - 1.0, 0.0), 1.0)
        a[k] = (1.0 - w[k]) * a_s[k] + w[k] * a_f[k]
        v[k] = (1.0 - w[k]) * v_s[k] + w[k] * v_f[k]
    return a, v, w
