"""The open-loop chain as a compiled per-trajectory loop (numba): the yardstick of ``lae-tune bench``.

What a user would write instead of the JAX kernels: one loop over trajectories (``prange``, on all
cores) around one loop over sampling periods, each trajectory's arrays contiguous, with the same
arithmetic as :mod:`lae_jax.encoder.edges`, :mod:`lae_jax.encoder.mt` and
:mod:`lae_jax.estimators.paper` (Hermite sub-steps split into monotone pieces, the first edge of each
period, its latched tick, synchronous M/T, ND, the LAE and the hard combined rule), and the early
exit a loop allows: the sub-steps of a period after its first edge are not looked at.  The bench
checks it against the JAX pipeline on the same inputs before it times either.

numba is an optional dependency (the ``bench`` extra); :func:`available` says whether it is there.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from lae_jax.params import EncoderSpec

try:  # optional: `pip install -e ".[bench]"`
    import numba
except ImportError:  # pragma: no cover - exercised where numba is missing
    numba = None


class CompiledOpenLoop(NamedTuple):
    """Outputs of :func:`open_loop`, trajectory-major ``[B, K]``.

    Attributes
    ----------
    counts, has_edge, edge_tick, edge_count : arrays
        Encoder readings (as :class:`lae_jax.encoder.readings.EncoderReadings`).
    v, dv : arrays
        M/T velocity visible at each instant and its change at the latest publication (m/s).
    a_nd, a_lae, a_combined : arrays
        ND, LAE and combined accelerations (m/s^2).
    """

    counts: np.ndarray
    has_edge: np.ndarray
    edge_tick: np.ndarray
    edge_count: np.ndarray
    v: np.ndarray
    dv: np.ndarray
    a_nd: np.ndarray
    a_lae: np.ndarray
    a_combined: np.ndarray


def available() -> bool:
    """Whether numba is installed (the ``bench`` extra)."""
    return numba is not None


def _horner(c0, c1, c2, c3, u):
    return ((c3 * u + c2) * u + c1) * u + c0


def _first_edge(p0, p1, m0, m1, ticks_sub):
    """First edge of one sub-step: ``(found, tick_in_sub, count_after)`` as in ``edges.period_readings``."""
    n0 = math.floor(p0)
    d = p1 - p0
    c0, c1, c2, c3 = p0 - n0, m0, 3.0 * d - 2.0 * m0 - m1, m0 + m1 - 2.0 * d
    # roots of the derivative inside (0, 1): the stable quadratic formula of edges._breakpoints
    a, b, cc = 3.0 * c3, 2.0 * c2, c1
    disc = b * b - 4.0 * a * cc
    root = math.sqrt(max(disc, 0.0))
    qq = -0.5 * (b + (root if b >= 0 else -root))
    r1 = math.inf if (a == 0 or qq == 0) else qq / a
    r2 = math.inf if qq == 0 else cc / qq
    r1 = r1 if (disc >= 0 and 0 < r1 < 1) else 1.0
    r2 = r2 if (disc >= 0 and 0 < r2 < 1) else 1.0
    b1, b2 = min(r1, r2), max(r1, r2)
    f0 = math.floor(c0)
    f1 = math.floor(_horner(c0, c1, c2, c3, b1))
    f2 = math.floor(_horner(c0, c1, c2, c3, b2))
    f3 = math.floor(_horner(c0, c1, c2, c3, 1.0))
    if f0 != f1:
        lo, hi, f_lo, f_hi = 0.0, b1, f0, f1
    elif f1 != f2:
        lo, hi, f_lo, f_hi = b1, b2, f1, f2
    elif f2 != f3:
        lo, hi, f_lo, f_hi = b2, 1.0, f2, f3
    else:
        return False, 0.0, 0.0
    rising = f_hi > f_lo
    level = f_lo + 1.0 if rising else f_lo
    # bisection over whole ticks, as edges._first_tick (a loop may stop when the bracket closes)
    lo_j, hi_j = math.floor(lo * ticks_sub), math.ceil(hi * ticks_sub)
    while hi_j - lo_j > 1.0:
        mid = math.floor(0.5 * (lo_j + hi_j))
        q = _horner(c0, c1, c2, c3, min(max(mid / ticks_sub, lo), hi))
        if (q >= level) if rising else (q < level):
            hi_j = mid
        else:
            lo_j = mid
    count_local = level if rising else level - 1.0
    return True, hi_j - 1.0, n0 + count_local


def _period_edge(p, m, S, ticks_sub, count):
    """First edge of a period from its ``S + 1`` points: ``(has_edge, edge_tick, edge_count)``."""
    for s in range(S):
        found, tick_in_sub, after = _first_edge(p[s], p[s + 1], m[s], m[s + 1], ticks_sub)
        if found:
            return True, float(s * ticks_sub) + tick_in_sub + 1.0, after
    return False, 0.0, count


def _mt_step(has, tick, edge_count, age, n_open, dv, length, v_seen, N, R, dt):
    """The M/T counter after the period's first edge (as ``mt.mt_update``): ``(age, n_open, v, dv, length)``."""
    v = v_seen
    if has:
        if age >= 0:
            length = age + tick
            v = (edge_count - n_open) * R / (length * dt)
            dv = v - v_seen
        age, n_open = N - tick, edge_count
    elif age >= 0:
        age = age + N
    return age, n_open, v, dv, length


def _lae_step(increment, lead, vel, KD1, KD2, Ts, half_Ts2):
    """One LAE step in counts (as ``paper.lae_step``): ``(acceleration, lead, velocity)``."""
    err = increment - lead
    acc = KD1 * err - KD2 * vel
    return acc, -err + Ts * vel + half_Ts2 * acc, vel + Ts * acc


def _run(p, m, S, ticks_sub, N, R, dt, Ts, half_Ts2, KD1, KD2, vmin, C, out):
    """All trajectories: ``p``, ``m`` ``[B, K*S + 1]`` in counts and counts per sub-step."""
    B = p.shape[0]
    K = (p.shape[1] - 1) // S
    for b in _prange(B):
        age, n_open, v, dv, length = -1.0, 0.0, 0.0, 0.0, 0.0
        lead, vel, last = 0.0, 0.0, math.floor(p[b, 0])
        for k in range(K):
            count = math.floor(p[b, k * S])
            has, tick, edge_count = _period_edge(p[b, k * S:k * S + S + 1], m[b, k * S:k * S + S + 1], S, ticks_sub,
                                                 count)
            v_seen, dv_seen = v, dv  # what the estimators read at t_k
            age, n_open, v, dv, length = _mt_step(has, tick, edge_count, age, n_open, dv, length, v_seen, N, R, dt)
            acc, lead, vel = _lae_step(count - last, lead, vel, KD1, KD2, Ts, half_Ts2)
            last = count
            a_lae = acc * R
            a_nd = dv_seen / Ts
            use_lae = abs(v_seen) < vmin or abs(dv_seen) < C * abs(v_seen)
            out[0, b, k] = count
            out[1, b, k] = 1.0 if has else 0.0
            out[2, b, k] = tick
            out[3, b, k] = edge_count
            out[4, b, k] = v_seen
            out[5, b, k] = dv_seen
            out[6, b, k] = a_nd
            out[7, b, k] = a_lae
            out[8, b, k] = a_lae if use_lae else a_nd


def _run_loop(v_ref, a_ref, S, ticks_sub, N, R, dt, Ts, half_Ts2, h, KD1, KD2, Kp, Ki, Ka, u_max,
              mass, Ku, Kb, coulomb, viscous, static, vs, blend, out):
    """The bench's closed loop for all references ``[B, K]``, as :func:`lae_jax.control.loop.closed_loop`
    with the default configuration: the LAE feeds Ka, PI on the stale-bounded M/T velocity, the
    amplifier lag, explicit back-EMF and the Moreau friction step on every sub-step."""
    B, K = v_ref.shape
    hump = max(static - coulomb, 0.0)
    scale = h / R
    for b in _prange(B):
        x, v, u_amp, integral = 0.0, 0.0, 0.0, 0.0
        age, n_open, v_mt, dv, length = -1.0, 0.0, 0.0, 0.0, 0.0
        lead, vel, last = 0.0, 0.0, math.floor(x / R)
        pc = np.empty(S + 1)  # the period's path in counts and counts per sub-step
        mc = np.empty(S + 1)
        for k in range(K):
            count = math.floor(x / R)
            # M/T output at t_k with the stale bound
            open_ticks = age if age >= 0 else 0.0
            v_seen = v_mt
            if age >= 0 and length > 0 and open_ticks > length and open_ticks >= N:
                cap = R / (max(open_ticks, 1.0) * dt)
                v_seen = math.copysign(min(abs(v_mt), cap), v_mt) if v_mt != 0 else 0.0
            acc, lead, vel = _lae_step(count - last, lead, vel, KD1, KD2, Ts, half_Ts2)
            last = count
            a_e = acc * R
            # PI + Ka with clamping anti-windup
            e = v_ref[b, k] - v_seen
            u_raw = Kp * e + Ki * integral + Ka * (a_ref[b, k] - a_e)
            u = min(max(u_raw, -u_max), u_max)
            out[0, b, k] = x
            out[1, b, k] = v
            out[2, b, k] = count
            out[5, b, k] = u
            if not abs(u_raw) > u_max:
                integral = integral + Ts * e
            # plant over the period
            pc[0], mc[0] = x / R, v * scale
            for j in range(S):
                u_amp = u_amp + blend * (u - u_amp)
                force = Ku * u_amp - Kb * v
                p_free = mass * v + h * force
                direction = (p_free > 0) - (p_free < 0)
                continuing = direction * ((v > 0) - (v < 0)) > 0
                fmag = coulomb + hump * math.exp(-((v / vs) ** 2)) if continuing else max(static, coulomb)
                v_new = direction * max(abs(p_free) - h * fmag, 0.0) / (mass + h * viscous)
                x = x + 0.5 * h * (v + v_new)
                v = v_new
                pc[j + 1], mc[j + 1] = x / R, v * scale
            # the encoder on the period's path, then the M/T update
            has, tick, edge_count = _period_edge(pc, mc, S, ticks_sub, count)
            out[3, b, k] = 1.0 if has else 0.0
            out[4, b, k] = tick
            age, n_open, v_mt, dv, length = _mt_step(has, tick, edge_count, age, n_open, dv, length, v_seen, N, R,
                                                     dt)


_prange = range  # replaced by numba.prange in the compiled version


@lru_cache(maxsize=None)
def _compiled():
    if numba is None:
        raise ValueError('the compiled loop needs numba: pip install -e ".[bench]"')
    jit = numba.njit(cache=False, fastmath=False)
    horner = jit(_horner)
    namespace = {"math": math, "_horner": horner}
    namespace["_first_edge"] = jit(_rebind(_first_edge, namespace))
    namespace.update(_period_edge=jit(_rebind(_period_edge, namespace)), _mt_step=jit(_mt_step), _lae_step=jit(_lae_step),
                     _prange=numba.prange, np=np)
    compile_ = numba.njit(parallel=True, fastmath=False)
    return compile_(_rebind(_run, namespace)), compile_(_rebind(_run_loop, namespace))


def _rebind(fn, namespace):
    """``fn`` with its globals replaced, so numba sees the compiled helpers and ``prange``."""
    import types

    return types.FunctionType(fn.__code__, {**fn.__globals__, **namespace}, fn.__name__, fn.__defaults__)


def open_loop(x, v, spec: EncoderSpec, KD1: float, KD2: float, vmin: float, C: float,
              threads: int | None = None) -> CompiledOpenLoop:
    """The open-loop chain of :func:`lae_jax.pipeline.open_loop_batch` (hard quantiser, hard rule,
    no stale bound, no hysteresis, zero phase) as a compiled loop.

    Parameters
    ----------
    x, v : array [B, K*substeps + 1]
        Positions (m) and velocities (m/s) on the sub-step grid, one trajectory per row.
    spec : EncoderSpec
        Encoder and sampling configuration.
    KD1, KD2 : float
        LAE gains.
    vmin, C : float
        Thresholds of the combined rule.
    threads : int, optional
        Threads of the ``prange`` loop (default: numba's, all cores).

    Returns
    -------
    CompiledOpenLoop
        ``[B, K]`` arrays.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    if x.ndim != 2 or x.shape != v.shape or (x.shape[1] - 1) % spec.substeps or x.shape[1] <= spec.substeps:
        raise ValueError(f"x and v must be [B, K*substeps + 1] arrays of one shape, got {x.shape} and {v.shape}")
    run = _compiled()[0]
    p = x / spec.resolution  # as the kernel: (x + offset)/R with offset 0
    m = v * (spec.substep_period / spec.resolution)
    K = (x.shape[1] - 1) // spec.substeps
    out = np.empty((9, x.shape[0], K))
    with _threads(threads):
        run(p, m, spec.substeps, float(spec.ticks_per_substep), float(spec.ticks_per_period), spec.resolution,
            spec.clock_period, spec.Ts, spec.Ts * spec.Ts / 2, float(KD1), float(KD2), float(vmin), float(C), out)
    return CompiledOpenLoop(out[0], out[1].astype(bool), *out[2:])


class CompiledClosedLoop(NamedTuple):
    """Outputs of :func:`closed_loop`, trajectory-major ``[B, K]``: the true position and
    velocity and the count at ``t_k``, the period's first edge and its latched tick, the command."""

    x: np.ndarray
    v: np.ndarray
    counts: np.ndarray
    has_edge: np.ndarray
    edge_tick: np.ndarray
    u: np.ndarray


def closed_loop(v_ref, a_ref, spec: EncoderSpec, rig, controller, KD1: float, KD2: float,
                threads: int | None = None) -> CompiledClosedLoop:
    """The closed loop of ``lae-tune bench`` (:func:`lae_jax.control.loop.closed_loop` with the
    default :class:`~lae_jax.control.loop.LoopConfig`, a PI controller, no cogging, position
    force, offset or disturbance, starting at rest at 0) as a compiled loop.

    Parameters
    ----------
    v_ref, a_ref : array [B, K]
        Reference velocity (m/s) and acceleration (m/s^2), one reference per row.
    spec : EncoderSpec
        Encoder and sampling configuration.
    rig : RigModel
        The axis (:func:`lae_jax.plant.rig.paper_rig`); its cogging and position force must be zero.
    controller : PIVelocity
        Kp, Ki, Ka and u_max.
    KD1, KD2 : float
        Gains of the LAE that feeds Ka.
    threads : int, optional
        Threads of the ``prange`` loop (default: all cores).

    Returns
    -------
    CompiledClosedLoop
    """
    import jax.numpy as jnp

    v_ref = np.ascontiguousarray(v_ref, dtype=np.float64)
    a_ref = np.ascontiguousarray(a_ref, dtype=np.float64)
    if v_ref.ndim != 2 or v_ref.shape != a_ref.shape:
        raise ValueError(f"v_ref and a_ref must be [B, K] arrays of one shape, got {v_ref.shape} and {a_ref.shape}")
    if float(rig.cogging.amplitude) != 0 or any(float(c) != 0 for c in rig.position_force.coefficients) \
            or float(rig.offset) != 0:
        raise ValueError("the compiled loop models no cogging, position force or force offset; the rig has one")
    h = spec.substep_period
    # the amplifier's blend as the kernel computes it, so the two loops see the same number
    blend = float(-jnp.expm1(-2 * jnp.pi * jnp.asarray(float(rig.amplifier_hz)) * h)) if float(rig.amplifier_hz) > 0 else 1.0
    out = np.empty((6,) + v_ref.shape)
    static = max(float(rig.stribeck.static), float(rig.coulomb))
    with _threads(threads):
        _compiled()[1](v_ref, a_ref, spec.substeps, float(spec.ticks_per_substep), float(spec.ticks_per_period),
                       spec.resolution, spec.clock_period, spec.Ts, spec.Ts * spec.Ts / 2, h, float(KD1), float(KD2),
                       float(controller.Kp), float(controller.Ki), float(controller.Ka), float(controller.u_max),
                       float(rig.mass), float(rig.force_constant), float(rig.back_emf), float(rig.coulomb),
                       float(rig.viscous), static, float(rig.stribeck.velocity), blend, out)
    return CompiledClosedLoop(out[0], out[1], out[2], out[3].astype(bool), out[4], out[5])


class _threads:
    """Run numba's parallel loops on ``n`` threads (None: all), restoring the setting after."""

    def __init__(self, n):
        self.n = n

    def __enter__(self):
        self.previous = numba.get_num_threads()
        numba.set_num_threads(self.n or numba.config.NUMBA_NUM_THREADS)

    def __exit__(self, *exc):
        numba.set_num_threads(self.previous)
