"""Edge-interpolated LAE: the LAE fed with a position read between the counts.

The LAE's weakness at low speed is the count staircase it has to follow; time stamps are what
the encoder knows better there.  At each instant the latest latched edge (the one that opened
the current M/T window) fixes the position exactly on a count boundary at its latched time, and
the M/T velocity carries it to ``t_k``:

    x_hat(t_k) = boundary + v_mt * (t_k - t_edge),   clipped to the current count cell,

so the position the LAE tracks is continuous instead of a staircase, while the clip keeps it
consistent with the count.  At speed it reduces to the count plus a sub-count correction; at rest
(no edge for a long time, the stale-bounded velocity falling to 0) to the boundary of the last
edge.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.estimators.paper import lae_init, lae_step
from lae_jax.encoder.mt import mt_init, mt_output, mt_update
from lae_jax.params import EncoderSpec, LAEGains
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.peers import PeerResult


class EdgeLAEState(NamedTuple):
    """Carry of the edge-interpolated LAE.

    Attributes
    ----------
    mt : MTState
        M/T counter (its ``age`` is the time since the latest opening edge).
    lae : LAEState
        LAE on the interpolated position (in counts).
    boundary : array
        Count boundary crossed by the latest opening edge (in counts; valid once
        ``mt.age >= 0``).
    """

    mt: object
    lae: object
    boundary: object


def crossed_boundary(count, edge_count):
    """Count boundary an edge crossed: its count after when it went up, one above when down.

    Parameters
    ----------
    count : array
        Count at the start of the edge's period.
    edge_count : array
        Count right after the edge.

    Returns
    -------
    array
        The boundary, in counts.
    """
    return jnp.where(edge_count > count, edge_count, edge_count + 1.0)


def interpolated_position(count, seen, boundary, has_edge, spec: EncoderSpec):
    """Position in counts between the count boundaries, from the latest edge and the M/T speed.

    Parameters
    ----------
    count : array
        Count ``n(t_k)``.
    seen : MTVelocity
        M/T output at ``t_k`` (``v`` and ``open_ticks``, the time since the latest opening edge).
    boundary : array
        Count boundary of that edge.
    has_edge : bool array
        Whether any edge has been seen.
    spec : EncoderSpec
        Resolution and clock.

    Returns
    -------
    array
        Position in counts, inside ``[count, count + 1]``; the cell's middle before any edge.
    """
    travelled = seen.v * seen.open_ticks * (spec.clock_period / spec.resolution)
    x = jnp.where(has_edge, boundary + travelled, count + 0.5)
    return jnp.clip(x, count, count + 1.0)


@partial(jax.jit, static_argnames=("spec", "stale_bound"))
def lae_edge(readings: EncoderReadings, gains: LAEGains, spec: EncoderSpec, stale_bound: bool = True) -> PeerResult:
    """Edge-interpolated LAE over recorded readings.

    Parameters
    ----------
    readings : EncoderReadings
        Counts and first latched edges, one row per period.
    gains : LAEGains
        LAE gains (see :func:`lae_jax.estimators.gains.lae_gains`).
    spec : EncoderSpec
        Encoder and sampling.
    stale_bound : bool
        M/T stale bound, so the interpolation stops when the mover stops.

    Returns
    -------
    PeerResult
        Acceleration and velocity at each instant.
    """
    dtype = readings.counts.dtype
    gains = LAEGains(jnp.asarray(gains.KD1, dtype), jnp.asarray(gains.KD2, dtype))
    c0 = readings.counts[0]

    def step(state: EdgeLAEState, row):
        seen = mt_output(state.mt, spec, stale_bound)
        x_hat = interpolated_position(row.counts, seen, state.boundary, state.mt.age >= 0, spec)
        lae_state, (acc, _, vel) = lae_step(state.lae, x_hat - c0, gains, spec.Ts)
        mt_next = mt_update(state.mt, seen, row, spec)
        boundary = jnp.where(row.has_edge, crossed_boundary(row.counts, row.edge_count), state.boundary)
        return EdgeLAEState(mt_next, lae_state, boundary), (acc, vel)

    init = EdgeLAEState(mt_init(dtype), lae_init(jnp.asarray(0.5, dtype)), c0)
    _, (acc, vel) = jax.lax.scan(step, init, readings)
    return PeerResult(a=acc * spec.resolution, v=vel * spec.resolution)
