"""Input checks shared by every module.

Each check raises :class:`ValueError` naming the parameter, the value it got and the range it
allows, so a user mistake never surfaces as a traceback from deep inside JAX.  Checks skip values
that are JAX tracers (inside ``jit``/``grad``), where the value is not known; the convenience
layer validates concrete inputs before tracing.
"""
from __future__ import annotations

import math

import jax
import numpy as np


def nearest_key_hint(key, known) -> str:
    """What to say after "unknown key": the nearest known key, or the known keys when none is near.

    Parameters
    ----------
    key : str
        The key given.
    known : iterable of str
        The keys allowed there.

    Returns
    -------
    str
        ``"; did you mean 'x'?"`` or ``"; known: [...]"``.
    """
    import difflib

    known = [str(k) for k in known]
    near = difflib.get_close_matches(str(key), known, n=1)
    return f"; did you mean {near[0]!r}?" if near else f"; known: {sorted(known)}"


def is_concrete(value) -> bool:
    """Return True when ``value`` holds numbers (not a JAX tracer).

    Parameters
    ----------
    value : any
        A Python number, NumPy array, JAX array or tracer.

    Returns
    -------
    bool
        False for tracers, whose values are unknown at trace time.
    """
    return not isinstance(value, jax.core.Tracer)


def _as_float(name: str, value) -> float:
    try:
        out = float(np.asarray(value))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if math.isnan(out):
        raise ValueError(f"{name} must be a number, got NaN")
    return out


def check_positive(name: str, value, unit: str = "") -> None:
    """Raise ValueError unless ``value`` is finite and > 0.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : float or array
        Scalar value; tracers are not checked.
    unit : str, optional
        Unit appended to the message.
    """
    if not is_concrete(value):
        return
    val = _as_float(name, value)
    if not (val > 0 and math.isfinite(val)):
        raise ValueError(f"{name} must be finite and > 0 {unit}".rstrip() + f", got {val!r}")


def check_nonnegative(name: str, value, unit: str = "") -> None:
    """Raise ValueError unless ``value`` is finite and >= 0.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : float or array
        Scalar value; tracers are not checked.
    unit : str, optional
        Unit appended to the message.
    """
    if not is_concrete(value):
        return
    val = _as_float(name, value)
    if not (val >= 0 and math.isfinite(val)):
        raise ValueError(f"{name} must be finite and >= 0 {unit}".rstrip() + f", got {val!r}")


def check_open_interval(name: str, value, low: float, high: float, unit: str = "") -> None:
    """Raise ValueError unless ``low < value < high``.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : float or array
        Scalar value; tracers are not checked.
    low, high : float
        Open bounds of the allowed range.
    unit : str, optional
        Unit appended to the message.
    """
    if not is_concrete(value):
        return
    val = _as_float(name, value)
    if not (low < val < high):
        raise ValueError(
            f"{name} must lie in ({low:.6g}, {high:.6g}) {unit}".rstrip() + f", got {val!r}"
        )


def check_finite_array(name: str, array) -> None:
    """Raise ValueError when ``array`` contains NaN or infinity.

    Parameters
    ----------
    name : str
        Array name used in the message.
    array : array_like
        Values to check; tracers are not checked.
    """
    if not is_concrete(array):
        return
    arr = np.asarray(array)
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        where = first[0] if len(first) == 1 else first
        raise ValueError(
            f"{name} must be finite everywhere; found {int(bad.sum())} NaN/inf value(s), "
            f"first at index {where} (value {arr[first].item()!r})"
        )


def check_uniform_time(name: str, t, Ts: float | None = None, rtol: float = 1e-3) -> float:
    """Check that ``t`` is strictly increasing and uniformly spaced; return its step.

    Parameters
    ----------
    name : str
        Array name used in the message.
    t : array_like
        1-D time stamps in seconds.
    Ts : float, optional
        Expected step; when given the mean step must match it within ``rtol``.
    rtol : float
        Allowed relative deviation of any step from the mean step.

    Returns
    -------
    float
        The mean time step.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 time stamps, got shape {t.shape}")
    check_finite_array(name, t)
    steps = np.diff(t)
    if not (steps > 0).all():
        i = int(np.argmax(steps <= 0))
        raise ValueError(
            f"{name} must be strictly increasing; {name}[{i + 1}] = {float(t[i + 1])!r} "
            f"follows {name}[{i}] = {float(t[i])!r}"
        )
    mean = float(steps.mean())
    worst = float(np.max(np.abs(steps / mean - 1.0)))
    if worst > rtol:
        raise ValueError(
            f"{name} must be uniformly spaced within {rtol:.3g} relative; "
            f"a step deviates by {worst:.3g}"
        )
    if Ts is not None and abs(mean / Ts - 1.0) > rtol:
        raise ValueError(f"{name} has step {float(mean)!r} s but Ts = {float(Ts)!r} s")
    return mean
