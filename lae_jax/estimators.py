"""Acceleration estimators of the paper: ND (eq. 5), the LAE (eqs. 10-11) and their combination.

The LAE is kept in counts with its tracking error as state, ``e = n - x1/R``: the position
increment ``Ts^2/2*a`` is a tiny fraction of a metre-scale position but not of ``e``, so the
kernel keeps its digits in float32.  In exact arithmetic it equals the contract form of
DESIGN.md section 4 (checked against :mod:`lae_jax.reference`).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .params import EncoderSpec, LAEGains, SwitchParams
from .readings import MTVelocity
from .validation import check_nonnegative, check_positive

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


@partial(jax.jit, static_argnames=("spec",))
def lae(counts, gains: LAEGains, spec: EncoderSpec) -> LAEResult:
    """Low-acceleration estimator: a PD-driven double integrator tracking the encoder position.

    Parameters
    ----------
    counts : array [K]
        Encoder counts at the sampling instants (float, from ``read_encoder``).
    gains : LAEGains
        ``KD1`` (1/s^2) and ``KD2`` (1/s); see :func:`lae_jax.gains.lae_gains`.
    spec : EncoderSpec
        Resolution and sampling period.

    Returns
    -------
    LAEResult
        Estimated acceleration, position and velocity; initial state ``x1(0) = x(0)``,
        ``x2(0) = 0``.
    """
    Ts, R = spec.Ts, spec.resolution
    dtype = counts.dtype
    kd1 = jnp.asarray(gains.KD1, dtype)
    kd2 = jnp.asarray(gains.KD2, dtype)
    steps = jnp.diff(counts, append=counts[-1:])  # n(k+1) - n(k), exact for whole counts

    def step(carry, dn):
        err, vel = carry  # err = n(k) - x1(k)/R, vel = x2(k)/R (counts/s)
        acc = kd1 * err - kd2 * vel
        nxt = (err + dn - Ts * vel - (Ts * Ts / 2) * acc, vel + Ts * acc)
        return nxt, (acc, err, vel)

    zero = jnp.zeros((), dtype)
    _, (acc, err, vel) = jax.lax.scan(step, (zero, zero), steps)
    return LAEResult(a=acc * R, x=(counts - err) * R, v=vel * R)


def _lae_condition(v, dv, switch: SwitchParams, scale=1.0):
    absv = jnp.abs(v)
    return (absv < switch.vmin * scale) | (jnp.abs(dv) < switch.C * scale * absv)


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
    check_positive("vmin", switch.vmin, "m/s")
    check_positive("C", switch.C)
    check_nonnegative("hysteresis", hysteresis)
    if rule == "smooth":
        check_positive("temperature", temperature)
        absv = jnp.abs(mt.v) + _TINY
        g1 = jax.nn.sigmoid((jnp.log(switch.vmin) - jnp.log(absv)) / temperature)
        g2 = jax.nn.sigmoid((jnp.log(switch.C * absv) - jnp.log(jnp.abs(mt.dv) + _TINY)) / temperature)
        w = 1.0 - (1.0 - g1) * (1.0 - g2)  # smooth "Condition 1 or Condition 2"
        return CombinedResult(a=w * a_lae + (1.0 - w) * a_nd, use_lae=w)
    enter = _lae_condition(mt.v, mt.dv, switch)
    if hysteresis == 0.0:
        use = enter
    else:
        stay = _lae_condition(mt.v, mt.dv, switch, 1.0 + hysteresis)

        def step(on_lae, inputs):
            enter_k, stay_k = inputs
            now = jnp.where(on_lae, stay_k, enter_k)
            return now, now

        _, use = jax.lax.scan(step, jnp.ones((), bool), (enter, stay))
    return CombinedResult(a=jnp.where(use, a_lae, a_nd), use_lae=use)
