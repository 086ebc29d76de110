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
