"""``lae-tune``: the command line of lae_jax.

Subcommands (each with ``--help`` and ``--out DIR``; ``--seed`` wherever something is drawn at
random, that is everywhere but ``paper``, whose reproduction has no random draw):

* ``tune``: tune the estimator and Ka, evaluate on held-out work, export ``gains.json`` and
  ``lae_gains.h`` (the main job);
* ``evaluate``: Monte-Carlo evaluation of a gains file beside the paper's gains;
* ``compare``: every registered estimator tuned the same way and compared on held-out work;
* ``paper``: reproduce the paper's figures and write ``DIR/results.json``;
* ``diagnose``: what a rig model gets wrong on a measured log, why, and the gain of fixing it;
* ``diagnose-bench``: hide effects in generated rigs (synthetic, independent) and count how often ``diagnose`` names them;
* ``bench``: print the throughput of the batched pipeline against a compiled loop of the same computation
  (numba, the ``bench`` extra) and the NumPy reference, as JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from tuning import flags, outdir


#: ``tune`` options that only the closed-loop (Ka) stage uses: a peer estimator is tuned open loop.
LOOP_OPTIONS = ("--target", "--plants", "--ka-grid", "--ka-steps", "--eval-plants")
#: Estimators ``tune`` runs through the closed-loop stage (see :mod:`tuning.optim.tune`).
LOOP_ESTIMATORS = ("combined", "lae")


class _Given(argparse.Action):
    """Store the value and record the flag as given on the command line (``args.given``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.given = (*getattr(namespace, "given", ()), option_string)


def motion_flags(p, split: str) -> None:
    """Add ``--motion FILE...`` and ``--motion-truth`` to a command.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The command's parser.
    split : str
        How the command uses the windows (the end of ``--motion``'s help).
    """
    p.add_argument("--motion", nargs="+", default=None, metavar="FILE",
                   help="your own logs (.npz, .csv, EMPS .mat with x_ref or v_ref): cut into windows of --duration, "
                        + split)
    p.add_argument("--motion-truth", choices=("reference", "closed_loop"), default="reference",
                   help="truth of the --motion windows: the reference itself (default) or the rig model's closed "
                        "loop driven by it")


def _check_motion(parser, args, counts) -> None:
    """Refuse profile counts with --motion (the windows are the profiles) and --motion-truth without it."""
    if args.motion is None:
        if args.motion_truth != "reference":
            parser.error("--motion-truth applies to the windows of --motion FILE...; give the motion files")
        return
    given = [f for f in counts if f in getattr(args, "given", ())]
    if given:
        parser.error(f"{given[0]} does not apply with --motion: the windows come from the motion files (cut with "
                     "--duration)")


def _check_tune(parser, args) -> None:
    """Refuse options that ``tune`` would silently ignore: loop options with a peer, profile counts with --motion."""
    if args.motion is not None:
        _check_motion(parser, args, ("--profiles", "--eval-profiles"))
    if args.estimator in LOOP_ESTIMATORS:
        if args.tune_controller and args.target != "both":
            parser.error(f"--tune-controller tunes the loop LAE beside the estimation LAE: leave out --target "
                         f"{args.target} (it needs the default, both)")
        return
    given = [f for f in LOOP_OPTIONS if f in getattr(args, "given", ())]
    if args.tune_controller:
        given = ["--tune-controller", *given]
    if given:
        parser.error(f"{given[0]} does not apply to --estimator {args.estimator}: only {' and '.join(LOOP_ESTIMATORS)} "
                     f"are tuned in the closed loop with Ka; a peer is tuned open loop only (leave out "
                     f"{', '.join(given)})")


#: Where compiled programs are kept between runs (``LAE_JAX_CACHE_DIR``; empty: no cache).
CACHE_ENV = "LAE_JAX_CACHE_DIR"


def cache_dir():
    """The persistent compilation cache's folder, or None when ``LAE_JAX_CACHE_DIR`` is set empty.

    Default: ``$XDG_CACHE_HOME/lae_jax/xla`` (``~/.cache/lae_jax/xla``). A warm cache spares a
    run the compilation of every kernel it ran before (docs/performance.md, "Wall time").

    Returns
    -------
    pathlib.Path or None
    """
    import os
    from pathlib import Path

    given = os.environ.get(CACHE_ENV)
    if given is not None:
        return Path(given).expanduser() if given.strip() else None
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lae_jax" / "xla"


def _start_jax(cpu_devices: int | None = None) -> None:
    """float64 on, the persistent compilation cache where one is wanted, and ``cpu_devices`` CPU
    devices where a command asks for them (before JAX starts its backends)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    folder = cache_dir()
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        # every program: a run also compiles some 300 small eager ones (25-45 ms each), which a disk
        # read returns faster (docs/performance.md, "Wall time")
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if cpu_devices is not None:
        try:
            jax.config.update("jax_num_cpu_devices", cpu_devices)
        except RuntimeError:  # JAX already runs in this process (a notebook, a test): its devices stay
            print(f"lae-tune: --cpu-devices {cpu_devices} not applied: JAX's backends were started before this "
                  f"command; it runs on {jax.local_device_count()} device(s)", file=sys.stderr)


def _cmd_paper(args) -> int:
    from tuning.paper.open_loop import reproduce

    results = reproduce(args.out, mapping=args.mapping, progress=not args.quiet)
    table = results["open_loop"]
    print(f"wrote figures and results.json to {args.out_name}")
    print(f"{'profile':10s} {'method':10s} {'rms_all':>9s} {'rms_lowacc':>10s} {'rms_lowvel':>10s}")
    for profile, entry in table.items():
        for method in ("nd", "lae_50hz", "lae_150hz", "combined"):
            e = entry[method]
            print(
                f"{profile:10s} {method:10s} {e['rms_all']:9.4f} {e['rms_low_acceleration']:10.4f} "
                f"{e['rms_low_velocity']:10.4f}"
            )
        print(f"{profile:10s} max M/T window near zero velocity: {entry['max_window_us']:.0f} us")
    loop = results["closed_loop"]
    for name, label in (("pi", "PI"), ("pi_ka", "PI + Ka = 25")):
        print(
            f"closed loop {label:13s} stop region {loop['stop_region_ms'][name]:5.1f} ms "
            f"(floor {loop['stop_region_floor_ms'][name]:.1f} ms), "
            f"rms velocity error {loop['rms_velocity_error'][name]:.2e} m/s"
        )
    return 0


def _setup(args):
    """The rig of ``--model`` (with ``--spread``), or the paper setup; None-free."""
    from lae_jax.rig_setup import paper_setup, read_setup, with_spread

    spread = getattr(args, "spread", None)
    if getattr(args, "model", None):
        return read_setup(args.model, spread)
    return with_spread(paper_setup(), spread)


def _eval_plants(args) -> int:
    """``--eval-plants``, or its default: 128 with ``--tune-controller`` (what its targets need), else 32."""
    if args.eval_plants is not None:
        return args.eval_plants
    from tuning.optim.controller_stage import TARGET_PLANTS

    return TARGET_PLANTS if args.tune_controller else 32


def _print_targets(report: dict) -> None:
    """The two targets of ``--tune-controller``, with numbers, met or not."""
    t = report["targets"]
    s, r = t["stop_region_p95"], t["rms_velocity_error"]
    met = lambda x: "met" if x["met"] else "NOT met"  # noqa: E731
    print(f"controller targets over {t['n_plants']} held-out plant draws: p95 stop region {s['tuned_ms']:.2f} ms "
          f"against {s['nominal_ms']:.2f} ms, ratio {s['ratio']:.3f} ({s['target']}: {met(s)}); mean RMS velocity "
          f"error {r['tuned']:.3g} against {r['nominal']:.3g} m/s, ratio {r['ratio']:.3f} ({r['target']}: {met(r)})")


def _cmd_tune(args) -> int:
    from tuning.optim.tune import tune

    from tuning.optim import registry

    registry.get(args.estimator)
    if args.motion is None and args.motion_truth != "reference":
        raise ValueError("--motion-truth applies to the windows of --motion FILE...; give the motion files")
    setup = _setup(args)
    report = tune(
        args.out, estimator=args.estimator, seed=args.seed, n_profiles=args.profiles, duration_s=args.duration,
        budget=args.budget, grad_steps=args.grad_steps, n_plants=args.plants, ka_grid=args.ka_grid,
        ka_steps=args.ka_steps, eval_profiles=args.eval_profiles,
        eval_plants=_eval_plants(args), target=args.target, progress=not args.quiet, setup=setup,
        tune_controller=args.tune_controller, blend=args.blend,
        **({"motion": args.motion, "motion_truth": args.motion_truth} if args.motion else {}),
    )
    if "ratios" not in report["held_out"]:  # a peer estimator
        for label, r in report["held_out"].items():
            p = r["pooled"]
            print(f"  {label:10s} {r['params']}: rms all {p['rms_all']:.4f}, low velocity {p['rms_low_velocity']:.4f}, "
                  f"low acceleration {p['rms_low_acceleration']:.4f} m/s^2 (held out, pooled)")
        header = ", lae_gains.h" if report["estimator"] == "lae_edge_blend" else ""
        print(f"wrote gains.json{header} and report.json to {args.out_name} ({report['seconds']:.0f} s)")
        return 0
    _print_evaluation(report["held_out"])
    if report["setup"].get("motion"):  # say which held-out profiles the open-loop rows are
        print(f"  open-loop training and held-out profiles: {report['setup']['profile_family']}")
    if report.get("tune_controller"):
        _print_targets(report)
    print(f"wrote gains.json, lae_gains.h, report.json and plots to {args.out_name} ({report['seconds']:.0f} s)")
    return 0


def _print_evaluation(held: dict) -> None:
    tuned, paper = held["tuned"], held["paper"]
    print("held-out evaluation (hard quantiser, hard switching):")
    print("  gains   tuned: " + ", ".join(f"{k} = {v:.4g}" for k, v in tuned["gains"].items()))
    print("          paper: " + ", ".join(f"{k} = {v:.4g}" for k, v in paper["gains"].items()))
    if held["setup"]["estimator"] == "lae_edge_blend":
        print("  open loop: tuned = the blended edge LAE (gains.json 'blend'; the LAE above is its M/T LAE, a_lae), "
              "paper = the paper's combined estimator")
    print(f"  {'metric (m/s^2)':24s} {'paper mean/median/p95':>28s} {'tuned mean/median/p95':>28s}")
    for key in ("rms_all", "rms_low_velocity", "rms_low_acceleration", "max_error"):
        fmt = lambda d: f"{d['mean']:.4f}/{d['median']:.4f}/{d['p95']:.4f}"  # noqa: E731
        print(f"  {key:24s} {fmt(paper['open_loop'][key]):>28s} {fmt(tuned['open_loop'][key]):>28s}")
    for key, unit in (("stop_region_ms", "ms"), ("rms_velocity_error", "m/s"), ("ripple_rms_v", "V"),
                      ("saturation_fraction", "")):
        fmt = lambda d: f"{d['mean']:.3g}/{d['median']:.3g}/{d['p95']:.3g}"  # noqa: E731
        print(f"  {key + (' (' + unit + ')' if unit else ''):24s} {fmt(paper['closed_loop'][key]):>28s} "
              f"{fmt(tuned['closed_loop'][key]):>28s}")
    for name in ("paper", "tuned"):
        m = held[name]["closed_loop"]["margins"]
        print(f"  {name} linearised margins: {m['gain_margin_db']:.1f} dB, {m['phase_margin_deg']:.1f} deg")
    for name in ("paper", "tuned"):
        loop = held[name].get("loop_lae")
        if loop is not None:
            which = "a separate loop LAE (gains.json 'loop')" if loop["source"] == "loop" else "the estimation LAE"
            print(f"  {name} closed loop: Ka = {held[name]['gains']['Ka']:.4g} acts on {which}, "
                  f"wb = {loop['wb_hz']:.4g} Hz, zeta = {loop['zeta']:.4g}")
    print("  ratios tuned/paper: " + ", ".join(f"{k} = {v:.3f}" if v is not None else f"{k} = n/a (no stop)"
                                              for k, v in held["ratios"].items()))


def _cmd_evaluate(args) -> int:
    from tuning.optim.evaluate import evaluate
    from lae_jax.rig_setup import read_setup, with_spread

    from tuning.optim.gainsfile import gains_setup, is_loop_file, read_gains
    from tuning.optim.space import TunableGains

    gains = read_gains(args.gains)
    model = read_setup(args.model, args.spread) if args.model else None
    if not is_loop_file(gains):
        return _evaluate_peer(args, gains, model)
    setup = gains_setup(gains, model)  # the file's rig; with --model every key must agree with the model
    if model is None:
        setup = with_spread(setup, args.spread)
    tuned = TunableGains(gains["wb_hz"], gains["zeta"], gains["vmin"], gains["C"], gains["Ka"])
    motion = None
    if args.motion:  # every window of the user's logs is held out
        from tuning.optim.tune import read_motion

        motion = read_motion(args.motion, args.motion_truth, setup, args.duration, args.seed, train_fraction=0.0)
    held = evaluate(tuned, gains["estimator"], args.seed, args.profiles, int(round(args.duration / setup.spec.Ts)),
                    args.plants, gains["mapping"], progress=not args.quiet, loop_lae=gains.get("loop"), setup=setup,
                    held_out=None if motion is None else (motion[0].held_out, motion[1]), blend=gains.get("blend"))
    if motion is not None:
        held["setup"]["motion"] = motion[0].info
    from lae_jax.io.atomic import write_json_atomic

    write_json_atomic(f"{args.out}/evaluation.json", held)
    _print_evaluation(held)
    print(f"wrote {args.out_name}/evaluation.json")
    return 0


def _evaluate_peer(args, gains: dict, model) -> int:
    """``evaluate`` on a peer's gains: open loop only (a peer has no Ka and no controller)."""
    from lae_jax.io.atomic import write_json_atomic
    from tuning.optim.evaluate_peer import evaluate_peer, peer_setup

    loop_flags = [f for f in ("--plants",) if f in getattr(args, "given", ())] + (["--spread"] if args.spread else [])
    if loop_flags:
        raise ValueError(f"{loop_flags[0]} does not apply to {gains['estimator']!r} gains: a peer has no loop, so "
                         "evaluate runs the open loop only (held-out profiles and the test suite)")
    setup = peer_setup(gains, model)  # the file's rig; with --model its encoder and sampling must agree
    held = None
    if args.motion:  # every window of the user's logs is held out
        from tuning.optim.tune import read_motion

        motion = read_motion(args.motion, args.motion_truth, setup, args.duration, args.seed, train_fraction=0.0)
        held = (motion[0].held_out, motion[1])
    report = evaluate_peer(gains, setup, args.seed, args.profiles, int(round(args.duration / setup.spec.Ts)), held)
    if args.motion:
        report["setup"]["motion"] = motion[0].info
    write_json_atomic(f"{args.out}/evaluation.json", report)
    print(f"held-out evaluation of {gains['estimator']} (hard quantiser; open loop, a peer has no Ka):")
    for label in ("tuned", "paper_lae"):
        r = report["held_out"][label]["pooled"]
        print(f"  {label:10s} rms all {r['rms_all']:.4f}, low velocity {r['rms_low_velocity']:.4f}, "
              f"low acceleration {r['rms_low_acceleration']:.4f} m/s^2 (pooled)")
    suite = report["test_suite"]
    kinds = ", ".join(f"{k} {v['ratio']:.3f}" for k, v in suite["per_kind"].items())
    print(f"  test suite, ratio to the paper's gains: pooled {suite['pooled']['ratio']:.3f}; {kinds}")
    print(f"wrote {args.out_name}/evaluation.json")
    return 0


def _floats(flag, text, positive=False):
    """Comma-separated finite numbers, non-negative (or positive), for a list flag."""
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    bad = [v for v in values if not math.isfinite(v) or v < 0 or (positive and v == 0)]
    if bad:
        raise ValueError(f"{flag} must be finite numbers {'> 0' if positive else '>= 0'}, got {bad[0]:g} in {text!r}")
    return values


def _cmd_compare(args) -> int:
    from tuning.optim.compare import compare, markdown_table

    setup = _setup(args)
    motion = None
    if args.motion:
        from tuning.optim.tune import read_motion

        motion = read_motion(args.motion, args.motion_truth, setup, args.duration, args.seed)
    rows = compare(args.out, seed=args.seed, n_profiles=args.profiles, duration_s=args.duration, budget=args.budget,
                   grad_steps=args.grad_steps, eval_profiles=args.eval_profiles, n_plants=args.plants,
                   names=args.estimators.split(",") if args.estimators else None, ka_grid=_floats("--ka-grid", args.ka_grid) if args.ka_grid else None,
                   progress=not args.quiet, setup=setup, motion=motion, workers=args.workers)
    print(markdown_table(rows))
    print(f"wrote compare.json, compare.md and plots to {args.out_name}")
    return 0


def _cmd_diagnose(args) -> int:
    from lae_jax.io.logs import emps_model_path, emps_path, read_log
    from lae_jax.io.model_file import read_model

    from tuning.diagnose.run import diagnose, total_steps

    log_path = emps_path() if args.log == "emps" else args.log
    model_path = args.model or (emps_model_path() if args.log == "emps" else None)
    if model_path is None:
        raise ValueError("--model MODEL.toml is required (only the built-in example `emps` has a default)")
    model = read_model(model_path)
    log = read_log(log_path, resolution=model["encoder"]["resolution"])
    second = None if args.validate is None else read_log(args.validate, resolution=model["encoder"]["resolution"])
    from tqdm import tqdm

    def step(text, steps):
        bar.set_postfix_str(text, refresh=False)
        bar.update(steps)

    # steps, not fits, so the total is known before the start; the bar shows the share done
    with tqdm(desc="diagnose", total=total_steps(args.max_effects, second is not None), disable=args.quiet,
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}{postfix}") as bar:
        cutoff = args.cutoff_hz if args.cutoff_hz is not None else (20.0 if args.log == "emps" else 40.0)
        report = diagnose(log, model, args.out, cutoff_hz=cutoff, min_gain=args.min_gain,
                          max_effects=args.max_effects, seed=args.seed, parameter_tolerance=args.parameter_tolerance,
                          validation_log=second, progress=step)
    print(report["summary"])
    print(f"wrote diagnosis.json, residual.csv, extended_model.toml, summary.txt and plots to {args.out_name}")
    return 0


def _cmd_diagnose_bench(args) -> int:
    from tuning.diagnose.bench import bench, bench_markdown

    effects = tuple(args.effects.split(",")) if args.effects else None
    out = bench(args.out, range(args.seed, args.seed + args.seeds), effects, args.duration, args.every_effect,
                progress=not args.quiet, generator=args.generator)
    print(bench_markdown(out["by_generator"]))
    print(f"wrote bench.json and bench.md to {args.out_name}")
    return 0


def _cmd_bench(args) -> int:
    from tuning.perf.bench import run_bench

    horizons = _floats("--horizons", args.horizons, positive=True)
    report = run_bench(
        batch=args.batch, n_samples=args.samples, reference_batch=args.reference_batch,
        seed=args.seed, out=args.out, progress=not args.quiet, grad_batch=args.grad_batch,
        memory_periods=args.memory_periods, horizons_s=horizons, repeats=args.repeats,
    )
    print(json.dumps(report, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lae-tune``.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog="lae-tune",
        description="Acceleration estimation from encoder data (Lee & Song, IEEE/ASME Trans. "
        "Mechatronics 6(1):58-64, 2001): reproduction and benchmarks.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def common(p, out_default, seed=True):
        p.add_argument("--out", default=out_default, help=f"output folder (default: {out_default})")
        if seed:
            p.add_argument("--seed", type=flags.seed, default=0, help="PRNG seed (default: 0)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")

    def rig(p):
        p.add_argument("--model", default=None,
                       help="model file (.toml, schema 3, docs/rig_model.md) of the rig: encoder, sampling, plant, "
                            "controller and limits (default: the embedded paper rig)")
        p.add_argument("--spread", type=flags.real(0, 1), default=None,
                       help="relative spread of every plant parameter in the draws, in (0, 1) (default: the "
                            "model's [tuning] spread, 0.2; the paper rig: its documented ranges)")

    p = sub.add_parser("tune", help="tune the estimator and Ka for a rig (default: the embedded one), export gains")
    common(p, "out/tune")
    rig(p)
    p.add_argument("--estimator", default="combined",
                   help="estimator to tune: combined (default), lae, or a peer (nd, kalman, kalman_edges, pll, "
                        "levant, foaw, timestamp, lae_edge, lae_edge_blend); peers export their params only, "
                        "lae_edge_blend also a firmware header")
    p.add_argument("--target", action=_Given, choices=("estimation", "loop", "both"), default="both",
                   help="what the exported gains serve: both (default): two LAEs on the same counts, one tuned "
                        "for the acceleration estimate and a loop LAE (gains.json 'loop' block) with the Ka that "
                        "gives the best closed loop; estimation: one LAE, the best estimate, and the Ka it allows; "
                        "loop: one LAE, the best closed loop with Ka (the two conflict; see docs/tuning.md)")
    p.add_argument("--profiles", action=_Given, type=flags.count(1), default=32, help="training profiles (default: 32)")
    p.add_argument("--duration", type=flags.seconds, default=1.0, help="seconds per profile (default: 1.0)")
    p.add_argument("--budget", type=flags.count(4), default=512,
                   help="evaluations of each batched search, >= 4 (default: 512)")
    p.add_argument("--grad-steps", type=flags.count(1), default=60, help="gradient steps (default: 60)")
    p.add_argument("--plants", action=_Given, type=flags.count(1), default=8, help="training plant draws for Ka (default: 8)")
    p.add_argument("--ka-grid", action=_Given, type=flags.count(1), default=13, help="points of the Ka grid, 0 to 60 (default: 13)")
    p.add_argument("--ka-steps", action=_Given, type=flags.count(1), default=8, help="gradient steps refining Ka (default: 8)")
    p.add_argument("--eval-profiles", action=_Given, type=flags.count(1), default=64, help="held-out profiles (default: 64)")
    p.add_argument("--eval-plants", action=_Given, type=flags.count(1), default=None,
                   help="held-out plant draws (default: 32; 128 with --tune-controller)")
    motion_flags(p, "the first 70%% of each for training, the rest held out (replaces --profiles and "
                    "--eval-profiles; see docs/tuning.md)")
    p.add_argument("--tune-controller", action="store_true",
                   help="tune the controller gains (Kp, Ki or kp, kv) jointly with Ka and the loop LAE instead of Ka "
                        "alone: p95 stop region subject to an RMS velocity error no worse than the rig's controller, "
                        "within the ripple, saturation and margin limits (docs/tuning.md)")
    p.add_argument("--no-blend", dest="blend", action="store_false",
                   help="export the paper's system only (LAE or combined rule); by default the blended edge LAE "
                        "is tuned beside it and reported instead where validation motion says so (docs/tuning.md)")
    p.set_defaults(func=_cmd_tune, check=lambda args, p=p: _check_tune(p, args))

    p = sub.add_parser("evaluate", help="Monte-Carlo evaluation of a gains file beside the paper's gains (a peer's: "
                                        "open loop and the test suite)")
    common(p, "out/evaluate")
    p.add_argument("--gains", required=True, help="gains.json written by lae-tune tune (its rig is used)")
    rig(p)
    p.add_argument("--profiles", action=_Given, type=flags.count(1), default=64, help="held-out profiles (default: 64)")
    p.add_argument("--duration", type=flags.seconds, default=1.0, help="seconds per profile (default: 1.0)")
    p.add_argument("--plants", action=_Given, type=flags.count(1), default=32,
                   help="plant draws (default: 32; LAE and combined gains only, a peer has no loop)")
    motion_flags(p, "every window held out (replaces --profiles)")
    p.set_defaults(func=_cmd_evaluate, check=lambda args, p=p: _check_motion(p, args, ("--profiles",)))

    p = sub.add_parser("compare", help="tune every estimator the same way and compare them on held-out work")
    common(p, "out/compare")
    p.add_argument("--estimators", default="", help="comma-separated names (default: every registered estimator)")
    rig(p)
    p.add_argument("--profiles", action=_Given, type=flags.count(1), default=32, help="training profiles (default: 32)")
    p.add_argument("--duration", type=flags.seconds, default=1.0, help="seconds per profile (default: 1.0)")
    p.add_argument("--budget", type=flags.count(4), default=512,
                   help="evaluations of each batched search, per estimator, >= 4 (default: 512)")
    p.add_argument("--grad-steps", type=flags.count(1), default=60, help="gradient steps for differentiable estimators (default: 60)")
    p.add_argument("--eval-profiles", action=_Given, type=flags.count(1), default=64, help="held-out profiles (default: 64)")
    motion_flags(p, "the first 70%% of each for training, the rest held out (replaces --profiles and --eval-profiles)")
    p.add_argument("--plants", type=flags.count(1), default=8, help="plant draws for the stop region (default: 8)")
    p.add_argument("--ka-grid", default="", help="Ka values tried in the loop (default: 0,5,...,40 on the paper "
                                                 "rig, scaled by the rig's mass over force constant)")
    p.add_argument("--workers", type=flags.count(1), default=None,
                   help="estimators tuned at once, a thread each (default: the number of CPU cores; the "
                        "results do not depend on it)")
    p.set_defaults(func=_cmd_compare, check=lambda args, p=p: _check_motion(p, args, ("--profiles", "--eval-profiles")))

    from tuning.chain_cli import add_parser as add_chain  # light: tuning.chain is imported when it runs

    add_chain(sub, common)

    p = sub.add_parser("paper", help="reproduce the paper's figures (open and closed loop) and results.json")
    common(p, "out/paper", seed=False)  # the reproduction draws nothing at random
    p.add_argument(
        "--mapping", choices=("continuous", "pole_matched"), default="continuous",
        help="LAE gain mapping (default: continuous, what the paper most likely ran)",
    )
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("diagnose", help="what a rig model gets wrong on a measured log, why, and the gain of fixing it")
    common(p, "out/diagnose")
    p.add_argument("log", help="measured log (.npz, .csv with t,x,u[,x_ref|v_ref], EMPS-layout .mat), "
                               "or `emps` for the shipped EMPS record")
    p.add_argument("--model", default=None, help="nominal model file (.toml); default for `emps`: the shipped one")
    p.add_argument("--cutoff-hz", type=flags.real(unit="Hz"), default=None, help="low-pass of the velocity/acceleration estimates "
                                                                 "(default: 40 Hz; 20 for `emps`)")
    p.add_argument("--min-gain", type=flags.real(0, 1), default=0.02,
                   help="smallest significant reduction of the held-out residual (default: 0.02)")
    p.add_argument("--max-effects", type=flags.count(0), default=4, help="most effects added (default: 4)")
    p.add_argument("--parameter-tolerance", type=flags.real(), default=0.2,
                   help="relative change of a nominal parameter (mass, viscous, coulomb, offset) beyond which a "
                        "significant change is named as a cause; smaller ones are listed as changed parameters "
                        "(default: 0.2)")
    p.add_argument("--validate", default=None, metavar="LOG2",
                   help="a second record of the same rig: report the nominal and the extended model's force "
                        "residual on it (cross-validation, nothing refitted)")
    p.set_defaults(func=_cmd_diagnose)

    p = sub.add_parser("diagnose-bench", help="hide each effect in generated rigs; rates of correct names and false alarms")
    common(p, "out/diagnose-bench")
    p.add_argument("--generator", choices=("synthetic", "independent", "both"), default="synthetic",
                   help="the logs: `synthetic` (the diagnosis's own kernels, exact nominal model), `independent` "
                        "(a separately written rig, nominal model off by up to 10 %%) or `both` (default: synthetic)")
    p.add_argument("--seeds", type=flags.count(1), default=50, help="seeds, from --seed on (default: 50)")
    p.add_argument("--effects", default="", help="comma-separated effects to hide, `none` included (default: all)")
    p.add_argument("--duration", type=flags.seconds, default=8.0, help="seconds per generated log (default: 8)")
    p.add_argument("--every-effect", action="store_true",
                   help="hide every effect for every seed (default: per seed one effect, in turn, and one `none` log)")
    p.set_defaults(func=_cmd_diagnose_bench)

    p = sub.add_parser("bench", help="throughput of the batched pipeline against a compiled loop and the NumPy reference (JSON)")
    common(p, "out/bench")
    p.add_argument("--batch", type=flags.count(1), default=1024, help="profiles in the JAX batch (default: 1024)")
    p.add_argument("--samples", type=flags.count(2), default=2500, help="sampling periods per profile (default: 2500)")
    p.add_argument("--reference-batch", type=flags.count(1), default=2, help="profiles run through the NumPy reference (default: 2)")
    p.add_argument("--grad-batch", type=flags.count(1), default=64, help="references in the timed closed-loop gradient (default: 64)")
    p.add_argument("--memory-periods", type=flags.count(1), default=10_000,
                   help="horizon of the gradient whose memory is measured (default: 10000)")
    p.add_argument("--horizons", default="0.05,0.1,0.2,0.5,1,2",
                   help="horizons in s of the gradient-norm study (default: 0.05,0.1,0.2,0.5,1,2)")
    p.add_argument("--repeats", type=flags.count(1), default=5,
                   help="interleaved runs of the pipeline and the compiled loop (numba, the bench extra) whose "
                        "medians are compared (default: 5)")
    p.add_argument("--cpu-devices", type=flags.count(1), default=os.cpu_count() or 1,
                   help="CPU devices JAX splits the kernels' batches over, as the compiled loop runs a thread "
                        "per core (default: the machine's cores, %(default)s here; 1: one device)")
    p.set_defaults(func=_cmd_bench)
    return parser


class _Failed(Exception):
    """A command returned a non-zero status: its staged files are dropped like those of an exception."""

    def __init__(self, status: int):
        super().__init__(status)
        self.status = status


def main(argv=None) -> int:
    """Entry point of ``lae-tune``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if hasattr(args, "check"):
        args.check(args)  # refusals argparse cannot express (exit 2 with usage, like any bad argument)
    inputs = [getattr(args, k, None) for k in ("gains", "model", "log", "validate")] + list(getattr(args, "motion", None) or [])
    why = outdir.problem(args.out, [p for p in inputs if p and p != "emps"])
    if why:
        parser.error(f"--out {args.out}: {why}")
    _start_jax(getattr(args, "cpu_devices", None))
    args.out_name = args.out  # what the messages name; the files go to a staging folder first
    try:
        with outdir.staged(args.out, args.command, sys.argv[1:] if argv is None else argv) as stage:
            args.out = str(stage)
            status = args.func(args)
            if status:
                raise _Failed(status)
        return status
    except _Failed as failed:
        return failed.status
    except ValueError as exc:
        print(f"lae-tune {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # one line, the shell's status for SIGINT, no trace
        print(f"lae-tune {args.command}: interrupted", file=sys.stderr)
        return 130




if __name__ == "__main__":
    sys.exit(main())
