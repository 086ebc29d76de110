"""Synchronous M/T velocity (Ohmae; paper Fig. 2) as a ``lax.scan`` kernel.

A window opens at an edge and closes at the first edge of a later sampling period; the closing
edge opens the next window.  ``v = (n_c - n_o)*R/(t_c - t_o)`` becomes visible at the sampling
instant after the closing edge and is held.  When no edge comes the window stays open (its length
grows past Ts, paper Fig. 3).  With signed counts a forward and a backward crossing of one edge
give ``n_c - n_o = -1`` without displacement: the zero-velocity glitch of paper Fig. 7.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .params import EncoderSpec
from .readings import EncoderReadings, MTVelocity


class _Window(NamedTuple):
    age: object  # ticks from the opening edge to the coming sampling instant (-1: none yet)
    count: object  # count right after the opening edge
    v: object  # latest published velocity (m/s)
    dv: object  # change at the latest publication
    length: object  # ticks of the latest published window
    pulses: object  # n_c - n_o of the latest published window
    fresh: object  # a value was published for the coming instant


@partial(jax.jit, static_argnames=("spec", "stale_bound"))
def mt_velocity(readings: EncoderReadings, spec: EncoderSpec, *, stale_bound: bool = False) -> MTVelocity:
    """M/T velocity visible at each sampling instant.

    Parameters
    ----------
    readings : EncoderReadings
        Output of :func:`lae_jax.encoder.read_encoder`.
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
    N, dt, R = spec.ticks_per_period, spec.clock_period, spec.resolution
    dtype = readings.counts.dtype
    zero = jnp.zeros((), dtype)

    def step(w: _Window, inputs):
        has_edge, edge_tick, edge_count = inputs
        is_open = w.age >= 0
        open_ticks = jnp.where(is_open, w.age, zero)
        v_seen = w.v
        if stale_bound:
            capped = jnp.minimum(jnp.abs(w.v), R / (jnp.maximum(open_ticks, 1.0) * dt))
            stale = is_open & (w.length > 0) & (open_ticks > w.length)
            v_seen = jnp.where(stale, jnp.sign(w.v) * capped, w.v)
        out = MTVelocity(v_seen, w.dv, w.fresh, w.length, w.pulses, open_ticks)

        close = has_edge & is_open
        # Ages are kept relative to the current instant so float32 keeps every tick.
        length = w.age + edge_tick
        pulses = edge_count - w.count
        v_new = pulses * R / (jnp.where(close, length, 1.0) * dt)
        nxt = _Window(
            age=jnp.where(has_edge, N - edge_tick, jnp.where(is_open, w.age + N, w.age)),
            count=jnp.where(has_edge, edge_count, w.count),
            v=jnp.where(close, v_new, v_seen),
            dv=jnp.where(close, v_new - v_seen, w.dv),
            length=jnp.where(close, length, w.length),
            pulses=jnp.where(close, pulses, w.pulses),
            fresh=close,
        )
        return nxt, out

    init = _Window(-jnp.ones((), dtype), zero, zero, zero, zero, zero, jnp.zeros((), bool))
    _, out = jax.lax.scan(step, init, (readings.has_edge, readings.edge_tick, readings.edge_count))
    return out
