"""The paper-like rig: one documented set of plant, friction and controller parameters.

Lee & Song (2001) used a BLDC linear motor with a voltage-driven PWM amplifier (2.5 kHz
bandwidth), a 0.5 um encoder and Ts = 400 us, controlled by a PI velocity loop with Kp = 60,
Ki = 2000 and, for friction compensation, Ka = 25 V s^2/m (their Fig. 15).  They do not give the
mover's parameters, so the values below are chosen to be physically plausible for a small linear
motor stage and to reproduce their one quantitative closed-loop result: with PI alone
(Ka = 0) the mover stops for about 35 ms at a direction reversal of the calibration profile
(eq. (3) at 0.2 Hz, V = 0.04 m/s; Fig. 15).

========================  =========  ==================================================================
parameter                 value      reason
========================  =========  ==================================================================
mass                      5 kg       a small linear-motor mover with its table
force_constant            2 N/V      voltage drive: Kt/R_coil with Kt ~ 10 N/A and R_coil ~ 5 ohm
back_emf                  20 N s/m   Kt*Ke/R_coil for the same motor; the dominant damping
viscous                   0.5 N s/m  lubricated linear guides, small beside the back-EMF
coulomb                   0.18 N     sets the stop region: with PI alone it lasts ~35 ms (paper: 35 ms)
static                    0.234 N    break-away 30 % above Coulomb, a typical Stribeck hump
stribeck_velocity         1 mm/s     the hump fades within a few encoder counts per period
amplifier_hz              2500 Hz    the paper's PWM amplifier bandwidth (Sec. II-A)
u_max                     10 V       amplifier input range
========================  =========  ==================================================================

With these values ``Kp*Ku/m = 24 rad/s`` and ``Ki*Ku/m = 800 rad^2/s^2``, so the PI loop has a
natural frequency of 4.5 Hz at damping 0.50 (back-EMF and viscous friction included), well above the 0.2 Hz
calibration profile; ``Ka*Ku/m = 10`` makes the acceleration loop ten times the mover's inertia,
which is what lets the LAE's detection of the stop drive the command (paper Sec. IV).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from lae_jax.constants import PAPER_AMPLIFIER_HZ, PAPER_KI, PAPER_KP
from lae_jax.control.law import PIVelocity
from lae_jax.plant.axis import plant_params
from lae_jax.plant.effects import RigModel
from lae_jax.plant.friction import friction_params

CALIBRATION_FREQ_HZ = 0.2
CALIBRATION_AMPLITUDE = 0.04  # m/s
#: The values of the table above.
MASS = 5.0  # kg
FORCE_CONSTANT = 2.0  # N/V
BACK_EMF = 20.0  # N s/m
VISCOUS = 0.5  # N s/m
COULOMB = 0.18  # N
STATIC = 0.234  # N
STRIBECK_VELOCITY = 1e-3  # m/s
U_MAX = 10.0  # V


def paper_rig() -> RigModel:
    """The paper-like linear-motor axis (see the module docstring for every value's reason).

    Returns
    -------
    lae_jax.plant.effects.RigModel
        Back-EMF explicit (simulate it with the default :class:`lae_jax.plant.axis.RigOptions`).
    """
    return plant_params(
        mass=MASS,
        force_constant=FORCE_CONSTANT,
        back_emf=BACK_EMF,
        friction=friction_params(coulomb=COULOMB, viscous=VISCOUS, static=STATIC, stribeck_velocity=STRIBECK_VELOCITY),
        amplifier_hz=PAPER_AMPLIFIER_HZ,
    )


def paper_controller(Ka: float = 0.0) -> PIVelocity:
    """The paper's PI gains (Kp = 60, Ki = 2000) with acceleration gain ``Ka`` and u_max = 10 V.

    Parameters
    ----------
    Ka : float
        Acceleration feedback gain in V s^2/m (the paper's compensation uses 25).

    Returns
    -------
    lae_jax.control.law.PIVelocity
    """
    return PIVelocity(Kp=PAPER_KP, Ki=PAPER_KI, Ka=Ka, u_max=U_MAX)


class Reference(NamedTuple):
    """Reference velocity and acceleration at the sampling instants.

    Attributes
    ----------
    t : array [K]
        Sampling instants in s.
    v : array [K]
        Reference velocity v_r in m/s.
    a : array [K]
        Reference acceleration a_r in m/s^2.
    """

    t: object
    v: object
    a: object


def calibration_reference(duration_s: float, Ts: float, freq_hz: float = CALIBRATION_FREQ_HZ,
                          amplitude: float = CALIBRATION_AMPLITUDE) -> Reference:
    """The calibration profile, paper eq. (3): ``v_r = V cos(2 pi f t)``.

    Parameters
    ----------
    duration_s : float
        Length in seconds.
    Ts : float
        Sampling period.
    freq_hz : float
        Frequency (0.2 Hz in Fig. 11 and Fig. 15).
    amplitude : float
        V in m/s (0.04).

    Returns
    -------
    Reference
    """
    if not duration_s > Ts:
        raise ValueError(f"duration_s must exceed Ts = {Ts!r} s, got {duration_s!r}")
    t = jnp.arange(int(round(duration_s / Ts))) * Ts
    w = 2 * np.pi * freq_hz
    return Reference(t, amplitude * jnp.cos(w * t), -amplitude * w * jnp.sin(w * t))
