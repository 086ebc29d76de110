"""Plain-NumPy reference of the second-order Levant differentiator (float64, metres).

Written from the equations, not from :mod:`lae_jax.peers.levant`: measurement ``x = (n + 1/2)*R``,
error ``e = z0 - x``, gains ``k0 = 3 L^(1/3)``, ``k1 = 1.5*sqrt(3) L^(2/3)``, ``k2 = 1.1 L``, and
``n_sub`` implicit-Euler steps of ``h = Ts/n_sub`` per period on the linearly interpolated
measurement::

    z2+ = z2 - h k2 s
    z1+ = z1 + h z2+ - h k1 |e+|^(1/3) s
    z0+ = z0 + h z1+ - h k0 |e+|^(2/3) s,     s in Sign(e+),  e+ = z0+ - x+

Eliminating ``z0+``: ``e+ = w - s (h k0 |e+|^(2/3) + h^2 k1 |e+|^(1/3) + h^3 k2)`` with ``w = z0 +
h z1 + h^2 z2 - x+``.  If ``|w| <= h^3 k2`` the solution is ``e+ = 0``, ``s = w/(h^3 k2)``;
otherwise ``s = sign(w)`` and ``r = |e+|^(1/3)`` solves ``r^3 + h k0 r^2 + h^2 k1 r + h^3 k2 =
|w|``, found here by bisection.  Initial state ``z0 = x(t_0)``, ``z1 = z2 = 0``.

``z0`` is stored as its offset ``e = z0 - x`` from the latest measurement target (the same
equations): ``z0`` itself is a centimetre-scale value whose float64 rounding, about 1e-18 m, is
not small next to ``h^3 k2`` (6e-9 m at L = 100 m/s^3), and the error dynamics amplify it by up
to 1e5 over some stretches of a run before a sliding phase wipes it out.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["levant"]


def _solve_r(w_abs, c2, c1, c0):
    """Root r >= 0 of r^3 + c2 r^2 + c1 r + c0 = w_abs (increasing in r), by bisection."""
    lo, hi = 0.0, w_abs ** (1.0 / 3.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if mid**3 + c2 * mid**2 + c1 * mid + c0 > w_abs:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def levant(readings, L, spec, n_sub=1):
    """Second-order Levant differentiator, implicit Euler, per-sample loop.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    L : float
        Jerk bound in m/s^3, > 0.
    spec : EncoderSpec
        Resolution and sampling period.
    n_sub : int, optional
        Implicit-Euler steps per sampling period, >= 1.

    Returns
    -------
    a, v : float64 arrays [K]
        ``z2`` (m/s^2) and ``z1`` (m/s) at each sampling instant.
    """
    if not L > 0:
        raise ValueError(f"L must be > 0 m/s^3, got {L!r}")
    R, h = spec.resolution, spec.Ts / n_sub
    x = (np.asarray(readings.counts, dtype=np.float64) + 0.5) * R
    k0, k1, k2 = 3.0 * L ** (1 / 3), 1.5 * math.sqrt(3.0) * L ** (2 / 3), 1.1 * L
    K = x.shape[0]
    a, v = np.zeros(K), np.zeros(K)
    e, z1, z2 = 0.0, 0.0, 0.0  # e = z0 - target: z0 starts at x(t_0)
    for k in range(1, K):
        step = (x[k] - x[k - 1]) / n_sub  # the target moves linearly over the period
        for _ in range(n_sub):
            w = e + h * z1 + h * h * z2 - step
            if abs(w) <= h**3 * k2:
                s, r = w / (h**3 * k2), 0.0
            else:
                s = 1.0 if w > 0 else -1.0
                r = _solve_r(abs(w), h * k0, h * h * k1, h**3 * k2)
            z2 = z2 - h * k2 * s
            z1 = z1 + h * z2 - h * k1 * r * s
            e = e - step + h * z1 - h * k0 * r * r * s  # z0+ - target+
        a[k], v[k] = z2, z1
    return a, v
