"""Recovered effect parameters against a known truth: errors and the tolerances they are held to."""
from __future__ import annotations

import math

#: Tolerance of each recovered parameter: relative, or absolute for phases (rad) and a duty cycle.  Strengths and
#: periods are identified from the force they make; the Stribeck curve is seen over the few slow
#: samples only, so it gets a wider band, and so does the delay, whose force is small beside the
#: quantisation jitter of u.  A position force is held to its RMS over its range
#: (:func:`lae_jax.plant.effects.position_force_rms`): its Legendre coefficients trade off.
TOLERANCE = {
    "coulomb": {"coulomb": 0.05}, "viscous": {"viscous": 0.02}, "mass": {"mass": 0.02}, "offset": {"offset": 0.05},
    "stribeck": {"static": 0.10, "velocity": 0.15},
    "cogging": {"amplitude": 0.05, "period": 0.01, "phase": 0.1},
    "encoder_cyclic": {"amplitude": 0.05, "period": 0.01, "phase": 0.1},
    "position_force": {"rms_force": 0.10},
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
