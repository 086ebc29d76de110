"""Named kinds of motion with exact truth, for validating and testing tuned gains.

Written apart from :func:`lae_jax.profiles.random_family` (the training family) so that gains
chosen or judged on these motions are judged on motion of another kind (docs/tuning.md,
"Generalisation").  Every kind is in closed form, so ``x``, ``v`` and ``a`` are exact to rounding
on any grid:

* ``"point_to_point"``: jerk-limited S-curve moves (7th-order smoothstep in position, so
  acceleration and jerk are continuous) of 80-400 ms separated by dwells of 20-300 ms at exactly
  zero speed; either direction, each move's peak speed in ``[0.2, 1] * vmax``.
* ``"constant_speed"``: one run at a constant speed, log-uniform in ``[0.005, 1] * vmax`` (down to
  0.4 count per sampling period at the paper's encoder) with a slow ripple of 2-30 % at 0.2-4 Hz.
* ``"multi_sine"``: five sines, frequencies log-uniform in 0.5-40 Hz, amplitudes falling as
  ``1/f`` (equal acceleration per component), scaled so the peak ``|v|`` on the grid is a speed
  drawn uniformly in ``[0.2, 1] * vmax``.

Sets are read with the hard encoder at a random encoder phase (:func:`motion_set`); the
validation key (:func:`validation_key`) and the fixed :func:`test_suite` never meet the training
keys.
"""
from __future__ import annotations

import math
import operator
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.encoder.edges import substep_times
from lae_jax.estimation_set import EstimationSet, estimation_set_from_motion
from lae_jax.params import EncoderSpec
from lae_jax.profiles import Trajectory
from lae_jax.validation import check_positive

__all__ = ["KINDS", "KindSet", "motion", "motion_batch", "motion_set", "validation_key", "test_suite",
           "VALIDATION_TAG", "TEST_SUITE_TAG"]

KINDS = ("point_to_point", "constant_speed", "multi_sine")
#: Tags folded into the keys: validation keys are ``fold_in(PRNGKey(seed), VALIDATION_TAG)``, the test
#: suite's ``fold_in(PRNGKey(0), TEST_SUITE_TAG)``; training uses ``PRNGKey(seed)`` split, never folded.
VALIDATION_TAG = 0x7A11D
TEST_SUITE_TAG = 0x7E57

# point to point
_MOVE_S = (0.08, 0.4)
_DWELL_S = (0.02, 0.3)
_S7_PEAK = 35.0 / 16.0  # peak of the smoothstep's derivative 140 u^3 (1-u)^3, at u = 1/2
_P2P_SPEED = (0.2, 1.0)
# constant speed
_CS_SPEED = (0.005, 1.0)
_CS_RIPPLE = (0.02, 0.3)
_CS_FREQ_HZ = (0.2, 4.0)
# multi-sine
_MS_N = 5
_MS_FREQ_HZ = (0.5, 40.0)
_MS_SPEED = (0.2, 1.0)


def _n_moves(horizon: float) -> int:
    """Moves that can start within ``horizon`` (static: the shortest move and dwell)."""
    return int(math.ceil(horizon / (_MOVE_S[0] + _DWELL_S[0]))) + 1


def _point_to_point(u, t, vmax, n_moves):
    """S-curve moves and dwells: ``x = sum D_i S((t - s_i)/T_i)``, S the 7th-order smoothstep."""
    t0 = t[0]
    dur = _MOVE_S[0] + (_MOVE_S[1] - _MOVE_S[0]) * u[:n_moves]
    dwell = _DWELL_S[0] + (_DWELL_S[1] - _DWELL_S[0]) * u[n_moves:2 * n_moves]
    dwell = dwell.at[0].multiply(0.5)  # the window may open in a dwell or near a move
    peak = vmax * (_P2P_SPEED[0] + (_P2P_SPEED[1] - _P2P_SPEED[0]) * u[2 * n_moves:3 * n_moves])
    # mostly back and forth (70 %), sometimes on in the same direction
    flip = jnp.where(u[3 * n_moves:4 * n_moves] < 0.7, -1.0, 1.0)
    sign = jnp.where(u[4 * n_moves] < 0.5, -1.0, 1.0) * jnp.cumprod(flip)
    start = t0 + jnp.cumsum(dwell) + jnp.concatenate([jnp.zeros(1, dur.dtype), jnp.cumsum(dur)[:-1]])
    dist = sign * peak * dur / _S7_PEAK
    s = jnp.clip((t[:, None] - start[None, :]) / dur[None, :], 0.0, 1.0)  # [T, M]
    q = s * (1.0 - s)
    pos = s**4 * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s)))
    x = jnp.sum(dist * pos, axis=1)
    v = jnp.sum(dist / dur * 140.0 * q**3, axis=1)
    a = jnp.sum(dist / dur**2 * 420.0 * q**2 * (1.0 - 2.0 * s), axis=1)
    return x, v, a


def _constant_speed(u, t, vmax):
    """``v = V (1 + r sin(2 pi f (t - t0) + phi))`` with its exact integral and derivative."""
    tau = t - t[0]
    r = _CS_RIPPLE[0] + (_CS_RIPPLE[1] - _CS_RIPPLE[0]) * u[0]
    lo, hi = math.log(_CS_SPEED[0]), math.log(_CS_SPEED[1])
    speed = vmax * jnp.exp(lo + (hi - lo) * u[1]) / (1.0 + r)  # peak |v| at most vmax
    V = jnp.where(u[2] < 0.5, -speed, speed)
    w = 2 * math.pi * (_CS_FREQ_HZ[0] + (_CS_FREQ_HZ[1] - _CS_FREQ_HZ[0]) * u[3])
    phi = 2 * math.pi * u[4]
    th = w * tau + phi
    x = V * tau + V * r * (jnp.cos(phi) - jnp.cos(th)) / w
    return x, V * (1.0 + r * jnp.sin(th)), V * r * w * jnp.cos(th)


def _multi_sine(u, t, vmax):
    """Five sines with ``1/f`` amplitudes, scaled to a drawn peak speed on the grid."""
    tau = t - t[0]
    lo, hi = math.log(_MS_FREQ_HZ[0]), math.log(_MS_FREQ_HZ[1])
    w = 2 * math.pi * jnp.exp(lo + (hi - lo) * u[:_MS_N])
    amp = (0.3 + 0.7 * u[_MS_N:2 * _MS_N]) / w
    phi = 2 * math.pi * u[2 * _MS_N:3 * _MS_N]
    th = w[None, :] * tau[:, None] + phi[None, :]
    x = jnp.sum(amp / w * (jnp.cos(phi) - jnp.cos(th)), axis=1)
    v = jnp.sum(amp * jnp.sin(th), axis=1)
    a = jnp.sum(amp * w * jnp.cos(th), axis=1)
    target = vmax * (_MS_SPEED[0] + (_MS_SPEED[1] - _MS_SPEED[0]) * u[3 * _MS_N])
    scale = target / jnp.max(jnp.abs(v))  # x, v, a are linear in the amplitudes: exact
    return scale * x, scale * v, scale * a


def _n_uniforms(kind: str, n_moves: int) -> int:
    return {"point_to_point": 4 * n_moves + 1, "constant_speed": 5, "multi_sine": 3 * _MS_N + 1}[kind]


@partial(jax.jit, static_argnums=(1, 4))
def _one(key, kind, t, vmax, n_moves):
    u = jax.random.uniform(key, (_n_uniforms(kind, n_moves),), t.dtype)
    if kind == "point_to_point":
        x, v, a = _point_to_point(u, t, vmax, n_moves)
    elif kind == "constant_speed":
        x, v, a = _constant_speed(u, t, vmax)
    else:
        x, v, a = _multi_sine(u, t, vmax)
    return Trajectory(t, x, v, a)


def _check_kind(kind) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return kind


def _check_grid(t):
    arr = np.asarray(t, float)
    if arr.ndim != 1 or arr.size < 2 or not np.isfinite(arr).all() or not (np.diff(arr) > 0).all():
        raise ValueError(f"t must be a finite, strictly increasing 1-D grid of at least 2 points, got shape {arr.shape}")
    t = jnp.asarray(t)
    return t if jnp.issubdtype(t.dtype, jnp.floating) else t.astype(jnp.result_type(float)), float(arr[-1] - arr[0])


def motion(key, kind: str, t, vmax: float = 0.1) -> Trajectory:
    """Draw one motion of a named kind with its exact truth.

    Parameters
    ----------
    key : jax.Array
        PRNG key.
    kind : {"point_to_point", "constant_speed", "multi_sine"}
        Kind of motion (see the module docstring).
    t : array_like [T]
        Strictly increasing time grid in s (normally the sub-step grid).
    vmax : float
        Largest peak speed in m/s, > 0 (0.1 m/s, the training family's, by default).

    Returns
    -------
    Trajectory
        ``x`` (starting at 0), ``v``, ``a`` of shape [T].

    Raises
    ------
    ValueError
        For an unknown kind, a bad grid or ``vmax`` not > 0.
    """
    _check_kind(kind)
    check_positive("vmax", vmax, "m/s")
    t, horizon = _check_grid(t)
    return _one(key, kind, t, jnp.asarray(vmax, t.dtype), _n_moves(horizon))


def motion_batch(key, kind: str, n: int, t, vmax: float = 0.1) -> Trajectory:
    """Draw ``n`` motions of one kind, stored time-major.

    Parameters
    ----------
    key : jax.Array
        PRNG key, split into one key per motion.
    kind : str
        One of :data:`KINDS`.
    n : int
        Number of motions, >= 1.
    t : array_like [T]
        Time grid.
    vmax : float
        Largest peak speed in m/s.

    Returns
    -------
    Trajectory
        ``t`` [T]; ``x``, ``v``, ``a`` [T, n]; column ``i`` is
        ``motion(jax.random.split(key, n)[i], kind, t, vmax)``.

    Raises
    ------
    ValueError
        As :func:`motion`, or ``n`` not an integer >= 1.
    """
    _check_kind(kind)
    check_positive("vmax", vmax, "m/s")
    n = _count("n", n)
    t, horizon = _check_grid(t)
    keys = jax.random.split(key, n)
    one = jax.vmap(_one, in_axes=(0, None, None, None, None), out_axes=Trajectory(None, 1, 1, 1))
    return one(keys, kind, t, jnp.asarray(vmax, t.dtype), _n_moves(horizon))


def _count(name, n) -> int:
    try:
        if isinstance(n, bool):
            raise TypeError
        n = operator.index(n)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= 1, got {n!r}") from None
    if n < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {n}")
    return n


class KindSet(NamedTuple):
    """An estimation set of named kinds of motion.

    Attributes
    ----------
    data : EstimationSet
        Readings and truth, ``[K, B]``, the kinds side by side in the order of ``kinds``.
    kind : numpy.ndarray [B]
        Index into ``kinds`` of each profile.
    kinds : tuple of str
        The kinds drawn.
    """

    data: EstimationSet
    kind: np.ndarray
    kinds: tuple


def motion_set(key, n_per_kind: int, n_periods: int, spec: EncoderSpec, vmax: float = 0.1, kinds=KINDS,
               stale_bound: bool = True) -> KindSet:
    """Draw motions of every kind and read them with the hard encoder at random encoder phases.

    Parameters
    ----------
    key : jax.Array
        PRNG key; kind ``i`` draws from ``fold_in(key, i)`` (motions, then phases).
    n_per_kind : int
        Motions of each kind, >= 1.
    n_periods : int
        Sampling periods per motion, >= 200.
    spec : EncoderSpec
        Encoder and sampling.
    vmax : float
        Largest peak speed in m/s.
    kinds : sequence of str
        Kinds to draw (default: all of :data:`KINDS`).
    stale_bound : bool
        M/T stale bound.

    Returns
    -------
    KindSet

    Raises
    ------
    ValueError
        For a bad count, an unknown or repeated kind or ``vmax`` not > 0.
    """
    n_per_kind = _count("n_per_kind", n_per_kind)
    if _count("n_periods", n_periods) < 200:
        raise ValueError(f"n_periods must be an integer >= 200, got {n_periods!r}")
    kinds = tuple(kinds)
    if not kinds or len(set(kinds)) != len(kinds):
        raise ValueError(f"kinds must be distinct names from {KINDS}, got {kinds!r}")
    for k in kinds:
        _check_kind(k)
    t = substep_times(int(n_periods), spec)
    parts, phases = [], []
    for i, kind in enumerate(kinds):
        k_motion, k_phase = jax.random.split(jax.random.fold_in(key, KINDS.index(kind)))
        parts.append(motion_batch(k_motion, kind, n_per_kind, t, vmax))
        phases.append(jax.random.uniform(k_phase, (n_per_kind,), t.dtype, maxval=spec.resolution))
    traj = Trajectory(t, *(jnp.concatenate([getattr(p, f) for p in parts], axis=1) for f in ("x", "v", "a")))
    data = estimation_set_from_motion(traj, jnp.concatenate(phases), spec, stale_bound)
    return KindSet(data, np.repeat(np.arange(len(kinds)), n_per_kind), kinds)


def validation_key(seed: int):
    """The validation key of a run: ``fold_in(PRNGKey(seed), VALIDATION_TAG)``.

    Parameters
    ----------
    seed : int
        The run's seed (training draws from ``PRNGKey(seed)`` split, never folded).

    Returns
    -------
    jax.Array
    """
    return jax.random.fold_in(jax.random.PRNGKey(seed), VALIDATION_TAG)


def test_suite(spec: EncoderSpec, n_per_kind: int = 16, n_periods: int = 2500, vmax: float = 0.1) -> KindSet:
    """The fixed test suite: every kind from one fixed key, used for nothing but the report.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    n_per_kind : int
        Motions of each kind (16 by default: 48 motions of 1 s).
    n_periods : int
        Sampling periods per motion.
    vmax : float
        Largest peak speed in m/s.

    Returns
    -------
    KindSet
        Drawn from ``fold_in(PRNGKey(0), TEST_SUITE_TAG)`` whatever the run's seed.
    """
    return motion_set(jax.random.fold_in(jax.random.PRNGKey(0), TEST_SUITE_TAG), n_per_kind, n_periods, spec, vmax)


test_suite.__test__ = False  # not a pytest test when imported into a test module
