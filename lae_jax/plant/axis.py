"""The one plant-period kernel: a :class:`lae_jax.plant.effects.RigModel` over one sampling period.

The period is split into ``substeps`` sub-steps of ``h = Ts/substeps``.  Per sub-step, with the
input ``u_j`` of the sub-step (docs/rig_model.md)::

    u_amp = u_amp + (1 - exp(-2 pi amplifier_hz h)) (u_j - u_amp)    (input_law "lag")
    u_amp = u_j                                                     (input_law "delay")
    force = Ku*u_amp - Kb*v + cogging(x) + position_force(x) - offset + disturbance - w
    v_new = implicit friction step of m dv/dt = force - F_friction(v)   (Moreau or LuGre)
    x_new = x + h (v + v_new) / 2                                    (trapezoidal position)

With ``back_emf_law = "lumped"`` the ``-Kb*v`` term is dropped and ``Kb`` joins the implicit
viscous coefficient instead.  The friction step is :func:`lae_jax.plant.friction.step_mass`
(Coulomb/Stribeck/viscous, sticks exactly) or :func:`lae_jax.plant.friction.lugre_step_mass`
(``friction_law = "lugre"``, with the bristle state ``z``).  The sub-step points are the encoder's
path.  Every choice is static (:class:`RigOptions`); its defaults reproduce the paper loop, and
:data:`DIAGNOSIS_OPTIONS` the rig simulation of the diagnosis.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.plant import effects as ef
from lae_jax.plant import friction as fr
from lae_jax.validation import check_nonnegative, check_positive, is_concrete

#: The static choices and their allowed values (the first is the default).
CHOICES = {
    "friction_law": ("static", "lugre"),
    "back_emf_law": ("explicit", "lumped"),
    "input_law": ("lag", "delay"),
    "count": ("floor", "round"),
}


class RigOptions(NamedTuple):
    """Static choices of a rig simulation (hashable: part of a static argument).

    Parameters
    ----------
    friction_law : {"static", "lugre"}
        Stick-slip Moreau step on the Coulomb/Stribeck/viscous map, or LuGre with its bristle
        state (``RigModel.lugre``).
    back_emf_law : {"explicit", "lumped"}
        ``-Kb*v`` as an explicit force term (the paper loop), or ``Kb`` added to the implicit
        viscous coefficient (the diagnosis, whose ``viscous`` already holds it).
    input_law : {"lag", "delay"}
        The controller output held over the period through the amplifier's first-order lag
        (``amplifier_hz``; the input delay is not modelled), or the logged input delayed by
        ``input_delay`` and averaged over each sub-step, with an ideal amplifier.
    count : {"floor", "round"}
        Encoder count ``floor(x/R)`` (the paper's up/down counter) or ``round(x/R)`` (the
        diagnosis's measurement on the grid).
    """

    friction_law: str = "static"
    back_emf_law: str = "explicit"
    input_law: str = "lag"
    count: str = "floor"


#: The options of the diagnosis's rig simulation (:mod:`lae_jax.plant.rigsim`).
DIAGNOSIS_OPTIONS = RigOptions(back_emf_law="lumped", input_law="delay", count="round")


def check_options(options: RigOptions) -> None:
    """Refuse an unknown static choice.

    Parameters
    ----------
    options : RigOptions
        Choices to check.
    """
    if not isinstance(options, RigOptions):
        raise ValueError(f"options must be a RigOptions, got {type(options).__name__}")  # noqa: TRY004 (the project's bad inputs are ValueErrors)
    for name, allowed in CHOICES.items():
        if getattr(options, name) not in allowed:
            raise ValueError(f"options.{name} must be one of {allowed}, got {getattr(options, name)!r}")


class PlantState(NamedTuple):
    """State of the axis at a sub-step boundary.

    Attributes
    ----------
    x : array
        Position in m.
    v : array
        Velocity in m/s.
    u_amp : array
        Amplifier output in units of u.
    z : array
        LuGre bristle deflection in m (0 for the static friction law).
    """

    x: object
    v: object
    u_amp: object
    z: object


def plant_params(mass, force_constant, back_emf=0.0, friction=None, cogging=None, amplifier_hz=0.0) -> ef.RigModel:
    """Build a validated :class:`lae_jax.plant.effects.RigModel` from a motor's parameters.

    Parameters
    ----------
    mass : float
        Moving mass in kg, > 0.
    force_constant : float
        Ku in N/V, > 0.
    back_emf : float
        Kb in N s/m, >= 0.
    friction : FrictionParams or LuGreParams, optional
        Friction (default: none); LuGre parameters fill ``RigModel.lugre`` (simulate them
        with ``RigOptions(friction_law="lugre")``).
    cogging : Periodic, optional
        Cogging force (default: none).
    amplifier_hz : float
        Amplifier bandwidth in Hz, >= 0 (0: ideal).

    Returns
    -------
    RigModel
    """
    check_positive("mass", mass, "kg")
    check_positive("force_constant", force_constant, "N/V")
    check_nonnegative("back_emf", back_emf, "N s/m")
    check_nonnegative("amplifier_hz", amplifier_hz, "Hz")
    friction = fr.friction_params() if friction is None else friction
    if not isinstance(friction, (fr.FrictionParams, fr.LuGreParams)):
        raise ValueError(f"friction must be FrictionParams or LuGreParams, got {type(friction).__name__}")
    lugre = ef.LuGre()
    if isinstance(friction, fr.LuGreParams):
        lugre, friction = ef.LuGre(friction.sigma0, friction.sigma1), friction.friction
    cogging = ef.Periodic() if cogging is None else cogging
    return ef.RigModel(mass=mass, force_constant=force_constant, viscous=friction.viscous, coulomb=friction.coulomb,
                       stribeck=ef.Stribeck(friction.static, friction.stribeck_velocity), cogging=cogging,
                       back_emf=back_emf, amplifier_hz=amplifier_hz, lugre=lugre)


def plant_init(x0=0.0, dtype=None) -> PlantState:
    """Axis at rest at ``x0``.

    Parameters
    ----------
    x0 : float
        Initial position in m.
    dtype : dtype, optional
        Floating dtype (default: JAX's default float).

    Returns
    -------
    PlantState
    """
    x = jnp.asarray(x0, dtype or jnp.result_type(float))
    zero = jnp.zeros_like(x)
    return PlantState(x, zero, zero, zero)


def delayed_inputs(buf, delay_periods, substeps: int):
    """Mean of the delayed, zero-order-held input over each sub-step of period ``k``.

    Parameters
    ----------
    buf : array [D]
        Logged inputs, ``buf[-1] = u[k]``, ``buf[-1-i] = u[k-i]``.
    delay_periods : array
        Input delay in periods (``input_delay / Ts``), ``<= D - 2``.
    substeps : int
        Sub-steps per period.

    Returns
    -------
    array [substeps]
        The exact impulse of the delayed input per sub-step over ``h``, continuous in the delay.
    """
    a = jnp.arange(substeps, dtype=buf.dtype) / substeps - delay_periods  # sub-step starts, in periods after t_k
    # The sub-step [a, a + 1/S) overlaps periods i0 and i0 + 1.  ceil - 1 (not floor) puts a start
    # on a period boundary in the later period with weight 0 on i0: the same value, but the
    # gradient in the delay is then its right derivative (nonzero at delay 0).
    i0 = jnp.ceil(a) - 1
    share = (i0 + 1 - a) * substeps
    w0 = jnp.where(share < 1, share, 1.0)  # share of the sub-step inside period k + i0
    last = buf.shape[0] - 1
    idx0 = jnp.clip(last + i0.astype(jnp.int32), 0, last)
    idx1 = jnp.minimum(idx0 + 1, last)
    return w0 * buf[idx0] + (1 - w0) * buf[idx1]


def _known_zero(value) -> bool:
    """Whether ``value`` is a zero known before tracing (adding it changes no force)."""
    return is_concrete(value) and np.ndim(value) == 0 and float(value) == 0.0


def _substep(state: PlantState, u, rig, options: RigOptions, h, friction, disturbance, noise):
    if options.input_law == "delay":
        u_amp = jnp.broadcast_to(jnp.asarray(u, state.x.dtype), state.u_amp.shape)
    elif isinstance(rig.amplifier_hz, (int, float)) and rig.amplifier_hz == 0:
        u_amp = jnp.broadcast_to(jnp.asarray(u, state.x.dtype), state.u_amp.shape)
    else:
        blend = jnp.where(rig.amplifier_hz > 0, -jnp.expm1(-2 * jnp.pi * rig.amplifier_hz * h), 1.0)
        u_amp = state.u_amp + blend * (u - state.u_amp)
    force = rig.force_constant * u_amp
    if options.back_emf_law == "explicit":
        force = force - rig.back_emf * state.v
    # A rig without cogging or position force (known when the model is built, not traced) skips
    # them: XLA keeps 0*sin(x), which cost a third of the loop's time.
    if not _known_zero(rig.cogging.amplitude):
        force = force + ef.periodic(state.x, rig.cogging)
    if not all(_known_zero(c) for c in rig.position_force.coefficients):
        force = force + ef.position_force(state.x, rig.position_force)
    if not _known_zero(rig.offset):
        force = force - rig.offset
    if disturbance is not None:
        force = force + disturbance
    if noise is not None:
        force = force - noise
    if options.friction_law == "lugre":
        bristles = fr.LuGreParams(rig.lugre.sigma0, rig.lugre.sigma1, friction)
        z, v, _ = fr.lugre_step_mass(state.z, state.v, force, bristles, rig.mass, h)
    else:
        v, _ = fr.step_mass(state.v, force, friction, rig.mass, h)
        z = state.z
    x = state.x + 0.5 * h * (state.v + v)
    return PlantState(x, v, u_amp, z)


def plant_period(state: PlantState, u, rig, spec, disturbance=None, noise=None, options: RigOptions = RigOptions(),
                 unroll: bool = False):
    """Advance the axis over one sampling period.

    Parameters
    ----------
    state : PlantState
        State at ``t_k``.
    u : array
        Input over ``[t_k, t_k+1)``: a scalar held over the period, or ``[substeps]`` values,
        one per sub-step (:func:`delayed_inputs`).
    rig : lae_jax.plant.effects.RigModel
        Axis parameters.
    spec : EncoderSpec or SimSpec
        Anything with ``Ts`` and ``substeps``.
    disturbance : array, optional
        Extra force in N over the period (an input disturbance), added.
    noise : array, optional
        Force noise ``w`` in N over the period, subtracted.
    options : RigOptions
        Static choices (default: the paper loop's).
    unroll : bool
        Unroll the sub-steps in Python rather than scanning them (the diagnosis's compiled form).

    Returns
    -------
    tuple
        ``(state_next, path)``: the state at ``t_k+1`` and the :class:`PlantState` at the
        ``substeps + 1`` sub-step boundaries (both ends included), the encoder's path.
    """
    h = spec.Ts / spec.substeps
    friction = ef.rig_friction(rig, options.back_emf_law == "lumped")
    per_substep = jnp.ndim(u) > 0
    if unroll:
        states = [state]
        for j in range(spec.substeps):
            states.append(_substep(states[-1], u[j] if per_substep else u, rig, options, h, friction, disturbance,
                                   noise))
        path = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *states)
        return states[-1], path

    def step(s, uj):
        nxt = _substep(s, u if uj is None else uj, rig, options, h, friction, disturbance, noise)
        return nxt, nxt

    end, path = jax.lax.scan(step, state, u if per_substep else None, length=spec.substeps)
    path = jax.tree_util.tree_map(lambda s0, rest: jnp.concatenate([s0[None], rest]), state, path)
    return end, path
