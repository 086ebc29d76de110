"""Gradients through the closed loop over long horizons: do they explode, and what tames them.

The loss is the mean squared velocity error of the paper-like rig on the calibration profile
(started from rest, ``v_r = V sin(2 pi f t)``), taken through the smooth encoder surrogate and
the M/T/LAE path.  For each horizon the gradient with respect to ``log`` of (Kp, Ki, Ka, wb,
zeta) is reported (dimensionless sensitivities), once through the whole horizon and once with
back-propagation truncated at segment boundaries (the carry's gradient is cut every
``segment_s``), the standard remedy when a long rollout's gradient grows with its length.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.estimators.gains import lae_gains
from lae_jax.control.loop import ControllerGains, EstimatorGains, LoopConfig, loop_init, rollout
from lae_jax.params import EncoderSpec, SwitchParams
from lae_jax.encoder.quantizer import quantizer
from lae_jax.plant.rig import CALIBRATION_AMPLITUDE, CALIBRATION_FREQ_HZ, paper_rig

PARAM_NAMES = ("Kp", "Ki", "Ka", "wb_hz", "zeta")
NOMINAL = (60.0, 2000.0, 25.0, 50.0, 0.707)


def _reference(K, Ts, dtype):
    t = jnp.arange(K, dtype=dtype) * Ts
    w = 2 * jnp.pi * CALIBRATION_FREQ_HZ
    return CALIBRATION_AMPLITUDE * jnp.sin(w * t), CALIBRATION_AMPLITUDE * w * jnp.cos(w * t)


def tracking_loss(log_params, n_periods: int, spec: EncoderSpec, segment: int = 0, checkpoint: bool = True):
    """Mean squared velocity error (mm/s)^2 of the rig, as a function of log-gains.

    Parameters
    ----------
    log_params : array [5]
        ``log`` of (Kp, Ki, Ka, wb_hz, zeta).
    n_periods : int
        Horizon in sampling periods.
    spec : EncoderSpec
        Encoder and sampling.
    segment : int
        When > 0, cut the gradient through the carry every ``segment`` periods (truncated
        back-propagation; the forward value is unchanged).  Must divide ``n_periods``.
    checkpoint : bool
        Rematerialise the scan body (bounded memory).

    Returns
    -------
    array
        The loss.
    """
    Kp, Ki, Ka, wb_hz, zeta = jnp.exp(log_params)
    v_ref, a_ref = _reference(n_periods, spec.Ts, log_params.dtype)
    est = EstimatorGains(lae_gains(wb_hz, zeta, spec.Ts), SwitchParams(0.0012, 0.05))
    ctrl = ControllerGains(Kp, Ki, Ka, 10.0)
    config = LoopConfig(quantizer=quantizer("smooth", 0.3), checkpoint=checkpoint)
    state = loop_init(0.0, spec, config, dtype=log_params.dtype)
    dist = jnp.zeros_like(v_ref)
    run = partial(rollout, plant=paper_rig(), controller=ctrl, estimator=est, spec=spec, config=config)
    if segment <= 0:
        _, out = run(state, v_ref, a_ref, dist)
        return jnp.mean((v_ref - out.v) ** 2) * 1e6
    if n_periods % segment:
        raise ValueError(f"segment ({segment}) must divide n_periods ({n_periods})")
    shape = (n_periods // segment, segment)

    def one_segment(carry, inputs):
        carry = jax.lax.stop_gradient(carry)
        carry, out = run(carry, *inputs)
        return carry, jnp.sum((inputs[0] - out.v) ** 2)

    _, sums = jax.lax.scan(one_segment, state, tuple(a.reshape(shape) for a in (v_ref, a_ref, dist)))
    return jnp.sum(sums) / n_periods * 1e6


def gradient_vs_horizon(spec: EncoderSpec, horizons_s=(0.05, 0.1, 0.2, 0.5, 1.0, 2.0), segment_s: float = 0.05,
                        progress: bool = False) -> dict:
    """Gradient norm of :func:`tracking_loss` against horizon, full and truncated.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    horizons_s : sequence of float
        Horizons in seconds (rounded down to a multiple of ``segment_s`` when longer).
    segment_s : float
        Truncation length in seconds.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        Per horizon: the loss, the gradient (per parameter) and its norm, full and truncated.
    """
    from tqdm import tqdm

    p = jnp.log(jnp.asarray(NOMINAL))
    seg = int(round(segment_s / spec.Ts))
    rows = []
    for horizon in tqdm(horizons_s, desc="gradient vs horizon", disable=not progress):
        K = max(int(round(horizon / spec.Ts)), 1)
        cut = min(seg, K)  # a horizon shorter than a segment is not truncated
        K -= K % cut
        loss, g_full = jax.value_and_grad(tracking_loss)(p, K, spec)
        g_trunc = jax.grad(tracking_loss)(p, K, spec, cut)
        rows.append({
            "horizon_s": K * spec.Ts,
            "loss_mm2_per_s2": float(loss),
            "grad_norm_full": float(jnp.linalg.norm(g_full)),
            "grad_norm_truncated": float(jnp.linalg.norm(g_trunc)),
            "grad_full": dict(zip(PARAM_NAMES, np.asarray(g_full).tolist())),
            "grad_truncated": dict(zip(PARAM_NAMES, np.asarray(g_trunc).tolist())),
        })
    return {"segment_s": seg * spec.Ts, "parameters": "d loss / d log(Kp, Ki, Ka, wb_hz, zeta)", "rows": rows}
