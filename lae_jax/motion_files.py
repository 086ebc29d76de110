"""The user's own trajectories as training and held-out motion (docs/tuning.md, "Your own motion").

A log (:mod:`lae_jax.io.logs`) gives its reference, ``v_ref`` or ``x_ref``, at the sampling
instants.  The truth the estimates are scored against is that reference interpolated to the
sub-step grid by a cubic spline (C2: ``x``, ``v``, ``a`` are the spline, its derivative and its
second derivative, or, from ``v_ref``, its integral, itself and its derivative, so they are
consistent by construction), or the closed loop of a rig model driven by it
(:func:`closed_loop_truth`).  The measured ``x`` is never a truth: it holds the quantisation and
the controller's errors.  ``v_ref`` is preferred when a log has both, as it is differentiated once
fewer (a reference written with six digits gives a 4e3x noisier acceleration through ``x_ref``).

Each log is cut into windows of ``duration_s``: the first ``train_fraction`` of its samples gives
training windows, the rest held-out windows, so no held-out window shares an instant with a
training one; windows whose reference moves less than one count per period are left out (and
counted).  Every window gets its own encoder phase, uniform in ``[0, R)``.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.io.logs import Log, read_log
from lae_jax.params import EncoderSpec
from lae_jax.profiles import Trajectory
from lae_jax.validation import check_finite_array, check_positive

TS_RTOL = 1e-9  # a log's time step must equal the spec's Ts to this relative tolerance
TRUTHS = ("reference", "closed_loop")
MEASURED_X_REFUSAL = ("measured x holds the quantisation and the controller's errors, so it cannot be the "
                      "truth the estimates are scored against; log the reference")


class MotionWindows(NamedTuple):
    """Training and held-out windows of the user's logs, on the sub-step grid.

    Attributes
    ----------
    train, held_out : lae_jax.profiles.Trajectory
        ``t`` [T] (from 0) and ``x``, ``v``, ``a`` [T, B], ``T = n_periods*substeps + 1``.
    train_offsets, held_out_offsets : array [B]
        Encoder phases in m, uniform in ``[0, R)``.
    n_periods : int
        Sampling periods per window.
    windows : list of dict
        One entry per window: ``log``, ``part`` (``"train"`` or ``"held_out"``), ``start_s``,
        ``column`` (the reference it comes from), in the order of the batches.
    logs : list of dict
        Per log: ``name``, ``column``, ``duration_s``, ``split_s``, ``peak_speed``, windows kept and
        ``still_windows`` (left out: the reference moves less than one count per period).
    """

    train: Trajectory
    held_out: Trajectory
    train_offsets: object
    held_out_offsets: object
    n_periods: int
    windows: list
    logs: list


def _name(log, i):
    return Path(log).name if isinstance(log, (str, Path)) else f"log[{i}]"


def reference_spline(log: Log, name: str = "log"):
    """The log's reference as a cubic spline of position, and the column it comes from.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
        A log with ``v_ref`` or ``x_ref``.
    name : str
        Used in messages.

    Returns
    -------
    tuple
        ``(position, column)``: a ``scipy.interpolate.PPoly`` of the position in m over the log's
        time (its derivatives are the velocity and acceleration) and ``"v_ref"`` or ``"x_ref"``.

    Raises
    ------
    ValueError
        If the log has neither ``v_ref`` nor ``x_ref``.
    """
    from scipy.interpolate import CubicSpline

    t = np.asarray(log.t, float)
    if log.v_ref is not None:
        check_finite_array(f"{name}: v_ref", log.v_ref)
        velocity = CubicSpline(t, np.asarray(log.v_ref, float))
        x0 = float(np.asarray(log.x_ref if log.x_ref is not None else log.x, float)[0])
        position = velocity.antiderivative()
        position.c[-1] += x0  # the integral starts where the axis (or its position reference) starts
        return position, "v_ref"
    if log.x_ref is not None:
        check_finite_array(f"{name}: x_ref", log.x_ref)
        return CubicSpline(t, np.asarray(log.x_ref, float)), "x_ref"
    raise ValueError(f"{name}: the log has no x_ref or v_ref column; {MEASURED_X_REFUSAL}")


def _check_step(log: Log, spec: EncoderSpec, name: str) -> None:
    if abs(log.Ts - spec.Ts) > TS_RTOL * spec.Ts:
        raise ValueError(f"{name}: the log's time step {log.Ts!r} s differs from the spec's Ts = {spec.Ts!r} s "
                         f"(relative {abs(log.Ts - spec.Ts) / spec.Ts:.3g}, allowed {TS_RTOL:g}); resample the log "
                         "or use a model with its sampling period")


def motion_from_logs(logs, spec: EncoderSpec, duration_s: float, key, train_fraction: float = 0.7,
                     resolution_check: bool = False) -> MotionWindows:
    """Cut the reference of each log into training and held-out windows with random encoder phases.

    Parameters
    ----------
    logs : sequence of str, Path or lae_jax.io.logs.Log
        Logs (paths are read with :func:`lae_jax.io.logs.read_log`, whose errors cover NaN,
        non-uniform time and unknown formats).
    spec : EncoderSpec
        Encoder and sampling; every log's time step must equal ``spec.Ts`` (relative 1e-9).
    duration_s : float
        Window length in s, > 0, at least 200 sampling periods.
    key : jax.Array
        PRNG key of the encoder phases.
    train_fraction : float
        Share of each log, from its start, that gives training windows (the rest: held-out), in
        [0, 1); 0: every window is held out (an evaluation, ``train`` is an empty batch).
    resolution_check : bool
        Also require the measured positions on the encoder grid of ``spec``.

    Returns
    -------
    MotionWindows

    Raises
    ------
    ValueError
        A log without a reference, with another time step, too short for one training and one
        held-out window, or whose reference does not move one count per period anywhere in a part.
    """
    check_positive("duration_s", duration_s, "s")
    if not 0.0 <= float(train_fraction) < 1.0:
        raise ValueError(f"train_fraction must be in [0, 1), got {train_fraction!r}")
    needed = ("held_out",) if float(train_fraction) == 0.0 else ("train", "held_out")
    logs = list(logs) if not isinstance(logs, (str, Path, Log)) else [logs]
    if not logs:
        raise ValueError("logs must name at least one motion file")
    n_periods = int(round(duration_s / spec.Ts))
    if n_periods < 200:
        raise ValueError(f"duration_s = {duration_s!r} s is {n_periods} sampling periods of {spec.Ts!r} s; "
                         "a window needs at least 200")
    S, h, R = spec.substeps, spec.substep_period, spec.resolution
    still = R / spec.Ts  # one count per period
    local = np.arange(n_periods * S + 1) * h
    parts = {"train": [], "held_out": []}
    windows, summary = [], []
    for i, item in enumerate(logs):
        name = _name(item, i)
        log = item if isinstance(item, Log) else read_log(item, resolution=R if resolution_check else None)
        position, column = reference_spline(log, name)
        _check_step(log, spec, name)
        t0 = float(log.t[0])
        k_total = int(np.floor((float(log.t[-1]) - t0) / spec.Ts + 1e-6))  # periods in the log
        k_split = int(np.floor(train_fraction * k_total))
        # training windows end at or before k_split; held-out windows start after it
        spans = {"train": (0, k_split), "held_out": (k_split + 1 if k_split else 0, k_total)}
        counts = {p: (b - a) // n_periods for p, (a, b) in spans.items()}
        if len(needed) == 1 and counts["held_out"] < 1:
            raise ValueError(
                f"{name}: too little motion for one window of duration_s = {duration_s!r} s: the log lasts "
                f"{k_total * spec.Ts:.6g} s; give a longer log or a shorter --duration")
        if min(counts[p] for p in needed) < 1:
            need = (n_periods + 1) * spec.Ts / min(train_fraction, 1 - train_fraction)
            raise ValueError(
                f"{name}: too little motion for one window of duration_s = {duration_s!r} s in each part: the log "
                f"lasts {k_total * spec.Ts:.6g} s, its first {train_fraction:g} gives {counts['train']} training "
                f"and the rest {counts['held_out']} held-out windows; give a log of at least {need:.3g} s or a "
                "shorter --duration")
        kept = {"train": 0, "held_out": 0}
        dropped = 0
        peak = 0.0
        for part, (a, _) in spans.items():
            for w in range(counts[part]):
                start = a + w * n_periods
                tt = t0 + start * spec.Ts + local
                tt[-1] = min(tt[-1], float(log.t[-1]))  # rounding past the last sample
                v = position(tt, 1)
                top = float(np.max(np.abs(v)))
                peak = max(peak, top)
                if top < still:
                    dropped += 1
                    continue
                parts[part].append((position(tt), v, position(tt, 2)))
                windows.append({"log": name, "part": part, "start_s": start * spec.Ts, "column": column})
                kept[part] += 1
        for part in needed:
            if kept[part] == 0:
                raise ValueError(
                    f"{name}: too little motion in the {part} part: the {column} reference moves less than one "
                    f"count per period ({still:.3g} m/s) in each of its {counts[part]} window(s) of "
                    f"{duration_s!r} s (peak |v| of the log's windows {peak:.3g} m/s)")
        summary.append({"name": name, "column": column, "duration_s": k_total * spec.Ts,
                        "split_s": k_split * spec.Ts, "peak_speed": peak, "train_windows": kept["train"],
                        "held_out_windows": kept["held_out"], "still_windows": dropped})
    windows = [w for w in windows if w["part"] == "train"] + [w for w in windows if w["part"] == "held_out"]
    dtype = jnp.result_type(float)
    t = jnp.asarray(local, dtype)

    def batch(rows):
        if not rows:  # an evaluation's empty training part
            return Trajectory(t, *(jnp.zeros((t.shape[0], 0), dtype) for _ in range(3)))
        x, v, a = (jnp.asarray(np.stack([r[j] for r in rows], axis=1), dtype) for j in range(3))
        return Trajectory(t, x, v, a)

    k_train, k_held = jax.random.split(key)
    train, held = batch(parts["train"]), batch(parts["held_out"])
    return MotionWindows(
        train, held,
        jax.random.uniform(k_train, (train.x.shape[1],), dtype, maxval=R),
        jax.random.uniform(k_held, (held.x.shape[1],), dtype, maxval=R),
        n_periods, windows, summary,
    )


def closed_loop_truth(reference: Trajectory, offsets, plant, controller, spec: EncoderSpec, estimator=None,
                      config=None) -> Trajectory:
    """The true motion of a rig model in its closed loop driven by each reference window.

    The loop (:func:`lae_jax.control.loop.closed_loop`) runs the rig with ``controller`` and the
    given estimator (default: the paper's LAE and thresholds) from rest at the window's first
    reference position, with the window's encoder phase; the reference velocity, acceleration and
    (for the PD position law) position are read at the sampling instants.  The plant is then
    integrated again over the same applied voltages to give its path on every sub-step, so the
    truth is the simulated plant's own motion.  Its velocity is piecewise linear on the sub-steps
    (the kernel's trapezoidal position update), so the acceleration at a sub-step boundary is the
    mean of the two adjacent sub-steps' accelerations (one-sided at the ends).

    Parameters
    ----------
    reference : lae_jax.profiles.Trajectory
        Reference windows on the sub-step grid, ``[T, B]`` (:attr:`MotionWindows.train` or
        ``held_out``).
    offsets : array [B]
        Encoder phases in m.
    plant : lae_jax.plant.effects.RigModel
        The rig model.
    controller : lae_jax.control.law.PIVelocity or PDPosition
        Its controller.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : lae_jax.control.loop.EstimatorGains, optional
        Default: the paper's LAE gains and switching thresholds.
    config : lae_jax.control.loop.LoopConfig, optional
        Loop choices (default: the paper loop's).

    Returns
    -------
    lae_jax.profiles.Trajectory
        ``x``, ``v``, ``a`` of the simulated plant, ``[T, B]`` on the same grid.
    """
    from lae_jax.constants import PAPER_WB_HZ, PAPER_ZETA
    from lae_jax.control.loop import EstimatorGains, LoopConfig
    from lae_jax.estimators.gains import lae_gains

    if estimator is None:
        estimator = EstimatorGains(lae_gains(PAPER_WB_HZ, PAPER_ZETA, spec.Ts))
    config = LoopConfig() if config is None else config
    x = jnp.asarray(reference.x)
    if x.ndim != 2 or (x.shape[0] - 1) % spec.substeps:
        raise ValueError(f"reference must be [n_periods*substeps + 1, B] on the sub-step grid, got {x.shape}")
    offsets = jnp.asarray(offsets, x.dtype)
    if offsets.shape != (x.shape[1],):
        raise ValueError(f"offsets must have shape ({x.shape[1]},), one per window, got {offsets.shape}")
    path_x, path_v = _closed_loop_paths(x, jnp.asarray(reference.v, x.dtype), jnp.asarray(reference.a, x.dtype),
                                        offsets, plant, controller, estimator, spec, config)
    h = spec.substep_period
    dv = jnp.diff(path_v, axis=0) / h  # each sub-step's acceleration
    a = jnp.concatenate([dv[:1], 0.5 * (dv[1:] + dv[:-1]), dv[-1:]])
    return Trajectory(jnp.asarray(reference.t), path_x, path_v, a)


def _closed_loop_paths(x, v, a, offsets, plant, controller, estimator, spec, config):
    from lae_jax.control.loop import closed_loop
    from lae_jax.plant.axis import plant_init, plant_period

    S = spec.substeps
    opts = config.plant

    def one(xw, vw, aw, offset):
        res = closed_loop(vw[:-1:S], aw[:-1:S], plant, controller, estimator, spec, config=config, x0=xw[0],
                          offset=offset, x_ref=xw[:-1:S])

        def period(state, u):
            nxt, path = plant_period(state, u, plant, spec, options=opts)
            return nxt, (path.x[:-1], path.v[:-1])

        end, (px, pv) = jax.lax.scan(period, plant_init(xw[0], xw.dtype), res.u_applied)
        px = jnp.concatenate([px.reshape(-1), end.x[None]])
        pv = jnp.concatenate([pv.reshape(-1), end.v[None]])
        return px, pv

    return jax.vmap(one, in_axes=(1, 1, 1, 0), out_axes=1)(x, v, a, offsets)


class MotionSets(NamedTuple):
    """Estimation sets of the user's windows, with what they came from.

    Attributes
    ----------
    train, held_out : lae_jax.estimation_set.EstimationSet
        The hard encoder readings of the training and held-out windows, with their truth
        (``train`` None for an evaluation, ``train_fraction = 0``).
    info : dict
        ``truth``, ``duration_s``, ``train_fraction``, ``logs`` and ``windows`` (see
        :class:`MotionWindows`), for the report.
    """

    train: object
    held_out: object
    info: dict


def motion_sets(logs, spec: EncoderSpec, duration_s: float, key, truth: str = "reference",
                train_fraction: float = 0.7, plant=None, controller=None, config=None) -> MotionSets:
    """Training and held-out estimation sets from the user's logs.

    Parameters
    ----------
    logs : sequence of str, Path or lae_jax.io.logs.Log
        Motion files (see :func:`motion_from_logs`).
    spec : EncoderSpec
        Encoder and sampling.
    duration_s : float
        Window length in s.
    key : jax.Array
        PRNG key of the encoder phases.
    truth : {"reference", "closed_loop"}
        The reference itself, or the motion of ``plant`` in its closed loop driven by it
        (:func:`closed_loop_truth`).
    train_fraction : float
        Share of each log that gives training windows; 0: every window held out (``train`` None).
    plant, controller, config
        The rig model, its controller and loop choices, for ``truth = "closed_loop"``.

    Returns
    -------
    MotionSets
    """
    from lae_jax.estimation_set import estimation_set_from_motion

    if truth not in TRUTHS:
        raise ValueError(f"truth must be one of {TRUTHS}, got {truth!r}")
    if truth == "closed_loop" and (plant is None or controller is None):
        raise ValueError("truth = 'closed_loop' needs the rig model (plant) and its controller")
    mw = motion_from_logs(logs, spec, duration_s, key, train_fraction)
    sets = []
    for motion, offsets in ((mw.train, mw.train_offsets), (mw.held_out, mw.held_out_offsets)):
        if motion.x.shape[1] == 0:  # train_fraction = 0: nothing to train on
            sets.append(None)
            continue
        if truth == "closed_loop":
            motion = closed_loop_truth(motion, offsets, plant, controller, spec, config=config)
        sets.append(estimation_set_from_motion(motion, offsets, spec))
    info = {"truth": truth, "duration_s": float(duration_s), "train_fraction": float(train_fraction),
            "logs": mw.logs, "windows": mw.windows}
    return MotionSets(sets[0], sets[1], info)
