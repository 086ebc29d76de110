"""The rig model, the one parameter type of every simulated axis, and its effect vocabulary.

A :class:`RigModel` is the nominal model of a model file (``[plant]``, ``[friction]``) plus one
small parameter type per effect, the back-EMF, the amplifier bandwidth and the LuGre bristles; an
absent effect has its strength at zero, so every model has the same pytree shape and one compiled
kernel serves them all (the paper loop, tuning, the diagnosis).  Which friction law, back-EMF form,
input path and count rounding a simulation uses is a static choice,
:class:`lae_jax.plant.axis.RigOptions` (docs/rig_model.md).  Sign conventions (the inverse
dynamics of the EMPS reference model)::

    force_constant * u_plant(t) = mass * a + (viscous + back_emf) * v + friction(v) + offset - cogging(x) + w(t)
    friction(v) = sign(v) * (coulomb + (static - coulomb) * exp(-(v / stribeck_velocity)^2))
    cogging(x) = amplitude * sin(2 pi x / period + phase)                    (a force on the mover)
    x_measured = x + amplitude * sin(2 pi x / period + phase)                 (encoder cyclic error)
    u_plant(t) = u_logged(t - delay)                                          (input delay)
    u_logged = u_law + bias + amplitude * sin(2 pi frequency t + phase)       (input disturbance)

``w`` is force noise.  The input disturbance is what the logged controller output holds beyond
the controller law (an injected signal, an amplifier offset ahead of the log); it reaches the plant
with ``u_logged`` and shows only as ``u`` differing from the law.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from lae_jax.plant import friction as fr
from lae_jax.validation import check_finite_array, check_nonnegative, check_positive

#: Effects a diagnosis can name (besides ``"none"``), in the order they are tried.
VOCABULARY = ("coulomb", "viscous", "stribeck", "offset", "cogging", "encoder_cyclic", "input_delay",
              "input_disturbance", "mass")
#: Effects that are keys of the ``[plant]`` table rather than tables of their own.
NOMINAL = ("mass", "viscous", "coulomb", "offset")


class Periodic(NamedTuple):
    """A position-periodic term ``amplitude * sin(2 pi x / period + phase)``.

    Parameters
    ----------
    amplitude : array
        N (cogging) or m (encoder cyclic error); 0 when absent.
    period : array
        m, > 0.
    phase : array
        rad.
    """

    amplitude: object = 0.0
    period: object = 1e-3
    phase: object = 0.0


class Stribeck(NamedTuple):
    """Stribeck hump of the friction curve.

    Parameters
    ----------
    static : array
        Break-away force Fs in N (``static <= coulomb`` means no hump).
    velocity : array
        Stribeck velocity vs in m/s, > 0.
    """

    static: object = 0.0
    velocity: object = 1e-3


class Disturbance(NamedTuple):
    """Input disturbance ``bias + amplitude * sin(2 pi frequency t + phase)`` in units of u.

    Parameters
    ----------
    bias : array
        Constant part.
    amplitude : array
        Sine amplitude.
    frequency : array
        Hz, > 0.
    phase : array
        rad.
    """

    bias: object = 0.0
    amplitude: object = 0.0
    frequency: object = 1.0
    phase: object = 0.0


class LuGre(NamedTuple):
    """Bristles of the LuGre friction law (used only when ``RigOptions.friction_law = "lugre"``).

    Parameters
    ----------
    sigma0 : array
        Bristle stiffness in N/m, > 0.
    sigma1 : array
        Bristle damping in N s/m, >= 0.
    """

    sigma0: object = 1e5
    sigma1: object = 0.0


class RigModel(NamedTuple):
    """Nominal rig model with every effect of the vocabulary (a pytree).

    Parameters
    ----------
    mass : array
        kg.
    force_constant : array
        N per unit of u.
    viscous : array
        Viscous friction in N s/m (the back-EMF too when it is lumped into it, as in a
        model file of the diagnosis).
    coulomb : array
        N.
    offset : array
        Constant force in N on the right-hand side of the inverse dynamics (see the module doc).
    stribeck : Stribeck
    cogging : Periodic
        Force in N.
    encoder_cyclic : Periodic
        Position error in m.
    input_delay : array
        s, >= 0.
    input_disturbance : Disturbance
    back_emf : array
        Back-EMF damping Kb in N s/m (voltage drive: ``Kt*Ke/R_coil``); 0 when it is lumped into
        ``viscous``.
    amplifier_hz : array
        Amplifier bandwidth in Hz; 0 for an ideal amplifier.
    lugre : LuGre
        Bristles of the LuGre law (ignored by the static friction law).
    """

    mass: object
    force_constant: object
    viscous: object = 0.0
    coulomb: object = 0.0
    offset: object = 0.0
    stribeck: Stribeck = Stribeck()
    cogging: Periodic = Periodic()
    encoder_cyclic: Periodic = Periodic()
    input_delay: object = 0.0
    input_disturbance: Disturbance = Disturbance()
    back_emf: object = 0.0
    amplifier_hz: object = 0.0
    lugre: LuGre = LuGre()


def cogging_params(amplitude=0.0, period=1e-3, phase=0.0) -> Periodic:
    """Build a validated :class:`Periodic` (a cogging force or an encoder cyclic error).

    Parameters
    ----------
    amplitude : float or array
        Peak value (N or m), >= 0.
    period : float or array
        Spatial period in m, > 0.
    phase : float or array
        Phase in rad, finite.

    Returns
    -------
    Periodic
    """
    fr._each(check_nonnegative, "amplitude", amplitude, "N")
    fr._each(check_positive, "period", period, "m")
    check_finite_array("phase", phase)
    return Periodic(amplitude, period, phase)


def rig_friction(model: RigModel, lumped_back_emf: bool = False) -> fr.FrictionParams:
    """The friction map of ``model`` as :class:`lae_jax.plant.friction.FrictionParams`.

    Parameters
    ----------
    model : RigModel
    lumped_back_emf : bool
        Add ``back_emf`` to the viscous coefficient (the back-EMF then acts through the implicit
        viscous term of the friction step).

    Returns
    -------
    FrictionParams
        ``static`` stored as ``max(static, coulomb)`` (a low ``static`` means no hump).
    """
    viscous = model.viscous + model.back_emf if lumped_back_emf else model.viscous
    return fr.FrictionParams(model.coulomb, viscous, jnp.maximum(model.stribeck.static, model.coulomb),
                             model.stribeck.velocity)


def periodic(x, p: Periodic):
    """``p.amplitude * sin(2 pi x / p.period + p.phase)``.

    Parameters
    ----------
    x : array
        Position in m.
    p : Periodic
        Cast to the floating dtype of ``x``.

    Returns
    -------
    array
        Periodic in ``x`` with ``p.period``, of zero mean over a period.
    """
    x = jnp.asarray(x, fr._float_dtype(x))
    p = fr._cast(p, x.dtype)
    return p.amplitude * jnp.sin((2 * math.pi) * x / p.period + p.phase)


def friction_force(v, model: RigModel):
    """Sliding friction ``sign(v) (Fc + (Fs - Fc) exp(-(v/vs)^2))`` (hard sign, no viscous part).

    Parameters
    ----------
    v : array
        Velocity in m/s.
    model : RigModel

    Returns
    -------
    array
        N; 0 at ``v = 0``.
    """
    v = jnp.asarray(v, fr._float_dtype(v))
    return jnp.sign(v) * fr.stribeck_magnitude(v, rig_friction(model))


def disturbance(t, p: Disturbance):
    """Input disturbance at times ``t`` in units of u.

    Parameters
    ----------
    t : array
        s.
    p : Disturbance

    Returns
    -------
    array
    """
    return p.bias + p.amplitude * jnp.sin(2 * math.pi * p.frequency * t + p.phase)


def has_effect(model: RigModel, name: str) -> bool:
    """Whether ``model`` contains effect ``name`` (a nonzero strength).

    Parameters
    ----------
    model : RigModel
    name : str
        A name of :data:`VOCABULARY`.

    Returns
    -------
    bool
    """
    if name not in VOCABULARY:
        raise ValueError(f"unknown effect {name!r}; the vocabulary is {VOCABULARY}")
    if name == "mass":
        return True
    if name == "stribeck":
        return float(model.stribeck.static) > float(model.coulomb)
    if name in ("cogging", "encoder_cyclic"):
        return float(getattr(model, name).amplitude) != 0.0
    if name == "input_disturbance":
        d = model.input_disturbance
        return float(d.bias) != 0.0 or float(d.amplitude) != 0.0
    return float(getattr(model, name)) != 0.0
