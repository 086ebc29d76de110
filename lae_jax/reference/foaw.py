"""Plain-NumPy reference of first-order adaptive windowing, applied twice (float64, metres).

Written from Janabi-Sharifi, Hayward and Chen (IEEE TCST 2000), not from
:mod:`lae_jax.peers.foaw`: the obvious nested loops over windows and samples.  Positions ``y_k =
(n(t_k) + 1/2)*R``.  At each ``k`` the window ``n`` grows from 1 while the line through ``y_k`` and
``y_{k-n}`` passes within ``d`` of every ``y_{k-i}``, ``0 < i < n`` (at most ``n_max``, never before
``t_0``); ``v_k = (y_k - y_{k-n})/(n Ts)``.  The same on the velocities ``v_1, v_2, ...`` with the band
``d_v = 2 d/Ts`` (the error bound of a one-period slope) gives ``a_k = (v_k - v_{k-m})/(m Ts)``.  A sample passes when its
deviation is at most its band times ``1 + 1e-6`` (ties count as inside whatever the rounding).
"""
from __future__ import annotations

import numpy as np

__all__ = ["foaw"]

_SLACK = 1e-6


def _window(samples, bands, k, longest):
    """Largest n <= longest reached by growing the window at k while every line fits."""
    n = 0
    while n < longest:
        m = n + 1  # candidate window
        slope = (samples[k] - samples[k - m]) / m  # per sample step
        fits = all(
            abs(samples[k - i] - (samples[k] - slope * i)) <= bands[k - i] * (1 + _SLACK)
            for i in range(1, m)
        )
        if not fits:
            break
        n = m
    return n


def foaw(readings, d, spec, n_max=16):
    """End-fit FOAW velocity and FOAW-on-velocity acceleration, per-sample loops.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    d : float
        Position band in metres, > 0.
    spec : EncoderSpec
        Resolution and sampling period.
    n_max : int, optional
        Longest window in periods, >= 1.

    Returns
    -------
    a, v : float64 arrays [K]
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant.
    """
    if not d > 0:
        raise ValueError(f"d must be > 0 m, got {d!r}")
    Ts = spec.Ts
    y = (np.asarray(readings.counts, dtype=np.float64) + 0.5) * spec.resolution
    K = y.shape[0]
    v, a = np.zeros(K), np.zeros(K)
    band_y, band_v = np.full(K, float(d)), np.full(K, 2.0 * d / Ts)
    for k in range(1, K):
        n = _window(y, band_y, k, min(k, n_max))
        v[k] = (y[k] - y[k - n]) / (n * Ts)
        m = _window(v, band_v, k, min(k - 1, n_max))
        if m > 0:
            a[k] = (v[k] - v[k - m]) / (m * Ts)
    return a, v
