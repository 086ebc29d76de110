"""Recovered effect parameters against a known truth: errors and the tolerances they are held to."""
from __future__ import annotations

import math

#: Tolerance of each recovered parameter: relative, or absolute for phases (rad) and a duty cycle.  Strengths and
#: periods are identified from the force they make; the Stribeck curve is seen over the few slow
#: samples only, so it gets a wider band, and so does the delay, whose force is small beside the
#: quantisation jitter of u.  A position force is held to the RMS of its difference from the true
#: force over the positions both define it on, relative to the true force's RMS there, means
#: removed (:func:`force_error`): its Legendre coefficients trade off, and its range is where the log went.
TOLERANCE = {
    "coulomb": {"coulomb": 0.05}, "viscous": {"viscous": 0.02}, "mass": {"mass": 0.02}, "offset": {"offset": 0.05},
    "stribeck": {"static": 0.10, "velocity": 0.15},
    "cogging": {"amplitude": 0.05, "period": 0.01, "phase": 0.1},
    "encoder_cyclic": {"amplitude": 0.05, "period": 0.01, "phase": 0.1},
    "position_force": {"force": 0.10},
    "input_delay": {"delay": 0.25},
    "input_disturbance": {"bias": 0.05, "amplitude": 0.05, "frequency": 0.01, "phase": 0.1, "duty": 0.05},
}
#: Parameters whose error is absolute: phases (rad) and a square wave's duty (fraction of the period).
ABSOLUTE = ("phase", "duty")
#: Parameters of one shape of an effect only (a square wave's duty): scored when the truth has them.
SHAPE_ONLY = ("duty",)


def parameter_errors(effect: str, truth: dict, fitted: dict) -> dict:
    """Error of each recovered parameter (relative; absolute for :data:`ABSOLUTE`, phases wrapped).

    Parameters
    ----------
    effect : str
    truth, fitted : dict
        Parameters by name.

    Returns
    -------
    dict
        ``{name: error}``; a :data:`SHAPE_ONLY` key the truth lacks is left out, one the fit lacks
        (a sine fitted to a square wave) has an infinite error.
    """
    if effect == "position_force":
        return {"force": force_error(truth, fitted)}
    out = {}
    for key in TOLERANCE[effect]:
        if key in SHAPE_ONLY and key not in truth:
            continue
        if key in SHAPE_ONLY and key not in fitted:
            out[key] = math.inf
            continue
        t, f = float(truth[key]), float(fitted[key])
        if key == "phase":
            out[key] = abs(math.remainder(f - t, 2 * math.pi))
        elif key in ABSOLUTE:
            out[key] = abs(f - t)
        else:
            out[key] = abs(f - t) / max(abs(t), 1e-300)
    return out


def force_error(truth: dict, fitted: dict, points: int = 512) -> float:
    """Relative RMS difference of two position forces over the positions both define them on.

    Parameters
    ----------
    truth, fitted : dict
        ``p1 .. p4``, ``center``, ``half_range`` (``[effects.position_force]`` by their report names).
    points : int
        Evaluation points.

    Returns
    -------
    float
        ``RMS(F_fitted - F_true) / RMS(F_true)``, each without its mean over the common range (a
        constant is the offset's); inf when the ranges do not overlap.
    """
    import numpy as np

    from lae_jax.plant import effects as ef

    def force(p):
        return ef.position_force_params(tuple(float(p[f"p{k}"]) for k in range(1, ef.POSITION_DEGREE + 1)),
                                        float(p["center"]), float(p["half_range"]))

    lo = max(truth["center"] - truth["half_range"], fitted["center"] - fitted["half_range"])
    hi = min(truth["center"] + truth["half_range"], fitted["center"] + fitted["half_range"])
    if not hi > lo:
        return math.inf
    x = np.linspace(lo, hi, points)
    true = np.asarray(ef.position_force(x, force(truth)), float)
    true = true - true.mean()  # a constant is the offset's business, on either range
    fit = np.asarray(ef.position_force(x, force(fitted)), float)
    diff = fit - fit.mean() - true
    return float(np.sqrt(np.mean(diff ** 2)) / max(np.sqrt(np.mean(true ** 2)), 1e-300))
