"""The rig model, the one parameter type of every simulated axis, and its effect vocabulary.

A :class:`RigModel` is the nominal model of a model file (``[plant]``, ``[friction]``) plus one
small parameter type per effect, the back-EMF, the amplifier bandwidth and the LuGre bristles; an
absent effect has its strength at zero, so every model has the same pytree shape and one compiled
kernel serves them all (the paper loop, tuning, the diagnosis).  Which friction law, back-EMF form,
input path and count rounding a simulation uses is a static choice,
:class:`lae_jax.plant.axis.RigOptions` (docs/rig_model.md).  Sign conventions (the inverse
dynamics of the EMPS reference model)::

    force_constant * u_plant(t) = mass * a + (viscous + back_emf) * v + friction(v) + offset - cogging(x)
                                  - position_force(x) + w(t)
    friction(v) = sign(v) * (coulomb + (static - coulomb) * exp(-(v / stribeck_velocity)^2))
    cogging(x) = amplitude * sin(2 pi x / period + phase)                    (a force on the mover)
    position_force(x) = sum_k c_k P_k(clip((x - center) / half_range, -1, 1)), k = 1..4  (one too)
    x_measured = x + amplitude * sin(2 pi x / period + phase)                 (encoder cyclic error)
    u_plant(t) = u_logged(t - delay)                                          (input delay)
    u_logged = u_law + bias + amplitude * ((1 - square) sin(2 pi frequency t + phase) + square s(t))
               + sum_k s_k sin(2 pi k frequency t) + c_k cos(2 pi k frequency t),  k = 2..5
    s(t) = +1 while frac(frequency t + phase / 2 pi) < duty, else -1           (input disturbance)

``P_k`` is the Legendre polynomial of degree k (``P_0``, a constant, is the offset's business); the
position force is held at its end values beyond ``center +- half_range`` (the range it was fitted
on), so that a polynomial never grows without bound where no data constrained it.  ``w`` is force
noise.  The input disturbance is what the logged controller output holds beyond
the controller law (an injected signal, an amplifier offset ahead of the log); it reaches the plant
with ``u_logged`` and shows only as ``u`` differing from the law.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.plant import friction as fr
from lae_jax.validation import check_finite_array, check_nonnegative, check_positive, is_concrete

#: Effects a diagnosis can name (besides ``"none"``), in the order they are tried.
VOCABULARY = ("coulomb", "viscous", "stribeck", "offset", "cogging", "encoder_cyclic", "position_force",
              "input_delay", "input_disturbance", "mass")
#: Highest Legendre degree of the position force.
POSITION_DEGREE = 4
#: Harmonics of the input disturbance's fundamental that :class:`Harmonics` holds.
HARMONIC_ORDERS = (2, 3, 4, 5)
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


class Legendre(NamedTuple):
    """Coefficients in N of the Legendre polynomials P_1 .. P_4 of a position force.

    Four scalar leaves rather than one array, so that a model stays a pytree of scalars (every
    consumer of :class:`RigModel` validates, draws and compares scalar leaves) of fixed shape.
    """

    p1: object = 0.0
    p2: object = 0.0
    p3: object = 0.0
    p4: object = 0.0


class PositionForce(NamedTuple):
    """A slowly varying force on the mover, a Legendre series in the normalised position.

    ``F(x) = sum_k c_k P_k(s)``, ``s = clip((x - center) / half_range, -1, 1)``.

    Parameters
    ----------
    coefficients : Legendre
        ``c_1 .. c_4`` in N; all zero when absent.
    center : array
        m, the middle of the position range the series is defined on.
    half_range : array
        m, > 0, half its width.
    """

    coefficients: Legendre = Legendre()
    center: object = 0.0
    half_range: object = 1.0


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


class Harmonics(NamedTuple):
    """Sine and cosine coefficients, in units of u, of harmonics 2..5 of a disturbance's fundamental.

    ``sum_k s_k sin(2 pi k f t) + c_k cos(2 pi k f t)``, ``k`` in :data:`HARMONIC_ORDERS`, ``f`` the
    disturbance's frequency: referenced to ``t = 0`` (not to the fundamental's phase), so that the
    coefficients are the linear parameters of a least-squares fit.  Eight scalar leaves, so that a
    model stays a pytree of scalars of fixed shape; all zero when the disturbance has no harmonics.
    """

    s2: object = 0.0
    c2: object = 0.0
    s3: object = 0.0
    c3: object = 0.0
    s4: object = 0.0
    c4: object = 0.0
    s5: object = 0.0
    c5: object = 0.0


class Disturbance(NamedTuple):
    """Input disturbance in units of u: a sine or a square (pulse) wave on a bias, and harmonics.

    ``bias + amplitude * ((1 - square) sin(2 pi frequency t + phase) + square s(t))`` with the
    square wave ``s(t) = +1`` while ``frac(frequency t + phase / 2 pi) < duty``, else ``-1``: one
    pytree for both shapes, so one compiled kernel serves them (a 0/5 V pulse train is bias 2.5,
    amplitude 2.5, square 1, duty the fraction of each period at 5 V).

    Parameters
    ----------
    bias : array
        Constant part.
    amplitude : array
        Sine amplitude, or half the step of the square wave.
    frequency : array
        Hz, > 0.
    phase : array
        rad.
    square : array
        0: sine, 1: square wave (in [0, 1]).
    duty : array
        Fraction of each period the square wave is high, in (0, 1).
    harmonics : Harmonics
        Harmonics 2..5 of ``frequency``, added in either shape (a periodic disturbance that is
        neither a sine nor a square: a sawtooth, a rectified sine); zero when absent.
    """

    bias: object = 0.0
    amplitude: object = 0.0
    frequency: object = 1.0
    phase: object = 0.0
    square: object = 0.0
    duty: object = 0.5
    harmonics: Harmonics = Harmonics()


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
    position_force : PositionForce
        Force in N, slowly varying in position (zero coefficients when absent).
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
    position_force: PositionForce = PositionForce()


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


def position_force_params(coefficients=(), center=0.0, half_range=1.0) -> PositionForce:
    """Build a validated :class:`PositionForce`.

    Parameters
    ----------
    coefficients : sequence of float
        ``c_1 ..`` in N, 0 to :data:`POSITION_DEGREE` finite numbers (the missing ones are 0).
    center : float
        m, finite.
    half_range : float
        m, > 0.

    Returns
    -------
    PositionForce
    """
    coefficients = tuple(coefficients)
    if len(coefficients) > POSITION_DEGREE:
        raise ValueError(f"coefficients must hold at most {POSITION_DEGREE} numbers (degrees 1..{POSITION_DEGREE}), "
                         f"got {len(coefficients)}")
    for i, c in enumerate(coefficients):
        check_finite_array(f"coefficients[{i}]", c)
    check_finite_array("center", center)
    fr._each(check_positive, "half_range", half_range, "m")
    return PositionForce(Legendre(*coefficients), center, half_range)


def legendre_basis(s):
    """``P_1(s) .. P_4(s)``, the Legendre polynomials by Bonnet's recursion.

    Parameters
    ----------
    s : array
        Normalised position (any shape).

    Returns
    -------
    list of array
        Four arrays shaped like ``s``.
    """
    out, prev, cur = [], jnp.ones_like(s), s
    for n in range(1, POSITION_DEGREE + 1):
        out.append(cur)
        prev, cur = cur, ((2 * n + 1) * s * cur - n * prev) / (n + 1)
    return out


def position_coordinate(x, p: PositionForce):
    """``clip((x - center) / half_range, -1, 1)``.

    Parameters
    ----------
    x : array
        Position in m.
    p : PositionForce

    Returns
    -------
    array
    """
    x = jnp.asarray(x, fr._float_dtype(x))
    return jnp.clip((x - jnp.asarray(p.center, x.dtype)) / jnp.asarray(p.half_range, x.dtype), -1.0, 1.0)


def position_force(x, p: PositionForce):
    """The position force ``sum_k c_k P_k(s)`` at ``x`` (see :class:`PositionForce`).

    Parameters
    ----------
    x : array
        Position in m.
    p : PositionForce
        Cast to the floating dtype of ``x``.

    Returns
    -------
    array
        N, shaped like ``x``.
    """
    x = jnp.asarray(x, fr._float_dtype(x))
    basis = legendre_basis(position_coordinate(x, p))
    return sum(jnp.asarray(c, x.dtype) * b for c, b in zip(p.coefficients, basis))


def position_force_rms(p: PositionForce) -> float:
    """RMS of the position force over its range, uniform in position: ``sqrt(sum_k c_k^2 / (2k + 1))``.

    The Legendre polynomials are orthogonal on [-1, 1] with mean square ``1 / (2k + 1)``, so this
    is the size of the force whatever the trade-off between its coefficients.

    Parameters
    ----------
    p : PositionForce

    Returns
    -------
    float
        N.
    """
    return math.sqrt(sum(float(c) ** 2 / (2 * k + 1) for k, c in enumerate(p.coefficients, 1)))


def position_force_summary(p: PositionForce) -> dict:
    """A position force's parameters as flat floats: ``p1 .. p4``, ``center``, ``half_range`` and
    ``rms_force`` (:func:`position_force_rms`, the size that recovery is judged by, since the
    coefficients trade off against each other and against the other terms).

    Parameters
    ----------
    p : PositionForce

    Returns
    -------
    dict
    """
    return {**{k: float(c) for k, c in zip(Legendre._fields, p.coefficients)}, "center": float(p.center),
            "half_range": float(p.half_range), "rms_force": position_force_rms(p)}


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


def square_wave(t, frequency, phase, duty):
    """``+1`` while ``frac(frequency t + phase / 2 pi) < duty``, else ``-1``.

    Parameters
    ----------
    t : array
        s.
    frequency, phase, duty : array
        Hz, rad, fraction of the period high.

    Returns
    -------
    array
    """
    cycles = jnp.mod(frequency * t + phase / (2 * math.pi), 1.0)
    one = jnp.ones_like(cycles)
    return jnp.where(cycles < duty, one, -one)


def disturbance(t, p: Disturbance):
    """Input disturbance at times ``t`` in units of u (see :class:`Disturbance`).

    Parameters
    ----------
    t : array
        s.
    p : Disturbance
        Cast to the floating dtype of ``t``.

    Returns
    -------
    array
    """
    t = jnp.asarray(t, fr._float_dtype(t))
    p = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf, t.dtype), p)
    theta = 2 * math.pi * p.frequency * t
    sine = jnp.sin(theta + p.phase)
    out = p.bias + p.amplitude * ((1 - p.square) * sine + p.square * square_wave(t, p.frequency, p.phase, p.duty))
    h = p.harmonics
    for k, s_k, c_k in zip(HARMONIC_ORDERS, h[::2], h[1::2]):
        out = out + s_k * jnp.sin(k * theta) + c_k * jnp.cos(k * theta)
    return out


def harmonic_amplitudes(h: Harmonics) -> dict:
    """Amplitude ``hypot(s_k, c_k)`` of each harmonic.

    Parameters
    ----------
    h : Harmonics

    Returns
    -------
    dict
        ``{k: amplitude}`` for ``k`` in :data:`HARMONIC_ORDERS`, plain floats.
    """
    return {k: math.hypot(float(s_k), float(c_k)) for k, s_k, c_k in zip(HARMONIC_ORDERS, h[::2], h[1::2])}


def has_harmonics(d: Disturbance) -> bool:
    """Whether any harmonic coefficient of ``d`` is nonzero.

    Parameters
    ----------
    d : Disturbance

    Returns
    -------
    bool
    """
    return any(_nonzero(c) for c in d.harmonics)


def _nonzero(value) -> bool:
    """Whether a strength is nonzero (in any draw of a batch of models)."""
    return bool(np.any(np.asarray(value) != 0.0))


#: The forces of a sub-step that a simulation leaves out when their strength is a zero known
#: before tracing (:func:`absent_forces`): XLA keeps ``0 * sin(x)`` otherwise, half of a
#: closed loop's time on a rig without them.
OPTIONAL_FORCES = ("cogging", "position_force", "offset")


def _check_force_names(names) -> None:
    unknown = sorted(set(names) - set(OPTIONAL_FORCES))
    if unknown:
        raise ValueError(f"unknown optional force(s) {unknown}; they are {OPTIONAL_FORCES}")


def _strengths(model: RigModel, name: str) -> tuple:
    if name == "cogging":
        return (model.cogging.amplitude,)
    if name == "position_force":
        return tuple(model.position_force.coefficients)
    return (model.offset,)


def absent_forces(model: RigModel) -> tuple:
    """The :data:`OPTIONAL_FORCES` whose strengths are concrete zeros.

    A jitted simulation takes the model as traced arguments, so it cannot see these zeros; it
    gets the names as a static argument and :func:`without_forces` puts the zeros back.

    Parameters
    ----------
    model : RigModel
        A model, or a batch of drawn models (a force is absent when it is zero in every draw).

    Returns
    -------
    tuple of str
        Names in the order of :data:`OPTIONAL_FORCES`; a traced strength never counts as zero.
    """
    return tuple(name for name in OPTIONAL_FORCES
                 if all(is_concrete(c) for c in _strengths(model, name)) and not has_effect(model, name))


def check_absent(model: RigModel, names: tuple | None) -> tuple:
    """The absent forces a caller gives for ``model``, checked, or :func:`absent_forces` of it.

    Parameters
    ----------
    model : RigModel
        A model or a batch of drawn models, traced or not.
    names : tuple of str or None
        Names of :data:`OPTIONAL_FORCES`; None: those of ``model``.

    Returns
    -------
    tuple of str
        In the order of :data:`OPTIONAL_FORCES` (a static argument).

    Raises
    ------
    ValueError
        When a name is unknown, or names a force whose concrete strength is nonzero.
    """
    if names is None:
        return absent_forces(model)
    _check_force_names(names)
    for name in names:
        if any(is_concrete(c) and _nonzero(c) for c in _strengths(model, name)):
            raise ValueError(f"the rig's {name} is nonzero: it cannot be left out as absent")
    return tuple(n for n in OPTIONAL_FORCES if n in names)


def without_forces(model: RigModel, names: tuple) -> RigModel:
    """``model`` with the strengths of the forces ``names`` set to Python zeros.

    The simulation's sub-step skips a force whose strength is a zero known before tracing,
    with the same result (adding an exact zero).

    Parameters
    ----------
    model : RigModel
        A model, traced or not (under ``vmap``: one draw).
    names : tuple of str
        From :func:`absent_forces` of the concrete model.

    Returns
    -------
    RigModel
    """
    _check_force_names(names)
    out = model
    if "cogging" in names:
        out = out._replace(cogging=out.cogging._replace(amplitude=0.0))
    if "position_force" in names:
        pf = out.position_force
        out = out._replace(position_force=pf._replace(coefficients=type(pf.coefficients)(*(0.0,) * len(pf.coefficients))))
    if "offset" in names:
        out = out._replace(offset=0.0)
    return out


def has_effect(model: RigModel, name: str) -> bool:
    """Whether ``model`` contains effect ``name`` (a nonzero strength).

    Parameters
    ----------
    model : RigModel
        A model, or a batch of drawn models (then: in any of them).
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
        return bool(np.any(np.asarray(model.stribeck.static) > np.asarray(model.coulomb)))
    if name in ("cogging", "encoder_cyclic"):
        return _nonzero(getattr(model, name).amplitude)
    if name == "position_force":
        return any(_nonzero(c) for c in model.position_force.coefficients)
    if name == "input_disturbance":
        d = model.input_disturbance
        return _nonzero(d.bias) or _nonzero(d.amplitude) or has_harmonics(d)
    return _nonzero(getattr(model, name))
