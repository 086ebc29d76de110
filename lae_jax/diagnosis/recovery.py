"""Recovered effect parameters against a known truth: errors and the tolerances they are held to."""
from __future__ import annotations

import math

#: Tolerance of each recovered parameter: relative, or absolute in rad for phases.  Strengths and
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
    "input_disturbance": {"bias": 0.05, "amplitude": 0.05, "frequency": 0.01, "phase": 0.1},
}


def parameter_errors(effect: str, truth: dict, fitted: dict) -> dict:
    """Error of each recovered parameter (relative; absolute wrapped error in rad for phases).

    Parameters
    ----------
    effect : str
    truth, fitted : dict
        Parameters by name.

    Returns
    -------
    dict
        ``{name: error}``.
    """
    out = {}
    for key in TOLERANCE[effect]:
        t, f = float(truth[key]), float(fitted[key])
        if key == "phase":
            out[key] = abs(math.remainder(f - t, 2 * math.pi))
        else:
            out[key] = abs(f - t) / max(abs(t), 1e-300)
    return out
