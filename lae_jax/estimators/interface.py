"""One interface for every acceleration estimator: a configuration with ``init`` and ``step``.

In the spirit of optax's ``init``/``update`` pairs (docs/estimator_interface.md):

* an estimator is a hashable configuration object (a NamedTuple class with methods, holding the
  :class:`~lae_jax.params.EncoderSpec` and the static choices), usable as a static ``jit``
  argument: equal configurations are equal objects;
* ``init(params, reading0) -> state`` and ``step(state, reading, params) -> (state,
  EstimatorOutput)`` are pure; ``params`` is a traced pytree of the tunable gains, so new gains
  never recompile;
* ``needs_edge_slots`` (static int) says how many edge slots per period the estimator wants in
  :attr:`Reading.edges` (0: none).

A :class:`Reading` is what the encoder gives at one sampling instant ``t_k``.  Outputs are SI
(m/s^2, m/s) at the boundary only; states may stay in counts.  :func:`run` scans ``step`` over
time-major readings (the open-loop scan); :func:`readings_of` builds them from the encoder stages.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.encoder.readings import EncoderReadings, MTVelocity


class Reading(NamedTuple):
    """What the encoder gives at one sampling instant ``t_k`` (time-major ``[K]`` when stacked).

    Fields an estimator does not read may be None (an empty pytree leaf).

    Attributes
    ----------
    count : array
        Count ``n(t_k)`` (float dtype, whole numbers when hard).
    v, dv : array
        Published M/T velocity at ``t_k`` and its change at the latest publication, in m/s
        (:class:`lae_jax.encoder.readings.MTVelocity`).
    published : bool array
        Whether a new M/T value was published at ``t_k``.
    window_ticks, pulses : array
        Length (ticks) and count difference of the latest published M/T window.
    open_ticks : array
        Ticks since the open M/T window started (0 before the first edge).
    has_edge : bool array
        Whether the previous period ``[t_{k-1}, t_k)`` had an edge (False at ``k = 0``).
    edge_tick : array
        Latched tick of its first edge, offset from ``(k-1)*N`` in ``[1, N]``; 0 without one.
    edge_count : array
        Count right after that edge; ``n(t_{k-1})`` without one (``n(t_0)`` at ``k = 0``).
    edges : EdgeStream, optional
        Every latched edge of the previous period, ``needs_edge_slots`` slots (rows of
        :class:`lae_jax.peers.timestamp.EdgeStream`); only for estimators that declare them.
    """

    count: object
    v: object = None
    dv: object = None
    published: object = None
    window_ticks: object = None
    pulses: object = None
    open_ticks: object = None
    has_edge: object = None
    edge_tick: object = None
    edge_count: object = None
    edges: object = None


class EstimatorOutput(NamedTuple):
    """What an estimator gives at one sampling instant (time-major ``[K]`` from :func:`run`).

    Attributes
    ----------
    a : array
        Acceleration estimate in m/s^2.
    v : array
        Velocity estimate in m/s.
    aux : pytree
        Internals of the estimator (the combined rule's ``use_lae``, FOAW's windows, ...);
        ``()`` when there are none.
    """

    a: object
    v: object
    aux: object = ()


def previous_edge(reading: Reading) -> EncoderReadings:
    """The previous period's first edge as an encoder readings row (what the step peers take).

    Parameters
    ----------
    reading : Reading
        Reading at ``t_k``.

    Returns
    -------
    EncoderReadings
        ``(count, has_edge, edge_tick, edge_count)``; its ``counts`` is ``n(t_k)``, which the
        step peers do not use.
    """
    return EncoderReadings(reading.count, reading.has_edge, reading.edge_tick, reading.edge_count)


def empty_row(count) -> EncoderReadings:
    """Readings row of a period without an edge (what a step gets as its edge at ``k = 0``).

    Parameters
    ----------
    count : array
        Count of the row (``counts`` and ``edge_count``).

    Returns
    -------
    EncoderReadings
        ``(count, False, 0, count)`` as scalars (or arrays shaped like ``count``).
    """
    count = jnp.asarray(count)
    return EncoderReadings(count, jnp.zeros(count.shape, bool), jnp.zeros_like(count), count)


def previous_rows(readings: EncoderReadings) -> EncoderReadings:
    """Readings shifted by one period: row ``k`` is the row of ``[t_{k-1}, t_k)``.

    Row 0 is :func:`empty_row` of ``counts[0]`` (no period before ``t_0``), so
    ``(readings.counts[k], previous_rows(readings)[k])`` is what a step gets at ``t_k``.

    Parameters
    ----------
    readings : EncoderReadings
        Time-major readings, ``[K]`` per field.

    Returns
    -------
    EncoderReadings
        Same shapes and dtypes as ``readings``.
    """
    fields = [jnp.asarray(f) for f in readings]
    first = empty_row(fields[0][0])
    return EncoderReadings(*(jnp.concatenate([jnp.asarray(f0, f.dtype)[None], f[:-1]])
                             for f, f0 in zip(fields, first)))


def previous_slots(stream):
    """Edge slots shifted by one period: row ``k`` holds the edges of ``[t_{k-1}, t_k)``.

    Parameters
    ----------
    stream : EdgeStream
        Time-major edge slots ``[K, P]`` (``n_edges`` ``[K]``).

    Returns
    -------
    EdgeStream
        Same shapes and dtypes; row 0 holds no edge.
    """
    return type(stream)(*(jnp.concatenate([jnp.zeros_like(f[:1]), f[:-1]]) for f in stream))


def readings_of(enc: EncoderReadings, mt: MTVelocity | None = None, edges=None) -> Reading:
    """Time-major :class:`Reading` of recorded encoder stages.

    Parameters
    ----------
    enc : EncoderReadings
        Counts and first latched edge of each period (:func:`lae_jax.encoder.edges.read_encoder`).
    mt : MTVelocity, optional
        M/T velocity at each instant (:func:`lae_jax.encoder.mt.mt_velocity`); its fields stay
        None without it.
    edges : EdgeStream, optional
        Every latched edge of each period (:func:`lae_jax.peers.timestamp.edge_stream`), for an
        estimator with ``needs_edge_slots > 0``.

    Returns
    -------
    Reading
        Row ``k`` has the count and M/T values at ``t_k`` and the edges of ``[t_{k-1}, t_k)``.
    """
    return reading_from(enc.counts, previous_rows(enc), mt, None if edges is None else previous_slots(edges))


def reading_from(count, last: EncoderReadings, mt: MTVelocity | None = None, edges=None) -> Reading:
    """The :class:`Reading` at ``t_k`` from its parts (a row, or time-major records of them).

    Parameters
    ----------
    count : array
        Count at ``t_k``.
    last : EncoderReadings
        First latched edge of ``[t_{k-1}, t_k)`` (:func:`empty_row` at ``k = 0``).
    mt : MTVelocity, optional
        M/T values seen at ``t_k``; its fields stay None without it.
    edges : EdgeStream, optional
        Every latched edge of ``[t_{k-1}, t_k)``.

    Returns
    -------
    Reading
    """
    mt_fields = {} if mt is None else dict(v=mt.v, dv=mt.dv, published=mt.published, window_ticks=mt.window_ticks,
                                           pulses=mt.pulses, open_ticks=mt.open_ticks)
    return Reading(jnp.asarray(count), has_edge=last.has_edge, edge_tick=last.edge_tick,
                   edge_count=last.edge_count, edges=edges, **mt_fields)


def check_estimator(estimator) -> None:
    """Raise ValueError unless ``estimator`` follows the protocol.

    Parameters
    ----------
    estimator : object
        A configuration with ``init``, ``step`` and an integer ``needs_edge_slots``, hashable.
    """
    for name in ("init", "step"):
        if not callable(getattr(estimator, name, None)):
            raise ValueError(f"estimator must have an {name} method, got {estimator!r}")
    slots = getattr(estimator, "needs_edge_slots", None)
    if not isinstance(slots, int) or isinstance(slots, bool) or slots < 0:
        raise ValueError(f"estimator.needs_edge_slots must be an integer >= 0, got {slots!r}")
    try:
        hash(estimator)
    except TypeError as err:
        raise ValueError(f"estimator must be hashable (a static configuration), got {estimator!r}") from err


def run(estimator, params, reading: Reading) -> EstimatorOutput:
    """The open-loop scan: ``step`` over time-major readings from ``init`` at the first one.

    Parameters
    ----------
    estimator : configuration
        Any estimator of the protocol (static under ``jit``).
    params : pytree
        Its tunable gains (traced).
    reading : Reading
        Time-major readings, ``[K]`` per field used.

    Returns
    -------
    EstimatorOutput
        Time-major outputs ``[K]``.
    """
    first = jax.tree_util.tree_map(lambda f: f[0], reading)
    state = estimator.init(params, first)
    _, out = jax.lax.scan(lambda s, r: estimator.step(s, r, params), state, reading)
    return out


@partial(jax.jit, static_argnums=(0,))
def run_jit(estimator, params, reading: Reading) -> EstimatorOutput:
    """:func:`run` compiled once per estimator configuration and shapes (gains are traced).

    Parameters
    ----------
    estimator : configuration
        Any estimator of the protocol (static).
    params : pytree
        Its tunable gains.
    reading : Reading
        Time-major readings.

    Returns
    -------
    EstimatorOutput
    """
    return run(estimator, params, reading)


@partial(jax.jit, static_argnums=(0,))
def run_columns(estimator, params, reading: Reading) -> EstimatorOutput:
    """:func:`run` over a batch stored time-major ``[K, B]`` (the same gains for every column).

    Parameters
    ----------
    estimator : configuration
        Any estimator of the protocol (static).
    params : pytree
        Its tunable gains, shared by the batch.
    reading : Reading
        Readings with fields ``[K, B]`` (edge slots ``[K, B, P]``).

    Returns
    -------
    EstimatorOutput
        Outputs ``[K, B]``.
    """
    return jax.vmap(lambda r: run(estimator, params, r), in_axes=1, out_axes=1)(reading)
