"""``lae-tune diagnose-bench``: hide each effect in synthetic rigs and count how often it is named.

Each seed gives two synthetic logs (:func:`lae_jax.diagnosis.synthetic.hidden_case`): one hiding an effect of
the vocabulary (seed ``s`` hides effect ``s mod 9``, so 50 seeds hide each effect five or six
times) and one with nothing hidden; ``every_effect=True`` hides every effect for every seed
instead.  Each is diagnosed with the nominal model that lacks the effect.  Reported: the rate of correct names among hidden effects, the rate of false alarms
among ``none`` logs, and the errors of the recovered parameters against their stated tolerances.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lae_jax.io.atomic import write_json_atomic, write_text_atomic
from lae_jax.diagnosis import diagnose
from lae_jax.diagnosis.recovery import TOLERANCE, parameter_errors
from lae_jax.diagnosis.synthetic import EFFECTS, hidden_case
from lae_jax.io.model_file import check_model

TARGET_CORRECT = 0.90
TARGET_FALSE_ALARM = 0.05


def run_case(seed: int, effect: str, duration_s: float = 8.0) -> dict:
    """Make one hidden-effect log, diagnose it and score the answer.

    Parameters
    ----------
    seed : int
    effect : str
        A name of :data:`lae_jax.diagnosis.synthetic.EFFECTS`.
    duration_s : float
        Log length.

    Returns
    -------
    dict
        ``seed``, ``effect``, ``fraction``, ``named``, ``correct``, ``errors``, ``within_tolerance``.
    """
    case = hidden_case(seed, effect, duration_s)
    report = diagnose(case.log, check_model(case.model), seed=seed)
    named = report["cause"]
    row = {"seed": seed, "effect": effect, "fraction": case.fraction, "named": named, "correct": named == effect,
           "all_named": [e["name"] for e in report["effects"] if e["significant"]], "gain": report["gain"]}
    if effect != "none" and named == effect:
        errors = parameter_errors(effect, case.params, report["effects"][0]["params"])
        row["errors"] = errors
        row["within_tolerance"] = all(errors[k] <= TOLERANCE[effect][k] for k in errors)
    return row


def summarise(rows) -> dict:
    """Rates and parameter errors over bench rows.

    Parameters
    ----------
    rows : list of dict
        Output of :func:`run_case`.

    Returns
    -------
    dict
    """
    hidden = [r for r in rows if r["effect"] != "none"]
    none = [r for r in rows if r["effect"] == "none"]
    per_effect = {}
    for effect in EFFECTS:
        rs = [r for r in rows if r["effect"] == effect]
        if not rs:
            continue
        entry = {"logs": len(rs), "correct_rate": float(np.mean([r["correct"] for r in rs])),
                 "named": {n: sum(r["named"] == n for r in rs) for n in sorted({r["named"] for r in rs})}}
        ok = [r for r in rs if "errors" in r]
        if ok:
            entry["within_tolerance_rate"] = float(np.mean([r["within_tolerance"] for r in ok]))
            entry["errors"] = {k: {"median": float(np.median([r["errors"][k] for r in ok])),
                                   "p95": float(np.percentile([r["errors"][k] for r in ok], 95)),
                                   "tolerance": TOLERANCE[effect][k]} for k in TOLERANCE[effect]}
        per_effect[effect] = entry
    return {
        "correct_rate": float(np.mean([r["correct"] for r in hidden])) if hidden else None,
        "false_alarm_rate": float(np.mean([not r["correct"] for r in none])) if none else None,
        "within_tolerance_rate": float(np.mean([r.get("within_tolerance", False) for r in hidden])) if hidden else None,
        # a correct cause followed by a further, wrong effect (the search went one step too far)
        "extra_effect_rate": float(np.mean([r["correct"] and len(r["all_named"]) > 1 for r in hidden])) if hidden else None,
        "targets": {"correct_rate": TARGET_CORRECT, "false_alarm_rate": TARGET_FALSE_ALARM},
        "hidden_logs": len(hidden), "none_logs": len(none), "per_effect": per_effect,
    }


def markdown(summary: dict) -> str:
    """The bench summary as a Markdown table.

    Parameters
    ----------
    summary : dict
        Output of :func:`summarise`.

    Returns
    -------
    str
    """
    rate = {k: "-" if summary[k] is None else f"{summary[k]:.3f}"  # None: no log of that kind in the run
            for k in ("correct_rate", "false_alarm_rate", "within_tolerance_rate", "extra_effect_rate")}
    lines = [f"correct names: {rate['correct_rate']} of {summary['hidden_logs']} hidden-effect logs "
             f"(target >= {TARGET_CORRECT}); false alarms: {rate['false_alarm_rate']} of "
             f"{summary['none_logs']} logs with nothing hidden (target <= {TARGET_FALSE_ALARM}); "
             f"named and within tolerance: {rate['within_tolerance_rate']}; correct but followed by a "
             f"further effect: {rate['extra_effect_rate']}", "",
             "| effect | logs | correct | named as | within tolerance | parameter errors: median / p95 (tolerance) |",
             "| --- | ---: | ---: | --- | ---: | --- |"]
    for effect, e in summary["per_effect"].items():
        errs = "; ".join(f"{k} {v['median']:.3g} / {v['p95']:.3g} ({v['tolerance']:g})" for k, v in e.get("errors", {}).items())
        named = ", ".join(f"{k} {v}" for k, v in e["named"].items())
        tol = f"{e['within_tolerance_rate']:.2f}" if "within_tolerance_rate" in e else "-"
        lines.append(f"| {effect} | {e['logs']} | {e['correct_rate']:.2f} | {named} | {tol} | {errs} |")
    return "\n".join(lines) + "\n"


def plan(seeds, effects=EFFECTS, every_effect: bool = False) -> list:
    """The (seed, effect) logs of a bench run.

    Parameters
    ----------
    seeds : iterable of int
    effects : sequence of str
        Effects to hide (``"none"`` among them for the false-alarm logs).
    every_effect : bool
        Every effect for every seed, instead of one hidden effect and one ``none`` log per seed.

    Returns
    -------
    list of tuple
    """
    hidden = [e for e in effects if e != "none"]
    out = []
    for seed in seeds:
        if every_effect:
            out += [(seed, e) for e in effects]
        else:
            out += ([(seed, hidden[seed % len(hidden)])] if hidden else []) + ([(seed, "none")] if "none" in effects else [])
    return out


def bench(out_dir, seeds=range(50), effects=EFFECTS, duration_s: float = 8.0, every_effect: bool = False,
          progress: bool = True) -> dict:
    """Run the hidden-effect bench and write ``bench.json`` and ``bench.md``.

    Parameters
    ----------
    out_dir : str or Path
    seeds : iterable of int
    effects : sequence of str
        Effects to hide (``"none"`` for the false-alarm logs).
    duration_s : float
        Log length.
    every_effect : bool
        See :func:`plan`.
    progress : bool

    Returns
    -------
    dict
        ``summary`` and ``rows``.
    """
    from tqdm import tqdm

    seeds = list(seeds)
    unknown = [e for e in effects if e not in EFFECTS]
    if unknown:
        raise ValueError(f"unknown effect(s) {unknown}; choose from {EFFECTS}")
    if not seeds:
        raise ValueError("diagnose-bench needs at least one seed")
    rows = []
    todo = plan(seeds, effects, every_effect)
    for seed, effect in tqdm(todo, desc="diagnose-bench", disable=not progress):
        rows.append(run_case(seed, effect, duration_s))
    out = {"summary": summarise(rows), "rows": rows,
           "setup": {"seeds": seeds, "effects": list(effects), "every_effect": every_effect, "duration_s": duration_s}}
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "bench.json", out)
    write_text_atomic(out_dir / "bench.md", markdown(out["summary"]))
    return out
