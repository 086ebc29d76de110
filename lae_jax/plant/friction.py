"""Friction of a linear axis: Coulomb, viscous and Stribeck maps, a stick-slip step, LuGre.

Static maps (:func:`sliding_friction`, :func:`smooth_friction`) give the force opposing a
velocity.  A mass under a set-valued Coulomb law must not be integrated through the hard map
(it chatters around ``v = 0`` and injects energy); :func:`step_mass` advances it by one implicit
(Moreau) time step instead, and is what the plant calls per sub-step.  :func:`lugre_step` is
the dynamic LuGre alternative, with a semi-implicit bristle update stable at any step length.

Every function follows the floating dtype of its signal inputs (``v``, ``force``, ``z``, ``x``);
parameters are cast to it, so float32 stays float32 under strict dtype promotion.  The
velocity-dependent friction magnitude (the Stribeck curve) is

    g(v) = Fc + (Fs - Fc) * exp(-(v/vs)^2),

with ``Fs`` the static (break-away) force.  A ``static`` below ``coulomb`` (such as the 0
default of a bare :class:`FrictionParams`) means ``Fs = Fc``: no Stribeck hump.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from lae_jax.validation import check_nonnegative, check_positive, is_concrete

Array = object


class FrictionParams(NamedTuple):
    """Coulomb, viscous and Stribeck friction of a linear axis.

    Parameters
    ----------
    coulomb : array
        Coulomb (sliding) friction Fc in N.
    viscous : array
        Viscous coefficient Fv in N s/m.
    static : array
        Static (break-away) friction Fs in N.  :func:`friction_params` stores it explicitly
        (``Fs = Fc`` when not given); a value below ``coulomb``, e.g. the default 0, acts as
        ``Fs = Fc`` (no Stribeck hump).
    stribeck_velocity : array
        Stribeck velocity vs in m/s, the width of the hump.

    Use :func:`friction_params` to build a validated instance.
    """

    coulomb: Array = 0.0
    viscous: Array = 0.0
    static: Array = 0.0
    stribeck_velocity: Array = 1e-3


class LuGreParams(NamedTuple):
    """LuGre dynamic friction (Canudas de Wit et al., 1995).

    Parameters
    ----------
    sigma0 : array
        Bristle stiffness in N/m (typically 1e4 - 1e7).
    sigma1 : array
        Bristle damping in N s/m.
    friction : FrictionParams
        Steady-state map: the Stribeck curve g(v) from ``coulomb``, ``static`` and
        ``stribeck_velocity``, plus the viscous term ``viscous * v``.

    Use :func:`lugre_params` to build a validated instance.
    """

    sigma0: Array
    sigma1: Array
    friction: FrictionParams


# -- validation -------------------------------------------------------------------------------


def _each(check, name, value, unit=""):
    """Apply a scalar check to every element, so batched (vmapped) parameters validate too."""
    if not is_concrete(value):
        return
    arr = np.asarray(value)
    if arr.ndim == 0:
        check(name, value, unit)
        return
    for item in arr.ravel():
        check(name, item, unit)


def _check_friction(p: FrictionParams) -> None:
    _each(check_nonnegative, "coulomb", p.coulomb, "N")
    _each(check_nonnegative, "viscous", p.viscous, "N s/m")
    _each(check_nonnegative, "static", p.static, "N")
    _each(check_positive, "stribeck_velocity", p.stribeck_velocity, "m/s")
    if is_concrete(p.static) and is_concrete(p.coulomb):
        fs, fc = np.broadcast_arrays(np.asarray(p.static, float), np.asarray(p.coulomb, float))
        bad = fs < fc
        if bad.any():
            i = tuple(np.argwhere(bad)[0]) if bad.ndim else ()
            raise ValueError(
                "static friction must be >= coulomb friction (Fs < Fc is not allowed), got "
                f"static Fs = {float(fs[i])!r} N < coulomb Fc = {float(fc[i])!r} N"
            )


def friction_params(coulomb=0.0, viscous=0.0, static=None, stribeck_velocity=1e-3) -> FrictionParams:
    """Build validated :class:`FrictionParams`.

    Parameters
    ----------
    coulomb : float or array
        Coulomb friction Fc in N, >= 0.
    viscous : float or array
        Viscous coefficient Fv in N s/m, >= 0.
    static : float or array, optional
        Break-away force Fs in N, >= coulomb.  ``None`` stores ``Fs = Fc`` (no Stribeck hump).
    stribeck_velocity : float or array
        Stribeck velocity vs in m/s, > 0.

    Returns
    -------
    FrictionParams
        With ``static`` stored explicitly.

    Raises
    ------
    ValueError
        On a negative or NaN coefficient, ``static < coulomb`` or ``stribeck_velocity <= 0``.
    """
    p = FrictionParams(coulomb, viscous, coulomb if static is None else static, stribeck_velocity)
    _check_friction(p)
    return p


def lugre_params(sigma0, sigma1, friction: FrictionParams) -> LuGreParams:
    """Build validated :class:`LuGreParams`.

    Parameters
    ----------
    sigma0 : float or array
        Bristle stiffness in N/m, > 0.
    sigma1 : float or array
        Bristle damping in N s/m, >= 0.
    friction : FrictionParams
        Steady-state friction (validated as in :func:`friction_params`).

    Returns
    -------
    LuGreParams
    """
    _each(check_positive, "sigma0", sigma0, "N/m")
    _each(check_nonnegative, "sigma1", sigma1, "N s/m")
    if not isinstance(friction, FrictionParams):
        raise ValueError(f"friction must be a FrictionParams, got {type(friction).__name__}")
    _check_friction(friction)
    return LuGreParams(sigma0, sigma1, friction)


# -- static maps ------------------------------------------------------------------------------


def _float_dtype(*values):
    """The floating dtype the signal inputs ask for (ints promote to the default float)."""
    dtype = jnp.result_type(*values)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _cast(tree, dtype):
    return type(tree)(*(jnp.asarray(leaf, dtype) for leaf in tree))


def _stribeck(v, p: FrictionParams):
    """g(v) for parameters already cast; ``max(Fs - Fc, 0)`` makes a low ``static`` mean no hump."""
    hump = jnp.maximum(p.static - p.coulomb, 0.0)
    return p.coulomb + hump * jnp.exp(-jnp.square(v / p.stribeck_velocity))


def stribeck_magnitude(v, p: FrictionParams):
    """Stribeck curve ``g(v) = Fc + (Fs - Fc) exp(-(v/vs)^2)``, the sliding friction magnitude.

    Parameters
    ----------
    v : array
        Velocity in m/s.
    p : FrictionParams
        Friction parameters (``viscous`` is not used).

    Returns
    -------
    array
        g(v) in N, >= 0, even in ``v``; ``g(0) = Fs``.
    """
    v = jnp.asarray(v, _float_dtype(v))
    return _stribeck(v, _cast(p, v.dtype))


def sliding_friction(v, p: FrictionParams):
    """Friction force opposing a sliding velocity: ``g(v) sign(v) + Fv v`` (hard sign).

    Parameters
    ----------
    v : array
        Velocity in m/s.
    p : FrictionParams
        Friction parameters.

    Returns
    -------
    array
        Friction force in N (odd in ``v``; 0 at ``v = 0``).  Use :func:`step_mass` to
        integrate a mass with it; the hard sign in an explicit integrator chatters.
    """
    v = jnp.asarray(v, _float_dtype(v))
    p = _cast(p, v.dtype)
    return _stribeck(v, p) * jnp.sign(v) + p.viscous * v


def smooth_friction(v, p: FrictionParams, smoothing_velocity):
    """Differentiable friction: :func:`sliding_friction` with ``sign(v)`` -> ``tanh(v/eps)``.

    Parameters
    ----------
    v : array
        Velocity in m/s.
    p : FrictionParams
        Friction parameters.
    smoothing_velocity : float
        eps in m/s, > 0; the map tends to the hard one as eps -> 0 (for ``|v| >> eps``).

    Returns
    -------
    array
        Friction force in N, smooth in ``v`` and every parameter.
    """
    check_positive("smoothing_velocity", smoothing_velocity, "m/s")
    v = jnp.asarray(v, _float_dtype(v))
    p = _cast(p, v.dtype)
    eps = jnp.asarray(smoothing_velocity, v.dtype)
    return _stribeck(v, p) * jnp.tanh(v / eps) + p.viscous * v


# -- stick-slip time step ---------------------------------------------------------------------


def step_mass(v, force, p: FrictionParams, mass, h):
    """One implicit (Moreau) step of ``m dv/dt = force - F_friction(v)`` of length ``h``.

    Coulomb friction is set-valued at rest and the viscous term is implicit, so

        m (v_new - v) = h force - h Fv v_new - h Fmag s,   s in Sgn(v_new),

    whose unique solution is ``v_new = sign(p_free) * max(|p_free| - h Fmag, 0) / (m + h Fv)``
    with ``p_free = m v + h force``.  When ``|p_free| <= h Fmag`` the mover sticks: ``v_new``
    is exactly 0 and friction balances the applied force.  ``Fmag`` is the Stribeck curve at
    the current ``|v|`` while the motion continues in the same direction, and the break-away
    force ``Fs`` when the mover starts from rest or the applied force would reverse it (the
    velocity passes through 0, where friction is ``Fs``); so friction never reverses the
    velocity inside a step and ``v_new`` is continuous in ``force``.

    Parameters
    ----------
    v : array
        Velocity at the start of the step in m/s.
    force : array
        Applied force, held over the step, in N.
    p : FrictionParams
        Friction parameters.
    mass : float
        Moving mass in kg, > 0.
    h : float
        Step length in s, > 0.

    Returns
    -------
    v_new : array
        Velocity at the end of the step in m/s.
    friction_force : array
        Friction force applied over the step in N, ``force - m (v_new - v) / h``.  With the
        displacement ``h v_new`` of this scheme its work ``-h friction_force v_new`` is never
        positive: the step never injects energy, and with ``force = 0`` the kinetic energy
        never grows.
    """
    check_positive("mass", mass, "kg")
    check_positive("h", h, "s")
    dtype = _float_dtype(v, force)
    v, force = jnp.asarray(v, dtype), jnp.asarray(force, dtype)
    p = _cast(p, dtype)
    m, h = jnp.asarray(mass, dtype), jnp.asarray(h, dtype)

    p_free = m * v + h * force  # momentum after the step without friction
    direction = jnp.sign(p_free)
    continuing = direction * jnp.sign(v) > 0
    fmag = jnp.where(continuing, _stribeck(v, p), jnp.maximum(p.static, p.coulomb))
    v_new = direction * jnp.maximum(jnp.abs(p_free) - h * fmag, 0.0) / (m + h * p.viscous)
    stuck = v_new == 0
    # The direct forms equal force - m*(v_new - v)/h but keep their digits in float32.
    friction = jnp.where(stuck, p_free / h, p.viscous * v_new + fmag * direction)
    return v_new, friction


# -- LuGre ------------------------------------------------------------------------------------


def _lugre_contraction(v, g, s0, h):
    """``a = 1 / (1 + h sigma0 |v| / g)`` written as ``g / (g + h sigma0 |v|)``, safe at g = 0."""
    den = g + h * s0 * jnp.abs(v)
    ok = den > 0
    return jnp.where(ok, g / jnp.where(ok, den, 1.0), 1.0)


def lugre_step(z, v, p: LuGreParams, h):
    """One semi-implicit step of the LuGre bristle state and its friction force.

    ``dz/dt = v - sigma0 |v| z / g(v)``, ``F = sigma0 z + sigma1 dz/dt + Fv v``.  The decay
    term is implicit in ``z``:

        z_new = (z + h v) / (1 + h sigma0 |v| / g(v)),

    so the update is stable for any ``h`` (a contraction towards the steady state, and
    ``|z_new| <= max g / sigma0`` whenever ``|z| <= max g / sigma0``), however stiff the
    bristles.  The force uses ``z_new`` and ``dz/dt = (z_new - z) / h``.

    Parameters
    ----------
    z : array
        Bristle deflection at the start of the step in m.
    v : array
        Velocity over the step in m/s.
    p : LuGreParams
        LuGre parameters.
    h : float
        Step length in s, > 0.

    Returns
    -------
    z_new : array
        Bristle deflection at the end of the step in m.
    F : array
        Friction force over the step in N.
    """
    check_positive("h", h, "s")
    dtype = _float_dtype(z, v)
    z, v = jnp.asarray(z, dtype), jnp.asarray(v, dtype)
    fp = _cast(p.friction, dtype)
    s0, s1 = jnp.asarray(p.sigma0, dtype), jnp.asarray(p.sigma1, dtype)
    h = jnp.asarray(h, dtype)

    z_new = _lugre_contraction(v, _stribeck(v, fp), s0, h) * (z + h * v)
    dz = (z_new - z) / h
    return z_new, s0 * z_new + s1 * dz + fp.viscous * v


def lugre_step_mass(z, v, force, p: LuGreParams, mass, h):
    """One step of a mass under LuGre friction, implicit in both velocity and bristle state.

    Solves the linear system

        z_new = (z + h v_new) / (1 + h sigma0 |v| / g(v)),
        m (v_new - v) = h force - h (sigma0 z_new + sigma1 (z_new - z)/h + Fv v_new),

    with the nonlinear coefficient frozen at the current ``v``.  Chaining :func:`lugre_step`
    with an explicit velocity update instead gains energy of order ``h sqrt(sigma0/m)`` per
    step on the stiff bristle oscillation and is unstable for ``h sigma1 / m > 2``; this step is
    stable for any ``h`` and, with ``force = 0``, never increases ``m v^2/2 + sigma0 z^2/2``
    wherever the LuGre model itself is passive, ``|v| <= 4 g(v) (sigma1 + Fv) / sigma1^2``
    (always when ``sigma1 = 0``).

    Parameters
    ----------
    z : array
        Bristle deflection at the start of the step in m.
    v : array
        Velocity at the start of the step in m/s.
    force : array
        Applied force, held over the step, in N.
    p : LuGreParams
        LuGre parameters.
    mass : float
        Moving mass in kg, > 0.
    h : float
        Step length in s, > 0.

    Returns
    -------
    z_new : array
        Bristle deflection at the end of the step in m.
    v_new : array
        Velocity at the end of the step in m/s (the displacement of the step is ``h v_new``).
    friction_force : array
        Friction force over the step in N; ``m (v_new - v) = h (force - friction_force)``.
    """
    check_positive("mass", mass, "kg")
    check_positive("h", h, "s")
    dtype = _float_dtype(z, v, force)
    z, v, force = (jnp.asarray(a, dtype) for a in (z, v, force))
    fp = _cast(p.friction, dtype)
    s0, s1 = jnp.asarray(p.sigma0, dtype), jnp.asarray(p.sigma1, dtype)
    m, h = jnp.asarray(mass, dtype), jnp.asarray(h, dtype)

    a = _lugre_contraction(v, _stribeck(v, fp), s0, h)
    # Substituting z_new = a (z + h v_new) into the momentum balance leaves one linear equation.
    num = m * v + h * force - (h * s0 * a + s1 * (a - 1.0)) * z
    v_new = num / (m + a * h * (h * s0 + s1) + h * fp.viscous)
    z_new = a * (z + h * v_new)
    friction = s0 * z_new + s1 * (z_new - z) / h + fp.viscous * v_new
    return z_new, v_new, friction


def lugre_steady_state(v, p: LuGreParams):
    """Steady-state LuGre force at constant velocity: ``g(v) sign(v) + Fv v``.

    Parameters
    ----------
    v : array
        Velocity in m/s.
    p : LuGreParams
        LuGre parameters.

    Returns
    -------
    array
        ``sigma0 z_ss + Fv v`` in N with ``z_ss = g(v) sign(v) / sigma0``; equals
        :func:`sliding_friction` of ``p.friction``.
    """
    v = jnp.asarray(v, _float_dtype(v))
    fp = _cast(p.friction, v.dtype)
    s0 = jnp.asarray(p.sigma0, v.dtype)
    z_ss = _stribeck(v, fp) * jnp.sign(v) / s0
    return s0 * z_ss + fp.viscous * v
