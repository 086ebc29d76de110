"""A fast and a slow edge-interpolated LAE, blended by how much they disagree for the speed.

One LAE cannot serve every kind of motion (docs/generalisation.md): a fast one follows moves and
sines but passes the time-stamp noise of the interpolated position, which grows with the speed
(1 clock tick of latch error is ``|v| * clock_period`` of position), at constant speed; a slow one
is the reverse.  Both run on the same interpolated position (:mod:`lae_jax.peers.lae_edge`), and
the output moves from the slow to the fast estimate when their difference, low-passed, exceeds
what the noise at this speed explains:

    f_k = f_{k-1} + smoothing * (|a_fast - a_slow| - f_{k-1})
    w_k = clip(f_k / (speed_scale * |v_mt| + floor) - 1, 0, 1)
    a_k = a_slow + w_k * (a_fast - a_slow)      (v_k the same)

so ``w = 0`` (the slow LAE) while the disagreement is within one noise level and ``w = 1`` (the
fast one) from two noise levels on.  ``lae-tune tune --estimator lae_edge_blend`` tunes the fast
LAE on the training family and then chooses the slow LAE and the constants on validation motion
(:mod:`tuning.optim.blend_rule`); :data:`RULE` is that choice on the paper's encoder.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.encoder.mt import mt_velocity
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.interface import EstimatorOutput, readings_of, run
from lae_jax.params import EncoderSpec, LAEGains
from lae_jax.peers import PeerResult
from lae_jax.peers.lae_edge import LAEEdge
from lae_jax.validation import check_positive, is_concrete


class BlendRule(NamedTuple):
    """The slow LAE and the blend's constants (set on validation motion, docs/generalisation.md).

    Attributes
    ----------
    slow_wb_hz, slow_zeta : float
        The slow LAE's bandwidth (Hz) and damping.
    speed_scale : float
        Noise level of the disagreement per unit speed, in 1/s ((m/s^2) per (m/s)).
    floor : float
        Noise level at rest, in m/s^2.
    smoothing : float
        Weight of the newest disagreement in its low-pass, in (0, 1] (0.1: about 10 periods).
    """

    slow_wb_hz: float = 75.0
    slow_zeta: float = 0.39
    speed_scale: float = 0.19
    floor: float = 0.02
    smoothing: float = 0.1


#: The choice on the paper's encoder (default run, rounded; docs/generalisation.md), used by default.
RULE = BlendRule()


class BlendParams(NamedTuple):
    """Parameters of :class:`LAEEdgeBlend` (a pytree: every field may be traced).

    Attributes
    ----------
    fast, slow : LAEGains
        Gains of the two LAEs.
    speed_scale, floor, smoothing : array
        As in :class:`BlendRule`.
    """

    fast: LAEGains
    slow: LAEGains
    speed_scale: object
    floor: object
    smoothing: object


def blend_params(fast: LAEGains, Ts: float, rule: BlendRule = RULE) -> BlendParams:
    """Parameters with the given fast LAE and the slow LAE and constants of ``rule``.

    Values are checked where concrete (a search passes traced ones).

    Parameters
    ----------
    fast : LAEGains
        The fast LAE's gains.
    Ts : float
        Sampling period in seconds (for the slow LAE's gains).
    rule : BlendRule
        Slow LAE and blend constants.

    Returns
    -------
    BlendParams

    Raises
    ------
    ValueError
        For a non-positive ``speed_scale`` or ``floor``, ``smoothing`` outside (0, 1], or a slow
        LAE that :func:`lae_jax.estimators.gains.lae_gains` refuses.
    """
    check_positive("speed_scale", rule.speed_scale, "1/s")
    check_positive("floor", rule.floor, "m/s^2")
    if is_concrete(rule.smoothing) and not 0.0 < float(rule.smoothing) <= 1.0:
        raise ValueError(f"smoothing must lie in (0, 1], got {rule.smoothing!r}")
    slow = lae_gains(rule.slow_wb_hz, rule.slow_zeta, Ts)
    return BlendParams(fast, slow, rule.speed_scale, rule.floor, rule.smoothing)


class BlendState(NamedTuple):
    """State of :class:`LAEEdgeBlend`: both LAEs and the low-passed disagreement (m/s^2)."""

    fast: object
    slow: object
    disagreement: object


class LAEEdgeBlend(NamedTuple):
    """The blend as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads what :class:`~lae_jax.peers.lae_edge.LAEEdge` reads; ``params`` is :class:`BlendParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: BlendParams, reading0) -> BlendState:
        """Both LAEs as :meth:`LAEEdge.init` starts them, no disagreement yet.

        Parameters
        ----------
        params : BlendParams
            Unused by the state.
        reading0 : Reading
            First reading.

        Returns
        -------
        BlendState
        """
        one = LAEEdge(self.spec)
        fast = one.init(params.fast, reading0)
        return BlendState(fast, one.init(params.slow, reading0), jnp.zeros_like(jnp.asarray(reading0.count)))

    def step(self, state: BlendState, reading, params: BlendParams):
        """Step both LAEs and blend their outputs.

        Parameters
        ----------
        state : BlendState
            Previous state.
        reading : Reading
            As :meth:`LAEEdge.step` needs it (``v`` is the M/T speed the noise level scales with).
        params : BlendParams
            Gains and constants, cast to the state's dtype.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``; ``aux`` is the fast LAE's weight ``w``.
        """
        one = LAEEdge(self.spec)
        dtype = state.disagreement.dtype
        cast = lambda z: jnp.asarray(z, dtype)  # noqa: E731
        fast_state, fast = one.step(state.fast, reading, params.fast)
        slow_state, slow = one.step(state.slow, reading, params.slow)
        gap = fast.a - slow.a
        f = state.disagreement + cast(params.smoothing) * (jnp.abs(gap) - state.disagreement)
        noise = cast(params.speed_scale) * jnp.abs(reading.v) + cast(params.floor)
        w = jnp.clip(f / noise - 1.0, 0.0, 1.0)
        out = EstimatorOutput(slow.a + w * gap, slow.v + w * (fast.v - slow.v), w)
        return BlendState(fast_state, slow_state, f), out


@partial(jax.jit, static_argnames=("spec", "stale_bound"))
def lae_edge_blend(readings: EncoderReadings, params: BlendParams, spec: EncoderSpec,
                   stale_bound: bool = True) -> PeerResult:
    """The blend over recorded readings.

    Parameters
    ----------
    readings : EncoderReadings
        Counts and first latched edges, one row per period.
    params : BlendParams
        See :func:`blend_params`.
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
    out = run(LAEEdgeBlend(spec), params, readings_of(readings, mt))
    return PeerResult(a=out.a, v=out.v)
