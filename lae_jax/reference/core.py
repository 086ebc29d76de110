"""Plain-numpy reference implementation (the oracle the JAX kernels are tested against).

Everything here is float64, written as per-sample Python loops from the contract in docs/design.md
section 4 and the conventions of :mod:`lae_jax.encoder.readings`.  It is slow on purpose: each step is
meant to be checked by eye against Lee & Song, "Acceleration Estimator for Low-Velocity and
Low-Acceleration Regions Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics 6(1):58-64,
2001.

Pipeline: :func:`find_edges` -> :func:`read_encoder` -> :func:`mt_velocity` -> :func:`nd` and
:func:`lae` -> :func:`combined`; :func:`open_loop` chains them.

Closed velocity loop (paper Sec. IV, eq. 13): :func:`closed_loop` runs, per sampling period, the
same measurement and estimator steps (as per-step state machines with the semantics above), the
PI + acceleration-feedback controller with clamping anti-windup (or the PD position law, on the
M/T velocity or a difference of the measured positions), and the plant
(:func:`plant_period`: amplifier, motor force, cogging, :func:`friction_step`) on the sub-step
grid, whose path feeds the encoder.
"""
from __future__ import annotations

import math

import numpy as np

from lae_jax.encoder.readings import EncoderReadings, MTVelocity

__all__ = [
    "hermite",
    "find_edges",
    "read_encoder",
    "mt_velocity",
    "nd",
    "lae",
    "combined",
    "open_loop",
    "stribeck",
    "friction_step",
    "plant_period",
    "closed_loop",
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
    return _substep_edges(x, v, spec, offset, grid_s, 0, False)


def _substep_edges(x, v, spec, offset, grid_s, j_start, first_only):
    """Edges of the path on sub-steps ``j_start ..``: the body of :func:`find_edges`.

    ``x, v`` hold ``J + 1`` samples (any ``J >= 1``), sample ``i`` at ``t = (j_start + i)*h``;
    edge times are ``(j_start + j + s)*h`` exactly as :func:`find_edges` computes them on the
    whole path.  With ``first_only`` the search stops at the first edge (the first entry of the
    full list).
    """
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
    for j in range(x.shape[0] - 1):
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
                times.append((j_start + j + hi) * h)
                counts_after.append(float(b if up else b - 1))
                if first_only:
                    return (np.asarray(times, dtype=np.float64),
                            np.asarray(counts_after, dtype=np.float64))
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
        latest published one and no edge came during the whole last period.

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

    out_v, out_dv = np.zeros(K), np.zeros(K)
    out_pub = np.zeros(K, dtype=bool)
    out_wt, out_pulses, out_open = np.zeros(K), np.zeros(K), np.zeros(K)

    machine = _MTMachine(spec, stale_bound)
    for k in range(K):
        # outputs visible at t_k, then period k's first edge
        out_v[k], out_dv[k], out_pub[k], out_wt[k], out_pulses[k], out_open[k] = machine.visible(k)
        if has_edge[k]:
            machine.edge(k, int(edge_tick[k]), int(edge_count[k]))
    return MTVelocity(out_v, out_dv, out_pub, out_wt, out_pulses, out_open)


class _MTMachine:
    """Per-step state of the synchronous M/T counter (the loop body of :func:`mt_velocity`).

    Call :meth:`visible` at ``t_k`` first, then :meth:`edge` with the first edge of period ``k``
    (if it has one).  ``dv`` of a publication is measured against the value returned by the
    latest :meth:`visible`.
    """

    def __init__(self, spec, stale_bound):
        self.R, self.N, self.c = spec.resolution, spec.ticks_per_period, spec.clock_period
        self.stale_bound = bool(stale_bound)
        self.window_open, self.k_o, self.off_o, self.n_o = False, 0, 0, 0
        self.v_pub, self.dv_pub, self.wt_pub, self.pulses_pub, self.n_pub = 0.0, 0.0, 0, 0, 0
        self.pending = False
        self.v_vis = 0.0

    def visible(self, k):
        """Outputs at ``t_k``: ``(v, dv, published, window_ticks, pulses, open_ticks)``."""
        N = self.N
        open_ticks = k * N - (self.k_o * N + self.off_o) if self.window_open else 0
        v_vis = self.v_pub
        # stale only after a whole period without edges (the window opened before it)
        if (self.stale_bound and self.window_open and self.n_pub > 0 and open_ticks > self.wt_pub
                and open_ticks >= N):
            v_vis = math.copysign(min(abs(self.v_pub), self.R / (open_ticks * self.c)), self.v_pub)
        out = (v_vis, self.dv_pub, self.pending, self.wt_pub, self.pulses_pub, open_ticks)
        self.v_vis = v_vis
        self.pending = False
        return out

    def edge(self, k, tick, count):
        """First edge of period ``k`` (latched offset ``tick`` in ``[1, N]``, count after it)."""
        if self.window_open:
            ticks = (k - self.k_o) * self.N + tick - self.off_o
            pulses = count - self.n_o
            v_new = pulses * self.R / (ticks * self.c)
            self.dv_pub = v_new - self.v_vis
            self.v_pub, self.wt_pub, self.pulses_pub = v_new, int(ticks), int(pulses)
            self.n_pub += 1
            self.pending = True
        self.window_open, self.k_o, self.off_o, self.n_o = True, k, int(tick), int(count)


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
    """Discrete low-acceleration estimator, the contract form of docs/design.md section 4.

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
        mode_lae = _switch_step(mode_lae, v[k], dv[k], vmin, C, hysteresis)
        use_lae[k] = mode_lae
        a[k] = a_lae[k] if mode_lae else a_nd[k]
    return a, use_lae


def _switch_step(mode_lae, v, dv, vmin, C, hysteresis):
    """One step of the switching rule of :func:`combined`: the new mode (True = LAE)."""
    cond = abs(v) < vmin or abs(dv) < C * abs(v)
    if hysteresis == 0:
        return cond
    if not mode_lae and cond:
        return True
    if mode_lae:
        g = 1.0 + hysteresis
        if abs(v) >= vmin * g and abs(dv) >= C * g * abs(v):
            return False
    return mode_lae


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


# -- closed velocity loop (paper Sec. IV, eq. 13) ---------------------------------------------


def stribeck(s, coulomb, static, stribeck_velocity):
    """Sliding friction magnitude ``g(s) = Fc + max(Fs - Fc, 0)*exp(-(s/vs)^2)``.

    Parameters
    ----------
    s : float
        Velocity in m/s (the curve is even in it).
    coulomb : float
        Coulomb friction Fc in N.
    static : float
        Break-away friction Fs in N; below ``coulomb`` it means no Stribeck hump.
    stribeck_velocity : float
        Stribeck velocity vs in m/s, > 0.

    Returns
    -------
    float
        Friction magnitude in N; ``g(0) = max(Fs, Fc)``.
    """
    return coulomb + max(static - coulomb, 0.0) * math.exp(-((s / stribeck_velocity) ** 2))


def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def friction_step(v, force, mass, h, coulomb, viscous, static, stribeck_velocity):
    """One implicit (Moreau) step of ``m dv/dt = force - friction`` of length ``h``.

    Parameters
    ----------
    v : float
        Velocity at the start of the step in m/s.
    force : float
        Applied force, held over the step, in N.
    mass : float
        Moving mass in kg, > 0.
    h : float
        Step length in s, > 0.
    coulomb : float
        Coulomb friction Fc in N.
    viscous : float
        Viscous coefficient Fv in N s/m (implicit).
    static : float
        Break-away friction Fs in N.
    stribeck_velocity : float
        Stribeck velocity vs in m/s.

    Returns
    -------
    v_new : float
        Velocity at the end of the step in m/s.
    friction_force : float
        Friction force over the step in N: ``p_free/h`` when the mover sticks, else
        ``Fv*v_new + Fmag*sign(p_free)``.

    Notes
    -----
    ``p_free = m*v + h*force``; the motion *continues* when ``sign(p_free)*sign(v) > 0`` and then
    ``Fmag = g(|v|)`` (:func:`stribeck`); otherwise (start from rest, or a force that would
    reverse the mover) ``Fmag = max(Fs, Fc)``.  ``v_new = sign(p_free)*max(|p_free| - h*Fmag, 0)
    / (m + h*Fv)``: exactly 0 (a stick) when ``|p_free| <= h*Fmag``.
    """
    p_free = mass * v + h * force
    direction = _sign(p_free)
    continuing = direction * _sign(v) > 0
    fmag = stribeck(v, coulomb, static, stribeck_velocity) if continuing else max(static, coulomb)
    v_new = direction * max(abs(p_free) - h * fmag, 0.0) / (mass + h * viscous)
    if v_new == 0:
        return 0.0, p_free / h
    return v_new, viscous * v_new + fmag * direction


def plant_period(x, v, u_amp, u_apply, spec, *, mass, force_constant, back_emf, coulomb, viscous,
                 static, stribeck_velocity, amplifier_hz=0.0, cogging_amplitude=0.0,
                 cogging_period=1e-3, cogging_phase=0.0, disturbance=0.0):
    """Advance the motor and mover over one sampling period, ``substeps`` sub-steps of ``h``.

    Parameters
    ----------
    x, v : float
        Position (m) and velocity (m/s) at the start of the period.
    u_amp : float
        Amplifier output (V) at the start of the period.
    u_apply : float
        Voltage command held over the period (V).
    spec : EncoderSpec
        Gives ``Ts`` and ``substeps`` (``h = Ts/substeps``).
    mass : float
        Moving mass in kg.
    force_constant : float
        Force per amplifier volt in N/V.
    back_emf : float
        Back-EMF damping in N s/m (explicit: uses the sub-step's starting velocity).
    coulomb, viscous, static, stribeck_velocity : float
        Friction parameters, see :func:`friction_step`.
    amplifier_hz : float, optional
        First-order amplifier bandwidth in Hz; 0 means an ideal amplifier (``u_amp = u_apply``).
    cogging_amplitude, cogging_period, cogging_phase : float, optional
        Cogging force ``A*sin(2*pi*x/period + phase)`` at the sub-step's starting position.
    disturbance : float, optional
        Extra force in N over the whole period.

    Returns
    -------
    xs, vs : float64 arrays [substeps + 1]
        Position and velocity at the sub-step boundaries (``xs[0] = x``).
    u_amp : float
        Amplifier output at the end of the period.

    Notes
    -----
    Per sub-step, from its starting state: amplifier ``u_amp += (1 - exp(-2*pi*f*h))*(u_apply -
    u_amp)`` (or ``u_amp = u_apply``), force ``Kf*u_amp - Ke*v + cogging(x) + disturbance``,
    :func:`friction_step`, and ``x_new = x + h*(v + v_new)/2``.
    """
    S, h = spec.substeps, spec.substep_period
    alpha = 1.0 - math.exp(-2.0 * math.pi * amplifier_hz * h) if amplifier_hz > 0 else 1.0
    xs, vs = np.zeros(S + 1), np.zeros(S + 1)
    xs[0], vs[0] = x, v
    for j in range(S):
        if amplifier_hz > 0:
            u_amp = u_amp + alpha * (u_apply - u_amp)
        else:
            u_amp = u_apply
        cogging = cogging_amplitude * math.sin((2 * math.pi) * x / cogging_period + cogging_phase)
        force = force_constant * u_amp - back_emf * v + cogging + disturbance
        v_new, _ = friction_step(v, force, mass, h, coulomb, viscous, static, stribeck_velocity)
        x = x + h * (v + v_new) / 2.0
        v = v_new
        xs[j + 1], vs[j + 1] = x, v
    return xs, vs, u_amp


ESTIMATORS = ("nd", "lae", "combined")
CONTROLLERS = ("pi_velocity", "pd_position")
VELOCITIES = ("mt", "central", "backward")
KA_TERMS = ("reference", "measured")


def closed_loop(v_ref, a_ref, spec, *, mass, force_constant, back_emf, coulomb, viscous, static,
                stribeck_velocity, Kp, Ki, Ka, u_max, KD1, KD2, estimator="lae", vmin=0.0012,
                C=0.05, hysteresis=0.0, x0=0.0, offset=0.0, stale_bound=True,
                computation_delay=False, amplifier_hz=0.0, cogging_amplitude=0.0,
                cogging_period=1e-3, cogging_phase=0.0, disturbance=None, controller="pi_velocity",
                kp=0.0, kv=0.0, velocity="mt", ka="reference", x_ref=None):
    """Closed velocity loop with acceleration feedback (paper Sec. IV, eq. 13), per sample.

    Parameters
    ----------
    v_ref, a_ref : array [K]
        Reference velocity (m/s) and acceleration (m/s^2) at ``t_k = k*Ts``.
    spec : EncoderSpec
        Encoder, clock and sub-step configuration.
    mass, force_constant, back_emf : float
        Plant: kg, N/V, N s/m (see :func:`plant_period`).
    coulomb, viscous, static, stribeck_velocity : float
        Friction (see :func:`friction_step`).
    Kp, Ki, Ka : float
        Controller gains: ``u = Kp*e + Ki*I + Ka*(a_ref - a_e)``, ``e = v_ref - v_mt``
        (V s/m, V/m, V s^2/m).
    u_max : float
        Command saturation in V, > 0 (``inf`` for none).
    KD1, KD2 : float
        LAE gains (1/s^2, 1/s).
    estimator : {"nd", "lae", "combined"}, optional
        Which acceleration ``a_e`` is fed back.
    vmin, C, hysteresis : float, optional
        Switching rule of :func:`combined` (evaluated whatever the estimator).
    x0 : float, optional
        Initial position in m (the mover starts at rest).
    offset : float, optional
        Encoder offset: counts are ``floor((x + offset)/R)``.
    stale_bound : bool, optional
        Stale bound of :func:`mt_velocity` (on by default here).
    computation_delay : bool, optional
        Apply the command computed at ``t_k`` over period ``k + 1`` instead of ``k``.
    amplifier_hz : float, optional
        First-order amplifier bandwidth in Hz (0: ideal).
    cogging_amplitude, cogging_period, cogging_phase : float, optional
        Cogging force (see :func:`plant_period`).
    disturbance : array [K], optional
        Extra force in N over period ``k``.
    controller : {"pi_velocity", "pd_position"}, optional
        The PI law above, or ``u = kp*kv*(x_ref - x_m) - kv*v_c + Ka*(a_ref - a_e)`` (no
        integral), both saturated at ``u_max``.
    kp, kv : float, optional
        Gains of the PD law (1/s, V s/m).
    velocity : {"mt", "central", "backward"}, optional
        The fed-back velocity ``v_c``: the M/T velocity, ``(x_m[k] - x_m[k-2]) / (2 Ts)`` or
        ``(x_m[k] - x_m[k-1]) / Ts`` of the measured positions ``x_m = R*counts - offset``
        (``x_m[-1] = x_m[-2] = x_m[0]``).
    ka : {"reference", "measured"}, optional
        ``Ka*(a_ref - a_e)`` or ``-Ka*a_e``.
    x_ref : array [K], optional
        Reference position of the PD law (default: ``x0`` plus the trapezoidal sum of
        ``Ts*v_ref``).

    Returns
    -------
    dict
        Arrays [K] at ``t_k``: ``x``, ``v`` (true state), ``counts``, ``x_m``, ``v_mt``, ``dv``,
        ``published``, ``a_nd``, ``a_lae``, ``a_e``, ``use_lae``, ``u`` (after saturation),
        ``u_applied`` (held over period k), ``saturated``, ``integral`` (before its update),
        ``u_amp`` (amplifier output at ``t_k``); floats ``x_end``, ``v_end`` (state at ``t_K``);
        and ``x_path``, ``v_path`` [K*substeps + 1], the sub-step grid of the whole run (feed
        it to :func:`open_loop` to re-derive the measurements).

    Notes
    -----
    Step ``k``: counts and the M/T outputs visible at ``t_k`` (:func:`mt_velocity` semantics),
    ``a_nd = dv/Ts``, the literal LAE on ``R*counts`` (:func:`lae`), the switching rule, the
    controller with clamping anti-windup (``I += Ts*e`` only when ``|u_raw| <= u_max``), the
    plant over period ``k`` (:func:`plant_period`), and the first edge of the period's path
    (:func:`find_edges` semantics, edge times ``(k*S + j + s)*h`` as on the whole path) fed to
    the M/T state with latched offset ``floor(t_e/clock_period) + 1 - k*N`` clipped to
    ``[1, N]``.  The crossing lies in ``(t_k, t_{k+1}]``, so an offset outside that range is
    floating-point rounding of ``t_e/clock_period`` within 1e-13 s of a sampling instant; there
    (only) :func:`read_encoder` on ``x_path`` would move the edge to the neighbouring period
    instead, elsewhere :func:`open_loop` on ``x_path, v_path`` reproduces the measurements.
    """
    v_ref = np.asarray(v_ref, dtype=np.float64)
    a_ref = np.asarray(a_ref, dtype=np.float64)
    if v_ref.ndim != 1 or v_ref.shape != a_ref.shape:
        raise ValueError(
            f"v_ref and a_ref must be 1-D of equal length, got {v_ref.shape} and {a_ref.shape}"
        )
    K = v_ref.shape[0]
    if disturbance is not None:
        disturbance = np.asarray(disturbance, dtype=np.float64)
        if disturbance.shape != (K,):
            raise ValueError(f"disturbance must have shape ({K},), got {disturbance.shape}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if velocity not in VELOCITIES:
        raise ValueError(f"velocity must be one of {VELOCITIES}, got {velocity!r}")
    if ka not in KA_TERMS:
        raise ValueError(f"ka must be one of {KA_TERMS}, got {ka!r}")
    if x_ref is None:
        x_ref = np.zeros(K)
        x_ref[0] = x0
        for k in range(1, K):
            x_ref[k] = x_ref[k - 1] + spec.Ts * (v_ref[k - 1] + v_ref[k]) / 2.0
    x_ref = np.asarray(x_ref, dtype=np.float64)
    if x_ref.shape != (K,):
        raise ValueError(f"x_ref must have shape ({K},), got {x_ref.shape}")
    if not mass > 0:
        raise ValueError(f"mass must be > 0 kg, got {mass!r}")
    if not u_max > 0:
        raise ValueError(f"u_max must be > 0 V, got {u_max!r}")
    if not amplifier_hz >= 0:
        raise ValueError(f"amplifier_hz must be >= 0, got {amplifier_hz!r}")
    if not hysteresis >= 0:
        raise ValueError(f"hysteresis must be >= 0, got {hysteresis!r}")

    R, Ts, S = spec.resolution, spec.Ts, spec.substeps
    N, c = spec.ticks_per_period, spec.clock_period
    plant = dict(mass=mass, force_constant=force_constant, back_emf=back_emf, coulomb=coulomb,
                 viscous=viscous, static=static, stribeck_velocity=stribeck_velocity,
                 amplifier_hz=amplifier_hz, cogging_amplitude=cogging_amplitude,
                 cogging_period=cogging_period, cogging_phase=cogging_phase)

    names_f = ("x", "v", "counts", "x_m", "v_mt", "dv", "a_nd", "a_lae", "a_e", "u", "u_applied",
               "integral", "u_amp")
    names_b = ("published", "use_lae", "saturated")
    out = {n: np.zeros(K) for n in names_f}
    out.update({n: np.zeros(K, dtype=bool) for n in names_b})
    x_path, v_path = np.zeros(K * S + 1), np.zeros(K * S + 1)

    x, v, u_amp, integ, u_prev = float(x0), 0.0, 0.0, 0.0, 0.0
    x_path[0] = x
    machine = _MTMachine(spec, stale_bound)
    mode_lae = True
    lae_x1 = lae_x2 = None
    xm_1 = xm_2 = None
    for k in range(K):
        # 1. measurement at t_k
        n_k = math.floor((x + offset) / R)
        x_m = R * n_k - offset
        if xm_1 is None:
            xm_1 = xm_2 = x_m
        v_mt, dv, published, _, _, _ = machine.visible(k)
        # 2. estimators
        a_nd = dv / Ts
        xk = R * n_k
        if lae_x1 is None:
            lae_x1, lae_x2 = xk, 0.0
        a_lae = KD1 * (xk - lae_x1) - KD2 * lae_x2
        lae_x1, lae_x2 = lae_x1 + Ts * lae_x2 + Ts * Ts / 2.0 * a_lae, lae_x2 + Ts * a_lae
        mode_lae = _switch_step(mode_lae, v_mt, dv, vmin, C, hysteresis)
        a_comb = a_lae if mode_lae else a_nd
        a_e = {"nd": a_nd, "lae": a_lae, "combined": a_comb}[estimator]
        # 3. controller (PI with clamping anti-windup, or PD) on the chosen velocity
        if velocity == "mt":
            v_c = v_mt
        elif velocity == "central":
            v_c = (x_m - xm_2) / (2.0 * Ts)
        else:
            v_c = (x_m - xm_1) / Ts
        a_term = Ka * (a_ref[k] - a_e) if ka == "reference" else -Ka * a_e
        e = v_ref[k] - v_c
        if controller == "pi_velocity":
            u_raw = Kp * e + Ki * integ + a_term
        else:
            u_raw = kp * kv * (x_ref[k] - x_m) - kv * v_c + a_term
        u = min(max(u_raw, -u_max), u_max)
        saturated = abs(u_raw) > u_max
        rec = dict(x=x, v=v, counts=n_k, x_m=x_m, v_mt=v_mt, dv=dv, published=published, a_nd=a_nd,
                   a_lae=a_lae, a_e=a_e, use_lae=mode_lae, u=u, saturated=saturated,
                   integral=integ, u_amp=u_amp)
        if controller == "pi_velocity" and not saturated:
            integ = integ + Ts * e
        xm_1, xm_2 = x_m, xm_1
        # 4. applied voltage
        u_apply = u_prev if computation_delay else u
        u_prev = u
        rec["u_applied"] = u_apply
        for name, value in rec.items():
            out[name][k] = value
        # 5. plant over the period, then its first edge
        dist = 0.0 if disturbance is None else float(disturbance[k])
        xs, vs, u_amp = plant_period(x, v, u_amp, u_apply, spec, disturbance=dist, **plant)
        x_path[k * S:(k + 1) * S + 1], v_path[k * S:(k + 1) * S + 1] = xs, vs
        times, after = _substep_edges(xs, vs, spec, offset, None, k * S, True)
        if times.size:
            # the crossing lies in (t_k, t_{k+1}]: a latched offset outside [1, N] is rounding
            tick = min(max(math.floor(times[0] / c) + 1 - k * N, 1), N)
            machine.edge(k, tick, int(after[0]))
        x, v = float(xs[-1]), float(vs[-1])
    out["x_end"], out["v_end"] = x, v
    out["x_path"], out["v_path"] = x_path, v_path
    return out
