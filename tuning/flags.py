"""Types of the command-line flags: each value is checked when it is parsed, before any work.

argparse turns the :class:`argparse.ArgumentTypeError` of these into ``argument --flag: message``
with exit status 2, so a bad value is named by its flag and costs nothing (a ``--grad-steps -5``
used to run until the gradient stage; a ``--duration inf`` until the first allocation).
"""
from __future__ import annotations

import argparse
import math


def _flag_type(name: str, convert, accept, unparsable: str, outside):
    """The ``type=`` callable of a flag: ``convert`` the text, refuse it unless ``accept``-ed.

    ``unparsable`` begins the message for text ``convert`` refuses; ``outside(text, value)`` gives
    the message for a value out of range. ``name`` is what argparse calls the type."""
    def parse(text: str):
        """Parse one flag value.

        Parameters
        ----------
        text : str
            The value as typed.

        Returns
        -------
        int or float
        """
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{unparsable}, got {text!r}") from None
        if not accept(value):
            raise argparse.ArgumentTypeError(outside(text, value))
        return value

    parse.__name__ = name  # argparse names the type in its own messages
    return parse


def count(minimum: int = 1):
    """An integer flag of at least ``minimum``.

    Parameters
    ----------
    minimum : int

    Returns
    -------
    callable
        ``text -> int`` for ``type=`` of :meth:`argparse.ArgumentParser.add_argument`.
    """
    wanted = f"must be an integer >= {minimum}"
    return _flag_type(f"integer >= {minimum}", int, lambda v: v >= minimum, wanted,
                      lambda text, value: f"{wanted}, got {value}")


def real(low: float = 0.0, high: float = math.inf, low_open: bool = True, high_open: bool = True, unit: str = ""):
    """A finite real flag in an interval.

    Parameters
    ----------
    low, high : float
        The interval's ends (``high = inf``: no upper end).
    low_open, high_open : bool
        Whether each end is excluded.
    unit : str
        Written after the interval in the message (``"s"``, ``"Hz"``).

    Returns
    -------
    callable
        ``text -> float`` for ``type=``.
    """
    span = (f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}" if math.isfinite(high)
            else f"{'>' if low_open else '>='} {low:g}")
    span += f" {unit}" if unit else ""

    def inside(value: float) -> bool:
        return (math.isfinite(value) and (value > low if low_open else value >= low)
                and (value < high if high_open else value <= high))

    return _flag_type(f"number {span}", float, inside, f"must be a number {span}",
                      lambda text, value: f"must be a finite number {span}, got {text}")


#: A positive, finite duration in seconds.
seconds = real(unit="s")
#: A PRNG seed: a non-negative integer (NumPy's generators refuse negative ones).
seed = count(0)
