"""The ``lae-tune chain`` subcommand: its options and its run (the work is :func:`tuning.chain.chain`)."""
from __future__ import annotations

from tuning import flags


def add_parser(sub, common) -> None:
    """Add ``chain`` to the ``lae-tune`` subparsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of :func:`tuning.cli.build_parser`.
    common : callable
        Adds ``--out``, ``--seed`` and ``--quiet`` to a parser, given its default folder.
    """
    p = sub.add_parser("chain", help="the whole chain on a synthetic rig with a hidden effect: diagnose its log, tune "
                                     "on the nominal and the extended model, judge both gain sets on the true rig")
    common(p, "out/chain")
    p.add_argument("--effect", default="stribeck",
                   help="effect hidden from the nominal model (default: stribeck; e.g. cogging)")
    p.add_argument("--fraction", type=flags.real(0.05, 0.3, low_open=False, high_open=False), default=0.3,
                   help="RMS of the effect's force over the RMS drive force, in [0.05, 0.3] (default: 0.3)")
    p.add_argument("--log-duration", type=flags.seconds, default=8.0, help="seconds of the synthetic log (default: 8)")
    p.add_argument("--draws", type=flags.count(1), default=128, help="plant draws around the true rig (default: 128)")
    p.add_argument("--budget", type=flags.count(4), default=128, help="evaluations of each batched search, >= 4 (default: 128)")
    p.add_argument("--profiles", type=flags.count(1), default=8, help="training profiles of each tuning (default: 8)")
    p.add_argument("--duration", type=flags.seconds, default=0.5, help="seconds per training profile (default: 0.5)")
    p.add_argument("--grad-steps", type=flags.count(1), default=10, help="gradient steps of each tuning (default: 10)")
    p.add_argument("--plants", type=flags.count(1), default=4, help="training plant draws for Ka (default: 4)")
    p.add_argument("--ka-grid", type=flags.count(1), default=7, help="points of the Ka grid (default: 7)")
    p.add_argument("--ka-steps", type=flags.count(1), default=2, help="gradient steps refining Ka (default: 2)")
    p.add_argument("--eval-profiles", type=flags.count(1), default=8, help="held-out profiles of each tuning (default: 8)")
    p.add_argument("--eval-plants", type=flags.count(1), default=8, help="held-out plant draws of each tuning (default: 8)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``lae-tune chain`` and print its table.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options of :func:`add_parser`.

    Returns
    -------
    int
        Exit status.
    """
    from pathlib import Path

    from tuning.chain import chain

    options = {"n_profiles": args.profiles, "duration_s": args.duration, "budget": args.budget,
               "grad_steps": args.grad_steps, "n_plants": args.plants, "ka_grid": args.ka_grid,
               "ka_steps": args.ka_steps, "eval_profiles": args.eval_profiles, "eval_plants": args.eval_plants}
    chain(args.out, seed=args.seed, effect=args.effect, fraction=args.fraction, duration_s=args.log_duration,
          n_draws=args.draws, tune_options=options, progress=not args.quiet)
    print((Path(args.out) / "chain.md").read_text())
    print(f"wrote chain.json, chain.md, the rig, the diagnosis and both tunings to {args.out_name}")
    return 0
