"""Closed-loop scores of a batch of loop runs: stop region, velocity error, ripple of u, saturation."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax.params import EncoderSpec

SETTLE_S = 2.0  # the calibration profile's first reversal (1.25 s) is start-up: only the second counts
RIPPLE_WINDOW = 6  # samples of the moving average (2.4 ms at the paper's Ts)
#: The loop results :func:`loop_scores` reads (``fields=`` of :func:`lae_jax.control.batch.loop_batch`).
SCORED_FIELDS = ("v", "u", "saturated")
#: Limits of an acceptable loop: ripple and saturation of :func:`loop_scores`, margins of
#: :func:`lae_jax.control.linear.lae_margins` (the tuning carries them as penalties).
LIMITS = {
    "ripple_rms_v": 0.5,  # RMS of u's high-pass part (what Ka*a_e adds), V
    "saturation_fraction": 0.01,  # share of samples with |u| at u_max
    "gain_margin_db": 6.0,  # linearised loop
    "phase_margin_deg": 12.0,
}


def ripple(u, window: int = RIPPLE_WINDOW):
    """What is left of ``u`` after a moving average over ``window`` samples (what ``Ka*a_e`` adds).

    Parameters
    ----------
    u : array [K, ...]
        Control signal, time-major.
    window : int
        Moving-average length.

    Returns
    -------
    array [K, ...]
        The high-pass part of ``u``.
    """
    kernel = jnp.ones(window) / window
    smooth = jax.vmap(lambda col: jnp.convolve(col, kernel, mode="same"), in_axes=1, out_axes=1)(u.reshape(u.shape[0], -1))
    return u - smooth.reshape(u.shape)


def loop_scores(res, v_ref, spec: EncoderSpec, settle_s: float = SETTLE_S, ripple_window: int = RIPPLE_WINDOW) -> dict:
    """Hard closed-loop metrics per run (NumPy).

    Parameters
    ----------
    res : lae_jax.control.loop.LoopResult
        Loop runs, fields [K, D] (one column per plant draw).
    v_ref : array [K]
        Reference velocity.
    spec : EncoderSpec
        Encoder and sampling.
    settle_s : float
        Start-up left out.
    ripple_window : int
        Samples of the ripple's moving average (a rig's own, :attr:`lae_jax.rig_setup.RigSetup.ripple_window`).

    Returns
    -------
    dict
        Arrays [D]: ``stop_region_ms`` (mean over the stops after ``settle_s``, NaN without
        one), ``rms_velocity_error`` (m/s), ``ripple_rms_v`` (RMS of :func:`ripple`, V),
        ``saturation_fraction``.
    """
    v = np.asarray(res.v)
    keep = np.arange(v.shape[0]) * spec.Ts >= settle_s
    stops = []
    for d in range(v.shape[1]):
        regions = metrics.stop_regions(v[:, d], v_ref, spec.Ts, spec.resolution, skip_s=settle_s)
        stops.append(1e3 * np.mean([r.duration_s for r in regions]) if regions else np.nan)
    err = np.asarray(v_ref)[:, None] - v
    rip = np.asarray(ripple(res.u, ripple_window))
    return {
        "stop_region_ms": np.asarray(stops),
        "rms_velocity_error": np.sqrt(np.mean(err[keep] ** 2, axis=0)),
        "ripple_rms_v": np.sqrt(np.mean(rip[keep] ** 2, axis=0)),
        "saturation_fraction": np.mean(np.asarray(res.saturated)[keep], axis=0),
    }
