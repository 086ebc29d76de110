"""The controller family shared by the paper loop and the rig simulation.

Two laws, each with an acceleration (Ka) term, saturated at ``+-u_max`` (docs/rig_model.md)::

    pi_velocity:  u = Kp (v_ref - v) + Ki I + Ka (a_ref - a),   I += Ts (v_ref - v) unless saturated
    pd_position:  u = kp kv (x_ref - x_m) - kv v + Ka (a_ref - a)

``pd_position`` in a control engineer's units: ``kv`` (units of u per m/s) is the velocity-loop
gain and ``kp`` (1/s) the position-loop gain, the bandwidth of the position loop in rad/s when the
velocity loop is fast; ``kp*kv`` is the position stiffness (units of u per m).  Which velocity ``v``
and acceleration ``a`` the law sees is a static choice, :class:`ControllerLaw`: the M/T velocity
or a difference of the measured positions (in the rig simulation optionally low-passed, as drive
firmware filters it), with the estimator's acceleration in the paper loop
(:mod:`lae_jax.control.loop`, every velocity) and the differences' in the rig simulation.  The
gains are pytrees; the choices are static.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from lae_jax.constants import PAPER_KI, PAPER_KP
from lae_jax.validation import check_finite_array, check_nonnegative, check_positive, is_concrete

#: Velocities a law may be computed from.
VELOCITIES = ("mt", "central", "backward")
#: Conventions of the Ka term.
KA_TERMS = ("reference", "measured")


class PIVelocity(NamedTuple):
    """PI velocity loop with acceleration feedback (paper eq. 13) and clamping anti-windup.

    Parameters
    ----------
    Kp : array
        Proportional gain in units of u per m/s (V s/m).
    Ki : array
        Integral gain in units of u per m (V/m).
    Ka : array
        Acceleration gain in units of u per m/s^2 (V s^2/m).
    u_max : array
        Output saturation in units of u (``inf``: none).
    """

    Kp: object = PAPER_KP
    Ki: object = PAPER_KI
    Ka: object = 0.0
    u_max: object = math.inf


class PDPosition(NamedTuple):
    """Position loop ``u = kp*kv*(x_ref - x_m) - kv*v + Ka*(a_ref - a)`` (the EMPS rig's).

    Parameters
    ----------
    kp : array
        Position-loop gain in 1/s.
    kv : array
        Velocity-loop gain in units of u per m/s.
    Ka : array
        Acceleration gain in units of u per m/s^2 (0: none).
    u_max : array
        Output saturation in units of u (``inf``: none).
    """

    kp: object
    kv: object
    Ka: object = 0.0
    u_max: object = math.inf


class ControllerLaw(NamedTuple):
    """Static choices of a controller law.

    Parameters
    ----------
    velocity : {"mt", "central", "backward"}
        ``"mt"``: the published M/T velocity with the estimator's acceleration (the paper loop);
        ``"central"``: ``(x_m[k] - x_m[k-2]) / (2 Ts)``; ``"backward"``: ``(x_m[k] - x_m[k-1]) / Ts``.
        With the two differences the rig simulation's acceleration is ``(v_b[k] - v_b[k-1]) / Ts``
        of the backward difference ``v_b``; the loop's is always its estimator's.
    ka : {"reference", "measured"}
        ``Ka (a_ref - a)`` with the reference acceleration (paper eq. 13), or ``-Ka a`` on the
        measured acceleration alone (``a_ref = 0``).
    velocity_filter_hz : float
        Cut-off ``f`` in Hz of a first-order low-pass on the difference velocity ``v_d`` (0: none),
        as drive firmware filters its difference::

            v_f[k] = v_f[k-1] + alpha (v_d[k] - v_f[k-1]),   alpha = 1 - exp(-2 pi f Ts),   v_f[-1] = 0

        (the rig starts at rest).  Only with ``"central"`` or ``"backward"``; the acceleration of
        the Ka term stays the unfiltered difference.
    """

    velocity: str = "mt"
    ka: str = "reference"
    velocity_filter_hz: float = 0.0


#: The paper loop: PI on the M/T velocity, ``Ka (a_r - a_e)``.
PAPER_LAW = ControllerLaw("mt", "reference")


def default_law(gains) -> ControllerLaw:
    """The rig simulation's law for a gains type: PI on "backward", PD on "central", ``-Ka a``.

    Parameters
    ----------
    gains : PIVelocity or PDPosition

    Returns
    -------
    ControllerLaw
    """
    return ControllerLaw("central" if isinstance(gains, PDPosition) else "backward", "measured")


def check_law(law: ControllerLaw, allowed=VELOCITIES, Ts=None) -> None:
    """Refuse an unknown velocity or Ka convention, or a bad velocity filter.

    Parameters
    ----------
    law : ControllerLaw
        Choices to check.
    allowed : tuple of str
        Velocities the caller can provide.
    Ts : float, optional
        Sampling period in s: when given, the velocity filter must lie below its Nyquist
        frequency ``1 / (2 Ts)``.
    """
    if not isinstance(law, ControllerLaw):
        raise ValueError(f"law must be a ControllerLaw, got {type(law).__name__}")  # noqa: TRY004 (the project's bad inputs are ValueErrors)
    if law.velocity not in allowed:
        raise ValueError(f"law.velocity must be one of {allowed} here, got {law.velocity!r}")
    if law.ka not in KA_TERMS:
        raise ValueError(f"law.ka must be one of {KA_TERMS}, got {law.ka!r}")
    f = law.velocity_filter_hz
    if isinstance(f, bool) or not isinstance(f, (int, float, np.floating, np.integer)) or not math.isfinite(f) or f < 0:
        raise ValueError(f"law.velocity_filter_hz must be a finite number >= 0 Hz (0: no filter), got {f!r}")
    if f > 0 and law.velocity == "mt":
        raise ValueError("law.velocity_filter_hz filters a difference velocity: it needs velocity 'central' or "
                         f"'backward', got 'mt' with a {f!r} Hz filter")
    if Ts is not None and f > 0 and not f < 0.5 / Ts:
        raise ValueError(f"law.velocity_filter_hz = {f!r} Hz must lie below the Nyquist frequency "
                         f"1/(2 Ts) = {0.5 / Ts:g} Hz")


def filter_alpha(law: ControllerLaw, Ts: float) -> float:
    """Gain ``alpha = 1 - exp(-2 pi f Ts)`` of the law's velocity filter (1: no filter).

    Parameters
    ----------
    law : ControllerLaw
    Ts : float
        Sampling period in s.

    Returns
    -------
    float
    """
    f = float(law.velocity_filter_hz)
    return 1.0 if f == 0 else 1.0 - math.exp(-2 * math.pi * f * Ts)


def check_controller(gains, prefix: str = "", scalar: bool = False) -> None:
    """Validate concrete controller gains.

    Parameters
    ----------
    gains : PIVelocity or PDPosition
        Gains to check: every gain >= 0 and not NaN, ``u_max > 0`` (``inf`` allowed).
    prefix : str
        Put before each name in messages (``"controller."``).
    scalar : bool
        Also require every gain to be a scalar.
    """
    if not isinstance(gains, (PIVelocity, PDPosition)):
        raise ValueError(f"controller must be PDPosition or PIVelocity, got {type(gains).__name__}")  # noqa: TRY004 (the project's bad inputs are ValueErrors)
    for field, value in zip(gains._fields, gains):
        if scalar and is_concrete(value) and np.ndim(value) != 0:
            raise ValueError(f"{prefix}{field} must be a scalar, got shape {np.shape(value)}")
        if field != "u_max":
            check_nonnegative(prefix + field, value)
    u_max = gains.u_max
    if is_concrete(u_max) and np.all(np.asarray(u_max) == math.inf):
        return
    check_positive(prefix + "u_max", u_max)
    check_finite_array(prefix + "u_max", u_max)


def differences(xm, xm1, xm2, Ts, velocity: str):
    """Velocity and acceleration of the measured positions ``x_m[k]``, ``x_m[k-1]``, ``x_m[k-2]``.

    Parameters
    ----------
    xm, xm1, xm2 : array
        Measured positions in m.
    Ts : float
        Sampling period in s.
    velocity : {"central", "backward"}

    Returns
    -------
    tuple
        ``(v, a)`` in m/s and m/s^2.
    """
    vb, vb1 = (xm - xm1) / Ts, (xm1 - xm2) / Ts
    v = (xm - xm2) / (2 * Ts) if velocity == "central" else vb
    return v, (vb - vb1) / Ts


def ka_term(gains, a_ref, a, law: ControllerLaw):
    """The acceleration term ``Ka (a_ref - a)``, or ``Ka (-a)`` for ``law.ka = "measured"``.

    Parameters
    ----------
    gains : PIVelocity or PDPosition
    a_ref, a : array
        Reference and fed-back acceleration in m/s^2.
    law : ControllerLaw

    Returns
    -------
    array
    """
    return gains.Ka * ((a_ref - a) if law.ka == "reference" else -a)


def pi_velocity(gains: PIVelocity, v_ref, v, a_ref, a, integral, Ts, law: ControllerLaw = PAPER_LAW, u_max=None):
    """One sample of the PI velocity law with clamping anti-windup.

    Parameters
    ----------
    gains : PIVelocity
    v_ref, v : array
        Reference and fed-back velocity in m/s.
    a_ref, a : array
        Reference and fed-back acceleration in m/s^2.
    integral : array
        Integral of the velocity error before this sample.
    Ts : float
        Sampling period in s.
    law : ControllerLaw
        The Ka convention.
    u_max : array, optional
        Saturation (default ``gains.u_max``).

    Returns
    -------
    tuple
        ``(u, saturated, integral_next)``: the saturated output, whether it saturated, and the
        integral frozen while saturated (else ``integral + Ts*(v_ref - v)``).
    """
    u_max = gains.u_max if u_max is None else u_max
    err = v_ref - v
    u_raw = gains.Kp * err + gains.Ki * integral + ka_term(gains, a_ref, a, law)
    u = jnp.clip(u_raw, -u_max, u_max)
    saturated = jnp.abs(u_raw) > u_max
    return u, saturated, jnp.where(saturated, integral, integral + Ts * err)


def pd_position(gains: PDPosition, x_ref, x_m, v, a_ref, a, law: ControllerLaw, u_max=None):
    """One sample of the PD position law ``kp kv (x_ref - x_m) - kv v + Ka (a_ref - a)``, saturated.

    Parameters
    ----------
    gains : PDPosition
    x_ref, x_m : array
        Reference and measured position in m.
    v : array
        Fed-back velocity in m/s.
    a_ref, a : array
        Reference and fed-back acceleration in m/s^2.
    law : ControllerLaw
        The Ka convention.
    u_max : array, optional
        Saturation (default ``gains.u_max``).

    Returns
    -------
    array
        The saturated output.
    """
    u_max = gains.u_max if u_max is None else u_max
    return jnp.clip(pd_unsaturated(gains, x_ref, x_m, v, a_ref, a, law), -u_max, u_max)


def pd_unsaturated(gains: PDPosition, x_ref, x_m, v, a_ref, a, law: ControllerLaw):
    """The PD position law before saturation (the loop records whether it saturates).

    Parameters
    ----------
    gains : PDPosition
    x_ref, x_m : array
        Reference and measured position in m.
    v : array
        Fed-back velocity in m/s.
    a_ref, a : array
        Reference and fed-back acceleration in m/s^2.
    law : ControllerLaw
        The Ka convention.

    Returns
    -------
    array
        ``kp kv (x_ref - x_m) - kv v + Ka (a_ref - a)`` (or ``- Ka a``).
    """
    return gains.kp * gains.kv * (x_ref - x_m) - gains.kv * v + ka_term(gains, a_ref, a, law)
