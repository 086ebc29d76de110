"""The one-page text summary of a diagnosis report."""
from __future__ import annotations

#: What each effect of the vocabulary means, for the summary.
WHAT = {
    "coulomb": "a Coulomb friction force: a constant force opposing the motion, that the model has no term for",
    "viscous": "the viscous friction (damping) coefficient is wrong",
    "mass": "the moving mass is wrong",
    "offset": "a constant force offset (gravity on an incline, a cable, an amplifier offset)",
    "stribeck": "a Stribeck hump: friction that rises towards the break-away force at low speed",
    "cogging": "a cogging force, periodic in position, acting on the mover",
    "encoder_cyclic": "a cyclic error of the encoder: the measured position is off by a periodic error, "
                      "which shows in the acceleration estimate growing with v^2",
    "position_force": "a force that varies slowly with position and is not periodic within the travel "
                      "(a cable, a spring, gravity on an uneven guide)",
    "input_delay": "a delay between the controller output and the force",
    "input_disturbance": "a signal in the logged controller output that the controller law does not produce",
}

#: Units of the reported parameters: per effect where a name means different things, else by name.
UNITS = {"mass": "kg", "viscous": "N s/m", "coulomb": "N", "offset": "N", "static": "N", "velocity": "m/s",
         "period": "m", "phase": "rad", "delay": "s", "frequency": "Hz", "duty": "of the period", "center": "m",
         "half_range": "m", "rms_force": "N", "p1": "N", "p2": "N", "p3": "N", "p4": "N"}
EFFECT_UNITS = {"cogging": {"amplitude": "N"}, "encoder_cyclic": {"amplitude": "m"},
                "input_disturbance": {"bias": "units of u", "amplitude": "units of u",
                                      **{f"{sc}{k}": "units of u" for k in range(2, 6) for sc in "sc"}}}


def unit(effect: str, key: str) -> str:
    """The unit of parameter ``key`` of ``effect`` as the summary writes it ("" for a label).

    Parameters
    ----------
    effect, key : str

    Returns
    -------
    str
    """
    return EFFECT_UNITS.get(effect, {}).get(key, UNITS.get(key, ""))


def _value(effect: str, key: str, value) -> str:
    if isinstance(value, str):
        return f"{key} = {value}"
    u = unit(effect, key)
    return f"{key} = {value:.4g}" + (f" {u}" if u else "")


def _changes(report: dict) -> list:
    lines = []
    for c in report.get("changed_parameters", []):
        if c["before"] == c["after"]:
            continue
        rel = "" if c["relative"] == float("inf") else f" ({100 * (c['after'] - c['before']) / abs(c['before']):+.1f} %)"
        u = unit(c["name"], c["name"])
        lines.append(f"   {c['name']}: {c['before']:.4g} -> {c['after']:.4g} {u}{rel}")
    return lines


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
    tol = report["settings"].get("parameter_tolerance", 0.0)
    floor = report.get("noise_floor")
    for i, e in enumerate(kept, 1):
        params = ", ".join(_value(e["name"], k, v) for k, v in e["params"].items())
        lines.append(f"{i}. {e['name']}: {WHAT[e['name']]}.")
        lines.append(f"   Fitted {params}. Held-out RMS force residual {e['rmse_before']:.4g} -> {e['rmse_after']:.4g} N "
                     f"({100 * e['gain']:.1f} % lower; 95 % interval of the ratio {e['ratio_ci95'][0]:.3f}"
                     f"-{e['ratio_ci95'][1]:.3f}).")
    changes = {c["name"]: c for c in report.get("changed_parameters", [])}
    for i, name in enumerate(report.get("named", [])[len(kept):], len(kept) + 1):
        c = changes[name]
        lines.append(f"{i}. {name}: {WHAT[name]}: {c['before']:.4g} -> {c['after']:.4g} {unit(name, name)} "
                     f"({100 * c['relative']:.1f} %, more than the {100 * tol:g} % a nominal value may be off by).")
    refit = report.get("refit")
    if refit is not None and refit["significant"]:
        lines.append("Changed parameters (the plain refit of the model's own parameters, the baseline every new "
                     f"effect had to beat; held-out residual {report['rmse_before']:.4g} -> {refit['rmse_held']:.4g} N):")
        lines += _changes(report)
    searched = floor is None or floor["verdict"] != "not_searched"
    if searched and not report.get("named"):
        lines.append("No new effect of the vocabulary lowers the held-out force residual significantly beyond the "
                     f"refit (by at least {100 * report['settings']['min_gain']:.0f} % at 95 % confidence).")
    rejected = [e for e in report["effects"] if not e["significant"]]
    if rejected:
        e = rejected[0]
        change = (f"would lower the residual by {100 * e['gain']:.1f} % only" if e["gain"] > 0.0005
                  else "would not lower the residual")
        lines.append(f"The best further candidate, {e['name']}, {change}.")
    ctrl = report.get("controller")
    if ctrl is not None and ctrl["verdict"] != "consistent":
        lines += ["", f"The logged command ({ctrl['verdict'].replace('_', ' ')}): {ctrl['message']}"]
    if floor is not None:
        fl = floor["floor"]
        lines.append("")
        if floor["verdict"] == "unexplained":
            shape = floor["shape"]
            lines.append(f"UNEXPLAINED: the final held-out residual, {floor['rmse_held']:.4g} N (95 % interval "
                         f"{floor['rmse_ci95'][0]:.4g}-{floor['rmse_ci95'][1]:.4g}), is {floor['ratio']:.1f}x the noise "
                         f"floor of this log ({fl['floor']:.3g} N: quantisation {fl['quantisation']:.3g}, broadband "
                         f"{fl['broadband']:.3g}), above the {floor['factor']:g}x a complete model leaves.")
            lines.append(f"   It follows {shape['dominant']} most (share of its variance explained by time "
                         f"{shape['time']:.2f}, velocity {shape['velocity']:.2f}, position {shape['position']:.2f}); "
                         f"the closest candidate was {floor.get('closest_candidate') or 'none'}. The model misses "
                         "something the vocabulary does not hold, or holds in another form.")
        elif floor["verdict"] == "not_searched":
            shape = floor["shape"]
            lines.append(f"NO EFFECT SEARCHED (max_effects = 0), so no verdict of fit: the held-out residual of the "
                         f"model with its own parameters refitted is {floor['rmse_held']:.4g} N (95 % interval "
                         f"{floor['rmse_ci95'][0]:.4g}-{floor['rmse_ci95'][1]:.4g}), {floor['ratio']:.1f}x the noise "
                         f"floor of this log ({fl['floor']:.3g} N); it follows {shape['dominant']} most (time "
                         f"{shape['time']:.2f}, velocity {shape['velocity']:.2f}, position {shape['position']:.2f}).")
        elif floor["verdict"] == "undecided":
            shape = floor["shape"]
            lines.append(f"NOT SHOWN TO BE EXPLAINED: the final held-out residual, {floor['rmse_held']:.4g} N, is "
                         f"{floor['ratio']:.1f}x the noise floor of this log ({fl['floor']:.3g} N), but it is carried by "
                         f"a few parts of the held-out block (95 % interval {floor['rmse_ci95'][0]:.4g}-"
                         f"{floor['rmse_ci95'][1]:.4g} N), so it is neither shown within {floor['factor']:g}x the floor nor "
                         f"above it. It follows {shape['dominant']} most (time {shape['time']:.2f}, velocity "
                         f"{shape['velocity']:.2f}, position {shape['position']:.2f}); the closest candidate was "
                         f"{floor.get('closest_candidate') or 'none'}. A longer log would decide.")
        else:
            lines.append(f"The model explains the log: the final held-out residual, {floor['rmse_held']:.4g} N, is "
                         f"{floor['ratio']:.2f}x the noise floor of this log ({fl['floor']:.3g} N: quantisation "
                         f"{fl['quantisation']:.3g}, broadband {fl['broadband']:.3g}), within {floor['factor']:g}x at "
                         "95 % confidence.")
    low = report.get("low_speed")
    if low and low["sticks"]:
        ratio = "" if low["breakaway_over_model"] is None else f" ({low['breakaway_over_model']:.2f}x)"
        lines += ["", f"Low speed: {low['sticks']} sticks (median {1e3 * low['median_duration_s']:.0f} ms); median "
                      f"break-away force {low['median_breakaway']:.3g} N against the final model's static level "
                      f"{low['median_model_level']:.3g} N{ratio}."]
    rev = (low or {}).get("reversals") or {}
    if "ratio" in rev:
        lines += [f"Around reversals and stops ({rev['windows_held']} held-out windows re-simulated open loop): RMS "
                  f"position error {rev['rmse_before']:.3g} m (model as given) -> {rev['rmse_after']:.3g} m (final), "
                  f"ratio {rev['ratio']:.2f} (95 % CI {rev['ratio_ci95'][0]:.2f}-{rev['ratio_ci95'][1]:.2f})."]
    hump = (low or {}).get("stribeck_lowspeed")
    if hump is not None:
        kept = "kept" if hump["significant"] else "not significant, not kept"
        lines += [f"A Stribeck hump fitted at low speed (static {hump['static']:.4g} N, velocity "
                  f"{hump['velocity']:.3g} m/s) changes the held-out reversal error {hump['ratio']:.2f}x (95 % CI "
                  f"{hump['ratio_ci95'][0]:.2f}-{hump['ratio_ci95'][1]:.2f}): {kept}."]
    cv = report.get("cross_validation")
    if cv is not None:
        lines += ["", f"Cross-validation on the second record ({cv['samples']} samples, nothing refitted): RMS force "
                      f"residual {cv['rmse_before']:.4g} N (model as given) -> {cv['rmse_after']:.4g} N (extended), "
                      f"gain {100 * cv['gain']:.1f} %."]
    lines += ["", f"Overall: held-out RMS force residual {report['rmse_before']:.4g} N -> {report['rmse_after']:.4g} N "
              f"(gain {100 * report['gain']:.1f} %).",
              f"Re-simulated ({report['simulation'].replace('_', ' ')}): RMS position error on the held-out block "
              f"{report['position_rmse_before']:.3g} m -> {report['position_rmse_after']:.3g} m.",
              "", "Model before: " + ", ".join(f"{k} {v:.4g} {unit(k, k)}" for k, v in report["model_before"].items()),
              "Model after:  " + ", ".join(f"{k} {v:.4g} {unit(k, k)}" for k, v in report["model_after"].items())]
    lines += _whole_record(report)
    return "\n".join(lines) + "\n"


def _whole_record(report: dict) -> list:
    """Each kept effect's whole-record refit, and which values moved from the search's."""
    fits = report.get("whole_record_fits") or []
    kept = [e for e in report["effects"] if e["significant"]]
    if not fits or not kept:
        return []
    moved = []
    for e, whole in zip(kept, fits):  # step i of the search and the same model refitted on every sample
        for k, v in e["params"].items():
            w = whole.get(k)
            if isinstance(v, (int, float)) and isinstance(w, (int, float)) and abs(w - v) > 0.01 * abs(v):
                label = e["name"] if k == e["name"] else f"{e['name']} {k}"  # coulomb's coulomb: once
                moved.append(f"{label} {v:.4g} -> {w:.4g} {unit(e['name'], k)}".rstrip())
    text = "Whole-record refit (each step's model fitted on every usable sample, to compare with a published model): "
    if not moved:
        return ["", text + "every fitted value within 1 % of the search's."]
    return ["", text + "; ".join(moved) + ". The search fits on the first 70 % of the log and judges on the rest; "
            "the refit uses all of it, so a value that moves between the two is less certain than its digits "
            "suggest."]
