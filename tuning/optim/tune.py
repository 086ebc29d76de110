"""``lae-tune tune``: the main job.

1. Open loop: the estimator's bandwidth, damping and (for the combined estimator) thresholds are
   searched on a training batch of the default profile family, by random search and by the
   cross-entropy method (hard rule, vmapped), then refined by gradient (optax, smooth rule with an
   annealed temperature) from the best search point.
2. Closed loop: among a shortlist of estimator gains whose open-loop objective is within 15 % of
   the best, and a grid of Ka, the pair with the best hard closed-loop objective on perturbed
   plants is chosen, under the limits on ripple, saturation and linearised margins
   (:data:`lae_jax.control.scores.LIMITS`); Ka acts on the LAE output, as in the paper's Fig. 14.  Ka
   is then refined by gradient on the smooth surrogate (smooth quantiser, soft stop time) and the
   refinement is kept only if the hard objective improves.
3. Everything is re-evaluated with the hard quantiser and hard switching on held-out profiles and
   plants (:mod:`tuning.optim.evaluate`), beside the paper's gains, and exported.

Targets: ``"both"`` (default) exports two LAEs that run on the same counts: the estimation LAE
of step 1 (its output is the reported acceleration) and a loop LAE whose output Ka multiplies,
chosen in step 2 among the estimation shortlist and the slower, better damped
:data:`LOOP_BANDWIDTHS_HZ` x :data:`LOOP_DAMPINGS` designs (the ``loop`` block of ``gains.json``,
left out when the two coincide).  ``"estimation"`` and ``"loop"`` export one LAE that serves both
uses, tuned for the estimate or for the loop.
"""
from __future__ import annotations

import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax.control.linear import lae_margins
from lae_jax.control.loop import check_edge_slots
from lae_jax.control.scores import SCORED_FIELDS, loop_scores, ripple
from lae_jax.estimation_set import estimation_set
from lae_jax.devices import device_report
from lae_jax.io.atomic import save_figure_atomic, write_json_atomic, write_text_atomic
from lae_jax.encoder.quantizer import quantizer
from lae_jax.plant.effects import absent_forces
from lae_jax.rig_setup import paper_setup, with_spread

from tuning.figures import shared_legend
from tuning.progress import stage_bar
from tuning.optim import generalise as gen
from tuning.optim import objectives as obj
from tuning.optim.evaluate import evaluate
from tuning.optim.gainsfile import SCHEMA_VERSION as GAINS_SCHEMA_VERSION, make_gains, write_gains
from tuning.optim.gradient import gradient_tune, make_step
from tuning.optim.search import batched, cross_entropy, cross_entropy_plan, describe, random_search
from tuning.optim.space import (ESTIMATOR_PARAMS, NAMES, PAPER, TunableGains, bounds_for, from_unconstrained, mask,
                                to_unconstrained)

MAPPING = "pole_matched"
KA_INDEX = NAMES.index("Ka")
#: Top of the Ka grid on the paper rig (V s^2/m); a rig's grid scales with its mass over force constant.
KA_GRID_MAX = 60.0


def _open_loop_stage(data, spec, estimator, seed, budget, grad_steps, bar, bounds=None):
    hard_one = lambda th: gen.bounded_objective(from_unconstrained(th, bounds), data, spec, estimator, mapping=MAPPING)  # noqa: E731
    soft_one = lambda th, temp: gen.bounded_objective(  # noqa: E731
        from_unconstrained(th, bounds), data, spec, estimator, "smooth", temp, mapping=MAPPING)
    hard_batch, hard = batched(hard_one), jax.jit(hard_one)
    theta0 = to_unconstrained(PAPER, bounds)
    active = mask(ESTIMATOR_PARAMS[estimator])
    keys = jax.random.split(jax.random.PRNGKey(seed), 3)
    paper_value = float(hard(theta0))
    rs = random_search(hard_batch, keys[0], theta0, active, budget, progress=bar)
    ce = cross_entropy(hard_batch, keys[1], theta0, active, *cross_entropy_plan(budget), progress=bar)
    seed_theta = rs.theta if rs.value < ce.value else ce.theta
    step = make_step(soft_one)  # both runs share one compiled step
    gr = gradient_tune(soft_one, hard, seed_theta, active, grad_steps, progress=bar, step=step)
    gr_cold = gradient_tune(soft_one, hard, theta0, active, grad_steps, progress=bar, step=step)
    candidates = {"random_search": rs, "cross_entropy": ce, "gradient_from_search": gr, "gradient_from_paper": gr_cold}
    best_name = min(candidates, key=lambda k: candidates[k].value)
    best = np.asarray(candidates[best_name].theta)
    shortlist = _shortlist(best, candidates[best_name].value, rs, ce, bounds=bounds)
    temp_end = 0.02
    stage = {
        "paper_objective": paper_value,
        "methods": {
            name: {"best_objective": r.value, "evaluations": r.evaluations, "gains": describe(r.theta, bounds),
                   "history": [list(h) for h in r.history]}
            for name, r in candidates.items()
        },
        "chosen": best_name,
        "objective": "rms_all + rms_low_velocity + rms_low_acceleration (pooled, m/s^2), hard rule",
        "surrogate_gap": {
            "temperature": temp_end,
            "surrogate": float(soft_one(jnp.asarray(best), temp_end)),
            "hard": float(hard(jnp.asarray(best))),
        },
    }
    stage["shortlist"] = [{"open_loop_objective": v, **describe(th, bounds)} for th, v in shortlist]
    return best, shortlist, stage


def _shortlist(best, best_value, *searches, size: int = 8, slack: float = 1.15, bounds=None):
    """Distinct estimator gains whose open-loop objective is within ``slack`` of the best."""
    thetas = np.concatenate([s.thetas for s in searches] + [best[None]])
    values = np.concatenate([s.values for s in searches] + [[best_value]])
    out, keys = [], set()
    for i in np.argsort(values):
        if values[i] > slack * best_value or len(out) == size:
            break
        g = describe(thetas[i], bounds)
        key = (round(np.log(g["wb_hz"]), 1), round(g["zeta"], 1))
        if key not in keys:
            keys.add(key)
            out.append((thetas[i], float(values[i])))
    return out


#: Grid points simulated in one batch (each over every plant draw; 0.16 s a point alone, 0.09 s in
#: sixteens, on 2 cores): eight draws alone leave the loop bound by its sequence of small steps.
GRID_CHUNK = 16


@partial(jax.jit, static_argnames=("spec", "config", "absent"))
def _grid_batch(gains, draws, v_ref, a_ref, ctrl, spec, config, absent):
    """:func:`tuning.optim.objectives.loop_batch` for a batch of gains (leading axis), compiled once."""
    return jax.vmap(lambda g: obj.loop_batch(g, draws, v_ref, a_ref, spec, config, MAPPING, controller=ctrl,
                                         fields=SCORED_FIELDS, absent=absent))(gains)


def _grid_runs(points, draws, ref, spec, config, ctrl):
    """Closed loops of ``(row, gains, margins)`` points, ``GRID_CHUNK`` at a time.

    Yields ``(row, LoopResult [K, D], margins)`` in the order given; the last chunk is padded with
    its first point (one compiled shape) and the padding dropped.
    """
    absent = absent_forces(draws.plants)  # the draws are traced in _grid_batch: named once, here
    for start in range(0, len(points), GRID_CHUNK):
        part = points[start:start + GRID_CHUNK]
        gains = [g for _, g, _ in part]
        gains += gains[:1] * (GRID_CHUNK - len(gains))
        stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack([jnp.asarray(x, ref.v.dtype) for x in leaves]), *gains)
        res = _grid_batch(stacked, draws, ref.v, ref.a, ctrl, spec, config, absent)
        check_edge_slots(res, config)
        for j, (row, _, margin) in enumerate(part):
            yield row, jax.tree_util.tree_map(lambda f, j=j: f[j], res), margin


def _ka_stage(shortlist, draws, spec, estimator, n_grid, grad_steps, bar, setup=None):
    """Pick (estimator gains from the shortlist, Ka on a grid) by the hard closed-loop objective."""
    setup = setup or paper_setup(spec)
    bounds = bounds_for(setup)
    limits, window, ctrl = setup.limits, setup.ripple_window, setup.controller
    ref = obj.calibration(spec, vmax=setup.vmax)
    config = obj.loop_config(setup)
    lo, hi, _ = bounds["Ka"]
    grid = np.linspace(lo, KA_GRID_MAX * setup.ka_scale, n_grid)
    margins = lambda g: lae_margins(g.wb_hz, g.zeta, g.Ka, spec, plant=setup.rig, mapping=MAPPING,  # noqa: E731
                                    controller=ctrl, law=setup.law)
    scores_of = lambda g, cfg=config: loop_scores(  # noqa: E731
        obj.loop_batch(g, draws, ref.v, ref.a, spec, cfg, MAPPING, controller=ctrl, fields=SCORED_FIELDS), ref.v, spec,
        ripple_window=window)
    reference = obj.reference_scores(scores_of(obj.baseline_gains(setup)), spec.Ts)
    rows, points = [], []  # points: (row, gains, margins) of the pairs worth simulating
    for rank, (theta, ol_value) in enumerate(shortlist):
        base = from_unconstrained(jnp.asarray(theta), bounds)
        for ka in grid:
            g = base._replace(Ka=float(ka))
            margin = margins(g)
            row = {"candidate": rank, "wb_hz": float(base.wb_hz), "zeta": float(base.zeta), "Ka": float(ka),
                   "open_loop_objective": ol_value, "gain_margin_db": margin.gain_margin_db,
                   "phase_margin_deg": margin.phase_margin_deg}
            rows.append(row)
            if margin.gain_margin_db < limits["gain_margin_db"] or margin.phase_margin_deg < limits["phase_margin_deg"]:
                row.update(objective=None, feasible=False, simulated=False)
                bar.update()  # the linearised loop already fails its margins: no need to simulate
            else:
                points.append((row, g, margin))
    for row, res, margin in _grid_runs(points, draws, ref, spec, config, ctrl):
        scores = loop_scores(res, ref.v, spec, ripple_window=window)
        value, violations = obj.closed_loop_score(scores, margin, limits, reference)
        row.update(objective=value, feasible=not any(violations.values()), simulated=True,
                   stop_region_p95_ms=float(np.nanpercentile(scores["stop_region_ms"], 95)),
                   ripple_p95_v=float(np.percentile(scores["ripple_rms_v"], 95)),
                   saturation_p95=float(np.percentile(scores["saturation_fraction"], 95)))
        bar.update()
    simulated = [r for r in rows if r["simulated"]]
    if not simulated:
        raise ValueError("no (estimator gains, Ka) pair meets the margin limits; widen the search")
    best_row = min(simulated, key=lambda r: (r["objective"], r["open_loop_objective"]))
    theta = np.asarray(shortlist[best_row["candidate"]][0])

    # gradient refinement of Ka on the smooth surrogate (smooth quantiser, soft stop time)
    settle = int(round(obj.CLOSED_LOOP_SETTLE_S / spec.Ts))
    soft_config = obj.loop_config(setup, quantizer=quantizer("smooth", 0.3))
    keep = jnp.zeros(ref.v.shape[0], bool).at[settle:].set(True)[:, None]

    def surrogate(th, temperature):
        g = from_unconstrained(th, bounds)
        res = obj.loop_batch(g, draws, ref.v, ref.a, spec, soft_config, MAPPING, controller=ctrl, fields=SCORED_FIELDS)
        stop_ms = 1e3 * metrics.soft_stop_time(res.v, spec.Ts, spec.resolution, 0.25, keep)
        err = jnp.sqrt(jnp.mean(jnp.where(keep, (ref.v[:, None] - res.v) ** 2, 0.0)) / jnp.mean(keep))
        rip = jnp.sqrt(jnp.mean(jnp.where(keep, ripple(res.u, window) ** 2, 0.0), axis=0) / jnp.mean(keep))
        penalty = jnp.mean(jax.nn.relu(rip / limits["ripple_rms_v"] - 1.0))
        del temperature  # the Ka stage has no switching temperature of its own
        return (jnp.mean(stop_ms) / reference["stop_region_p95_ms"] + err / reference["rms_velocity_error"]
                + 100.0 * penalty)

    def hard_value(th):
        g = from_unconstrained(jnp.asarray(th), bounds)
        return obj.closed_loop_score(scores_of(g), margins(g), limits, reference)[0]

    start = np.asarray(theta).copy()
    ka_frac = min(max((best_row["Ka"] - lo) / (hi - lo), 1e-4), 1 - 1e-4)
    start[KA_INDEX] = np.log(ka_frac / (1 - ka_frac))
    active = mask(("Ka",))
    gr = gradient_tune(surrogate, hard_value, start, active, grad_steps, learning_rate=0.1,
                       record_every=max(1, grad_steps // 4), progress=bar)
    # the grid's runs are batched and the gradient's are not: a gain within rounding is no gain
    improved = gr.value < best_row["objective"] - 1e-9 * abs(best_row["objective"])
    chosen = gr.theta if improved else start
    stage = {
        "grid": rows,
        "grid_best": best_row,
        "gradient": {"best_objective": gr.value, "evaluations": gr.evaluations, "history": [list(h) for h in gr.history],
                     "Ka": describe(gr.theta, bounds)["Ka"]},
        "chosen": "gradient" if improved else "grid",
        "objective": ("p95 stop region / reference's + mean RMS velocity error / reference's + 100 * relative "
                      "limit violations (reference: the rig's controller with the paper's estimator gains, same draws)"),
        "reference": reference,
        "limits": limits,
        # at the grid's pair the gradient's first step has the surrogate's value already
        "surrogate_gap": {"surrogate": float(surrogate(jnp.asarray(chosen), 0.0)) if improved else gr.history[0][1],
                          "hard": float(hard_value(chosen))},
    }
    return np.asarray(chosen), stage


def _plots(out_dir, report, held, spec, estimator, tuned: TunableGains, seed, vmax=0.1, held_data=None,
           held_shape=(64, 2500), blend=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # convergence of the open-loop stage
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, m in report["open_loop_stage"]["methods"].items():
        h = np.asarray([row[:2] if len(row) == 2 else (row[0], row[2]) for row in m["history"]], float)
        ax.plot(h[:, 0], h[:, 1], "o-", ms=3, label=f"{name} ({m['evaluations']} evaluations)")
    ax.axhline(report["open_loop_stage"]["paper_objective"], color="k", ls="--", label="paper gains")
    ax.set_xlabel("objective evaluations (gradient: steps)")
    ax.set_ylabel("training objective (m/s$^2$)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("Convergence of the open-loop stage", fontsize=10)
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "convergence.png")

    # held-out errors against the paper's gains
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.5), layout="constrained")
    keys = ("rms_all", "rms_low_velocity", "rms_low_acceleration", "max_error")
    x = np.arange(len(keys))
    for i, name in enumerate(("paper", "tuned")):
        lae_loop = held[name]["loop_lae"]
        label = (f"{name} gains (in the loop: Ka = {held[name]['gains']['Ka']:.1f} on the LAE {lae_loop['wb_hz']:.0f} Hz, "
                 f"zeta {lae_loop['zeta']:.2f})")
        a1.bar(x + 0.38 * i, [held[name]["open_loop"][k]["p95"] for k in keys], 0.38, label=label)
        c = held[name]["closed_loop"]["stop_region_ms"]
        a2.bar(np.arange(3) + 0.38 * i, [c["mean"], c["median"], c["p95"]], 0.38, label=label)
    a1.set_xticks(x + 0.19, keys, rotation=15, fontsize=8)
    a1.set_ylabel("95th percentile over held-out profiles (m/s$^2$)")
    a1.set_yscale("log")
    a2.set_xticks(np.arange(3) + 0.19, ["mean", "median", "p95"])
    a2.set_ylabel("stop region over plant draws (ms)")
    shared_legend(fig, (a1, a2), ncol=1)
    fig.suptitle("Held-out evaluation, hard quantiser and hard switching", fontsize=10)
    save_figure_atomic(fig, out_dir / "errors_vs_paper.png")

    # estimates on one held-out profile
    from tuning.optim.evaluate import held_out_key

    data = held_data
    if data is None:  # the held-out set evaluate drew (compiled already): its first profile is plotted
        data = estimation_set(jax.random.split(held_out_key(seed))[0], *held_shape, spec, vmax=vmax)
    t = np.arange(data.a_true.shape[0]) * spec.Ts
    fig, ax = plt.subplots(figsize=(9, 4))
    for name, g in (("paper gains", PAPER), ("tuned gains", tuned)):
        if name == "tuned gains" and blend is not None:
            from tuning.optim.blend_stage import blend_estimate

            a = blend_estimate(blend, data, spec)
        else:  # beside the blend, the paper's gains run the paper's combined estimator
            a, _ = obj.estimate(g, data, spec, estimator if blend is None else "combined", mapping=MAPPING)
        ax.plot(t, np.asarray(a[:, 0]), lw=0.7, label=name if blend is None else
                {"paper gains": "paper gains, combined estimator", "tuned gains": "tuned blend"}[name])
    ax.plot(t, np.asarray(data.a_true[:, 0]), "k--", lw=1, label="truth")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("acceleration (m/s$^2$)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"{estimator} estimator on a held-out profile", fontsize=10)
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "heldout_estimates.png")

    if "ka_stage" not in report:  # --tune-controller: no Ka grid (tuning.optim.controller_tune)
        return
    # the Ka grid
    chosen = report["ka_stage"]["grid_best"]["candidate"]
    every = [r for r in report["ka_stage"]["grid"] if r["candidate"] == chosen]
    rows = [r for r in every if r["simulated"]]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True, layout="constrained")
    ka = [r["Ka"] for r in rows]
    a1.plot(ka, [r["stop_region_p95_ms"] for r in rows], "o-", label="stop region p95 (ms)")
    a1.set_ylabel("stop region p95 (ms)")
    a2.plot(ka, [r["ripple_p95_v"] for r in rows], "o-", color="C1", label="ripple p95 (V)")
    a2.axhline(report["ka_stage"]["limits"]["ripple_rms_v"], color="C1", ls=":", label="ripple limit")
    a2b = a2.twinx()
    a2b.plot([r["Ka"] for r in every], [r["phase_margin_deg"] for r in every], "s--", color="g",
             label="phase margin (deg); beyond its limit Ka is not simulated")
    a2b.axhline(report["ka_stage"]["limits"]["phase_margin_deg"], color="g", ls=":", label="phase margin limit")
    a2b.set_ylabel("phase margin (deg)")
    a2.set_xlabel("Ka (units of u per m/s$^2$)")
    a2.set_ylabel("ripple (V)")
    for ax in (a1, a2):
        ax.axvline(report["tuned"]["Ka"], color="k", lw=0.8, label="tuned Ka")
        ax.grid(alpha=0.3)
    shared_legend(fig, (a1, a2, a2b), ncol=2)
    loop = report["ka_stage"]["grid_best"]
    fig.suptitle(f"Ka against stop region, ripple and margin (training plants; loop LAE {loop['wb_hz']:.0f} Hz, "
                 f"zeta {loop['zeta']:.2f})", fontsize=10)
    save_figure_atomic(fig, out_dir / "ka_tradeoff.png")


TARGETS = ("estimation", "loop", "both")
#: LAE designs tried for the loop target: the loop wants a slower, better damped LAE than estimation.
LOOP_BANDWIDTHS_HZ = (20.0, 30.0, 40.0, 50.0, 60.0, 80.0)
LOOP_DAMPINGS = (0.5, 0.707, 1.0)


def _loop_designs():
    """The (wb, zeta) loop designs, in the order of :func:`_loop_shortlist`."""
    return [(float(wb), float(zeta)) for wb in LOOP_BANDWIDTHS_HZ for zeta in LOOP_DAMPINGS]


def _loop_shortlist(data, spec, estimator, bounds=None, bar=None):
    """(wb, zeta) designs for the loop target, with their open-loop objective for reference."""
    out = []
    for wb, zeta in _loop_designs():
        g = PAPER._replace(wb_hz=wb, zeta=zeta)
        out.append((np.asarray(to_unconstrained(g, bounds)), float(obj.open_loop_objective(g, data, spec, estimator, mapping=MAPPING))))
        if bar is not None:
            bar.update()
    return out


#: Motion files' encoder phases come from PRNGKey(seed + MOTION_SALT): never a tuning or held-out key.
MOTION_SALT = 2_000_003


def read_motion(motion, truth, setup, duration_s, seed, train_fraction: float = 0.7):
    """The user's training and held-out windows (:mod:`lae_jax.motion_files`), read before any work.

    Parameters
    ----------
    motion : sequence of str or Path
        Motion files.
    truth : {"reference", "closed_loop"}
        Truth of the windows.
    setup : lae_jax.rig_setup.RigSetup
        The rig (its spec, and its closed loop for ``truth = "closed_loop"``).
    duration_s : float
        Window length in s.
    seed : int
        Run seed (the encoder phases come from ``PRNGKey(seed + MOTION_SALT)``).
    train_fraction : float
        Share of each log for training; 0: every window held out (``evaluate``).

    Returns
    -------
    tuple
        ``(MotionSets, label)``.
    """
    from lae_jax.motion_files import motion_sets

    sets = motion_sets(motion, setup.spec, duration_s, jax.random.PRNGKey(seed + MOTION_SALT), truth, train_fraction,
                       plant=setup.rig, controller=setup.controller, config=obj.loop_config(setup))
    names = ", ".join(log["name"] for log in sets.info["logs"])
    how = "split by time" if train_fraction else "every window held out"
    label = f"motion files {names} ({truth} truth, windows of {duration_s:g} s, {how})"
    return sets, label


def tune_peer(out_dir, name, seed=0, n_profiles=32, duration_s=1.0, budget=512, grad_steps=60, eval_profiles=64,
              progress=True, setup=None, motion=None) -> dict:
    """Tune a peer estimator with the same data and budget as the LAE, evaluate and export it.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (``gains.json`` with the peer's ``params``, ``report.json``; for
        ``lae_edge_blend`` also ``lae_gains.h``, :mod:`tuning.optim.export_blend`).
    name : str
        Registered peer (see :mod:`tuning.optim.registry`).
    seed, n_profiles, duration_s, budget, grad_steps, eval_profiles, progress, setup
        As in :func:`tune`.
    motion : tuple, optional
        ``(MotionSets, label)`` of :func:`tune`'s ``motion`` files: their windows replace the
        training and held-out profiles.

    Returns
    -------
    dict
        The report.
    """
    from tuning.optim import registry
    from tuning.optim.compare import tune_entry, tune_entry_steps
    from tuning.optim.evaluate import held_out_key
    from tuning.optim.evaluate_peer import peer_held_out

    for label, val in (("n_profiles", n_profiles), ("budget", budget), ("eval_profiles", eval_profiles)):
        if not isinstance(val, int) or val < 1:
            raise ValueError(f"{label} must be an integer >= 1, got {val!r}")
    entry = registry.get(name)
    setup = setup or paper_setup()
    spec, vmax = setup.spec, setup.vmax
    n_periods = int(round(duration_s / spec.Ts))
    started = time.perf_counter()
    k_data, _ = jax.random.split(jax.random.PRNGKey(seed))
    family = f"lae_jax.profiles.random_family (vmax {vmax:g} m/s)"
    if motion is None:
        train = estimation_set(k_data, n_profiles, n_periods, spec, vmax=vmax)
        held = estimation_set(jax.random.split(held_out_key(seed))[0], eval_profiles, n_periods, spec, vmax=vmax)
    else:  # the user's windows
        (train, held), family = motion[0][:2], motion[1]
    data = registry.prepare(entry, train, spec)
    bar = stage_bar(f"tune {name}", 1, 1, "search", tune_entry_steps(entry, budget, grad_steps), not progress)
    tuned = tune_entry(entry, data, spec, seed, budget, grad_steps, progress=bar, vmax=vmax)
    bar.close()
    out = peer_held_out(entry, tuned["values"], registry.prepare(entry, held, spec), spec)
    generalisation = gen.peer_generalisation(entry, registry.estimate_values(entry, tuned["values"]), train, spec,
                                             seed, vmax)
    generalisation["bounds"] = gen.box_report(tuned["values"], entry.bounds, [p for p in entry.params if p not in entry.held])
    report = {"estimator": name, "tuning": tuned, "held_out": out, "rig": setup.describe(), "profiles": family,
              "motion": None if motion is None else motion[0].info,
              "generalisation": generalisation,
              "devices": device_report(), "seconds": time.perf_counter() - started}
    gains = {"schema_version": GAINS_SCHEMA_VERSION, "estimator": name, "Ts": spec.Ts, "resolution": spec.resolution,
             "clock_period": spec.clock_period, "substeps": spec.substeps, "params": tuned["values"],
             "provenance": {"seed": seed, "profile_family": family,
                            "objective": "rms_all + rms_low_velocity + rms_low_acceleration (pooled), hard",
                            "metrics": out["tuned"]["pooled"]}}
    if "validation_choice" in tuned:  # the held tunables, set on validation motion
        gains["provenance"]["validation_choice"] = {k: tuned["validation_choice"][k] for k in ("set", "criterion")}
    out_dir = Path(out_dir)
    if name == "lae_edge_blend":  # the one peer with a firmware header; checked before anything is written
        from tuning.optim.export import header_text

        header = header_text(gains)
    write_gains(out_dir / "gains.json", gains)
    if name == "lae_edge_blend":
        write_text_atomic(out_dir / "lae_gains.h", header)
    write_json_atomic(out_dir / "report.json", report)
    return report


def tune(out_dir, estimator: str = "combined", seed: int = 0, n_profiles: int = 32, duration_s: float = 1.0,
         budget: int = 512, grad_steps: int = 60, n_plants: int = 8, ka_grid: int = 13, ka_steps: int = 8,
         eval_profiles: int = 64, eval_plants: int = 32, target: str = "both", progress: bool = True,
         setup=None, spread: float | None = None, tune_controller: bool = False, motion=None,
         motion_truth: str = "reference", blend: bool = True) -> dict:
    """Tune, evaluate and export; write ``gains.json``, ``lae_gains.h``, ``report.json`` and PNGs.

    Parameters
    ----------
    out_dir : str or Path
        Output folder.
    estimator : {"lae", "combined"}
        Estimator to tune.
    seed : int
        Seed of the training profiles, plants and searches.
    n_profiles : int
        Training profiles.
    duration_s : float
        Length of each profile in seconds.
    budget : int
        Evaluations of each batched search (random search; the cross-entropy method gets the
        same number).
    grad_steps : int
        Gradient steps of the open-loop stage.
    n_plants : int
        Training plant draws for Ka.
    ka_grid : int
        Points of the Ka grid.
    ka_steps : int
        Gradient steps refining Ka.
    eval_profiles, eval_plants : int
        Size of the held-out evaluation.
    target : {"both", "estimation", "loop"}
        What the exported estimator gains serve.  ``"both"`` (default): two LAEs on the same
        counts, the best open-loop estimate for the reported acceleration and, in the ``loop``
        block of ``gains.json``, the LAE design (from the estimation shortlist or the loop
        designs) and Ka with the best closed loop.  ``"estimation"``: one LAE, the best open-loop
        estimate, then the best Ka it allows in the loop.  ``"loop"``: one LAE, the design and Ka
        with the best closed loop (the two optima conflict, see docs/tuning.md).
    progress : bool
        Show a progress bar.
    setup : lae_jax.rig_setup.RigSetup, optional
        The rig (encoder, sampling, plant, controller, limits, spread, speed); default
        :func:`lae_jax.rig_setup.paper_setup`.  A model file gives one through
        :func:`lae_jax.rig_setup.read_setup`.
    spread : float, optional
        Relative plant spread of the draws, in (0, 1) (default: the setup's).
    tune_controller : bool
        Tune the controller gains jointly with Ka and the loop LAE
        (:mod:`tuning.optim.controller_stage`, ``budget // 2`` random-search candidates,
        ``ka_steps`` gradient steps) instead of the Ka stage; ``target`` must be ``"both"``.
    motion : sequence of str or Path, optional
        The user's logs (:mod:`lae_jax.motion_files`): windows of ``duration_s`` from the first
        70 % of each replace the training profiles, those from the rest the held-out profiles of
        the open-loop evaluation (``n_profiles`` and ``eval_profiles`` are then unused).
    motion_truth : {"reference", "closed_loop"}
        Truth of the windows: the reference, or the rig model's closed loop driven by it.
    blend : bool
        Also tune the blended edge LAE and report it instead of the M/T design where validation
        says so (:mod:`tuning.optim.blend_stage`; not for ``target="loop"``).  False: the paper's
        system only.

    Returns
    -------
    dict
        The report.
    """
    from tuning.optim import blend_stage as bs
    from tuning.optim.export import write_header

    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    if tune_controller and (estimator not in ESTIMATOR_PARAMS or target != "both"):
        raise ValueError(f"tune_controller needs estimator 'lae' or 'combined' and target 'both' (the loop LAE is "
                         f"tuned with the controller), got estimator {estimator!r}, target {target!r}")
    from tuning.optim import registry

    registry.get(estimator)  # a clear error for unknown names
    # motion files are read and checked before any work, so a bad file writes nothing
    user_motion = None if motion is None else read_motion(motion, motion_truth, with_spread(setup or paper_setup(),
                                                                                               spread), duration_s, seed)
    if estimator not in ESTIMATOR_PARAMS:
        return tune_peer(out_dir, estimator, seed, n_profiles, duration_s, budget, grad_steps, eval_profiles, progress,
                         setup=with_spread(setup or paper_setup(), spread), motion=user_motion)
    for name, val in (("n_profiles", n_profiles), ("budget", budget), ("grad_steps", grad_steps), ("n_plants", n_plants),
                      ("ka_grid", ka_grid), ("ka_steps", ka_steps), ("eval_profiles", eval_profiles),
                      ("eval_plants", eval_plants)):
        if not isinstance(val, int) or val < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {val!r}")
    setup = with_spread(setup or paper_setup(), spread)
    spec, bounds = setup.spec, bounds_for(setup)
    n_periods = int(round(duration_s / spec.Ts))
    out_dir = Path(out_dir)
    started = time.perf_counter()
    iterations, population = cross_entropy_plan(budget)
    bar = stage_bar("tune", 1, 4, "open-loop search", budget + iterations * population + 2 * grad_steps, not progress)
    k_data, k_plants = jax.random.split(jax.random.PRNGKey(seed))
    family = f"lae_jax.profiles.random_family (vmax {setup.vmax:g} m/s)"
    if user_motion is None:
        data = estimation_set(k_data, n_profiles, n_periods, spec, vmax=setup.vmax)
    else:  # the user's training windows replace the family's training batch
        data, family = user_motion[0].train, user_motion[1]
    best, shortlist, ol_stage = _open_loop_stage(data, spec, estimator, seed, budget, grad_steps, bar, bounds)
    bar.close()
    loop_designs = 0 if tune_controller or target == "estimation" else len(_loop_designs())
    blend = blend and target != "loop"
    steps = 1 + loop_designs + (bs.blend_steps(budget, grad_steps) if blend else 0)
    bar = stage_bar("tune", 2, 4, "validation" + (", blend" if blend else "") + (" and loop designs" if loop_designs
                                                                                   else ""), steps, not progress)
    # the design is chosen on validation motion of other kinds, not on training (docs/tuning.md)
    chosen_gains, exported, val_set = gen.validation_stage(ol_stage, shortlist, spec, estimator, seed, n_periods,
                                                          setup.vmax, MAPPING, bounds)
    bar.update()
    blend_values = None  # the blend's values where it replaces the M/T design's output
    if blend:
        blend_values, ol_stage["blend"] = bs.blend_stage(data, val_set.data, chosen_gains, exported, spec, seed, budget,
                                                         grad_steps, setup.vmax, MAPPING, bar)
    best = np.asarray(to_unconstrained(chosen_gains, bounds))
    n_estimation = len(shortlist)
    if tune_controller:
        from tuning.optim.controller_tune import tune_controller_run

        bar.close()
        return tune_controller_run(out_dir, estimator, setup, best, ol_stage, seed, n_periods, n_plants,
                                   max(4, budget // 2), ka_steps, eval_profiles, eval_plants, progress, started, bounds,
                                   {"n_profiles": n_profiles, "duration_s": duration_s, "profile_family": family,
                                    "motion": None if user_motion is None else user_motion[0].info},
                                   exported=exported, training=data, validation=val_set,
                                   held_out=None if user_motion is None else (user_motion[0].held_out, user_motion[1]),
                                   blend=blend_values)
    if target == "loop":
        shortlist = _loop_shortlist(data, spec, estimator, bounds, bar)
        ol_stage["shortlist"] = [{"open_loop_objective": v, **describe(th, bounds)} for th, v in shortlist]
    elif target == "both":  # the loop LAE may come from either list
        designs = _loop_shortlist(data, spec, estimator, bounds, bar)
        ol_stage["loop_designs"] = [{"open_loop_objective": v, **describe(th, bounds)} for th, v in designs]
        shortlist = shortlist + designs
    bar.close()
    draws = obj.draw_plants(k_plants, n_plants, spec, nominal=setup.rig, spread=setup.spread)
    bar = stage_bar("tune", 3, 4, "Ka grid", ka_grid * len(shortlist) + ka_steps, not progress)
    theta, ka_stage = _ka_stage(shortlist, draws, spec, estimator, ka_grid, ka_steps, bar, setup)
    bar.close()
    tuned = TunableGains(**describe(theta, bounds))
    loop_lae = None  # (wb_hz, zeta) of a separate loop LAE
    if target == "both":
        for row in ka_stage["grid"]:
            row["origin"] = "estimation_shortlist" if row["candidate"] < n_estimation else "loop_designs"
        grid_best = ka_stage["grid_best"]
        ka = grid_best["Ka"] if ka_stage["chosen"] == "grid" else float(tuned.Ka)  # the grid's exact value
        chosen, tuned = tuned, TunableGains(**describe(best, bounds))._replace(Ka=ka)
        if grid_best["candidate"] >= n_estimation:  # exact design values, not their sigmoid round trip
            chosen = chosen._replace(**dict(zip(("wb_hz", "zeta"), _loop_designs()[grid_best["candidate"] - n_estimation])))
        if not same_design(chosen, tuned):
            loop_lae = (float(chosen.wb_hz), float(chosen.zeta))
    if target == "loop":  # the loop design keeps the paper's thresholds: Ka acts on the LAE alone
        tuned = tuned._replace(vmin=PAPER.vmin, C=PAPER.C)
    if estimator == "lae" or exported == "lae":
        tuned = tuned._replace(vmin=PAPER.vmin, C=PAPER.C)
    design, design_gains = exported, tuned  # the M/T design; the reported estimator may be the blend
    exported, tuned = bs.reported(design, design_gains, blend_values)
    held = evaluate(tuned, exported, seed, eval_profiles, n_periods, eval_plants, MAPPING, progress, spec,
                    loop_lae=loop_lae, setup=setup, desc="tune 4/4: held-out evaluation",
                    held_out=None if user_motion is None else (user_motion[0].held_out, user_motion[1]),
                    blend=blend_values)
    loop_wb, loop_zeta = loop_lae if loop_lae is not None else (float(tuned.wb_hz), float(tuned.zeta))
    report = {
        "estimator": estimator,
        "exported_estimator": exported,
        "lae_design": design,
        "target": target,
        "tuned": {k: float(v) for k, v in tuned._asdict().items()},
        "paper": {k: float(v) for k, v in obj.baseline_gains(setup)._asdict().items()},
        "loop_lae": {"wb_hz": loop_wb, "zeta": loop_zeta, "Ka": float(tuned.Ka),
                     "separate": loop_lae is not None,
                     "origin": (ka_stage["grid_best"].get("origin", "shortlist") if loop_lae is not None
                                else "estimation LAE")},
        "setup": {"seed": seed, "n_profiles": n_profiles, "duration_s": duration_s, "budget": budget,
                  "grad_steps": grad_steps, "n_plants": n_plants, "ka_grid": ka_grid, "ka_steps": ka_steps,
                  "mapping": MAPPING, "profile_family": family,
                  "motion": None if user_motion is None else user_motion[0].info,
                  "rig": "lae_jax.plant.rig.paper_rig" if setup.name == "paper" else setup.name,
                  "bounds": {k: list(v[:2]) for k, v in bounds.items()}, "rig_setup": setup.describe()},
        "open_loop_stage": ol_stage,
        "ka_stage": ka_stage,
        "held_out": held,
        "generalisation": bs.run_generalisation(design_gains, design, blend_values, data, val_set, spec, seed,
                                                setup.vmax, MAPPING, bounds,
                                                ol_stage.get("blend", {}).get("noise_gain")),
        "devices": device_report(),
        "seconds": time.perf_counter() - started,
    }
    gains = make_gains(
        exported, spec, tuned.wb_hz, tuned.zeta, tuned.vmin, tuned.C, tuned.Ka, mapping=MAPPING,
        controller=setup.controller, law=setup.law,
        loop_wb_hz=None if loop_lae is None else loop_lae[0], loop_zeta=None if loop_lae is None else loop_lae[1],
        blend=blend_values,
        provenance={"seed": seed, "target": target, "profile_family": report["setup"]["profile_family"],
                    "objective": {"open_loop": ol_stage["objective"], "closed_loop": ka_stage["objective"]},
                    "metrics": {"held_out_ratios": held["ratios"],
                                "held_out_pooled_rms": held["tuned"]["open_loop"]["pooled"],
                                "held_out_stop_region_ms": held["tuned"]["closed_loop"]["stop_region_ms"]}},
    )
    write_gains(out_dir / "gains.json", gains)
    write_header(out_dir / "lae_gains.h", {**gains, "stale_bound": True})
    write_json_atomic(out_dir / "report.json", report)
    _plots(out_dir, report, held, spec, exported, tuned, seed, setup.vmax,
           held_data=None if user_motion is None else user_motion[0].held_out, held_shape=(eval_profiles, n_periods),
           blend=blend_values)
    return report


def same_design(a: TunableGains, b: TunableGains, rel: float = 1e-9) -> bool:
    """Whether two gains describe the same LAE (bandwidth and damping equal to ``rel``).

    Parameters
    ----------
    a, b : TunableGains
        Gains to compare (the thresholds and Ka are ignored).
    rel : float
        Relative tolerance.

    Returns
    -------
    bool
    """
    return all(abs(float(x) - float(y)) <= rel * abs(float(y)) for x, y in ((a.wb_hz, b.wb_hz), (a.zeta, b.zeta)))
