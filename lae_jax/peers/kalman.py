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

One instant at a time (for a closed loop): :func:`kalman_init` / :func:`kalman_step` and
:func:`kalman_edges_init` / :func:`kalman_edges_step`, ``step(state, count, edge, params, spec)
-> (state, (a, v))`` with ``count = n(t_k)`` and ``edge`` the readings row of the previous period
``[t_{k-1}, t_k)`` (:func:`~lae_jax.estimators.interface.empty_row` at ``k = 0``).  The state carries a ``started`` flag: the
first step anchors the prior at ``n(t_0)`` and outputs its zeros.  The kernels are ``lax.scan``
of these steps (:class:`Kalman`, :class:`KalmanEdges`) by the open-loop scan
:func:`lae_jax.estimators.interface.run`.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.params import EncoderSpec
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.validation import check_nonnegative, check_positive
from lae_jax.estimators.interface import (EstimatorOutput, empty_row, previous_edge, previous_rows,  # noqa: F401
                                          readings_of, run)
from lae_jax.peers import PeerResult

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


class KalmanState(NamedTuple):
    """State of either Kalman filter between two sampling instants (a pytree of arrays).

    Attributes
    ----------
    u : array [3]
        Mean ``[x, v, a]``: position in counts relative to ``last``, velocity in counts per
        period, acceleration in counts per period^2.
    P : array [3, 3]
        Covariance in the same units.
    last : array
        Count at the latest instant, ``n(t_{k-1})``.
    started : bool array
        False before the first instant: the first step only anchors the prior at ``n(t_0)`` and
        outputs its zeros.
    """

    u: object
    P: object
    last: object
    started: object


def _float_count(count0, dtype):
    count0 = jnp.asarray(count0, dtype)
    if not jnp.issubdtype(count0.dtype, jnp.floating):
        count0 = count0.astype(jnp.result_type(float))
    return count0


def _noise(params: KalmanParams, spec: EncoderSpec, dtype):
    """Scaled jerk density ``q*Ts^5/R^2`` and count variance ``1/12 + r_extra/R^2``."""
    R, Ts = spec.resolution, spec.Ts
    qs = jnp.asarray(params.q, dtype) * (Ts**5 / R**2)  # constant folded in Python: no underflow
    r = 1.0 / 12.0 + jnp.asarray(params.r_extra, dtype) * (1.0 / R**2)
    return qs, r


def kalman_init(count0, params: KalmanParams, spec: EncoderSpec, dtype=None) -> KalmanState:
    """Prior before the first instant, shared by :func:`kalman` and :func:`kalman_edges`.

    Position ``n(0) + 1/2`` counts with the quantisation variance, velocity and acceleration
    zero with standard deviations :data:`V0_STD` and :data:`A0_STD`.

    Parameters
    ----------
    count0 : array
        First count ``n(t_0)``.
    params : KalmanParams
        Noise model (the prior's position variance is the measurement variance).
    spec : EncoderSpec
        Resolution and sampling period.
    dtype : dtype, optional
        Floating dtype (default: that of ``count0``, or JAX's default float for an integer).

    Returns
    -------
    KalmanState
        With ``started`` False: the first :func:`kalman_step` outputs zeros.
    """
    count0 = _float_count(count0, dtype)
    dtype = count0.dtype
    R, Ts = spec.resolution, spec.Ts
    _, r = _noise(params, spec, dtype)
    u0 = jnp.array([0.5, 0.0, 0.0], dtype)
    P0 = jnp.diag(jnp.stack([r, jnp.asarray((V0_STD * Ts / R) ** 2, dtype),
                             jnp.asarray((A0_STD * Ts**2 / R) ** 2, dtype)]))
    return KalmanState(u0, P0, count0, jnp.zeros((), bool))


def kalman_edges_init(count0, params: KalmanParams, spec: EncoderSpec, dtype=None) -> KalmanState:
    """Prior of the edge-time filter before the first instant (the same as :func:`kalman_init`).

    Parameters
    ----------
    count0 : array
        First count ``n(t_0)``.
    params : KalmanParams
        Noise model.
    spec : EncoderSpec
        Resolution and sampling period.
    dtype : dtype, optional
        Floating dtype (default: that of ``count0``).

    Returns
    -------
    KalmanState
    """
    return kalman_init(count0, params, spec, dtype)


def _advance(state: KalmanState, u, P, count, spec: EncoderSpec):
    """Keep the prior (anchored at ``count``) and output zeros at t_0; the posterior after."""
    started = state.started
    zero = jnp.zeros((), u.dtype)
    new = KalmanState(jnp.where(started, u, state.u), jnp.where(started, P, state.P), count,
                      jnp.ones((), bool))
    R, Ts = spec.resolution, spec.Ts
    acc = jnp.where(started, u[2], zero) * (R / Ts**2)
    vel = jnp.where(started, u[1], zero) * (R / Ts)
    return new, (acc, vel)


def kalman_step(state: KalmanState, count, edge, params: KalmanParams, spec: EncoderSpec):
    """One instant of the count-based filter: predict over a period, update with ``n(t_k)``.

    At the first instant (``state.started`` False) it only anchors the prior at the count and
    outputs ``a = v = 0``, as :func:`kalman` does at ``t_0``.

    Parameters
    ----------
    state : KalmanState
        From :func:`kalman_init` or the previous step.
    count : array
        Count ``n(t_k)``.
    edge : EncoderReadings
        Row ``(counts, has_edge, edge_tick, edge_count)`` of the previous period; ignored (the
        filter only uses counts).
    params : KalmanParams
        Noise model.
    spec : EncoderSpec
        Resolution and sampling period (static).

    Returns
    -------
    tuple
        ``(state, (a, v))``: the next state and the posterior acceleration (m/s^2) and
        velocity (m/s) at ``t_k``.
    """
    del edge
    u, P, last, _ = state
    dtype = u.dtype
    count = jnp.asarray(count, dtype)
    qs, r = _noise(params, spec, dtype)
    one = jnp.ones((), dtype)
    u, P = _predict(u, P, one, qs)
    d = count - last  # exact in float32 for whole counts
    u, P = _update(u, P, d + 0.5, r, one)
    u = u.at[0].add(-d)  # position relative to the new count
    return _advance(state, u, P, count, spec)


def kalman_edges_step(state: KalmanState, count, edge, params: KalmanParams, spec: EncoderSpec):
    """One instant of the edge-time filter (the steps of :func:`kalman_edges`).

    With the first edge of the previous period ``[t_{k-1}, t_k)``: predict to its centred latch
    time, update with the count boundary it crossed, predict to ``t_k``, then pull the position
    back into ``[n(t_k), n(t_k) + 1]`` counts if it left it.  At the first instant
    (``state.started`` False) it only anchors the prior at the count and outputs zeros.

    Parameters
    ----------
    state : KalmanState
        From :func:`kalman_edges_init` or the previous step.
    count : array
        Count ``n(t_k)``.
    edge : EncoderReadings
        Row ``(counts, has_edge, edge_tick, edge_count)`` of the previous period
        ``[t_{k-1}, t_k)`` (a row with ``has_edge`` False at ``k = 0``); its ``counts`` is not
        used (the state holds ``n(t_{k-1})``).
    params : KalmanParams
        Noise model.
    spec : EncoderSpec
        Resolution, sampling period and clock period (static).

    Returns
    -------
    tuple
        ``(state, (a, v))``: the next state and the acceleration (m/s^2) and velocity (m/s)
        at ``t_k``.
    """
    u, P, last, _ = state  # state at t_{k-1}, count n(t_{k-1})
    dtype = u.dtype
    _, has, edge_tick, edge_count = edge  # first edge of period k-1
    n = jnp.asarray(count, dtype)
    edge_tick, edge_count = jnp.asarray(edge_tick, dtype), jnp.asarray(edge_count, dtype)
    qs, r = _noise(params, spec, dtype)
    rx = jnp.asarray(params.r_extra, dtype) * (1.0 / spec.resolution**2)
    tick = spec.clock_period / spec.Ts  # one clock tick in periods
    gate = jnp.asarray(has).astype(dtype)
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
    return _advance(state, u, P, n, spec)


class Kalman(NamedTuple):
    """The count-based filter as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads ``count``; ``params`` is :class:`KalmanParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: KalmanParams, reading0) -> KalmanState:
        """:func:`kalman_init` at the first count.

        Parameters
        ----------
        params : KalmanParams
            Noise model.
        reading0 : Reading
            First reading.

        Returns
        -------
        KalmanState
        """
        return kalman_init(reading0.count, params, self.spec)

    def step(self, state: KalmanState, reading, params: KalmanParams):
        """:func:`kalman_step`.

        Parameters
        ----------
        state : KalmanState
            Previous state.
        reading : Reading
            Needs ``count``.
        params : KalmanParams
            Noise model.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        state, (a, v) = kalman_step(state, reading.count, None, params, self.spec)
        return state, EstimatorOutput(a, v)


class KalmanEdges(NamedTuple):
    """The edge-time filter as an estimator of the interface.

    Reads ``count`` and the previous period's first edge; ``params`` is :class:`KalmanParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution, sampling period and clock period.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: KalmanParams, reading0) -> KalmanState:
        """:func:`kalman_edges_init` at the first count.

        Parameters
        ----------
        params : KalmanParams
            Noise model.
        reading0 : Reading
            First reading.

        Returns
        -------
        KalmanState
        """
        return kalman_edges_init(reading0.count, params, self.spec)

    def step(self, state: KalmanState, reading, params: KalmanParams):
        """:func:`kalman_edges_step` with the previous period's first edge.

        Parameters
        ----------
        state : KalmanState
            Previous state.
        reading : Reading
            Needs ``count``, ``has_edge``, ``edge_tick`` and ``edge_count``.
        params : KalmanParams
            Noise model.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        state, (a, v) = kalman_edges_step(state, reading.count, previous_edge(reading), params, self.spec)
        return state, EstimatorOutput(a, v)


def _scan(estimator, readings, params):
    out = run(estimator, params, readings_of(readings))
    return PeerResult(a=out.a, v=out.v)


@partial(jax.jit, static_argnames=("spec",))
def _kalman(readings, params, spec):
    return _scan(Kalman(spec), readings, params)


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
    return _scan(KalmanEdges(spec), readings, params)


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
