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

from lae_jax.estimators.interface import readings_of, run
from lae_jax.estimators.paper import LAE, lae_init
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import EncoderSpec, LAEGains
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.peers import PeerResult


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


class EdgeLAEState(NamedTuple):
    """State of :class:`LAEEdge` between two sampling instants.

    Attributes
    ----------
    lae : LAEState
        LAE on the interpolated position, in counts relative to ``base``.
    boundary : array
        Count boundary crossed by the latest opening edge (valid once ``any_edge``).
    any_edge : bool array
        Whether an edge has been latched before the instant (the M/T window is open).
    last_count : array
        Count at the previous instant, ``n(t_{k-1})``.
    base : array
        First count ``n(t_0)`` (positions are kept relative to it).
    """

    lae: object
    boundary: object
    any_edge: object
    last_count: object
    base: object


class LAEEdge(NamedTuple):
    """The edge-interpolated LAE as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads ``count``, the M/T ``v`` and ``open_ticks`` at ``t_k`` and the previous period's first
    edge; ``params`` is :class:`~lae_jax.params.LAEGains`.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: LAEGains, reading0) -> EdgeLAEState:
        """The LAE in the middle of the first count, no edge seen.

        Parameters
        ----------
        params : LAEGains
            Unused by the state.
        reading0 : Reading
            First reading (its ``count``).

        Returns
        -------
        EdgeLAEState
        """
        del params
        c0 = jnp.asarray(reading0.count)
        return EdgeLAEState(lae_init(jnp.asarray(0.5, c0.dtype)), c0, jnp.zeros((), bool), c0, c0)

    def step(self, state: EdgeLAEState, reading, params: LAEGains):
        """Take in the previous period's first edge, interpolate, update the LAE.

        Parameters
        ----------
        state : EdgeLAEState
            Previous state.
        reading : Reading
            Needs ``count``, ``v``, ``open_ticks``, ``has_edge`` and ``edge_count``.
        params : LAEGains
            LAE gains, cast to the state's dtype.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        crossed = jax.lax.stop_gradient(crossed_boundary(state.last_count, reading.edge_count))
        boundary = jnp.where(reading.has_edge, crossed, state.boundary)
        any_edge = state.any_edge | reading.has_edge
        x_hat = interpolated_position(reading.count, reading, boundary, any_edge, self.spec)
        lae_state, out = LAE(self.spec).step(state.lae, reading._replace(count=x_hat - state.base), params)
        return EdgeLAEState(lae_state, boundary, any_edge, reading.count, state.base), out._replace(aux=())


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
    mt = mt_velocity(readings, spec, stale_bound=stale_bound)
    out = run(LAEEdge(spec), gains, readings_of(readings, mt))
    return PeerResult(a=out.a, v=out.v)
