"""Plain-NumPy reference of the third-order tracking loop (float64, metres).

Written from the loop equations, not from :mod:`lae_jax.peers.pll`: with ``w = 2 pi bw_hz``,
gains ``k1 = 3w``, ``k2 = 3w^2``, ``k3 = w^3`` (triple pole at ``-w``), forward Euler at Ts::

    e    = (n(t_k) + 1/2) R - x_hat
    a    = A + k2 e          (output)
    v    = V + k1 e          (output)
    A   <- A + Ts k3 e
    V   <- V + Ts a
    x_hat <- x_hat + Ts v

starting from ``x_hat = (n(0) + 1/2) R``, ``V = A = 0``.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["pll"]


def pll(readings, bw_hz, spec):
    """Third-order PLL observer, per-sample loop.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    bw_hz : float
        Loop bandwidth in Hz.
    spec : EncoderSpec
        Resolution R and sampling period Ts.

    Returns
    -------
    a, v : float64 arrays [K]
        Acceleration (m/s^2) and velocity (m/s) estimates at each sampling instant.
    """
    counts = np.asarray(readings.counts, dtype=np.float64)
    R, Ts = spec.resolution, spec.Ts
    w = 2.0 * math.pi * bw_hz
    k1, k2, k3 = 3.0 * w, 3.0 * w * w, w**3
    K = counts.shape[0]
    a_out, v_out = np.zeros(K), np.zeros(K)
    x_hat, V, A = (counts[0] + 0.5) * R, 0.0, 0.0
    for k in range(K):
        e = (counts[k] + 0.5) * R - x_hat
        a = A + k2 * e
        v = V + k1 * e
        a_out[k], v_out[k] = a, v
        A = A + Ts * k3 * e
        V = V + Ts * a
        x_hat = x_hat + Ts * v
    return a_out, v_out
