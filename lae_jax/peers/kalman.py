"""Kalman filters on a constant-acceleration model: the textbook peer of the LAE.

Model: state ``[x, v, a]`` driven by white jerk of spectral density ``q`` (m^2/s^5), discretised
exactly over a step ``h``::

    F(h) = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]]
    Q(h) = q * [[h^5/20, h^4/8, h^3/6], [h^4/8, h^3/3, h^2/2], [h^3/6, h^2/2, h]]

Two measurement models:

* :func:`kalman`: the count at each sampling instant, ``(n(t_k) + 1/2)*R`` (the half count
  centres the floor quantiser), variance ``R^2/12 + r_extra``;
* :func:`kalman_edges` (after Belanger, Dobrovolny, Helmy and Zhang, "Estimation of angular
  velocity and acceleration from shaft-encoder measurements", Int. J. Robotics Research, 1998):
  the position at the latched time of each period's first edge is a count boundary, known up to
  the latch error; between edges only the count interval ``[n, n+1)*R`` constrains the state.

Both run in scaled units so float32 keeps its digits: position in counts relative to the latest
count (whole-count differences are exact), velocity in counts per period, acceleration in counts
per period^2 (the entries of ``P`` then stay within a few decades of each other).  The covariance
update is the Joseph form, which stays symmetric positive definite in float32; in exact
arithmetic it equals the literal ``(I - K H) P`` of :mod:`lae_jax.reference.kalman`.

Prior at ``t_0``: position ``n(0) + 1/2`` counts with the quantisation variance, velocity and
acceleration zero with standard deviations :data:`V0_STD` and :data:`A0_STD`.  The output at
``t_0`` is therefore ``a = v = 0``; from ``k = 1`` on the output at ``t_k`` uses the data up to
``t_k`` only.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..params import EncoderSpec
from ..readings import EncoderReadings
from ..validation import check_nonnegative, check_positive
from . import PeerResult

#: Prior standard deviation of the velocity at t_0 in m/s (the training family peaks at 0.1 m/s).
V0_STD = 0.1
#: Prior standard deviation of the acceleration at t_0 in m/s^2.
A0_STD = 10.0
#: Floor of the edge-position variance in counts^2 (keeps the update regular at zero speed).
EDGE_FLOOR = 1e-6


class KalmanParams(NamedTuple):
    """Noise model of the constant-acceleration Kalman filter (a pytree: differentiable).

    Parameters
    ----------
    q : array
        Spectral density of the white jerk in m^2/s^5, > 0.
    r_extra : array
        Measurement variance in m^2 added to the quantisation variance ``R^2/12`` (and to the
        latch variance of an edge), >= 0.
    """

    q: object
    r_extra: object = 0.0


def check_kalman_params(params: KalmanParams) -> None:
    """Raise ValueError for non-positive noise variances (tracers are not checked).

    Parameters
    ----------
    params : KalmanParams
        ``q`` must be > 0 and ``r_extra`` >= 0.
    """
    check_positive("q", params.q, "m^2/s^5")
    check_nonnegative("r_extra", params.r_extra, "m^2")


def kalman_params(q, r_extra=0.0) -> KalmanParams:
    """Build validated :class:`KalmanParams`.

    Parameters
    ----------
    q : array_like
        Jerk spectral density in m^2/s^5, > 0.
    r_extra : array_like, optional
        Extra measurement variance in m^2, >= 0.

    Returns
    -------
    KalmanParams
    """
    params = KalmanParams(q, r_extra)
    check_kalman_params(params)
    return params


def _predict(u, P, f, qs):
    """Propagate mean and covariance over ``f`` periods (scaled units, ``qs = q*Ts^5/R^2``)."""
    one, zero = jnp.ones_like(f), jnp.zeros_like(f)
    F = jnp.stack([jnp.stack([one, f, f * f / 2]),
                   jnp.stack([zero, one, f]),
                   jnp.stack([zero, zero, one])])
    f2, f3 = f * f, f * f * f
    Q = qs * jnp.stack([jnp.stack([f3 * f2 / 20, f2 * f2 / 8, f3 / 6]),
                        jnp.stack([f2 * f2 / 8, f3 / 3, f2 / 2]),
                        jnp.stack([f3 / 6, f2 / 2, f])])
    return F @ u, F @ P @ F.T + Q


def _update(u, P, z, r, gate):
    """Scalar position update, Joseph form; ``gate`` 0 leaves ``u`` and ``P`` unchanged."""
    S = P[0, 0] + r
    K = gate * P[:, 0] / S
    u = u + K * (z - u[0])
    # I - K H, with 1 - K[0] written as a ratio: it cancels to ~r/S after a diffuse prior
    e0 = jnp.eye(3, dtype=P.dtype)[0]
    A = jnp.eye(3, dtype=P.dtype) - jnp.outer(K, e0)
    A = A.at[0, 0].set(((1 - gate) * P[0, 0] + r) / S)
    P = A @ P @ A.T + r * jnp.outer(K, K)
    return u, (P + P.T) / 2  # rounding would otherwise let P drift off symmetric


def _setup(readings: EncoderReadings, params: KalmanParams, spec: EncoderSpec):
    """Dtype, scaled noise and the prior shared by both filters."""
    counts = jnp.asarray(readings.counts)
    dtype = counts.dtype
    R, Ts = spec.resolution, spec.Ts
    qs = jnp.asarray(params.q, dtype) * (Ts**5 / R**2)  # constant folded in Python: no underflow
    r = 1.0 / 12.0 + jnp.asarray(params.r_extra, dtype) * (1.0 / R**2)
    u0 = jnp.array([0.5, 0.0, 0.0], dtype)
    P0 = jnp.diag(jnp.stack([r, jnp.asarray((V0_STD * Ts / R) ** 2, dtype),
                             jnp.asarray((A0_STD * Ts**2 / R) ** 2, dtype)]))
    return counts, dtype, qs, r, (u0, P0, counts[0])


def _result(acc, vel, spec: EncoderSpec) -> PeerResult:
    """Prepend the prior's zero output at t_0 and convert to m/s^2 and m/s."""
    zero = jnp.zeros((1,), acc.dtype)
    R, Ts = spec.resolution, spec.Ts
    return PeerResult(a=jnp.concatenate([zero, acc]) * (R / Ts**2),
                      v=jnp.concatenate([zero, vel]) * (R / Ts))


@partial(jax.jit, static_argnames=("spec",))
def _kalman(readings, params, spec):
    counts, dtype, qs, r, init = _setup(readings, params, spec)
    one = jnp.ones((), dtype)

    def step(carry, n):
        u, P, last = carry
        u, P = _predict(u, P, one, qs)
        d = n - last  # exact in float32 for whole counts
        u, P = _update(u, P, d + 0.5, r, one)
        u = u.at[0].add(-d)  # position relative to the new count
        return (u, P, n), (u[2], u[1])

    _, (acc, vel) = jax.lax.scan(step, init, counts[1:])
    return _result(acc, vel, spec)


def kalman(readings: EncoderReadings, params: KalmanParams, spec: EncoderSpec) -> PeerResult:
    """Constant-acceleration Kalman filter on the counts at the sampling instants.

    At each ``t_k`` (``k >= 1``): predict over one period, then update with the measurement
    ``(n(t_k) + 1/2)*R`` of variance ``R^2/12 + r_extra``; the output at ``t_k`` is the
    posterior, so it uses the count at ``t_k``.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    params : KalmanParams
        Jerk spectral density ``q`` (m^2/s^5) and extra measurement variance (m^2); see
        :func:`kalman_params`.
    spec : EncoderSpec
        Resolution and sampling period.

    Returns
    -------
    PeerResult
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant, in the dtype of
        ``readings.counts``.
    """
    check_kalman_params(params)
    return _kalman(readings, params, spec)


@partial(jax.jit, static_argnames=("spec",))
def _kalman_edges(readings, params, spec):
    counts, dtype, qs, r, init = _setup(readings, params, spec)
    rx = jnp.asarray(params.r_extra, dtype) * (1.0 / spec.resolution**2)
    tick = spec.clock_period / spec.Ts  # one clock tick in periods

    def step(carry, inputs):
        u, P, last = carry  # state at t_{k-1}, count n(t_{k-1})
        n, has, edge_tick, edge_count = inputs  # count at t_k, first edge of period k-1
        gate = has.astype(dtype)
        # the edge happened within the tick before its latch: centre the latch error
        f = gate * (edge_tick - 0.5) * tick
        u, P = _predict(u, P, f, qs)
        # first edge of the period: up when the count rose; the boundary it crossed, relative
        # to n(t_{k-1}), is edge_count - last going up (1) and edge_count + 1 - last going down (0)
        boundary = jnp.where(edge_count > last, edge_count, edge_count + 1) - last
        r_edge = (u[1] * tick) ** 2 / 12 + EDGE_FLOOR + rx  # latch error at the estimated speed
        u, P = _update(u, P, boundary, r_edge, gate)
        u, P = _predict(u, P, 1 - f, qs)
        # count interval [n, n+1) at t_k: a weak pull back onto the violated boundary only
        d = n - last
        below, above = u[0] < d, u[0] > d + 1
        u, P = _update(u, P, jnp.where(below, d, d + 1), r, (below | above).astype(dtype))
        u = u.at[0].add(-d)
        return (u, P, n), (u[2], u[1])

    xs = (counts[1:], jnp.asarray(readings.has_edge)[:-1],
          jnp.asarray(readings.edge_tick, dtype)[:-1], jnp.asarray(readings.edge_count, dtype)[:-1])
    _, (acc, vel) = jax.lax.scan(step, init, xs)
    return _result(acc, vel, spec)


def kalman_edges(readings: EncoderReadings, params: KalmanParams, spec: EncoderSpec) -> PeerResult:
    """Constant-acceleration Kalman filter on the latched edge times (Belanger et al. 1998).

    At each ``t_k`` (``k >= 1``), with the first edge of period ``k-1`` (latched at tick offset
    ``L`` in ``[1, N]``, so it happened in ``((L-1)*dt, L*dt]`` after ``t_{k-1}``):

    1. predict to ``tau = (L - 1/2)*dt`` after ``t_{k-1}`` (the latch error centred);
    2. update with the count boundary the edge crossed, ``edge_count*R`` going up and
       ``(edge_count + 1)*R`` going down (direction: sign of ``edge_count - n(t_{k-1})``), with
       the variance ``(v*dt)^2/12`` of the latch error at the predicted speed ``v`` plus
       :data:`EDGE_FLOOR` counts^2 and ``r_extra``;
    3. predict to ``t_k``.

    Without an edge only the prediction over the period is made.  Then, in both cases, if the
    predicted position left the count interval ``[n(t_k), n(t_k) + 1]*R`` it is pulled back by a
    weak update (variance ``R^2/12 + r_extra``) with the boundary it crossed: no edge came, so it
    is still inside.  This keeps a stopped mover from coasting on a stale velocity.  The output
    at ``t_k`` uses data up to ``t_k`` only.

    Parameters
    ----------
    readings : EncoderReadings
        Counts and first latched edge of each period.
    params : KalmanParams
        Jerk spectral density ``q`` (m^2/s^5) and extra measurement variance (m^2).
    spec : EncoderSpec
        Resolution, sampling period and clock period.

    Returns
    -------
    PeerResult
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant.
    """
    check_kalman_params(params)
    return _kalman_edges(readings, params, spec)
