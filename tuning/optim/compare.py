"""``lae-tune compare``: every registered estimator tuned the same way, compared on the same work.

Each estimator is tuned on the same training batch with the same budget (random search and the
cross-entropy method with ``budget`` evaluations each, then gradient steps where the estimator is
differentiable), then evaluated with the hard quantiser on the same held-out profiles: RMS error
overall and by region, largest error, effective delay (the best constant shift), cost per
sample, frequency response of ``a_e/a`` from sine sweeps, the noise on constant-speed motion
(quantisation only), and the shortest stop region the estimator achieves feeding the Ka term
of the paper-like rig, over a grid of Ka within the ripple and saturation limits.
"""
from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax import profiles
from lae_jax.encoder.edges import substep_times
from lae_jax.io.atomic import save_figure_atomic, write_json_atomic, write_text_atomic
from lae_jax.control.scores import SCORED_FIELDS, loop_scores
from lae_jax.estimation_set import estimation_set, estimation_set_from_motion, pooled_errors
from lae_jax.rig_setup import paper_setup
from lae_jax.sweeps import bode, sine_projection

from tuning.figures import shared_legend
from tuning.optim import objectives as obj
from tuning.optim import blend_rule, registry
from tuning.optim.evaluate import held_out_key
from tuning.optim.gradient import gradient_tune
from tuning.optim.search import batched, cross_entropy, cross_entropy_plan, random_search
from tuning.optim.space import PAPER
from tuning.optim.threads import thread_count, thread_map

LOOP_KA_GRID = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0)
def _loop_setup(name, values, setup):
    """Estimator gains, peer parameters and loop configuration for one estimator in the loop."""
    from lae_jax.peers import foaw, kalman, levant, pll

    peers = {
        "pll": lambda v: pll.PLLParams(v["bw_hz"]),
        "kalman": lambda v: kalman.KalmanParams(v["q"], 0.0),
        "kalman_edges": lambda v: kalman.KalmanParams(v["q"], 0.0),
        "levant": lambda v: levant.LevantParams(v["L"]),
        "foaw": lambda v: foaw.FOAWParams(v["d"]),
        "lae_edge_blend": lambda v: blend_rule.params_from(v, setup.spec),
    }
    rig = obj.rig_choices(setup)
    if name in peers:
        return {}, peers[name](values), obj.LoopConfig(estimator=name, **rig)
    if name == "timestamp":
        settings = (int(values["n_edges"]), int(values["order"]), int(values["skip"]))
        return {}, None, obj.LoopConfig(estimator=name, timestamp=settings, **rig)
    return dict(values), None, obj.LoopConfig(estimator=name, **rig)
SWEEP_HZ = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0)
#: Sweeps above this fraction of the sampling rate are left out (a sine a few samples long).
SWEEP_MAX_FRACTION_OF_FS = 0.2
#: Speeds as the rig's peak speed ``vmax`` over these divisors (0.02 m/s and 2, 10, 50 mm/s on the
#: paper rig; divisors, not fractions, because ``0.1 / 50`` is the double ``0.002`` and ``0.02 * 0.1``
#: is not: at these round speeds edges fall on clock ticks, and the time-stamped estimators' noise
#: at constant speed changes with the last bit, e.g. ND 0.0330 against 0.0116 m/s^2).
SWEEP_SPEED_DIVISOR = 5  # amplitude of the sweep motions
NOISE_SPEED_DIVISORS = (50, 10, 2)  # constant-speed motions
#: Encoder phases of the sweeps and the constant-speed runs, in fiftieths of a count (13/50 and
#: 21/50 of R: 0.13 and 0.21 um on the paper rig, to the last bit, for the same reason).
SWEEP_PHASE_50THS, RAMP_PHASE_50THS = 13, 21


def sweep_hz(spec) -> tuple:
    """The sweep frequencies the rig's sampling can show (at most :data:`SWEEP_MAX_FRACTION_OF_FS` / Ts).

    Parameters
    ----------
    spec : EncoderSpec
        Sampling.

    Returns
    -------
    tuple of float
    """
    return tuple(f for f in SWEEP_HZ if f <= SWEEP_MAX_FRACTION_OF_FS / spec.Ts)


def probe_motions(vmax: float) -> dict:
    """Speeds of the sweeps and the constant-speed runs for a rig of peak speed ``vmax`` (m/s).

    Parameters
    ----------
    vmax : float
        The rig's peak speed.

    Returns
    -------
    dict
        ``sweep_speed`` and ``noise_speeds`` in m/s.
    """
    return {"sweep_speed": vmax / SWEEP_SPEED_DIVISOR, "noise_speeds": [vmax / d for d in NOISE_SPEED_DIVISORS]}


def _objective(entry, data, spec, temperature=None):
    def f(theta):
        a = entry.estimate(registry.to_values(entry, theta), data, spec, temperature)
        rms_all, rms_lv, rms_la = pooled_errors(a, data)
        return rms_all + rms_lv + rms_la

    return f


def tune_entry_steps(entry, budget: int, grad_steps: int) -> int:
    """Units of work :func:`tune_entry` reports to its progress bar: the bar's true total.

    Parameters
    ----------
    entry : registry.Entry
    budget, grad_steps : int
        As in :func:`tune_entry`.

    Returns
    -------
    int
    """
    if entry.choices:
        return min(len(entry.choices), budget)
    if not entry.params:
        return 0
    iterations, population = cross_entropy_plan(budget)
    return budget + iterations * population + (grad_steps if entry.smooth and grad_steps > 0 else 0)


def tune_entry(entry, data, spec, seed: int, budget: int, grad_steps: int, progress=None, vmax: float = 0.1) -> dict:
    """Tune one registered estimator on ``data`` (hard objective; gradient where smooth).

    An entry's ``held`` tunables stay at their start through the search; its ``choose`` then sets
    them on validation motion of peak speed ``vmax``.

    Parameters
    ----------
    entry : registry.Entry
        Estimator.
    data : EstimationSet
        Training batch.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Seed of the searches.
    budget : int
        Evaluations of each batched search.
    grad_steps : int
        Gradient steps (smooth entries only).
    progress : tqdm, optional
        Progress bar, advanced by :func:`tune_entry_steps` in all.
    vmax : float
        Peak speed of the validation motions in m/s (entries with ``choose`` only).

    Returns
    -------
    dict
        ``values`` (tunables by name), ``objective`` (on ``data``, before ``choose``),
        ``start_objective``, the evaluations and, for entries with ``choose``, ``validation_choice``.
    """
    if entry.choices:  # discrete settings: try each, within the budget
        scored = []
        for choice in entry.choices[:budget]:
            a = entry.estimate(choice, data, spec, None)
            rms_all, rms_lv, rms_la = pooled_errors(a, data)
            scored.append((float(rms_all + rms_lv + rms_la), choice))
            if progress is not None:
                progress.update(1)
        start = next((v for v, c in scored if c == entry.start), None)
        value, choice = min(scored, key=lambda vc: vc[0])
        return {"values": dict(choice), "objective": value, "start_objective": start, "evaluations": len(scored)}
    if not entry.params:
        value = float(_objective(entry, data, spec)(jnp.zeros(0)))
        return {"values": {}, "objective": value, "start_objective": value, "evaluations": 1}
    hard_one = _objective(entry, data, spec)
    hard, hard_batch = jax.jit(hard_one), batched(hard_one)
    theta0 = registry.from_values(entry, entry.start)
    active = np.array([p not in entry.held for p in entry.params])
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    rs = random_search(hard_batch, k1, theta0, active, budget, progress=progress)
    ce = cross_entropy(hard_batch, k2, theta0, active, *cross_entropy_plan(budget), progress=progress)
    best = rs if rs.value < ce.value else ce
    theta, value, evals = best.theta, best.value, rs.evaluations + ce.evaluations
    if entry.smooth and grad_steps > 0:
        soft = lambda th, temp: _objective(entry, data, spec, temp)(th)  # noqa: E731
        gr = gradient_tune(soft, hard, theta, active, grad_steps, progress=progress)
        evals += gr.evaluations
        if gr.value < value:
            theta, value = gr.theta, gr.value
    values = {n: float(v) for n, v in zip(entry.params, registry.to_values(entry, jnp.asarray(theta)))}
    out = {"values": values, "objective": float(value), "start_objective": float(hard(theta0)), "evaluations": evals}
    if entry.choose is not None:
        out["values"], out["validation_choice"] = entry.choose(values, spec, seed, vmax)
    return out


def _sine_set(spec, n_periods, speed):
    t = substep_times(n_periods, spec)
    w = 2 * jnp.pi * jnp.asarray(sweep_hz(spec))
    amp = speed / w
    x = amp * jnp.sin(w * t[:, None]) + 1e-3
    v = speed * jnp.cos(w * t[:, None])
    a = -speed * w * jnp.sin(w * t[:, None])
    return estimation_set_from_motion(profiles.Trajectory(t, x, v, a), jnp.full(w.shape[0], spec.resolution * SWEEP_PHASE_50THS / 50),
                                      spec)


def _ramp_set(spec, n_periods, speeds):
    t = substep_times(n_periods, spec)
    speeds = jnp.asarray(speeds)
    x = 1e-3 + speeds * t[:, None]
    v = jnp.broadcast_to(speeds, x.shape)
    return estimation_set_from_motion(profiles.Trajectory(t, x, v, jnp.zeros_like(x)),
                                      jnp.full(speeds.shape[0], spec.resolution * RAMP_PHASE_50THS / 50), spec)


def frequency_response(a, data, spec) -> dict:
    """Gain and phase of ``a_e/a`` from sine-sweep estimates (second half of each run).

    Parameters
    ----------
    a : array [K, F]
        Estimates on the sweep motions.
    data : EstimationSet
        The sweep motions (truth).
    spec : EncoderSpec
        Sampling.

    Returns
    -------
    dict
        ``freq_hz``, ``magnitude_db``, ``phase_deg``.
    """
    t = jnp.arange(a.shape[0]) * spec.Ts
    hz = sweep_hz(spec)
    resp = np.asarray(sine_projection(a, t, hz)) / np.asarray(sine_projection(data.a_true, t, hz))
    magnitude_db, phase_deg = bode(resp)
    return {"freq_hz": list(hz), "magnitude_db": magnitude_db.tolist(), "phase_deg": phase_deg.tolist()}


def _delay(a, data, spec, max_shift=40):
    delays = []
    for b in range(a.shape[1]):
        _, d = metrics.best_shift_rms(a[:, b], data.a_true[:, b], spec.Ts, max_shift)
        delays.append(float(d))
    return float(np.median(delays))


def _ns_per_sample(entry, vals, data, spec, repeats=3):
    """Time per sample of ``entry.estimate`` on ``data``, the call the held-out scores just compiled."""
    fn = lambda: entry.estimate(vals, data, spec, None)  # noqa: E731
    jax.block_until_ready(fn())
    start = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(fn())
    return 1e9 * (time.perf_counter() - start) / repeats / data.a_true.size


def _loop(name, values, spec, draws, ka_grid=None, setup=None) -> dict:
    """Shortest p95 stop region when the estimator feeds Ka, over a grid of Ka within the limits.

    Each Ka of :data:`LOOP_KA_GRID` is run over the plant draws; a Ka counts when the loop keeps
    the ripple and saturation limits of :data:`lae_jax.control.scores.LIMITS` (an estimator whose
    noise or lag destabilises the loop fails them).  Ka = 0 (PI alone) always qualifies.
    """
    setup = setup or paper_setup(spec)
    limits = setup.limits
    lae_values, peer, config = _loop_setup(name, values, setup)
    ref = obj.calibration(spec, vmax=setup.vmax)
    best = None
    for ka in ka_grid or [k * setup.ka_scale for k in LOOP_KA_GRID]:
        g = PAPER._replace(Ka=ka, **lae_values)
        res = obj.loop_batch(g, draws, ref.v, ref.a, spec, config, peer=peer, controller=setup.controller,
                             fields=SCORED_FIELDS)
        scores = loop_scores(res, ref.v, spec, ripple_window=setup.ripple_window)
        row = {"stop_region_ms": float(np.nanpercentile(scores["stop_region_ms"], 95)), "loop_Ka": float(ka),
               "loop_ripple_v": float(np.percentile(scores["ripple_rms_v"], 95)),
               "loop_saturation": float(np.percentile(scores["saturation_fraction"], 95))}
        ok = (row["loop_ripple_v"] <= limits["ripple_rms_v"]
              and row["loop_saturation"] <= limits["saturation_fraction"])
        if ok and (best is None or row["stop_region_ms"] < best["stop_region_ms"]):
            best = row
    return best


#: Rough relative cost of tuning each estimator in :func:`compare` (seconds on the paper rig, 1
#: thread): only the order the jobs start in, longest first.
_EXPECTED_COST = {"timestamp": 80, "kalman_edges": 47, "foaw": 43, "lae_edge_blend": 25, "levant": 17}


def _compare_one(entry, paper, sets, spec, seed, budget, grad_steps, draws, ka_grid, setup, probes, profiles):
    """Tune one estimator (or take the paper's gains) and score it: its row of ``compare.json``
    (without ``ns_per_sample``), its frequency response and the values :func:`_ns_per_sample` times."""
    train_e, held_e, sweep_e, ramps_e = (registry.prepare(entry, d, spec) for d in sets)
    if paper:
        label, tuned = "lae_paper", {"values": dict(entry.start), "objective": None, "evaluations": 0}
    else:
        label, tuned = entry.name, tune_entry(entry, train_e, spec, seed, budget, grad_steps, vmax=setup.vmax)
    vals = registry.estimate_values(entry, tuned["values"])
    a = entry.estimate(vals, held_e, spec, None)
    rms_all, rms_lv, rms_la = (float(x) for x in pooled_errors(a, held_e))
    err = metrics.region_errors(a, held_e.a_true, held_e.v_true, spec.Ts)
    row = {
        "estimator": label,
        "rms_all": rms_all,
        "rms_low_velocity": rms_lv,
        "rms_low_acceleration": rms_la,
        "max_error": float(jnp.max(err.max_error)),
        "delay_s": _delay(a, held_e, spec),
        **_loop(entry.name, tuned["values"], spec, draws, ka_grid, setup),
        "noise_rms_constant_speed": float(jnp.sqrt(jnp.mean(entry.estimate(vals, ramps_e, spec, None)[ramps_e.keep] ** 2))),
        "probe_motions": probes,
        "profiles": profiles,
        "params": tuned["values"],
        "training_objective": tuned["objective"],
        "evaluations": tuned["evaluations"],
    }
    response = frequency_response(entry.estimate(vals, sweep_e, spec, None), sweep_e, spec)
    return row, response, vals


def compare(out_dir, seed: int = 0, n_profiles: int = 32, duration_s: float = 1.0, budget: int = 512,
            grad_steps: int = 60, eval_profiles: int = 64, n_plants: int = 8, names=None, ka_grid=None,
            progress: bool = True, setup=None, motion=None, workers: int | None = None) -> list:
    """Tune every estimator the same way and compare them on the same held-out work.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (``compare.json``, ``compare.md``, PNGs).
    seed : int
        Seed of training, searches and held-out draws.
    n_profiles, duration_s : int, float
        Training batch.
    budget, grad_steps : int
        Tuning budget, the same for every estimator.
    eval_profiles : int
        Held-out profiles.
    n_plants : int
        Plant draws for the stop region.
    names : sequence of str, optional
        Estimators to compare (default: all registered).
    ka_grid : sequence of float, optional
        Ka values tried in the loop (default :data:`LOOP_KA_GRID` times the rig's
        :attr:`lae_jax.rig_setup.RigSetup.ka_scale`).
    progress : bool
        Show a progress bar.
    setup : lae_jax.rig_setup.RigSetup, optional
        The rig (default: the paper setup).
    motion : tuple, optional
        ``(MotionSets, label)`` of the user's logs (:func:`tuning.optim.tune.read_motion`): their
        training and held-out windows replace the training and held-out profiles.
    workers : int, optional
        Estimators tuned at once, each in its own thread (default: the number of CPU cores).  The
        results do not depend on it.

    Returns
    -------
    list of dict
        The rows of ``compare.json`` (each with ``profiles``, what the estimators were tuned and
        scored on).
    """
    from tqdm import tqdm

    for label, val in (("n_profiles", n_profiles), ("budget", budget), ("eval_profiles", eval_profiles),
                       ("n_plants", n_plants)):
        if not isinstance(val, int) or val < 1:
            raise ValueError(f"{label} must be an integer >= 1, got {val!r}")
    thread_count(workers)  # a clear error before any work
    names = list(names or registry.REGISTRY)
    entries = [registry.get(n) for n in names]
    setup = setup or paper_setup()
    spec = setup.spec
    n_periods = int(round(duration_s / spec.Ts))
    k_prof, k_plant = jax.random.split(held_out_key(seed))
    if motion is None:
        train = estimation_set(jax.random.PRNGKey(seed), n_profiles, n_periods, spec, vmax=setup.vmax)
        held = estimation_set(k_prof, eval_profiles, n_periods, spec, vmax=setup.vmax)
        profiles = f"lae_jax.profiles.random_family (vmax {setup.vmax:g} m/s)"
    else:  # the user's windows
        (train, held), profiles = motion[0][:2], motion[1]
    probes = probe_motions(setup.vmax)  # the sweeps and constant-speed runs follow the rig's speed
    sweep, ramps = _sine_set(spec, 5000, probes["sweep_speed"]), _ramp_set(spec, 2500, probes["noise_speeds"])
    draws = obj.draw_plants(k_plant, n_plants, spec, nominal=setup.rig, spread=setup.spread)
    jobs = [(e, False) for e in entries] + [(registry.get("lae"), True)]
    sets = (train, held, sweep, ramps)
    bar = tqdm(total=len(jobs), desc="compare", disable=not progress)

    def run(job):
        out = _compare_one(*job, sets, spec, seed, budget, grad_steps, draws, ka_grid, setup, probes, profiles)
        bar.update()
        return out

    # independent jobs, a thread each (tuning.optim.threads), longest first so that the last to
    # finish is a short one; their time per sample is measured afterwards, one at a time
    order = sorted(range(len(jobs)), key=lambda i: -_EXPECTED_COST.get(jobs[i][0].name, 1))
    done = dict(zip(order, thread_map(lambda i: run(jobs[i]), order, workers)))
    bar.close()
    rows = []
    for i, (entry, _) in enumerate(jobs):
        row, response, vals = done[i]
        # the held-out set prepared again, not kept per job: time-stamping's edge slots alone are 0.35 GB
        row["ns_per_sample"] = _ns_per_sample(entry, vals, registry.prepare(entry, held, spec), spec)
        row["frequency_response"] = response
        rows.append(row)
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "compare.json", rows)
    write_text_atomic(out_dir / "compare.md", markdown_table(rows))
    _plots(out_dir, rows)
    return rows


def markdown_table(rows) -> str:
    """The comparison as a markdown table.

    Parameters
    ----------
    rows : list of dict
        Rows of ``compare.json``.

    Returns
    -------
    str
    """
    head = ("| estimator | RMS all | RMS low vel. | RMS low acc. | max error | delay (ms) | ns/sample | "
            "noise at constant speed | stop region p95 (ms, best Ka within limits) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        stop = "-" if r["stop_region_ms"] is None else f"{r['stop_region_ms']:.1f} (Ka = {r['loop_Ka']:g})"
        lines.append(
            f"| {r['estimator']} | {r['rms_all']:.4f} | {r['rms_low_velocity']:.4f} | {r['rms_low_acceleration']:.4f} | "
            f"{r['max_error']:.3f} | {1e3 * r['delay_s']:.1f} | {r['ns_per_sample']:.0f} | "
            f"{r['noise_rms_constant_speed']:.4f} | {stop} |"
        )
    return head + "\n".join(lines) + "\n"


def _plots(out_dir, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    keys = ("rms_all", "rms_low_velocity", "rms_low_acceleration")
    width = 0.8 / len(rows)
    for i, r in enumerate(rows):
        ax.bar(np.arange(3) + i * width, [r[k] for k in keys], width, label=r["estimator"], hatch="//" if i >= 10 else None)
    ax.set_xticks(np.arange(3) + 0.4 - width / 2, keys)
    ax.set_ylabel("held-out RMS error (m/s$^2$)")
    ax.set_yscale("log")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both", axis="y")
    ax.set_title("Estimators tuned the same way, held-out profiles, hard quantiser", fontsize=10)
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "compare_errors.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, layout="constrained")
    for i, r in enumerate(rows):
        fr = r["frequency_response"]
        style = "o-" if i < 10 else "s--"  # ten colours in the cycle: a dashed line past them
        a1.semilogx(fr["freq_hz"], fr["magnitude_db"], style, ms=3, label=r["estimator"])
        a2.semilogx(fr["freq_hz"], fr["phase_deg"], style, ms=3, label=r["estimator"])
    a1.set_ylabel("|a_e / a| (dB)")
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    shared_legend(fig, (a1, a2), ncol=min(6, len(rows)))
    for ax in (a1, a2):
        ax.grid(alpha=0.3, which="both")
    speed = rows[0]["probe_motions"]["sweep_speed"]
    fig.suptitle(f"Frequency response of the estimates (sine sweeps, {speed:g} m/s)", fontsize=10)
    save_figure_atomic(fig, out_dir / "compare_frequency_response.png")
