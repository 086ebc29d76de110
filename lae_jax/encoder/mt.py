"""Synchronous M/T velocity (Ohmae; paper Fig. 2) as a ``lax.scan`` kernel.

A window opens at an edge and closes at the first edge of a later sampling period; the closing
edge opens the next window.  ``v = (n_c - n_o)*R/(t_c - t_o)`` becomes visible at the sampling
instant after the closing edge and is held.  When no edge comes the window stays open (its length
grows past Ts, paper Fig. 3).  With signed counts a forward and a backward crossing of one edge
give ``n_c - n_o = -1`` without displacement: the zero-velocity glitch of paper Fig. 7.

The state machine is split into :func:`mt_output` (what the controller sees at ``t_k``) and
:func:`mt_update` (taking in the first edge of period k), so the closed loop can interleave it
with the plant; :func:`mt_velocity` scans both over recorded readings.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.params import EncoderSpec
from lae_jax.encoder.readings import EncoderReadings, MTVelocity


class MTState(NamedTuple):
    """State of the M/T counter between sampling instants.

    Attributes
    ----------
    age : array
        Ticks from the opening edge to the coming sampling instant (-1: no edge yet); kept
        relative to the instant so float32 holds every tick.
    count : array
        Count right after the opening edge.
    v, dv : array
        Latest visible velocity and its change at the latest publication (m/s).
    length, pulses : array
        Ticks and count difference of the latest published window.
    fresh : bool array
        A value was published for the coming instant.
    """

    age: object
    count: object
    v: object
    dv: object
    length: object
    pulses: object
    fresh: object


def mt_init(dtype=None) -> MTState:
    """State before the first edge.

    Parameters
    ----------
    dtype : dtype, optional
        Floating dtype of the state (default: JAX's default float).

    Returns
    -------
    MTState
    """
    zero = jnp.zeros((), dtype or jnp.result_type(float))
    return MTState(zero - 1.0, zero, zero, zero, zero, zero, jnp.zeros((), bool))


def mt_output(state: MTState, spec: EncoderSpec, stale_bound: bool = False) -> MTVelocity:
    """What the controller reads at the sampling instant the state has reached.

    Parameters
    ----------
    state : MTState
        Counter state after the previous period's edges.
    spec : EncoderSpec
        Resolution and clock.
    stale_bound : bool
        Cap ``|v|`` at ``R/(t_k - t_o)`` while the open window is longer than the latest
        published one and no edge came during the last period.

    Returns
    -------
    MTVelocity
        Scalars for this instant.
    """
    is_open = state.age >= 0
    open_ticks = jnp.where(is_open, state.age, 0.0)
    v = state.v
    if stale_bound:
        cap = spec.resolution / (jnp.maximum(open_ticks, 1.0) * spec.clock_period)
        # Stale only when no edge came in the whole last period (the window then opened before
        # it, age >= N): then R/(t_k - t_o) <= R/Ts bounds the speed.  At speed the window
        # opened in the last period and its age is no evidence of slowness.
        stale = is_open & (state.length > 0) & (open_ticks > state.length) & (open_ticks >= spec.ticks_per_period)
        v = jnp.where(stale, jnp.sign(state.v) * jnp.minimum(jnp.abs(state.v), cap), state.v)
    return MTVelocity(v, state.dv, state.fresh, state.length, state.pulses, open_ticks)


def mt_update(state: MTState, seen: MTVelocity, reading: EncoderReadings, spec: EncoderSpec) -> MTState:
    """Take in the first edge of the period that starts at the current instant.

    Parameters
    ----------
    state : MTState
        Counter state at the instant.
    seen : MTVelocity
        :func:`mt_output` at the instant (``dv`` is taken against the value seen).
    reading : EncoderReadings
        This period's row: ``has_edge``, ``edge_tick``, ``edge_count``.
    spec : EncoderSpec
        Resolution, clock and ticks per period.

    Returns
    -------
    MTState
        State at the next instant.
    """
    N, dt = spec.ticks_per_period, spec.clock_period
    has_edge, edge_tick, edge_count = reading.has_edge, reading.edge_tick, reading.edge_count
    is_open = state.age >= 0
    close = has_edge & is_open
    length = state.age + edge_tick
    pulses = edge_count - state.count
    v_new = pulses * spec.resolution / (jnp.where(close, length, 1.0) * dt)
    return MTState(
        age=jnp.where(has_edge, N - edge_tick, jnp.where(is_open, state.age + N, state.age)),
        count=jnp.where(has_edge, edge_count, state.count),
        v=jnp.where(close, v_new, seen.v),
        dv=jnp.where(close, v_new - seen.v, state.dv),
        length=jnp.where(close, length, state.length),
        pulses=jnp.where(close, pulses, state.pulses),
        fresh=close,
    )


@partial(jax.jit, static_argnames=("spec", "stale_bound"))
def mt_velocity(readings: EncoderReadings, spec: EncoderSpec, *, stale_bound: bool = False) -> MTVelocity:
    """M/T velocity visible at each sampling instant.

    Parameters
    ----------
    readings : EncoderReadings
        Output of :func:`lae_jax.encoder.edges.read_encoder`.
    spec : EncoderSpec
        Resolution, sampling period and clock.
    stale_bound : bool
        Cap ``|v|`` at ``R/(t_k - t_o)`` while the open window is longer than the latest
        published one, so a stopped mover reads a speed falling towards zero (off to reproduce
        the paper, on in the loop).

    Returns
    -------
    MTVelocity
        Time-major arrays of length K.
    """

    def step(state, reading):
        seen = mt_output(state, spec, stale_bound)
        return mt_update(state, seen, reading, spec), seen

    _, out = jax.lax.scan(step, mt_init(readings.counts.dtype), readings)
    return out
