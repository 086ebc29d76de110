"""Result types of the encoder and M/T stages (time-major NamedTuples).

Conventions (docs/design.md section 4, made exact here):

* Sampling instant ``k`` is at ``t_k = k*Ts``, clock tick ``k*N`` with ``N = Ts/clock_period``.
* The motion is known on a sub-step grid, ``substeps`` points per period, and interpolated
  inside each sub-step by the cubic Hermite through position and velocity at both ends.
* Count ``n(t) = floor((x(t) + offset)/R)``; an edge is a change of ``n``.
* An edge at true time ``t_e`` is latched at the next tick strictly after it,
  ``L = floor(t_e/clock_period) + 1``.  An edge in ``[t_k, t_{k+1})`` therefore latches in
  ``[k*N + 1, (k+1)*N]``; its offset ``L - k*N`` lies in ``[1, N]``.
* Only the first edge of each period matters to the synchronous M/T method: it closes the window
  opened in an earlier period and opens the next one.  The velocity it yields is published at
  ``t_{k+1}`` (the first sampling instant at or after its latched time).
"""
from __future__ import annotations

from typing import NamedTuple


class EncoderReadings(NamedTuple):
    """What the counter and capture unit deliver, one row per sampling period.

    Attributes
    ----------
    counts : array [K]
        Count ``n(t_k)`` at each sampling instant (float dtype, whole numbers when hard).
    has_edge : bool array [K]
        Whether at least one edge occurs in ``[t_k, t_{k+1})``.
    edge_tick : array [K]
        Latched tick of the first edge in the period, as an offset from ``k*N`` in ``[1, N]``;
        0 where there is no edge.
    edge_count : array [K]
        Count right after that first edge; equal to ``counts`` where there is no edge.
    """

    counts: object
    has_edge: object
    edge_tick: object
    edge_count: object


class MTVelocity(NamedTuple):
    """Synchronous M/T velocity as the controller sees it at each sampling instant.

    Attributes
    ----------
    v : array [K]
        Velocity in m/s (held between publications; capped when the stale bound is on).
    dv : array [K]
        Change of ``v`` at its latest publication, in m/s (held).
    published : bool array [K]
        True at the instants where a new value was published.
    window_ticks : array [K]
        Length ``t_c - t_o`` of the latest published window, in clock ticks (0 before any).
    pulses : array [K]
        Count difference ``n_c - n_o`` of the latest published window.
    open_ticks : array [K]
        Time since the open window started, ``t_k - t_o``, in ticks (0 before the first edge).
    """

    v: object
    dv: object
    published: object
    window_ticks: object
    pulses: object
    open_ticks: object
