"""Frequency responses from sine sweeps: the projection of a steady signal on the sweep's sine and cosine."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def sine_projection(signal, t, freqs_hz, axis: int = 0):
    """Complex amplitude of each sweep run at its frequency, over the second half of the run.

    ``mean(signal sin(w t)) + 1j mean(signal cos(w t))`` over the last half of the samples
    (the first half lets the transient die out); ``2 / A`` times this is the response to
    ``A sin(w t)``.

    Parameters
    ----------
    signal : array
        One run per frequency: ``[K, F]`` (``axis=0``, time-major) or ``[F, K]`` (``axis=1``).
    t : array [K]
        Sample times in s.
    freqs_hz : sequence of float [F]
        Frequency of each run.
    axis : {0, 1}
        The time axis of ``signal``.

    Returns
    -------
    array [F], complex
    """
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 or 1, got {axis!r}")
    K = t.shape[0]
    tail = slice(K // 2, K)
    if axis == 0:
        w = 2 * jnp.pi * jnp.asarray(freqs_hz)
        s, c = jnp.sin(w * t[:, None])[tail], jnp.cos(w * t[:, None])[tail]
        x = signal[tail]
    else:
        w = 2 * jnp.pi * jnp.asarray(freqs_hz)[:, None]
        s, c = jnp.sin(w * t)[:, tail], jnp.cos(w * t)[:, tail]
        x = signal[:, tail]
    return jnp.mean(x * s, axis) + 1j * jnp.mean(x * c, axis)


def bode(response):
    """Magnitude in dB and phase in degrees of a complex response.

    Parameters
    ----------
    response : array, complex

    Returns
    -------
    tuple of numpy.ndarray
        ``(magnitude_db, phase_deg)``.
    """
    r = np.asarray(response)
    return 20 * np.log10(np.abs(r)), np.degrees(np.angle(r))
