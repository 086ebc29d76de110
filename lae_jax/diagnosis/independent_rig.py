"""An independent rig generator: closed-loop logs of a drawn axis with one hidden effect.

The synthetic generator (:mod:`lae_jax.diagnosis.synthetic`) shares the diagnosis's plant kernel,
controller and formulas and hands it an exactly right nominal model: it measures whether an effect
can be told apart, not whether the diagnosis is right about a rig it was not written with.  This
module is a separate world.  It imports nothing of :mod:`lae_jax.plant`, :mod:`lae_jax.control`,
:mod:`lae_jax.encoder` or the rest of :mod:`lae_jax.diagnosis`; it has its own formula for every
effect, its own integrator, controller and reference, and it gives the diagnosis a nominal model
that is off by up to :data:`NOMINAL_ERROR` in every parameter it does not hide.

The world (sign conventions those of docs/rig_model.md, so that recovered parameters compare)::

    M dv/dt = Kf u_p(t) - w - R(v) - Fv v - F0 + A_c sin(2 pi x / P_c + ph_c) + G(x)
    R(v)    = tanh(v / v_eps) (Fc + (Fs - Fc) exp(-(v / vs)^2))        (regularised friction)
    G(x)    = sum_k g_k P_k(clip((x - center) / half_range, -1, 1)),   k = 1..4  (position force)
    x_m[k]  = R_enc round((x(t_k) + A_e sin(2 pi x(t_k) / P_e + ph_e)) / R_enc)
    u[k]    = law(x_m, reference) + d(t_k);   u_p(t) = u_zoh(t - delay)

``w`` is white force noise held over each period, ``d`` the input disturbance (bias + sine, or a
0/U square wave).  Each period of ``Ts`` is integrated by :data:`SUBSTEPS` classical Runge-Kutta
steps (``jax.lax.scan`` over periods, ``jax.lax.fori_loop`` over sub-steps) with the exact mean of
the delayed zero-order-hold input over each sub-step.  ``v_eps`` is the smallest value that keeps
the friction's stiffness within the step's stability (``h Fs / (v_eps M) <= STIFFNESS``).  The
controller runs on a first-order low-pass of the backward-difference velocity of the measured
position::

    v_b[k] = (x_m[k] - x_m[k-1]) / Ts  (x_m[-1] = x_m[0]),   v_f[k] = v_f[k-1] + alpha (v_b[k] - v_f[k-1]),
    alpha = 1 - exp(-2 pi f Ts),  v_f[-1] = 0
    pd_position: u = kp kv (x_ref - x_m) - kv v_f
    pi_velocity: u = Kp (v_ref - v_f) + Ki I,  I += Ts (v_ref - v_f) unless |u| > u_max

A seed fixes the rig, its controller (PD for seeds 0-1, PI for 2-3, and so on), the reference,
the noise and the nominal model's errors (the same for every effect); the hidden effect's shape
depends on the seed and the effect.  Each hidden effect's strength is scaled (simulate, measure,
rescale) so that the RMS of its force along the trajectory is a drawn fraction of the RMS drive
force ``Kf u``; :func:`effect_force` defines that force.  ``mass``, ``viscous`` and ``coulomb`` are hidden as changes of the nominal value by a
relative amount in :data:`PARAMETER_CHANGE`.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.io.logs import Log
from lae_jax.io.model_file import SCHEMA_VERSION, check_model

#: Effects :func:`independent_case` can hide (the names of the diagnosis's vocabulary, and none).
EFFECTS = ("none", "coulomb", "viscous", "stribeck", "offset", "cogging", "encoder_cyclic", "position_force",
           "input_delay", "input_disturbance", "mass")
#: Effects hidden as a change of a nominal parameter rather than a new force.
PARAMETER_EFFECTS = ("mass", "viscous", "coulomb")
CONTROLLERS = ("pd_position", "pi_velocity")

# -- sampling and encoder: the paper's --------------------------------------------------------
TS = 400e-6  # s
RESOLUTION = 0.5e-6  # m per count, count rounded
SUBSTEPS = 50  # Runge-Kutta steps per period: h = 8 us
STIFFNESS = 0.5  # h Fs / (v_eps M): well inside the RK4 stability bound (2.78) on the real axis
V_EPS_MIN = 2e-5  # m/s: the friction curve is within 1e-8 of sign(v) beyond 10 v_eps = 0.2 mm/s

# -- the rig, drawn per seed -----------------------------------------------------------------
MASS = (2.0, 8.0)  # kg
FORCE_CONSTANT = (1.0, 5.0)  # N/V
VISCOUS = (5.0, 40.0)  # N s/m
COULOMB = (0.2, 3.0)  # N
FILTER_HZ = (100.0, 300.0)  # velocity low-pass of the controller
NOISE_FRACTION = 0.01  # force noise sigma / RMS drive force of the clean rig
U_MAX = 100.0  # V; the references need well under half of it
# Loop design from the drawn mass: the velocity loop's crossover at LOOP_HZ (Kf kv / M = w_v, or
# Kf Kp / M = w_v), the PD position loop at kp = w_v / (4 zeta^2) (zeta = 0.9), the PI zero a
# quarter of the crossover below it (double pole at w_v / 2).  The largest lag the loop sees is
# 10 Ts of hidden delay + Ts/2 hold + Ts/2 difference + 1/(2 pi 100 Hz) filter = 6.2 ms: 22 deg at
# 10 Hz, which leaves a phase margin above 50 deg for either law.
LOOP_HZ = 10.0
DAMPING = 0.9

# -- the reference ----------------------------------------------------------------------------
TRAVEL = (0.04, 0.15)  # m
PEAK_SPEED = (0.03, 0.15)  # m/s
X_LOW = 0.01  # m, the low end of the travel
START_DWELL_S = 0.3
RAMP_S = (0.1, 0.25)  # jerk-limited speed changes (smootherstep velocity: continuous jerk)
CRAWL_SPEED = (2e-3, 20e-3)  # m/s, through the Stribeck range
CRAWL_S = (0.4, 1.0)
DWELL_S = (0.15, 0.5)
SINE_HZ = (0.5, 3.0)
STRATA = (0.0, 0.35, 0.7)  # each part of the record (the held-out block is the last 30 %) gets a crawl and a reversal
SEGMENTS = ("move", "reversal", "crawl", "sine", "dwell")
SEGMENT_WEIGHTS = (0.3, 0.25, 0.15, 0.2, 0.1)

# -- hidden effects ---------------------------------------------------------------------------
FRACTION = (0.05, 0.30)  # target RMS(effect force) / RMS(Kf u)
PARAMETER_CHANGE = (0.3, 0.6)  # relative change of a hidden mass, viscous or Coulomb value
NOMINAL_ERROR = 0.10  # relative error of every parameter the nominal model does not hide
STRIBECK_VELOCITY = (2e-3, 10e-3)  # m/s
STRIBECK_RATIO = 3.0  # Fs / Fc at most
COGGING_PERIOD = (3e-3, 0.6)  # m, and a fraction of the travel (past half of it)
CYCLIC_PERIOD = (5e-3, 40e-3)  # m
CYCLIC_SLOPE = 0.8  # 2 pi A_e / P_e below this: the measurement stays monotonic
MAX_DELAY_PERIODS = 10
DISTURBANCE_HZ = (1.0, 20.0)
DISTURBANCE_MIX = (0.3, 1.0)  # relative weights of bias and sine amplitude
SQUARE_HZ = (0.5, 5.0)
SQUARE_DUTY = (0.3, 0.7)
POSITION_MARGIN = 0.05  # the position force's range: the reference's, widened by 5 % at each end
SCALING_STEPS = 8
FRACTION_RTOL = 0.02
DELAY_BISECTIONS = 12
BUFFER = MAX_DELAY_PERIODS + 3  # logged inputs kept for the delay

#: Parameters of the simulation (a pytree of scalars: new values never recompile).
SIM_KEYS = ("mass", "force_constant", "viscous", "coulomb", "static", "stribeck_velocity", "v_eps", "offset",
            "cogging_amplitude", "cogging_period", "cogging_phase", "cyclic_amplitude", "cyclic_period",
            "cyclic_phase", "g1", "g2", "g3", "g4", "center", "half_range", "delay", "kp", "kv", "Kp", "Ki",
            "alpha", "u_max")


class IndependentCase(NamedTuple):
    """A log of the independent rig, its nominal model and the truth.

    Attributes
    ----------
    log : lae_jax.io.logs.Log
        ``t``, ``x`` (measured, on the grid), ``u`` (logged); ``x_ref`` (PD) or ``v_ref`` and
        ``x_ref`` (PI).
    model : dict
        Nominal model-file tables (pass :func:`lae_jax.io.model_file.check_model`): the truth
        without the hidden effect, mass, viscous and Coulomb friction off by up to
        ``nominal_error``.
    truth : dict
        Every parameter of the rig that made the log, its controller and the reference's draws.
    effect : str
        The hidden effect, or ``"none"``.
    params : dict
        The hidden effect's true parameters by the names of
        :data:`lae_jax.diagnosis.recovery.TOLERANCE` (floats).
    fraction : float
        Achieved RMS of the effect's force over RMS of ``Kf u`` (0 for none).
    target : float
        The drawn fraction it was scaled to (0 for none).
    controller : str
        ``"pd_position"`` or ``"pi_velocity"``.
    """

    log: Log
    model: dict
    truth: dict
    effect: str
    params: dict
    fraction: float
    target: float
    controller: str


class Trace(NamedTuple):
    """A simulated record, per period (numpy arrays [T]).

    Attributes
    ----------
    x, v : true position (m) and velocity (m/s) at the sample times ``t_k``.
    a : mean acceleration over period k, ``(v[k+1] - v[k]) / Ts``.
    x_m : measured position.
    u : logged controller output (the law plus the disturbance).
    u_plant : mean over period k of the input the plant received (delayed).
    """

    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    x_m: np.ndarray
    u: np.ndarray
    u_plant: np.ndarray


# -- the physics ------------------------------------------------------------------------------
def friction(v, p):
    """Regularised friction and viscous force ``R(v) + Fv v`` (N), opposing ``v``.

    Parameters
    ----------
    v : array
        Velocity in m/s.
    p : dict
        ``coulomb``, ``static`` (>= coulomb), ``stribeck_velocity``, ``v_eps``, ``viscous``.

    Returns
    -------
    array
    """
    hump = (p["static"] - p["coulomb"]) * jnp.exp(-jnp.square(v / p["stribeck_velocity"]))
    return jnp.tanh(v / p["v_eps"]) * (p["coulomb"] + hump) + p["viscous"] * v


def legendre(s):
    """``P_1 .. P_4`` at ``s``, written out.

    Parameters
    ----------
    s : array

    Returns
    -------
    tuple of array
    """
    s2 = s * s
    return s, 0.5 * (3.0 * s2 - 1.0), 0.5 * s * (5.0 * s2 - 3.0), (35.0 * s2 * s2 - 30.0 * s2 + 3.0) / 8.0


def position_force(x, p):
    """The slowly varying position force ``G(x)`` (N, on the mover), held beyond its range.

    Parameters
    ----------
    x : array
        m.
    p : dict
        ``g1 .. g4`` (N), ``center``, ``half_range`` (m).

    Returns
    -------
    array
    """
    s = jnp.clip((x - p["center"]) / p["half_range"], -1.0, 1.0)
    basis = legendre(s)
    return p["g1"] * basis[0] + p["g2"] * basis[1] + p["g3"] * basis[2] + p["g4"] * basis[3]


def _acceleration(x, v, drive, p, terms):
    """dv/dt; ``terms`` (static) names the present nonlinear terms, so that absent ones cost nothing."""
    level = p["coulomb"]
    if "stribeck" in terms:
        level = level + (p["static"] - p["coulomb"]) * jnp.exp(-jnp.square(v / p["stribeck_velocity"]))
    force = drive - jnp.tanh(v / p["v_eps"]) * level - p["viscous"] * v - p["offset"]
    if "cogging" in terms:
        force = force + p["cogging_amplitude"] * jnp.sin(2 * math.pi * x / p["cogging_period"] + p["cogging_phase"])
    if "position_force" in terms:
        force = force + position_force(x, p)
    return force / p["mass"]


def _rk4(x, v, drive, h, p, terms):
    """One classical Runge-Kutta step of ``(x, v)`` under a constant drive force."""
    a1 = _acceleration(x, v, drive, p, terms)
    x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
    a2 = _acceleration(x2, v2, drive, p, terms)
    x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
    a3 = _acceleration(x3, v3, drive, p, terms)
    x4, v4 = x + h * v3, v + h * a3
    a4 = _acceleration(x4, v4, drive, p, terms)
    return x + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def measure(x, p):
    """The encoder's reading of the true position ``x``: cyclic error, then the rounded count.

    Parameters
    ----------
    x : array
        m.
    p : dict
        ``cyclic_amplitude``, ``cyclic_period``, ``cyclic_phase``.

    Returns
    -------
    array
        m, on the grid of :data:`RESOLUTION`.
    """
    seen = x + p["cyclic_amplitude"] * jnp.sin(2 * math.pi * x / p["cyclic_period"] + p["cyclic_phase"])
    return jnp.round(seen / RESOLUTION) * RESOLUTION


@partial(jax.jit, static_argnames=("kind", "terms"))
def _simulate(p, ref, noise, disturbance, x0, v0, kind, terms):
    h = TS / SUBSTEPS
    n_delay = p["delay"] / TS
    xm0 = measure(x0, p)
    zero = jnp.zeros((), x0.dtype)

    def period(carry, inputs):
        x, v, xm1, vf1, integral, buf = carry
        r, w, d = inputs
        xm = measure(x, p)
        vf = vf1 + p["alpha"] * ((xm - xm1) / TS - vf1)
        if kind == "pd_position":
            raw = p["kp"] * p["kv"] * (r - xm) - p["kv"] * vf
            integral_next = integral
        else:
            err = r - vf
            raw = p["Kp"] * err + p["Ki"] * integral
            integral_next = jnp.where(jnp.abs(raw) > p["u_max"], integral, integral + TS * err)
        u = jnp.clip(raw, -p["u_max"], p["u_max"]) + d
        buf = jnp.concatenate([buf[1:], u[None]])

        def substep(j, state):
            xs, vs, total = state
            # the delayed hold over [t_k + j h - delay, t_k + (j+1) h - delay], in periods from t_k
            start = j / SUBSTEPS - n_delay
            q = jnp.floor(start)
            w0 = jnp.clip((q + 1 - start) * SUBSTEPS, 0.0, 1.0)
            i0 = jnp.clip(BUFFER - 1 + q.astype(jnp.int32), 0, BUFFER - 1)
            u_p = w0 * buf[i0] + (1 - w0) * buf[jnp.minimum(i0 + 1, BUFFER - 1)]
            xs, vs = _rk4(xs, vs, p["force_constant"] * u_p - w, h, p, terms)
            return xs, vs, total + u_p

        x1, v1, total = jax.lax.fori_loop(0, SUBSTEPS, substep, (x, v, zero), unroll=5)
        return (x1, v1, xm, vf, integral_next, buf), (x, v, v1, xm, u, total / SUBSTEPS)

    carry = (x0, v0, xm0, zero, zero, jnp.zeros(BUFFER, x0.dtype))
    _, out = jax.lax.scan(period, carry, (ref, noise, disturbance))
    return out


def simulate(params: dict, kind: str, ref, noise=None, disturbance=None, x0=None, v0=0.0) -> Trace:
    """Run the closed loop of the independent rig.

    Parameters
    ----------
    params : dict
        Every key of :data:`SIM_KEYS` (floats; the unused controller's gains are ignored).
    kind : {"pd_position", "pi_velocity"}
    ref : array [T]
        ``x_ref`` (m) for PD, ``v_ref`` (m/s) for PI.
    noise : array [T], optional
        Force noise ``w`` (N) held over each period.
    disturbance : array [T], optional
        Input disturbance added to the logged u at ``t_k``.
    x0 : float, optional
        True start position (default ``ref[0]`` for PD, 0 for PI).
    v0 : float
        True start velocity.

    Returns
    -------
    Trace
    """
    if kind not in CONTROLLERS:
        raise ValueError(f"kind must be one of {CONTROLLERS}, got {kind!r}")
    missing = [k for k in SIM_KEYS if k not in params]
    if missing:
        raise ValueError(f"params is missing {missing}")
    if not 0 <= params["delay"] <= MAX_DELAY_PERIODS * TS * (1 + 1e-9):
        raise ValueError(f"delay must lie in [0, {MAX_DELAY_PERIODS} Ts], got {params['delay']!r} s")
    with jax.enable_x64(True):
        ref = np.asarray(ref, np.float64)
        if ref.ndim != 1 or ref.size < 2 or not np.all(np.isfinite(ref)):
            raise ValueError(f"ref must be a finite 1-D array of at least 2 samples, got shape {ref.shape}")
        zeros = np.zeros_like(ref)
        noise = zeros if noise is None else np.asarray(noise, np.float64)
        disturbance = zeros if disturbance is None else np.asarray(disturbance, np.float64)
        if noise.shape != ref.shape or disturbance.shape != ref.shape:
            raise ValueError(f"noise and disturbance must have the shape of ref {ref.shape}")
        x0 = (float(ref[0]) if kind == "pd_position" else 0.0) if x0 is None else float(x0)
        terms = tuple(name for name, present in (
            ("stribeck", params["static"] > params["coulomb"]), ("cogging", params["cogging_amplitude"] != 0),
            ("position_force", any(params[f"g{i}"] != 0 for i in range(1, 5)))) if present)
        p = {k: jnp.asarray(float(params[k]), jnp.float64) for k in SIM_KEYS}
        out = _simulate(p, jnp.asarray(ref), jnp.asarray(noise), jnp.asarray(disturbance),
                        jnp.asarray(x0, jnp.float64), jnp.asarray(float(v0), jnp.float64), kind, terms)
        x, v, v1, x_m, u, u_plant = (np.asarray(o) for o in out)
    return Trace(x, v, (v1 - v) / TS, x_m, u, u_plant)


# -- the reference ----------------------------------------------------------------------------
def _smootherstep(s):
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _change(v0, v1, duration):
    """Velocity samples of a jerk-limited change from v0 to v1."""
    n = max(2, int(round(duration / TS)))
    return v0 + (v1 - v0) * _smootherstep((np.arange(1, n + 1)) / n)


def _hold(v, duration):
    return np.full(max(0, int(round(duration / TS))), float(v))


def _move(distance, speed, ramp):
    """A point-to-point move over ``distance`` (m, > 0): speed up, cruise, slow down."""
    vp = max(min(speed, distance / ramp), 1e-9)
    return np.r_[_change(0.0, vp, ramp), _hold(vp, distance / vp - ramp), _change(vp, 0.0, ramp)]


def _segment(kind, rng, speed, travel):
    """Velocity samples of one segment, moving in the positive direction (the caller may flip it)."""
    ramp = rng.uniform(*RAMP_S)
    if kind == "dwell":
        return _hold(0.0, rng.uniform(*DWELL_S))
    if kind == "crawl":
        vc = rng.uniform(*CRAWL_SPEED)
        return np.r_[_change(0.0, vc, ramp), _hold(vc, rng.uniform(*CRAWL_S)), _change(vc, 0.0, ramp)]
    if kind == "sine":
        f, cycles = rng.uniform(*SINE_HZ), int(rng.integers(2, 5))
        amp = speed * rng.uniform(0.3, 1.0)
        t = np.arange(1, int(round(cycles / f / TS)) + 1) * TS
        return amp * np.sin(2 * math.pi * f * t) * np.sin(math.pi * t * f / cycles) ** 2
    vp = speed * rng.uniform(0.6, 1.0)
    distance = min(rng.uniform(0.3, 0.9) * travel, vp * rng.uniform(0.8, 2.0))
    if kind == "move":
        return _move(distance, vp, ramp)
    # reversal: out and back through zero speed without stopping
    vp = min(vp, distance / ramp)
    out_s, back_s = distance / vp - ramp, rng.uniform(0.3, 1.0) * distance / vp
    return np.r_[_change(0.0, vp, ramp), _hold(vp, out_s), _change(vp, -vp, 2 * ramp), _hold(-vp, back_s),
                 _change(-vp, 0.0, ramp)]


def _path(v, x_start):
    """Positions along a velocity segment from x_start (trapezoidal, as the reference is)."""
    return x_start + TS * np.cumsum(0.5 * (v + np.r_[0.0, v[:-1]]))


def reference(rng: np.random.Generator, n: int, travel: float, speed: float):
    """A random position and velocity reference: jerk-limited moves, reversals, crawls, sines, dwells.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Samples (of :data:`TS`).
    travel : float
        m: the reference stays within ``[X_LOW, X_LOW + travel]``.
    speed : float
        Peak speed in m/s.

    Returns
    -------
    tuple
        ``(x_ref, v_ref)``, numpy arrays [n]; at rest for :data:`START_DWELL_S`, a crawl and a
        reversal in each part of the record split at :data:`STRATA`.
    """
    lo, hi = X_LOW, X_LOW + travel
    pieces, x, k = [_hold(0.0, START_DWELL_S)], lo + 0.5 * travel, int(round(START_DWELL_S / TS))
    pending, strata = [], [int(s * n) for s in STRATA]
    while k < n:
        while strata and k >= strata[0]:
            strata.pop(0)
            pending = list(rng.permutation(["crawl", "reversal"])) + pending
        kind = pending.pop(0) if pending else SEGMENTS[rng.choice(len(SEGMENTS), p=SEGMENT_WEIGHTS)]
        v = _segment(kind, rng, speed, travel)
        first = 1.0 if rng.uniform() < 0.5 else -1.0
        for attempt in range(6):  # a direction that stays inside the travel, else a smaller segment
            sign = first if attempt % 2 == 0 else -first
            path = _path(sign * v, x)
            if path.min() >= lo and path.max() <= hi:
                v = sign * v
                break
            if attempt % 2 == 1:
                v = 0.5 * v
        else:  # nothing fits: back to the middle
            d = lo + 0.5 * travel - x
            v = math.copysign(1.0, d) * _move(abs(d), speed, RAMP_S[1])
            path = _path(v, x)
        pieces.append(v)
        x, k = float(path[-1]), k + v.size
    v_ref = np.concatenate(pieces)[:n]
    x_ref = lo + 0.5 * travel + np.r_[0.0, TS * np.cumsum(0.5 * (v_ref[1:] + v_ref[:-1]))]
    return x_ref, v_ref


# -- hidden effects ---------------------------------------------------------------------------
def input_disturbance(t, d: dict):
    """The input disturbance at times ``t`` (units of u).

    Parameters
    ----------
    t : array
        s.
    d : dict
        ``waveform`` ``"sine"`` (``bias + amplitude sin(2 pi frequency t + phase)``) or
        ``"square"`` (``bias + amplitude`` while ``frac(frequency t + phase / 2 pi) < duty``, else
        ``bias - amplitude``: a 0/U pulse train has bias = amplitude = U/2), or ``"none"``.

    Returns
    -------
    numpy.ndarray
    """
    t = np.asarray(t, float)
    if d["waveform"] == "none":
        return np.zeros_like(t)
    if d["waveform"] == "sine":
        return d["bias"] + d["amplitude"] * np.sin(2 * math.pi * d["frequency"] * t + d["phase"])
    if d["waveform"] == "square":
        cycle = np.mod(d["frequency"] * t + d["phase"] / (2 * math.pi), 1.0)
        return d["bias"] + np.where(cycle < d["duty"], d["amplitude"], -d["amplitude"])
    raise ValueError(f"waveform must be 'sine', 'square' or 'none', got {d['waveform']!r}")


def effect_force(effect: str, trace: Trace, truth: dict, nominal: dict, t) -> np.ndarray:
    """The force a hidden effect adds along a simulated trajectory (N per period).

    Parameters
    ----------
    effect : str
        A name of :data:`EFFECTS`.
    trace : Trace
        The simulation of ``truth``.
    truth, nominal : dict
        Simulation parameters (:data:`SIM_KEYS`) with and without the effect.
    t : array [T]
        Sample times (for the disturbance, read from ``truth["disturbance"]``).

    Returns
    -------
    numpy.ndarray [T]
        coulomb, stribeck, viscous: the friction the truth adds over the nominal; mass:
        ``dM a``; offset: the offset; cogging, position_force: the force itself;
        encoder_cyclic: the apparent force ``M (e''(x) v^2 + e'(x) a)`` of the error along the
        true path; input_delay: ``Kf (u_plant - u)``; input_disturbance: ``Kf d(t)``; none: 0.
    """
    x, v, a = trace.x, trace.v, trace.a
    if effect == "none":
        return np.zeros_like(x)
    if effect in ("coulomb", "stribeck", "viscous"):
        return np.asarray(friction(v, truth) - friction(v, nominal), float)
    if effect == "mass":
        return (truth["mass"] - nominal["mass"]) * a
    if effect == "offset":
        return np.full_like(x, truth["offset"])
    if effect == "cogging":
        return truth["cogging_amplitude"] * np.sin(2 * math.pi * x / truth["cogging_period"] + truth["cogging_phase"])
    if effect == "position_force":
        return np.asarray(position_force(x, truth), float)
    if effect == "encoder_cyclic":
        k = 2 * math.pi / truth["cyclic_period"]
        arg = k * x + truth["cyclic_phase"]
        slope, curvature = truth["cyclic_amplitude"] * k * np.cos(arg), -truth["cyclic_amplitude"] * k * k * np.sin(arg)
        return truth["mass"] * (curvature * v * v + slope * a)
    if effect == "input_delay":
        return truth["force_constant"] * (trace.u_plant - trace.u)
    if effect == "input_disturbance":
        return truth["force_constant"] * input_disturbance(t, truth["disturbance"])
    raise ValueError(f"unknown effect {effect!r}; expected one of {EFFECTS}")


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def _v_eps(p):
    return max(V_EPS_MIN, TS / SUBSTEPS * max(p["static"], p["coulomb"]) / (STIFFNESS * p["mass"]))


def _draw_rig(seed):
    rng = np.random.default_rng([seed, 0])
    rig = {"mass": rng.uniform(*MASS), "force_constant": rng.uniform(*FORCE_CONSTANT),
           "viscous": rng.uniform(*VISCOUS), "coulomb": rng.uniform(*COULOMB)}
    # the law alternates in pairs of seeds (0-1 PD, 2-3 PI, ...): a few seeds see both, and so does each
    # effect where a bench hides the effect s mod n for seed s
    kind = CONTROLLERS[(seed // 2) % 2]
    filter_hz = rng.uniform(*FILTER_HZ)
    travel, speed = rng.uniform(*TRAVEL), rng.uniform(*PEAK_SPEED)
    w = 2 * math.pi * LOOP_HZ
    gain = rig["mass"] * w / rig["force_constant"]
    ctrl = {"kind": kind, "velocity_filter_hz": filter_hz, "u_max": U_MAX,
            **({"kp": w / (4 * DAMPING ** 2), "kv": gain} if kind == "pd_position" else {"Kp": gain, "Ki": gain * w / 4})}
    return rig, ctrl, travel, speed


def _sim_params(rig, ctrl):
    p = {"offset": 0.0, "static": rig["coulomb"], "stribeck_velocity": 5e-3, "cogging_amplitude": 0.0,
         "cogging_period": 1e-2, "cogging_phase": 0.0, "cyclic_amplitude": 0.0, "cyclic_period": 1e-2,
         "cyclic_phase": 0.0, "g1": 0.0, "g2": 0.0, "g3": 0.0, "g4": 0.0, "center": 0.0, "half_range": 1.0,
         "delay": 0.0, "kp": 0.0, "kv": 0.0, "Kp": 0.0, "Ki": 0.0, **rig,
         "alpha": 1.0 - math.exp(-2 * math.pi * ctrl["velocity_filter_hz"] * TS), "u_max": ctrl["u_max"]}
    p.update({k: ctrl[k] for k in ("kp", "kv", "Kp", "Ki") if k in ctrl})
    p["disturbance"] = {"waveform": "none"}
    p["v_eps"] = _v_eps(p)
    return p


def _shape(effect, rng, base, travel, x_ref):
    """The effect's parameters other than its strength, drawn once."""
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    if effect == "stribeck":
        return {"velocity": rng.uniform(*STRIBECK_VELOCITY)}
    if effect == "cogging":
        lo, hi = COGGING_PERIOD[0], COGGING_PERIOD[1] * travel
        return {"period": math.exp(rng.uniform(math.log(lo), math.log(hi))), "phase": rng.uniform(0, 2 * math.pi)}
    if effect == "encoder_cyclic":
        return {"period": math.exp(rng.uniform(*np.log(CYCLIC_PERIOD))), "phase": rng.uniform(0, 2 * math.pi)}
    if effect == "position_force":
        degree = int(rng.integers(1, 5))
        g = np.zeros(4)
        g[:degree] = rng.normal(size=degree)
        g[degree - 1] = math.copysign(max(abs(g[degree - 1]), 0.5), g[degree - 1])  # the degree is the drawn one
        lo, hi = float(np.min(x_ref)), float(np.max(x_ref))
        return {"g": g / np.sqrt(np.sum(g ** 2)), "center": 0.5 * (lo + hi),
                "half_range": 0.5 * (hi - lo) * (1 + 2 * POSITION_MARGIN)}
    if effect == "input_disturbance":
        if rng.uniform() < 0.5:
            return {"waveform": "sine", "bias": sign * rng.uniform(*DISTURBANCE_MIX),
                    "amplitude": rng.uniform(*DISTURBANCE_MIX), "frequency": rng.uniform(*DISTURBANCE_HZ),
                    "phase": rng.uniform(0, 2 * math.pi)}
        # a 0/U pulse train, U > 0 (a negative one is the same train, shifted, with the other duty)
        return {"waveform": "square", "bias": 0.5, "amplitude": 0.5, "frequency": rng.uniform(*SQUARE_HZ),
                "phase": rng.uniform(0, 2 * math.pi), "duty": rng.uniform(*SQUARE_DUTY)}
    return {"sign": sign}


def _with_effect(effect, base, shape, s):
    """The truth at strength ``s`` and the effect's parameters by their TOLERANCE names."""
    p = dict(base)
    if effect in PARAMETER_EFFECTS:
        p[effect] = base[effect] * (1 + shape["sign"] * s)
        if effect == "coulomb":
            p["static"] = p["coulomb"]
        p["v_eps"] = _v_eps(p)
        return p, {effect: p[effect]}
    if effect == "offset":
        p["offset"] = shape["sign"] * s
        return p, {"offset": p["offset"]}
    if effect == "stribeck":
        p.update(static=base["coulomb"] + s, stribeck_velocity=shape["velocity"])
        p["v_eps"] = _v_eps(p)
        return p, {"static": p["static"], "velocity": p["stribeck_velocity"]}
    if effect in ("cogging", "encoder_cyclic"):
        pre = "cogging" if effect == "cogging" else "cyclic"
        p.update({f"{pre}_amplitude": s, f"{pre}_period": shape["period"], f"{pre}_phase": shape["phase"]})
        return p, {"amplitude": s, "period": shape["period"], "phase": shape["phase"]}
    if effect == "position_force":
        p.update({f"g{i + 1}": s * float(g) for i, g in enumerate(shape["g"])}, center=shape["center"],
                 half_range=shape["half_range"])
        g = [p[f"g{i}"] for i in range(1, 5)]
        rms = math.sqrt(sum(c * c / (2 * k + 1) for k, c in enumerate(g, 1)))  # over the range, uniform in x
        return p, {**{f"p{i}": c for i, c in enumerate(g, 1)}, "center": p["center"], "half_range": p["half_range"],
                   "rms_force": rms}
    if effect == "input_delay":
        p["delay"] = s
        return p, {"delay": s}
    d = {**shape, "bias": s * shape["bias"], "amplitude": s * shape["amplitude"]}
    p["disturbance"] = d
    return p, {k: v for k, v in d.items() if k != "waveform"}


def _bounds(effect, base, shape):
    """Strengths allowed: ``(lowest, highest)``."""
    if effect in PARAMETER_EFFECTS:
        return PARAMETER_CHANGE
    if effect == "stribeck":
        return 0.0, (STRIBECK_RATIO - 1.0) * base["coulomb"]
    if effect == "encoder_cyclic":
        return 0.0, CYCLIC_SLOPE * shape["period"] / (2 * math.pi)
    if effect == "input_delay":
        return 0.0, MAX_DELAY_PERIODS * TS
    return 0.0, math.inf


def _scale(run, effect, base, shape, target):
    """The run whose fraction is closest to ``target``: rescaling within the bounds, bisection for the delay."""
    lo, hi = _bounds(effect, base, shape)
    if effect == "input_delay":  # not linear in the delay: bisection between no delay and the largest
        tried = [run(hi)]
        if tried[-1][2] > target:
            a, b = lo, hi
            for _ in range(DELAY_BISECTIONS):
                mid = 0.5 * (a + b)
                tried.append(run(mid))
                if abs(tried[-1][2] / target - 1) < FRACTION_RTOL:
                    break
                a, b = (mid, b) if tried[-1][2] < target else (a, mid)
        return min(tried, key=lambda r: abs(r[2] - target))
    top = hi if effect in PARAMETER_EFFECTS else 0.999 * hi
    # a first strength: the middle of the allowed change, a tenth of the largest cyclic error, half
    # the largest hump, 1 N (or 1 V) for the rest
    first = {"encoder_cyclic": 0.1 * hi, "stribeck": 0.5 * hi}
    s = 0.5 * (lo + hi) if effect in PARAMETER_EFFECTS else first.get(effect, 1.0)
    tried, below, above = [run(s)], None, None
    for _ in range(SCALING_STEPS):
        frac = tried[-1][2]
        if frac <= 0 or abs(frac / target - 1) < FRACTION_RTOL:
            break
        below, above = ((s, frac), above) if frac < target else (below, (s, frac))
        if below is not None and above is not None and above[1] > below[1]:
            # the fraction grows faster than the strength where the loop answers the effect (an
            # encoder error): interpolate the bracket in log-log, where a power law is a line
            w = math.log(target / below[1]) / math.log(above[1] / below[1])
            new = below[0] * (above[0] / below[0]) ** w
        else:
            new = s * target / frac
        new = float(np.clip(new, lo, top))
        if new == s:
            break  # at a bound
        s = new
        tried.append(run(s))
    return min(tried, key=lambda r: abs(r[2] - target))


def _nominal_tables(rig, ctrl, errors, effect):
    """Model-file tables of the nominal model: the truth less the hidden effect, with errors."""
    plant = {"mass": rig["mass"], "force_constant": rig["force_constant"], "viscous": rig["viscous"],
             "coulomb": rig["coulomb"], "offset": 0.0}
    for key in PARAMETER_EFFECTS:
        if key != effect:
            plant[key] *= 1 + errors[key]
    controller = {"kind": ctrl["kind"], "u_max": ctrl["u_max"], "velocity": "backward", "ka": "measured"}
    controller.update({"kp": ctrl["kp"], "kv": ctrl["kv"], "Ka": 0.0} if ctrl["kind"] == "pd_position"
                      else {"Kp": ctrl["Kp"], "Ki": ctrl["Ki"], "Ka": 0.0})
    tables = {"schema_version": SCHEMA_VERSION, "plant": plant,
              "encoder": {"resolution": RESOLUTION, "count": "round"}, "sampling": {"Ts": TS},
              "controller": controller}
    if filter_key_known():
        tables["controller"]["velocity_filter_hz"] = ctrl["velocity_filter_hz"]
    return tables


def filter_key_known() -> bool:
    """Whether the model-file schema knows ``[controller] velocity_filter_hz``.

    Returns
    -------
    bool
        True when :func:`lae_jax.io.model_file.check_model` accepts the key.
    """
    probe = {"schema_version": SCHEMA_VERSION, "plant": {"mass": 1.0, "force_constant": 1.0, "viscous": 0.0,
                                                          "coulomb": 0.0, "offset": 0.0},
             "encoder": {"resolution": RESOLUTION}, "sampling": {"Ts": TS},
             "controller": {"kind": "pd_position", "kp": 1.0, "kv": 1.0, "u_max": 1.0, "velocity": "backward",
                            "velocity_filter_hz": 100.0}}
    try:
        check_model(probe)
    except ValueError:
        return False
    return True


def independent_case(seed: int, effect: str, duration_s: float = 8.0,
                     nominal_error: float = NOMINAL_ERROR) -> IndependentCase:
    """Simulate the independent rig with one hidden effect.

    Parameters
    ----------
    seed : int
        Fixes the rig, controller, reference, noise and nominal errors (the same for every
        effect) and, with the effect, the effect's shape and target fraction.
    effect : str
        One of :data:`EFFECTS`.
    duration_s : float
        Log length in s, > 1.
    nominal_error : float
        Largest relative error in [0, 0.5) of each nominal parameter the case does not hide (mass,
        viscous, Coulomb friction; never the force constant or the controller).

    Returns
    -------
    IndependentCase
    """
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; expected one of {EFFECTS}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)) or not (
            math.isfinite(duration_s) and duration_s > 1.0):
        raise ValueError(f"duration_s must be a finite number > 1 s, got {duration_s!r}")
    if isinstance(nominal_error, bool) or not isinstance(nominal_error, (int, float)) or not 0 <= nominal_error < 0.5:
        raise ValueError(f"nominal_error must be a number in [0, 0.5), got {nominal_error!r}")
    seed = int(seed)
    rig, ctrl, travel, speed = _draw_rig(seed)
    n = int(round(duration_s / TS))
    t = np.arange(n) * TS
    x_ref, v_ref = reference(np.random.default_rng([seed, 1]), n, travel, speed)
    ref = x_ref if ctrl["kind"] == "pd_position" else v_ref
    x0 = float(x_ref[0])
    white = np.random.default_rng([seed, 2]).standard_normal(n)
    err_rng = np.random.default_rng([seed, 3])
    errors = {k: err_rng.uniform(-nominal_error, nominal_error) for k in PARAMETER_EFFECTS}
    base = _sim_params(rig, ctrl)
    clean = simulate(base, ctrl["kind"], ref, x0=x0)
    sigma = NOISE_FRACTION * _rms(rig["force_constant"] * clean.u)
    noise = sigma * white

    def run(s):
        truth, params = _with_effect(effect, base, shape, s) if effect != "none" else (base, {})
        dist = input_disturbance(t, truth["disturbance"])
        trace = simulate(truth, ctrl["kind"], ref, noise, dist, x0=x0)
        drive = _rms(truth["force_constant"] * trace.u)
        return truth, params, _rms(effect_force(effect, trace, truth, base, t)) / drive, trace

    if effect == "none":
        target, shape = 0.0, {}
        truth, params, frac, trace = run(0.0)
    else:
        effect_rng = np.random.default_rng([seed, 4, EFFECTS.index(effect)])
        target = effect_rng.uniform(*FRACTION)
        shape = _shape(effect, effect_rng, base, travel, x_ref)
        truth, params, frac, trace = _scale(run, effect, base, shape, target)
    if np.max(np.abs(trace.u)) >= U_MAX:
        raise RuntimeError(f"seed {seed}, {effect}: the controller output reached u_max = {U_MAX}")
    if ctrl["kind"] == "pd_position":
        log = Log(t, trace.x_m, trace.u, None, x_ref, TS, {"independent": True, "effect": effect, "seed": seed})
    else:
        log = Log(t, trace.x_m, trace.u, v_ref, x_ref, TS, {"independent": True, "effect": effect, "seed": seed})
    tables = check_model(_nominal_tables(rig, ctrl, errors, effect))
    record = {k: float(truth[k]) for k in SIM_KEYS}
    record.update(disturbance=dict(truth["disturbance"]), controller=dict(ctrl), travel=travel, peak_speed=speed,
                  noise_sigma=sigma, x0=x0, substeps=SUBSTEPS,
                  stability_number=TS / SUBSTEPS * max(truth["static"], truth["coulomb"]) / (truth["v_eps"] * truth["mass"]),
                  nominal_errors=errors)
    return IndependentCase(log, tables, record, effect, {k: float(v) for k, v in params.items()}, float(frac),
                           float(target), ctrl["kind"])
