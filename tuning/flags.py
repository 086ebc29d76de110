"""Types of the command-line flags: each value is checked when it is parsed, before any work.

argparse turns the :class:`argparse.ArgumentTypeError` of these into ``argument --flag: message``
with exit status 2, so a bad value is named by its flag and costs nothing (a ``--grad-steps -5``
used to run until the gradient stage; a ``--duration inf`` until the first allocation).
"""
from __future__ import annotations

import argparse
import math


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
    def parse(text: str) -> int:
        """Parse one flag value.

        Parameters
        ----------
        text : str
            The value as typed.

        Returns
        -------
        int
        """
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"  # argparse names the type in its own messages
    return parse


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

    def parse(text: str) -> float:
        """Parse one flag value.

        Parameters
        ----------
        text : str
            The value as typed.

        Returns
        -------
        float
        """
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number {span}, got {text!r}") from None
        inside = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(f"must be a finite number {span}, got {text}")
        return value

    parse.__name__ = f"number {span}"
    return parse


#: A positive, finite duration in seconds.
seconds = real(unit="s")
#: A PRNG seed: a non-negative integer (NumPy's generators refuse negative ones).
seed = count(0)
