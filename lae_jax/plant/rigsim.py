"""Simulate a :class:`lae_jax.plant.effects.RigModel` with every effect, closed or open loop.

Sample ``k`` is taken at ``t_k = t0 + k*Ts``.  Per period, following the sign conventions of
:mod:`lae_jax.plant.effects`:

1. measurement ``x_m[k] = round((x(t_k) + encoder_cyclic(x(t_k))) / R) * R`` on the encoder grid;
2. controller law ``u_law[k]`` from the measured positions (by default :class:`PDPosition` on the
   "central" velocity, :class:`PIVelocity` on the "backward" one, both with ``-Ka a_m``; a
   :class:`lae_jax.control.law.ControllerLaw` picks the difference and an optional first-order
   low-pass on it, see :mod:`lae_jax.control.law` and :func:`controller_law`), saturated at ``+-u_max``;
3. logged input ``u[k] = clip(u_law[k] + disturbance(t_k), -u_max, u_max)``;
4. the plant over ``[t_k, t_k+1)`` in ``substeps`` sub-steps of ``h = Ts/substeps``.  It receives
   the logged input delayed by ``input_delay`` (continuous, zero-order hold): at time ``tau`` it
   sees ``u[floor((tau - t0 - delay)/Ts)]``, and ``u[0]`` before the log starts.  Each sub-step
   applies the mean of that signal over the sub-step (its exact impulse), so the result is
   continuous in the delay.  The period is the one plant kernel,
   :func:`lae_jax.plant.axis.plant_period`, with the options ``SimSpec.options`` (default
   :data:`lae_jax.plant.axis.DIAGNOSIS_OPTIONS`: back-EMF lumped into viscous, delayed input,
   ``round`` count).

Open loop (:func:`simulate_open_loop`, :func:`open_loop_windows`) skips steps 2-3: the logged
``u`` drives the plant (the disturbance is already in it).  Every public function checks concrete
inputs and raises ``ValueError`` naming the bad one; inside an outer ``jit``/``vmap`` traced values
are not checked.  The compiled kernels are cached per shape, dtype, :class:`SimSpec` and
controller type, so new model values never recompile.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.control import law as cl
from lae_jax.control.law import PDPosition, PIVelocity  # noqa: F401  (the rig's controllers)
from lae_jax.plant import axis
from lae_jax.plant import effects as ef
from lae_jax.validation import (
    check_finite_array,
    check_nonnegative,
    check_positive,
    is_concrete,
)

#: Logged inputs kept for the input delay, in periods (the delay may not exceed it).
MAX_DELAY_PERIODS = 16
#: Newton steps inverting ``x + encoder_cyclic(x) = x_measured`` at a window start.
INVERT_STEPS = 4


class SimSpec(NamedTuple):
    """Static configuration of a rig simulation (hashable: pass it as a static argument).

    Parameters
    ----------
    Ts : float
        Sampling period in s.
    resolution : float
        Encoder grid R in m.
    substeps : int
        Plant sub-steps per period.
    u_max : float
        Saturation of the controller output and of the logged input (``inf``: none); the
        controller's own ``u_max`` saturates it further.
    options : lae_jax.plant.axis.RigOptions
        Plant and count choices (default: the diagnosis's).

    Use :func:`sim_spec` to build a validated instance.
    """

    Ts: float
    resolution: float
    substeps: int = 4
    u_max: float = math.inf
    options: axis.RigOptions = axis.DIAGNOSIS_OPTIONS


class RigTrace(NamedTuple):
    """A simulated record, every field ``[T]`` at ``t_k`` (time the leading axis).

    Attributes
    ----------
    t : array
        Sample times ``t0 + k*Ts`` in s.
    x, v : array
        True position (m) and velocity (m/s) at ``t_k``.
    a : array
        Mean true acceleration over period ``k``: ``(v(t_k+1) - v(t_k)) / Ts``.
    x_m : array
        Measured position (encoder cyclic error included, on the grid).
    u_law : array
        Controller law output (saturated); equal to ``u`` in open loop.
    u : array
        Logged input (law plus input disturbance, saturated).
    u_plant : array
        Mean over period ``k`` of the (delayed) input the plant received.
    """

    t: object
    x: object
    v: object
    a: object
    x_m: object
    u_law: object
    u: object
    u_plant: object


def sim_spec(Ts, resolution, substeps=4, u_max=math.inf, options=axis.DIAGNOSIS_OPTIONS) -> SimSpec:
    """Build a validated :class:`SimSpec`.

    Parameters
    ----------
    Ts : float
        Sampling period in s, > 0.
    resolution : float
        Encoder grid in m, > 0.
    substeps : int
        Sub-steps per period, an integer >= 1.
    u_max : float
        Saturation, > 0 (``inf`` allowed).
    options : lae_jax.plant.axis.RigOptions
        Plant and count choices.

    Returns
    -------
    SimSpec
    """
    check_positive("Ts", Ts, "s")
    check_positive("resolution", resolution, "m")
    if not isinstance(substeps, (int, np.integer)) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    u_max = float(u_max)
    if not u_max > 0:  # also refuses NaN
        raise ValueError(f"u_max must be > 0 (inf for no saturation), got {u_max!r}")
    axis.check_options(options)
    return SimSpec(float(Ts), float(resolution), int(substeps), u_max, options)


# -- validation -------------------------------------------------------------------------------


def _check_spec(spec):
    if not isinstance(spec, SimSpec):
        raise ValueError(f"spec must be a SimSpec (see sim_spec), got {type(spec).__name__}")  # noqa: TRY004 (the project's bad inputs are ValueErrors)
    sim_spec(*spec)


def _scalar_leaves(name, tree):
    for field, leaf in zip(tree._fields, tree):
        if isinstance(leaf, tuple):
            _scalar_leaves(f"{name}.{field}", leaf)
        elif is_concrete(leaf):
            if np.ndim(leaf) != 0:
                raise ValueError(f"{name}.{field} must be a scalar, got shape {np.shape(leaf)}")
            check_finite_array(f"{name}.{field}", leaf)


def _check_model(model, spec, max_delay_periods):
    if not isinstance(model, ef.RigModel):
        raise ValueError(f"model must be a lae_jax.plant.effects.RigModel, got {type(model).__name__}")  # noqa: TRY004 (the project's bad inputs are ValueErrors)
    _scalar_leaves("model", model)
    check_positive("model.mass", model.mass, "kg")
    check_positive("model.force_constant", model.force_constant, "N per unit of u")
    for field in ("viscous", "coulomb"):
        check_nonnegative(f"model.{field}", getattr(model, field))
    check_nonnegative("model.stribeck.static", model.stribeck.static, "N")
    check_positive("model.stribeck.velocity", model.stribeck.velocity, "m/s")
    check_positive("model.cogging.period", model.cogging.period, "m")
    check_positive("model.encoder_cyclic.period", model.encoder_cyclic.period, "m")
    check_positive("model.input_disturbance.frequency", model.input_disturbance.frequency, "Hz")
    dist = model.input_disturbance
    if is_concrete(dist.square) and not 0.0 <= float(dist.square) <= 1.0:
        raise ValueError(f"model.input_disturbance.square must lie in [0, 1] (0: sine, 1: square), got {float(dist.square)!r}")
    if is_concrete(dist.duty) and not 0.0 < float(dist.duty) < 1.0:
        raise ValueError(f"model.input_disturbance.duty must lie in (0, 1), got {float(dist.duty)!r}")
    check_positive("model.position_force.half_range", model.position_force.half_range, "m")
    ec = model.encoder_cyclic
    if is_concrete(ec.amplitude) and is_concrete(ec.period):
        slope = 2 * math.pi * abs(float(ec.amplitude)) / float(ec.period)
        if not slope < 1:
            raise ValueError(f"model.encoder_cyclic: 2 pi amplitude / period = {slope:.3g} must be < 1 "
                             "(else the measured position is not monotonic in the true one)")
    check_nonnegative("model.input_delay", model.input_delay, "s")
    check_nonnegative("model.back_emf", model.back_emf, "N s/m")
    check_nonnegative("model.amplifier_hz", model.amplifier_hz, "Hz")
    if not isinstance(max_delay_periods, int) or max_delay_periods < 1:
        raise ValueError(f"max_delay_periods must be an integer >= 1, got {max_delay_periods!r}")
    if is_concrete(model.input_delay) and float(model.input_delay) > max_delay_periods * spec.Ts * (1 + 1e-12):
        raise ValueError(f"model.input_delay = {float(model.input_delay)!r} s exceeds max_delay_periods * Ts = "
                         f"{max_delay_periods} * {spec.Ts!r} s; raise max_delay_periods")


def _check_controller(controller, law, Ts):
    cl.check_controller(controller, "controller.", scalar=True)
    law = cl.default_law(controller) if law is None else law
    cl.check_law(law, ("central", "backward"), Ts)
    return law


def _signal(name, value, length=None):
    if not is_concrete(value):
        return jnp.asarray(value)
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.size < 1:
        raise ValueError(f"{name} must be a 1-D array with at least one sample, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    check_finite_array(name, arr)
    return jnp.asarray(arr)


def _dtype(*arrays):
    dtype = jnp.result_type(*arrays)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf, dtype), tree)


def _scalar(name, value, dtype):
    if is_concrete(value):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
        check_finite_array(name, value)
    return jnp.asarray(value, dtype)


# -- kernel pieces ----------------------------------------------------------------------------


def _measure(x, model, spec):
    count = jnp.round if spec.options.count == "round" else jnp.floor
    return count((x + ef.periodic(x, model.encoder_cyclic)) / spec.resolution) * spec.resolution


def _law_step(controller, law, Ts, u_max):
    """Scan body of the controller: carry ``(x_m[k-1], x_m[k-2], I, v_f[k-1])``, input ``(x_m[k], ref[k])``.

    ``v_f`` is the fed-back velocity: the difference, low-passed when the law has a velocity filter."""
    u_max = jnp.minimum(controller.u_max, u_max)
    alpha = cl.filter_alpha(law, Ts)

    def step(carry, inputs):
        xm1, xm2, integ, vf = carry
        xm, ref = inputs
        v, a = cl.differences(xm, xm1, xm2, Ts, law.velocity)
        if law.velocity_filter_hz:
            v = vf + alpha * (v - vf)
        if isinstance(controller, PDPosition):
            u = cl.pd_position(controller, ref, xm, v, 0.0, a, law, u_max)
        else:
            u, _, integ = cl.pi_velocity(controller, ref, v, 0.0, a, integ, Ts, law, u_max)
        return (xm, xm1, integ, v), u

    return step


def _plant_input(buf, delay_periods, spec):
    """What the plant receives over period ``k``: the delayed sub-step means, or the held ``u[k]``."""
    if spec.options.input_law == "delay":
        return axis.delayed_inputs(buf, delay_periods, spec.substeps)
    return buf[-1]


def _period(state, u_in, w, model, spec):
    # Unrolled: scanning the sub-steps rounds differently with the per-sub-step delayed input (traces
    # differ by 1e-15 relative in x and v, 1e-13 in a; the EMPS diagnosis is equal), so it stays unrolled.
    end, _ = axis.plant_period(state, u_in, model, spec, noise=w, options=spec.options, unroll=True)
    return end


def _buffer_push(buf, u):
    return jnp.concatenate([buf[1:], u[None]])


@partial(jax.jit, static_argnames=("spec", "law", "max_delay_periods"))
def _closed_core(model, controller, ref, noise, x0, t0, *, spec, law, max_delay_periods):
    dtype = ref.dtype
    Ts, n = spec.Ts, model.input_delay / spec.Ts
    control = _law_step(controller, law, Ts, spec.u_max)
    xm0 = _measure(x0, model, spec)
    zero = jnp.zeros((), dtype)

    def step(carry, inputs):
        plant, ctrl, buf = carry
        k, r, w = inputs
        t = t0 + k * Ts
        xm = _measure(plant.x, model, spec)
        ctrl, u_law = control(ctrl, (xm, r))
        u = jnp.clip(u_law + ef.disturbance(t, model.input_disturbance), -spec.u_max, spec.u_max)
        buf = jnp.where(k == 0, jnp.full_like(buf, u), _buffer_push(buf, u))
        u_in = _plant_input(buf, n, spec)
        nxt = _period(plant, u_in, w, model, spec)
        out = RigTrace(t, plant.x, plant.v, (nxt.v - plant.v) / Ts, xm, u_law, u, jnp.mean(u_in))
        return (nxt, ctrl, buf), out

    buf0 = jnp.zeros(max_delay_periods + 2, dtype)
    carry = (axis.PlantState(x0, zero, zero, zero), (xm0, xm0, zero, zero), buf0)
    ks = jnp.arange(ref.shape[0]).astype(dtype)
    _, trace = jax.lax.scan(step, carry, (ks, ref, noise))
    return trace


def _open_scan(model, u, x0, v0, t0, buf0, noise, spec):
    Ts, n = spec.Ts, model.input_delay / spec.Ts

    def step(carry, inputs):
        plant, buf = carry
        k, uk, w = inputs
        buf = _buffer_push(buf, uk)
        u_in = _plant_input(buf, n, spec)
        nxt = _period(plant, u_in, w, model, spec)
        xm = _measure(plant.x, model, spec)
        out = RigTrace(t0 + k * Ts, plant.x, plant.v, (nxt.v - plant.v) / Ts, xm, uk, uk, jnp.mean(u_in))
        return (nxt, buf), out

    ks = jnp.arange(u.shape[0]).astype(u.dtype)
    zero = jnp.zeros_like(x0)
    _, trace = jax.lax.scan(step, (axis.PlantState(x0, v0, zero, zero), buf0), (ks, u, noise))
    return trace


@partial(jax.jit, static_argnames=("spec", "max_delay_periods"))
def _open_core(model, u, x0, v0, t0, noise, *, spec, max_delay_periods):
    buf0 = jnp.full(max_delay_periods + 2, u[0])
    return _open_scan(model, u, x0, v0, t0, buf0, noise, spec)


def _invert_encoder(xs, model):
    """True position whose measurement (without the grid) is ``xs``: Newton on ``x + e(x) = xs``."""
    p = model.encoder_cyclic
    x = xs
    for _ in range(INVERT_STEPS):
        arg = 2 * math.pi * x / p.period + p.phase
        x = x - (x + p.amplitude * jnp.sin(arg) - xs) / (1 + p.amplitude * (2 * math.pi / p.period) * jnp.cos(arg))
    return x


@partial(jax.jit, static_argnames=("spec", "window", "max_delay_periods", "quantize"))
def _windows_core(model, u, x_start, v_start, *, spec, window, max_delay_periods, quantize):
    T = u.shape[0]
    nw = -(-T // window)
    starts = np.arange(nw) * window
    pad = nw * window - T
    u_pad = jnp.concatenate([u, jnp.full(pad, u[-1])])
    u_w = u_pad.reshape(nw, window).T  # [window, nw]: time-major
    hist = np.clip(starts[None, :] + np.arange(-(max_delay_periods + 2), 0)[:, None], 0, T - 1)
    buf0 = u[hist]  # [D + 2, nw]: inputs before each window start (u[0] before the log)
    x0 = _invert_encoder(x_start[starts], model)
    v0 = v_start[starts]
    zeros = jnp.zeros_like(u_w)
    t0 = jnp.asarray(starts, u.dtype) * spec.Ts

    def one(uw, x0w, v0w, t0w, bw, nz):
        return _open_scan(model, uw, x0w, v0w, t0w, bw, nz, spec)

    tr = jax.vmap(one, in_axes=(1, 0, 0, 0, 1, 1), out_axes=1)(u_w, x0, v0, t0, buf0, zeros)
    x = tr.x.T.reshape(-1)[:T]
    xs = x + ef.periodic(x, model.encoder_cyclic)
    return _measure(x, model, spec) if quantize else xs


# -- public API -------------------------------------------------------------------------------


def controller_law(controller, x_m, ref, Ts, u_max=math.inf, law=None):
    """The controller law's output for a whole measured record (what the log's u should be).

    Parameters
    ----------
    controller : PDPosition or PIVelocity
        Controller and gains.
    x_m : array [T]
        Measured positions in m (``x_m[-1] = x_m[-2] = x_m[0]`` before the start).
    ref : array [T]
        ``x_ref`` (m) for :class:`PDPosition`, ``v_ref`` (m/s) for :class:`PIVelocity`.
    Ts : float
        Sampling period in s, > 0.
    u_max : float
        Saturation, > 0 (``inf``: none); also the anti-windup limit of the PI integral.
    law : lae_jax.control.law.ControllerLaw, optional
        Velocity and Ka convention (default: :func:`lae_jax.control.law.default_law`).

    Returns
    -------
    array [T]
        ``u_law`` (saturated), in the floating dtype of ``x_m`` and ``ref``.
    """
    sim_spec(Ts, 1.0, 1, u_max)
    law = _check_controller(controller, law, float(Ts))
    x_m = _signal("x_m", x_m)
    ref = _signal("ref", ref, x_m.shape[0])
    dtype = _dtype(x_m, ref)
    return _law_core(_cast(controller, dtype), x_m.astype(dtype), ref.astype(dtype), float(Ts), float(u_max), law)


@partial(jax.jit, static_argnames=("Ts", "u_max", "law"))
def _law_core(controller, x_m, ref, Ts, u_max, law):
    zero = jnp.zeros((), x_m.dtype)
    step = _law_step(controller, law, Ts, u_max)
    if isinstance(controller, PDPosition) and not law.velocity_filter_hz:  # vectorised: no state beyond x_m[k-2]
        xm1 = jnp.concatenate([x_m[:1], x_m[:-1]])
        xm2 = jnp.concatenate([jnp.full(2, x_m[0]), x_m[:-2]])[: x_m.shape[0]]
        _, u = step((xm1, xm2, zero, zero), (x_m, ref))
        return u
    _, u = jax.lax.scan(step, (x_m[0], x_m[0], zero, zero), (x_m, ref))
    return u


def simulate_closed_loop(model, controller, spec, ref, noise=None, x0=None, t0=0.0,
                         max_delay_periods=MAX_DELAY_PERIODS, law=None) -> RigTrace:
    """Run the rig in closed loop from a reference with the model's controller.

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect (a pytree; new values never recompile).
    controller : PDPosition or PIVelocity
        Controller and gains.
    spec : SimSpec
        Ts, encoder grid, sub-steps, saturation (static).
    ref : array [T]
        ``x_ref`` (m) for :class:`PDPosition`, ``v_ref`` (m/s) for :class:`PIVelocity`; its
        floating dtype is the dtype of the whole simulation.
    noise : array [T], optional
        Force noise ``w`` in N over each period (default: none).
    x0 : float, optional
        True start position in m (default ``ref[0]`` for PD, 0 for PI); the rig starts at rest.
    t0 : float
        Time of sample 0 in s (the disturbance is evaluated at ``t_k``).
    max_delay_periods : int
        Logged inputs kept for the input delay (static).
    law : lae_jax.control.law.ControllerLaw, optional
        Velocity and Ka convention (default: :func:`lae_jax.control.law.default_law`).

    Returns
    -------
    RigTrace
    """
    _check_spec(spec)
    _check_model(model, spec, max_delay_periods)
    law = _check_controller(controller, law, spec.Ts)
    ref = _signal("ref", ref)
    T = ref.shape[0]
    noise = jnp.zeros(T, ref.dtype) if noise is None else _signal("noise", noise, T)
    dtype = _dtype(ref, noise)
    if x0 is None:
        x0 = ref[0] if isinstance(controller, PDPosition) else 0.0
    return _closed_core(_cast(model, dtype), _cast(controller, dtype), ref.astype(dtype), noise.astype(dtype),
                        _scalar("x0", x0, dtype), _scalar("t0", t0, dtype), spec=spec, law=law,
                        max_delay_periods=max_delay_periods)


def simulate_open_loop(model, spec, u, x0, v0, t0=0.0, noise=None, max_delay_periods=MAX_DELAY_PERIODS) -> RigTrace:
    """Run the rig open loop, driven by the logged input.

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect; the input disturbance is already in ``u`` and not added again.
    spec : SimSpec
        Ts, encoder grid, sub-steps (``u_max`` is not applied).
    u : array [T]
        Logged input; its floating dtype is the dtype of the simulation.
    x0, v0 : float
        True position (m) and velocity (m/s) at ``t0``.
    t0 : float
        Time of sample 0 in s.
    noise : array [T], optional
        Force noise in N over each period.
    max_delay_periods : int
        Logged inputs kept for the input delay (static).

    Returns
    -------
    RigTrace
        ``u_law`` equals ``u``; ``x_m`` includes the encoder cyclic error.
    """
    _check_spec(spec)
    _check_model(model, spec, max_delay_periods)
    u = _signal("u", u)
    T = u.shape[0]
    noise = jnp.zeros(T, u.dtype) if noise is None else _signal("noise", noise, T)
    dtype = _dtype(u, noise)
    x0, v0, t0 = (_scalar(name, val, dtype) for name, val in (("x0", x0), ("v0", v0), ("t0", t0)))
    return _open_core(_cast(model, dtype), u.astype(dtype), x0, v0, t0, noise.astype(dtype), spec=spec,
                      max_delay_periods=max_delay_periods)


def open_loop_windows(model, spec, u, x_start, v_start, window, quantize=False,
                      max_delay_periods=MAX_DELAY_PERIODS):
    """Open-loop prediction over consecutive windows, each restarted from the measured state.

    Window ``i`` covers samples ``[i*window, (i+1)*window)`` (the last one may be shorter; no
    sample is dropped).  It starts from ``x_start[k0]`` (a measured position: the true start
    solves ``x + encoder_cyclic(x) = x_start[k0]``) and ``v_start[k0]``, and is driven by the
    logged ``u``, including the inputs before ``k0`` that the delay reaches.  All windows run
    at once (``vmap`` of the open-loop scan).

    Parameters
    ----------
    model : lae_jax.plant.effects.RigModel
        Rig with every effect.
    spec : SimSpec
        Ts, encoder grid, sub-steps.
    u : array [T]
        Logged input.
    x_start, v_start : array [T]
        Measured position (m) and velocity estimate (m/s); only the window starts are used.
    window : int
        Samples per window, >= 1 (static).
    quantize : bool
        Round the result to the encoder grid (default: not, so it stays differentiable).
    max_delay_periods : int
        Logged inputs kept for the input delay (static).

    Returns
    -------
    array [T]
        Simulated measured position ``x + encoder_cyclic(x)`` in m; equal to ``x_start`` at
        each window start.
    """
    _check_spec(spec)
    _check_model(model, spec, max_delay_periods)
    u = _signal("u", u)
    T = u.shape[0]
    x_start = _signal("x_start", x_start, T)
    v_start = _signal("v_start", v_start, T)
    if not isinstance(window, (int, np.integer)) or isinstance(window, bool) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    dtype = _dtype(u, x_start, v_start)
    return _windows_core(_cast(model, dtype), u.astype(dtype), x_start.astype(dtype), v_start.astype(dtype),
                         spec=spec, window=int(window), max_delay_periods=max_delay_periods,
                         quantize=bool(quantize))
