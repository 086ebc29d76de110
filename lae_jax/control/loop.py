"""The velocity loop of paper Sec. IV (eq. 13) as one differentiable ``lax.scan`` kernel.

``u = Kp*(v_r - v) + Ki*I + Ka*(a_r - a_e)`` with ``v`` the published M/T velocity and ``a_e`` the
chosen estimator, both read at ``t_k``; ``I`` is the forward-Euler integral of ``v_r - v``,
frozen while ``u`` saturates (clamping anti-windup); ``u`` is held over ``[t_k, t_k+1)``, or one
period later with a computation delay.  Each period the plant is integrated in sub-steps and the
encoder reads its path, so the loop sees exactly what a DSP would: counts and latched edges.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.encoder import quantizer as qz
from lae_jax.encoder.edges import period_readings
from lae_jax.estimators.paper import LAEState, lae_init, lae_step, select_lae
from lae_jax.encoder.mt import MTState, mt_init, mt_output, mt_update
from lae_jax.params import EncoderSpec, LAEGains, SwitchParams
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.peers.lae_edge import crossed_boundary, interpolated_position
from lae_jax.peers.pll import pll_init, pll_step
from lae_jax.peers.timestamp import TimestampParams, _edge_stream, timestamp_init, timestamp_output, timestamp_update
from lae_jax.plant.axis import PlantParams, PlantState, plant_init, plant_period
from lae_jax.validation import check_finite_array, check_nonnegative, check_positive

#: Peers with the step API ``<name>_init(count0, params, spec)``,
#: ``<name>_step(state, count, previous_period_edge, params, spec) -> (state, (a, v))``.
STEP_PEERS = ("kalman", "kalman_edges", "levant", "foaw")
ESTIMATORS = ("nd", "lae", "combined", "lae_edge", "pll", "timestamp") + STEP_PEERS
#: Edge slots per period of the time-stamping estimator in the loop (0.1 m/s is 80 per Ts here).
TIMESTAMP_SLOTS = 128
#: Paper gains of Fig. 15: Kp = 60 V s/m, Ki = 2000 V/m, Ka = 25 V s^2/m.
PAPER_KP, PAPER_KI, PAPER_KA = 60.0, 2000.0, 25.0


class ControllerGains(NamedTuple):
    """PI velocity controller with acceleration feedback (paper eq. 13).

    Parameters
    ----------
    Kp : array
        Proportional gain in V/(m/s).
    Ki : array
        Integral gain in V/m.
    Ka : array
        Acceleration gain in V/(m/s^2).
    u_max : array
        Output saturation in V.
    """

    Kp: object = PAPER_KP
    Ki: object = PAPER_KI
    Ka: object = 0.0
    u_max: object = 10.0


class EstimatorGains(NamedTuple):
    """Tunable parameters of the estimator that feeds the Ka term.

    Parameters
    ----------
    lae : LAEGains
        LAE gains (also those of the edge-interpolated LAE).
    switch : SwitchParams
        Thresholds of the combined estimator.
    peer : PLLParams, optional
        Parameters of a peer estimator feeding Ka (the PLL's bandwidth).
    """

    lae: LAEGains
    switch: SwitchParams = SwitchParams()
    peer: object = None


class LoopConfig(NamedTuple):
    """Static choices of the loop.

    Parameters
    ----------
    estimator : {"nd", "lae", "combined", "lae_edge", "pll"}
        Which acceleration feeds the Ka term (``"lae_edge"``: the LAE on the edge-interpolated
        position, :mod:`lae_jax.peers.lae_edge`; ``"pll"``: the third-order tracking loop,
        :mod:`lae_jax.peers.pll`, with ``EstimatorGains.peer`` its parameters).
    stale_bound : bool
        M/T stale bound (on in the loop, so a stopped mover reads towards zero).
    computation_delay : bool
        Apply ``u`` one period late.
    hysteresis : float
        Hysteresis of the combined rule.
    quantizer : Quantizer
        Count and latch rounding (a surrogate for gradients).
    checkpoint : bool
        Rematerialise the scan body in the backward pass (bounded memory for long gradients).
    timestamp : tuple of int
        ``(n_edges, order, skip)`` of the time-stamping estimator (static sizes).
    """

    estimator: str = "lae"
    stale_bound: bool = True
    computation_delay: bool = False
    hysteresis: float = 0.0
    quantizer: qz.Quantizer = qz.Quantizer()
    checkpoint: bool = False
    timestamp: tuple = (8, 2, 1)


class LoopState(NamedTuple):
    """Carry of the closed-loop scan.

    Attributes
    ----------
    plant : PlantState
        Axis state at ``t_k``.
    mt : MTState
        M/T counter.
    lae : LAEState
        LAE state.
    integral : array
        Integral of the velocity error.
    u_prev : array
        Last command (for the computation delay).
    on_lae : bool array
        Last switching decision (for hysteresis).
    boundary : array
        Count boundary of the latest opening edge (for the edge-interpolated LAE).
    peer : tuple
        State of a peer estimator, empty otherwise.
    last_edge : EncoderReadings
        The previous period's readings row (what the step-API peers take in at ``t_k``).
    """

    plant: PlantState
    mt: MTState
    lae: LAEState
    integral: object
    u_prev: object
    on_lae: object
    boundary: object
    peer: object
    last_edge: object


class LoopResult(NamedTuple):
    """Time responses of the closed loop at the sampling instants ``t_k``.

    Attributes
    ----------
    x, v : array [K]
        True position (m) and velocity (m/s).
    counts : array [K]
        Encoder count.
    v_mt, dv : array [K]
        Published M/T velocity and its latest change.
    published : bool array [K]
        M/T publication instants.
    window_ticks, pulses : array [K]
        Length (ticks) and count difference of the latest published M/T window.
    has_edge, edge_tick, edge_count : array [K]
        The first latched edge of the period ``[t_k, t_k+1)`` (the encoder's readings row).
    a_nd, a_lae, a_e : array [K]
        ND, LAE and the acceleration used by the controller (m/s^2).
    use_lae : bool array [K]
        The combined rule's choice.
    u, u_applied : array [K]
        Command after saturation, and the voltage applied over the period.
    saturated : bool array [K]
        Whether the command saturated.
    integral : array [K]
        Integrator state before its update.
    """

    x: object
    v: object
    counts: object
    v_mt: object
    dv: object
    published: object
    window_ticks: object
    pulses: object
    has_edge: object
    edge_tick: object
    edge_count: object
    a_nd: object
    a_lae: object
    a_e: object
    use_lae: object
    u: object
    u_applied: object
    saturated: object
    integral: object


def check_controller(gains: ControllerGains) -> None:
    """Validate concrete controller gains.

    Parameters
    ----------
    gains : ControllerGains
        Gains to check: Kp, Ki, Ka >= 0 and finite (NaN refused), u_max > 0.
    """
    for name in ("Kp", "Ki", "Ka"):
        check_nonnegative(name, getattr(gains, name))
    check_positive("u_max", gains.u_max, "V")


def _loop_step(state: LoopState, inputs, plant: PlantParams, ctrl: ControllerGains, est: EstimatorGains,
               spec: EncoderSpec, config: LoopConfig, offset):
    v_ref, a_ref, disturbance = inputs
    R, Ts = spec.resolution, spec.Ts
    # -- measurement at t_k
    count = qz.apply(config.quantizer, (state.plant.x + offset) / R)
    seen = mt_output(state.mt, spec, config.stale_bound)
    lae_input = count
    if config.estimator == "lae_edge":
        lae_input = interpolated_position(count, seen, state.boundary, state.mt.age >= 0, spec)
    lae_state, (acc, _, _) = lae_step(state.lae, lae_input, est.lae, Ts)
    a_lae = acc * R
    a_nd = seen.dv / Ts
    on_lae = select_lae(state.on_lae, seen.v, seen.dv, est.switch, config.hysteresis)
    peer_state = state.peer
    if config.estimator == "pll":
        peer_state, (acc_pll, _) = pll_step(state.peer, count, est.peer, Ts)
        a_e = acc_pll * (R / Ts**2)
    elif config.estimator == "timestamp":
        _, acc_ts = timestamp_output(state.peer, TimestampParams(*config.timestamp))
        a_e = acc_ts * (R / spec.clock_period**2)
    elif config.estimator in STEP_PEERS:
        peer_state, (a_e, _) = _peer_step(config.estimator)(state.peer, count, state.last_edge, est.peer, spec)
    else:
        a_e = {"nd": a_nd, "lae": a_lae, "lae_edge": a_lae, "combined": jnp.where(on_lae, a_lae, a_nd)}[config.estimator]
    # -- controller
    err = v_ref - seen.v
    u_raw = ctrl.Kp * err + ctrl.Ki * state.integral + ctrl.Ka * (a_ref - a_e)
    u = jnp.clip(u_raw, -ctrl.u_max, ctrl.u_max)
    saturated = jnp.abs(u_raw) > ctrl.u_max
    integral = jnp.where(saturated, state.integral, state.integral + Ts * err)
    u_applied = state.u_prev if config.computation_delay else u
    # -- plant over the period, and the encoder on its path
    plant_next, path = plant_period(state.plant, u_applied, plant, spec, disturbance)
    scale = spec.substep_period / R
    reading = period_readings((path.x + offset) / R, path.v * scale, spec, config.quantizer)
    mt_next = mt_update(state.mt, seen, reading, spec)
    if config.estimator == "timestamp":  # every edge of the period, not only the first
        stream, _ = _edge_stream(path.x, path.v, offset, spec, TIMESTAMP_SLOTS)
        row = (stream.tick[0], stream.boundary[0], stream.valid[0])
        peer_state = timestamp_update(peer_state, row, TimestampParams(*config.timestamp), spec)
    crossed = jax.lax.stop_gradient(crossed_boundary(count, reading.edge_count))
    boundary = jnp.where(reading.has_edge, crossed, state.boundary)
    out = LoopResult(
        x=state.plant.x, v=state.plant.v, counts=count, v_mt=seen.v, dv=seen.dv, published=seen.published,
        window_ticks=seen.window_ticks, pulses=seen.pulses,
        has_edge=reading.has_edge, edge_tick=reading.edge_tick, edge_count=reading.edge_count,
        a_nd=a_nd, a_lae=a_lae, a_e=a_e, use_lae=on_lae, u=u, u_applied=u_applied, saturated=saturated,
        integral=state.integral,
    )
    last_edge = EncoderReadings(count, reading.has_edge, reading.edge_tick, reading.edge_count)
    return LoopState(plant_next, mt_next, lae_state, integral, u, on_lae, boundary, peer_state, last_edge), out


def _peer_init(name):
    from lae_jax.peers import foaw, kalman, levant

    return {"kalman": kalman.kalman_init, "kalman_edges": kalman.kalman_edges_init,
            "levant": levant.levant_init, "foaw": foaw.foaw_init}[name]


def _peer_step(name):
    from lae_jax.peers import foaw, kalman, levant

    return {"kalman": kalman.kalman_step, "kalman_edges": kalman.kalman_edges_step,
            "levant": levant.levant_step, "foaw": foaw.foaw_step}[name]


def loop_init(x0, spec: EncoderSpec, config: LoopConfig = LoopConfig(), offset=0.0, dtype=None,
              peer_params=None) -> LoopState:
    """Loop at rest at ``x0`` with empty estimator histories.

    Parameters
    ----------
    x0 : float
        Initial position in m.
    spec : EncoderSpec
        Encoder configuration.
    config : LoopConfig
        Static choices (the quantiser rounds the first count).
    offset : float
        Encoder phase in m.
    dtype : dtype, optional
        Floating dtype.
    peer_params : NamedTuple, optional
        Parameters of a step-API peer (``config.estimator`` in :data:`STEP_PEERS`).

    Returns
    -------
    LoopState
    """
    plant = plant_init(x0, dtype)
    count0 = qz.apply(config.quantizer, (plant.x + offset) / spec.resolution)
    zero = jnp.zeros_like(plant.x)
    # the edge-interpolated LAE starts in the middle of the first count, as its kernel does
    lae0 = lae_init(count0 + 0.5) if config.estimator == "lae_edge" else lae_init(count0)
    peer = ()
    if config.estimator == "pll":
        peer = pll_init(count0)
    elif config.estimator == "timestamp":
        peer = timestamp_init(TimestampParams(*config.timestamp), plant.x.dtype)
    elif config.estimator in STEP_PEERS:
        if peer_params is None:
            raise ValueError(f"estimator {config.estimator!r} in the loop needs EstimatorGains(peer=...) parameters")
        peer = _peer_init(config.estimator)(count0, peer_params, spec)
    no_edge = EncoderReadings(count0, jnp.zeros((), bool), zero, count0)
    return LoopState(plant, mt_init(plant.x.dtype), lae0, zero, zero, jnp.ones((), bool), count0, peer, no_edge)


def rollout(state: LoopState, v_ref, a_ref, disturbance, plant: PlantParams, controller: ControllerGains,
            estimator: EstimatorGains, spec: EncoderSpec, config: LoopConfig = LoopConfig(), offset=0.0):
    """Scan the loop from a given state (the kernel under :func:`closed_loop`).

    Exposed so that long horizons can be cut into segments (truncated back-propagation,
    multiple shooting) by the tuning code.

    Parameters
    ----------
    state : LoopState
        State at the first instant (see :func:`loop_init`).
    v_ref, a_ref, disturbance : array [K]
        Reference velocity, acceleration and input disturbance force.
    plant, controller, estimator, spec, config, offset
        As in :func:`closed_loop`.

    Returns
    -------
    tuple
        ``(final_state, LoopResult)``.
    """
    step = partial(_loop_step, plant=plant, ctrl=controller, est=estimator, spec=spec, config=config, offset=offset)
    if config.checkpoint:
        step = jax.checkpoint(step)
    return jax.lax.scan(step, state, (v_ref, a_ref, disturbance))


@partial(jax.jit, static_argnames=("spec", "config"))
def _closed_loop(v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, x0, offset):
    init = loop_init(x0, spec, config, offset, v_ref.dtype, estimator.peer)
    return rollout(init, v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, offset)[1]


def closed_loop(
    v_ref,
    a_ref,
    plant: PlantParams,
    controller: ControllerGains,
    estimator: EstimatorGains,
    spec: EncoderSpec,
    *,
    config: LoopConfig = LoopConfig(),
    x0=0.0,
    offset=0.0,
    disturbance=None,
) -> LoopResult:
    """Simulate the velocity loop with acceleration feedback.

    Parameters
    ----------
    v_ref, a_ref : array [K]
        Reference velocity (m/s) and acceleration (m/s^2) at ``t_k = k*Ts``.
    plant : PlantParams
        The axis.
    controller : ControllerGains
        Kp, Ki, Ka and the saturation.
    estimator : EstimatorGains
        LAE gains and switching thresholds.
    spec : EncoderSpec
        Encoder, sampling and sub-steps.
    config : LoopConfig
        Static choices (estimator, stale bound, delay, surrogates, checkpointing).
    x0 : float
        Initial position in m (the axis starts at rest).
    offset : float
        Encoder phase in m.
    disturbance : array [K], optional
        Extra force in N over each period.

    Returns
    -------
    LoopResult
        Time-major responses of length K.
    """
    if config.estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {config.estimator!r}")
    if config.estimator in ("pll",) + STEP_PEERS and estimator.peer is None:
        raise ValueError(f"estimator {config.estimator!r} in the loop needs EstimatorGains(peer=...) parameters")
    if jnp.ndim(v_ref) != 1 or jnp.shape(v_ref) != jnp.shape(a_ref):
        raise ValueError(f"v_ref and a_ref must be 1-D of equal length, got {jnp.shape(v_ref)} and {jnp.shape(a_ref)}")
    check_finite_array("v_ref", v_ref)
    check_finite_array("a_ref", a_ref)
    check_controller(controller)
    v_ref = jnp.asarray(v_ref)
    a_ref = jnp.asarray(a_ref, v_ref.dtype)
    disturbance = jnp.zeros_like(v_ref) if disturbance is None else jnp.asarray(disturbance, v_ref.dtype)
    if disturbance.shape != v_ref.shape:
        raise ValueError(f"disturbance must have the shape of v_ref {v_ref.shape}, got {disturbance.shape}")
    return _closed_loop(v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, x0, offset)
