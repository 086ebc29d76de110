"""The tuning space: every tunable gain mapped from an unconstrained real, so any step is valid.

Each gain is ``lo + (hi - lo)*sigmoid(theta)`` (in log space for the scale parameters), so the
optimiser can never leave the valid range: the bandwidth stays below the aliasing limit, the
damping positive, the thresholds positive and ``Ka >= 0``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.constants import PAPER_C, PAPER_KA, PAPER_VMIN, PAPER_WB_HZ, PAPER_ZETA


class TunableGains(NamedTuple):
    """The gains ``lae-tune tune`` searches.

    Parameters
    ----------
    wb_hz : array
        LAE bandwidth in Hz.
    zeta : array
        LAE damping ratio.
    vmin : array
        Condition 1 threshold in m/s.
    C : array
        Condition 2 threshold.
    Ka : array
        Acceleration feedback gain in V s^2/m.
    """

    wb_hz: object
    zeta: object
    vmin: object
    C: object
    Ka: object


#: The paper's gains (Lee & Song 2001: Figs. 12, 13, 15).
PAPER = TunableGains(wb_hz=PAPER_WB_HZ, zeta=PAPER_ZETA, vmin=PAPER_VMIN, C=PAPER_C, Ka=PAPER_KA)
#: Search bounds; ``log`` marks parameters searched on a log scale.
BOUNDS = {
    "wb_hz": (5.0, 400.0, True),
    "zeta": (0.1, 2.0, False),
    "vmin": (1e-4, 0.05, True),
    "C": (1e-3, 1.0, True),
    "Ka": (0.0, 150.0, False),
}
NAMES = TunableGains._fields


def bounds_for(setup) -> dict:
    """Search bounds for a rig (:class:`lae_jax.rig_setup.RigSetup`); the paper setup gives :data:`BOUNDS`.

    The bandwidth's upper bound is the setup's ``wb_max_hz`` (0.16/Ts by default, 400 Hz at the
    paper's Ts), the Condition-1 threshold scales with the family's peak speed (1e-3 to 0.5 of
    vmax) and Ka with the rig's mass over force constant (0 to 60 m/Ku; 150 V s^2/m on the paper rig).

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig.

    Returns
    -------
    dict
        ``name -> (lo, hi, log)`` like :data:`BOUNDS`.
    """
    from lae_jax.rig_setup import PAPER_VMAX

    speed = setup.vmax / PAPER_VMAX
    wb_lo, _, wb_log = BOUNDS["wb_hz"]
    out = dict(BOUNDS)
    out["wb_hz"] = (wb_lo, float(setup.wb_max_hz), wb_log)
    out["vmin"] = (BOUNDS["vmin"][0] * speed, BOUNDS["vmin"][1] * speed, True)
    out["Ka"] = (0.0, BOUNDS["Ka"][1] * setup.ka_scale, False)
    return out
#: Which gains each estimator's open-loop stage tunes.
ESTIMATOR_PARAMS = {"lae": ("wb_hz", "zeta"), "combined": ("wb_hz", "zeta", "vmin", "C")}


def squash(theta, lo: float, hi: float, log: bool):
    """Map unconstrained reals into ``[lo, hi]`` (through a sigmoid, in log space when ``log``).

    Parameters
    ----------
    theta : array
        Unconstrained values.
    lo, hi : float
        Bounds.
    log : bool
        Interpolate ``log(value)`` instead of the value.

    Returns
    -------
    array
        Values inside the bounds.
    """
    s = jax.nn.sigmoid(theta)
    val = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s) if log else lo + (hi - lo) * s
    return jnp.clip(val, lo, hi)  # exp(log(lo)) may round a hair outside the bound


def unsquash(name: str, value: float, lo: float, hi: float, log: bool) -> float:
    """Inverse of :func:`squash` for one concrete value.

    Parameters
    ----------
    name : str
        Parameter name, for the error message.
    value : float
        A value inside ``[lo, hi]``.
    lo, hi : float
        Bounds.
    log : bool
        Log-space mapping.

    Returns
    -------
    float
        The unconstrained real.
    """
    value = float(value)
    if not lo <= value <= hi:
        raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}] to be tuned, got {value!r}")
    frac = (math.log(value) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log else (value - lo) / (hi - lo)
    frac = min(max(frac, 1e-9), 1 - 1e-9)
    return math.log(frac / (1 - frac))


def from_unconstrained(theta, bounds=None) -> TunableGains:
    """Map an unconstrained vector to gains inside :data:`BOUNDS`.

    Parameters
    ----------
    theta : array [5]
        One real per gain, in the order of :class:`TunableGains`.
    bounds : dict, optional
        Other bounds (:func:`bounds_for`); default :data:`BOUNDS`.

    Returns
    -------
    TunableGains
    """
    bounds = bounds or BOUNDS
    return TunableGains(*(squash(theta[..., i], *bounds[name]) for i, name in enumerate(NAMES)))


def to_unconstrained(gains: TunableGains, bounds=None):
    """Inverse of :func:`from_unconstrained`.

    Parameters
    ----------
    gains : TunableGains
        Gains strictly inside the bounds.
    bounds : dict, optional
        Other bounds (:func:`bounds_for`); default :data:`BOUNDS`.

    Returns
    -------
    jax.Array
        ``theta`` of shape [5].
    """
    bounds = bounds or BOUNDS
    return jnp.asarray([unsquash(name, getattr(gains, name), *bounds[name]) for name in NAMES])


def mask(names) -> np.ndarray:
    """Boolean mask over the five gains selecting ``names``.

    Parameters
    ----------
    names : sequence of str
        Gains that move.

    Returns
    -------
    numpy.ndarray
        Shape [5].
    """
    unknown = set(names) - set(NAMES)
    if unknown:
        raise ValueError(f"unknown gain(s) {sorted(unknown)}; tunable gains are {NAMES}")
    return np.array([n in names for n in NAMES])
