"""Linear motor with friction, driven by a voltage amplifier, integrated in sub-steps.

``m dv/dt = Ku*u_amp - Kb*v + F_cog(x) + F_dist - F_friction`` with the amplifier output
``u_amp`` (ideal, or a first-order lag of ``amplifier_hz``) and the back-EMF acting as the damping
``Kb``.  The controller output is held over each sampling period (zero-order hold); the period is
split into ``spec.substeps`` sub-steps, each an implicit friction step (Coulomb/Stribeck/viscous
via :func:`lae_jax.plant.friction.step_mass`, or LuGre via :func:`lae_jax.plant.friction.lugre_step_mass`)
followed by a trapezoidal position update.  The sub-step points are the encoder's path.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.plant import friction as fr
from lae_jax.params import EncoderSpec
from lae_jax.validation import check_nonnegative, check_positive


class PlantParams(NamedTuple):
    """Physical parameters of the axis (a pytree: every leaf may be traced or vmapped).

    Parameters
    ----------
    mass : array
        Moving mass in kg.
    force_constant : array
        Amplifier and motor gain Ku in N per unit of u (N/V).
    back_emf : array
        Back-EMF damping Kb in N s/m (voltage drive: ``Kt*Ke/R_coil``).
    friction : FrictionParams or LuGreParams
        Friction model; the type chooses the integrator.
    cogging : CoggingParams
        Position-periodic force.
    amplifier_hz : array
        Amplifier bandwidth in Hz; 0 for an ideal amplifier.
    """

    mass: object
    force_constant: object
    back_emf: object
    friction: object
    cogging: object = fr.CoggingParams()
    amplifier_hz: object = 0.0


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
        LuGre bristle deflection in m (0 for static friction maps).
    """

    x: object
    v: object
    u_amp: object
    z: object


def plant_params(mass, force_constant, back_emf=0.0, friction=None, cogging=None, amplifier_hz=0.0) -> PlantParams:
    """Build validated :class:`PlantParams`.

    Parameters
    ----------
    mass : float
        Moving mass in kg, > 0.
    force_constant : float
        Ku in N/V, > 0.
    back_emf : float
        Kb in N s/m, >= 0.
    friction : FrictionParams or LuGreParams, optional
        Friction (default: none).
    cogging : CoggingParams, optional
        Cogging force (default: none).
    amplifier_hz : float
        Amplifier bandwidth in Hz, >= 0 (0: ideal).

    Returns
    -------
    PlantParams
    """
    check_positive("mass", mass, "kg")
    check_positive("force_constant", force_constant, "N/V")
    check_nonnegative("back_emf", back_emf, "N s/m")
    check_nonnegative("amplifier_hz", amplifier_hz, "Hz")
    friction = fr.friction_params() if friction is None else friction
    if not isinstance(friction, (fr.FrictionParams, fr.LuGreParams)):
        raise ValueError(f"friction must be FrictionParams or LuGreParams, got {type(friction).__name__}")
    cogging = fr.CoggingParams() if cogging is None else cogging
    return PlantParams(mass, force_constant, back_emf, friction, cogging, amplifier_hz)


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


def _substep(state: PlantState, u, p: PlantParams, h, disturbance):
    if isinstance(p.amplifier_hz, (int, float)) and p.amplifier_hz == 0:
        u_amp = jnp.broadcast_to(jnp.asarray(u, state.x.dtype), state.u_amp.shape)
    else:
        blend = jnp.where(p.amplifier_hz > 0, -jnp.expm1(-2 * jnp.pi * p.amplifier_hz * h), 1.0)
        u_amp = state.u_amp + blend * (u - state.u_amp)
    force = (
        p.force_constant * u_amp - p.back_emf * state.v + fr.cogging_force(state.x, p.cogging) + disturbance
    )
    if isinstance(p.friction, fr.LuGreParams):
        z, v, _ = fr.lugre_step_mass(state.z, state.v, force, p.friction, p.mass, h)
    else:
        v, _ = fr.step_mass(state.v, force, p.friction, p.mass, h)
        z = state.z
    x = state.x + 0.5 * h * (state.v + v)
    return PlantState(x, v, u_amp, z)


def plant_period(state: PlantState, u, params: PlantParams, spec: EncoderSpec, disturbance=0.0):
    """Advance the axis over one sampling period with ``u`` held.

    Parameters
    ----------
    state : PlantState
        State at ``t_k``.
    u : array
        Controller output applied over ``[t_k, t_k+1)``.
    params : PlantParams
        Axis parameters.
    spec : EncoderSpec
        Sampling period and sub-steps.
    disturbance : array
        Extra force in N over the period (an input disturbance).

    Returns
    -------
    tuple
        ``(state_next, path)``: the state at ``t_k+1`` and the :class:`PlantState` at the
        ``substeps + 1`` sub-step boundaries (both ends included), the encoder's path.
    """
    h = spec.substep_period

    def step(s, _):
        nxt = _substep(s, u, params, h, disturbance)
        return nxt, nxt

    end, path = jax.lax.scan(step, state, None, length=spec.substeps)
    path = jax.tree_util.tree_map(lambda s0, rest: jnp.concatenate([s0[None], rest]), state, path)
    return end, path
