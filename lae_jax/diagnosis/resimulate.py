"""Re-simulation of a rig model against a measured log, with the model's controller.

The controller (gains, saturation, law) and the plant options are the model file's, read by
:func:`lae_jax.io.model_file.controller` and :func:`lae_jax.io.model_file.rig_options`.
"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.io import model_file as mf
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs

WINDOW_S = 0.5  # open-loop re-simulation windows
SUBSTEPS = 4


def controller_of(model: dict):
    """The controller gains of a model's ``[controller]`` table, or None.

    Parameters
    ----------
    model : dict

    Returns
    -------
    PDPosition, PIVelocity or None
        With the table's ``u_max`` (:func:`lae_jax.io.model_file.controller`).
    """
    found = mf.controller(model)
    return None if found is None else found[0]


def reference_of(log, controller):
    """The logged reference the controller tracks (``x_ref`` or ``v_ref``), or None.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
    controller : PDPosition, PIVelocity or None

    Returns
    -------
    numpy.ndarray [T] or None
    """
    if controller is None:
        return None
    ref = log.x_ref if isinstance(controller, rs.PDPosition) else log.v_ref
    return None if ref is None else np.asarray(ref, float)


def controller_output(log, model: dict):
    """What the model's controller law outputs on the logged motion, or None without a law.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
    model : dict
        Checked model tables.

    Returns
    -------
    numpy.ndarray [T] or None
        ``u_law``; None when the model has no controller or the log no reference.
    """
    found = mf.controller(model)
    controller, law = (None, None) if found is None else found
    ref = reference_of(log, controller)
    if controller is None or ref is None:
        return None
    return np.asarray(rs.controller_law(controller, log.x, ref, log.Ts, controller.u_max, law))


def resimulate(log, model: dict, rig: ef.RigModel, prep):
    """Simulated measured position of ``rig`` against the log.

    Closed loop from the log's reference when the model has a controller and the log a
    reference; otherwise open loop from the logged u over windows of ``WINDOW_S`` restarted
    from the measured state.

    Parameters
    ----------
    log : Log
    model : dict
    rig : RigModel
    prep : lae_jax.diagnosis.identify.Prepared

    Returns
    -------
    tuple
        ``(x_sim [T], mode)`` with mode ``"closed_loop"`` or ``"open_loop_windows"``.
    """
    found = mf.controller(model)
    controller, law = (None, None) if found is None else found
    u_max = math.inf if controller is None else controller.u_max
    spec = rs.sim_spec(log.Ts, model["encoder"]["resolution"], SUBSTEPS, u_max, mf.rig_options(model))
    ref = reference_of(log, controller)
    if controller is not None and ref is not None:
        trace = rs.simulate_closed_loop(rig, controller, spec, ref, x0=float(log.x[0]), t0=float(log.t[0]), law=law)
        return np.asarray(trace.x_m), "closed_loop"
    window = max(2, int(round(WINDOW_S / log.Ts)))
    x_sim = rs.open_loop_windows(rig, spec, log.u, log.x, prep.v, window)
    return np.asarray(x_sim), "open_loop_windows"
