"""``lae-tune diagnose``: what a rig model gets wrong on a measured log, why, and the gain of fixing it.

1. The log is checked against the model (sampling period, encoder grid, plausible units).
2. The nominal model's force residual is computed from zero-phase velocity and acceleration
   estimates (:mod:`lae_jax.diagnosis.identify`); for a closed-loop log the controller law gives a second
   residual, ``Kf (u_logged - u_law)``.
3. Greedy search: in each round every effect the current model lacks is fitted together with
   the model's own parameters on the training block (the first 70 % of the log), plus a plain
   refit (named after the nominal parameter it moves most: ``mass``, ``viscous``, ...).  The
   candidate with the lowest held-out RMS residual is kept when its reduction is *significant*:
   the upper end of a 95 % block-bootstrap interval of ``rmse_candidate / rmse_current`` on the
   held-out block lies below ``1 - min_gain``.  A candidate with fewer parameters that the best
   one does not beat significantly is preferred (parsimony).  The search stops when nothing
   significant is left; the first kept effect is the ``cause`` (``none`` if nothing was kept).
4. The extended model is written back as a model file, re-simulated (closed loop from the log's
   reference with the model's controller; otherwise open loop over windows restarted from the
   measured state) and the gain reported.
"""
from __future__ import annotations

import csv
import io as _io
import math
from pathlib import Path

import numpy as np

from lae_jax.plant import effects as ef
from lae_jax.diagnosis import identify as idf
from lae_jax.plant import rigsim as rs
from lae_jax.io.atomic import write_json_atomic, write_text_atomic
from lae_jax.io.logs import check_on_grid
from lae_jax.io.model_file import model_tables, rig_model, write_model

MIN_GAIN = 0.02  # a kept effect lowers the held-out RMS residual by at least 2 % (95 % bootstrap bound)
BOOTSTRAP = 400
BLOCK_S = 0.1  # bootstrap block length: a few times the filter memory (1/cutoff), so blocks are nearly independent
MAX_EFFECTS = 4
WINDOW_S = 0.5  # open-loop re-simulation windows
SUBSTEPS = 4
#: Nominal parameters a plain refit can be named after.
REFIT_NAMES = ("mass", "viscous", "coulomb", "offset")

#: Parameters reported for each effect, as in the ``[effects.NAME]`` tables.
PARAMS = {
    "coulomb": lambda r: {"coulomb": float(r.coulomb)},
    "viscous": lambda r: {"viscous": float(r.viscous)},
    "mass": lambda r: {"mass": float(r.mass)},
    "offset": lambda r: {"offset": float(r.offset)},
    "stribeck": lambda r: {"static": float(r.stribeck.static), "velocity": float(r.stribeck.velocity)},
    "cogging": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.cogging))),
    "encoder_cyclic": lambda r: dict(zip(("amplitude", "period", "phase"), map(float, r.encoder_cyclic))),
    "input_delay": lambda r: {"delay": float(r.input_delay)},
    "input_disturbance": lambda r: dict(zip(("bias", "amplitude", "frequency", "phase"), map(float, r.input_disturbance))),
}


# -- checks ------------------------------------------------------------------------------------
def check_log_against_model(log, model: dict, name: str = "log") -> None:
    """Refuse a log that cannot come from the rig the model describes.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
    model : dict
        Checked model tables.
    name : str
        Used in messages.
    """
    Ts = model["sampling"]["Ts"]
    if abs(log.Ts - Ts) > 0.01 * Ts:
        hint = " (time in ms instead of s?)" if abs(log.Ts / Ts - 1000) < 10 else ""
        raise ValueError(f"{name}: sampling period {log.Ts:g} s differs from the model's Ts = {Ts:g} s{hint}")
    res = model["encoder"]["resolution"]
    check_on_grid(name, log.x, res)
    if np.ptp(log.x) < 100 * res:
        raise ValueError(f"{name}: the position moves over {np.ptp(log.x) / res:.0f} counts only; nothing to diagnose")
    ctrl = model.get("controller")
    if ctrl is not None and np.abs(log.u).max() > 1.001 * ctrl["u_max"]:
        raise ValueError(f"{name}: |u| reaches {np.abs(log.u).max():g}, above the model's u_max = {ctrl['u_max']:g} "
                         f"(units of u?)")


def controller_of(model: dict):
    """The controller NamedTuple of a model's ``[controller]`` table, or None.

    Parameters
    ----------
    model : dict

    Returns
    -------
    PDPosition, PIVelocity or None
    """
    ctrl = model.get("controller")
    if ctrl is None:
        return None
    if ctrl["kind"] == "pd_position":
        return rs.PDPosition(ctrl["kp"], ctrl["kv"])
    return rs.PIVelocity(ctrl["Kp"], ctrl["Ki"], ctrl["Ka"])


def _reference(log, controller):
    if controller is None:
        return None
    ref = log.x_ref if isinstance(controller, rs.PDPosition) else log.v_ref
    return None if ref is None else np.asarray(ref, float)


# -- significance --------------------------------------------------------------------------------
def _blocks(prep: idf.Prepared, fit: idf.Fit, block: int):
    """Per-block sums of squared held-out residuals and sample counts (force, controller)."""
    n = prep.t.shape[0]
    ids = np.arange(n) // block
    nb = ids[-1] + 1
    out = []
    for r, w in ((fit.residual, prep.held), (fit.residual_u, prep.held_u)):
        if r is None or not np.any(w):
            out.append((np.zeros(nb), np.zeros(nb)))
            continue
        w = np.asarray(w, float)
        out.append((np.bincount(ids, w * r * r, nb), np.bincount(ids, w, nb)))
    return out


def _mse_from(blocks, idx):
    total = 0.0
    for s, c in blocks:
        cs = c[idx].sum(axis=-1)
        total = total + np.where(cs > 0, s[idx].sum(axis=-1) / np.maximum(cs, 1e-300), 0.0)
    return total


def bootstrap_ratio(prep: idf.Prepared, fit: idf.Fit, base: idf.Fit, n_boot: int = BOOTSTRAP, seed: int = 0,
                    block_s: float = BLOCK_S):
    """Held-out ``rmse(fit) / rmse(base)`` and its 95 % block-bootstrap interval.

    Parameters
    ----------
    prep : Prepared
    fit, base : Fit
    n_boot : int
        Bootstrap resamples.
    seed : int
        Resampling seed.
    block_s : float
        Block length in s.

    Returns
    -------
    tuple of float
        ``(ratio, low, high)``.
    """
    block = max(1, int(round(block_s / prep.Ts)))
    a, b = _blocks(prep, fit, block), _blocks(prep, base, block)
    used = np.where((a[0][1] + a[1][1]) > 0)[0]
    rng = np.random.default_rng(seed)
    idx = used[rng.integers(0, used.size, (n_boot, used.size))]
    ratio = np.sqrt(_mse_from(a, idx) / _mse_from(b, idx))
    point = math.sqrt(float(_mse_from(a, used[None])[0]) / float(_mse_from(b, used[None])[0]))
    lo, hi = np.percentile(ratio, [2.5, 97.5])
    return point, float(lo), float(hi)


def _refit_name(before: ef.RigModel, after: ef.RigModel, prep: idf.Prepared) -> str:
    """The nominal parameter whose change moves the most force (RMS over the training block)."""
    w = np.asarray(prep.train)
    scale = {"mass": np.sqrt(np.mean(prep.a[w] ** 2)), "viscous": np.sqrt(np.mean(prep.v[w] ** 2)),
             "coulomb": 1.0, "offset": 1.0}
    moved = {k: abs(float(getattr(after, k)) - float(getattr(before, k))) * scale[k] for k in REFIT_NAMES
             if k == "mass" or ef.has_effect(before, k)}
    return max(moved, key=moved.get)


# -- the greedy search -----------------------------------------------------------------------
def _candidates(prep: idf.Prepared, rig: ef.RigModel):
    out = [None]  # the plain refit
    for name in ef.VOCABULARY:
        if name == "mass" or ef.has_effect(rig, name):
            continue
        if name == "input_disturbance" and prep.u_law is None:
            continue
        if name == "stribeck" and not ef.has_effect(rig, "coulomb"):
            continue  # a Stribeck hump sits on a Coulomb level: add coulomb first
        out.append(name)
    return out


def search(prep: idf.Prepared, rig: ef.RigModel, min_gain: float = MIN_GAIN, max_effects: int = MAX_EFFECTS,
           n_boot: int = BOOTSTRAP, seed: int = 0, progress=None):
    """Greedy search for the effects a model misses (see the module docstring).

    Parameters
    ----------
    prep : Prepared
    rig : RigModel
        Nominal model.
    min_gain : float
        Smallest significant fractional reduction of the held-out RMS residual.
    max_effects : int
        Most effects added.
    n_boot, seed : int
        Bootstrap resamples and seed.
    progress : callable, optional
        Called with a short text after each fit.

    Returns
    -------
    dict
        ``before`` (Fit of the model as given), ``final`` (Fit), ``effects`` (list of dicts,
        kept ones first, then the best rejected candidate of the last round), ``rounds``
        (every candidate of every round).
    """
    if not 0 < min_gain < 1:
        raise ValueError(f"min_gain must lie in (0, 1), got {min_gain!r}")
    before = idf.evaluate(prep, rig)
    current, effects, rounds = before, [], []
    for r in range(max_effects):
        fits = {}
        for add in _candidates(prep, current.rig):
            f = idf.fit(prep, current.rig, add)
            if add == "stribeck" and not ef.has_effect(f.rig, "stribeck"):
                continue  # the best fit is friction that *falls* at low speed: not a Stribeck hump
            name = add if add is not None else _refit_name(current.rig, f.rig, prep)
            if name in fits and fits[name][0].rmse_held <= f.rmse_held:
                continue
            fits[name] = (f, add)
            if progress:
                progress(f"round {r + 1}: {name}")
        stats = {n: bootstrap_ratio(prep, f, current, n_boot, seed + r) for n, (f, _) in fits.items()}
        rounds.append([{"name": n, "rmse_held": f.rmse_held, "ratio": stats[n][0], "ci": stats[n][1:],
                        "n_params": f.n_params} for n, (f, _) in fits.items()])
        significant = [n for n in fits if stats[n][2] < 1 - min_gain]
        best = min(fits, key=lambda n: fits[n][0].rmse_held)
        if not significant:
            effects.append(_entry(best, fits[best][0], current, stats[best], False))
            break
        best = min(significant, key=lambda n: fits[n][0].rmse_held)
        for simpler in sorted(significant, key=lambda n: fits[n][0].n_params):
            if fits[simpler][0].n_params >= fits[best][0].n_params:
                break
            _, _, hi = bootstrap_ratio(prep, fits[best][0], fits[simpler][0], n_boot, seed + 100 + r)
            if hi >= 1 - min_gain:  # the richer model is not significantly better: keep the simpler
                best = simpler
                break
        effects.append(_entry(best, fits[best][0], current, stats[best], True))
        current = fits[best][0]
    return {"before": before, "final": current, "effects": effects, "rounds": rounds}


def _entry(name, fit: idf.Fit, base: idf.Fit, stat, significant: bool) -> dict:
    return {"name": name, "params": PARAMS[name](fit.rig), "significant": bool(significant), "rig": fit.rig,
            "rmse_before": base.rmse_held, "rmse_after": fit.rmse_held, "gain": 1.0 - fit.rmse_held / base.rmse_held,
            "ratio_ci95": [stat[1], stat[2]]}


# -- re-simulation -----------------------------------------------------------------------------
def resimulate(log, model: dict, rig: ef.RigModel, prep: idf.Prepared):
    """Simulated measured position of ``rig`` against the log.

    Closed loop from the log's reference when the model has a controller and the log a
    reference; otherwise open loop from the logged u over windows of ``WINDOW_S`` restarted
    from the measured state.

    Parameters
    ----------
    log : Log
    model : dict
    rig : RigModel
    prep : Prepared

    Returns
    -------
    tuple
        ``(x_sim [T], mode)`` with mode ``"closed_loop"`` or ``"open_loop_windows"``.
    """
    ctrl = model.get("controller")
    u_max = ctrl["u_max"] if ctrl else math.inf
    spec = rs.sim_spec(log.Ts, model["encoder"]["resolution"], SUBSTEPS, u_max)
    controller = controller_of(model)
    ref = _reference(log, controller)
    if controller is not None and ref is not None:
        trace = rs.simulate_closed_loop(rig, controller, spec, ref, x0=float(log.x[0]), t0=float(log.t[0]))
        return np.asarray(trace.x_m), "closed_loop"
    window = max(2, int(round(WINDOW_S / log.Ts)))
    x_sim = rs.open_loop_windows(rig, spec, log.u, log.x, prep.v, window)
    return np.asarray(x_sim), "open_loop_windows"


# -- the command -------------------------------------------------------------------------------
def diagnose(log, model: dict, out_dir=None, cutoff_hz: float = idf.CUTOFF_HZ, min_gain: float = MIN_GAIN,
             max_effects: int = MAX_EFFECTS, seed: int = 0, plots: bool = True, progress=None) -> dict:
    """Diagnose a log against a model; write the report files when ``out_dir`` is given.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
        Measured record.
    model : dict
        Checked model tables (:func:`lae_jax.io.model_file.read_model`).
    out_dir : str or Path, optional
        Writes ``diagnosis.json``, ``residual.csv``, ``extended_model.toml``, ``summary.txt`` and
        PNGs there.
    cutoff_hz : float
        Low-pass cut-off of the estimates.
    min_gain : float
        Significance threshold (see :func:`search`).
    max_effects : int
        Most effects added.
    seed : int
        Bootstrap seed.
    plots : bool
        Write the PNGs.
    progress : callable, optional
        Called with a short text after each fit.

    Returns
    -------
    dict
        Content of ``diagnosis.json``.
    """
    check_log_against_model(log, model)
    rig = rig_model(model)
    controller = controller_of(model)
    ref = _reference(log, controller)
    u_max = model["controller"]["u_max"] if controller is not None else math.inf
    u_law = None
    if controller is not None and ref is not None:
        u_law = np.asarray(rs.controller_law(controller, log.x, ref, log.Ts, u_max))
    prep = idf.prepare(log.t, log.x, log.u, log.Ts, u_law=u_law, cutoff_hz=cutoff_hz, u_max=u_max)
    found = search(prep, rig, min_gain, max_effects, seed=seed, progress=progress)
    before, final = found["before"], found["final"]
    kept = [e["name"] for e in found["effects"] if e["significant"]]
    # each step's model refitted on every usable sample (to compare with a published model)
    everything = prep._replace(train=prep.train | prep.held, train_u=prep.train_u | prep.held_u)
    whole = []
    for e in found["effects"]:
        if e["significant"]:
            f = idf.fit(everything, e["rig"])
            whole.append({"effects": [w["name"] for w in found["effects"][:len(whole) + 1]], **_plant(f.rig),
                          **PARAMS[e["name"]](f.rig)})
    x_before, mode = resimulate(log, model, rig, prep)
    x_after, _ = resimulate(log, model, final.rig, prep)
    held = np.arange(log.t.shape[0]) >= int(round(idf.TRAIN_FRACTION * log.t.shape[0]))
    pos = lambda xs: float(np.sqrt(np.mean((xs - log.x)[held] ** 2)))  # noqa: E731
    report = {
        "cause": kept[0] if kept else "none",
        "effects": [{k: v for k, v in e.items() if k != "rig"} for e in found["effects"]],
        "rmse_before": before.rmse_held,
        "rmse_after": final.rmse_held,
        "gain": 1.0 - final.rmse_held / before.rmse_held,
        "position_rmse_before": pos(x_before),
        "position_rmse_after": pos(x_after),
        "simulation": mode,
        "model_before": _plant(rig),
        "model_after": _plant(final.rig),
        "whole_record_fits": whole,
        "settings": {"cutoff_hz": cutoff_hz, "min_gain": min_gain, "train_fraction": idf.TRAIN_FRACTION,
                     "bootstrap": BOOTSTRAP, "block_s": BLOCK_S, "moving_fraction": idf.MOVING_FRACTION,
                     "controller_residual": u_law is not None},
        "rounds": found["rounds"],
        "units": {"rmse": "N (held-out block, the last 30 % of the log)", "position_rmse": "m"},
    }
    report["summary"] = summary_text(report)
    if out_dir is not None:
        out = Path(out_dir)
        write_json_atomic(out / "diagnosis.json", report)
        write_text_atomic(out / "residual.csv", _residual_csv(log, prep, before, final))
        write_model(out / "extended_model.toml", model_tables(final.rig, model, kept))
        write_text_atomic(out / "summary.txt", report["summary"])
        if plots:
            from tuning.diagnose.plots import write_plots

            write_plots(out, log, prep, before, final, x_before, x_after, report)
    return report


def _plant(rig: ef.RigModel) -> dict:
    return {"mass": float(rig.mass), "viscous": float(rig.viscous), "coulomb": float(rig.coulomb),
            "offset": float(rig.offset)}


def _residual_csv(log, prep, before: idf.Fit, after: idf.Fit) -> str:
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "residual_before", "residual_after", "used"])
    used = (np.asarray(prep.train) | np.asarray(prep.held)).astype(int)
    for row in zip(log.t, before.residual, after.residual, used):
        w.writerow([f"{row[0]:.9g}", f"{row[1]:.9g}", f"{row[2]:.9g}", row[3]])
    return buf.getvalue()


WHAT = {
    "coulomb": "a Coulomb friction force: a constant force opposing the motion, that the model has no term for",
    "viscous": "the viscous friction (damping) coefficient is wrong",
    "mass": "the moving mass is wrong",
    "offset": "a constant force offset (gravity on an incline, a cable, an amplifier offset)",
    "stribeck": "a Stribeck hump: friction that rises towards the break-away force at low speed",
    "cogging": "a cogging force, periodic in position, acting on the mover",
    "encoder_cyclic": "a cyclic error of the encoder: the measured position is off by a periodic error, "
                      "which shows in the acceleration estimate growing with v^2",
    "input_delay": "a delay between the controller output and the force",
    "input_disturbance": "a signal in the logged controller output that the controller law does not produce",
}


def summary_text(report: dict) -> str:
    """One-page text summary of a diagnosis.

    Parameters
    ----------
    report : dict
        Content of ``diagnosis.json``.

    Returns
    -------
    str
    """
    lines = ["Diagnosis of the simulation against the measured log", ""]
    kept = [e for e in report["effects"] if e["significant"]]
    if not kept:
        lines.append("The model explains the log: no effect of the vocabulary lowers the held-out force residual "
                     f"significantly (by at least {100 * report['settings']['min_gain']:.0f} % at 95 % confidence).")
    for i, e in enumerate(kept, 1):
        params = ", ".join(f"{k} = {v:.4g}" for k, v in e["params"].items())
        lines.append(f"{i}. {e['name']}: {WHAT[e['name']]}.")
        lines.append(f"   Fitted {params}. Held-out RMS force residual {e['rmse_before']:.4g} -> {e['rmse_after']:.4g} N "
                     f"({100 * e['gain']:.1f} % lower; 95 % interval of the ratio {e['ratio_ci95'][0]:.3f}"
                     f"-{e['ratio_ci95'][1]:.3f}).")
    rejected = [e for e in report["effects"] if not e["significant"]]
    if rejected and kept:
        e = rejected[0]
        change = (f"would lower the residual by {100 * e['gain']:.1f} % only" if e["gain"] > 0.0005
                  else "would not lower the residual")
        lines.append(f"Nothing significant is left: the best further candidate, {e['name']}, {change}.")
    lines += ["", f"Overall: held-out RMS force residual {report['rmse_before']:.4g} N -> {report['rmse_after']:.4g} N "
              f"(gain {100 * report['gain']:.1f} %).",
              f"Re-simulated ({report['simulation'].replace('_', ' ')}): RMS position error on the held-out block "
              f"{report['position_rmse_before']:.3g} m -> {report['position_rmse_after']:.3g} m.",
              "", "Model before: " + ", ".join(f"{k} {v:.4g}" for k, v in report["model_before"].items()),
              "Model after:  " + ", ".join(f"{k} {v:.4g}" for k, v in report["model_after"].items())]
    return "\n".join(lines) + "\n"
