"""The encoder's staircase ``floor`` and its differentiable surrogates.

``floor`` has zero gradient almost everywhere, so tuning through the encoder needs a stand-in:

* ``"hard"``: the true staircase (used for every reported number);
* ``"ste"``: straight-through estimator, value ``floor(y)``, gradient 1;
* ``"smooth"``: a smooth staircase whose steps are normalised sigmoids of width ``temperature``
  (in counts); it tends to ``floor`` as the temperature tends to 0.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

KINDS = ("hard", "ste", "smooth")


class Quantizer(NamedTuple):
    """How counts and latched ticks are rounded (static configuration).

    Parameters
    ----------
    kind : {"hard", "ste", "smooth"}
        Rounding rule, see the module docstring.
    temperature : float
        Step width of the smooth staircase, in units of one step (counts or ticks); > 0.
    """

    kind: str = "hard"
    temperature: float = 0.1


def quantizer(kind: str = "hard", temperature: float = 0.1) -> Quantizer:
    """Build a validated :class:`Quantizer`.

    Parameters
    ----------
    kind : {"hard", "ste", "smooth"}
        Rounding rule.
    temperature : float
        Smooth staircase step width, 0 < temperature <= 1.

    Returns
    -------
    Quantizer
    """
    if kind not in KINDS:
        raise ValueError(f"quantizer kind must be one of {KINDS}, got {kind!r}")
    if not (0.0 < float(temperature) <= 1.0):
        raise ValueError(f"quantizer temperature must lie in (0, 1], got {temperature!r}")
    return Quantizer(kind, float(temperature))


def smooth_floor(y, temperature):
    """Smooth staircase approximating ``floor(y)``.

    Around each integer ``m`` the step is a sigmoid of width ``temperature``, normalised so that
    the function is continuous at the half-integers where neighbouring steps meet.

    Parameters
    ----------
    y : array
        Input in steps.
    temperature : float
        Step width, > 0.

    Returns
    -------
    array
        Same shape and dtype as ``y``.
    """
    m = jnp.floor(y + 0.5)
    half = 0.5 / temperature
    lo, hi = jax.nn.sigmoid(-half), jax.nn.sigmoid(half)
    step = (jax.nn.sigmoid((y - m) / temperature) - lo) / (hi - lo)
    return m - 1.0 + step


def straight_through_floor(y):
    """``floor(y)`` in the forward pass, identity gradient in the backward pass.

    Parameters
    ----------
    y : array
        Input in steps.

    Returns
    -------
    array
        ``floor(y)``, with ``d/dy = 1``.
    """
    return y + jax.lax.stop_gradient(jnp.floor(y) - y)


def apply(q: Quantizer, y):
    """Round ``y`` down to whole steps with the rule ``q``.

    Parameters
    ----------
    q : Quantizer
        Rounding rule.
    y : array
        Input in steps (counts or ticks).

    Returns
    -------
    array
        Rounded values, same dtype as ``y``.
    """
    if q.kind == "hard":
        return jnp.floor(y)
    if q.kind == "ste":
        return straight_through_floor(y)
    return smooth_floor(y, q.temperature)
