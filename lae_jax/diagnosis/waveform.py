"""Disturbance waveforms fitted to a signal: a bias, a sine, a square (pulse) wave, or harmonics.

Each waveform is a :class:`lae_jax.plant.effects.Disturbance` (the one pytree of every shape) whose
linear parameters (bias, amplitude and, for the sine, phase; the harmonics' coefficients) are solved
by least squares for fixed nonlinear ones (frequency; the square's phase and duty), found so:

* sine: the largest peaks of the zero-padded spectrum of the signal, each refined on a local grid
  and by golden-section search of the training error;
* square: the same peaks and their sub-harmonics (a pulse train with a short duty has harmonics as
  strong as its fundamental) as starting frequencies; around each, the signal is folded at a grid
  of frequencies (epoch folding) and the best two-level step of the folded profile gives the edges
  in the cycle, the duty and the levels; then every edge of the record is located to the sample
  (a change point near its predicted time) and the period, phase and high time are solved as a
  linear programme that puts every edge inside its sampling interval (the fit then reproduces a
  noise-free pulse train to the sample);
* harmonics (a periodic wave that is neither, e.g. a sawtooth or a rectified sine: its fundamental
  and harmonics 2..5, :data:`lae_jax.plant.effects.HARMONIC_ORDERS`): the same peaks and the
  largest one's sub-harmonics (a wave's fundamental can be weaker than one of its harmonics) as
  starting frequencies, each refined on a local grid and by golden-section search of the training
  error of the whole linear fit; a lower fundamental replaces a higher one only when its RMS error
  is :data:`SIGNIFICANT_GAIN` lower (a wave at ``f`` is also harmonics 2 and 4 of ``f / 2``).

:func:`choose` picks among fits by their error on a block of samples, ties (less than
:data:`SIGNIFICANT_GAIN` lower RMS) to the simpler.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from lae_jax.plant import effects as ef

#: Waveforms, simplest first, and their parameters (bias; amplitude, frequency, phase; duty;
#: harmonics: bias, frequency and a sine/cosine pair for each of the fundamental and harmonics 2..5).
WAVEFORMS = ("bias", "sine", "square", "harmonics")
N_PARAMS = {"none": 0, "bias": 1, "sine": 4, "square": 5, "harmonics": 2 + 2 * (1 + len(ef.HARMONIC_ORDERS))}
#: A richer waveform is preferred only when its RMS error is this fraction lower.
SIGNIFICANT_GAIN = 0.1
#: An RMS error below this fraction of the signal's RMS is an exact fit: no richer waveform is
#: "better" than an exact one (on a noise-free command a sine at f and harmonic 2 of f / 2 both fit
#: to rounding, and rounding chose the second).
EXACT = 1e-4
PEAKS = 3  # spectral peaks tried as the frequency
SUBHARMONICS = (2, 3)  # further starting frequencies of the square and the harmonics: the largest peak divided by these
COARSE_BINS, FINE_BINS = 32, 128  # phase bins of the folded profile, coarse and fine stage
COARSE_SAMPLES = 4000  # the coarse fold uses about this many samples (every m-th)
GOLDEN_STEPS = 24
MIN_CYCLES = 2.0  # slower than two cycles over the block: the bias's business


class WaveformFit(NamedTuple):
    """A fitted waveform.

    Attributes
    ----------
    name : str
        ``"none"`` or a name of :data:`WAVEFORMS`.
    disturbance : lae_jax.plant.effects.Disturbance
    prediction : numpy.ndarray [T]
        The waveform at every sample.
    n_params : int
    """

    name: str
    disturbance: ef.Disturbance
    prediction: np.ndarray
    n_params: int


def evaluate(t, d: ef.Disturbance) -> np.ndarray:
    """``d`` at times ``t`` as float64 NumPy (:func:`lae_jax.plant.effects.disturbance`).

    Parameters
    ----------
    t : array [T]
    d : Disturbance

    Returns
    -------
    numpy.ndarray [T]
    """
    return np.asarray(ef.disturbance(np.asarray(t, float), jax.tree_util.tree_map(float, d)), float)


def disturbance_params(d: ef.Disturbance) -> dict:
    """A disturbance by the ``[effects.input_disturbance]`` names, as plain values.

    Parameters
    ----------
    d : Disturbance

    Returns
    -------
    dict
        ``bias``, ``amplitude``, ``frequency``, ``phase``; for a square wave also
        ``waveform = "square"`` and ``duty``; with any nonzero harmonic ``waveform = "harmonics"``
        and ``s2, c2 .. s5, c5`` (:class:`lae_jax.plant.effects.Harmonics`).
    """
    out = {k: float(getattr(d, k)) for k in ("bias", "amplitude", "frequency", "phase")}
    if float(d.square) == 1.0:
        out.update(waveform="square", duty=float(d.duty))
    elif ef.has_harmonics(d):
        out.update(waveform="harmonics", **{k: float(c) for k, c in zip(ef.Harmonics._fields, d.harmonics)})
    return out


def columns(t, name: str, d: ef.Disturbance) -> np.ndarray:
    """Columns of the linear parameters of waveform ``name`` at the nonlinear ones of ``d``.

    Parameters
    ----------
    t : array [T]
    name : {"bias", "sine", "square", "harmonics"}
    d : Disturbance
        Gives the frequency (and the square's phase and duty).

    Returns
    -------
    numpy.ndarray [T, p]
        bias: ``[1]``; sine: ``[1, sin(2 pi f t), cos(2 pi f t)]``; square: ``[1, s(t)]``;
        harmonics: ``[1, sin(2 pi k f t), cos(2 pi k f t)]`` for k = 1 and
        :data:`lae_jax.plant.effects.HARMONIC_ORDERS`, in that order.
    """
    t = np.asarray(t, float)
    one = np.ones_like(t)
    if name == "bias":
        return one[:, None]
    if name == "sine":
        arg = 2 * math.pi * float(d.frequency) * t
        return np.stack([one, np.sin(arg), np.cos(arg)], 1)
    if name == "square":
        return np.stack([one, _square(t, float(d.frequency), float(d.phase), float(d.duty))], 1)
    if name == "harmonics":
        arg = 2 * math.pi * float(d.frequency) * t
        return np.stack([one, *(g(k * arg) for k in (1, *ef.HARMONIC_ORDERS) for g in (np.sin, np.cos))], 1)
    raise ValueError(f"name must be one of {WAVEFORMS}, got {name!r}")


def from_coefficients(name: str, d: ef.Disturbance, coef) -> ef.Disturbance:
    """The disturbance whose linear parameters are the least-squares coefficients of :func:`columns`.

    Parameters
    ----------
    name : {"bias", "sine", "square", "harmonics"}
    d : Disturbance
        The nonlinear parameters.
    coef : array [p]

    Returns
    -------
    Disturbance
    """
    coef = [float(c) for c in coef]
    if name == "bias":
        return ef.Disturbance(coef[0], 0.0, float(d.frequency), 0.0)
    if name in ("sine", "harmonics"):  # A sin(th + ph) = (A cos ph) sin th + (A sin ph) cos th
        return ef.Disturbance(coef[0], math.hypot(coef[1], coef[2]), float(d.frequency), math.atan2(coef[2], coef[1]),
                              harmonics=ef.Harmonics(*coef[3:]))
    if coef[1] >= 0:
        return ef.Disturbance(coef[0], coef[1], float(d.frequency), float(d.phase), 1.0, float(d.duty))
    # an inverted pulse train is the one high over the rest of the period
    phase = math.remainder(float(d.phase) + 2 * math.pi * float(d.duty), 2 * math.pi)
    return ef.Disturbance(coef[0], -coef[1], float(d.frequency), phase, 1.0, 1.0 - float(d.duty))


def lstsq(X, y, w):
    """Least squares of ``y`` on the columns of ``X`` over the samples where ``w`` (column-scaled).

    Parameters
    ----------
    X : array [T, p]
    y : array [T]
    w : array [T] of bool

    Returns
    -------
    numpy.ndarray [p]
    """
    Xw, yw = X[w], y[w]
    scale = np.sqrt(np.mean(Xw * Xw, axis=0)) + 1e-300
    coef, *_ = np.linalg.lstsq(Xw / scale, yw, rcond=None)
    return coef / scale


def _square(t, f, phase, duty):
    return np.where(np.mod(f * t + phase / (2 * math.pi), 1.0) < duty, 1.0, -1.0)


def _mse(r, w):
    return float(np.mean(r[w] ** 2))


def fit(t, r, w, Ts: float, name: str) -> WaveformFit:
    """Fit waveform ``name`` to ``r`` on the samples ``w``.

    Parameters
    ----------
    t, r : array [T]
        Times (s) and the signal.
    w : array [T] of bool
        Samples the fit uses.
    Ts : float
        Sampling period in s.
    name : {"bias", "sine", "square", "harmonics"}

    Returns
    -------
    WaveformFit
    """
    t, r, w = np.asarray(t, float), np.asarray(r, float), np.asarray(w, bool)
    if w.sum() < 10:
        raise ValueError(f"a waveform fit needs at least 10 samples, got {int(w.sum())}")
    if name == "bias":
        d = ef.Disturbance(float(np.mean(r[w])))
    elif name == "sine":
        d = _fit_sine(t, r, w, Ts)
    elif name == "square":
        d = _fit_square(t, r, w, Ts)
    elif name == "harmonics":
        d = _fit_harmonics(t, r, w, Ts)
    else:
        raise ValueError(f"name must be one of {WAVEFORMS}, got {name!r}")
    return WaveformFit(name, d, evaluate(t, d), N_PARAMS[name])


def fit_all(t, r, w, Ts: float, names=WAVEFORMS) -> dict:
    """Every waveform of ``names`` fitted to ``r`` (see :func:`fit`), and ``"none"``.

    Parameters
    ----------
    t, r, w, Ts
        As in :func:`fit`.
    names : tuple of str

    Returns
    -------
    dict
        ``{name: WaveformFit}``, ``"none"`` first (a zero prediction).
    """
    out = {"none": WaveformFit("none", ef.Disturbance(), np.zeros(np.shape(r)), 0)}
    out.update({name: fit(t, r, w, Ts, name) for name in names})
    return out


def choose(fits: dict, r, mask, floor: float = 0.0) -> str:
    """The fit with the lowest RMS error on ``mask``, ties to the simpler.

    Fits are taken simplest first; one replaces the best so far when its RMS error is at least
    :data:`SIGNIFICANT_GAIN` lower and the best so far lies above ``floor`` (and above
    :data:`EXACT` times the signal's RMS).

    Parameters
    ----------
    fits : dict
        ``{name: WaveformFit}``.
    r : array [T]
        The signal the fits model.
    mask : array [T] of bool
        Samples that judge (a held-out block).
    floor : float
        RMS error below which nothing is significantly better.

    Returns
    -------
    str
    """
    r, mask = np.asarray(r, float), np.asarray(mask, bool)
    err = {n: math.sqrt(_mse(r - f.prediction, mask)) for n, f in fits.items()}
    floor = max(floor, EXACT * math.sqrt(_mse(r, mask)))
    order = sorted(fits, key=lambda n: fits[n].n_params)
    best = order[0]
    for name in order[1:]:
        if err[best] > floor and err[name] < (1 - SIGNIFICANT_GAIN) * err[best]:
            best = name
    return best


# -- frequencies ------------------------------------------------------------------------------


def _span(t, w):
    tw = t[w]
    return float(tw[-1] - tw[0])


def _peaks(t, r, w, Ts, k=PEAKS):
    """The ``k`` largest local maxima of the zero-padded amplitude spectrum of ``r`` on ``w``."""
    seg = np.where(w, r - np.mean(r[w]), 0.0)
    n = 4 * len(seg)
    spectrum = np.abs(np.fft.rfft(seg, n=n))
    freqs = np.fft.rfftfreq(n, Ts)
    spectrum[(freqs < MIN_CYCLES / _span(t, w)) | (freqs > 0.25 / Ts)] = 0.0
    peak = np.r_[False, (spectrum[1:-1] > spectrum[:-2]) & (spectrum[1:-1] >= spectrum[2:]), False]
    idx = np.where(peak)[0]
    idx = idx[np.argsort(spectrum[idx])[::-1][:k]]
    return [float(freqs[i]) for i in idx] or [MIN_CYCLES / _span(t, w)]


def _sine_mse(f, t, r, w):
    X = columns(t, "sine", ef.Disturbance(frequency=f))
    return _mse(r - X @ lstsq(X, r, w), w)


def _golden(fun, lo, hi, steps=GOLDEN_STEPS):
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(steps):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = fun(d)
    return (c, fc) if fc < fd else (d, fd)


def _fit_sine(t, r, w, Ts):
    span = _span(t, w)
    best = (math.inf, None)
    for f0 in _peaks(t, r, w, Ts):
        grid = np.linspace(max(f0 - 1 / span, MIN_CYCLES / span), f0 + 1 / span, 21)
        errs = [_sine_mse(f, t, r, w) for f in grid]
        i = int(np.argmin(errs))
        f, e = _golden(lambda z: _sine_mse(z, t, r, w), grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)])
        if e < best[0]:
            best = (e, f)
    d = ef.Disturbance(frequency=best[1])
    return from_coefficients("sine", d, lstsq(columns(t, "sine", d), r, w))


# -- harmonics --------------------------------------------------------------------------------


def _harmonics_mse(f, t, r):
    """Training MSE of the linear harmonic fit at ``f``: the columns of :func:`columns` (as rows)
    from powers of ``exp(2 pi i f t)`` and the normal equations (unit-scale sinusoids over two or
    more cycles are well conditioned), since the search solves this many times."""
    z = np.exp(2j * math.pi * f * t)
    powers = [z]
    for _ in ef.HARMONIC_ORDERS:
        powers.append(powers[-1] * z)
    P = np.stack(powers)
    X = np.empty((1 + 2 * len(powers), t.size))
    X[0], X[1::2], X[2::2] = 1.0, P.imag, P.real
    coef, *_ = np.linalg.lstsq(X @ X.T, X @ r, rcond=None)
    return float(np.mean((r - coef @ X) ** 2))


def _fit_harmonics(t, r, w, Ts):
    tw, rw = t[w], r[w]
    span = _span(t, w)
    lowest = MIN_CYCLES / span
    peaks = _peaks(t, r, w, Ts)
    starts = []
    for f0 in sorted({*peaks, *(peaks[0] / m for m in SUBHARMONICS if peaks[0] / m >= lowest)}, reverse=True):
        if all(abs(f0 - s) > 0.5 / span for s in starts):  # the local grid below covers +- 1 / span
            starts.append(f0)
    found = []
    for f0 in starts:
        grid = np.linspace(max(f0 - 1 / span, lowest), f0 + 1 / span, 21)
        errs = [_harmonics_mse(f, tw, rw) for f in grid]
        i = int(np.argmin(errs))
        found.append(_golden(lambda z: _harmonics_mse(z, tw, rw), grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]))
    # highest start first: a wave at f is also harmonics 2 and 4 of f / 2, so a lower fundamental
    # replaces a higher one only when it fits clearly better
    f, e = found[0]
    exact = EXACT ** 2 * float(np.mean(rw ** 2))
    for f_k, e_k in found[1:]:
        if e > exact and e_k < (1 - SIGNIFICANT_GAIN) ** 2 * e:
            f, e = f_k, e_k
    d = ef.Disturbance(frequency=f)
    return from_coefficients("harmonics", d, lstsq(columns(t, "harmonics", d), r, w))


# -- the square wave --------------------------------------------------------------------------


def _fold(freqs, t, r, n_bins):
    """Sums and counts of ``r`` per phase bin of each frequency: ``[F, n_bins]`` each."""
    out_s, out_c = [], []
    for chunk in np.array_split(freqs, max(1, len(freqs) // 32)):
        bins = np.floor(np.mod(chunk[:, None] * t[None, :], 1.0) * n_bins).astype(np.int64)
        bins = np.minimum(bins, n_bins - 1) + n_bins * np.arange(len(chunk))[:, None]
        size = n_bins * len(chunk)
        out_s.append(np.bincount(bins.ravel(), np.broadcast_to(r, bins.shape).ravel(), size).reshape(len(chunk), n_bins))
        out_c.append(np.bincount(bins.ravel(), minlength=size).reshape(len(chunk), n_bins).astype(float))
    return np.concatenate(out_s), np.concatenate(out_c)


def _best_step(sums, counts):
    """Best circular two-level split of each folded profile.

    Returns the explained sum of squares (between the two levels), the first high bin and the
    number of high bins, each ``[F]``: the high level is the one with the larger mean.
    """
    F, n = sums.shape
    cs = np.concatenate([np.zeros((F, 1)), np.cumsum(np.concatenate([sums, sums], 1), 1)], 1)
    cc = np.concatenate([np.zeros((F, 1)), np.cumsum(np.concatenate([counts, counts], 1), 1)], 1)
    i = np.arange(n)[:, None]
    L = np.arange(1, n)[None, :]
    s_h = cs[:, i + L] - cs[:, i]
    n_h = cc[:, i + L] - cc[:, i]
    s_tot, n_tot = cs[:, n][:, None, None], cc[:, n][:, None, None]
    s_l, n_l = s_tot - s_h, n_tot - n_h
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where((n_h > 0) & (n_l > 0), s_h ** 2 / n_h + s_l ** 2 / n_l - s_tot ** 2 / n_tot, -np.inf)
        score = np.where(s_h / n_h > s_l / n_l, score, -np.inf)  # the high level is the higher one
    flat = score.reshape(F, -1)
    k = np.argmax(flat, axis=1)
    return flat[np.arange(F), k], k // (n - 1), k % (n - 1) + 1


def _fold_search(freqs, t, r, n_bins):
    sums, counts = _fold(freqs, t, r, n_bins)
    score, start, width = _best_step(sums, counts)
    j = int(np.argmax(score))
    f = float(freqs[j])
    # the rising edge at cycle position start/n_bins: frac(f t + phase / 2 pi) = 0 there
    return float(score[j]), ef.Disturbance(0.0, 1.0, f, -2 * math.pi * start[j] / n_bins, 1.0, width[j] / n_bins)


def _square_mse(d, t, r, w):
    X = columns(t, "square", d)
    return _mse(r - X @ lstsq(X, r, w), w)


def _fit_square(t, r, w, Ts):
    tw, rw = t[w], r[w]
    span = _span(t, w)
    peaks = _peaks(t, r, w, Ts)
    starts = sorted({*peaks, *(peaks[0] / m for m in SUBHARMONICS if peaks[0] / m >= MIN_CYCLES / span)})
    stride = max(1, tw.size // COARSE_SAMPLES)
    best = None
    for f0 in starts:  # coarse: drift over the block below a quarter of a bin at the best grid point
        step = 1 / (2 * COARSE_BINS * span)
        grid = np.arange(max(f0 - 1 / span, MIN_CYCLES / span), f0 + 1 / span, step)
        found = _fold_search(grid, tw[::stride], rw[::stride], COARSE_BINS)
        if best is None or found[0] > best[0]:  # a signal without two levels scores -inf everywhere
            best = found
    f_c = float(best[1].frequency)
    step = 1 / (2 * COARSE_BINS * span)
    fine = np.linspace(f_c - 2 * step, f_c + 2 * step, 8 * FINE_BINS // COARSE_BINS + 1)
    d = _fold_search(fine, tw, rw, FINE_BINS)[1]
    candidates = [d]
    edged = _edges(t, r, w, Ts, d)
    if edged is not None:
        candidates.append(edged)
    d = min(candidates, key=lambda c: _square_mse(c, t, r, w))
    return from_coefficients("square", d, lstsq(columns(t, "square", d), r, w))


def _change_point(seg, before, after):
    """Index of the first sample of the new level in ``seg`` (at least 1, at most len - 1)."""
    gain = (seg - before) ** 2 - (seg - after) ** 2  # what a sample saves by being on the new level
    tail = np.cumsum(gain[::-1])[::-1]  # saving when the change is at each index
    return 1 + int(np.argmax(tail[1:]))


def _edges(t, r, w, Ts, d):
    """Period, phase and duty that place every located edge of the record inside its sampling
    interval (a linear programme: the largest margin), or None when too few edges are seen."""
    from scipy.optimize import linprog

    f, D = float(d.frequency), float(d.duty)
    X = columns(t, "square", d)
    b, a = lstsq(X, r, w)
    hi, lo = b + abs(a), b - abs(a)
    c = np.mod(-float(d.phase) / (2 * math.pi), 1.0)  # cycle position of the rising edge
    half = int(min(max(6, math.ceil(4 / (FINE_BINS * f * Ts))), math.floor(0.45 * min(D, 1 - D) / (f * Ts))))
    if half < 2:
        return None
    n_lo, n_hi = math.floor(f * t[0] - c) - 1, math.ceil(f * t[-1] - c) + 1
    rows, t0 = [], float(t[0])
    for n in range(n_lo, n_hi + 1):
        for rising, offset in ((True, 0.0), (False, D)):
            tau = (n + c + offset) / f
            k = int(round((tau - t0) / Ts))
            if k - half < 1 or k + half >= len(t) or not w[k - half:k + half + 1].all():
                continue
            seg = r[k - half:k + half + 1]
            j = k - half + _change_point(seg, *((lo, hi) if rising else (hi, lo)))
            rows.append((n, rising, float(t[j - 1]), float(t[j])))
    if sum(1 for row in rows if row[1]) < 2 or sum(1 for row in rows if not row[1]) < 2:
        return None
    n_mid = int(np.median([row[0] for row in rows]))
    # unknowns z = (rising time of cycle n_mid, period, high time, margin): each edge time lies in (a, b]
    A, ub = [], []
    for n, rising, lo_t, hi_t in rows:
        coef = [1.0, float(n - n_mid), 0.0 if rising else 1.0]
        A.append([-x for x in coef] + [1.0])
        ub.append(-lo_t)
        A.append(coef + [1.0])
        ub.append(hi_t)
    P0 = 1 / f
    bounds = [(None, None), (0.5 * P0, 2 * P0), (Ts, P0 - Ts), (None, Ts)]
    res = linprog([0, 0, 0, -1], A_ub=np.asarray(A), b_ub=np.asarray(ub), bounds=bounds, method="highs")
    if not res.success:
        return None
    t_rise, P, high, _ = res.x
    return ef.Disturbance(0.0, 1.0, 1 / P, math.remainder(-2 * math.pi * (t_rise / P - n_mid), 2 * math.pi), 1.0,
                          high / P)
