"""Third-order tracking loop (PLL observer): the servo-firmware peer of the LAE.

The type-2 encoder PLL of servo firmware (position error ``e = x_meas - x_hat``; ``v_hat =
kp*e + integral(ki*e)``; ``x_hat = integral(v_hat)``) tracks velocity ramps.  One more
integrator makes it type 3, so it tracks constant acceleration without steady-state error and
has an acceleration output::

    a_hat = k2*e + A,   dA/dt = k3*e
    v_hat = k1*e + V,   dV/dt = a_hat
    dx_hat/dt = v_hat

Its error dynamics have the characteristic polynomial ``s^3 + k1*s^2 + k2*s + k3``; the gains
place a triple real pole at ``-w``, ``w = 2*pi*bw_hz``: ``k1 = 3w``, ``k2 = 3w^2``,
``k3 = w^3``.

Discretisation: forward Euler at Ts, as the firmware runs it.  The closed-loop matrix is
``I + Ts*A_c`` (:func:`closed_loop_matrix`), whose triple pole sits at ``z = 1 - w*Ts``: the loop
is stable exactly for ``w*Ts < 2`` (``bw_hz < 1/(pi*Ts)``, about 796 Hz at Ts = 400 us) and
follows the continuous design only for ``w*Ts << 1``.  The outputs at ``t_k`` use the count at
``t_k`` through the feed-through terms ``k1*e`` and ``k2*e``.  Forward Euler also makes ``v_hat``
the mean velocity over the next period, ``(x_hat(t_{k+1}) - x_hat(t_k))/Ts``: while it tracks a
constant acceleration exactly, ``v_hat`` leads the true velocity by ``a*Ts/2``.

The kernel runs in scaled units so float32 keeps its digits: position relative to the latest
count (in counts), velocity in counts per period, acceleration in counts per period^2.
Measurement: ``(n(t_k) + 1/2)*R``; initial state ``x_hat = (n(0) + 1/2)*R``, ``V = A = 0``.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.params import EncoderSpec
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.validation import check_positive, is_concrete
from lae_jax.estimators.interface import EstimatorOutput, Reading, run
from lae_jax.peers import PeerResult


class PLLParams(NamedTuple):
    """Bandwidth of the third-order tracking loop (a pytree: differentiable).

    Parameters
    ----------
    bw_hz : array
        Loop bandwidth in Hz: the triple pole sits at ``-2*pi*bw_hz`` rad/s.
    """

    bw_hz: object


def pll_gains(bw_hz):
    """Continuous loop gains placing the triple pole ``(s + w)^3``, ``w = 2*pi*bw_hz``.

    Parameters
    ----------
    bw_hz : array_like
        Bandwidth in Hz.

    Returns
    -------
    tuple
        ``(k1, k2, k3) = (3w, 3w^2, w^3)`` in 1/s, 1/s^2, 1/s^3.
    """
    w = 2.0 * jnp.pi * jnp.asarray(bw_hz)
    return 3.0 * w, 3.0 * w * w, w * w * w


def closed_loop_matrix(bw_hz, Ts) -> np.ndarray:
    """Closed-loop matrix of the forward-Euler loop acting on ``(x_hat, V, A)``.

    Parameters
    ----------
    bw_hz : float
        Bandwidth in Hz (concrete).
    Ts : float
        Sampling period in seconds.

    Returns
    -------
    numpy.ndarray
        3x3 float64 matrix ``I + Ts*[[-k1, 1, 0], [-k2, 0, 1], [-k3, 0, 0]]`` (measured
        position zero).
    """
    k1, k2, k3 = (float(k) for k in pll_gains(float(np.asarray(bw_hz))))
    Ac = np.array([[-k1, 1.0, 0.0], [-k2, 0.0, 1.0], [-k3, 0.0, 0.0]])
    return np.eye(3) + float(Ts) * Ac


def check_pll_params(params: PLLParams, Ts) -> None:
    """Raise ValueError unless ``bw_hz > 0`` and the discrete loop is stable.

    Stability: every eigenvalue of :func:`closed_loop_matrix` strictly inside the unit circle.
    Tracers are not checked.

    Parameters
    ----------
    params : PLLParams
        Loop bandwidth.
    Ts : float
        Sampling period in seconds, > 0.
    """
    check_positive("Ts", Ts, "s")
    check_positive("bw_hz", params.bw_hz, "Hz")
    if not is_concrete(params.bw_hz):
        return
    bw = float(np.asarray(params.bw_hz))
    rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(bw, Ts)))))
    if not rho < 1.0:
        k1, k2, k3 = (float(k) for k in pll_gains(bw))
        raise ValueError(
            f"unstable observer gains k1 = {k1:.6g} 1/s, k2 = {k2:.6g} 1/s^2, k3 = {k3:.6g} 1/s^3 "
            f"(bw_hz = {bw!r}, Ts = {Ts!r} s): spectral radius of the discrete loop {rho:.6g} "
            f"must be < 1; bw_hz must lie in (0, {1.0 / (math.pi * Ts):.6g}) Hz"
        )


def pll_params(bw_hz, Ts) -> PLLParams:
    """Build validated :class:`PLLParams`.

    Parameters
    ----------
    bw_hz : array_like
        Loop bandwidth in Hz, > 0 and small enough that the discrete loop is stable
        (``bw_hz < 1/(pi*Ts)``).
    Ts : float
        Sampling period in seconds.

    Returns
    -------
    PLLParams
    """
    params = PLLParams(bw_hz)
    check_pll_params(params, Ts)
    return params


def pll_init(count0, dtype=None):
    """Loop state before the first instant: ``x_hat`` in the middle of the first count.

    Parameters
    ----------
    count0 : array
        First count ``n(t_0)``.
    dtype : dtype, optional
        Floating dtype (default: that of ``count0``).

    Returns
    -------
    tuple
        ``(lead, V, A, last)``: ``x_hat - n(t_{k-1})`` in counts, velocity and acceleration in
        counts per period (squared), and the last count.
    """
    count0 = jnp.asarray(count0, dtype)
    zero = jnp.zeros((), count0.dtype)
    return (zero + 0.5, zero, zero, count0)


def pll_step(state, count, params: PLLParams, Ts: float):
    """One update of the tracking loop at a sampling instant.

    Parameters
    ----------
    state : tuple
        From :func:`pll_init` or the previous step.
    count : array
        Count ``n(t_k)``.
    params : PLLParams
        Bandwidth.
    Ts : float
        Sampling period.

    Returns
    -------
    tuple
        ``(state, (acc, vel))`` in counts per period squared and counts per period.
    """
    lead, V, A, last = state  # lead = x_hat(t_k) - n(t_{k-1}), in counts
    k1, k2, k3 = pll_gains(jnp.asarray(params.bw_hz, lead.dtype))
    g1, g2, g3 = k1 * Ts, k2 * Ts**2, k3 * Ts**3  # gains in per-period units
    d = count - last  # exact in float32 for whole counts
    e = d + 0.5 - lead
    acc = A + g2 * e
    vel = V + g1 * e
    # x_hat(t_{k+1}) - n(t_k) = (lead - d) + vel, and lead - d = 0.5 - e
    return (0.5 - e + vel, V + acc, A + g3 * e, count), (acc, vel)


class PLL(NamedTuple):
    """The tracking loop as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads ``count``; ``params`` is :class:`PLLParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    """

    spec: EncoderSpec
    needs_edge_slots = 0

    def init(self, params: PLLParams, reading0):
        """:func:`pll_init` at the first count.

        Parameters
        ----------
        params : PLLParams
            Unused by the state.
        reading0 : Reading
            First reading.

        Returns
        -------
        tuple
        """
        del params
        return pll_init(reading0.count)

    def step(self, state, reading, params: PLLParams):
        """:func:`pll_step`, outputs in m/s^2 and m/s.

        Parameters
        ----------
        state : tuple
            Previous state.
        reading : Reading
            Needs ``count``.
        params : PLLParams
            Bandwidth.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        Ts, R = self.spec.Ts, self.spec.resolution
        state, (acc, vel) = pll_step(state, reading.count, params, Ts)
        return state, EstimatorOutput(acc * (R / Ts**2), vel * (R / Ts))


@partial(jax.jit, static_argnames=("spec",))
def _pll(readings, params, spec):
    out = run(PLL(spec), params, Reading(jnp.asarray(readings.counts)))
    return PeerResult(a=out.a, v=out.v)


def pll(readings: EncoderReadings, params: PLLParams, spec: EncoderSpec) -> PeerResult:
    """Third-order tracking loop on the counts at the sampling instants (forward Euler).

    At each ``t_k``: ``e = (n(t_k) + 1/2)*R - x_hat``, outputs ``a = A + k2*e`` and
    ``v = V + k1*e``; then ``A += Ts*k3*e``, ``V += Ts*a``, ``x_hat += Ts*v``.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    params : PLLParams
        Loop bandwidth in Hz; see :func:`pll_params`.
    spec : EncoderSpec
        Resolution and sampling period.

    Returns
    -------
    PeerResult
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant, in the dtype of
        ``readings.counts``.
    """
    check_pll_params(params, spec.Ts)
    return _pll(readings, params, spec)
