"""Plain-NumPy reference of :mod:`lae_jax.plant.rigsim` (float64 per-sample loops, no JAX).

Written from the contract in the docstring of :mod:`lae_jax.plant.rigsim` and the sign conventions of
:mod:`lae_jax.plant.effects`: per sample ``k`` the encoder reading ``round((x + e(x))/R)*R``, the
controller law, the logged input ``clip(u_law + disturbance(t_k))``, then ``substeps`` implicit
(Moreau) friction steps (cogging and position force on the mover), each under the mean over the
sub-step of the delayed zero-order-hold input, found here by summing the overlap of the sub-step
with every sampling period.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["closed_loop", "open_loop", "open_loop_windows"]

FIELDS = ("t", "x", "v", "a", "x_m", "u_law", "u", "u_plant")


def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def _sin_term(x, p):
    return float(p.amplitude) * math.sin(2 * math.pi * x / float(p.period) + float(p.phase))


def _position_term(x, p):
    """``sum_k c_k P_k(s)``, the Legendre polynomials written out, ``s`` clipped to [-1, 1]."""
    s = min(max((x - float(p.center)) / float(p.half_range), -1.0), 1.0)
    basis = (s, (3 * s * s - 1) / 2, (5 * s ** 3 - 3 * s) / 2, (35 * s ** 4 - 30 * s * s + 3) / 8)
    return sum(float(c) * b for c, b in zip(p.coefficients, basis))


def _moreau(v, force, m, h, coulomb, viscous, static, vs):
    """``m (v_new - v) = h force - h Fv v_new - h Fmag s``, ``s`` in Sgn(v_new)."""
    p_free = m * v + h * force
    direction = _sign(p_free)
    fs = max(static, coulomb)
    if direction * _sign(v) > 0:  # the motion continues: the Stribeck curve at the current speed
        fmag = coulomb + max(fs - coulomb, 0.0) * math.exp(-((v / vs) ** 2))
    else:  # from rest or reversing: the break-away force
        fmag = fs
    return direction * max(abs(p_free) - h * fmag, 0.0) / (m + h * viscous)


def _delayed_mean(u, k, j, S, Ts, delay):
    """Mean over sub-step ``j`` of period ``k`` of ``u[floor((tau - delay)/Ts)]`` (``u[0]`` before 0)."""
    h = Ts / S
    lo, hi = j * h - delay, (j + 1) * h - delay  # relative to t_k
    total = 0.0
    i = math.floor(lo / Ts)
    while i * Ts < hi:
        overlap = min(hi, (i + 1) * Ts) - max(lo, i * Ts)
        if overlap > 0:
            total += overlap * u[min(max(k + i, 0), k)]
        i += 1
    return total / h


def _period(x, v, u, k, w, model, spec):
    S, Ts = spec.substeps, spec.Ts
    h = Ts / S
    m, kf = float(model.mass), float(model.force_constant)
    fr = (float(model.coulomb), float(model.viscous), float(model.stribeck.static), float(model.stribeck.velocity))
    u_means = []
    for j in range(S):
        u_sub = _delayed_mean(u, k, j, S, Ts, float(model.input_delay))
        u_means.append(u_sub)
        force = kf * u_sub + _sin_term(x, model.cogging) + _position_term(x, model.position_force) - float(model.offset) - w
        v_new = _moreau(v, force, m, h, *fr)
        x = x + 0.5 * h * (v + v_new)
        v = v_new
    return x, v, sum(u_means) / S


def _measure(x, model, R):
    return float(np.round((x + _sin_term(x, model.encoder_cyclic)) / R)) * R


def _disturbance(t, d):
    f, ph, sq = float(d.frequency), float(d.phase), float(d.square)
    high = (f * t + ph / (2 * math.pi)) % 1.0 < float(d.duty)
    wave = (1 - sq) * math.sin(2 * math.pi * f * t + ph) + sq * (1.0 if high else -1.0)
    h = [float(c) for c in d.harmonics]
    extra = sum(h[2 * i] * math.sin(2 * math.pi * k * f * t) + h[2 * i + 1] * math.cos(2 * math.pi * k * f * t)
                for i, k in enumerate(range(2, 2 + len(h) // 2)))
    return float(d.bias) + float(d.amplitude) * wave + extra


def closed_loop(model, controller, spec, ref, noise=None, x0=None, t0=0.0, law=None):
    """Closed-loop rig, one sample at a time.

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect (floats).
    controller : PDPosition or PIVelocity
        Recognised by its fields (``kp, kv`` or ``Kp, Ki, Ka``).
    spec : SimSpec
        Ts, resolution, substeps, u_max.
    ref : array [T]
        ``x_ref`` (PD) or ``v_ref`` (PI).
    noise : array [T], optional
        Force noise in N per period.
    x0 : float, optional
        Start position (default ``ref[0]`` for PD, 0 for PI), at rest.
    t0 : float
        Time of sample 0.
    law : ControllerLaw, optional
        Its ``velocity`` ("central" or "backward"; default central for PD, backward for PI) and
        ``velocity_filter_hz`` (first-order low-pass on that difference, starting from 0).

    Returns
    -------
    dict
        float64 arrays [T] named as the fields of :class:`lae_jax.plant.rigsim.RigTrace`.
    """
    ref = np.asarray(ref, dtype=np.float64)
    T = ref.shape[0]
    noise = np.zeros(T) if noise is None else np.asarray(noise, dtype=np.float64)
    pd = hasattr(controller, "kp")
    Ts, R, u_max = spec.Ts, spec.resolution, spec.u_max
    x = float(ref[0] if pd else 0.0) if x0 is None else float(x0)
    v = 0.0
    out = {f: np.zeros(T) for f in FIELDS}
    u_log = np.zeros(T)
    xm_hist = []
    integ = 0.0
    velocity = ("central" if pd else "backward") if law is None else law.velocity
    f_hz = 0.0 if law is None else float(law.velocity_filter_hz)
    alpha = 1.0 - math.exp(-2 * math.pi * f_hz * Ts)
    v_fed = 0.0
    for k in range(T):
        t = t0 + k * Ts
        xm = _measure(x, model, R)
        xm_hist.append(xm)
        xm1 = xm_hist[k - 1] if k >= 1 else xm_hist[0]
        xm2 = xm_hist[k - 2] if k >= 2 else xm_hist[0]
        vm, vm1 = (xm - xm1) / Ts, (xm1 - xm2) / Ts
        v_diff = (xm - xm2) / (2 * Ts) if velocity == "central" else vm
        v_fed = v_fed + alpha * (v_diff - v_fed) if f_hz > 0 else v_diff
        if pd:
            kp, kv = float(controller.kp), float(controller.kv)
            raw = kp * kv * (ref[k] - xm) - kv * v_fed
        else:
            e = ref[k] - v_fed
            raw = float(controller.Kp) * e + float(controller.Ki) * integ - float(controller.Ka) * (vm - vm1) / Ts
            if abs(raw) <= u_max:
                integ += Ts * e
        u_law = min(max(raw, -u_max), u_max)
        u = min(max(u_law + _disturbance(t, model.input_disturbance), -u_max), u_max)
        u_log[k] = u
        x1, v1, u_plant = _period(x, v, u_log, k, noise[k], model, spec)
        for name, val in zip(FIELDS, (t, x, v, (v1 - v) / Ts, xm, u_law, u, u_plant)):
            out[name][k] = val
        x, v = x1, v1
    return out


def open_loop(model, spec, u, x0, v0, t0=0.0, noise=None):
    """Open-loop rig driven by the logged ``u``, one sample at a time.

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect (the disturbance is not added: it is in ``u``).
    spec : SimSpec
        Ts, resolution, substeps.
    u : array [T]
        Logged input.
    x0, v0 : float
        True start position and velocity.
    t0 : float
        Time of sample 0.
    noise : array [T], optional
        Force noise in N per period.

    Returns
    -------
    dict
        float64 arrays [T] named as the fields of :class:`lae_jax.plant.rigsim.RigTrace`.
    """
    u = np.asarray(u, dtype=np.float64)
    T = u.shape[0]
    noise = np.zeros(T) if noise is None else np.asarray(noise, dtype=np.float64)
    x, v = float(x0), float(v0)
    out = {f: np.zeros(T) for f in FIELDS}
    for k in range(T):
        x1, v1, u_plant = _period(x, v, u, k, noise[k], model, spec)
        vals = (t0 + k * spec.Ts, x, v, (v1 - v) / spec.Ts, _measure(x, model, spec.resolution), u[k], u[k], u_plant)
        for name, val in zip(FIELDS, vals):
            out[name][k] = val
        x, v = x1, v1
    return out


def _invert(xs, p):
    """Solve ``x + A sin(2 pi x / P + phi) = xs`` by Newton to convergence."""
    x = xs
    for _ in range(100):
        arg = 2 * math.pi * x / float(p.period) + float(p.phase)
        step = (x + float(p.amplitude) * math.sin(arg) - xs) / (
            1 + float(p.amplitude) * 2 * math.pi / float(p.period) * math.cos(arg))
        x -= step
        if abs(step) <= 1e-17 + 1e-16 * abs(x):
            break
    return x


def open_loop_windows(model, spec, u, x_start, v_start, window):
    """Open-loop windows of ``window`` samples, each restarted from the measured state.

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect.
    spec : SimSpec
        Ts, resolution, substeps.
    u : array [T]
        Logged input (the delay reaches back before a window start into the earlier ``u``).
    x_start, v_start : array [T]
        Measured position and velocity; used at the window starts.
    window : int
        Samples per window.

    Returns
    -------
    numpy.ndarray [T]
        ``x + e(x)`` (not on the grid).
    """
    u = np.asarray(u, dtype=np.float64)
    T = u.shape[0]
    x_out = np.zeros(T)
    for k0 in range(0, T, window):
        x, v = _invert(float(x_start[k0]), model.encoder_cyclic), float(v_start[k0])
        for k in range(k0, min(k0 + window, T)):
            x_out[k] = x + _sin_term(x, model.encoder_cyclic)
            x, v, _ = _period(x, v, u, k, 0.0, model, spec)
    return x_out
