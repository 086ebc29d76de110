"""Whether a measured log can come from the rig a model file describes."""
from __future__ import annotations

import numpy as np

from lae_jax.io.logs import check_on_grid

#: A log whose motion implies a mass outside [1/UNITS_FACTOR, UNITS_FACTOR] times the model's is
#: refused as a units error: on the benches' logs (nominal models off by up to 10 %, mass errors of
#: up to 60 %) the implied mass lies within 0.7-1.6 times the model's, and a unit prefix is 1000x.
UNITS_FACTOR = 10.0


def check_log_against_model(log, model: dict, name: str = "log") -> None:
    """Refuse a log that cannot come from the rig the model describes.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
    model : dict
        Checked model tables.
    name : str
        Used in messages.

    Raises
    ------
    ValueError
        When the sampling period, the encoder grid, the travel or the units of u do not fit.
    """
    Ts = model["sampling"]["Ts"]
    if abs(log.Ts - Ts) > 0.01 * Ts:
        hint = " (time in ms instead of s?)" if abs(log.Ts / Ts - 1000) < 10 else ""
        raise ValueError(f"{name}: sampling period {log.Ts:g} s differs from the model's Ts = {Ts:g} s{hint}")
    res = model["encoder"]["resolution"]
    check_on_grid(name, log.x, res)
    if np.ptp(log.x) < 100 * res:
        raise ValueError(f"{name}: the position moves over {np.ptp(log.x) / res:.0f} counts only; nothing to diagnose")
    ctrl = model.get("controller")
    if ctrl is not None and np.abs(log.u).max() > 1.001 * ctrl["u_max"]:
        raise ValueError(f"{name}: |u| reaches {np.abs(log.u).max():g}, above the model's u_max = {ctrl['u_max']:g} "
                         f"(units of u?)")


def implied_mass(prep, model: dict) -> float:
    """The mass the log's motion implies: ``Kf u = M a + b v + Fc sign(v) + F0`` by least squares.

    Parameters
    ----------
    prep : lae_jax.diagnosis.identify.Prepared
        The log made ready for fitting (its moving samples, the estimates' low-pass).
    model : dict
        Checked model tables (``force_constant``).

    Returns
    -------
    float
        M in kg.
    """
    from lae_jax.diagnosis.identify import lowpass

    moving = np.asarray(prep.train | prep.held)
    force = np.asarray(lowpass(model["plant"]["force_constant"] * np.asarray(prep.u, float), prep.Ts, prep.cutoff_hz))
    v, a = np.asarray(prep.v, float)[moving], np.asarray(prep.a, float)[moving]
    X = np.column_stack([a, v, np.sign(v), np.ones_like(v)])
    return float(np.linalg.lstsq(X, force[moving], rcond=None)[0][0])


def check_units(prep, model: dict, name: str = "log") -> None:
    """Refuse a log whose motion and command cannot both be in the model's units.

    Parameters
    ----------
    prep : lae_jax.diagnosis.identify.Prepared
    model : dict
        Checked model tables.
    name : str
        Used in messages.

    Raises
    ------
    ValueError
        When the implied mass (:func:`implied_mass`) is not within :data:`UNITS_FACTOR` of the
        model's, with the unit prefix it points to.
    """
    mass = model["plant"]["mass"]
    implied = implied_mass(prep, model)
    ratio = implied / mass
    if 1 / UNITS_FACTOR <= ratio <= UNITS_FACTOR:
        return
    if ratio <= 0:
        raise ValueError(f"{name}: the logged u and the motion imply a negative mass ({implied:.3g} kg): u pushes "
                         "against the motion it makes; check the sign of u, of x or of [plant] force_constant")
    hint = ("positions in mm instead of m?" if 3e-4 <= ratio <= 3e-3 else
            "positions in km, or u in mV instead of V?" if 3e2 <= ratio <= 3e3 else
            "the units of x, of u or of the model's mass and force constant?")
    raise ValueError(f"{name}: the logged u and the motion imply a mass of {implied:.4g} kg, {ratio:.3g}x the "
                     f"model's {mass:g} kg: a units error ({hint})")
