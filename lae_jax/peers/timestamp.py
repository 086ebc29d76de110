"""Time-stamping: a least-squares polynomial through the latest latched edges.

After Merry, van de Molengraft and Steinbuch, "Velocity and acceleration estimation for optical
incremental encoders", Mechatronics 20:20-26, 2010.  Every encoder edge is a point whose position
is known exactly (the count boundary it crossed) and whose time is known to one tick of the
capture clock.  At each sampling instant ``t_k`` a polynomial ``p`` of order ``order`` is fitted
by least squares through the last ``n_edges`` edges latched at or before ``t_k`` and is
extrapolated to ``t_k``: ``v = p'(t_k)``, ``a = p''(t_k)``.  With the "skip" option only every
``skip``-th edge is used (the latest, the ``skip``-th before it, ...), which widens the time base
at speed, where consecutive edges lie a few ticks apart.

Conventions (:mod:`lae_jax.encoder.readings`): an edge at true time ``t_e`` latches at tick
``L = floor(t_e/clock_period) + 1``; its time stamp is ``L*clock_period``.  An edge of period
``k`` (latched in ``[k*N + 1, (k+1)*N]``) is usable from ``t_{k+1}`` on, so the output at ``t_k``
uses the edges of periods ``< k`` only (causal).  Its position is the count boundary crossed,
``b*R``: ``b = n`` for a step ``n - 1 -> n`` and for ``n -> n - 1``.

Outputs are 0 until the window is full, i.e. until ``(n_edges - 1)*skip + 1`` edges have been
latched, and wherever the window holds fewer than ``order + 1`` distinct time stamps (several
edges latched in one tick; the fit is then not determined) or its design matrix is numerically
rank deficient.

The polynomial is extrapolated from the latest edge to ``t_k``: when no edge comes for long (a
stopped mover) the window stays where it was and the extrapolation runs on, so ``v`` (and ``a``
for order 3) drift with the time since the latest edge.  This is the method as published, kept
as such; compare it with the other peers where the mover rests.

Input: :func:`edge_stream` lists every latched edge per sampling period (the
:class:`~lae_jax.encoder.readings.EncoderReadings` of :func:`lae_jax.encoder.edges.read_encoder` keep only the
first one).  Kernel: :func:`timestamp`, a ``lax.scan`` whose carry is the window of the latest
edges, with times in ticks relative to the current instant and positions in counts relative to
the latest edge, so float32 keeps every digit of both; the small least-squares problem is solved
by a QR factorisation (modified Gram-Schmidt) on time centred on the window's mean and scaled by
its half span.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.encoder.edges import find_edge_ticks
from lae_jax.params import EncoderSpec
from lae_jax.validation import check_finite_array, is_concrete
from lae_jax.estimators.interface import EstimatorOutput, Reading, previous_slots, run
from lae_jax.peers import PeerResult

#: Largest ``n_edges*skip`` accepted (the window is kept in the scan carry).
MAX_BUFFER = 4096
#: Polynomial orders accepted.
ORDERS = (1, 2, 3)


class EdgeStream(NamedTuple):
    """Every latched edge, one padded row per sampling period (time-major).

    Attributes
    ----------
    tick : array [K, P]
        Latched tick of each edge relative to the period's start, ``L - k*N`` in ``[1, N]``
        (whole numbers, float dtype); 0 in unused slots.
    boundary : array [K, P]
        Count boundary crossed by each edge (position ``boundary*R``), in counts; 0 in unused
        slots.
    valid : bool array [K, P]
        Which slots hold an edge; the valid slots of a row come first, in time order.
    n_edges : int array [K]
        Edges latched in each period (may exceed P under ``jit``, where the excess is dropped).
    """

    tick: object
    boundary: object
    valid: object
    n_edges: object


class TimestampParams(NamedTuple):
    """Static configuration of the time-stamping estimator (hashable: a ``jit`` static argument).

    Parameters
    ----------
    n_edges : int
        Edges in the least-squares window, > order.
    order : int
        Polynomial order, 1, 2 or 3 (acceleration needs order >= 2; order 1 gives a = 0).
    skip : int
        Use every ``skip``-th edge, >= 1; the window spans ``(n_edges - 1)*skip + 1`` edges.

    Use :func:`timestamp_params` to build a validated instance.
    """

    n_edges: int = 8
    order: int = 2
    skip: int = 1

    @property
    def span(self) -> int:
        """Edges from the oldest used to the latest, ``(n_edges - 1)*skip + 1``."""
        return (self.n_edges - 1) * self.skip + 1


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def timestamp_params(n_edges: int = 8, order: int = 2, skip: int = 1) -> TimestampParams:
    """Build validated :class:`TimestampParams`.

    Parameters
    ----------
    n_edges : int
        Edges in the window, an integer > order.
    order : int
        Polynomial order, an integer in 1..3.
    skip : int
        Edge stride, an integer >= 1, with ``n_edges*skip <= MAX_BUFFER``.

    Returns
    -------
    TimestampParams

    Raises
    ------
    ValueError
        Naming the parameter, its value and the allowed range.
    """
    if not _is_int(order) or not 1 <= order <= 3:
        raise ValueError(
            f"order must be an integer in 1..3 (polynomial order of the fit), got {order!r}"
        )
    if not _is_int(n_edges) or n_edges <= order:
        raise ValueError(
            f"n_edges must be an integer > order = {order} (a polynomial of order {order} needs "
            f"at least {order + 1} edges), got n_edges = {n_edges!r}"
        )
    if not _is_int(skip) or skip < 1:
        raise ValueError(f"skip must be an integer >= 1, got {skip!r}")
    if n_edges * skip > MAX_BUFFER:
        raise ValueError(
            f"n_edges*skip must be <= {MAX_BUFFER} (the edge buffer), got n_edges = {n_edges} "
            f"and skip = {skip} (product {n_edges * skip})"
        )
    return TimestampParams(int(n_edges), int(order), int(skip))


# --- edge stream ------------------------------------------------------------------------------


def edge_stream(x, v, spec: EncoderSpec, *, offset=0.0, max_per_period: int = 64) -> EdgeStream:
    """Every latched edge of a motion, grouped by the sampling period it latches in.

    Built from :func:`lae_jax.encoder.edges.find_edge_ticks`: an edge at ``t_e`` latches at tick
    ``L = floor(t_e/clock_period) + 1`` and belongs to period ``k = (L - 1) // N``, so the edges of
    row ``k`` happened in ``[t_k, t_{k+1})``.  Edges latching after ``t_K`` are dropped.

    Parameters
    ----------
    x : array [K*substeps + 1]
        Position in metres on the sub-step grid (:func:`lae_jax.encoder.edges.substep_times`).
    v : array [K*substeps + 1]
        Velocity in m/s on the same grid.
    spec : EncoderSpec
        Encoder resolution, sampling period and clock.
    offset : float
        Encoder phase in metres, added to the position before counting.
    max_per_period : int
        Slots per period P, an integer >= 1.  A period with more edges raises ValueError
        (concrete inputs); under ``jit`` the excess is dropped silently (``n_edges`` still counts
        it).  At R = 0.5 um and Ts = 400 us, 64 slots hold speeds up to 0.08 m/s.

    Returns
    -------
    EdgeStream
        Rows ``[K, max_per_period]`` in the dtype of ``x``.

    Raises
    ------
    ValueError
        For invalid inputs or a period holding more than ``max_per_period`` edges.
    """
    if not _is_int(max_per_period) or max_per_period < 1:
        raise ValueError(f"max_per_period must be an integer >= 1, got {max_per_period!r}")
    check_finite_array("x", x)
    check_finite_array("v", v)
    stream, most = edge_rows(x, v, offset, spec, int(max_per_period))
    if is_concrete(most) and int(jnp.max(most)) > max_per_period:
        k = int(jnp.argmax(most))
        raise ValueError(
            f"max_per_period must be at least the most edges in one sampling period: "
            f"period {k} holds {int(most[k])} edges but max_per_period = {max_per_period}; "
            f"raise max_per_period"
        )
    return stream


@partial(jax.jit, static_argnums=(3, 4, 5))
def edge_rows(x, v, offset, spec: EncoderSpec, P: int, Q: int | None = None):
    """:func:`edge_stream` without its checks, with the edge counts for a size check (jittable).

    Parameters
    ----------
    x, v : array [K*substeps + 1]
        Position (m) and velocity (m/s) on the sub-step grid.
    offset : array
        Encoder phase in metres.
    spec : EncoderSpec
        Encoder and sampling (static).
    P : int
        Slots per period (static).
    Q : int, optional
        Slots searched per sub-step (static; default :func:`substep_slots`).  Fewer slots cost
        less and give the same stream while no sub-step holds more edges than ``Q``
        (:func:`lae_jax.encoder.edges.edges_per_substep`); a sub-step that does is reported by
        ``most`` as for the default.

    Returns
    -------
    tuple
        ``(EdgeStream, most)``: the stream (excess edges dropped) and, per period, the number of
        edges it should hold (compare with ``P``; above ``P`` also when a sub-step held more
        than its :func:`substep_slots`).
    """
    S, N = spec.substeps, spec.ticks_per_period
    K = (jnp.shape(x)[0] - 1) // S
    x, v = jnp.asarray(x), jnp.asarray(v)
    dtype = x.dtype
    Q = substep_slots(P, S) if Q is None else int(Q)
    edges = find_edge_ticks(x, v, spec, offset=offset, max_edges=Q)  # [K*S, Q]
    M = K * S
    after = edges.count_after.reshape(-1)
    valid = edges.valid.reshape(-1)
    L = edges.tick.reshape(-1).astype(jnp.int32)
    period = (L - 1) // N
    valid = valid & (period < K)
    # Boundary crossed: the larger of the counts before and after the edge.
    n_init = jnp.floor((x[0] + offset) / spec.resolution)
    idx = jnp.where(valid, jnp.arange(M * Q, dtype=jnp.int32), -1)
    last = jax.lax.cummax(idx)
    prev_idx = jnp.concatenate([jnp.full((1,), -1, jnp.int32), last[:-1]])
    before = jnp.where(prev_idx >= 0, after[jnp.maximum(prev_idx, 0)], n_init)
    boundary = jnp.maximum(before, after)
    # Rank of each edge within its period.
    per = jax.ops.segment_sum(valid.astype(jnp.int32), jnp.where(valid, period, K), K + 1)[:K]
    first = jnp.cumsum(per) - per  # valid edges in earlier periods
    rank = jnp.cumsum(valid.astype(jnp.int32)) - 1 - first[jnp.minimum(period, K - 1)]
    row = jnp.where(valid & (rank < P), period, K)  # row K: dropped
    col = jnp.clip(rank, 0, P - 1)
    zeros = jnp.zeros((K, P), dtype)
    tick = zeros.at[row, col].set((L - period * N).astype(dtype), mode="drop")
    bnd = zeros.at[row, col].set(boundary.astype(dtype), mode="drop")
    slot_valid = jnp.arange(P)[None, :] < per[:, None]
    stream = EdgeStream(tick=tick, boundary=bnd, valid=slot_valid, n_edges=per)
    # Edges per period for the size check: those latched in it, or (when a sub-step overflowed
    # its slots) those found in its sub-steps, whichever is more.
    found = edges.n_edges.reshape(K, S).sum(axis=1)
    # a sub-step past its slots lost edges even if the period's total fits: report it as too many
    spilled = jnp.any(edges.n_edges.reshape(K, S) > Q, axis=1)
    return stream, jnp.where(spilled, jnp.maximum(found, P + 1), jnp.maximum(per, found))


def substep_slots(P: int, substeps: int) -> int:
    """Edge slots searched in each sub-step for ``P`` slots per period.

    Twice a sub-step's share of ``P``, plus two: a sub-step exceeds it only where the speed
    more than doubles within one period (the size check of :func:`edge_rows` reports it).  Each
    slot costs a bisection in every sub-step, so ``P`` per sub-step cost ``substeps / 2`` times more.

    Parameters
    ----------
    P : int
        Slots per period.
    substeps : int
        Sub-steps per period.

    Returns
    -------
    int
        At most ``P``.
    """
    return min(int(P), 2 * -(-int(P) // int(substeps)) + 2)


# --- kernel -----------------------------------------------------------------------------------


class TimestampState(NamedTuple):
    """Window of the latest edges at a sampling instant (oldest first).

    Attributes
    ----------
    age : array [B]
        Ticks from each edge's latch to the instant, ``k*N - L`` (>= 0).
    pos : array [B]
        Boundary of each edge minus that of the latest edge, in counts.
    latest : array
        Boundary of the latest edge in counts.
    seen : int array
        Edges taken in so far, capped at B.
    """

    age: object
    pos: object
    latest: object
    seen: object


def timestamp_init(params: TimestampParams, dtype=None) -> TimestampState:
    """Empty window before the first edge.

    Parameters
    ----------
    params : TimestampParams
        Window configuration (its ``span`` sets the buffer length B).
    dtype : dtype, optional
        Floating dtype (default: JAX's default float).

    Returns
    -------
    TimestampState
    """
    dtype = dtype or jnp.result_type(float)
    B = params.span
    return TimestampState(jnp.zeros(B, dtype), jnp.zeros(B, dtype), jnp.zeros((), dtype),
                          jnp.zeros((), jnp.int32))


def _least_squares(cols, y):
    """Least-squares coefficients of ``y`` on the columns ``cols`` (a short list of [n] arrays).

    Modified Gram-Schmidt QR, each column orthogonalised twice ("twice is enough"), then back
    substitution: the conditioning is that of the design matrix, not its square as with normal
    equations, which keeps float32 finite on windows whose edges bunch up (an edge after a dwell).
    Returns the coefficients and whether the matrix had full numerical rank.
    """
    dtype = y.dtype
    eps = jnp.finfo(dtype).eps
    qs, r = [], {}
    full = jnp.ones((), bool)
    for m, col in enumerate(cols):
        w = col
        for _ in range(2):
            for i, q in enumerate(qs):
                c = jnp.dot(q, w)
                r[i, m] = r.get((i, m), 0.0) + c
                w = w - c * q
        norm = jnp.sqrt(jnp.dot(w, w))
        good = norm > 16 * eps * jnp.sqrt(jnp.dot(col, col))
        full = full & good
        norm = jnp.where(good, norm, jnp.ones((), dtype))
        r[m, m] = norm
        qs.append(w / norm)
    z = [jnp.dot(q, y) for q in qs]
    beta = [None] * len(cols)
    for m in reversed(range(len(cols))):
        acc = z[m] - sum(r[m, j] * beta[j] for j in range(m + 1, len(cols)))
        beta[m] = acc / r[m, m]
    return beta, full


def timestamp_output(state: TimestampState, params: TimestampParams):
    """Least-squares fit through the window, extrapolated to the current instant.

    Parameters
    ----------
    state : TimestampState
        Window of the edges latched at or before the instant.
    params : TimestampParams
        Window length, order and stride.

    Returns
    -------
    tuple
        ``(vel, acc)``: ``p'`` in counts per tick and ``p''`` in counts per tick^2 at the instant;
        0 while the window is not full or holds fewer than ``order + 1`` distinct times.
    """
    n, order, B = params.n_edges, params.order, params.span
    sel = np.arange(B - 1, -1, -params.skip)[:n][::-1]  # oldest first, latest last
    age, y = state.age[sel], state.pos[sel]
    dtype = age.dtype
    tau = -age  # ticks relative to the instant, <= 0
    distinct = 1 + jnp.sum(age[1:] != age[:-1])
    ok = (state.seen >= B) & (distinct >= order + 1)
    lo, hi = tau[0], tau[-1]
    mid = jnp.mean(tau)
    half = 0.5 * (hi - lo)
    half = jnp.where(ok & (half > 0), half, jnp.ones((), dtype))
    u = (tau - mid) / half  # in [-2, 2]
    beta, full_rank = _least_squares([u**m for m in range(order + 1)], y)
    ok = ok & full_rank
    u0 = -mid / half  # the instant, tau = 0
    # p'(u0) and p''(u0) of p(u) = sum_m beta_m u^m (a static sum over the few coefficients)
    d1 = sum(m * beta[m] * u0 ** (m - 1) for m in range(1, order + 1))
    d2 = sum(m * (m - 1) * beta[m] * u0 ** (m - 2) for m in range(2, order + 1)) if order >= 2 else 0.0
    vel = jnp.where(ok, d1 / half, 0.0)
    acc = jnp.where(ok, d2 / (half * half), 0.0)
    return vel, acc


def timestamp_update(state: TimestampState, row, params: TimestampParams, spec: EncoderSpec):
    """Take in the edges of the period that starts at the current instant.

    Parameters
    ----------
    state : TimestampState
        Window at ``t_k``.
    row : tuple
        ``(tick, boundary, valid)`` of period ``k``, each ``[P]`` (see :class:`EdgeStream`).
    params : TimestampParams
        Window configuration.
    spec : EncoderSpec
        Gives the ticks per period N.

    Returns
    -------
    TimestampState
        Window at ``t_{k+1}``.
    """
    tick, boundary, valid = row
    B, N = params.span, spec.ticks_per_period
    P = tick.shape[0]
    count = jnp.sum(valid, dtype=jnp.int32)
    latest = jnp.where(count > 0, boundary[jnp.maximum(count - 1, 0)], state.latest)
    old_age = state.age + N
    old_pos = state.pos + (state.latest - latest)
    new_age = jnp.where(valid, N - tick, 0.0)
    new_pos = jnp.where(valid, boundary - latest, 0.0)
    age = jnp.concatenate([old_age, new_age.astype(old_age.dtype)])
    pos = jnp.concatenate([old_pos, new_pos.astype(old_pos.dtype)])
    # The window is the last B of the B + count edges (the valid slots come first).
    start = jnp.minimum(count, P)
    age = jax.lax.dynamic_slice(age, (start,), (B,))
    pos = jax.lax.dynamic_slice(pos, (start,), (B,))
    return TimestampState(age, pos, latest, jnp.minimum(state.seen + count, B))


class Timestamp(NamedTuple):
    """The time-stamping estimator as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads the previous period's edge slots (``needs_edge_slots = slots``); its settings are
    static, so ``params`` is unused (None).

    Parameters
    ----------
    spec : EncoderSpec
        Resolution, ticks per period and clock period.
    settings : TimestampParams
        Window length, order and stride (see :func:`timestamp_params`).
    slots : int
        Edge slots per period it asks for.
    """

    spec: EncoderSpec
    settings: TimestampParams = TimestampParams()
    slots: int = 128

    @property
    def needs_edge_slots(self) -> int:
        """Edge slots per period in :attr:`Reading.edges`."""
        return self.slots

    def init(self, params, reading0) -> TimestampState:
        """Empty window, in the dtype of the first reading's edge ticks.

        Parameters
        ----------
        params : None
            Unused.
        reading0 : Reading
            First reading (its ``edges``).

        Returns
        -------
        TimestampState
        """
        del params
        return timestamp_init(self.settings, jnp.asarray(reading0.edges.tick).dtype)

    def step(self, state: TimestampState, reading, params):
        """Take in the previous period's edges, then fit and extrapolate to the instant.

        Parameters
        ----------
        state : TimestampState
            Window at ``t_{k-1}``.
        reading : Reading
            Needs ``edges`` (``tick``, ``boundary``, ``valid``).
        params : None
            Unused.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        del params
        tick = jnp.asarray(reading.edges.tick)
        row = (tick, jnp.asarray(reading.edges.boundary, tick.dtype), reading.edges.valid)
        state = timestamp_update(state, row, self.settings, self.spec)
        vel, acc = timestamp_output(state, self.settings)
        R, dt = self.spec.resolution, self.spec.clock_period
        return state, EstimatorOutput(acc * (R / (dt * dt)), vel * (R / dt))


@partial(jax.jit, static_argnames=("spec", "params"))
def timestamp_kernel(stream: EdgeStream, spec: EncoderSpec, params: TimestampParams) -> PeerResult:
    """:func:`timestamp` on validated settings (jitted; the open-loop scan of :class:`Timestamp`).

    Parameters
    ----------
    stream : EdgeStream
        Every latched edge per period.
    spec : EncoderSpec
        Encoder and sampling (static).
    params : TimestampParams
        Validated settings (static).

    Returns
    -------
    PeerResult
    """
    out = run(Timestamp(spec, params, int(stream.tick.shape[-1])), None, Reading(None, edges=previous_slots(stream)))
    return PeerResult(a=out.a, v=out.v)


def timestamp(stream: EdgeStream, spec: EncoderSpec, *, n_edges: int = 8, order: int = 2,
              skip: int = 1) -> PeerResult:
    """Time-stamping estimator (Merry et al. 2010): LS polynomial through the latest edges.

    At each ``t_k``: take the edges latched at or before ``t_k`` (those of periods ``< k``), keep
    the latest, the ``skip``-th before it, ... (``n_edges`` in all), fit ``p`` of order ``order``
    by least squares through (latched time, boundary position) and output ``v = p'(t_k)``,
    ``a = p''(t_k)``.  Outputs 0 until ``(n_edges - 1)*skip + 1`` edges have been latched, and
    where the window holds fewer than ``order + 1`` distinct time stamps.

    Parameters
    ----------
    stream : EdgeStream
        Every latched edge per period, from :func:`edge_stream`.
    spec : EncoderSpec
        Resolution, ticks per period and clock period.
    n_edges : int
        Edges in the fit, > order.
    order : int
        Polynomial order, 1..3 (order 1 gives ``a = 0``).
    skip : int
        Use every ``skip``-th edge, >= 1; ``n_edges*skip <= MAX_BUFFER``.

    Returns
    -------
    PeerResult
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant, in the dtype of
        ``stream.tick``.

    Raises
    ------
    ValueError
        For orders outside 1..3, ``n_edges <= order``, ``skip < 1`` or a too large buffer.
    """
    params = timestamp_params(n_edges, order, skip)
    return timestamp_kernel(stream, spec, params)
