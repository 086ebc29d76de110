"""``lae-tune chain``: log -> diagnosis -> extended model -> tuning -> gains, judged on the true rig.

A synthetic rig (:func:`lae_jax.diagnosis.synthetic.hidden_case`, the paper-like axis in its PD
position loop) hides one strong effect (default: a Stribeck hump) from its nominal model.  The
chain writes its log and nominal model, diagnoses the log (:func:`lae_jax.diagnosis.run_diagnosis`),
takes the extended model, tunes once on the nominal model and once on the extended one
(:func:`tuning.optim.tune.tune`, each gain set re-evaluated with the hard quantiser and hard
switching there) and runs both gain sets, and the paper's estimator gains with the rig's own
Ka = 0, on the *true* rig: the same closed loop (:func:`tuning.optim.objectives.loop_batch`) over
plant draws around the true rig (the model's relative spread), on the calibration profile the
tuning scores the loop on.  The estimation error is measured along those closed-loop
trajectories: the plant is integrated again over the loop's applied voltages
(:func:`true_acceleration`) and its acceleration at each sampling instant is set against the
exported estimator's output on the loop's own counts and M/T readings (:func:`loop_estimate`),
over every sample after the start-up and where the true speed is low (:data:`LOW_SPEED_FRACTION`
of the profile's amplitude: where friction near a reversal changes the motion).  Paired bootstrap
intervals over the draws (:func:`paired_bootstrap`) say whether the extended-model gains are
better by more than the interval.  docs/tuning.md ("The whole chain") has the measured numbers.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.control.scores import SETTLE_S, loop_scores
from lae_jax.diagnosis import run_diagnosis
from lae_jax.diagnosis.synthetic import SUBSTEPS, hidden_case, write_case
from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.paper import combined, lae
from lae_jax.io.atomic import write_json_atomic, write_text_atomic
from lae_jax.io.model_file import read_model, write_model
from lae_jax.params import SwitchParams
from lae_jax.plant.axis import plant_init, plant_period
from lae_jax.plant.effects import absent_forces, without_forces
from lae_jax.rig_setup import rig_setup

from tuning.optim import objectives as obj
from tuning.optim.evaluate import loop_gains
from tuning.optim.space import TunableGains

#: The synthetic rig's capture clock (the paper's 1 us; the synthetic log has no ticks of its own).
CLOCK_PERIOD = 1e-6
#: Low-speed region: true speed below this fraction of the calibration profile's amplitude.
LOW_SPEED_FRACTION = 0.25
#: Bootstrap resamples of the draws and the interval's coverage.
BOOTSTRAP = 2000
COVERAGE = 0.95
#: Key salt of the true-rig draws: never a tuning or held-out key of the same seed.
TRUE_RIG_SALT = 2_000_003
MAPPING = "pole_matched"


def tuning_tables(model: dict) -> dict:
    """Model-file tables with what tuning needs of the synthetic rig (schema 3): its clock and sub-steps.

    Parameters
    ----------
    model : dict
        Nominal or extended tables of a synthetic case.

    Returns
    -------
    dict
        A copy with ``[encoder] clock_period`` (:data:`CLOCK_PERIOD`), ``[sampling] substeps``
        (the synthetic simulation's) and ``schema_version = 3``.
    """
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in model.items()}
    out["schema_version"] = 3
    out["encoder"] = {**out["encoder"], "clock_period": CLOCK_PERIOD}
    out["sampling"] = {**out["sampling"], "substeps": SUBSTEPS}
    return out


def true_acceleration(res, draws, spec, options):
    """The simulated plant's acceleration at each sampling instant, from the loop's applied voltages.

    The plant kernel is integrated again over ``res.u_applied`` on every sub-step; its velocity is
    piecewise linear there, so the acceleration at ``t_k`` is the mean of the two adjacent
    sub-steps' (the first sub-step's at ``k = 0``).

    Parameters
    ----------
    res : lae_jax.control.loop.LoopResult
        Loop runs, fields ``[K, D]``.
    draws : lae_jax.plant.draws.PlantDraws
        The plants the loop ran (leading axis ``D``).
    spec : EncoderSpec
        Encoder, sampling and sub-steps.
    options : lae_jax.plant.axis.RigOptions
        The loop's plant options.

    Returns
    -------
    tuple
        ``(a, x)``: acceleration (m/s^2) and position (m) at the sampling instants, ``[K, D]``
        (``x`` checks the re-integration against the loop's own).
    """
    h = spec.Ts / spec.substeps
    absent = absent_forces(draws.plants)

    def one(u, plant, x0):
        plant = without_forces(plant, absent)  # a force zero in every draw skips its sub-step term

        def period(state, uk):
            nxt, path = plant_period(state, uk, plant, spec, options=options)
            return nxt, (path.x[0], path.v)

        _, (x, v) = jax.lax.scan(period, plant_init(x0, u.dtype), u)
        dv = jnp.diff(v, axis=1) / h  # [K, S]: every sub-step's acceleration
        previous = jnp.concatenate([dv[:1, :1], dv[:-1, -1:]])
        return 0.5 * (previous[:, 0] + dv[:, 0]), x

    u = jnp.asarray(res.u_applied)
    a, x = jax.vmap(one, in_axes=(1, 0, 0), out_axes=1)(u, draws.plants, jnp.asarray(res.x)[0])
    return a, x


def loop_estimate(res, gains: dict, spec):
    """The exported estimator's output on the loop's own counts and M/T readings.

    Parameters
    ----------
    res : lae_jax.control.loop.LoopResult
        Loop runs, fields ``[K, D]``.
    gains : dict
        ``estimator`` (``"lae"`` or ``"combined"``), ``wb_hz``, ``zeta``, ``vmin``, ``C``.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    array [K, D]
        Estimated acceleration (m/s^2), hard rule.
    """
    g = lae_gains(gains["wb_hz"], gains["zeta"], spec.Ts, MAPPING)
    a_lae = jax.vmap(lambda c: lae(c, g, spec).a, in_axes=1, out_axes=1)(jnp.asarray(res.counts))
    if gains["estimator"] == "lae":
        return a_lae

    class _MT:  # combined() reads the M/T velocity and its change only
        v, dv = jnp.asarray(res.v_mt), jnp.asarray(res.dv)

    return combined(_MT, jnp.asarray(res.a_nd), a_lae, SwitchParams(gains["vmin"], gains["C"])).a


def true_rig_run(gains: dict, setup, true_rig, n_draws: int, seed: int) -> dict:
    """One gain set in closed loop on plant draws around the true rig: per-draw scores and errors.

    Parameters
    ----------
    gains : dict
        A ``gains.json`` content (:func:`tuning.optim.gainsfile.read_gains`): ``estimator``,
        ``wb_hz``, ``zeta``, ``vmin``, ``C``, ``Ka``, optional ``loop``.
    setup : lae_jax.rig_setup.RigSetup
        The nominal rig's setup (controller, options, spread, limits); its plant is replaced by
        ``true_rig``.
    true_rig : lae_jax.plant.effects.RigModel
        The rig that made the log.
    n_draws : int
        Plant draws, >= 2.
    seed : int
        Seed of the draws (salted with :data:`TRUE_RIG_SALT`); the same seed gives every gain set
        the same draws.

    Returns
    -------
    dict
        Arrays ``[D]``: ``stop_region_ms``, ``rms_velocity_error``, ``ripple_rms_v``,
        ``saturation_fraction``, ``sq_all``, ``n_all``, ``sq_low``, ``n_low`` (sums of squared
        estimation errors and sample counts), and ``reintegration_error_m`` (largest position
        difference of the re-integrated plant from the loop's).
    """
    if not isinstance(n_draws, int) or n_draws < 2:
        raise ValueError(f"n_draws must be an integer >= 2 (the bootstrap resamples draws), got {n_draws!r}")
    spec = setup.spec
    tuned = TunableGains(gains["wb_hz"], gains["zeta"], gains["vmin"], gains["C"], gains["Ka"])
    draws = obj.draw_plants(jax.random.PRNGKey(seed + TRUE_RIG_SALT), n_draws, spec, nominal=true_rig,
                            spread=setup.spread)
    ref = obj.calibration(spec, vmax=setup.vmax)
    config = obj.loop_config(setup)
    res = obj.loop_batch(loop_gains(tuned, gains.get("loop")), draws, ref.v, ref.a, spec, config, MAPPING,
                         controller=setup.controller)
    scores = loop_scores(res, ref.v, spec, ripple_window=setup.ripple_window)
    a_true, x_again = true_acceleration(res, draws, spec, config.plant)
    a_est = loop_estimate(res, gains, spec)
    err2 = np.asarray(a_est - a_true) ** 2
    keep = (np.arange(err2.shape[0]) * spec.Ts >= SETTLE_S)[:, None]
    amplitude = float(np.max(np.abs(np.asarray(ref.v))))
    low = keep & (np.abs(np.asarray(res.v)) < LOW_SPEED_FRACTION * amplitude)
    out = {k: np.asarray(v, float) for k, v in scores.items()}
    out.update(sq_all=np.sum(np.where(keep, err2, 0.0), axis=0), n_all=np.sum(keep * np.ones_like(err2), axis=0),
               sq_low=np.sum(np.where(low, err2, 0.0), axis=0), n_low=np.sum(low, axis=0).astype(float),
               reintegration_error_m=np.max(np.abs(np.asarray(x_again) - np.asarray(res.x)), axis=0))
    return out


def _statistics(run: dict, idx) -> dict:
    """The reported statistics of one run on the draws ``idx``."""
    stops = run["stop_region_ms"][idx]
    return {"stop_region_mean_ms": float(np.nanmean(stops)), "stop_region_p95_ms": float(np.nanpercentile(stops, 95)),
            "rms_error": float(np.sqrt(run["sq_all"][idx].sum() / run["n_all"][idx].sum())),
            "rms_error_low_speed": float(np.sqrt(run["sq_low"][idx].sum() / max(run["n_low"][idx].sum(), 1.0))),
            "rms_velocity_error": float(np.mean(run["rms_velocity_error"][idx]))}


def paired_bootstrap(a: dict, b: dict, seed: int = 0, n: int = BOOTSTRAP, coverage: float = COVERAGE) -> dict:
    """Ratios ``a / b`` of every statistic with percentile intervals from resampling the paired draws.

    Parameters
    ----------
    a, b : dict
        :func:`true_rig_run` outputs on the same draws.
    seed : int
        Resampling seed.
    n : int
        Resamples.
    coverage : float
        Interval coverage in (0, 1).

    Returns
    -------
    dict
        Per statistic: ``a``, ``b``, ``ratio``, ``low``, ``high`` and ``better`` (the whole
        interval below 1: ``a`` better by more than the interval).
    """
    d = len(a["stop_region_ms"])
    if len(b["stop_region_ms"]) != d:
        raise ValueError(f"a and b must be runs on the same draws, got {d} and {len(b['stop_region_ms'])}")
    if not 0.0 < coverage < 1.0:
        raise ValueError(f"coverage must lie in (0, 1), got {coverage!r}")
    full = np.arange(d)
    sa, sb = _statistics(a, full), _statistics(b, full)
    rng = np.random.default_rng(seed)
    samples = {k: [] for k in sa}
    for _ in range(n):
        idx = rng.integers(0, d, d)
        ra, rb = _statistics(a, idx), _statistics(b, idx)
        for k in samples:
            samples[k].append(ra[k] / rb[k] if rb[k] > 0 else math.nan)
    q = (100 * (1 - coverage) / 2, 100 * (1 + coverage) / 2)
    out = {}
    for k in sa:
        low, high = np.nanpercentile(samples[k], q)
        out[k] = {"a": sa[k], "b": sb[k], "ratio": sa[k] / sb[k] if sb[k] > 0 else math.nan,
                  "low": float(low), "high": float(high), "better": bool(high < 1.0)}
    return out


def _markdown(report: dict) -> str:
    c, s = report["case"], report["settings"]
    lines = [f"# The whole chain: {c['effect']} hidden in the synthetic rig (seed {s['seed']})", "",
             f"Hidden effect: {c['effect']} {c['params']}, force fraction {c['fraction']:.3f}; "
             f"diagnosis cause: **{report['diagnosis']['cause']}** (kept: {', '.join(report['diagnosis']['kept']) or 'none'}).",
             f"True rig: {s['true_rig_draws']} plant draws (relative spread {s['spread']}), calibration profile, "
             f"hard quantiser and hard switching; tuning budget {s['budget']}.", "",
             "| on the true rig | paper gains, Ka = 0 | nominal-model gains | extended-model gains | extended / nominal [95 % interval] |",
             "| --- | ---: | ---: | ---: | --- |"]
    stats = report["true_rig"]
    for k, label in (("stop_region_mean_ms", "stop region, mean (ms)"), ("stop_region_p95_ms", "stop region, p95 (ms)"),
                     ("rms_error", "RMS estimation error (m/s^2)"),
                     ("rms_error_low_speed", "RMS estimation error, low speed (m/s^2)"),
                     ("rms_velocity_error", "RMS velocity error (m/s)")):
        r = report["extended_over_nominal"][k]
        lines.append(f"| {label} | {stats['paper'][k]:.4g} | {stats['nominal'][k]:.4g} | {stats['extended'][k]:.4g} | "
                     f"{r['ratio']:.3f} [{r['low']:.3f}, {r['high']:.3f}]{' better' if r['better'] else ''} |")
    v = report["verdict"]
    lines += ["", f"Extended-model gains better than the nominal-model gains by more than the interval: stop region "
                  f"(p95) {'met' if v['stop_region'] else 'NOT met'}, low-speed estimation error "
                  f"{'met' if v['estimation_low_speed'] else 'NOT met'}.", ""]
    for name in ("nominal", "extended"):
        g = report["gains"][name]
        loop = g.get("loop") or {"wb_hz": g["wb_hz"], "zeta": g["zeta"]}
        lines.append(f"- {name}-model gains: {g['estimator']} wb {g['wb_hz']:.4g} Hz, zeta {g['zeta']:.3g}, "
                     f"vmin {g['vmin']:.3g} m/s, C {g['C']:.3g}; loop LAE wb {loop['wb_hz']:.4g} Hz, "
                     f"zeta {loop['zeta']:.3g}, Ka {g['Ka']:.4g}")
    return "\n".join(lines) + "\n"


def chain(out_dir, seed: int = 0, effect: str = "stribeck", fraction: float = 0.3, duration_s: float = 8.0,
          n_draws: int = 128, tune_options: dict | None = None, progress: bool = True) -> dict:
    """Run the whole chain and write ``chain.json`` and ``chain.md``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder: ``rig/`` (the log and the nominal model), ``diagnose/`` (``diagnosis.json``,
        ``extended_model.toml``), ``tune_nominal/`` and ``tune_extended/`` (each ``gains.json``
        and ``report.json``), ``chain.json``, ``chain.md``.
    seed : int
        Fixes the synthetic rig, the tuning and the true-rig draws.
    effect : str
        The hidden effect (:data:`lae_jax.diagnosis.synthetic.EFFECTS`, not ``"none"``).
    fraction : float
        RMS of its force over the RMS drive force (:data:`lae_jax.diagnosis.synthetic.FRACTION`).
    duration_s : float
        Length of the synthetic log in s.
    n_draws : int
        Plant draws around the true rig (>= 2; the issue asks for >= 128).
    tune_options : dict, optional
        Keyword arguments of :func:`tuning.optim.tune.tune` (sizes; default ``budget = 128``;
        ``blend`` is always False: the chain tunes and scores the paper's system).
    progress : bool
        Show progress.

    Returns
    -------
    dict
        The content of ``chain.json``.
    """
    from tuning.optim.gainsfile import read_gains
    from tuning.optim.tune import tune

    if effect == "none":
        raise ValueError("effect must be a hidden effect, not 'none': the chain compares tuning with and without it")
    if not isinstance(n_draws, int) or n_draws < 2:
        raise ValueError(f"n_draws must be an integer >= 2, got {n_draws!r}")
    started = time.perf_counter()
    out_dir = Path(out_dir)
    say = print if progress else (lambda *a: None)
    case = hidden_case(seed, effect, duration_s, fraction)
    log_path, model_path = write_case(case, out_dir / "rig")
    nominal = tuning_tables(read_model(model_path))
    write_model(model_path, nominal)
    say(f"chain: {effect} hidden (fraction {case.fraction:.3f}); diagnosing {log_path.name}")
    diag = run_diagnosis(case.log, nominal, seed=seed)
    (out_dir / "diagnose").mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "diagnose" / "diagnosis.json", diag.report)
    extended_path = out_dir / "diagnose" / "extended_model.toml"
    write_model(extended_path, diag.extended)
    kept = [e["name"] for e in diag.report["effects"] if e["significant"]]
    say(f"chain: diagnosis cause {diag.report['cause']} (kept {kept})")
    # the chain compares the paper's system (its LAE runs in the loop and is what it scores): no blend stage
    options = {"budget": 128, **(tune_options or {}), "blend": False}
    setups = {"nominal": rig_setup(read_model(model_path), model_path.name),
              "extended": rig_setup(read_model(extended_path), extended_path.name)}
    gains, tuned = {}, {}
    for name, setup in setups.items():
        say(f"chain: tuning on the {name} model")
        tuned[name] = tune(out_dir / f"tune_{name}", seed=seed, progress=progress, setup=setup, **options)
        gains[name] = read_gains(out_dir / f"tune_{name}" / "gains.json")
    base = setups["nominal"]  # its controller, options and spread; the plant is the true one
    paper = {"estimator": "combined", **{k: float(v) for k, v in obj.baseline_gains(base)._asdict().items()}}
    say(f"chain: {n_draws} true-rig draws for each gain set")
    runs = {name: true_rig_run(g, base, case.truth, n_draws, seed)
            for name, g in (("paper", paper), ("nominal", gains["nominal"]), ("extended", gains["extended"]))}
    full = np.arange(n_draws)
    ratios = paired_bootstrap(runs["extended"], runs["nominal"], seed)
    report = {
        "case": {"effect": effect, "params": case.params, "fraction": case.fraction, "log": str(log_path),
                 "nominal_model": str(model_path)},
        "diagnosis": {"cause": diag.report["cause"], "kept": kept, "gain": diag.report["gain"],
                      "extended_model": str(extended_path)},
        "gains": {name: {k: g[k] for k in ("estimator", "wb_hz", "zeta", "vmin", "C", "Ka")} | {"loop": g.get("loop")}
                  for name, g in gains.items()},
        "tuned_on_own_model": {name: r["held_out"]["tuned"]["closed_loop"]["stop_region_ms"] for name, r in tuned.items()},
        "true_rig": {name: _statistics(r, full) for name, r in runs.items()},
        "extended_over_nominal": ratios,
        "extended_over_paper": paired_bootstrap(runs["extended"], runs["paper"], seed),
        "verdict": {"stop_region": ratios["stop_region_p95_ms"]["better"],
                    "estimation_low_speed": ratios["rms_error_low_speed"]["better"]},
        "reintegration_error_m": float(max(np.max(r["reintegration_error_m"]) for r in runs.values())),
        "settings": {"seed": seed, "duration_s": duration_s, "true_rig_draws": n_draws, "spread": base.spread,
                     "low_speed_m_s": LOW_SPEED_FRACTION * float(np.max(np.abs(np.asarray(
                         obj.calibration(base.spec, vmax=base.vmax).v)))),
                     "settle_s": SETTLE_S, "bootstrap": BOOTSTRAP, "coverage": COVERAGE, **options,
                     "budget": options["budget"], "mapping": MAPPING},
        "units": {"stop_region": "ms", "rms_error": "m/s^2", "rms_velocity_error": "m/s"},
        "seconds": time.perf_counter() - started,
    }
    write_json_atomic(out_dir / "chain.json", report)
    write_text_atomic(out_dir / "chain.md", _markdown(report))
    return report
