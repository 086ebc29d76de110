"""Force residual of a rig model on a measured log, and the fit of each effect of the vocabulary.

The inverse dynamics of :mod:`lae_jax.plant.effects` is linear in most parameters once velocity and
acceleration are known.  They are estimated from the measured position with a zero-phase
low-pass (the magnitude of a Butterworth filter applied forwards and backwards, done in the
frequency domain so that it is differentiable and exact for a delay), and every term of the
equation is passed through the same filter ("parallel filtering"), so that the residual

    r = LP[Kf u(t - Ts/2 - delay)] - sum_i theta_i LP[column_i]

(``Ts/2``: the zero-order hold.)
holds in the band where the estimates are good.  Parameters that enter linearly are solved by
least squares; a parameter that does not (a Stribeck velocity, a cogging or encoder period, a
delay) is found by a vmapped grid of the projected objective and refined by gradient descent
(optax) through the same computation.  When the log is closed loop, the controller law gives a
second residual, ``Kf (u_logged - u_law)``, where an input disturbance shows (and only there); its
waveform, a sine, a square wave or harmonics, is fitted there (:mod:`lae_jax.diagnosis.waveform`).

Every fit refits the nominal parameters of the model jointly with the extension; the force
constant is the scale of the equation and is kept.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.plant import effects as ef

#: Defaults of the residual computation.
CUTOFF_HZ = 40.0  # low-pass of the velocity/acceleration estimates and of every term
FILTER_ORDER = 4
TRAIN_FRACTION = 0.7  # docs/design.md section 5: the held-out block is the last 30 % of the log, contiguous
GUARD_S = 0.1  # samples this close to either end or to the split are left out (filter transients)
#: A sample enters the force residual when the estimated speed exceeds this fraction of the
#: 99th percentile of |v|: around v = 0 the friction force is whatever stiction holds, not a
#: function of v.
MOVING_FRACTION = 0.01
STOP_MARGIN_CYCLES = 1.0  # samples within one cut-off period of a stop are left out too
PAD_CYCLES = 8.0  # mirrored extension at each end, in periods of the cut-off


def lowpass(signal, Ts: float, cutoff_hz: float, order: int = FILTER_ORDER, delay: float = 0.0):
    """Zero-phase low-pass ``|H(f)|^2 = 1 / (1 + (f/fc)^(2 order))``, optionally delayed.

    The record is extended at both ends by its mirror image over ``PAD_CYCLES`` periods of the
    cut-off before the FFT, so that the ends do not wrap around.

    Parameters
    ----------
    signal : array [T] or [T, N]
        Samples, time along axis 0.
    Ts : float
        Sampling period in s.
    cutoff_hz : float
        Cut-off in Hz.
    order : int
        Butterworth order of each pass.
    delay : float or array
        Delay in s applied as a linear phase (exact for the band-limited signal).

    Returns
    -------
    array
        Same shape as ``signal``.
    """
    from scipy.fft import next_fast_len

    signal = jnp.asarray(signal)
    n = signal.shape[0]
    pad = min(n - 1, int(math.ceil(PAD_CYCLES / (cutoff_hz * Ts))))  # the filter's memory, mirrored
    ext = jnp.concatenate([signal[pad:0:-1], signal, signal[-2:-pad - 2:-1]], axis=0)
    size = next_fast_len(ext.shape[0] + pad, real=True)  # zeros beyond: the wrap-around lands in them
    f = jnp.fft.rfftfreq(size, Ts)
    gain = 1.0 / (1.0 + (f / cutoff_hz) ** (2 * order))
    response = gain * jnp.exp(-2j * math.pi * f * delay)
    shape = (-1,) + (1,) * (signal.ndim - 1)
    out = jnp.fft.irfft(jnp.fft.rfft(ext, n=size, axis=0) * response.reshape(shape), n=size, axis=0)
    return out[pad:pad + n]


def derivative(signal, Ts: float):
    """Central difference (one-sided at the ends).

    Parameters
    ----------
    signal : array [T, ...]
    Ts : float

    Returns
    -------
    array
    """
    return jnp.gradient(jnp.asarray(signal), Ts, axis=0)


class Prepared(NamedTuple):
    """A log made ready for fitting.

    Attributes
    ----------
    t, x, v, a : array [T]
        Time, low-passed measured position, its velocity and acceleration estimates.
    u : array [T]
        Logged controller output.
    u_law : array [T] or None
        What the controller law gives from the logged position and reference.
    train, held : array [T] of bool
        Force-residual samples of the training and held-out blocks.
    train_u, held_u : array [T] of bool
        Controller-residual samples of each block.
    Ts, cutoff_hz : float
    x_measured : array [T]
        The logged position itself.
    """

    t: object
    x: object
    v: object
    a: object
    u: object
    u_law: object
    train: object
    held: object
    train_u: object
    held_u: object
    Ts: float
    cutoff_hz: float
    x_measured: object = None


def prepare(t, x, u, Ts, u_law=None, cutoff_hz: float = CUTOFF_HZ, moving_fraction: float = MOVING_FRACTION,
            train_fraction: float = TRAIN_FRACTION, u_max: float = math.inf) -> Prepared:
    """Velocity and acceleration estimates, and the training / held-out sample masks.

    Parameters
    ----------
    t, x, u : array [T]
        Time (s), measured position (m), logged controller output.
    Ts : float
        Sampling period in s.
    u_law : array [T], optional
        Controller law evaluated on the log (closed-loop logs).
    cutoff_hz : float
        Low-pass cut-off; must lie below the Nyquist frequency.
    moving_fraction : float
        Speed threshold of the force residual as a fraction of the 99th percentile of |v|.
    train_fraction : float
        Length of the training block.
    u_max : float
        Saturation of u: saturated samples leave the controller residual.

    Returns
    -------
    Prepared
    """
    t, x, u = (np.asarray(a, float) for a in (t, x, u))
    if not 0 < cutoff_hz < 0.5 / Ts:
        raise ValueError(f"cutoff_hz must lie in (0, {0.5 / Ts:g}) Hz (Nyquist of Ts = {Ts:g} s), got {cutoff_hz!r}")
    if not 0 < train_fraction < 1:
        raise ValueError(f"train_fraction must lie in (0, 1), got {train_fraction!r}")
    n = t.shape[0]
    guard = int(round(GUARD_S / Ts))
    if n < 10 * guard:
        raise ValueError(f"the log is too short for diagnosis: {n} samples, need at least {10 * guard} "
                         f"({10 * GUARD_S:g} s)")
    xf = np.asarray(lowpass(x - x[0], Ts, cutoff_hz)) + x[0]
    v = np.asarray(derivative(xf, Ts))
    a = np.asarray(derivative(v, Ts))
    split = int(round(train_fraction * n))
    k = np.arange(n)
    inside = (k >= guard) & (k < n - guard) & (np.abs(k - split) >= guard)
    moving = np.abs(v) > moving_fraction * np.percentile(np.abs(v), 99)
    # a stop smears over the filter's memory: leave out that much on either side of it as well
    reach = int(math.ceil(STOP_MARGIN_CYCLES / (cutoff_hz * Ts)))
    moving &= ~np.convolve(~moving, np.ones(2 * reach + 1), "same").astype(bool)
    train, held = inside & moving & (k < split), inside & moving & (k >= split)
    if train.sum() < 100 or held.sum() < 100:
        raise ValueError("the log has too few moving samples in its training or held-out block "
                         f"({int(train.sum())}, {int(held.sum())}); need at least 100 each")
    if u_law is not None:
        u_law = np.asarray(u_law, float)
        ok = (k >= 2) & (np.abs(u) < u_max) & (np.abs(u_law) < u_max)
        train_u, held_u = ok & (k < split), ok & (k >= split)
    else:
        train_u = held_u = np.zeros(n, bool)
    return Prepared(t, xf, v, a, u, u_law, train, held, train_u, held_u, float(Ts), float(cutoff_hz), x)


# -- terms of the inverse dynamics -------------------------------------------------------------
#: Linear coefficients of each term, in the order of its columns.
LINEAR = {
    "mass": ("mass",), "viscous": ("viscous",), "coulomb": ("coulomb",), "offset": ("offset",),
    "stribeck": ("hump",), "cogging": ("c_sin", "c_cos"), "encoder_cyclic": ("c_sin", "c_cos"),
    "position_force": ef.Legendre._fields,
}
#: The parameter of each term that enters nonlinearly (found by grid and gradient).
NONLINEAR = {"stribeck": "velocity", "cogging": "period", "encoder_cyclic": "period", "input_delay": "delay",
             "input_disturbance": "frequency"}


def _columns(x, v, a, term: str, phi, kin):
    """Unfiltered columns of ``term`` (force per unit coefficient); ``kin`` = (mass, viscous).

    For ``encoder_cyclic`` these are the analytic derivatives of the error along the estimated
    path, used by the screening; the fit itself filters and differentiates the error as the
    estimates are (:func:`_system`).
    """
    if term == "mass":
        return [a]
    if term == "viscous":
        return [v]
    if term == "coulomb":
        return [jnp.sign(v)]
    if term == "offset":
        return [jnp.ones_like(v)]
    if term == "stribeck":
        return [jnp.sign(v) * jnp.exp(-jnp.square(v / phi))]
    if term == "position_force":  # a force on the mover, like cogging; phi = (center, half_range)
        s = jnp.clip((x - phi[0]) / phi[1], -1.0, 1.0)
        return [-p for p in ef.legendre_basis(s)]
    theta = 2 * math.pi * x / phi
    if term == "cogging":  # a force on the mover: Kf u = ... - cogging(x)
        return [-jnp.sin(theta), -jnp.cos(theta)]
    if term == "encoder_cyclic":  # the estimates carry e(x): true a = a_m - d2e/dt2, true v = v_m - de/dt
        w = 2 * math.pi / phi
        mass, viscous = kin
        cols = []
        for f, df, d2f in ((jnp.sin, jnp.cos, lambda z: -jnp.sin(z)), (jnp.cos, lambda z: -jnp.sin(z), lambda z: -jnp.cos(z))):
            de = df(theta) * w * v
            d2e = d2f(theta) * w * w * v * v + df(theta) * w * a
            cols.append(-(mass * d2e + viscous * de))
        return cols
    raise ValueError(f"term {term!r} has no columns")


class Design(NamedTuple):
    """Model structure of a fit: which terms are in and the fixed nonlinear parameters."""

    terms: tuple
    phi: dict


def design_of(rig: ef.RigModel) -> Design:
    """Terms a model contains and their nonlinear parameters.

    Parameters
    ----------
    rig : RigModel

    Returns
    -------
    Design
    """
    terms = tuple(n for n in ("mass", "viscous", "coulomb", "offset", "stribeck", "cogging", "encoder_cyclic",
                              "position_force", "input_delay", "input_disturbance") if ef.has_effect(rig, n))
    phi = {"stribeck": float(rig.stribeck.velocity), "cogging": float(rig.cogging.period),
           "encoder_cyclic": float(rig.encoder_cyclic.period), "input_delay": float(rig.input_delay),
           "input_disturbance": float(rig.input_disturbance.frequency),
           "position_force": (float(rig.position_force.center), float(rig.position_force.half_range))}
    return Design(terms, phi)


def _force_system(prep: Prepared, rig: ef.RigModel, terms, phi):
    """Filtered target and columns of the force equation; ``phi`` maps term -> nonlinear value."""
    names = [(term, c) for term in terms if term in LINEAR for c in LINEAR[term]]
    arrays = _arrays(prep)
    if "encoder_cyclic" in terms and float(rig.encoder_cyclic.amplitude) != 0.0:
        arrays = arrays[:4] + (_true_position(arrays[4], rig.encoder_cyclic._replace(period=phi["encoder_cyclic"])),)
    y, X = _system(arrays, jnp.asarray(rig.mass, float), jnp.asarray(rig.viscous, float),
                   jnp.asarray(rig.force_constant, float), _phi(phi), tuple(terms), prep.Ts, prep.cutoff_hz)
    return y, X, names


def _true_position(x_measured, error: ef.Periodic, iterations: int = 8):
    """Invert ``x_m = x + e(x)`` by fixed point (a contraction while 2 pi A / P < 1)."""
    x = x_measured
    for _ in range(iterations):
        x = x_measured - ef.periodic(x, error)
    return x


def _arrays(prep: Prepared):
    raw = prep.x if prep.x_measured is None else prep.x_measured
    return tuple(jnp.asarray(a, float) for a in (prep.x, prep.v, prep.a, prep.u, raw))


def _phi(phi: dict):
    return {k: jnp.asarray(phi[k], float) for k in (*NONLINEAR, "position_force")}


def position_range(prep: Prepared):
    """Center and half width of the log's positions: the range a position force is defined on.

    The whole log's range (every sample, stops included), not the training block's: the positions
    are known everywhere, and a series held constant beyond the training block's range would
    misjudge held-out samples that reach further.

    Parameters
    ----------
    prep : Prepared

    Returns
    -------
    tuple of float
        ``(center, half_range)`` in m (``half_range`` > 0).
    """
    x = np.asarray(prep.x)
    lo, hi = float(np.min(x)), float(np.max(x))
    return 0.5 * (lo + hi), max(0.5 * (hi - lo), 1e-12)


@partial(jax.jit, static_argnames=("terms", "Ts", "cutoff_hz"))
def _system(arrays, mass, viscous, force_constant, phi, terms, Ts, cutoff_hz):
    x, v, a, u, raw = arrays
    kin = (mass, viscous)
    # the held input acts over [t_k, t_k+1): as a band-limited signal it lags the samples by Ts/2
    delay = 0.5 * Ts + (phi["input_delay"] if "input_delay" in terms else 0.0)
    y = lowpass(force_constant * u, Ts, cutoff_hz, delay=delay)
    cols = []
    for term in terms:
        if term == "encoder_cyclic":
            # the error rides on the measured position, so it reaches the estimates through the
            # same low-pass and differences: true a = a_m - D2 LP e(x_m), true v = v_m - D1 LP e(x_m)
            theta = 2 * math.pi * raw / phi[term]
            for e in (jnp.sin(theta), jnp.cos(theta)):
                e_f = lowpass(e, Ts, cutoff_hz)
                de = derivative(e_f, Ts)
                cols.append(-(mass * derivative(de, Ts) + viscous * de))
        elif term in LINEAR:
            cols += _columns(x, v, a, term, phi.get(term), kin)
    X = lowpass(jnp.stack(cols, axis=1), Ts, cutoff_hz)
    return y, X


@partial(jax.jit, static_argnames=("terms", "term", "Ts", "cutoff_hz"))
def _projected(value, arrays, mass, viscous, force_constant, phi, w, terms, term, Ts, cutoff_hz):
    """Training MSE after least squares, as a function of one nonlinear parameter."""
    y, X = _system(arrays, mass, viscous, force_constant, {**phi, term: value}, terms, Ts, cutoff_hz)
    return _mse(y - X @ _solve(y, X, w), w)


_projected_grad = jax.jit(jax.value_and_grad(_projected.__wrapped__),
                          static_argnames=("terms", "term", "Ts", "cutoff_hz"))


def _solve(y, X, w):
    """Weighted least squares with column scaling (conditioning) and a tiny ridge."""
    scale = jnp.sqrt(jnp.sum(w[:, None] * X * X, axis=0) / jnp.sum(w)) + 1e-30
    Xs = X / scale
    A = (Xs * w[:, None]).T @ Xs
    b = (Xs * w[:, None]).T @ y
    beta = jnp.linalg.solve(A + 1e-10 * jnp.trace(A) / A.shape[0] * jnp.eye(A.shape[0]), b) / scale
    return beta


def _mse(r, w):
    return jnp.sum(w * r * r) / jnp.sum(w)


class Fit(NamedTuple):
    """A fitted model and its residuals.

    Attributes
    ----------
    rig : RigModel
        Fitted model.
    terms : tuple of str
        Terms in the model.
    residual : numpy.ndarray [T]
        Filtered force residual (N).
    residual_u : numpy.ndarray [T] or None
        Controller residual ``Kf (u - u_law - d(t))`` (N).
    rmse_train, rmse_held : float
        RMS residual in N on each block (force and controller residual together).
    n_params : int
        Fitted parameters.
    """

    rig: ef.RigModel
    terms: tuple
    residual: np.ndarray
    residual_u: object
    rmse_train: float
    rmse_held: float
    n_params: int


def _rmse(prep: Prepared, r, r_u, block):
    w = np.asarray(prep.train if block == "train" else prep.held, float)
    mse = float(np.sum(w * r * r) / np.sum(w))
    if r_u is not None:
        wu = np.asarray(prep.train_u if block == "train" else prep.held_u, float)
        if wu.sum() > 0:
            mse += float(np.sum(wu * r_u * r_u) / np.sum(wu))
    return math.sqrt(mse)


def evaluate(prep: Prepared, rig: ef.RigModel) -> Fit:
    """Residuals of a model as it is (nothing refitted).

    Parameters
    ----------
    prep : Prepared
    rig : RigModel

    Returns
    -------
    Fit
    """
    d = design_of(rig)
    y, X, names = _force_system(prep, rig, d.terms, d.phi)
    beta = jnp.asarray([_coefficient(rig, term, c) for term, c in names])
    r = np.asarray(y - X @ beta)
    r_u = _controller_residual(prep, rig)
    return Fit(rig, d.terms, r, r_u, _rmse(prep, r, r_u, "train"), _rmse(prep, r, r_u, "held"), 0)


def _coefficient(rig: ef.RigModel, term: str, name: str) -> float:
    if term in ("mass", "viscous", "coulomb", "offset"):
        return float(getattr(rig, term))
    if term == "stribeck":
        return max(float(rig.stribeck.static) - float(rig.coulomb), 0.0)
    if term == "position_force":
        return float(getattr(rig.position_force.coefficients, name))
    # A sin(th + ph) = (A cos ph) sin th + (A sin ph) cos th, for the cogging force and the encoder error alike
    p = getattr(rig, term)
    return float(p.amplitude) * (math.cos(float(p.phase)) if name == "c_sin" else math.sin(float(p.phase)))


def _controller_residual(prep: Prepared, rig: ef.RigModel):
    if prep.u_law is None:
        return None
    d = np.asarray(ef.disturbance(jnp.asarray(prep.t), rig.input_disturbance))
    return float(rig.force_constant) * (prep.u - prep.u_law - d)


def _apply(rig: ef.RigModel, names, beta, phi, terms) -> ef.RigModel:
    vals = {}
    for (term, c), b in zip(names, np.asarray(beta, float)):
        vals.setdefault(term, {})[c] = float(b)
    out = rig
    for term in ("mass", "viscous", "coulomb", "offset"):
        if term in vals:
            out = out._replace(**{term: vals[term][term]})
    if "stribeck" in vals:
        out = out._replace(stribeck=ef.Stribeck(float(out.coulomb) + vals["stribeck"]["hump"], phi["stribeck"]))
    for term in ("cogging", "encoder_cyclic"):
        if term in vals:
            cs, cc = vals[term]["c_sin"], vals[term]["c_cos"]
            out = out._replace(**{term: ef.Periodic(math.hypot(cs, cc), phi[term], math.atan2(cc, cs))})
    if "position_force" in vals:
        center, half_range = phi["position_force"]
        coefficients = ef.Legendre(*(vals["position_force"][c] for c in ef.Legendre._fields))
        out = out._replace(position_force=ef.PositionForce(coefficients, float(center), float(half_range)))
    if "input_delay" in terms:
        out = out._replace(input_delay=phi["input_delay"])
    return out


# -- nonlinear parameters ---------------------------------------------------------------------
#: Percentile of the moving speeds a period must be sampled at, twice per period or more, to be
#: observable: a high one, so that a period called observable is seen unaliased on all but the
#: fastest tenth of the moving samples (the median would leave half of them aliased).
TYPICAL_SPEED_PERCENTILE = 90.0
#: The longest period searched, in units of the travel: beyond two travels a sine over the log is
#: a near-constant plus a near-linear force, which the offset and the position force describe.
LONGEST_TRAVELS = 2.0
GRID_PER_PEAK = 4  # period grid points per width of the objective's peak in 1/period
GRID_MAX_STEP = 0.02  # and at most 2 % apart, where the peak is broad
GRID_MAX_POINTS = 8192
SCREEN_BATCH = 64  # grid values screened at once
SCREEN_BUCKET = 512
SCREEN_TOP = 6  # grid maxima of the screening score checked with the exact objective
REFINE_STEPS = 25


def observable_periods(prep: Prepared):
    """The range of spatial periods the log can show: sampled twice per period, at most twice the travel.

    At speed ``v`` the log samples the position every ``v Ts``, so a period shorter than
    ``2 v Ts`` is aliased there.  The shortest observable period is that limit at a high
    percentile (:data:`TYPICAL_SPEED_PERCENTILE`) of the moving speeds; the longest is
    :data:`LONGEST_TRAVELS` times the travel.  These are physical limits, not the band of the
    force residual: a period whose passing frequency exceeds the cut-off at most speeds is still
    seen on the slow samples, and the screening models that attenuation.

    Parameters
    ----------
    prep : Prepared

    Returns
    -------
    tuple of float
        ``(p_min, p_max)`` in m.
    """
    moving = np.asarray(prep.train) | np.asarray(prep.held)
    v_typ = float(np.percentile(np.abs(np.asarray(prep.v)[moving]), TYPICAL_SPEED_PERCENTILE))
    travel = float(np.ptp(np.asarray(prep.x)))
    return 2.0 * v_typ * prep.Ts, LONGEST_TRAVELS * travel


def observable_report(prep: Prepared) -> dict:
    """:func:`observable_periods` for a report (JSON-able).

    Parameters
    ----------
    prep : Prepared

    Returns
    -------
    dict
        ``shortest_observable_m``, ``longest_m`` and ``reason``.
    """
    p_min, p_max = observable_periods(prep)
    return {"shortest_observable_m": p_min, "longest_m": p_max,
            "reason": (f"a shorter period is sampled less than twice per period at the {TYPICAL_SPEED_PERCENTILE:g}th "
                       f"percentile of the moving speeds (2 v Ts) and is reported as unobservable; a longer one "
                       f"than {LONGEST_TRAVELS:g} travels is a constant and a slope over the log")}


def _period_grid(prep: Prepared) -> np.ndarray:
    """Periods from :func:`observable_periods`, spaced by the resolving power of the log.

    In the spatial frequency ``k = 1/P`` the objective's peak is about ``1/L`` wide, ``L`` the
    longer of the path on which period ``1/k`` passes the low-pass (the training block's path
    weighted by the filter's gain at ``|v| k``, as in the screening) and the span of positions
    (samples that see the period far apart must agree on its phase, so short periods seen only
    on a few slow passes still have peaks 1 / travel narrow).  Steps are ``1 / (GRID_PER_PEAK L)``,
    at most :data:`GRID_MAX_STEP` of ``k``, the density scaled down to :data:`GRID_MAX_POINTS`.
    """
    p_min, p_max = observable_periods(prep)
    speed = np.abs(np.asarray(prep.v)[np.asarray(prep.train)])
    counts, edges = np.histogram(speed, bins=256)
    mid = 0.5 * (edges[1:] + edges[:-1])
    path = counts * mid * prep.Ts  # path length per speed bin
    span = float(np.ptp(np.asarray(prep.x)[np.asarray(prep.train)]))

    def seen(k):  # path length on which period 1/k passes the filter
        return float(np.sum(path / (1.0 + (mid * k / prep.cutoff_hz) ** (2 * FILTER_ORDER))))

    def grid(density):
        k, ks = 1.0 / p_max, []
        while k < 1.0 / p_min:
            ks.append(k)
            k += min(1.0 / (density * max(seen(k), span)), GRID_MAX_STEP * k)
        return np.r_[ks, 1.0 / p_min]

    ks = grid(GRID_PER_PEAK)
    if ks.size > GRID_MAX_POINTS:
        ks = grid(GRID_PER_PEAK * GRID_MAX_POINTS / ks.size)
    return np.sort(1.0 / ks)


def _grid(prep: Prepared, term: str):
    """Grid of the nonlinear parameter of ``term`` (ranges from the log's own scales).

    Stribeck velocity: from the moving threshold to half the top speed.  Periods: the observable
    range (:func:`observable_periods`, spaced by :func:`_period_grid`).  Delay: 0 to 20 Ts.
    """
    speed = float(np.percentile(np.abs(prep.v), 99))
    if term == "stribeck":
        return np.geomspace(max(MOVING_FRACTION * speed, 1e-9), 0.5 * speed, 48)
    if term in ("cogging", "encoder_cyclic"):
        return _period_grid(prep)
    if term == "input_delay":
        return np.linspace(0.0, 20 * prep.Ts, 81)
    raise ValueError(f"term {term!r} has no grid")


@partial(jax.jit, static_argnames=("term", "cutoff_hz"))
def _screen(grid, arrays, kin, r, w, term, cutoff_hz):
    """Cheap score of each grid value: the drop of the weighted SSE when the base residual ``r``
    is regressed on the term's columns, filtered by the quasi-static gain of the low-pass at the
    column's instantaneous frequency (|v| / period) instead of the FFT filter.

    In single precision (four times faster; it only ranks the grid, the exact objective decides),
    on the position relative to its start: a sine and a cosine with free coefficients do not
    depend on where the phase is counted from, and the phase stays small enough for float32."""
    f32 = jnp.float32
    x, v, a = (jnp.asarray(arrays[0] - arrays[0][0], f32), jnp.asarray(arrays[1], f32), jnp.asarray(arrays[2], f32))
    kin = tuple(jnp.asarray(k, f32) for k in kin)
    r, w = jnp.asarray(r, f32), jnp.asarray(w, f32)

    def one(p):  # both terms have two columns: the 2x2 normal equations written out
        p = jnp.asarray(p, f32)
        gain = 1.0 / (1.0 + (jnp.abs(v) / (p * cutoff_hz)) ** 8)
        c1, c2 = (c * gain for c in _columns(x, v, a, term, p, kin))
        wc1, wc2 = w * c1, w * c2
        a11, a12, a22, b1, b2 = wc1 @ c1, wc1 @ c2, wc2 @ c2, wc1 @ r, wc2 @ r
        ridge = 1e-6 * (a11 + a22)
        a11, a22 = a11 + ridge, a22 + ridge
        return (a22 * b1 * b1 - 2 * a12 * b1 * b2 + a11 * b2 * b2) / (a11 * a22 - a12 * a12)

    return jax.lax.map(one, grid, batch_size=SCREEN_BATCH)


def _local_maxima(score, k):
    score = np.nan_to_num(np.asarray(score), nan=-np.inf)
    peak = np.r_[score[0] >= score[1], (score[1:-1] >= score[:-2]) & (score[1:-1] >= score[2:]), score[-1] >= score[-2]]
    idx = np.where(peak)[0]
    return idx[np.argsort(score[idx])[::-1][:k]]


def _refine(value_and_grad, p0: float, lo: float, hi: float, args, kwargs, steps: int = REFINE_STEPS,
            learning_rate: float = 2e-3) -> float:
    """Gradient descent (optax adam) on log p within [lo, hi], from p0; returns the best value seen.

    ``learning_rate`` (in log p per step) is about half the grid step, so the refinement can
    cross the grid cell the search found."""
    import optax

    opt = optax.adam(learning_rate)
    lo_z, hi_z = math.log(lo), math.log(hi)
    z = jnp.asarray(min(max(math.log(max(p0, lo)), lo_z), hi_z))
    state = opt.init(z)
    best, best_val = float(jnp.exp(z)), math.inf
    for _ in range(steps):
        val, g = value_and_grad(jnp.exp(z), *args, **kwargs)
        val, g = float(val), float(g) * float(jnp.exp(z))  # chain rule to log p
        if not (math.isfinite(val) and math.isfinite(g)):
            break
        if val < best_val:
            best_val, best = val, float(jnp.exp(z))
        upd, state = opt.update(jnp.asarray(g), state)
        z = jnp.clip(z + upd, lo_z, hi_z)
    return best


def _search(prep: Prepared, rig: ef.RigModel, terms, phi, term, base_residual, start=None) -> float:
    """Nonlinear parameter of a new ``term``: screening grid, exact check of its best maxima,
    gradient refinement of the winner (only the refinement, from ``start``, when given)."""
    arrays, w = _arrays(prep), jnp.asarray(prep.train, float)
    kin = (jnp.asarray(rig.mass, float), jnp.asarray(rig.viscous, float))
    grid = _grid(prep, term)
    fixed = dict(arrays=arrays, mass=kin[0], viscous=kin[1], force_constant=jnp.asarray(rig.force_constant, float),
                 phi=_phi(phi), w=w)
    static = dict(terms=tuple(terms), term=term, Ts=prep.Ts, cutoff_hz=prep.cutoff_hz)
    if start is not None:
        candidates = np.asarray([start])
    elif term in ("input_delay", "stribeck"):  # short grids: every point exactly
        candidates = grid
    else:
        # padded to a multiple of SCREEN_BUCKET (with its last value), so that logs of another
        # grid length reuse the compiled screening
        padded = np.r_[grid, np.full(-grid.size % SCREEN_BUCKET, grid[-1])]
        score = _screen(jnp.asarray(padded), arrays, kin, jnp.asarray(base_residual), w, term, prep.cutoff_hz)[:grid.size]
        candidates = grid[_local_maxima(score, SCREEN_TOP)]
    exact = [float(_projected(jnp.asarray(p), **fixed, **static)) for p in candidates]
    best = float(candidates[int(np.nanargmin(exact))])
    i = int(np.searchsorted(grid, best))
    spacing = math.log(grid[min(i + 1, grid.size - 1)] / grid[max(i - 1, 1)]) / 2  # log step of the grid there
    if term == "input_delay":
        lo, hi = prep.Ts / 100, float(grid[-1])
        best = max(best, prep.Ts / 10)
    else:
        lo, hi = float(grid[0]), float(grid[-1])
    return _refine(_projected_grad, best, lo, hi, (), {**fixed, **static}, learning_rate=0.5 * spacing)


def fit(prep: Prepared, rig: ef.RigModel, add: str | None = None) -> Fit:
    """Refit the model's parameters, with effect ``add`` added when given.

    Parameters
    ----------
    prep : Prepared
    rig : RigModel
        Current model; every term it contains is refitted (its nonlinear parameters kept, its
        coefficients solved again), the force constant kept.
    add : str, optional
        Effect of :data:`lae_jax.plant.effects.VOCABULARY` to add (``"mass"``: nothing to add, it is
        always in the model).

    Returns
    -------
    Fit
    """
    if add is not None and add not in ef.VOCABULARY:
        raise ValueError(f"unknown effect {add!r}; the vocabulary is {ef.VOCABULARY}")
    if add == "input_disturbance" and prep.u_law is None:
        raise ValueError("input_disturbance needs a closed-loop log: a [controller] in the model and a reference in the log")
    d = design_of(rig)
    terms = d.terms + ((add,) if add is not None and add not in d.terms and add != "mass" else ())
    phi = dict(d.phi)
    if add == "position_force" and add not in d.terms:
        phi[add] = position_range(prep)
        if "offset" not in terms:  # a slowly varying force has a mean, and P1..P4 have none
            terms = terms + ("offset",)
    w = jnp.asarray(prep.train, float)
    new = add if add in NONLINEAR and add != "input_disturbance" and add not in d.terms else None
    if new is not None:
        y, X, _ = _force_system(prep, rig, d.terms, phi)
        base_residual = y - X @ _solve(y, X, w)
        phi[new] = _search(prep, rig, terms, phi, new, base_residual)
    y, X, names = _force_system(prep, rig, terms, phi)
    beta = _solve(y, X, w)
    out = _apply(rig, names, beta, phi, terms)
    for it in range(6 if "encoder_cyclic" in terms else 0):
        # its columns carry the mass and viscous, and its argument the true position: solve again
        # with the new values (and, for a new error, search its period again from there)
        if it == 3 and new == "encoder_cyclic":
            true_x = _true_position(jnp.asarray(prep.x_measured, float), out.encoder_cyclic)
            phi[new] = _search(prep._replace(x_measured=true_x), out._replace(encoder_cyclic=ef.Periodic()), terms,
                               phi, new, None, start=phi[new])
        y, X, names = _force_system(prep, out, terms, phi)
        beta = _solve(y, X, w)
        out = _apply(out, names, beta, phi, terms)
    r = np.asarray(y - X @ beta)
    n_params = len(names) + (1 if new is not None else 0)
    if "input_disturbance" in terms:
        out, n_dist = _fit_disturbance(prep, out, search=add == "input_disturbance" and "input_disturbance" not in d.terms)
        n_params += n_dist
    r_u = _controller_residual(prep, out)
    return Fit(out, terms, r, r_u, _rmse(prep, r, r_u, "train"), _rmse(prep, r, r_u, "held"), n_params)


def _fit_disturbance(prep: Prepared, rig: ef.RigModel, search: bool):
    """The controller residual's waveform: a sine, a square (pulse) wave or harmonics, on a bias.

    With ``search`` all three are fitted (:mod:`lae_jax.diagnosis.waveform`) and a richer one kept
    only when its training error is clearly lower (ties to the simpler, by parameter count); the
    held-out block stays for the search's test.  Without it the model's waveform keeps its
    frequency (phase and duty for the square) and its linear parameters (levels; the harmonics'
    coefficients) are solved again: that many parameters are counted."""
    from lae_jax.diagnosis import waveform as wf

    t, e, train = np.asarray(prep.t, float), np.asarray(prep.u - prep.u_law, float), np.asarray(prep.train_u, bool)
    current = rig.input_disturbance
    if search:
        fits = {name: wf.fit(t, e, train, prep.Ts, name) for name in ("sine", "square", "harmonics")}
        name = wf.choose(fits, e, train)
        return rig._replace(input_disturbance=fits[name].disturbance), wf.N_PARAMS[name]
    name = "square" if float(current.square) == 1.0 else "harmonics" if ef.has_harmonics(current) else "sine"
    X = wf.columns(t, name, current)
    dist = wf.from_coefficients(name, current, wf.lstsq(X, e, train))
    return rig._replace(input_disturbance=dist), X.shape[1]
