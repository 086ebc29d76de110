"""Frequency response of the discrete LAE from true to estimated acceleration, and its peak.

The LAE (docs/design.md section 4) driven by the sampled position ``y(k)`` outputs

    a_e(z) = KD1 (z - 1)^2 / p(z) * y(z),   p(z) = z^2 - (2 - KD1 Ts^2/2 - KD2 Ts) z + (1 - KD2 Ts + KD1 Ts^2/2)

(the characteristic polynomial of :func:`lae_jax.estimators.gains.closed_loop_matrix`).  For a
sampled sine ``x = X e^{j w t}`` the true acceleration is ``-w^2 x``, so the ratio of estimated to
true acceleration at the sampling instants is exactly

    G(w) = KD1 Ts^2 e^{j w Ts} sinc^2(w Ts / 2) / p(e^{j w Ts}),   sinc(u) = sin(u)/u,

which is 1 at w = 0 (a constant acceleration is estimated without error in steady state).  Its
peak over frequency is the LAE's noise gain on acceleration: a lightly damped LAE rings, so the
peak grows as the damping falls (about ``1/(2 zeta)``), and tuning bounds it (docs/tuning.md,
"Generalisation").  Quantisation is left out: the response is that of the estimator itself.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from lae_jax.params import LAEGains
from lae_jax.validation import check_positive

#: The default bound on the peak of |a_e/a|: 3 dB.
PEAK_LIMIT_DB = 3.0
_GRID_POINTS = 2048
_GRID_LOW_HZ = 0.1


def acceleration_response(gains: LAEGains, Ts: float, freq_hz):
    """Complex ratio of estimated to true acceleration of the discrete LAE on sampled sines.

    Parameters
    ----------
    gains : LAEGains
        ``KD1`` (1/s^2) and ``KD2`` (1/s), traced or concrete.
    Ts : float
        Sampling period in seconds, > 0.
    freq_hz : array_like
        Frequencies in Hz, >= 0 (up to the Nyquist frequency ``1/(2 Ts)`` is meaningful).

    Returns
    -------
    jax.Array
        ``G(f)``, complex, shaped like ``freq_hz``; ``G(0) = 1``.
    """
    check_positive("Ts", Ts, "s")
    kd1, kd2 = jnp.asarray(gains.KD1), jnp.asarray(gains.KD2)
    wt = 2.0 * math.pi * jnp.asarray(freq_hz) * Ts
    z = jnp.exp(1j * wt)
    p = z * z - (2.0 - kd1 * Ts**2 / 2 - kd2 * Ts) * z + (1.0 - kd2 * Ts + kd1 * Ts**2 / 2)
    half = wt / 2
    sinc2 = jnp.where(half == 0, 1.0, (jnp.sin(half) / jnp.where(half == 0, 1.0, half)) ** 2)
    return kd1 * Ts**2 * z * sinc2 / p


def frequency_grid(Ts: float, n: int = _GRID_POINTS, low_hz: float = _GRID_LOW_HZ):
    """Log-spaced frequencies from ``low_hz`` to the Nyquist frequency, where the peak is sought.

    Parameters
    ----------
    Ts : float
        Sampling period in seconds.
    n : int
        Number of frequencies (2048: 0.5 % apart at the paper's Ts, finer than any resonance of
        damping above 0.01).
    low_hz : float
        Lowest frequency.

    Returns
    -------
    jax.Array
        Frequencies in Hz, shape [n].
    """
    check_positive("Ts", Ts, "s")
    check_positive("low_hz", low_hz, "Hz")
    if not isinstance(n, int) or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    return jnp.logspace(math.log10(low_hz), math.log10(0.5 / Ts), n)


def peak_gain(gains: LAEGains, Ts: float, freq_hz=None):
    """Peak over frequency of ``|a_e/a|`` (differentiable in the gains).

    Parameters
    ----------
    gains : LAEGains
        Discrete gains.
    Ts : float
        Sampling period in seconds.
    freq_hz : array_like, optional
        Frequencies to search (default :func:`frequency_grid`).

    Returns
    -------
    jax.Array
        The peak ratio (1 for a response that never exceeds its static gain).
    """
    f = frequency_grid(Ts) if freq_hz is None else freq_hz
    return jnp.max(jnp.abs(acceleration_response(gains, Ts, f)))


def peak_gain_db(gains: LAEGains, Ts: float, freq_hz=None):
    """:func:`peak_gain` in dB (``20 log10``).

    Parameters
    ----------
    gains : LAEGains
        Discrete gains.
    Ts : float
        Sampling period in seconds.
    freq_hz : array_like, optional
        Frequencies to search.

    Returns
    -------
    jax.Array
        The peak in dB.
    """
    return 20.0 * jnp.log10(peak_gain(gains, Ts, freq_hz))
