"""Parameter types: nested NamedTuples, validated where they are made.

Two kinds of parameters flow through the kernels:

* static configuration (:class:`EncoderSpec`): hashable, made of Python numbers, fixes array
  sizes and integer tick counts, passed to ``jit`` as a static argument;
* tunable gains (:class:`LAEGains`, :class:`SwitchParams`): pytrees of arrays that ``grad`` and
  ``vmap`` see through.
"""
from __future__ import annotations

from typing import NamedTuple

from lae_jax.validation import check_positive

from lae_jax.constants import (  # noqa: F401  (re-exported: the paper setup)
    PAPER_C,
    PAPER_CLOCK_PERIOD,
    PAPER_RESOLUTION,
    PAPER_SUBSTEPS,
    PAPER_TS,
    PAPER_VMIN,
)


class EncoderSpec(NamedTuple):
    """Encoder, capture unit and sampling clock (static configuration).

    Parameters
    ----------
    resolution : float
        Metres per count R (quadrature x4 already folded in).
    Ts : float
        Sampling period in seconds.
    clock_period : float
        Period of the auxiliary capture clock in seconds; Ts must be a whole number of ticks.
    substeps : int
        Sub-steps per sampling period on which the motion is sampled; each sub-step is a whole
        number of clock ticks.

    Use :func:`encoder_spec` to build a validated instance.
    """

    resolution: float = PAPER_RESOLUTION
    Ts: float = PAPER_TS
    clock_period: float = PAPER_CLOCK_PERIOD
    substeps: int = PAPER_SUBSTEPS

    @property
    def ticks_per_period(self) -> int:
        """Clock ticks per sampling period, N = Ts / clock_period."""
        return int(round(self.Ts / self.clock_period))

    @property
    def ticks_per_substep(self) -> int:
        """Clock ticks per sub-step."""
        return self.ticks_per_period // self.substeps

    @property
    def substep_period(self) -> float:
        """Sub-step length in seconds."""
        return self.Ts / self.substeps


def encoder_spec(
    resolution: float = PAPER_RESOLUTION,
    Ts: float = PAPER_TS,
    clock_period: float = PAPER_CLOCK_PERIOD,
    substeps: int = PAPER_SUBSTEPS,
) -> EncoderSpec:
    """Build a validated :class:`EncoderSpec`.

    Parameters
    ----------
    resolution : float
        Metres per count, > 0.
    Ts : float
        Sampling period in seconds, > 0.
    clock_period : float
        Capture clock period in seconds, 0 < clock_period < Ts, dividing Ts.
    substeps : int
        Sub-steps per period, >= 1, dividing the ticks per period.

    Returns
    -------
    EncoderSpec
    """
    check_positive("resolution", resolution, "m per count")
    check_positive("Ts", Ts, "s")
    check_positive("clock_period", clock_period, "s")
    if not clock_period < Ts:
        raise ValueError(
            f"clock_period must be smaller than Ts = {Ts!r} s, got clock_period = {clock_period!r} s"
        )
    ratio = Ts / clock_period
    if abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ValueError(
            f"Ts / clock_period must be a whole number of ticks, got {ratio!r} "
            f"(Ts = {Ts!r} s, clock_period = {clock_period!r} s)"
        )
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    if int(round(ratio)) % substeps:
        raise ValueError(
            f"substeps must divide the {int(round(ratio))} clock ticks per period, got {substeps}"
        )
    return EncoderSpec(float(resolution), float(Ts), float(clock_period), int(substeps))


class LAEGains(NamedTuple):
    """Discrete LAE gains (docs/design.md section 4): ``a_e = KD1*(x - x1) - KD2*x2``.

    Parameters
    ----------
    KD1 : array
        Position gain in 1/s^2.
    KD2 : array
        Velocity gain in 1/s.
    """

    KD1: object
    KD2: object


class SwitchParams(NamedTuple):
    """Thresholds of the combined estimator (paper Sec. III-B).

    Parameters
    ----------
    vmin : array
        Condition 1 threshold on |v| in m/s.
    C : array
        Condition 2 threshold on |dv| / |v| (dimensionless).
    """

    vmin: object = PAPER_VMIN
    C: object = PAPER_C
