"""The estimators ``lae-tune`` can tune and compare, each with its tunables and their bounds.

An entry maps a vector of its tunables (already inside their bounds) to acceleration estimates of
an :class:`~tuning.objectives.EstimationSet`, so the same search, gradient and evaluation code
serves every estimator with the same budget.  ``smooth`` entries accept a switching temperature
(for gradients); the others are evaluated as they are.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from . import objectives as obj
from .space import PAPER


class Entry(NamedTuple):
    """One estimator in the registry.

    Attributes
    ----------
    name : str
        Name used on the command line.
    params : tuple of str
        Tunables, in the order of the vector the estimator takes.
    bounds : dict
        ``name -> (lo, hi, log)``.
    start : dict
        The untuned design (the paper's for the LAE and the combined estimator).
    estimate : callable
        ``(values [n_params], data, spec, temperature) -> a [K, B]``.
    smooth : bool
        Whether ``estimate`` is differentiable in the tunables (through a temperature).
    description : str
        One line for tables.
    """

    name: str
    params: tuple
    bounds: dict
    start: dict
    estimate: Callable
    smooth: bool
    description: str


def _lae_like(estimator):
    def estimate(values, data, spec, temperature=None):
        g = PAPER._replace(**dict(zip(ESTIMATOR_TUNABLES[estimator], values)))
        rule = "hard" if temperature is None else "smooth"
        return obj.estimate(g, data, spec, estimator, rule, 0.1 if temperature is None else temperature)[0]

    return estimate


ESTIMATOR_TUNABLES = {"lae": ("wb_hz", "zeta"), "combined": ("wb_hz", "zeta", "vmin", "C")}
_LAE_BOUNDS = {"wb_hz": (5.0, 400.0, True), "zeta": (0.3, 2.0, False), "vmin": (1e-4, 0.05, True), "C": (1e-3, 1.0, True)}

REGISTRY: dict = {
    "nd": Entry("nd", (), {}, {}, lambda values, data, spec, temperature=None: data.a_nd, False,
                "numerical differentiation of the M/T velocity (paper eq. 5)"),
    "lae": Entry("lae", ESTIMATOR_TUNABLES["lae"], {k: _LAE_BOUNDS[k] for k in ESTIMATOR_TUNABLES["lae"]},
                 {"wb_hz": PAPER.wb_hz, "zeta": PAPER.zeta}, _lae_like("lae"), True,
                 "low-acceleration estimator (paper Sec. III-A)"),
    "combined": Entry("combined", ESTIMATOR_TUNABLES["combined"], dict(_LAE_BOUNDS),
                      {k: getattr(PAPER, k) for k in ESTIMATOR_TUNABLES["combined"]}, _lae_like("combined"), True,
                      "LAE or ND by the paper's rule (Sec. III-B)"),
}


def get(name: str) -> Entry:
    """Look an estimator up by name.

    Parameters
    ----------
    name : str
        Registered name.

    Returns
    -------
    Entry
    """
    if name not in REGISTRY:
        raise ValueError(f"estimator must be one of {sorted(REGISTRY)}, got {name!r}")
    return REGISTRY[name]


def register(entry: Entry) -> Entry:
    """Add an estimator to the registry (peers register themselves on import).

    Parameters
    ----------
    entry : Entry
        The estimator.

    Returns
    -------
    Entry
    """
    REGISTRY[entry.name] = entry
    return entry


def to_values(entry: Entry, theta):
    """Map an unconstrained vector to the entry's tunables inside their bounds.

    Parameters
    ----------
    entry : Entry
        Estimator.
    theta : array [n_params]
        Unconstrained reals.

    Returns
    -------
    jax.Array
        Tunables, in ``entry.params`` order.
    """
    out = []
    for i, name in enumerate(entry.params):
        lo, hi, log = entry.bounds[name]
        s = jax.nn.sigmoid(theta[..., i])
        val = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s) if log else lo + (hi - lo) * s
        out.append(jnp.clip(val, lo, hi))
    return jnp.stack(out, axis=-1) if out else jnp.zeros(jnp.shape(theta)[:-1] + (0,))


def from_values(entry: Entry, values: dict):
    """Inverse of :func:`to_values` for a dictionary of tunables.

    Parameters
    ----------
    entry : Entry
        Estimator.
    values : dict
        Tunables by name, inside the bounds.

    Returns
    -------
    jax.Array
        Unconstrained vector.
    """
    theta = []
    for name in entry.params:
        lo, hi, log = entry.bounds[name]
        val = float(values[name])
        if not lo <= val <= hi:
            raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}] for {entry.name}, got {val!r}")
        frac = (math.log(val / lo) / math.log(hi / lo)) if log else (val - lo) / (hi - lo)
        frac = min(max(frac, 1e-9), 1 - 1e-9)
        theta.append(math.log(frac / (1 - frac)))
    return jnp.asarray(theta, dtype=float)
