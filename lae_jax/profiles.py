"""Velocity profiles with exact truth: position, velocity and acceleration on a time grid.

Every profile returns the true ``x``, ``v`` and ``a`` on the grid it is given, so estimator errors
are measured against the truth rather than against another estimate.  The grid is typically the
fine sub-step grid (40 us, e.g. 25,001 points for 1 s); time is the leading axis.

* :func:`sine` is the paper's eq. (3) in closed form (Lee & Song 2001).
* :func:`eq12` is the paper's eq. (12) test profile.
* :func:`random_profile` / :func:`random_family` draw the default training family.
* :func:`from_velocity` turns any smooth velocity function into a :class:`Trajectory`:
  the acceleration is its exact derivative (``jax.jvp``) and the position its integral by
  5-node Gauss-Legendre quadrature on every grid interval.

All functions work under ``jax.jit`` and ``jax.vmap`` and follow the dtype of ``t`` (float64 when
``jax_enable_x64`` is on and ``t`` is float64, float32 for a float32 grid).
"""
from __future__ import annotations

import math
import operator
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.buckets import call_bucketed
from lae_jax.validation import check_finite_array, check_positive, is_concrete

__all__ = ["Trajectory", "sine", "eq12", "random_profile", "random_family", "from_velocity"]

Array = Any

# 5-node Gauss-Legendre rule on [-1, 1]: exact for polynomials of degree 9, so a 40 us interval
# of a profile with content up to ~100 Hz integrates to rounding error.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(5)


class Trajectory(NamedTuple):
    """True motion sampled on a time grid (time is the leading axis).

    Attributes
    ----------
    t : array [T]
        Time stamps in s.
    x : array [T] or [T, B]
        Position in m.
    v : array [T] or [T, B]
        Velocity in m/s.
    a : array [T] or [T, B]
        Acceleration in m/s^2.
    """

    t: Array
    x: Array
    v: Array
    a: Array


def _time_grid(t) -> Array:
    """Validate a concrete time grid and return it as a floating JAX array."""
    if is_concrete(t):
        arr = np.asarray(t)
        if arr.ndim != 1 or arr.size < 2:
            raise ValueError(
                f"t must be a 1-D array of at least 2 time stamps, got shape {arr.shape}"
            )
        check_finite_array("t", arr)
        steps = np.diff(arr.astype(float))
        if not (steps > 0).all():
            i = int(np.argmax(steps <= 0))
            raise ValueError(
                f"t must be strictly increasing; t[{i + 1}] = {arr[i + 1]!r} "
                f"follows t[{i}] = {arr[i]!r}"
            )
    t = jnp.asarray(t)
    if not jnp.issubdtype(t.dtype, jnp.floating):
        t = t.astype(jnp.result_type(float))
    return t


def sine(t, amplitude=0.04, freq_hz=1.0, x0=0.0) -> Trajectory:
    """Sinusoidal velocity profile, the paper's eq. (3), in closed form.

    ``v = V cos(w t)``, ``x = x0 + V/w sin(w t)``, ``a = -V w sin(w t)`` with ``w = 2 pi f``.

    Parameters
    ----------
    t : array_like [T]
        Strictly increasing time grid in s (normally starting at 0).
    amplitude : float, optional
        Velocity amplitude V in m/s, > 0.  The paper uses 0.04 m/s.
    freq_hz : float, optional
        Frequency f in Hz, > 0.
    x0 : float, optional
        Position at t = 0 in m.

    Returns
    -------
    Trajectory
        Exact position, velocity and acceleration on ``t`` (dtype of ``t``).

    Raises
    ------
    ValueError
        If ``t`` is not a finite, strictly increasing 1-D grid, or ``amplitude`` or ``freq_hz``
        is not > 0.
    """
    check_positive("amplitude", amplitude, "m/s")
    check_positive("freq_hz", freq_hz, "Hz")
    t = _time_grid(t)
    # Cast parameters to the grid's dtype so a float32 grid gives float32 truth.
    amplitude, freq_hz, x0 = (jnp.asarray(p, t.dtype) for p in (amplitude, freq_hz, x0))
    w = 2 * math.pi * freq_hz
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    return Trajectory(t, x0 + amplitude / w * s, amplitude * c, -amplitude * w * s)


def _eq12_velocity(s):
    """Velocity of the paper's eq. (12) at time ``s`` (s), in m/s."""
    return 0.08 * jnp.sin(2 * math.pi * s) + 0.16 * jnp.exp(-100.0 * (s - 0.5) ** 2) * jnp.sin(
        20 * math.pi * s + 1.0
    )


def eq12(t, x0=0.0) -> Trajectory:
    """The paper's eq. (12) test profile: a slow sine with a 10 Hz Gaussian-windowed burst.

    ``v = 0.08 sin(2 pi t) + 0.16 exp(-100 (t - 0.5)^2) sin(20 pi t + 1)`` m/s.

    Parameters
    ----------
    t : array_like [T]
        Strictly increasing time grid in s (normally starting at 0; 1 s in the paper).
    x0 : float, optional
        Position at ``t[0]`` in m.

    Returns
    -------
    Trajectory
        Velocity and acceleration exact, position by quadrature (see :func:`from_velocity`).

    Raises
    ------
    ValueError
        If ``t`` is not a finite, strictly increasing 1-D grid.
    """
    return _eq12_jit(_time_grid(t), x0)


def from_velocity(velocity_fn: Callable, t, x0=0.0) -> Trajectory:
    """Build the exact trajectory of a smooth velocity function.

    The acceleration is the exact derivative of ``velocity_fn`` (forward mode, ``jax.jvp``); the
    position is ``x0`` plus the integral of the velocity, by 5-node Gauss-Legendre quadrature on
    every grid interval and a cumulative sum (about 1e-12 m over 1 s on a 40 us grid in float64).

    Parameters
    ----------
    velocity_fn : callable
        ``velocity_fn(s) -> v`` for a scalar time ``s`` in s, written in ``jax.numpy``; it may
        return a scalar or an array (then ``x``, ``v``, ``a`` get the extra trailing axes).  It
        must be differentiable (C^1 at least; C^2 if ``a`` is to be differentiated again).
    t : array_like [T]
        Strictly increasing time grid in s, not necessarily uniform.
    x0 : float or array, optional
        Position at ``t[0]`` in m.

    Returns
    -------
    Trajectory
        ``x``, ``v``, ``a`` of shape ``[T, ...]``.

    Raises
    ------
    ValueError
        If ``t`` is not a finite, strictly increasing 1-D grid.
    """
    t = _time_grid(t)
    vel = jax.vmap(velocity_fn)
    # One forward-mode pass gives v and dv/dt at every grid point (tangent dt/dt = 1).
    v, a = jax.jvp(vel, (t,), (jnp.ones_like(t),))

    half = 0.5 * (t[1:] - t[:-1])
    mid = 0.5 * (t[1:] + t[:-1])
    nodes = mid[:, None] + half[:, None] * jnp.asarray(_GL_NODES, t.dtype)  # [T-1, 5]
    v_nodes = jax.vmap(vel)(nodes)  # [T-1, 5, ...]
    weights = jnp.asarray(_GL_WEIGHTS, v_nodes.dtype)
    incr = jnp.tensordot(weights, v_nodes, axes=(0, 1))  # [T-1, ...]
    incr = incr * half.reshape(half.shape + (1,) * (incr.ndim - 1)).astype(incr.dtype)
    x = jnp.concatenate([jnp.zeros_like(incr[:1]), jnp.cumsum(incr, axis=0)], axis=0)
    return Trajectory(t, jnp.asarray(x0, x.dtype) + x, v, a)


# --- default random family --------------------------------------------------------------------

_N_SINES = 4
_F_MIN_HZ, _F_MAX_HZ = 0.1, 20.0
_F_CORNER_HZ = 2.0  # sine amplitudes fall as 1/(1 + f/f_c) so accelerations stay moderate
_RAMP_S = 0.03  # duration of the smooth ramps into and out of a dwell


def _smoothstep5(u):
    """C^2 quintic smoothstep, 0 for u <= 0 and 1 for u >= 1."""
    u = jnp.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def _move_bump(u):
    """Velocity of a 7th-order S-curve move (derivative of the 7th-order smoothstep), peak 1.

    ``64 u^3 (1-u)^3`` on [0, 1], zero outside: C^2, so acceleration and jerk are continuous.
    """
    u = jnp.clip(u, 0.0, 1.0)
    return 64.0 * (u * (1.0 - u)) ** 3


_N_PARAMS = 5 + 3 * _N_SINES + 5 + 4 + 3 + 1  # uniforms drawn per profile


def _family_velocity(key, t0, horizon, dtype) -> tuple[Callable, Array]:
    """Draw one member of the default family.

    Returns its un-normalised velocity function and a uniform number in [0, 1) for the peak
    speed.  All parameters come from one uniform draw (one random-bits kernel to compile instead
    of one per parameter group), made in float32 whatever ``dtype`` is, so that a key gives the
    same profile on a float32 and a float64 grid.
    """
    u = iter(jax.random.uniform(key, (_N_PARAMS,), jnp.float32).astype(dtype))

    def take(n=None):
        return next(u) if n is None else jnp.stack([next(u) for _ in range(n)])

    # Which components this draw has: full-strength sines, a burst, a move, a dwell, and a
    # zero-crossing offset (on in most draws, so most profiles reverse).
    on_sines, on_burst, on_move, on_dwell, on_rev = (
        (take() < p).astype(dtype) for p in (0.6, 0.5, 0.5, 0.5, 0.8)
    )
    w_sines = 0.2 + 0.8 * on_sines  # a weak sine background keeps every draw non-degenerate

    # Sum of sines: log-uniform frequencies, random phases, amplitudes decreasing with frequency.
    f = _F_MIN_HZ * (_F_MAX_HZ / _F_MIN_HZ) ** take(_N_SINES)
    amp = (0.2 + 0.8 * take(_N_SINES)) / (1.0 + f / _F_CORNER_HZ)
    amp = amp / jnp.sum(amp)
    phase = 2 * math.pi * take(_N_SINES)

    # Gaussian-windowed burst: centre anywhere, width 20-150 ms, carrier 5-20 Hz.
    b_centre, b_width = t0 + horizon * take(), 0.02 + 0.13 * take()
    b_freq, b_phase, b_amp = 5.0 + 15.0 * take(), 2 * math.pi * take(), 0.5 + take()

    # S-curve point-to-point move: 100-400 ms, either direction, inside the horizon if it fits.
    m_dur = 0.1 + 0.3 * take()
    m_start = t0 + jnp.maximum(horizon - m_dur, 0.0) * take()
    m_amp = (0.5 + take()) * jnp.where(take() < 0.5, 1.0, -1.0).astype(dtype)

    # Dwell: exactly zero velocity on [d_start, d_start + d_len], d_len in 50-200 ms but at most
    # half the horizon, so a short grid is never all dwell.
    d_len = jnp.minimum(0.05 + 0.15 * take(), 0.5 * horizon)
    d_start = t0 + jnp.maximum(horizon - d_len, 0.0) * take()
    t_cross = t0 + horizon * take()

    def shape(s):
        sines = jnp.sum(amp * jnp.sin(2 * math.pi * f * s + phase))
        burst = jnp.exp(-0.5 * ((s - b_centre) / b_width) ** 2) * jnp.sin(
            2 * math.pi * b_freq * (s - b_centre) + b_phase
        )
        move = _move_bump((s - m_start) / m_dur)
        return w_sines * sines + on_burst * b_amp * burst + on_move * m_amp * move

    # Subtracting the shape's value at a random instant puts a zero crossing there (a reversal,
    # unless that instant is an extremum, which has probability zero).
    offset = on_rev * shape(t_cross)

    def gate(s):
        # 1 away from the dwell, exactly 0 inside it, C^2 quintic ramps of _RAMP_S on each side.
        inside = _smoothstep5((s - d_start + _RAMP_S) / _RAMP_S) * _smoothstep5(
            (d_start + d_len + _RAMP_S - s) / _RAMP_S
        )
        return 1.0 - on_dwell * inside

    def velocity(s):
        return gate(s) * (shape(s) - offset)

    u_peak = take()
    assert next(u, None) is None  # every drawn number used exactly once
    return velocity, u_peak


def random_profile(key, t, vmax=0.1) -> Trajectory:
    """Draw one profile of the default training family.

    The velocity is a fixed-structure smooth (C^2) function whose parameters come from ``key``:
    a sum of 4 sines with log-uniform frequencies in 0.1-20 Hz and amplitudes falling with
    frequency (full strength in 60 % of draws, a weak background otherwise); a Gaussian-windowed
    burst (width 20-150 ms, carrier 5-20 Hz; half the draws); a 7th-order S-curve point-to-point
    move of 100-400 ms (half the draws); a constant offset that puts a zero crossing at a random
    instant (80 % of draws, so most profiles reverse); and a dwell gate that holds the velocity at
    exactly zero for 50-200 ms (half the draws).  It is scaled so that the peak ``|v|`` on the
    grid is a speed drawn uniformly in ``[min(0.02, 0.2*vmax), vmax]``.  Position starts at 0.

    Parameters
    ----------
    key : jax.Array
        PRNG key.
    t : array_like [T]
        Strictly increasing time grid in s; the profile spans ``[t[0], t[-1]]`` (1 s for the
        default family).
    vmax : float, optional
        Largest peak speed in m/s, > 0.

    Returns
    -------
    Trajectory
        ``x``, ``v``, ``a`` of shape ``[T]``.

    Raises
    ------
    ValueError
        If ``t`` is not a finite, strictly increasing 1-D grid or ``vmax`` is not > 0.
    """
    check_positive("vmax", vmax, "m/s")
    return _random_profile_jit(key, _time_grid(t), vmax)


def _random_profile(key, t, vmax) -> Trajectory:
    """Unchecked body of :func:`random_profile` (jitted below)."""
    velocity, u_peak = _family_velocity(key, t[0], t[-1] - t[0], t.dtype)
    raw = from_velocity(velocity, t)
    vmax = jnp.asarray(vmax, t.dtype)
    vlow = jnp.minimum(0.02, 0.2 * vmax)
    peak = vlow + (vmax - vlow) * u_peak
    # Truth is linear in the scale, so scale x, v, a together (x(t[0]) = 0 stays 0).
    # The where guards the 0/0 of an all-zero draw (the weak sine background makes it all but
    # impossible) without a NaN in value or gradient.
    vpeak = jnp.max(jnp.abs(raw.v))
    scale = jnp.where(vpeak > 0, peak / jnp.where(vpeak > 0, vpeak, 1.0), 0.0)
    return Trajectory(t, scale * raw.x, scale * raw.v, scale * raw.a)


def random_family(key, n_profiles: int, t, vmax=0.1) -> Trajectory:
    """Draw ``n_profiles`` profiles of the default family, stored time-major.

    Parameters
    ----------
    key : jax.Array
        PRNG key; it is split into one key per profile up front.
    n_profiles : int
        Number of profiles B, >= 1 (static under ``jit``).
    t : array_like [T]
        Strictly increasing time grid in s, shared by all profiles.
    vmax : float, optional
        Largest peak speed in m/s, > 0.

    Returns
    -------
    Trajectory
        ``t`` of shape ``[T]``; ``x``, ``v``, ``a`` of shape ``[T, B]``.  Column ``i`` equals
        ``random_profile(jax.random.split(key, n_profiles)[i], t, vmax)``.

    Raises
    ------
    ValueError
        If ``n_profiles`` is not an integer >= 1, ``vmax`` is not > 0 or ``t`` is invalid.
    """
    try:
        if isinstance(n_profiles, bool):
            raise TypeError
        n = operator.index(n_profiles)
    except TypeError:
        raise ValueError(f"n_profiles must be an integer >= 1, got {n_profiles!r}") from None
    if n < 1:
        raise ValueError(f"n_profiles must be an integer >= 1, got {n}")
    check_positive("vmax", vmax, "m/s")
    # one profile per key: the profiles are compiled for the batch rounded up (lae_jax.buckets)
    t = _time_grid(t)
    traj = call_bucketed(_profiles_jit, (jax.random.split(key, n), t, vmax), (0, None, None), out_axis=1)
    return traj._replace(t=t)


def _profiles(keys, t, vmax):
    """Unchecked body of :func:`random_family` after the split: ``x``, ``v``, ``a`` [T, B]."""
    traj = jax.vmap(_random_profile, in_axes=(0, None, None), out_axes=Trajectory(t=None, x=1, v=1, a=1))(keys, t, vmax)
    return Trajectory(None, traj.x, traj.v, traj.a)


# The profiles are built from many small operations: compiling each as a whole is much faster
# than running them op by op, and nests freely inside a caller's jit or vmap.  Inputs are checked
# by the public functions before these are called.
_eq12_jit = jax.jit(lambda t, x0: from_velocity(_eq12_velocity, t, x0))
_random_profile_jit = jax.jit(_random_profile)
_profiles_jit = jax.jit(_profiles)
