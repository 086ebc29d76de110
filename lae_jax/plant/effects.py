"""The rig model used for diagnosis and its effect vocabulary (DESIGN.md section 5).

A :class:`RigModel` is the nominal model of a model file (``[plant]``, ``[friction]``) plus one
small parameter type per effect; an absent effect has its strength at zero, so every model has
the same pytree shape and one compiled kernel serves them all.  Sign conventions (the inverse
dynamics of the EMPS reference model)::

    force_constant * u_plant(t) = mass * a + viscous * v + friction(v) + offset - cogging(x) + w(t)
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


class RigModel(NamedTuple):
    """Nominal rig model with every effect of the vocabulary (a pytree).

    Parameters
    ----------
    mass : array
        kg.
    force_constant : array
        N per unit of u.
    viscous : array
        N s/m (back-EMF included).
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


def periodic(x, p: Periodic):
    """``p.amplitude * sin(2 pi x / p.period + p.phase)``.

    Parameters
    ----------
    x : array
        Position in m.
    p : Periodic

    Returns
    -------
    array
    """
    return p.amplitude * jnp.sin(2 * math.pi * x / p.period + p.phase)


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
    hump = jnp.maximum(model.stribeck.static - model.coulomb, 0.0)
    return jnp.sign(v) * (model.coulomb + hump * jnp.exp(-jnp.square(v / model.stribeck.velocity)))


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
