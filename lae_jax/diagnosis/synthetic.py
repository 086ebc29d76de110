"""The synthetic rig generator: logs of the paper-like axis with one hidden effect, the test bed of the diagnosis.

:func:`hidden_case` simulates the paper-like axis (:func:`lae_jax.plant.rig.paper_rig`, its
back-EMF lumped into the viscous friction as a model file holds it) in a PD position loop
(:func:`lae_jax.plant.rigsim.simulate_closed_loop`) with one effect of
:data:`lae_jax.plant.effects.VOCABULARY` added to the truth, and returns the measured log together
with the nominal model file that lacks that effect (everything else equal to the truth).  The
effect's strength is scaled so that the RMS of its force along the trajectory is a drawn
fraction of the RMS drive force ``force_constant * u``; :func:`effect_force` defines that force
per effect.  A seed fixes everything: the reference and the force noise depend on the seed only
(the same trajectory family for every effect), the effect's parameters on the seed and the effect.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs
from lae_jax.io.logs import Log
from lae_jax.io.model_file import check_model, rig_model, write_model
from lae_jax.constants import PAPER_RESOLUTION, PAPER_TS
from lae_jax.plant.rig import U_MAX as PAPER_U_MAX
from lae_jax.plant.rig import paper_rig

#: Effects :func:`hidden_case` can hide.
EFFECTS = ("none", *ef.VOCABULARY)

# -- the rig: the paper-like axis (lae_jax.plant.rig), paper encoder ------------------------------
_RIG = paper_rig()
MASS = float(_RIG.mass)  # kg
FORCE_CONSTANT = float(_RIG.force_constant)  # N/V
VISCOUS = float(_RIG.back_emf) + float(_RIG.viscous)  # N s/m: the back-EMF lumped into viscous friction
COULOMB = float(_RIG.coulomb)  # N
U_MAX = PAPER_U_MAX  # V, never reached by the references below
SUBSTEPS = 4  # plant sub-steps per Ts (100 us each)
# PD position loop u = kp*kv*(x_ref - x) - kv*v.  Closed-loop characteristic polynomial
# m s^2 + (Fv + Kf kv) s + Kf kv kp: natural frequency 8 Hz, damping 0.9.  Its crossover is
# 14 Hz with 75 deg phase margin; with the largest hidden delay (10 Ts = 4 ms) plus the 1.5 Ts lag
# of the velocity estimate the margins are still 51 deg and a gain margin of 3.7, so every case is
# well damped and stable.
KP = 30.0  # 1/s
KV = 215.0  # V s/m
#: Force noise: white Gaussian, per period, about 1 % of the RMS drive force (~1.3-2 N) of the
#: references below.
NOISE_SIGMA = 0.015  # N

#: The synthetic nominal model is exact but for the hidden effect, yet its fits trade a few tenths of
#: a per cent between the viscous and the friction terms: a nominal parameter is named as a cause
#: beyond 2 % (``parameter_tolerance`` of :func:`lae_jax.diagnosis.diagnose`).  The smallest hidden
#: change of a nominal parameter (5 % of the drive force) is several times that.
PARAMETER_TOLERANCE = 0.02

# -- the reference x_ref ---------------------------------------------------------------------
PEAK_SPEED = (0.06, 0.10)  # m/s, peak of |dx_ref/dt|
BASE_HZ = (0.2, 0.3)  # the dominant sine: 2-3 reversals in 8 s, travel 5-12 cm (median 8)
EXTRA_HZ = (0.4, 2.0)  # further sines (N_EXTRA of them), velocity share VELOCITY_SHARE each
N_EXTRA = 3
VELOCITY_SHARE = (0.05, 0.25)
START_DWELL_S = 0.3  # rest at the start (the rig starts at rest on the reference)
EVENTS_PER_S = 3 / 8.0  # dwells (full stop) and slow segments (crawls)
EVENT_WIDTH_S = (0.4, 0.9)
EVENT_RAMP_S = 0.1
SLOW_DEPTH = (0.90, 0.98)  # crawl at 2-10 % of the speed: through the Stribeck range

# -- hidden-effect ranges ----------------------------------------------------------------------
FRACTION = (0.05, 0.30)  # target RMS(effect force) / RMS(drive force), drawn uniformly
STRIBECK_VELOCITY = (2e-3, 10e-3)  # m/s, where the rig actually moves slowly
COGGING_PERIOD = (5e-3, 20e-3)  # m
CYCLIC_PERIOD = (10e-3, 40e-3)  # m; the references travel several such periods
MAX_DELAY_PERIODS = 10  # the delay is searched in [0, 10 Ts]
DISTURBANCE_HZ = (1.0, 20.0)
DISTURBANCE_MIX = (0.3, 1.0)  # relative weights of bias (random sign) and sine amplitude
MASS_SIGN_LIMIT = 0.6  # |delta| of the mass below this
FRACTION_RTOL = 0.02  # scaling stops within 2 % of the target fraction
SCALING_STEPS = 8
DELAY_BISECTIONS = 12

#: A trial strength per effect (the first simulation; it is rescaled from there).
TRIAL = {"coulomb": 0.3, "viscous": 5.0, "mass": 0.2, "offset": 0.3, "stribeck": 0.5, "cogging": 0.3,
         "encoder_cyclic": 1e-4, "input_disturbance": 0.2, "position_force": 0.3}


class HiddenCase(NamedTuple):
    """A synthetic log, its nominal model (the hidden effect left out) and the truth.

    Attributes
    ----------
    log : lae_jax.io.logs.Log
        ``t``, ``x`` (measured, on the grid), ``u`` (logged), ``x_ref``; ``v_ref`` None.
    model : dict
        Nominal model-file tables (passes :func:`lae_jax.io.model_file.check_model`).
    truth : lae_jax.plant.effects.RigModel
        The model that generated the data.
    effect : str
        The hidden effect, or ``"none"``.
    params : dict
        The hidden effect's true parameters, named as in the model file.
    fraction : float
        Achieved RMS of the effect's force over RMS of ``force_constant * u``.
    """

    log: Log
    model: dict
    truth: object
    effect: str
    params: dict
    fraction: float


def nominal_tables(coulomb=COULOMB) -> dict:
    """Model-file tables of the rig without any hidden effect.

    Parameters
    ----------
    coulomb : float
        Coulomb friction in N (0 when Coulomb friction is the hidden effect).

    Returns
    -------
    dict
    """
    return {"plant": {"mass": MASS, "force_constant": FORCE_CONSTANT, "viscous": VISCOUS, "coulomb": coulomb,
                      "offset": 0.0},
            "encoder": {"resolution": PAPER_RESOLUTION}, "sampling": {"Ts": PAPER_TS},
            "controller": {"kind": "pd_position", "kp": KP, "kv": KV, "u_max": U_MAX}}


def reference_profile(rng: np.random.Generator, t) -> np.ndarray:
    """A smooth random position reference: a few sines, time-warped to dwell and crawl.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the draws.
    t : array [T]
        Uniform times from 0 in s.

    Returns
    -------
    numpy.ndarray [T]
        ``x_ref`` in m, at rest for the first :data:`START_DWELL_S`, peak speed in
        :data:`PEAK_SPEED`.
    """
    t = np.asarray(t, dtype=float)
    duration = float(t[-1]) if t.size > 1 else 1.0
    f = np.r_[rng.uniform(*BASE_HZ), rng.uniform(*EXTRA_HZ, N_EXTRA)]
    weight = np.r_[1.0, rng.uniform(*VELOCITY_SHARE, N_EXTRA)] * f[0] / f  # position weights
    phase = rng.uniform(0, 2 * math.pi, f.size)

    def ramp(s):  # smoothstep from 0 to 1 on [0, 1]
        s = np.clip(s, 0.0, 1.0)
        return s * s * (3 - 2 * s)

    gate = ramp((t - START_DWELL_S) / EVENT_RAMP_S)
    n_events = max(1, round(EVENTS_PER_S * duration))
    # one event per equal stratum of the record, so that the held-out block (the last 30 %) gets
    # one too; the last is a crawl, so that low-speed friction shows in the held-out block
    edges = np.linspace(START_DWELL_S + 0.7, max(duration - 0.5, START_DWELL_S + 0.8), n_events + 1)
    centres = rng.uniform(edges[:-1], edges[1:])
    widths = rng.uniform(*EVENT_WIDTH_S, n_events)
    depths = np.where(rng.uniform(size=n_events) < 0.5, 1.0, rng.uniform(*SLOW_DEPTH, n_events))
    depths[-1] = rng.uniform(*SLOW_DEPTH)
    for c, w, d in zip(centres, widths, depths):
        window = ramp((t - (c - w / 2)) / EVENT_RAMP_S) * ramp(((c + w / 2) - t) / EVENT_RAMP_S)
        gate = gate * (1 - d * window)
    dt = np.diff(t, prepend=t[0])
    tau = np.cumsum(0.5 * (gate + np.r_[gate[0], gate[:-1]]) * dt)
    x = np.sum(weight[:, None] * np.sin(2 * math.pi * f[:, None] * tau[None, :] + phase[:, None]), axis=0)
    speed = np.max(np.abs(np.gradient(x, t))) if t.size > 1 else 1.0
    return x * rng.uniform(*PEAK_SPEED) / speed


def effect_force(effect: str, trace, truth, nominal) -> np.ndarray:
    """The force a hidden effect adds along a simulated trajectory (N per sample).

    Parameters
    ----------
    effect : str
        A name of :data:`EFFECTS`.
    trace : lae_jax.plant.rigsim.RigTrace
        The simulation of ``truth``.
    truth, nominal : lae_jax.plant.effects.RigModel
        With and without the effect.

    Returns
    -------
    numpy.ndarray [T]
        coulomb, stribeck: the friction the truth adds over the nominal (hard sign, 0 at rest);
        viscous: ``dFv * v``; offset: the offset; cogging, position_force: that force; mass:
        ``dm * a``; encoder_cyclic: the apparent force ``m (e''(x) v^2 + e'(x) a)`` of the
        cyclic error along the true path; input_delay: ``Kf (u_plant - u)``;
        input_disturbance: ``Kf * disturbance(t)``; none: zeros.
    """
    x, v, a = (np.asarray(getattr(trace, k), dtype=float) for k in ("x", "v", "a"))
    if effect == "none":
        return np.zeros_like(x)
    if effect in ("coulomb", "stribeck"):
        return np.asarray(ef.friction_force(v, truth) - ef.friction_force(v, nominal), dtype=float)
    if effect == "viscous":
        return (float(truth.viscous) - float(nominal.viscous)) * v
    if effect == "offset":
        return np.full_like(x, float(truth.offset))
    if effect == "cogging":
        return np.asarray(ef.periodic(x, truth.cogging), dtype=float)
    if effect == "position_force":
        return np.asarray(ef.position_force(x, truth.position_force), dtype=float)
    if effect == "mass":
        return (float(truth.mass) - float(nominal.mass)) * a
    if effect == "encoder_cyclic":
        p = truth.encoder_cyclic
        k = 2 * math.pi / float(p.period)
        arg = k * x + float(p.phase)
        de, d2e = float(p.amplitude) * k * np.cos(arg), -float(p.amplitude) * k * k * np.sin(arg)
        return float(truth.mass) * (d2e * v * v + de * a)
    kf = float(truth.force_constant)
    if effect == "input_delay":
        return kf * (np.asarray(trace.u_plant, dtype=float) - np.asarray(trace.u, dtype=float))
    if effect == "input_disturbance":
        return kf * np.asarray(ef.disturbance(np.asarray(trace.t), truth.input_disturbance), dtype=float)
    raise ValueError(f"unknown effect {effect!r}; expected one of {EFFECTS}")


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _shape(effect, rng, x_ref):
    """The effect's parameters other than its strength, drawn once (``x_ref``: the reference)."""
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    if effect == "position_force":
        # each degree an equal share of the force on average; unit RMS over the range, so that
        # the strength is the RMS (:func:`lae_jax.plant.effects.position_force_rms`); the range is
        # the reference's, the whole travel, on which the diagnosis defines the series
        k = np.arange(1, ef.POSITION_DEGREE + 1)
        c = rng.standard_normal(k.size) * np.sqrt(2 * k + 1)
        lo, hi = float(np.min(x_ref)), float(np.max(x_ref))
        return {"direction": c / ef.position_force_rms(ef.PositionForce(ef.Legendre(*c))), "center": 0.5 * (lo + hi),
                "half_range": 0.5 * (hi - lo)}
    if effect == "stribeck":
        return {"velocity": rng.uniform(*STRIBECK_VELOCITY)}
    if effect in ("cogging", "encoder_cyclic"):
        lo, hi = COGGING_PERIOD if effect == "cogging" else CYCLIC_PERIOD
        return {"period": rng.uniform(lo, hi), "phase": rng.uniform(0, 2 * math.pi)}
    if effect == "input_disturbance":
        return {"bias": sign * rng.uniform(*DISTURBANCE_MIX), "amplitude": rng.uniform(*DISTURBANCE_MIX),
                "frequency": rng.uniform(*DISTURBANCE_HZ), "phase": rng.uniform(0, 2 * math.pi)}
    return {"sign": sign}


def _truth(effect, base, shape, s):
    """The truth at strength ``s`` and the effect's parameters in model-file names."""
    if effect == "coulomb":
        return base._replace(coulomb=s), {"coulomb": s}
    if effect == "viscous":
        val = VISCOUS + shape["sign"] * s
        return base._replace(viscous=val), {"viscous": val}
    if effect == "mass":
        val = MASS * (1 + shape["sign"] * s)
        return base._replace(mass=val), {"mass": val}
    if effect == "offset":
        val = shape["sign"] * s
        return base._replace(offset=val), {"offset": val}
    if effect == "stribeck":
        st = ef.Stribeck(COULOMB + s, shape["velocity"])
        return base._replace(stribeck=st), {"static": st.static, "velocity": st.velocity}
    if effect in ("cogging", "encoder_cyclic"):
        p = ef.Periodic(s, shape["period"], shape["phase"])
        return base._replace(**{effect: p}), p._asdict()
    if effect == "input_delay":
        return base._replace(input_delay=s), {"delay": s}
    if effect == "position_force":
        p = ef.position_force_params(tuple(s * shape["direction"]), shape["center"], shape["half_range"])
        return base._replace(position_force=p), ef.position_force_summary(p)
    d = ef.Disturbance(s * shape["bias"], s * shape["amplitude"], shape["frequency"], shape["phase"])
    return base._replace(input_disturbance=d), {k: getattr(d, k) for k in ("bias", "amplitude", "frequency", "phase")}


def _limit(effect, shape):
    """Largest strength allowed (keeps the truth physical)."""
    if effect == "mass":
        return MASS_SIGN_LIMIT if shape["sign"] < 0 else 10.0
    if effect == "viscous" and shape["sign"] < 0:
        return VISCOUS * 0.9
    if effect == "encoder_cyclic":
        return 0.8 * shape["period"] / (2 * math.pi)  # 2 pi A / P < 1: a monotonic measurement
    if effect == "input_delay":
        return MAX_DELAY_PERIODS * PAPER_TS
    return math.inf


def hidden_case(seed: int, effect: str, duration_s: float = 8.0, fraction: float | None = None) -> HiddenCase:
    """Simulate the rig with one hidden effect.

    Parameters
    ----------
    seed : int
        Fixes the reference, the noise and the effect's parameters (same seed, same arrays).
    effect : str
        One of :data:`lae_jax.plant.effects.VOCABULARY`, or ``"none"``.
    duration_s : float
        Length of the log in s, > 0.5.
    fraction : float, optional
        Target RMS(effect force) / RMS(drive force) in :data:`FRACTION` instead of the drawn one
        (the effect's other parameters are drawn as without it).

    Returns
    -------
    HiddenCase
        With the achieved fraction in :data:`FRACTION` (0 for ``"none"``).
    """
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; expected one of {EFFECTS}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0.5):
        raise ValueError(f"duration_s must be a finite number > 0.5 s, got {duration_s!r}")
    if fraction is not None and not (isinstance(fraction, (int, float)) and FRACTION[0] <= fraction <= FRACTION[1]):
        raise ValueError(f"fraction must be a number in {FRACTION}, got {fraction!r}")
    effect_rng = np.random.default_rng([int(seed), EFFECTS.index(effect)])
    t, x_ref, noise = seed_signals(seed, duration_s)
    spec = rs.sim_spec(PAPER_TS, PAPER_RESOLUTION, SUBSTEPS, U_MAX)
    ctrl = rs.PDPosition(KP, KV)
    tables = nominal_tables(0.0 if effect == "coulomb" else COULOMB)
    nominal = rig_model(check_model(tables))

    def run(s):
        truth, params = _truth(effect, nominal, shape, s) if effect != "none" else (nominal, {})
        trace = rs.simulate_closed_loop(truth, ctrl, spec, x_ref, noise)
        drive = _rms(FORCE_CONSTANT * np.asarray(trace.u))
        return truth, params, trace, _rms(effect_force(effect, trace, truth, nominal)) / drive

    if effect == "none":
        truth, params, trace, frac = run(0.0)
    else:
        target = effect_rng.uniform(*FRACTION)  # drawn even when given, so the shape is the same draw
        target = target if fraction is None else float(fraction)
        shape = _shape(effect, effect_rng, x_ref)
        truth, params, trace, frac = _scale(run, effect, shape, target, effect_rng)
    log = Log(t, np.asarray(trace.x_m), np.asarray(trace.u), None, x_ref, PAPER_TS,
              {"synthetic": True, "effect": effect, "seed": int(seed)})
    return HiddenCase(log, tables, truth, effect, {k: float(v) for k, v in params.items()}, float(frac))


def seed_signals(seed: int, duration_s: float = 8.0):
    """The times, reference and force noise of a seed (the same for every effect).

    Parameters
    ----------
    seed : int
        Non-negative.
    duration_s : float
        Length in s.

    Returns
    -------
    tuple of numpy.ndarray [T]
        ``(t, x_ref, noise)``.
    """
    ref_seq, noise_seq = np.random.SeedSequence(int(seed)).spawn(2)
    T = round(duration_s / PAPER_TS)
    t = np.arange(T) * PAPER_TS
    x_ref = reference_profile(np.random.default_rng(ref_seq), t)
    return t, x_ref, NOISE_SIGMA * np.random.default_rng(noise_seq).standard_normal(T)


def case_with_truth(seed: int, effect: str, truth: ef.RigModel, duration_s: float = 8.0) -> HiddenCase:
    """Simulate a given truth on a seed's reference and noise; the nominal model lacks ``effect``.

    For a truth outside the drawn ranges (a cogging period longer than the travel, a strong
    Stribeck hump): everything but ``effect`` must be the nominal model's.

    Parameters
    ----------
    seed : int
        Fixes the reference and the noise (:func:`seed_signals`).
    effect : str
        The effect ``truth`` adds, a name of :data:`lae_jax.plant.effects.VOCABULARY`.
    truth : RigModel
    duration_s : float
        Length in s.

    Returns
    -------
    HiddenCase
        ``params`` as :data:`lae_jax.diagnosis.search.EFFECT_PARAMS` reports the effect (flat
        floats); ``fraction`` as :func:`hidden_case` measures it.
    """
    if effect not in ef.VOCABULARY:
        raise ValueError(f"unknown effect {effect!r}; expected one of {ef.VOCABULARY}")
    from lae_jax.diagnosis.search import EFFECT_PARAMS

    t, x_ref, noise = seed_signals(seed, duration_s)
    tables = nominal_tables(0.0 if effect == "coulomb" else COULOMB)
    nominal = rig_model(check_model(tables))
    trace = rs.simulate_closed_loop(truth, rs.PDPosition(KP, KV), rs.sim_spec(PAPER_TS, PAPER_RESOLUTION, SUBSTEPS, U_MAX),
                                    x_ref, noise)
    frac = _rms(effect_force(effect, trace, truth, nominal)) / _rms(FORCE_CONSTANT * np.asarray(trace.u))
    log = Log(t, np.asarray(trace.x_m), np.asarray(trace.u), None, x_ref, PAPER_TS,
              {"synthetic": True, "effect": effect, "seed": int(seed)})
    return HiddenCase(log, tables, truth, effect, EFFECT_PARAMS[effect](truth), float(frac))


def _scale(run, effect, shape, target, rng):
    """Strength whose fraction hits ``target``: linear rescaling, or bisection for the delay.

    The delay's force ``Kf (u_plant - u)`` saturates beyond about one period (the difference of
    the quantisation-driven jitter of u and its delayed copy) near 0.12-0.15 of the drive, and is
    not monotonic there; bisection keeps ``f(lo) < target < f(hi)`` and so still ends on a
    crossing.  A target above the fraction at the largest delay is redrawn below it.  The linear
    rescaling stops within :data:`FRACTION_RTOL` of the target; should it end outside
    :data:`FRACTION` (stick-slip makes the fraction non-linear) it aims at the middle of the range,
    and the in-range result closest to the target is kept.
    """
    limit = _limit(effect, shape)
    if effect == "input_delay":
        lo, hi = 0.0, limit
        best = run(hi)
        if best[3] < target:
            target = rng.uniform(FRACTION[0], best[3])
        for _ in range(DELAY_BISECTIONS):
            mid = 0.5 * (lo + hi)
            res = run(mid)
            if abs(res[3] - target) < abs(best[3] - target):
                best = res
            if abs(res[3] / target - 1) < FRACTION_RTOL:
                break
            lo, hi = (mid, hi) if res[3] < target else (lo, mid)
        result = best
    else:
        s, tried, inside = min(TRIAL[effect], 0.5 * limit), [], []
        for aim in (target, 0.5 * (FRACTION[0] + FRACTION[1])):  # then the middle of the range
            for _ in range(SCALING_STEPS):
                tried.append(run(s))
                if abs(tried[-1][3] / aim - 1) < FRACTION_RTOL:
                    break
                s = min(s * aim / tried[-1][3], 0.99 * limit)
            inside = [r for r in tried if FRACTION[0] <= r[3] <= FRACTION[1]]
            if inside:
                break
        result = min(inside or tried, key=lambda r: abs(r[3] - target))
    if not FRACTION[0] <= result[3] <= FRACTION[1]:
        raise RuntimeError(f"{effect}: could not reach a force fraction in {FRACTION} (got {result[3]:.3g})")
    return result


def write_case(case: HiddenCase, out_dir):
    """Write a case's log (``.npz``: t, x, u, x_ref) and nominal model (``.toml``), atomically.

    Parameters
    ----------
    case : HiddenCase
        From :func:`hidden_case`.
    out_dir : str or Path
        Folder (created); files are named ``{effect}-{seed}.npz`` and ``.toml``.

    Returns
    -------
    tuple of Path
        ``(log_path, model_path)``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"{case.effect}-{case.log.meta.get('seed', 0)}"
    log_path, model_path = out_dir / f"{stem}.npz", out_dir / f"{stem}.toml"
    fd, tmp = tempfile.mkstemp(prefix=f".{log_path.name}.", suffix=".tmp", dir=out_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, t=case.log.t, x=case.log.x, u=case.log.u, x_ref=case.log.x_ref)
        os.replace(tmp, log_path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    write_model(model_path, case.model)
    return log_path, model_path
