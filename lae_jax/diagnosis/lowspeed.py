"""Low-speed evidence: sticks and break-away forces, and the Stribeck hump fitted where it acts.

The force residual (:mod:`lae_jax.diagnosis.identify`) leaves out the slow and stuck samples:
around a stop the friction force is whatever stiction holds, not a function of the estimated
speed.  Yet that is where a Stribeck hump lives (it fades within a few ``vs`` of rest).  This
module looks there instead, in the position domain:

- :func:`stick_events`: intervals where the measured position does not change, their durations
  and the force that broke each one away (``Kf u - M a`` as the motion begins), beside the
  model's static level ``sign * max(static, coulomb) + offset``;
- :func:`reversal_windows`: windows around every slow-down (reversals, stops, starts, crawls),
  from :data:`MARGIN_S` before the speed falls below a few ``vs`` to :data:`MARGIN_S` after it
  is back;
- :func:`reversal_error`: open-loop re-simulation of each window from the measured state at its
  start, driven by the logged u, and the RMS position error per window;
- :func:`fit_stribeck_lowspeed`: the hump's static level and velocity on a grid (``vs`` from the
  encoder's speed resolution to half the top speed, the static level from the break-away forces),
  chosen by the re-simulation error of the training windows and checked on the held-out ones;
  :func:`stribeck_candidate` gives the rig and the held-out errors per window, which
  :func:`window_ratio` compares by a bootstrap over windows;
- :func:`low_speed_report`: all of it for a diagnosis report, the hump kept when the held-out
  reversals improve significantly.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.diagnosis import identify as idf
from lae_jax.io import model_file as mf
from lae_jax.plant import axis
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs

#: A stick: the measured position unchanged for this long (slower than one count in 20 ms, far
#: below any crawl of a log that is meant to move).
STICK_S = 0.02
DEPARTURE_SAMPLES = 3  # last samples before the reading changes, over which the break-away force is averaged
MARGIN_S = 0.03  # window margin before the slow-down and after the speed is back
MAX_WINDOW_S = 0.25  # longer windows are cut into parts
#: Windows begin where the speed falls below this fraction of the 99th percentile of |v|: a few
#: Stribeck velocities for humps up to about 3 % of the top speed (the hump is gone by 2 vs).
WINDOW_SPEED_FRACTION = 0.15
SUBSTEPS = 4  # plant sub-steps of the re-simulation, as in :mod:`lae_jax.diagnosis.resimulate`
VS_POINTS = 16  # log-spaced Stribeck velocities of the coarse grid
STATIC_POINTS = 8  # static levels of the coarse grid
VALLEY_POINTS = 4  # static levels tried per vs and step along the valley floor (16 vs x 4: one batch)
VALLEY_STEPS = 5  # steps, each shrinking the brackets to 2/5
VALLEY_SHRINK = 2 / (VALLEY_POINTS + 1)
STATIC_HEADROOM = 1.5  # the static grid reaches this times the 90th percentile of the break-away forces
NO_STICK_STATIC = 3.0  # or this times the Coulomb level when the training block never sticks
BOOTSTRAP = 2000
#: The hump is fitted only with this many low-speed windows in each block: the bootstrap over
#: windows needs a few reversals to say anything (an 8 s log has 2 to 9 held-out ones).
MIN_WINDOWS = 5
HUMP_BATCH = 64  # candidate humps simulated at once (vectorised with the windows)


class Sticks(NamedTuple):
    """Stick intervals and their break-away forces.

    Attributes
    ----------
    start, stop : numpy.ndarray [E] of int
        First stuck sample and the first sample of motion after it.
    duration_s : numpy.ndarray [E]
    sign : numpy.ndarray [E]
        Direction of the departure (+1 or -1).
    breakaway : numpy.ndarray [E]
        ``Kf u - M a`` (N), signed, over the last :data:`DEPARTURE_SAMPLES` samples before the
        reading changes: the mover has broken away by then (it moves within a count before the
        count changes), while the samples after the change carry the controller's own reaction
        to the new count (a velocity-term kick of a count per sample), not the friction.
    model_level : numpy.ndarray [E]
        The model's static level for that departure, ``sign * max(static, coulomb) + offset`` (N).
    """

    start: np.ndarray
    stop: np.ndarray
    duration_s: np.ndarray
    sign: np.ndarray
    breakaway: np.ndarray
    model_level: np.ndarray


class Windows(NamedTuple):
    """Low-speed windows of a log (samples ``[start, stop)``).

    Attributes
    ----------
    start, stop : numpy.ndarray [W] of int
    held : numpy.ndarray [W] of bool
        In the held-out block (the others lie in the training block; a window across the split
        is left out).
    """

    start: np.ndarray
    stop: np.ndarray
    held: np.ndarray


class LowSpeedFit(NamedTuple):
    """A Stribeck hump fitted on the re-simulation error around reversals.

    Attributes
    ----------
    rig : RigModel
        The model with the hump (its other parameters as given).
    windows : Windows
    errors_base, errors_cand : numpy.ndarray [W]
        RMS position error (m) of every window, the model as given and with the hump.
    vs_grid, static_grid : numpy.ndarray
        The coarse grids searched.
    objective : numpy.ndarray [len(vs_grid), len(static_grid)]
        Training objective (mean square position error over the training windows, m^2).
    sticks : Sticks
    """

    rig: ef.RigModel
    windows: Windows
    errors_base: np.ndarray
    errors_cand: np.ndarray
    vs_grid: np.ndarray
    static_grid: np.ndarray
    objective: np.ndarray
    sticks: Sticks


def _runs(mask):
    """``(start, stop)`` of the runs of True in a boolean array."""
    edges = np.diff(np.r_[0, np.asarray(mask, np.int8), 0])
    return np.where(edges == 1)[0], np.where(edges == -1)[0]


def static_level(rig: ef.RigModel, sign) -> np.ndarray:
    """The force that breaks a stick away in direction ``sign``: ``sign * max(static, coulomb) + offset``.

    Parameters
    ----------
    rig : RigModel
    sign : array
        +1 or -1 per departure.

    Returns
    -------
    numpy.ndarray
        N, in the units of ``Kf u`` (the offset is on the drive side of the inverse dynamics).
    """
    fs = max(float(rig.stribeck.static), float(rig.coulomb))
    return np.asarray(sign, float) * fs + float(rig.offset)


def _stuck_runs(x, Ts: float, stick_s: float):
    """``(start, stop)`` of the runs over which the reading ``x`` stays the same for ``stick_s`` or more."""
    same = np.r_[False, x[1:] == x[:-1]]  # sample k reads what k - 1 read
    starts, stops = _runs(same)
    starts = starts - 1  # the run's first sample is stuck too
    keep = (stops - starts) * Ts >= stick_s - 1e-12
    return starts[keep], stops[keep]


def stick_events(prep: idf.Prepared, rig: ef.RigModel, stick_s: float = STICK_S) -> Sticks:
    """Sticks of the log: the measured position unchanged for at least ``stick_s``, then a departure.

    Parameters
    ----------
    prep : Prepared
        With the logged position (``x_measured``).
    rig : RigModel
        Gives ``Kf``, ``M``, the input delay and the model's static level.
    stick_s : float
        Shortest stick in s (> 0).

    Returns
    -------
    Sticks
        One entry per stick that ends in motion (a stick lasting to the end of the log has no
        break-away).
    """
    if not stick_s > 0:
        raise ValueError(f"stick_s must be > 0, got {stick_s!r}")
    x = np.asarray(prep.x if prep.x_measured is None else prep.x_measured, float)
    n = x.size
    starts, stops = _stuck_runs(x, prep.Ts, stick_s)
    keep = stops < n  # a departure follows
    starts, stops = starts[keep], stops[keep]
    sign = np.sign(x[stops] - x[stops - 1])
    kf, mass = float(rig.force_constant), float(rig.mass)
    shift = int(round(float(rig.input_delay) / prep.Ts))  # the force at k is the input of k - delay
    u = np.asarray(prep.u, float)
    a = np.asarray(prep.a, float)
    force = np.zeros(stops.size)
    for i, k in enumerate(stops):
        ks = np.arange(max(k - DEPARTURE_SAMPLES, 0), k)
        force[i] = np.mean(kf * u[np.clip(ks - shift, 0, n - 1)] - mass * a[ks])
    return Sticks(starts, stops, (stops - starts) * prep.Ts, sign, force, static_level(rig, sign))


def reversal_windows(prep: idf.Prepared, speed: float | None = None, margin_s: float = MARGIN_S,
                     train_fraction: float = idf.TRAIN_FRACTION) -> Windows:
    """Windows around reversals, stops, starts and crawls.

    A window runs from ``margin_s`` before the estimated speed falls below ``speed`` to
    ``margin_s`` after it is back above it; overlapping windows are merged.  The inside of a stick
    (:data:`STICK_S` or longer) is cut out, beyond ``margin_s`` after the stop and before the
    departure: nothing happens there, and the re-simulation of the departure then starts at rest
    from where the mover is, so that a stop and a break-away are two windows of their own.  A
    window longer than :data:`MAX_WINDOW_S` (a crawl) is cut into equal parts, each re-simulated
    from the measured state: the open-loop drift stays short, and so does the batch.

    Parameters
    ----------
    prep : Prepared
    speed : float, optional
        m/s, > 0 (default :data:`WINDOW_SPEED_FRACTION` of the 99th percentile of |v|).
    margin_s : float
        s, >= 0.
    train_fraction : float
        The split of ``prep`` (the training block is the first ``train_fraction`` of the log).

    Returns
    -------
    Windows
    """
    v = np.abs(np.asarray(prep.v, float))
    if speed is None:
        speed = WINDOW_SPEED_FRACTION * float(np.percentile(v, 99))
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed!r}")
    if not margin_s >= 0:
        raise ValueError(f"margin_s must be >= 0, got {margin_s!r}")
    n = v.size
    margin = int(round(margin_s / prep.Ts))
    covered = np.zeros(n + 1, int)
    for s, e in zip(*_runs(v < speed)):
        covered[max(s - margin, 0)] += 1
        covered[min(e + margin, n)] -= 1
    covered = np.cumsum(covered)[:n] > 0
    x = np.asarray(prep.x if prep.x_measured is None else prep.x_measured, float)
    for s, e in zip(*_stuck_runs(x, prep.Ts, STICK_S)):
        covered[s + margin:max(e - margin, s + margin)] = False
    out = []
    longest = max(int(round(MAX_WINDOW_S / prep.Ts)), 1)
    for s, e in zip(*_runs(covered)):
        cuts = np.linspace(s, e, -(-(e - s) // longest) + 1).round().astype(int)
        out += list(zip(cuts[:-1], cuts[1:]))
    out = np.asarray(out, int).reshape(-1, 2)
    split = int(round(train_fraction * n))
    held = out[:, 0] >= split
    keep = held | (out[:, 1] <= split)
    return Windows(out[keep, 0], out[keep, 1], held[keep])


def _spec(log, model: dict):
    return rs.sim_spec(log.Ts, model["encoder"]["resolution"], SUBSTEPS, math.inf, mf.rig_options(model))


def _measured_start(x_m, error: ef.Periodic, iterations: int = 8):
    """True position whose measurement is ``x_m``: fixed point of ``x = x_m - e(x)``."""
    x = x_m
    for _ in range(iterations):
        x = x_m - ef.periodic(x, error)
    return x


def _segments(log, prep: idf.Prepared, windows: Windows):
    """Inputs, measured positions and masks of every window, padded to the longest."""
    n = np.asarray(log.u).size
    length = int(np.max(windows.stop - windows.start))
    idx = windows.start[:, None] + np.arange(length)[None, :]
    inside = idx < windows.stop[:, None]
    idx = np.minimum(idx, n - 1)
    u = np.asarray(log.u, float)[idx]
    x = np.asarray(log.x, float)[idx]
    v0 = np.asarray(prep.v, float)[windows.start]
    return u, x, v0, inside


def _window_errors(rig: ef.RigModel, humps, spec, segments):
    """RMS error per window of ``rig`` with each hump ``(static, velocity)`` of ``humps`` [R, 2] -> [R, W]."""
    u, x, v0, inside = (jnp.asarray(a) for a in segments)
    rig = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf, float), rig)
    u_sub = _substep_inputs(u, rig.input_delay / spec.Ts, spec=spec)
    x0 = _measured_start(x[:, 0], rig.encoder_cyclic)
    humps = np.asarray(humps, float).reshape(-1, 2)
    padded = np.concatenate([humps, np.repeat(humps[-1:], -len(humps) % HUMP_BATCH, 0)])
    out = [np.asarray(_hump_errors(rig, jnp.asarray(chunk), u_sub, x, x0, v0, inside, spec=spec))
           for chunk in padded.reshape(-1, HUMP_BATCH, 2)]  # one chunk shape: compiled once per log
    return np.concatenate(out)[: len(humps)]


@partial(jax.jit, static_argnames=("spec",))
def _substep_inputs(u, delay_periods, spec):
    """What the plant receives in each sub-step of each window [W, L] -> [W, L, substeps].

    As :func:`lae_jax.plant.rigsim.simulate_open_loop` feeds it (the inputs before a window start
    equal to its first), computed once for every hump: it does not depend on the friction."""
    def one(uw):
        def step(buf, uk):
            buf = jnp.concatenate([buf[1:], uk[None]])
            if spec.options.input_law == "delay":
                return buf, axis.delayed_inputs(buf, delay_periods, spec.substeps)
            return buf, jnp.full(spec.substeps, uk)  # held over the period

        return jax.lax.scan(step, jnp.full(rs.MAX_DELAY_PERIODS + 2, uw[0]), uw)[1]

    return jax.vmap(one)(u)


@partial(jax.jit, static_argnames=("spec",))
def _hump_errors(rig, humps, u_sub, x, x0, v0, inside, spec):
    """Open-loop windows of the plant kernel (:func:`lae_jax.plant.axis.plant_period`, the
    period of :mod:`lae_jax.plant.rigsim`) for each hump [H, 2] -> RMS errors [H, W]; only the
    hump is batched, the rest of the rig stays one value for every lane."""
    def one_hump(hump):
        r = rig._replace(stribeck=ef.Stribeck(hump[0], hump[1]))

        def one(uw, xw, x0w, v0w, mask):
            def step(state, uk):
                nxt, _ = axis.plant_period(state, uk, r, spec, options=spec.options, unroll=True)
                return nxt, state.x

            zero = jnp.zeros_like(x0w)
            xs = jax.lax.scan(step, axis.PlantState(x0w, v0w, zero, zero), uw)[1]
            err = jnp.where(mask, xs + ef.periodic(xs, r.encoder_cyclic) - xw, 0.0)
            return jnp.sqrt(jnp.sum(err * err) / jnp.sum(mask))

        return jax.vmap(one)(u_sub, x, x0, v0, inside)

    return jax.vmap(one_hump)(humps)


def reversal_error(log, model: dict, rig: ef.RigModel, prep: idf.Prepared, windows: Windows) -> np.ndarray:
    """RMS position error of an open-loop re-simulation of each window.

    Each window starts from the measured state at its first sample (the logged position, the
    zero-phase velocity estimate) and is driven by the logged u; inputs before the window start
    are taken equal to its first (a delay of a few Ts shifts only the first samples).

    Parameters
    ----------
    log : lae_jax.io.logs.Log
    model : dict
        Checked model tables (encoder grid and plant options).
    rig : RigModel
    prep : Prepared
    windows : Windows
        At least one window.

    Returns
    -------
    numpy.ndarray [W]
        m.
    """
    if windows.start.size == 0:
        raise ValueError("windows is empty: the log has no low-speed window")
    hump = [[float(rig.stribeck.static), float(rig.stribeck.velocity)]]
    return _window_errors(rig, hump, _spec(log, model), _segments(log, prep, windows))[0]


def speed_resolution(log, model: dict) -> float:
    """The encoder's speed resolution: one count per sampling period, ``R / Ts`` (m/s).

    Below it the count changes less than once a sample, so speed is seen only as an average over
    several samples: a Stribeck curve narrower than that is not resolved in speed.

    Parameters
    ----------
    log : Log
    model : dict

    Returns
    -------
    float
    """
    return float(model["encoder"]["resolution"]) / float(log.Ts)


def _objective(errors, windows: Windows, lengths):
    """Mean square error over the training windows' samples, per rig ([R, W] -> [R])."""
    train = ~windows.held
    w = lengths * train
    return np.sum(errors ** 2 * w, axis=-1) / max(np.sum(w), 1)


def fit_stribeck_lowspeed(log, model: dict, prep: idf.Prepared, rig: ef.RigModel, windows: Windows | None = None,
                          sticks: Sticks | None = None) -> LowSpeedFit:
    """Fit the Stribeck hump's static level and velocity where they act.

    A coarse grid of ``vs`` (log-spaced, :data:`VS_POINTS`, from :func:`speed_resolution` to half
    the 99th percentile of |v|) by static level (:data:`STATIC_POINTS`, from the model's Coulomb
    level, which is no hump, to :data:`STATIC_HEADROOM` times the 90th percentile of the
    training block's break-away forces less the offset, or :data:`NO_STICK_STATIC` Coulomb levels
    without a stick) is scored by the re-simulation error of the training
    windows.  The two trade off along a narrow valley whose floor falls towards the best fit: its
    floor is found at every ``vs`` of the grid (:func:`_valley`: brackets around each row's best
    level, shrunk :data:`VALLEY_STEPS` times), then again at :data:`VS_POINTS` values between the
    best row's neighbours.  The model's other parameters are kept.

    Parameters
    ----------
    log : Log
    model : dict
        Checked model tables.
    prep : Prepared
    rig : RigModel
        Current model (with or without a hump).
    windows : Windows, optional
        Default :func:`reversal_windows`; needs training and held-out windows.
    sticks : Sticks, optional
        Default :func:`stick_events`.

    Returns
    -------
    LowSpeedFit
    """
    windows = reversal_windows(prep) if windows is None else windows
    if not (np.any(windows.held) and np.any(~windows.held)):
        raise ValueError(f"the log needs low-speed windows in both blocks, got {int(np.sum(~windows.held))} training "
                         f"and {int(np.sum(windows.held))} held-out")
    sticks = stick_events(prep, rig) if sticks is None else sticks
    coulomb = float(rig.coulomb)
    top = 0.5 * float(np.percentile(np.abs(prep.v), 99))
    vs_grid = np.geomspace(min(speed_resolution(log, model), top / 2), top, VS_POINTS)
    in_train = sticks.stop < windows.stop[~windows.held].max()
    pulls = np.abs(sticks.breakaway - float(rig.offset))[in_train]
    # no stick in the training block: no break-away seen, so up to NO_STICK_STATIC Coulomb levels
    highest = STATIC_HEADROOM * float(np.percentile(pulls, 90)) if pulls.size else NO_STICK_STATIC * coulomb
    static_grid = np.linspace(coulomb, max(highest, coulomb * (1 + 1e-9), coulomb + 1e-12), STATIC_POINTS)
    spec, seg = _spec(log, model), _segments(log, prep, windows)
    lengths = (windows.stop - windows.start).astype(float)

    def score(vs, static):
        errs = _window_errors(rig, np.stack([np.ravel(static), np.ravel(vs)], 1), spec, seg)
        return errs, _objective(errs, windows, lengths)

    V, S = np.meshgrid(vs_grid, static_grid, indexing="ij")
    errs, obj = score(V, S)
    grid_obj = obj.reshape(V.shape)
    tried = [(V.ravel(), S.ravel(), errs, obj)]
    # vs and the static level trade off along a narrow valley, the objective falling along it
    # towards the truth: find its floor at every vs (brackets around each row's best level,
    # shrunk), then again on vs between the best row's neighbours
    step = static_grid[1] - static_grid[0]
    j = np.argmin(grid_obj, axis=1)
    lo, hi = np.maximum(static_grid[j] - step, coulomb), static_grid[j] + step
    floor = _valley(score, vs_grid, lo, hi, VALLEY_STEPS, tried)
    i = int(np.argmin(floor[1]))
    rows = np.geomspace(vs_grid[max(i - 1, 0)], vs_grid[min(i + 1, vs_grid.size - 1)], VS_POINTS)
    centre = np.interp(np.log(rows), np.log(vs_grid), floor[0])
    half = np.maximum(np.abs(np.gradient(floor[0]))[i], step * (2 * VALLEY_SHRINK) ** VALLEY_STEPS) * 2
    _valley(score, rows, np.maximum(centre - half, coulomb), centre + half, VALLEY_STEPS, tried)
    vs0, st0, cand = _best(tried)
    base = score([float(rig.stribeck.velocity)], [float(rig.stribeck.static)])[0][0]
    out = rig._replace(stribeck=ef.Stribeck(float(st0), float(vs0)))
    return LowSpeedFit(out, windows, base, np.asarray(cand), vs_grid, static_grid, grid_obj, sticks)


def _valley(score, rows, lo, hi, steps: int, tried: list):
    """Per vs of ``rows``, the static level of the lowest objective within ``[lo, hi]``.

    Each step tries :data:`VALLEY_POINTS` levels inside every bracket and keeps the two
    intervals beside the best (the bracket shrinks to ``2 / (VALLEY_POINTS + 1)``).

    Returns
    -------
    tuple of numpy.ndarray
        ``(static, objective)`` of the best level per row; every batch is appended to ``tried``.
    """
    rows, lo, hi = (np.asarray(a, float) for a in (rows, lo, hi))
    best_s, best_o = 0.5 * (lo + hi), np.full(rows.size, np.inf)
    frac = np.arange(1, VALLEY_POINTS + 1) / (VALLEY_POINTS + 1)
    for _ in range(steps):
        S = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
        V = np.repeat(rows[:, None], frac.size, 1)
        errs, obj = score(V, S)
        tried.append((V.ravel(), S.ravel(), errs, obj))
        obj = obj.reshape(S.shape)
        j = np.argmin(obj, axis=1)
        k = np.arange(rows.size)
        better = obj[k, j] < best_o
        best_s, best_o = np.where(better, S[k, j], best_s), np.where(better, obj[k, j], best_o)
        width = (hi - lo) / (VALLEY_POINTS + 1)
        lo, hi = np.maximum(best_s - width, lo), np.minimum(best_s + width, hi)
    return best_s, best_o


def _best(tried):
    """``(vs, static, errors)`` of the lowest objective among the batches tried."""
    vs, static, errs, obj = (np.concatenate([t[i] for t in tried]) for i in range(4))
    i = int(np.argmin(obj))
    return vs[i], static[i], errs[i]


def stribeck_candidate(log, model: dict, prep: idf.Prepared, rig: ef.RigModel):
    """The rig with a Stribeck hump fitted at low speed, and the held-out window errors.

    Parameters
    ----------
    log : Log
    model : dict
    prep : Prepared
    rig : RigModel

    Returns
    -------
    tuple
        ``(rig_with_hump, errors_base [W], errors_cand [W])``: RMS position errors (m) of the
        held-out windows, the model as given and with the hump (compare with
        :func:`window_ratio`).
    """
    fit = fit_stribeck_lowspeed(log, model, prep, rig)
    held = fit.windows.held
    return fit.rig, fit.errors_base[held], fit.errors_cand[held]


def window_ratio(errors_base, errors_cand, n_boot: int = BOOTSTRAP, seed: int = 0):
    """``sqrt(sum e_cand^2 / sum e_base^2)`` over windows and its 95 % bootstrap interval.

    Windows are resampled with replacement (each window is one reversal, nearly independent of
    the others), the same windows for both models.

    Parameters
    ----------
    errors_base, errors_cand : array [W]
        Per-window RMS errors, W >= 2.
    n_boot, seed : int

    Returns
    -------
    tuple of float
        ``(ratio, low, high)``.
    """
    b, c = np.asarray(errors_base, float), np.asarray(errors_cand, float)
    if b.shape != c.shape or b.ndim != 1 or b.size < 2:
        raise ValueError(f"errors_base and errors_cand must be 1-D of the same length >= 2, got {b.shape} and {c.shape}")
    idx = np.random.default_rng(seed).integers(0, b.size, (n_boot, b.size))
    ratio = np.sqrt(np.sum(c[idx] ** 2, axis=1) / np.sum(b[idx] ** 2, axis=1))
    lo, hi = np.percentile(ratio, [2.5, 97.5])
    return math.sqrt(float(np.sum(c ** 2) / np.sum(b ** 2))), float(lo), float(hi)


def _stick_summary(sticks: Sticks) -> dict:
    if sticks.stop.size == 0:
        return {"sticks": 0, "median_duration_s": None, "median_breakaway": None, "median_model_level": None,
                "breakaway_over_model": None}
    brk, lvl = float(np.median(np.abs(sticks.breakaway))), float(np.median(np.abs(sticks.model_level)))
    return {"sticks": int(sticks.stop.size), "median_duration_s": float(np.median(sticks.duration_s)),
            "median_breakaway": brk, "median_model_level": lvl, "breakaway_over_model": brk / lvl if lvl > 0 else None}


def _rms(errors) -> float:
    return math.sqrt(float(np.mean(np.asarray(errors, float) ** 2)))


def has_hump(rig: ef.RigModel) -> bool:
    """Whether the model's static level lies above its Coulomb level (a Stribeck hump).

    Parameters
    ----------
    rig : RigModel

    Returns
    -------
    bool
    """
    return float(rig.stribeck.static) > float(rig.coulomb)


def low_speed_report(log, model: dict, prep: idf.Prepared, nominal: ef.RigModel, final: ef.RigModel,
                     min_gain: float, seed: int = 0, fit_hump: bool = True):
    """Where Stribeck friction and stick-slip show, for a diagnosis report.

    Parameters
    ----------
    log : Log
    model : dict
        Checked model tables.
    prep : Prepared
    nominal, final : RigModel
        The model as given and the diagnosis's final model.
    min_gain : float
        The hump is significant when the 95 % upper bound of the held-out window ratio is below
        ``1 - min_gain`` (the search's rule).
    seed : int
        Bootstrap seed.
    fit_hump : bool
        Fit a hump (:func:`fit_stribeck_lowspeed`) when ``final`` has none and each block has
        :data:`MIN_WINDOWS` windows.

    Returns
    -------
    tuple
        ``(report, hump)``.  ``report``: ``sticks`` (count), ``median_duration_s``,
        ``median_breakaway``, ``median_model_level`` (N, magnitudes, offset included; None without
        sticks) and ``breakaway_over_model`` against ``final``; ``reversals`` (``windows_train``,
        ``windows_held``, and with two or more held-out windows ``rmse_before`` / ``rmse_after``,
        the RMS re-simulated position error of the held-out windows under ``nominal`` and
        ``final`` in m, ``ratio`` and ``ratio_ci95``); ``stribeck_lowspeed`` (None when not fitted,
        else ``static``, ``velocity``, ``ratio``, ``ratio_ci95`` against ``final`` and
        ``significant``).  ``hump``: ``final`` with the fitted hump when significant, else None.
    """
    sticks = stick_events(prep, final)
    out = _stick_summary(sticks)
    out["stribeck_lowspeed"] = None
    top = float(np.percentile(np.abs(np.asarray(prep.v, float)), 99))
    windows = reversal_windows(prep) if top > 0 else Windows(np.zeros(0, int), np.zeros(0, int), np.zeros(0, bool))
    held, train = int(np.sum(windows.held)), int(np.sum(~windows.held))
    out["reversals"] = {"windows_train": train, "windows_held": held}
    if held >= 2:
        w = Windows(windows.start[windows.held], windows.stop[windows.held], windows.held[windows.held])
        base, after = (reversal_error(log, model, r, prep, w) for r in (nominal, final))
        ratio, lo, hi = window_ratio(base, after, seed=seed)
        out["reversals"].update(rmse_before=_rms(base), rmse_after=_rms(after), ratio=ratio, ratio_ci95=[lo, hi])
    if not (fit_hump and not has_hump(final) and min(held, train) >= MIN_WINDOWS):
        return out, None
    fit = fit_stribeck_lowspeed(log, model, prep, final, windows, sticks)
    ratio, lo, hi = window_ratio(fit.errors_base[windows.held], fit.errors_cand[windows.held], seed=seed)
    significant = hi < 1 - min_gain
    out["stribeck_lowspeed"] = {"static": float(fit.rig.stribeck.static), "velocity": float(fit.rig.stribeck.velocity),
                                "ratio": ratio, "ratio_ci95": [lo, hi], "significant": bool(significant)}
    return out, fit.rig if significant else None
