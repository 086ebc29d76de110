"""Acceleration estimators of the paper: ND (eq. 5), the LAE (eqs. 10-11) and their combination.

The LAE is kept in counts with its tracking error as state, ``e = n - x1/R``: the position
increment ``Ts^2/2*a`` is a tiny fraction of a metre-scale position but not of ``e``, so the
kernel keeps its digits in float32.  In exact arithmetic it equals the contract form of
docs/design.md section 4 (checked against :mod:`lae_jax.reference`).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.params import EncoderSpec, LAEGains, SwitchParams
from lae_jax.encoder.readings import MTVelocity
from lae_jax.estimators.interface import EstimatorOutput, Reading, run
from lae_jax.validation import check_nonnegative, check_positive

RULES = ("hard", "smooth")
_TINY = 1e-30


class LAEResult(NamedTuple):
    """LAE outputs at each sampling instant.

    Attributes
    ----------
    a : array [K]
        Estimated acceleration ``a_e`` in m/s^2.
    x : array [K]
        Estimated position ``x1`` in metres.
    v : array [K]
        Estimated velocity ``x2`` in m/s.
    """

    a: object
    x: object
    v: object


class CombinedResult(NamedTuple):
    """Combined estimator output.

    Attributes
    ----------
    a : array [K]
        Acceleration in m/s^2.
    use_lae : array [K]
        Weight of the LAE: bool for the hard rule, in [0, 1] for the smooth rule.
    """

    a: object
    use_lae: object


def nd(mt: MTVelocity, spec: EncoderSpec, *, use_window: bool = False):
    """Numerical differentiation of the M/T velocity, paper eq. (5).

    Parameters
    ----------
    mt : MTVelocity
        M/T velocity; ``mt.dv`` is the change at the latest publication, held.
    spec : EncoderSpec
        Sampling configuration.
    use_window : bool
        Divide by the window length T_v instead of Ts (hides the glitch the paper shows).

    Returns
    -------
    array [K]
        ``dv/Ts`` (or ``dv/T_v``) in m/s^2, held between publications.
    """
    if not use_window:
        return mt.dv / spec.Ts
    tv = mt.window_ticks * spec.clock_period
    return jnp.where(tv > 0, mt.dv / jnp.where(tv > 0, tv, 1.0), 0.0)


class LAEState(NamedTuple):
    """State of the LAE between sampling instants, in counts.

    Attributes
    ----------
    lead : array
        ``x1(k)/R - n(k-1)``: the predicted position relative to the last count.
    vel : array
        ``x2(k)/R`` in counts per second.
    last_count : array
        ``n(k-1)``.
    """

    lead: object
    vel: object
    last_count: object


def lae_init(count0) -> LAEState:
    """LAE state with ``x1(0) = x(0)`` and ``x2(0) = 0``.

    Parameters
    ----------
    count0 : array
        First count ``n(0)``.

    Returns
    -------
    LAEState
    """
    zero = jnp.zeros_like(count0)
    return LAEState(zero, zero, count0)


def lae_step(state: LAEState, count, gains: LAEGains, Ts: float):
    """One LAE update at a sampling instant.

    Parameters
    ----------
    state : LAEState
        State from the previous instant.
    count : array
        Count ``n(k)`` read now.
    gains : LAEGains
        ``KD1`` (1/s^2) and ``KD2`` (1/s).
    Ts : float
        Sampling period.

    Returns
    -------
    tuple
        ``(next_state, (acc, err, vel))`` with the acceleration ``a_e/R`` in counts/s^2, the
        tracking error ``n - x1/R`` and the velocity ``x2/R`` at this instant.
    """
    err = (count - state.last_count) - state.lead  # exact for whole counts
    acc = gains.KD1 * err - gains.KD2 * state.vel
    lead = -err + Ts * state.vel + (Ts * Ts / 2) * acc
    return LAEState(lead, state.vel + Ts * acc, count), (acc, err, state.vel)


@partial(jax.jit, static_argnames=("spec",))
def lae(counts, gains: LAEGains, spec: EncoderSpec) -> LAEResult:
    """Low-acceleration estimator: a PD-driven double integrator tracking the encoder position.

    Parameters
    ----------
    counts : array [K]
        Encoder counts at the sampling instants (float, from ``read_encoder``).
    gains : LAEGains
        ``KD1`` (1/s^2) and ``KD2`` (1/s); see :func:`lae_jax.estimators.gains.lae_gains`.
    spec : EncoderSpec
        Resolution and sampling period.

    Returns
    -------
    LAEResult
        Estimated acceleration, position and velocity; initial state ``x1(0) = x(0)``,
        ``x2(0) = 0``.
    """
    out = run(LAE(spec), gains, Reading(counts))
    return LAEResult(a=out.a, x=out.aux.x, v=out.v)


def _lae_condition(v, dv, switch: SwitchParams, scale=1.0):
    absv = jnp.abs(v)
    return (absv < switch.vmin * scale) | (jnp.abs(dv) < switch.C * scale * absv)


def select_lae(on_lae, v, dv, switch: SwitchParams, hysteresis: float = 0.0):
    """Hard switching rule at one instant: whether the combined estimator uses the LAE.

    Parameters
    ----------
    on_lae : bool array
        Whether the LAE was selected at the previous instant (only used with hysteresis).
    v, dv : array
        M/T velocity and its change at the latest publication.
    switch : SwitchParams
        Thresholds ``vmin`` and ``C``.
    hysteresis : float
        Leave the LAE only when both thresholds are exceeded by the factor ``1 + hysteresis``.

    Returns
    -------
    bool array
        The selection now.
    """
    enter = _lae_condition(v, dv, switch)
    if hysteresis == 0.0:
        return enter
    return jnp.where(on_lae, _lae_condition(v, dv, switch, 1.0 + hysteresis), enter)


def check_switch(switch: SwitchParams) -> None:
    """Raise ValueError unless the thresholds are > 0 (tracers are not checked).

    Parameters
    ----------
    switch : SwitchParams
        ``vmin`` (m/s) and ``C``.
    """
    check_positive("vmin", switch.vmin, "m/s")
    check_positive("C", switch.C)


def combined(
    mt: MTVelocity,
    a_nd,
    a_lae,
    switch: SwitchParams = SwitchParams(),
    *,
    rule: str = "hard",
    hysteresis: float = 0.0,
    temperature: float = 0.1,
) -> CombinedResult:
    """Combined estimator, paper Sec. III-B: LAE where Condition 1 or 2 holds, else ND.

    Condition 1 is ``|v| < vmin``, Condition 2 ``|dv| < C*|v|``, with ``v`` and ``dv`` the M/T
    velocity and its change at the latest publication.

    Parameters
    ----------
    mt : MTVelocity
        M/T velocity.
    a_nd, a_lae : array [K]
        The two estimates.
    switch : SwitchParams
        ``vmin`` (m/s) and ``C``.
    rule : {"hard", "smooth"}
        The literal rule, or sigmoid gates in log space (for gradients).
    hysteresis : float
        Hard rule only: once on the LAE, leave it only when both thresholds are exceeded by
        the factor ``1 + hysteresis``; 0 disables it.
    temperature : float
        Smooth rule only: gate width in natural-log units of the ratios; > 0.

    Returns
    -------
    CombinedResult
        Acceleration and the LAE weight at each instant.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    check_switch(switch)
    check_nonnegative("hysteresis", hysteresis)
    if rule == "smooth":
        check_positive("temperature", temperature)
        absv = jnp.abs(mt.v) + _TINY
        g1 = jax.nn.sigmoid((jnp.log(switch.vmin) - jnp.log(absv)) / temperature)
        g2 = jax.nn.sigmoid((jnp.log(switch.C * absv) - jnp.log(jnp.abs(mt.dv) + _TINY)) / temperature)
        w = 1.0 - (1.0 - g1) * (1.0 - g2)  # smooth "Condition 1 or Condition 2"
        return CombinedResult(a=w * a_lae + (1.0 - w) * a_nd, use_lae=w)
    if hysteresis == 0.0:
        use = _lae_condition(mt.v, mt.dv, switch)
    else:
        step = lambda on, vdv: (lambda now: (now, now))(select_lae(on, *vdv, switch, hysteresis))  # noqa: E731
        _, use = jax.lax.scan(step, jnp.ones((), bool), (mt.v, mt.dv))
    return CombinedResult(a=jnp.where(use, a_lae, a_nd), use_lae=use)


# -- the interface (lae_jax.estimators.interface) --------------------------------------------


def _cast_gains(gains: LAEGains, dtype) -> LAEGains:
    return LAEGains(jnp.asarray(gains.KD1, dtype), jnp.asarray(gains.KD2, dtype))


class ND(NamedTuple):
    """Numerical differentiation (paper eq. 5) as an estimator of the interface.

    Reads ``dv`` (and ``window_ticks``) of the M/T reading; ``params`` is unused (None).

    Parameters
    ----------
    spec : EncoderSpec
        Sampling configuration.
    use_window : bool
        Divide by the window length T_v instead of Ts.
    """

    spec: EncoderSpec
    use_window: bool = False
    needs_edge_slots = 0

    def init(self, params, reading0: Reading):
        """No state.

        Parameters
        ----------
        params : None
            Unused.
        reading0 : Reading
            First reading (unused).

        Returns
        -------
        tuple
            ``()``.
        """
        del params, reading0
        return ()

    def step(self, state, reading: Reading, params):
        """``dv/Ts`` (or ``dv/T_v``) at this instant; the velocity is the M/T one.

        Parameters
        ----------
        state : tuple
            ``()``.
        reading : Reading
            Needs ``v``, ``dv`` (and ``window_ticks`` with ``use_window``).
        params : None
            Unused.

        Returns
        -------
        tuple
            ``((), EstimatorOutput)``.
        """
        del params
        return state, EstimatorOutput(nd(reading, self.spec, use_window=self.use_window), reading.v)


class LAEAux(NamedTuple):
    """Internals of the LAE at an instant.

    Attributes
    ----------
    x : array
        Estimated position ``x1`` in metres.
    """

    x: object


class LAE(NamedTuple):
    """The low-acceleration estimator (paper eqs. 10-11) as an estimator of the interface.

    ``params`` is :class:`~lae_jax.params.LAEGains`; the state stays in counts
    (:class:`LAEState`), cast to the dtype of the first count.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: LAEGains, reading0: Reading) -> LAEState:
        """``x1(0) = x(0)``, ``x2(0) = 0``.

        Parameters
        ----------
        params : LAEGains
            Unused (the initial state does not depend on it).
        reading0 : Reading
            First reading (its ``count``).

        Returns
        -------
        LAEState
        """
        del params
        return lae_init(jnp.asarray(reading0.count))

    def step(self, state: LAEState, reading: Reading, params: LAEGains):
        """One LAE update (:func:`lae_step`) with the gains cast to the state's dtype.

        Parameters
        ----------
        state : LAEState
            Previous state.
        reading : Reading
            Needs ``count``.
        params : LAEGains
            ``KD1`` (1/s^2) and ``KD2`` (1/s).

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)`` with ``aux`` an :class:`LAEAux`.
        """
        state_next, (acc, err, vel) = lae_step(state, reading.count, _cast_gains(params, state.lead.dtype), self.spec.Ts)
        R = self.spec.resolution
        return state_next, EstimatorOutput(acc * R, vel * R, LAEAux((reading.count - err) * R))


class CombinedGains(NamedTuple):
    """Tunable parameters of the combined estimator.

    Parameters
    ----------
    lae : LAEGains
        LAE gains.
    switch : SwitchParams
        ``vmin`` (m/s) and ``C`` of the rule.
    temperature : array
        Smooth rule only: gate width in natural-log units of the ratios, > 0.  A parameter, not
        part of the configuration, because the tuning anneals it under ``jit``.
    """

    lae: LAEGains
    switch: SwitchParams = SwitchParams()
    temperature: object = 0.1


class CombinedAux(NamedTuple):
    """Internals of the combined estimator at an instant.

    Attributes
    ----------
    use_lae : array
        Weight of the LAE: bool for the hard rule, in [0, 1] for the smooth rule.
    a_lae, a_nd : array
        The two estimates it chooses between (m/s^2).
    x : array
        The LAE's position ``x1`` in metres.
    """

    use_lae: object
    a_lae: object
    a_nd: object
    x: object


class CombinedState(NamedTuple):
    """State of the combined estimator.

    Attributes
    ----------
    lae : LAEState
        The LAE.
    on_lae : bool array
        Previous hard decision (for hysteresis; True before the first instant).
    """

    lae: LAEState
    on_lae: object


class Combined(NamedTuple):
    """The combined estimator (paper Sec. III-B) as an estimator of the interface.

    ``params`` is :class:`CombinedGains`; ND is ``dv/Ts`` of the M/T reading.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    rule : {"hard", "smooth"}
        The literal rule, or sigmoid gates in log space (for gradients).
    hysteresis : float
        Hard rule only: leave the LAE only when both thresholds are exceeded by ``1 + hysteresis``.
    nd_use_window : bool
        Its ND divides by the window length T_v instead of Ts (:class:`ND`).
    """

    spec: EncoderSpec
    rule: str = "hard"
    hysteresis: float = 0.0
    nd_use_window: bool = False
    needs_edge_slots = 0

    def init(self, params: CombinedGains, reading0: Reading) -> CombinedState:
        """The LAE's initial state and the LAE selected.

        Parameters
        ----------
        params : CombinedGains
            Unused by the state.
        reading0 : Reading
            First reading.

        Returns
        -------
        CombinedState

        Raises
        ------
        ValueError
            For an unknown rule, a negative hysteresis or a non-positive temperature.
        """
        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {self.rule!r}")
        check_nonnegative("hysteresis", self.hysteresis)
        if self.rule == "smooth":
            check_positive("temperature", params.temperature)
        return CombinedState(LAE(self.spec).init(params.lae, reading0), jnp.ones((), bool))

    def step(self, state: CombinedState, reading: Reading, params: CombinedGains):
        """LAE where Condition 1 or 2 holds, else ND (or the smooth blend).

        Parameters
        ----------
        state : CombinedState
            Previous state.
        reading : Reading
            Needs ``count``, ``v`` and ``dv`` (and ``window_ticks`` with ``nd_use_window``).
        params : CombinedGains
            LAE gains and thresholds.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)`` with ``aux`` a :class:`CombinedAux`; the velocity is
            the LAE's.
        """
        lae_state, lae_out = LAE(self.spec).step(state.lae, reading, params.lae)
        a_lae, a_nd, switch = lae_out.a, nd(reading, self.spec, use_window=self.nd_use_window), params.switch
        if self.rule == "smooth":
            absv = jnp.abs(reading.v) + _TINY
            t = params.temperature
            g1 = jax.nn.sigmoid((jnp.log(switch.vmin) - jnp.log(absv)) / t)
            g2 = jax.nn.sigmoid((jnp.log(switch.C * absv) - jnp.log(jnp.abs(reading.dv) + _TINY)) / t)
            w = 1.0 - (1.0 - g1) * (1.0 - g2)  # smooth "Condition 1 or Condition 2"
            a, on = w * a_lae + (1.0 - w) * a_nd, state.on_lae
        else:
            w = on = select_lae(state.on_lae, reading.v, reading.dv, switch, self.hysteresis)
            a = jnp.where(on, a_lae, a_nd)
        return CombinedState(lae_state, on), EstimatorOutput(a, lae_out.v, CombinedAux(w, a_lae, a_nd, lae_out.aux.x))
