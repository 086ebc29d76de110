"""Whether a measured log can come from the rig a model file describes."""
from __future__ import annotations

import numpy as np

from lae_jax.io.logs import check_on_grid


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
