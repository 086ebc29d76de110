"""Plain-numpy reference implementation (the oracle the JAX kernels are tested against).

Everything here is float64, written as per-sample Python loops from the contract in DESIGN.md
section 4 and the conventions of :mod:`lae_jax.readings`.  It is slow on purpose: each step is
meant to be checked by eye against Lee & Song, "Acceleration Estimator for Low-Velocity and
Low-Acceleration Regions Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics 6(1):58-64,
2001.

Pipeline: :func:`find_edges` -> :func:`read_encoder` -> :func:`mt_velocity` -> :func:`nd` and
:func:`lae` -> :func:`combined`; :func:`open_loop` chains them.
"""
from __future__ import annotations

import math

import numpy as np

from .readings import EncoderReadings, MTVelocity

__all__ = [
    "hermite",
    "find_edges",
    "read_encoder",
    "mt_velocity",
    "nd",
    "lae",
    "combined",
    "open_loop",
]

#: Bisection stops when the bracket of an edge time is at most this long (seconds).
EDGE_TIME_TOL = 1e-13
#: Default fine-grid spacing inside a sub-step, as a fraction of the clock period.
GRID_PER_TICK = 16


def hermite(x0, v0, x1, v1, h, s):
    """Cubic Hermite position inside one sub-step.

    Parameters
    ----------
    x0, v0 : float
        Position (m) and velocity (m/s) at the start of the sub-step.
    x1, v1 : float
        Position and velocity at its end.
    h : float
        Sub-step length in seconds.
    s : float or array
        Normalised time in ``[0, 1]``.

    Returns
    -------
    float or array
        Position in metres; exactly ``x0`` at ``s = 0``.  Written as ``x0 + (x1 - x0)*h01 + ...``
        (using ``h00 = 1 - h01``) so that a stationary sub-step evaluates to exactly ``x0``.
    """
    s = np.asarray(s, dtype=np.float64)
    h01 = s * s * (3.0 - 2.0 * s)
    h10 = s * (1.0 - s) * (1.0 - s)
    h11 = s * s * (s - 1.0)
    return x0 + (x1 - x0) * h01 + h * (v0 * h10 + v1 * h11)


def _check_motion(x, v, spec):
    x = np.asarray(x, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if x.ndim != 1 or x.shape != v.shape:
        raise ValueError(f"x and v must be 1-D arrays of equal length, got {x.shape} and {v.shape}")
    S = spec.substeps
    if x.size < S + 1 or (x.size - 1) % S:
        raise ValueError(
            f"x must have K*substeps + 1 samples (substeps = {S}, K >= 1), got {x.size}"
        )
    return x, v, (x.size - 1) // S


def find_edges(x, v, spec, offset=0.0, grid_s=None):
    """All count changes (edges) of the encoder, in time order.

    Parameters
    ----------
    x, v : array [K*substeps + 1]
        Position (m) and velocity (m/s) on the sub-step grid ``t_j = j*h``, ``h = Ts/substeps``.
    spec : EncoderSpec
        Encoder, clock and sub-step configuration.
    offset : float, optional
        Position offset (m): the count is ``floor((x + offset)/R)``.
    grid_s : float, optional
        Fine-grid spacing in seconds used to detect crossings inside each sub-step; defaults to
        ``clock_period/16``.  The grid actually used is the finest uniform one with spacing
        ``<= grid_s`` that contains both ends of the sub-step.

    Returns
    -------
    times : float64 array [E]
        Edge times in seconds (the right end of the final bisection bracket, i.e. a time at which
        the new count already holds; within 1e-13 s of the true crossing).
    counts_after : float64 array [E]
        Count right after each edge (whole numbers).

    Notes
    -----
    In each sub-step the Hermite is evaluated on the fine grid; every change of the count between
    consecutive grid points gives one edge per boundary crossed (several when the count jumps by
    several), each refined separately by bisection.  Excursions across a boundary and back that
    fall between two grid points are not seen.  Sub-steps whose Bezier convex hull (control points
    ``x0, x0 + h*v0/3, x1 - h*v1/3, x1``) lies within one count are skipped: the cubic cannot
    leave its hull, so they contain no edge.
    """
    x, v, K = _check_motion(x, v, spec)
    R = spec.resolution
    h = spec.substep_period
    if grid_s is None:
        grid_s = spec.clock_period / GRID_PER_TICK
    if not grid_s > 0:
        raise ValueError(f"grid_s must be > 0 s, got {grid_s!r}")
    M = max(1, int(math.ceil(h / grid_s - 1e-9)))
    s_grid = np.arange(M + 1, dtype=np.float64) / M

    def count_of(pos):
        return np.floor((pos + offset) / R)

    times, counts_after = [], []
    for j in range(K * spec.substeps):
        x0, v0, x1, v1 = x[j], v[j], x[j + 1], v[j + 1]
        hull = (x0, x0 + h * v0 / 3.0, x1 - h * v1 / 3.0, x1)
        if count_of(min(hull)) == count_of(max(hull)):
            continue
        pos = hermite(x0, v0, x1, v1, h, s_grid)
        pos[0], pos[-1] = x0, x1  # the grid ends are the given samples, exactly
        n = count_of(pos)
        for i in np.nonzero(n[1:] != n[:-1])[0]:
            na, nb = int(n[i]), int(n[i + 1])
            up = nb > na
            boundaries = range(na + 1, nb + 1) if up else range(na, nb, -1)
            for b in boundaries:
                # predicate "the new count holds at s": count >= b going up, count < b going down
                def crossed(s, b=b, up=up):
                    c = count_of(hermite(x0, v0, x1, v1, h, s))
                    return c >= b if up else c < b

                lo, hi = s_grid[i], s_grid[i + 1]
                while (hi - lo) * h > EDGE_TIME_TOL:
                    mid = 0.5 * (lo + hi)
                    if crossed(mid):
                        hi = mid
                    else:
                        lo = mid
                times.append((j + hi) * h)
                counts_after.append(float(b if up else b - 1))
    return np.asarray(times, dtype=np.float64), np.asarray(counts_after, dtype=np.float64)


def read_encoder(x, v, spec, offset=0.0):
    """Counter and capture-unit readings, one row per sampling period.

    Parameters
    ----------
    x, v : array [K*substeps + 1]
        Motion on the sub-step grid (see :func:`find_edges`).
    spec : EncoderSpec
        Encoder configuration.
    offset : float, optional
        Position offset in metres.

    Returns
    -------
    EncoderReadings
        ``counts[k] = floor((x[k*substeps] + offset)/R)``; for the first edge of period ``k``:
        ``has_edge[k]``, ``edge_tick[k] = floor(t_e/clock_period) + 1 - k*N`` in ``[1, N]``
        (0 without edge) and ``edge_count[k]`` (``counts[k]`` without edge).  All float64 except
        ``has_edge`` (bool).

    Notes
    -----
    An edge belongs to the period that its latched tick ``L = floor(t_e/clock_period) + 1`` falls
    in, ``k = (L - 1) // N``; this is ``t_e in [t_k, t_{k+1})`` except for edges within rounding
    of a sampling instant, where it keeps ``edge_tick`` in ``[1, N]`` by construction.
    """
    x, v, K = _check_motion(x, v, spec)
    R, S, N, c = spec.resolution, spec.substeps, spec.ticks_per_period, spec.clock_period
    times, after = find_edges(x, v, spec, offset)

    counts = np.zeros(K)
    has_edge = np.zeros(K, dtype=bool)
    edge_tick = np.zeros(K)
    edge_count = np.zeros(K)
    for k in range(K):
        counts[k] = math.floor((x[k * S] + offset) / R)
        edge_count[k] = counts[k]
    for t_e, n_after in zip(times, after):
        L = math.floor(t_e / c) + 1
        k = (L - 1) // N
        if 0 <= k < K and not has_edge[k]:
            has_edge[k] = True
            edge_tick[k] = L - k * N
            edge_count[k] = n_after
    return EncoderReadings(counts, has_edge, edge_tick, edge_count)


def mt_velocity(readings, spec, stale_bound=False):
    """Synchronous M/T velocity (Ohmae; paper Fig. 2) as seen at each sampling instant.

    Parameters
    ----------
    readings : EncoderReadings
        Output of :func:`read_encoder` (or of a kernel; converted to float64).
    spec : EncoderSpec
        Encoder configuration.
    stale_bound : bool, optional
        Cap ``|v|`` at ``R/(open_ticks*clock_period)`` while the open window is longer than the
        latest published one.

    Returns
    -------
    MTVelocity
        float64 arrays of length K (``published`` is bool).

    Notes
    -----
    At step ``k`` the outputs visible at ``t_k`` are recorded first, then the first edge of period
    ``k`` (if any) closes the open window (publishing at ``t_{k+1}``) and opens the next one.
    ``dv`` at a publication is measured against the value visible at ``t_k`` (capped if the stale
    bound was active).
    """
    has_edge = np.asarray(readings.has_edge).astype(bool)
    edge_tick = np.rint(np.asarray(readings.edge_tick, dtype=np.float64)).astype(np.int64)
    edge_count = np.rint(np.asarray(readings.edge_count, dtype=np.float64)).astype(np.int64)
    K = has_edge.shape[0]
    R, N, c = spec.resolution, spec.ticks_per_period, spec.clock_period

    out_v, out_dv = np.zeros(K), np.zeros(K)
    out_pub = np.zeros(K, dtype=bool)
    out_wt, out_pulses, out_open = np.zeros(K), np.zeros(K), np.zeros(K)

    window_open, k_o, off_o, n_o = False, 0, 0, 0
    v_pub, dv_pub, wt_pub, pulses_pub, n_pub = 0.0, 0.0, 0, 0, 0
    pending = False
    for k in range(K):
        # outputs visible at t_k
        open_ticks = k * N - (k_o * N + off_o) if window_open else 0
        v_vis = v_pub
        if stale_bound and window_open and n_pub > 0 and open_ticks > wt_pub:
            v_vis = math.copysign(min(abs(v_pub), R / (open_ticks * c)), v_pub)
        out_v[k], out_dv[k], out_pub[k] = v_vis, dv_pub, pending
        out_wt[k], out_pulses[k], out_open[k] = wt_pub, pulses_pub, open_ticks
        pending = False
        # period k's first edge closes the open window and opens the next one
        if has_edge[k]:
            if window_open:
                ticks = (k - k_o) * N + edge_tick[k] - off_o
                pulses = edge_count[k] - n_o
                v_new = pulses * R / (ticks * c)
                dv_pub = v_new - v_vis
                v_pub, wt_pub, pulses_pub = v_new, int(ticks), int(pulses)
                n_pub += 1
                pending = True
            window_open, k_o, off_o, n_o = True, k, int(edge_tick[k]), int(edge_count[k])
    return MTVelocity(out_v, out_dv, out_pub, out_wt, out_pulses, out_open)


def nd(mt, spec, use_window=False):
    """Numerical differentiation of the M/T velocity (paper eq. 5).

    Parameters
    ----------
    mt : MTVelocity
        Output of :func:`mt_velocity`.
    spec : EncoderSpec
        Encoder configuration (Ts, clock period).
    use_window : bool, optional
        Divide by the latest window length ``window_ticks*clock_period`` instead of Ts
        (0 where no window has been published).

    Returns
    -------
    float64 array [K]
        Acceleration in m/s^2, held between publications.
    """
    dv = np.asarray(mt.dv, dtype=np.float64)
    wt = np.asarray(mt.window_ticks, dtype=np.float64)
    a = np.zeros(dv.shape[0])
    for k in range(dv.shape[0]):
        if not use_window:
            a[k] = dv[k] / spec.Ts
        elif wt[k] != 0:
            a[k] = dv[k] / (wt[k] * spec.clock_period)
    return a


def lae(counts, KD1, KD2, spec):
    """Discrete low-acceleration estimator, the contract form of DESIGN.md section 4.

    Parameters
    ----------
    counts : array [K]
        Counts at the sampling instants; the position is ``x(k) = R*counts[k]``.
    KD1 : float
        Position gain in 1/s^2.
    KD2 : float
        Velocity gain in 1/s.
    spec : EncoderSpec
        Encoder configuration (R, Ts).

    Returns
    -------
    a_e, x1, x2 : float64 arrays [K]
        Estimated acceleration (m/s^2), position (m) and velocity (m/s) states at ``k``, before
        the update ``x1(k+1) = x1 + Ts*x2 + Ts^2/2*a_e``, ``x2(k+1) = x2 + Ts*a_e``.
    """
    x = spec.resolution * np.asarray(counts, dtype=np.float64)
    K, Ts = x.shape[0], spec.Ts
    a_e, x1, x2 = np.zeros(K), np.zeros(K), np.zeros(K)
    s1, s2 = (x[0] if K else 0.0), 0.0
    for k in range(K):
        a = KD1 * (x[k] - s1) - KD2 * s2
        a_e[k], x1[k], x2[k] = a, s1, s2
        s1, s2 = s1 + Ts * s2 + Ts * Ts / 2.0 * a, s2 + Ts * a
    return a_e, x1, x2


def combined(v, dv, a_nd, a_lae, vmin, C, hysteresis=0.0):
    """Combined estimator: LAE in the low-velocity / low-acceleration regions, else ND.

    Parameters
    ----------
    v, dv : array [K]
        M/T velocity and its change at the latest publication (m/s).
    a_nd, a_lae : array [K]
        ND and LAE accelerations (m/s^2).
    vmin : float
        Condition 1 threshold: ``|v| < vmin``.
    C : float
        Condition 2 threshold: ``|dv| < C*|v|``.
    hysteresis : float, optional
        Relative hysteresis ``h >= 0``.  With ``h > 0`` a mode starts in LAE, goes ND -> LAE
        when either condition holds and LAE -> ND only when ``|v| >= vmin*(1+h)`` and
        ``|dv| >= C*(1+h)*|v|``.  ``h = 0`` gives the same result as the plain rule.

    Returns
    -------
    a : float64 array [K]
        Chosen acceleration.
    use_lae : bool array [K]
        Where the LAE was chosen.
    """
    v, dv = np.asarray(v, dtype=np.float64), np.asarray(dv, dtype=np.float64)
    a_nd, a_lae = np.asarray(a_nd, dtype=np.float64), np.asarray(a_lae, dtype=np.float64)
    if not hysteresis >= 0:
        raise ValueError(f"hysteresis must be >= 0, got {hysteresis!r}")
    K = v.shape[0]
    a, use_lae = np.zeros(K), np.zeros(K, dtype=bool)
    mode_lae = True
    for k in range(K):
        cond = abs(v[k]) < vmin or abs(dv[k]) < C * abs(v[k])
        if hysteresis == 0:
            mode_lae = cond
        elif not mode_lae and cond:
            mode_lae = True
        elif mode_lae:
            g = 1.0 + hysteresis
            if abs(v[k]) >= vmin * g and abs(dv[k]) >= C * g * abs(v[k]):
                mode_lae = False
        use_lae[k] = mode_lae
        a[k] = a_lae[k] if mode_lae else a_nd[k]
    return a, use_lae


def open_loop(x, v, spec, KD1, KD2, vmin, C, offset=0.0, stale_bound=False, hysteresis=0.0):
    """Run encoder -> M/T -> ND and LAE -> combined on a given motion.

    Parameters
    ----------
    x, v : array [K*substeps + 1]
        Motion on the sub-step grid.
    spec : EncoderSpec
        Encoder configuration.
    KD1, KD2 : float
        LAE gains (1/s^2, 1/s).
    vmin, C : float
        Switching thresholds of :func:`combined`.
    offset : float, optional
        Encoder position offset in metres.
    stale_bound : bool, optional
        Passed to :func:`mt_velocity`.
    hysteresis : float, optional
        Passed to :func:`combined`.

    Returns
    -------
    dict of arrays [K]
        Keys ``counts``, ``v_mt``, ``dv``, ``published``, ``window_ticks``, ``pulses``, ``a_nd``,
        ``a_lae``, ``a_combined``, ``use_lae``.
    """
    rd = read_encoder(x, v, spec, offset)
    mt = mt_velocity(rd, spec, stale_bound)
    a_nd = nd(mt, spec)
    a_lae, _, _ = lae(rd.counts, KD1, KD2, spec)
    a_comb, use_lae = combined(mt.v, mt.dv, a_nd, a_lae, vmin, C, hysteresis)
    return {
        "counts": rd.counts,
        "v_mt": mt.v,
        "dv": mt.dv,
        "published": mt.published,
        "window_ticks": mt.window_ticks,
        "pulses": mt.pulses,
        "a_nd": a_nd,
        "a_lae": a_lae,
        "a_combined": a_comb,
        "use_lae": use_lae,
    }
