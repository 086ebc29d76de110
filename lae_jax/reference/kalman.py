"""Plain-NumPy references of the constant-acceleration Kalman filters (float64, metres).

Written from the textbook equations, not from :mod:`lae_jax.peers.kalman`: state ``[x, v, a]``
in m, m/s, m/s^2; white jerk of spectral density ``q`` discretised exactly over a step ``h``::

    F = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]]
    Q = q * [[h^5/20, h^4/8, h^3/6], [h^4/8, h^3/3, h^2/2], [h^3/6, h^2/2, h]]

predict ``x = F x``, ``P = F P F^T + Q``; update with a position measurement ``z`` of variance
``r``: ``S = H P H^T + r``, ``K = P H^T / S``, ``x = x + K (z - H x)``, ``P = (I - K H) P``.

Prior at ``t_0``: ``x = (n(0) + 1/2) R`` with variance ``R^2/12 + r_extra``, ``v = a = 0`` with
standard deviations 0.1 m/s and 10 m/s^2; the output at ``t_0`` is that prior.
"""
from __future__ import annotations

import numpy as np

__all__ = ["kalman"]

_V0_STD = 0.1  # m/s, prior of the velocity
_A0_STD = 10.0  # m/s^2, prior of the acceleration
_EDGE_FLOOR = 1e-6  # counts^2, floor of the edge-position variance


def _F(h):
    return np.array([[1.0, h, h * h / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]])


def _Q(q, h):
    return q * np.array([
        [h**5 / 20.0, h**4 / 8.0, h**3 / 6.0],
        [h**4 / 8.0, h**3 / 3.0, h**2 / 2.0],
        [h**3 / 6.0, h**2 / 2.0, h],
    ])


def _predict(x, P, q, h):
    F = _F(h)
    return F @ x, F @ P @ F.T + _Q(q, h)


def _update(x, P, z, r):
    H = np.array([[1.0, 0.0, 0.0]])
    S = (H @ P @ H.T)[0, 0] + r
    K = P @ H.T / S  # [3, 1]
    x = x + K[:, 0] * (z - (H @ x)[0])
    P = (np.eye(3) - K @ H) @ P
    return x, P


def kalman(readings, q, spec, r_extra=0.0, edges=False):
    """Constant-acceleration Kalman filter, per-sample loop.

    Parameters
    ----------
    readings : EncoderReadings
        Counts at the sampling instants and first latched edge of each period.
    q : float
        White-jerk spectral density in m^2/s^5.
    spec : EncoderSpec
        Resolution R, sampling period Ts, clock period dt.
    r_extra : float, optional
        Measurement variance in m^2 added to ``R^2/12`` (and to the edge variance).
    edges : bool, optional
        False: update at every ``t_k`` with ``(n(t_k) + 1/2) R``.  True (Belanger et al. 1998):
        for the first edge of period ``k-1`` (latched tick offset ``L``) predict to
        ``t_{k-1} + (L - 1/2) dt``, update with the boundary crossed (``edge_count R`` when the
        count rose, ``(edge_count + 1) R`` when it fell), variance ``(v dt)^2/12 + 1e-6 R^2 +
        r_extra`` at the predicted speed ``v``, then predict to ``t_k``; without an edge predict
        over the period.  Then, if the position left ``[n(t_k), n(t_k) + 1] R``, update with the
        boundary crossed, variance ``R^2/12 + r_extra``.

    Returns
    -------
    a, v : float64 arrays [K]
        Acceleration (m/s^2) and velocity (m/s) estimates at each sampling instant.
    """
    counts = np.asarray(readings.counts, dtype=np.float64)
    has_edge = np.asarray(readings.has_edge).astype(bool)
    edge_tick = np.asarray(readings.edge_tick, dtype=np.float64)
    edge_count = np.asarray(readings.edge_count, dtype=np.float64)
    R, Ts, dt = spec.resolution, spec.Ts, spec.clock_period
    K = counts.shape[0]
    r = R * R / 12.0 + r_extra

    a_out, v_out = np.zeros(K), np.zeros(K)
    x = np.array([(counts[0] + 0.5) * R, 0.0, 0.0])
    P = np.diag([r, _V0_STD**2, _A0_STD**2])
    for k in range(1, K):
        if not edges:
            x, P = _predict(x, P, q, Ts)
            x, P = _update(x, P, (counts[k] + 0.5) * R, r)
        else:
            if has_edge[k - 1]:
                tau = (edge_tick[k - 1] - 0.5) * dt
                x, P = _predict(x, P, q, tau)
                if edge_count[k - 1] > counts[k - 1]:
                    boundary = edge_count[k - 1] * R
                else:
                    boundary = (edge_count[k - 1] + 1.0) * R
                r_edge = (x[1] * dt) ** 2 / 12.0 + _EDGE_FLOOR * R * R + r_extra
                x, P = _update(x, P, boundary, r_edge)
                x, P = _predict(x, P, q, Ts - tau)
            else:
                x, P = _predict(x, P, q, Ts)
            low, high = counts[k] * R, (counts[k] + 1.0) * R
            if x[0] < low:
                x, P = _update(x, P, low, r)
            elif x[0] > high:
                x, P = _update(x, P, high, r)
        a_out[k], v_out[k] = x[2], x[1]
    return a_out, v_out
