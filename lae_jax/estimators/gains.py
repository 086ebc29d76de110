"""LAE gain mappings from bandwidth and damping, and the Jury stability check.

The discrete LAE (docs/design.md section 4) has closed-loop matrix
``A = [[1 - KD1*Ts^2/2, Ts - KD2*Ts^2/2], [-KD1*Ts, 1 - KD2*Ts]]`` whose characteristic
polynomial is ``z^2 - (2 - KD1*Ts^2/2 - KD2*Ts) z + (1 - KD2*Ts + KD1*Ts^2/2)``.

* ``"pole_matched"`` (default) places its poles at ``exp(s*Ts)`` for the roots ``s`` of
  ``s^2 + 2*zeta*wb*s + wb^2``.
* ``"continuous"`` uses the paper's continuous gains ``KD1 = wb^2``, ``KD2 = 2*zeta*wb``.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from lae_jax.params import LAEGains
from lae_jax.validation import check_positive, is_concrete

MAPPINGS = ("pole_matched", "continuous")


def _one_minus_cos_sqrt(z):
    """``2*(1 - cos(sqrt(z)))/z`` for any real z (cosh branch for z < 0), smooth through 0.

    A double ``where`` keeps both the value and the gradient finite at z = 0 (zeta = 1).
    """
    small = jnp.abs(z) < 1e-4
    zs = jnp.where(small, 1.0, z)
    pos = zs > 0
    root = jnp.sqrt(jnp.abs(zs))
    # 1 - cos(r) = 2 sin^2(r/2);  cosh(r) - 1 = 2 sinh^2(r/2): both keep digits for small r.
    closed = jnp.where(pos, 4.0 * jnp.sin(root / 2) ** 2, -4.0 * jnp.sinh(root / 2) ** 2) / zs
    series = 1.0 - z / 12.0 + z * z / 360.0
    return jnp.where(small, series, closed)


def check_bandwidth(wb_hz, zeta, Ts) -> None:
    """Validate a bandwidth/damping pair against the sampling limit.

    Parameters
    ----------
    wb_hz : float
        Estimator bandwidth in Hz, > 0.
    zeta : float
        Damping ratio, > 0.
    Ts : float
        Sampling period in seconds, > 0.

    Raises
    ------
    ValueError
        When a value is out of range or ``wb*Ts*sqrt(1 - zeta^2) >= pi`` (aliasing).
    """
    check_positive("wb_hz", wb_hz, "Hz")
    check_positive("zeta", zeta)
    check_positive("Ts", Ts, "s")
    if is_concrete(wb_hz) and is_concrete(zeta):
        z = float(np.asarray(zeta))
        if z < 1.0:
            limit_hz = math.pi / (float(Ts) * math.sqrt(1.0 - z * z)) / (2.0 * math.pi)
            if float(np.asarray(wb_hz)) >= limit_hz:
                raise ValueError(
                    f"wb_hz must be below the aliasing limit {limit_hz:.6g} Hz "
                    f"(wb*Ts*sqrt(1 - zeta^2) < pi at zeta = {z:.6g}, Ts = {Ts!r} s), "
                    f"got {float(np.asarray(wb_hz))!r}"
                )


def lae_gains(wb_hz, zeta, Ts, mapping: str = "pole_matched") -> LAEGains:
    """Map bandwidth and damping to discrete LAE gains.

    Parameters
    ----------
    wb_hz : array_like
        Bandwidth in Hz (wb = 2*pi*wb_hz), > 0 and below the aliasing limit.
    zeta : array_like
        Damping ratio, > 0 (1 included: value and gradient stay finite).
    Ts : float
        Sampling period in seconds.
    mapping : {"pole_matched", "continuous"}
        How the continuous design is carried to discrete time.

    Returns
    -------
    LAEGains
        ``KD1`` in 1/s^2 and ``KD2`` in 1/s, differentiable in ``wb_hz`` and ``zeta``.
    """
    if mapping not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {mapping!r}")
    check_bandwidth(wb_hz, zeta, Ts)
    wb = 2.0 * jnp.pi * jnp.asarray(wb_hz)
    zeta = jnp.asarray(zeta)
    if mapping == "continuous":
        return LAEGains(KD1=wb * wb, KD2=2.0 * zeta * wb)
    sigma_t = zeta * wb * Ts  # decay per period
    q_t2 = (wb * Ts) ** 2 * (1.0 - zeta * zeta)  # (damped frequency * Ts)^2, < 0 when over-damped
    # (1 - p1)(1 - p2) = expm1(-sigma T)^2 + 4 e^{-sigma T} sin^2(wd T / 2)
    kd1_t2 = jnp.expm1(-sigma_t) ** 2 + jnp.exp(-sigma_t) * q_t2 * _one_minus_cos_sqrt(q_t2)
    kd2_t = (kd1_t2 - 2.0 * jnp.expm1(-2.0 * sigma_t)) / 2.0
    return LAEGains(KD1=kd1_t2 / Ts**2, KD2=kd2_t / Ts)


def bandwidth_from_gains(gains: LAEGains, Ts, mapping: str = "pole_matched"):
    """Invert :func:`lae_gains`: recover (wb_hz, zeta) from discrete gains.

    Parameters
    ----------
    gains : LAEGains
        Gains inside the Jury region.
    Ts : float
        Sampling period in seconds.
    mapping : {"pole_matched", "continuous"}
        Mapping the gains were made with.

    Returns
    -------
    tuple of float
        ``(wb_hz, zeta)``.
    """
    if mapping not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {mapping!r}")
    kd1 = float(np.asarray(gains.KD1))
    kd2 = float(np.asarray(gains.KD2))
    if mapping == "continuous":
        wb = math.sqrt(kd1)
        return wb / (2 * math.pi), kd2 / (2 * wb)
    poles = closed_loop_poles(gains, Ts)
    s = np.log(poles.astype(complex)) / Ts
    wb = math.sqrt(abs((s[0] * s[1]).real))
    zeta = -(s[0] + s[1]).real / (2 * wb)
    return wb / (2 * math.pi), zeta


def closed_loop_matrix(gains: LAEGains, Ts):
    """Closed-loop state matrix of the discrete LAE.

    Parameters
    ----------
    gains : LAEGains
        Discrete gains.
    Ts : float
        Sampling period in seconds.

    Returns
    -------
    jax.Array
        2x2 matrix acting on ``(x1, x2)`` when the measured position is zero.
    """
    kd1, kd2 = jnp.asarray(gains.KD1), jnp.asarray(gains.KD2)
    return jnp.array(
        [[1.0 - kd1 * Ts**2 / 2, Ts - kd2 * Ts**2 / 2], [-kd1 * Ts, 1.0 - kd2 * Ts]]
    )


def closed_loop_poles(gains: LAEGains, Ts) -> np.ndarray:
    """Eigenvalues of :func:`closed_loop_matrix`, as a NumPy complex array.

    Parameters
    ----------
    gains : LAEGains
        Discrete gains.
    Ts : float
        Sampling period in seconds.

    Returns
    -------
    numpy.ndarray
        The two closed-loop poles in the z-plane.
    """
    return np.linalg.eigvals(np.asarray(closed_loop_matrix(gains, Ts), dtype=float))


def check_jury(gains: LAEGains, Ts) -> None:
    """Raise ValueError unless the discrete LAE loop is stable.

    Stable exactly when ``KD1 > 0`` and ``KD1*Ts/2 < KD2 < 2/Ts`` (Jury test on the
    characteristic polynomial).

    Parameters
    ----------
    gains : LAEGains
        Gains read from a file or given directly.
    Ts : float
        Sampling period in seconds.
    """
    check_positive("Ts", Ts, "s")
    if not (is_concrete(gains.KD1) and is_concrete(gains.KD2)):
        return
    try:
        kd1_all, kd2_all = np.broadcast_arrays(np.asarray(gains.KD1, float), np.asarray(gains.KD2, float))
    except (TypeError, ValueError):
        raise ValueError(f"LAE gains KD1 and KD2 must be numbers (1/s^2 and 1/s), got {gains.KD1!r} and "
                         f"{gains.KD2!r}") from None
    outside = ~(np.isfinite(kd1_all) & (kd1_all > 0) & np.isfinite(kd2_all) & (kd1_all * Ts / 2.0 < kd2_all)
                & (kd2_all < 2.0 / Ts))
    if not outside.any():
        return
    first = tuple(np.argwhere(outside)[0])  # a batch of gains: the first member outside
    kd1, kd2 = float(kd1_all[first]), float(kd2_all[first])
    if not (math.isfinite(kd1) and kd1 > 0):
        raise ValueError(f"KD1 must be finite and > 0 1/s^2 for a stable LAE, got {kd1!r}")
    low, high = kd1 * Ts / 2.0, 2.0 / Ts
    if not (math.isfinite(kd2) and low < kd2 < high):
        raise ValueError(
            f"KD2 must lie in the Jury region ({low:.6g}, {high:.6g}) 1/s "
            f"(KD1*Ts/2 < KD2 < 2/Ts with KD1 = {kd1:.6g}, Ts = {Ts!r}), got {kd2!r}"
        )
