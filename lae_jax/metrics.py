"""Error metrics of docs/design.md section 4: regions, RMS, lag-compensated RMS, M/T window length.

All functions take time-major arrays at the sampling instants; the first ``skip_s`` seconds
(50 ms by default) are left out, so start-up transients of the estimators do not count.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

LOW_VELOCITY = 0.005  # m/s: "low velocity" is |v_true| below this
LOW_ACCELERATION_FRACTION = 0.10  # "low acceleration" is |a_ref| below 10 % of max |a_ref|
SKIP_S = 0.05


class RegionErrors(NamedTuple):
    """RMS acceleration error by region (m/s^2).

    Attributes
    ----------
    rms_all : array
        Over every sample after the skip.
    rms_low_acceleration : array
        Where ``|a_ref| < 10 %`` of its maximum.
    rms_low_velocity : array
        Where ``|v_true| < 0.005`` m/s.
    max_error : array
        Largest absolute error.
    """

    rms_all: object
    rms_low_acceleration: object
    rms_low_velocity: object
    max_error: object


def valid_mask(n_samples: int, Ts: float, skip_s: float = SKIP_S):
    """Boolean mask that leaves out the first ``skip_s`` seconds.

    Parameters
    ----------
    n_samples : int
        Number of sampling instants K.
    Ts : float
        Sampling period in seconds.
    skip_s : float
        Seconds to leave out at the start.

    Returns
    -------
    jax.Array
        Bool array [K].
    """
    return jnp.arange(n_samples) * Ts >= skip_s


def region_masks(v_true, a_ref, Ts: float, skip_s: float = SKIP_S):
    """Masks of all samples, the low-acceleration and the low-velocity regions.

    Parameters
    ----------
    v_true : array [K, ...]
        True velocity in m/s.
    a_ref : array [K, ...]
        Reference (true) acceleration in m/s^2.
    Ts : float
        Sampling period in seconds.
    skip_s : float
        Seconds left out at the start.

    Returns
    -------
    tuple of arrays
        ``(all, low_acceleration, low_velocity)`` boolean masks shaped like ``v_true``.
    """
    keep = valid_mask(v_true.shape[0], Ts, skip_s).reshape((-1,) + (1,) * (v_true.ndim - 1))
    keep = jnp.broadcast_to(keep, v_true.shape)
    peak = jnp.max(jnp.abs(a_ref), axis=0, keepdims=True)
    low_acc = keep & (jnp.abs(a_ref) < LOW_ACCELERATION_FRACTION * peak)
    low_vel = keep & (jnp.abs(v_true) < LOW_VELOCITY)
    return keep, low_acc, low_vel


def masked_rms(err, mask, axis=0):
    """Root-mean-square of ``err`` over ``mask`` (NaN where the mask is empty).

    Parameters
    ----------
    err : array
        Errors.
    mask : bool array
        Samples to include, same shape as ``err``.
    axis : int or None
        Axis to reduce.

    Returns
    -------
    array
        RMS per remaining index.
    """
    n = jnp.sum(mask, axis=axis)
    ss = jnp.sum(jnp.where(mask, err * err, 0.0), axis=axis)
    return jnp.where(n > 0, jnp.sqrt(ss / jnp.maximum(n, 1)), jnp.nan)


def region_errors(a_est, a_ref, v_true, Ts: float, skip_s: float = SKIP_S) -> RegionErrors:
    """RMS acceleration error overall and in the low-acceleration and low-velocity regions.

    Parameters
    ----------
    a_est : array [K, ...]
        Estimated acceleration.
    a_ref : array [K, ...]
        True acceleration.
    v_true : array [K, ...]
        True velocity.
    Ts : float
        Sampling period.
    skip_s : float
        Seconds left out at the start.

    Returns
    -------
    RegionErrors
    """
    keep, low_acc, low_vel = region_masks(v_true, a_ref, Ts, skip_s)
    err = a_est - a_ref
    return RegionErrors(
        rms_all=masked_rms(err, keep),
        rms_low_acceleration=masked_rms(err, low_acc),
        rms_low_velocity=masked_rms(err, low_vel),
        max_error=jnp.max(jnp.where(keep, jnp.abs(err), 0.0), axis=0),
    )


def best_shift_rms(a_est, a_ref, Ts: float, max_shift: int = 25, skip_s: float = SKIP_S):
    """RMS error after the best constant delay of the estimate (lag separated from noise).

    Parameters
    ----------
    a_est, a_ref : array [K]
        Estimate and reference.
    Ts : float
        Sampling period.
    max_shift : int
        Largest delay tried, in samples (0 .. max_shift).
    skip_s : float
        Seconds left out at the start.

    Returns
    -------
    tuple
        ``(rms, delay_s)``: the smallest RMS and the delay that gives it.
    """
    K = a_est.shape[0]
    start = int(round(skip_s / Ts))
    n = K - start - max_shift
    if n < 1:
        raise ValueError(f"record of {K} samples too short for max_shift = {max_shift}")
    ref = a_ref[start : start + n]
    rms = jnp.stack(
        [jnp.sqrt(jnp.mean((a_est[start + s : start + s + n] - ref) ** 2)) for s in range(max_shift + 1)]
    )
    best = jnp.argmin(rms)
    return rms[best], best * Ts


def max_window_near_zero(window_ticks, published, v_true, clock_period: float, skip_s: float = 0.0, Ts=None):
    """Longest M/T window (Ts + dT) published where the true speed is low, in seconds.

    Parameters
    ----------
    window_ticks : array [K]
        Window of the latest publication, in ticks.
    published : bool array [K]
        Publication instants.
    v_true : array [K]
        True velocity.
    clock_period : float
        Tick length in seconds.
    skip_s : float
        Seconds left out at the start (needs ``Ts``).
    Ts : float, optional
        Sampling period, needed when ``skip_s > 0``.

    Returns
    -------
    array
        Longest window in seconds (0 if none was published in the region).
    """
    region = published & (jnp.abs(v_true) < LOW_VELOCITY)
    if skip_s > 0:
        region = region & valid_mask(v_true.shape[0], Ts, skip_s)
    return jnp.max(jnp.where(region, window_ticks, 0.0)) * clock_period


STOP_SPEED_COUNTS_PER_TS = 0.1  # "stopped": below 0.1 count per sampling period
STOP_MERGE_S = 2e-3  # gaps shorter than this inside a stop are merged
STOP_SEARCH_S = 0.2  # a stop is looked for within this distance of a reference reversal


class StopRegion(NamedTuple):
    """Stop region at one reversal of the reference.

    Attributes
    ----------
    reversal_s : float
        Time of the reference's reversal.
    start_s, end_s : float
        Interval during which the mover's speed stays below the threshold.
    duration_s : float
        Its length (0 when the mover never slowed below the threshold nearby).
    floor_s : float
        The same measure on the reference itself (perfect tracking).
    excess_s : float
        ``duration_s - floor_s``.
    """

    reversal_s: float
    start_s: float
    end_s: float
    duration_s: float
    floor_s: float
    excess_s: float


def _slow_intervals(speed, threshold, Ts, merge_s):
    """Index intervals [a, b] where ``speed < threshold``, gaps shorter than ``merge_s`` merged."""
    import numpy as np

    slow = np.asarray(speed) < threshold
    idx = np.nonzero(slow)[0]
    if idx.size == 0:
        return []
    gap = int(round(merge_s / Ts))
    breaks = np.nonzero(np.diff(idx) > gap + 1)[0]
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return list(zip(starts.tolist(), ends.tolist()))


def stop_regions(v_true, v_ref, Ts: float, resolution: float, skip_s: float = SKIP_S) -> list:
    """Stop region at every reversal of the reference (docs/design.md section 4).

    The stop region is the contiguous interval containing the reversal (or, when the mover
    lags, the nearest one within 0.2 s) during which the mover's true speed stays below 0.1
    count per Ts, gaps shorter than 2 ms merged.  Its floor is the same measure for perfect
    tracking of the reference.

    Parameters
    ----------
    v_true : array [K]
        True velocity of the mover.
    v_ref : array [K]
        Reference velocity.
    Ts : float
        Sampling period.
    resolution : float
        Encoder resolution R (sets the threshold ``0.1*R/Ts``).
    skip_s : float
        Reversals before this time are ignored.

    Returns
    -------
    list of StopRegion
        One per reversal of the reference.
    """
    import numpy as np

    v_true, v_ref = np.asarray(v_true, float), np.asarray(v_ref, float)
    threshold = STOP_SPEED_COUNTS_PER_TS * resolution / Ts
    sign = np.sign(v_ref)
    flips = np.nonzero((sign[1:] * sign[:-1] < 0) | ((sign[1:] == 0) & (sign[:-1] != 0)))[0] + 1
    mover = _slow_intervals(np.abs(v_true), threshold, Ts, STOP_MERGE_S)
    ideal = _slow_intervals(np.abs(v_ref), threshold, Ts, STOP_MERGE_S)
    out = []
    for i in flips:
        if i * Ts < skip_s:
            continue

        def nearest(intervals):
            best, dist = None, STOP_SEARCH_S / Ts
            for a, b in intervals:
                d = 0 if a <= i <= b else min(abs(a - i), abs(b - i))
                if d <= dist:
                    best, dist = (a, b), d
            return best

        got, floor = nearest(mover), nearest(ideal)
        floor_s = (floor[1] - floor[0] + 1) * Ts if floor else 0.0
        if got is None:
            out.append(StopRegion(i * Ts, i * Ts, i * Ts, 0.0, floor_s, -floor_s))
            continue
        dur = (got[1] - got[0] + 1) * Ts
        out.append(StopRegion(i * Ts, got[0] * Ts, got[1] * Ts, dur, floor_s, dur - floor_s))
    return out


def soft_stop_time(v_true, Ts: float, resolution: float, temperature: float = 0.25, mask=None):
    """Smooth surrogate of the time spent stopped, for gradient tuning.

    Each sample counts ``sigmoid(log(threshold/|v|)/temperature)`` of a period, a soft version
    of ``|v| < threshold`` with ``threshold = 0.1*R/Ts``; it tends to the hard count of slow
    samples as the temperature tends to 0.

    Parameters
    ----------
    v_true : array [K, ...]
        True velocity of the mover.
    Ts : float
        Sampling period.
    resolution : float
        Encoder resolution R.
    temperature : float
        Gate width in natural-log units of the speed ratio, > 0.
    mask : bool array [K, ...], optional
        Samples to include (e.g. a window around a reversal).

    Returns
    -------
    array
        Soft stopped time in seconds (reduced over the time axis).
    """
    threshold = STOP_SPEED_COUNTS_PER_TS * resolution / Ts
    ratio = jnp.log(threshold) - jnp.log(jnp.abs(v_true) + 1e-30)
    gate = jax.nn.sigmoid(ratio / temperature)
    if mask is not None:
        gate = jnp.where(mask, gate, 0.0)
    return Ts * jnp.sum(gate, axis=0)
