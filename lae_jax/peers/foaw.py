"""First-order adaptive windowing (FOAW), applied twice: the adaptive-difference peer of the LAE.

Janabi-Sharifi, Hayward and Chen, "Discrete-time adaptive windowing for velocity estimation",
IEEE Trans. Control Syst. Technol. 8(6):1003-1009, 2000, end-fit variant.  On the measured
positions ``y_k = (n(t_k) + 1/2)*R`` with uncertainty band ``d``:

* velocity: the window grows, ``n = 1, 2, ...``, while the straight line through ``y_k`` and
  ``y_{k-n}`` stays within ``+-d`` of every sample in between (the paper's ``n = max{1, 2, ...}``:
  growth stops at the first window that fails); then ``v_k = (y_k - y_{k-n})/(n Ts)``;
* acceleration: the same windowing on the velocity sequence, ``a_k = (v_k - v_{k-m})/(m Ts)``,
  with the velocity band ``d_v = 2 d/Ts``: the error bound of a one-period slope whose end
  points are each within ``+-d``, the least accurate velocity the first stage can produce.  (A
  band of ``2 d/(n_j Ts)`` per velocity sample, or a plain difference of ``v`` over its own
  window ``n_k``, gave 1.3 to 3.6 times the RMS acceleration error at ``d = R/2`` on the default
  random profiles.)

Windows are at most ``n_max`` (static) and never reach before ``t_0``: the velocity window at
``t_k`` is at most ``k``, the acceleration window at most ``k - 1`` (the made-up ``v_0 = 0`` is not
used); ``v_0 = a_0 = a_1 = 0``.  A sample on the band edge counts as inside; the relative slack
:data:`SLACK` makes that rule immune to rounding (float32 included: with whole counts the
position test is exact in counts).

The windows are piecewise constant in ``d`` and the estimates depend on ``d`` only through
them, so the gradient with respect to ``d`` is zero wherever it exists (everywhere except the
isolated values at which a window changes); it is finite, never NaN.

Choice of ``d``: with the mid-cell quantiser each ``y`` is within ``R/2`` of the truth, so the
line through two samples can miss a third by up to ``R`` on an exactly straight motion.  ``d = R``
accepts every straight stretch (on a 0.4 count-per-period ramp every window is ``n_max``, with a
velocity error below ``R/(n_max Ts)``); ``d = R/2``, the quantiser's own bound, rejects about
half of them and gives short windows and count-sized velocity spikes even at low speed.  The
windows shrink where the velocity changes fast (1 or 2 periods at 10 m/s^2), whatever the speed.

Kernel: a ``lax.scan`` whose carry holds the last ``n_max + 1`` positions (counts relative to
``n(t_0)``, exact in float32) and velocities (counts per period), and the sample index; every
candidate window is tested at once, as an ``[n_max, n_max + 1]`` array.  It is the open-loop scan
of :class:`FOAW`, i.e. of :func:`foaw_step` (state from :func:`foaw_init`), ``foaw_step(state, count, edge, params, spec,
n_max=16) -> (state, (a, v))`` (``edge`` ignored), which a closed loop runs one instant at a time.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.params import EncoderSpec
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.validation import check_positive
from lae_jax.peers import PeerResult
from lae_jax.estimators.interface import EstimatorOutput, readings_of, run

#: Relative slack of the band test: ``|deviation| <= d*(1 + SLACK)`` passes.
SLACK = 1e-6


class FOAWParams(NamedTuple):
    """Uncertainty band of FOAW (a pytree; see the module docstring for its gradient).

    Parameters
    ----------
    d : array
        Position band in metres, > 0 (``R`` covers what quantisation alone does to the end-fit
        test, ``R/2`` is the quantiser's bound; see the module docstring).
    """

    d: object


class FOAWResult(NamedTuple):
    """FOAW estimates with the windows chosen at each sampling instant.

    Attributes
    ----------
    a : array [K]
        Acceleration in m/s^2.
    v : array [K]
        Velocity in m/s.
    n_v : int array [K]
        Velocity window in periods (0 at ``t_0``).
    n_a : int array [K]
        Acceleration window in periods (0 at ``t_0`` and ``t_1``).
    """

    a: object
    v: object
    n_v: object
    n_a: object


def check_foaw_params(params: FOAWParams) -> None:
    """Raise ValueError unless ``d`` is finite and > 0 (tracers are not checked).

    Parameters
    ----------
    params : FOAWParams
        Parameters to check.
    """
    check_positive("d", params.d, "m")


def foaw_params(d) -> FOAWParams:
    """Build validated :class:`FOAWParams`.

    Parameters
    ----------
    d : array_like
        Position band in metres, > 0: ``spec.resolution`` accepts every straight stretch of
        quantised positions, ``spec.resolution/2`` (the quantiser's bound) about half of them
        (see the module docstring).

    Returns
    -------
    FOAWParams
    """
    params = FOAWParams(d)
    check_foaw_params(params)
    return params


def adaptive_window(hist, band, avail):
    """End-fit FOAW window over a history, newest sample first.

    Parameters
    ----------
    hist : array [n_max + 1]
        ``hist[j]`` is the sample ``j`` steps back (``hist[0]`` the newest).
    band : array
        Band, same units as ``hist``: a scalar, or one per sample (shape ``[n_max + 1]``).
    avail : int array
        Longest window the history holds (older entries are ignored).

    Returns
    -------
    int array
        Window ``n`` in ``[0, n_max]``: ``n`` grows while the line through ``hist[0]`` and
        ``hist[n]`` stays within the band of every sample in between; 0 when ``avail`` is 0.
    """
    n_max = hist.shape[0] - 1
    D = hist - hist[0]
    n = jnp.arange(1, n_max + 1)[:, None]  # candidate windows (rows)
    i = jnp.arange(n_max + 1)[None, :]  # samples back (columns)
    # deviation of sample i from the line, times n: exact for whole counts
    dev = jnp.abs(n * D[None, :] - i * D[1:, None])
    inside = (dev <= n * jnp.broadcast_to(band, D.shape)[None, :] * (1 + SLACK)) | (i >= n)
    ok = jnp.all(inside, axis=1) & (n[:, 0] <= avail)
    return jnp.sum(jnp.cumprod(ok.astype(jnp.int32)))


def _push(hist, value):
    return jnp.concatenate([value[None], hist[:-1]])


class FOAWState(NamedTuple):
    """State of FOAW between two sampling instants (a pytree of arrays).

    Attributes
    ----------
    positions : array [n_max + 1]
        Latest positions in counts relative to ``base``, newest first.
    velocities : array [n_max + 1]
        Latest velocities in counts per period, newest first.
    k : int32 array
        Index of the next sampling instant.
    base : array
        First count ``n(t_0)``.
    n_v, n_a : int array
        Velocity and acceleration windows chosen at the latest instant (0 before any).
    """

    positions: object
    velocities: object
    k: object
    base: object
    n_v: object
    n_a: object


def _check_n_max_type(n_max):
    if not isinstance(n_max, (int, np.integer)) or isinstance(n_max, bool) or n_max < 1:
        raise ValueError(f"n_max must be an integer >= 1, got {n_max!r}")


def foaw_init(count0, params: FOAWParams, spec: EncoderSpec, *, n_max: int = 16, dtype=None) -> FOAWState:
    """State before the first instant: empty histories of length ``n_max + 1``.

    Parameters
    ----------
    count0 : array
        First count ``n(t_0)`` (positions are kept relative to it).
    params : FOAWParams
        Band (unused: the initial state does not depend on it).
    spec : EncoderSpec
        Resolution and sampling period (unused).
    n_max : int, optional
        Longest window in periods (static), >= 1; :func:`foaw_step` must get the same value.
    dtype : dtype, optional
        Floating dtype (default: that of ``count0``, or JAX's default float for an integer).

    Returns
    -------
    FOAWState
    """
    del params, spec
    _check_n_max_type(n_max)
    count0 = jnp.asarray(count0, dtype)
    if not jnp.issubdtype(count0.dtype, jnp.floating):
        count0 = count0.astype(jnp.result_type(float))
    buf = jnp.zeros((int(n_max) + 1,), count0.dtype)
    window = jnp.zeros((), jnp.result_type(int))  # the dtype adaptive_window returns
    return FOAWState(buf, buf, jnp.zeros((), jnp.int32), count0, window, window)


def foaw_step(state: FOAWState, count, edge, params: FOAWParams, spec: EncoderSpec, *, n_max: int = 16):
    """One sampling instant of FOAW: push ``n(t_k)``, choose both windows, difference.

    Parameters
    ----------
    state : FOAWState
        From :func:`foaw_init` (with the same ``n_max``) or the previous step.
    count : array
        Count ``n(t_k)``.
    edge : EncoderReadings
        Row of the previous period; ignored (FOAW only uses counts).
    params : FOAWParams
        Position band ``d`` in metres.
    spec : EncoderSpec
        Resolution and sampling period (static).
    n_max : int, optional
        Longest window in periods (static), the ``n_max`` of :func:`foaw_init`.

    Returns
    -------
    tuple
        ``(state, (a, v))``: the next state (holding the windows chosen at ``t_k`` in ``n_v``
        and ``n_a``) and the acceleration (m/s^2) and velocity (m/s) at ``t_k``.
    """
    del edge
    _check_n_max_type(n_max)
    hy, hv, k, base, _, _ = state
    if jnp.shape(hy)[-1] != n_max + 1:
        raise ValueError(f"the state holds n_max = {jnp.shape(hy)[-1] - 1}, got n_max = {n_max}")
    dtype = hy.dtype
    dc = jnp.asarray(params.d, dtype) * (1.0 / spec.resolution)  # band in counts
    y = jnp.asarray(count, dtype) - base  # whole counts: exact in float32
    hy = _push(hy, y)
    nv = adaptive_window(hy, dc, jnp.minimum(k, n_max))
    v = jnp.where(nv > 0, (y - hy[nv]) / jnp.maximum(nv, 1), 0.0)  # counts per period
    hv = _push(hv, v)
    na = adaptive_window(hv, 2 * dc, jnp.clip(k - 1, 0, n_max))  # d_v = 2d/Ts
    a = jnp.where(na > 0, (v - hv[na]) / jnp.maximum(na, 1), 0.0)  # counts per period^2
    R, Ts = spec.resolution, spec.Ts
    new = FOAWState(hy, hv, k + 1, base, nv.astype(state.n_v.dtype), na.astype(state.n_a.dtype))
    return new, (a * (R / Ts**2), v * (R / Ts))


class FOAWAux(NamedTuple):
    """Windows FOAW chose at an instant.

    Attributes
    ----------
    n_v, n_a : int array
        Velocity and acceleration windows in periods.
    """

    n_v: object
    n_a: object


class FOAW(NamedTuple):
    """FOAW as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads ``count``; ``params`` is :class:`FOAWParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    n_max : int
        Longest window in periods, >= 1.
    """

    spec: EncoderSpec
    n_max: int = 16
    needs_edge_slots = 0

    def init(self, params: FOAWParams, reading0) -> FOAWState:
        """:func:`foaw_init` at the first count.

        Parameters
        ----------
        params : FOAWParams
            Unused by the state.
        reading0 : Reading
            First reading.

        Returns
        -------
        FOAWState
        """
        return foaw_init(reading0.count, params, self.spec, n_max=self.n_max)

    def step(self, state: FOAWState, reading, params: FOAWParams):
        """:func:`foaw_step`; ``aux`` holds the windows.

        Parameters
        ----------
        state : FOAWState
            Previous state.
        reading : Reading
            Needs ``count``.
        params : FOAWParams
            Position band.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)`` with ``aux`` a :class:`FOAWAux`.
        """
        state, (a, v) = foaw_step(state, reading.count, None, params, self.spec, n_max=self.n_max)
        return state, EstimatorOutput(a, v, FOAWAux(state.n_v, state.n_a))


@partial(jax.jit, static_argnames=("spec", "n_max"))
def _foaw(readings, params, spec, n_max):
    out = run(FOAW(spec, n_max), params, readings_of(readings))
    return FOAWResult(out.a, out.v, out.aux.n_v, out.aux.n_a)


def _check_n_max(n_max, K):
    _check_n_max_type(n_max)
    if n_max > K - 1:
        raise ValueError(
            f"n_max must be at most K - 1 = {K - 1} (the longest window a record of K = {K} "
            f"samples holds), got n_max = {n_max}"
        )


def foaw_windows(readings: EncoderReadings, params: FOAWParams, spec: EncoderSpec, n_max: int = 16) -> FOAWResult:
    """FOAW velocity and acceleration with the windows chosen at each sampling instant.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    params : FOAWParams
        Position band ``d`` in metres; see :func:`foaw_params`.
    spec : EncoderSpec
        Resolution and sampling period.
    n_max : int, optional
        Longest window in periods (static), ``1 <= n_max <= K - 1``.

    Returns
    -------
    FOAWResult
        ``a`` (m/s^2), ``v`` (m/s) and the windows ``n_v``, ``n_a`` (periods), in the dtype of
        ``readings.counts``.
    """
    check_foaw_params(params)
    _check_n_max(n_max, int(np.shape(readings.counts)[0]))
    return _foaw(readings, params, spec, int(n_max))


def foaw(readings: EncoderReadings, params: FOAWParams, spec: EncoderSpec, n_max: int = 16) -> PeerResult:
    """FOAW velocity, then FOAW on the velocity for the acceleration (see the module docstring).

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    params : FOAWParams
        Position band ``d`` in metres; see :func:`foaw_params`.
    spec : EncoderSpec
        Resolution and sampling period.
    n_max : int, optional
        Longest window in periods (static), ``1 <= n_max <= K - 1``.

    Returns
    -------
    PeerResult
        Acceleration (m/s^2) and velocity (m/s) at each sampling instant.
    """
    out = foaw_windows(readings, params, spec, n_max)
    return PeerResult(a=out.a, v=out.v)
