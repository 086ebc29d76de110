"""``lae-tune diagnose-bench``: hide each effect in generated rigs and count how often it is named.

Two generators make the logs.  ``synthetic`` (:func:`lae_jax.diagnosis.synthetic.hidden_case`)
shares the diagnosis's kernels and hands it an exactly right nominal model: it measures whether
each effect can be told apart.  ``independent``
(:func:`lae_jax.diagnosis.independent_rig.independent_case`) is a separately written world (its
own integrator, friction law, controller with a filtered velocity, reference, a drawn rig, and a
nominal model off by up to 10 % in every parameter it does not hide): it measures whether the
diagnosis is right about a rig it was not written with.

Each seed gives two logs per generator: one hiding an effect of the vocabulary (seed ``s`` hides
the ``s mod n``-th of the ``n`` effects, so 50 seeds hide each of 10 effects five times) and one
with nothing hidden; ``every_effect=True`` hides every effect for every seed instead.  Each log is
diagnosed with the nominal model that lacks the effect and scored from the report's first cause
(``cause``), its parameters (``cause_params``) and every cause named (``named``):

* ``correct``: the first cause is the hidden effect and its parameters are within
  :data:`lae_jax.diagnosis.recovery.TOLERANCE`;
* ``out_of_tolerance``: the right name, a parameter outside its tolerance;
* ``miss``: nothing named; ``wrong``: the first cause is another effect;
* ``extra``: a right first cause followed by further causes (counted besides the above);
* on a log with nothing hidden, any cause is a ``false_alarm``;
* ``error``: the diagnosis refused the log or failed on it (a ``ValueError`` or ``RuntimeError``,
  its message kept in the row): a failure, counted so that one log does not stop the bench.

A hidden mass, viscous or Coulomb change is named as that parameter, with its changed value.
"""
from __future__ import annotations

import inspect
import math
import time
from pathlib import Path

import numpy as np

from lae_jax.io.atomic import write_json_atomic, write_text_atomic
from lae_jax.diagnosis import diagnose
from lae_jax.diagnosis import independent_rig, recovery, synthetic
from lae_jax.diagnosis.recovery import TOLERANCE
from lae_jax.diagnosis.synthetic import EFFECTS
from lae_jax.io.model_file import check_model
from lae_jax.plant.effects import VOCABULARY

TARGET_CORRECT = 0.90
TARGET_FALSE_ALARM = 0.05
GENERATORS = ("synthetic", "independent")
#: Effects each generator can hide (``none`` first, then the diagnosis's vocabulary in order).
GENERATOR_EFFECTS = {"synthetic": EFFECTS,
                     "independent": tuple(e for e in ("none", *VOCABULARY) if e in independent_rig.EFFECTS)}
#: Strength parameters in one unit per effect: a parameter whose true value is 0 (a disturbance
#: without bias) is scored against the largest of them rather than against itself.
SCALE_KEYS = {"input_disturbance": ("bias", "amplitude")}
OUTCOMES = ("correct", "out_of_tolerance", "miss", "wrong", "error")


def make_case(generator: str, seed: int, effect: str, duration_s: float = 8.0):
    """One log of a generator with its nominal model and the hidden effect's truth.

    Parameters
    ----------
    generator : {"synthetic", "independent"}
    seed : int
    effect : str
        A name of ``GENERATOR_EFFECTS[generator]``.
    duration_s : float

    Returns
    -------
    tuple
        ``(log, model, params, fraction, info)``: ``info`` holds what the generator says besides
        (the independent rig's controller kind and target fraction).
    """
    if generator not in GENERATORS:
        raise ValueError(f"generator must be one of {GENERATORS}, got {generator!r}")
    if effect not in GENERATOR_EFFECTS[generator]:
        raise ValueError(f"unknown effect {effect!r} for the {generator} generator; choose from "
                         f"{GENERATOR_EFFECTS[generator]}")
    if generator == "synthetic":
        case = synthetic.hidden_case(seed, effect, duration_s)
        return case.log, case.model, case.params, case.fraction, {}
    case = independent_rig.independent_case(seed, effect, duration_s)
    info = {"controller": case.controller, "target": case.target}
    if effect == "input_disturbance":
        info["waveform"] = case.truth["disturbance"]["waveform"]
    return case.log, case.model, case.params, case.fraction, info


def _diagnose_options(generator: str) -> dict:
    """Keyword arguments of the diagnosis per generator.

    The synthetic rig's nominal model is exact, so a generator that states how far a refitted
    parameter may move before it counts as a cause (``synthetic.PARAMETER_TOLERANCE``) has it
    applied; the independent rig's nominal model is off by up to 10 %, below the diagnosis's own
    default.
    """
    accepts = "parameter_tolerance" in inspect.signature(diagnose).parameters
    if generator == "synthetic" and accepts and hasattr(synthetic, "PARAMETER_TOLERANCE"):
        return {"parameter_tolerance": synthetic.PARAMETER_TOLERANCE}
    return {}


def report_causes(report: dict) -> tuple:
    """The first cause, its parameters and every cause named, from a diagnosis report.

    Parameters
    ----------
    report : dict
        Output of :func:`lae_jax.diagnosis.diagnose`.

    Returns
    -------
    tuple
        ``(cause, cause_params, named)``; reports without ``cause_params`` / ``named`` give the
        first effect's parameters and the significant effects' names.
    """
    cause = report["cause"]
    if "named" in report:
        named = list(report["named"])
    else:
        named = [e["name"] for e in report["effects"] if e["significant"]]
    if "cause_params" in report:
        params = dict(report["cause_params"])
    else:
        params = dict(report["effects"][0]["params"]) if cause != "none" and report["effects"] else {}
    return cause, params, named


def score_params(effect: str, truth: dict, fitted: dict) -> dict:
    """Errors of the recovered parameters, as :func:`lae_jax.diagnosis.recovery.parameter_errors`.

    Over the keys of ``TOLERANCE[effect]`` that the truth has: relative errors, absolute ones for
    ``recovery.ABSOLUTE`` (phases wrapped, in rad); a key the fit lacks (a sine fitted to a square
    wave has no duty) has the error None, out of tolerance; a true value of 0 is scored against
    the effect's largest strength (:data:`SCALE_KEYS`).  A position force is scored by the force
    it makes (:func:`lae_jax.diagnosis.recovery.force_error`, None when the ranges do not meet).

    Parameters
    ----------
    effect : str
    truth, fitted : dict

    Returns
    -------
    dict
        ``{name: error}`` (empty when TOLERANCE has no entry for the effect).
    """
    if effect == "position_force":
        needed = ("p1", "p2", "p3", "p4", "center", "half_range")
        error = recovery.force_error(truth, fitted) if all(k in fitted for k in needed) else math.inf
        return {"force": error if math.isfinite(error) else None}
    absolute = getattr(recovery, "ABSOLUTE", ("phase",))
    scale = max((abs(truth[k]) for k in SCALE_KEYS.get(effect, ()) if k in truth), default=0.0)
    out = {}
    for key in TOLERANCE.get(effect, {}):
        if key not in truth:
            continue
        if key not in fitted:
            out[key] = None
            continue
        t, f = float(truth[key]), float(fitted[key])
        if key == "phase":
            out[key] = abs(math.remainder(f - t, 2 * math.pi))
        elif key in absolute:
            out[key] = abs(f - t)
        else:
            out[key] = abs(f - t) / max(abs(t) if t != 0 else scale, 1e-300)
    return out


def run_case(seed: int, effect: str, duration_s: float = 8.0, generator: str = "synthetic") -> dict:
    """Make one hidden-effect log, diagnose it and score the answer.

    Parameters
    ----------
    seed : int
    effect : str
        A name of ``GENERATOR_EFFECTS[generator]``.
    duration_s : float
        Log length.
    generator : {"synthetic", "independent"}

    Returns
    -------
    dict
        ``generator``, ``seed``, ``effect``, ``fraction``, ``named`` (the first cause),
        ``all_named``, ``correct`` (the first cause is the hidden effect), ``errors`` and
        ``within_tolerance`` (when it is), ``outcome`` (one of :data:`OUTCOMES`, or ``"none"`` /
        ``"false_alarm"`` on a log with nothing hidden), ``extra``, ``gain``, ``seconds``.
    """
    start = time.perf_counter()
    log, model, truth, fraction, info = make_case(generator, seed, effect, duration_s)
    row = {"generator": generator, "seed": seed, "effect": effect, "fraction": fraction, "truth": truth, **info}
    try:
        report = diagnose(log, check_model(model), seed=seed, **_diagnose_options(generator))
    except (ValueError, RuntimeError) as exc:
        return {**row, "named": "error", "all_named": [], "correct": False, "gain": None, "cause_params": {},
                "outcome": "error", "error": f"{type(exc).__name__}: {exc}", "extra": False,
                "seconds": time.perf_counter() - start}
    cause, params, named = report_causes(report)
    row.update(named=cause, all_named=named, correct=cause == effect, gain=report["gain"], cause_params=params)
    if effect == "none":
        row["outcome"] = "none" if cause == "none" else "false_alarm"
    elif cause == effect:
        errors = score_params(effect, truth, params)
        if effect in TOLERANCE and not errors:
            raise ValueError(f"the {generator} generator's truth of {effect} has none of the parameters "
                             f"{sorted(TOLERANCE[effect])} it is scored on")
        row["errors"] = errors
        row["within_tolerance"] = (all(err is not None and err <= TOLERANCE[effect][k] for k, err in errors.items())
                                   if effect in TOLERANCE else None)
        row["outcome"] = "out_of_tolerance" if row["within_tolerance"] is False else "correct"
    else:
        row["outcome"] = "miss" if cause == "none" else "wrong"
    row["extra"] = effect != "none" and cause == effect and len(named) > 1
    row["seconds"] = time.perf_counter() - start
    return row


def _outcome(row: dict) -> str:
    """A row's outcome (rows written before outcomes were recorded are derived from their fields)."""
    if "outcome" in row:
        return row["outcome"]
    if row["effect"] == "none":
        return "none" if row["correct"] else "false_alarm"
    if row["correct"]:
        return "correct" if row.get("within_tolerance", True) else "out_of_tolerance"
    return "miss" if row["named"] == "none" else "wrong"


def summarise(rows) -> dict:
    """Rates, outcome counts and parameter errors over bench rows (of one generator).

    Parameters
    ----------
    rows : list of dict
        Output of :func:`run_case`.

    Returns
    -------
    dict
        ``correct_rate`` (the right first cause), ``within_tolerance_rate`` (and its parameters
        within tolerance: the ``correct`` outcome), ``false_alarm_rate``, ``extra_effect_rate``,
        ``outcomes`` (counts over the hidden-effect logs), ``seconds_per_log``, ``per_effect``.
    """
    hidden = [r for r in rows if r["effect"] != "none"]
    none = [r for r in rows if r["effect"] == "none"]
    order = list(dict.fromkeys([*GENERATOR_EFFECTS["synthetic"], *GENERATOR_EFFECTS["independent"],
                                *(r["effect"] for r in rows)]))
    per_effect = {}
    for effect in order:
        rs = [r for r in rows if r["effect"] == effect]
        if not rs:
            continue
        outcomes = [_outcome(r) for r in rs]
        entry = {"logs": len(rs), "correct_rate": float(np.mean([r["correct"] for r in rs])),
                 "named": {n: sum(r["named"] == n for r in rs) for n in sorted({r["named"] for r in rs})},
                 "outcomes": {o: outcomes.count(o) for o in (("none", "false_alarm", "error") if effect == "none" else OUTCOMES)},
                 "extra": sum(bool(r.get("extra", r["correct"] and len(r["all_named"]) > 1)) for r in rs if effect != "none"),
                 "fraction_median": float(np.median([r["fraction"] for r in rs])) if "fraction" in rs[0] else None}
        ok = [r for r in rs if "errors" in r]
        if ok:
            entry["within_tolerance_rate"] = float(np.mean([r["within_tolerance"] is not False for r in ok]))
            errors = {}
            for k in TOLERANCE.get(effect, {}):
                values = [r["errors"][k] for r in ok if r["errors"].get(k) is not None]
                if values:
                    errors[k] = {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)),
                                 "tolerance": TOLERANCE[effect][k]}
            entry["errors"] = errors
        per_effect[effect] = entry
    hidden_outcomes = [_outcome(r) for r in hidden]
    seconds = [r["seconds"] for r in rows if "seconds" in r]
    return {
        "correct_rate": float(np.mean([r["correct"] for r in hidden])) if hidden else None,
        # a failed diagnosis of a log with nothing hidden counts against it as well
        "false_alarm_rate": float(np.mean([not r["correct"] for r in none])) if none else None,
        "within_tolerance_rate": float(np.mean([o == "correct" for o in hidden_outcomes])) if hidden else None,
        # a correct cause followed by a further one (the search went one step too far)
        "extra_effect_rate": float(np.mean([r["correct"] and len(r["all_named"]) > 1 for r in hidden])) if hidden else None,
        "outcomes": {o: hidden_outcomes.count(o) for o in OUTCOMES},
        "seconds_per_log": {"median": float(np.median(seconds)), "max": float(np.max(seconds))} if seconds else None,
        "targets": {"correct_rate": TARGET_CORRECT, "false_alarm_rate": TARGET_FALSE_ALARM},
        "hidden_logs": len(hidden), "none_logs": len(none), "per_effect": per_effect,
    }


def markdown(summary: dict, title: str | None = None) -> str:
    """The bench summary of one generator as a Markdown table.

    Parameters
    ----------
    summary : dict
        Output of :func:`summarise`.
    title : str, optional
        A heading line above it.

    Returns
    -------
    str
    """
    rate = {k: "-" if summary[k] is None else f"{summary[k]:.3f}"  # None: no log of that kind in the run
            for k in ("correct_rate", "false_alarm_rate", "within_tolerance_rate", "extra_effect_rate")}
    seconds = summary.get("seconds_per_log")
    lines = [f"### {title}", ""] if title else []
    lines += [f"correct (the hidden effect first, its parameters within tolerance): {rate['within_tolerance_rate']} "
              f"of {summary['hidden_logs']} hidden-effect logs; the right name: {rate['correct_rate']} "
              f"(target >= {TARGET_CORRECT}); false alarms: {rate['false_alarm_rate']} of "
              f"{summary['none_logs']} logs with nothing hidden (target <= {TARGET_FALSE_ALARM}); a right "
              f"first cause followed by a further one: {rate['extra_effect_rate']}"
              + (f"; {seconds['median']:.1f} s per log (median)" if seconds else ""), "",
              "| effect | logs | correct | right name, out of tolerance | miss | wrong name | failed | extra names "
              "| named as | parameter errors: median / p95 (tolerance) |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for effect, e in summary["per_effect"].items():
        errs = "; ".join(f"{k} {v['median']:.3g} / {v['p95']:.3g} ({v['tolerance']:g})" for k, v in e.get("errors", {}).items())
        named = ", ".join(f"{k} {v}" for k, v in e["named"].items())
        o = e.get("outcomes", {})
        if effect == "none":  # nothing named is right; any cause is a false alarm
            counts = f"{o.get('none', '-')} | - | - | {o.get('false_alarm', '-')} | {o.get('error', '-')} | -"
        else:
            counts = " | ".join(str(o.get(k, "-")) for k in OUTCOMES) + f" | {e.get('extra', '-')}"
        lines.append(f"| {effect} | {e['logs']} | {counts} | {named} | {errs} |")
    return "\n".join(lines) + "\n"


def comparison(by_generator: dict) -> str:
    """Correct rates per effect of every generator side by side, as a Markdown table.

    Parameters
    ----------
    by_generator : dict
        ``{generator: summarise(...)}``.

    Returns
    -------
    str
    """
    names = list(by_generator)
    effects = list(dict.fromkeys(e for s in by_generator.values() for e in s["per_effect"]))
    lines = ["| effect | " + " | ".join(f"{g}: correct / right name / logs" for g in names) + " |",
             "| --- | " + " | ".join("---:" for _ in names) + " |"]
    for effect in effects:
        cells = []
        for g in names:
            e = by_generator[g]["per_effect"].get(effect)
            if e is None:
                cells.append("-")
            elif effect == "none":  # no cause named is the right answer
                cells.append(f"{e['outcomes'].get('none', 0)} / - / {e['logs']}")
            else:
                cells.append(f"{e['outcomes'].get('correct', 0)} / {round(e['correct_rate'] * e['logs'])} / {e['logs']}")
        lines.append(f"| {effect} | " + " | ".join(cells) + " |")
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


def bench(out_dir, seeds=range(50), effects=None, duration_s: float = 8.0, every_effect: bool = False,
          progress: bool = True, generator: str = "synthetic") -> dict:
    """Run the hidden-effect bench and write ``bench.json`` and ``bench.md``.

    Parameters
    ----------
    out_dir : str or Path
    seeds : iterable of int
    effects : sequence of str, optional
        Effects to hide (``"none"`` for the false-alarm logs); default every effect the
        generator can hide (:data:`GENERATOR_EFFECTS`).
    duration_s : float
        Log length.
    every_effect : bool
        See :func:`plan`.
    progress : bool
    generator : {"synthetic", "independent", "both"}
        Which generator makes the logs; ``"both"`` runs the same plan on each.

    Returns
    -------
    dict
        ``by_generator`` (a :func:`summarise` per generator), ``summary`` (the one generator's,
        when one ran), ``rows`` and ``setup``.
    """
    from tqdm import tqdm

    if generator not in (*GENERATORS, "both"):
        raise ValueError(f"generator must be one of {(*GENERATORS, 'both')}, got {generator!r}")
    generators = GENERATORS if generator == "both" else (generator,)
    seeds = list(seeds)
    if not seeds:
        raise ValueError("diagnose-bench needs at least one seed")
    todo = []
    for g in generators:
        chosen = GENERATOR_EFFECTS[g] if effects is None else tuple(effects)
        unknown = [e for e in chosen if e not in GENERATOR_EFFECTS[g]]
        if unknown:
            raise ValueError(f"unknown effect(s) {unknown} for the {g} generator; choose from {GENERATOR_EFFECTS[g]}")
        todo += [(g, seed, effect) for seed, effect in plan(seeds, chosen, every_effect)]
    rows = [run_case(seed, effect, duration_s, g) for g, seed, effect in tqdm(todo, desc="diagnose-bench", disable=not progress)]
    by_generator = {g: summarise([r for r in rows if r["generator"] == g]) for g in generators}
    out = {"by_generator": by_generator, "rows": rows,
           "setup": {"generators": list(generators), "seeds": seeds, "effects": None if effects is None else list(effects),
                     "every_effect": every_effect, "duration_s": duration_s}}
    if len(generators) == 1:
        out["summary"] = by_generator[generators[0]]
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "bench.json", out)
    write_text_atomic(out_dir / "bench.md", bench_markdown(by_generator))
    return out


def bench_markdown(by_generator: dict) -> str:
    """``bench.md``: a section per generator, and the side-by-side table when there are several.

    Parameters
    ----------
    by_generator : dict
        ``{generator: summarise(...)}``.

    Returns
    -------
    str
    """
    parts = [markdown(s, f"{g} generator") for g, s in by_generator.items()]
    if len(by_generator) > 1:
        parts.append("### Both generators\n\n" + comparison(by_generator))
    return "\n".join(parts)
