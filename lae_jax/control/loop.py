"""The velocity loop of paper Sec. IV (eq. 13) as one differentiable ``lax.scan`` kernel.

``u = Kp*(v_r - v) + Ki*I + Ka*(a_r - a_e)`` with ``v`` the published M/T velocity and ``a_e`` the
chosen estimator, both read at ``t_k``; ``I`` is the forward-Euler integral of ``v_r - v``,
frozen while ``u`` saturates (clamping anti-windup); ``u`` is held over ``[t_k, t_k+1)``, or one
period later with a computation delay.  The loop runs the whole family of
:mod:`lae_jax.control.law`: the PD position law ``u = kp*kv*(x_r - x_m) - kv*v + Ka*(a_r - a_e)``
too, and ``v`` may be a difference of the measured positions (``LoopConfig.law``); the
acceleration fed to Ka is always the estimator's ``a_e`` (docs/closed_loop.md).  Each period the plant is integrated in sub-steps and the
encoder reads its path, so the loop sees exactly what a DSP would: counts and latched edges.
The estimators run through :mod:`lae_jax.estimators.interface`: the one that feeds Ka, and the
paper's pair (ND, LAE, rule) that the loop records whatever feeds Ka.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.encoder import quantizer as qz
from lae_jax.encoder.edges import period_readings
from lae_jax.estimators.interface import Reading, check_estimator
from lae_jax.estimators.paper import LAE, ND, Combined, CombinedGains
from lae_jax.encoder.mt import MTState, mt_init, mt_output, mt_update
from lae_jax.params import EncoderSpec, LAEGains, SwitchParams
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.peers.foaw import FOAW
from lae_jax.peers.kalman import Kalman, KalmanEdges
from lae_jax.peers.lae_edge import LAEEdge
from lae_jax.peers.lae_edge_blend import LAEEdgeBlend
from lae_jax.peers.levant import Levant
from lae_jax.peers.pll import PLL
from lae_jax.peers.timestamp import EdgeStream, Timestamp, TimestampParams, edge_rows
from lae_jax.constants import PAPER_KA, PAPER_KI, PAPER_KP  # noqa: F401  (re-exported)
from lae_jax.control.law import (
    PAPER_LAW,
    ControllerLaw,
    PDPosition,
    PIVelocity,
    check_controller,
    check_law,
    differences,
    pd_unsaturated,
    pi_velocity,
)
from lae_jax.plant.axis import PlantState, RigOptions, check_options, delayed_inputs, plant_init, plant_period
from lae_jax.plant.effects import (RigModel, absent_forces, disturbance as input_disturbance, has_effect, periodic,
                                   without_forces)
from lae_jax.validation import check_finite_array, is_concrete

#: Edge slots per period of the time-stamping estimator in the loop (0.1 m/s is 80 per Ts here).
TIMESTAMP_SLOTS = 128
#: The loop's default controller gains: the PI velocity law of :mod:`lae_jax.control.law` (the
#: loop also takes :class:`lae_jax.control.law.PDPosition`).
ControllerGains = PIVelocity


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


def _peer_params(gains: EstimatorGains, name: str):
    if gains.peer is None:
        raise ValueError(f"estimator {name!r} in the loop needs EstimatorGains(peer=...) parameters")
    return gains.peer


#: Loop estimators by name: ``name -> (configuration from (LoopConfig, spec), its params from
#: EstimatorGains)``; the loop itself only sees the configuration (lae_jax.estimators.interface).
_BY_NAME = {
    "nd": (lambda c, s: ND(s), lambda g: None),
    "lae": (lambda c, s: LAE(s), lambda g: g.lae),
    "combined": (lambda c, s: Combined(s, hysteresis=c.hysteresis), lambda g: CombinedGains(g.lae, g.switch)),
    "lae_edge": (lambda c, s: LAEEdge(s), lambda g: g.lae),
    "lae_edge_blend": (lambda c, s: LAEEdgeBlend(s), lambda g: _peer_params(g, "lae_edge_blend")),
    "pll": (lambda c, s: PLL(s), lambda g: _peer_params(g, "pll")),
    "timestamp": (lambda c, s: Timestamp(s, TimestampParams(*c.timestamp), TIMESTAMP_SLOTS), lambda g: None),
    "kalman": (lambda c, s: Kalman(s), lambda g: _peer_params(g, "kalman")),
    "kalman_edges": (lambda c, s: KalmanEdges(s), lambda g: _peer_params(g, "kalman_edges")),
    "levant": (lambda c, s: Levant(s), lambda g: _peer_params(g, "levant")),
    "foaw": (lambda c, s: FOAW(s), lambda g: _peer_params(g, "foaw")),
}
ESTIMATORS = tuple(_BY_NAME)


def loop_estimator(config, spec: EncoderSpec):
    """The estimator configuration that feeds Ka, from ``config.estimator``.

    Parameters
    ----------
    config : LoopConfig
        ``estimator`` is a name of :data:`ESTIMATORS` or a configuration of
        :mod:`lae_jax.estimators.interface` (used as it is).
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    configuration
        Hashable estimator with ``init``/``step``.
    """
    if isinstance(config.estimator, str):
        if config.estimator not in _BY_NAME:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {config.estimator!r}")
        return _BY_NAME[config.estimator][0](config, spec)
    check_estimator(config.estimator)
    return config.estimator


def loop_params(config, gains: EstimatorGains):
    """The params of the estimator that feeds Ka, out of the loop's gains.

    Parameters
    ----------
    config : LoopConfig
        Names the estimator (a configuration object takes ``gains.peer``).
    gains : EstimatorGains
        LAE gains, thresholds and peer parameters.

    Returns
    -------
    pytree
        What the estimator's ``step`` takes as ``params``.
    """
    if isinstance(config.estimator, str):
        return _BY_NAME[config.estimator][1](gains)
    return gains.peer


def paper_monitor(config, spec: EncoderSpec) -> Combined:
    """The paper's pair the loop records whatever feeds Ka: ND, the LAE and the hard rule.

    Parameters
    ----------
    config : LoopConfig
        Gives the hysteresis.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    Combined
    """
    return Combined(spec, hysteresis=config.hysteresis)


class LoopConfig(NamedTuple):
    """Static choices of the loop.

    Parameters
    ----------
    estimator : str or estimator configuration
        Which acceleration feeds the Ka term: a name of :data:`ESTIMATORS` (``"lae_edge"``: the
        LAE on the edge-interpolated position, :mod:`lae_jax.peers.lae_edge`; ``"pll"``, the
        Kalman filters, ``"levant"``, ``"foaw"`` and ``"lae_edge_blend"`` take
        ``EstimatorGains.peer`` as their parameters), or any configuration of :mod:`lae_jax.estimators.interface`, which then
        takes ``EstimatorGains.peer``.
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
    plant : lae_jax.plant.axis.RigOptions
        Plant and count choices (default: the paper loop's; ``count = "round"`` is the floor
        count with half a count of extra phase).
    law : lae_jax.control.law.ControllerLaw
        The controller's velocity (``"mt"``: the M/T velocity; ``"central"``, ``"backward"``:
        differences of the measured positions) and Ka convention; Ka always acts on ``a_e``.  No
        velocity filter (``velocity_filter_hz = 0``; a nonzero one is refused).
    input_delay_periods : int
        Applied commands kept for the rig's input delay, in periods: the plant receives them
        delayed by ``plant.input_delay`` (at most this many periods), averaged over each sub-step
        (:func:`lae_jax.plant.axis.delayed_inputs`); 0: no input delay.
    encoder_cyclic : bool
        The encoder reads ``x + encoder_cyclic(x)`` (counts and edges), not ``x``.
    input_disturbance : bool
        The rig's ``input_disturbance(t_k)`` (in units of u) is added to the applied command,
        then clipped at ``u_max``, as :mod:`lae_jax.plant.rigsim` does.

    The three effects are static switches (:func:`loop_effects` sets them from a model), so a
    rig without them pays nothing; :func:`closed_loop` refuses a rig whose effect is switched off.
    """

    estimator: str = "lae"
    stale_bound: bool = True
    computation_delay: bool = False
    hysteresis: float = 0.0
    quantizer: qz.Quantizer = qz.Quantizer()
    checkpoint: bool = False
    timestamp: tuple = (8, 2, 1)
    plant: RigOptions = RigOptions()
    law: ControllerLaw = PAPER_LAW
    input_delay_periods: int = 0
    encoder_cyclic: bool = False
    input_disturbance: bool = False


def loop_effects(plant: RigModel, Ts: float, spread: float = 0.0) -> dict:
    """The :class:`LoopConfig` switches that simulate a model's input delay, disturbance and cyclic error.

    Parameters
    ----------
    plant : lae_jax.plant.effects.RigModel
        Nominal model, or a batch of drawn plants (concrete; the longest delay counts).
    Ts : float
        Sampling period in s.
    spread : float
        Relative spread of draws still to come from a nominal model (the buffer holds the
        longest of them).

    Returns
    -------
    dict
        ``input_delay_periods``, ``encoder_cyclic``, ``input_disturbance``.
    """
    delay = float(np.max(np.asarray(plant.input_delay))) * (1.0 + float(spread or 0.0))
    return {"input_delay_periods": int(math.ceil(delay / Ts - 1e-9)) if delay > 0 else 0,
            "encoder_cyclic": has_effect(plant, "encoder_cyclic"),
            "input_disturbance": has_effect(plant, "input_disturbance")}


def check_effects(plant: RigModel, config: LoopConfig, Ts: float) -> None:
    """Raise ValueError when a concrete rig has an effect the loop's switches leave out.

    Parameters
    ----------
    plant : lae_jax.plant.effects.RigModel
        The rig (not checked while traced).
    config : LoopConfig
        Its switches.
    Ts : float
        Sampling period in s.
    """
    if not all(is_concrete(leaf) for leaf in jax.tree_util.tree_leaves(plant)):
        return
    need = loop_effects(plant, Ts)
    if need["input_delay_periods"] > config.input_delay_periods:
        raise ValueError(f"plant.input_delay = {float(np.max(plant.input_delay))!r} s needs "
                         f"config.input_delay_periods >= {need['input_delay_periods']} (it is "
                         f"{config.input_delay_periods}); lae_jax.control.loop.loop_effects sets it from the model")
    for name in ("encoder_cyclic", "input_disturbance"):
        if need[name] and not getattr(config, name):
            raise ValueError(f"plant.{name} is nonzero but config.{name} is False: the loop would leave it out "
                             "(lae_jax.control.loop.loop_effects sets the switches from the model)")


class InputHistory(NamedTuple):
    """The applied commands the delayed input reads.

    Attributes
    ----------
    buf : array [D]
        ``buf[-1]`` the latest applied command, ``buf[-1-i]`` the one ``i`` periods before.
    started : bool array
        False before the first command (then the buffer is filled with it, the rig
        simulation's "u[0] before the log starts").
    """

    buf: object
    started: object


class LoopState(NamedTuple):
    """Carry of the closed-loop scan.

    Attributes
    ----------
    plant : PlantState
        Axis state at ``t_k``.
    mt : MTState
        M/T counter.
    monitor : CombinedState
        State of the paper's pair the loop records (:func:`paper_monitor`).
    integral : array
        Integral of the velocity error.
    u_prev : array
        Last command (for the computation delay).
    estimator : pytree
        State of the estimator that feeds Ka (:func:`loop_estimator`).
    last_edge : EncoderReadings
        The previous period's readings row (its first edge goes into the next :class:`Reading`).
    last_slots : EdgeStream or None
        Every edge of the previous period, for an estimator with ``needs_edge_slots > 0``.
    xm1, xm2 : array
        Measured positions at ``t_k-1`` and ``t_k-2`` (:func:`measured_position`; both the
        first measurement before the start), for the "central" and "backward" velocities.
    inputs : InputHistory or None
        The applied commands, with ``config.input_delay_periods > 0``.
    """

    plant: PlantState
    mt: MTState
    monitor: object
    integral: object
    u_prev: object
    estimator: object
    last_edge: object
    last_slots: object
    xm1: object
    xm2: object
    inputs: object = None


class LoopEstimators(NamedTuple):
    """The loop's estimators, resolved from :class:`LoopConfig` and :class:`EstimatorGains`.

    Attributes
    ----------
    chosen : estimator configuration
        Feeds the Ka term.
    params : pytree
        Its params.
    monitor : Combined
        The paper's pair the loop records (ND, LAE, the rule).
    monitor_params : CombinedGains
        Its params.
    """

    chosen: object
    params: object
    monitor: object
    monitor_params: object


def loop_estimators(config, spec: EncoderSpec, gains: EstimatorGains) -> LoopEstimators:
    """Resolve the loop's estimators once, at the loop's boundary.

    Parameters
    ----------
    config : LoopConfig
        Names the estimator.
    spec : EncoderSpec
        Encoder and sampling.
    gains : EstimatorGains
        LAE gains, thresholds and peer parameters.

    Returns
    -------
    LoopEstimators
    """
    return LoopEstimators(loop_estimator(config, spec), loop_params(config, gains), paper_monitor(config, spec),
                          CombinedGains(gains.lae, gains.switch))


def _reading(count, seen, last_edge: EncoderReadings, slots) -> Reading:
    """What the estimators get at ``t_k``: the count, the M/T output and the previous period's edges."""
    return Reading(count, seen.v, seen.dv, seen.published, seen.window_ticks, seen.pulses, seen.open_ticks,
                   last_edge.has_edge, last_edge.edge_tick, last_edge.edge_count, slots)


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
        Integrator state before its update (zero for the PD position law).
    edge_overflow : bool array [K]
        The period held more edges than the estimator's edge slots (always False for an
        estimator without them); :func:`closed_loop` and
        :func:`lae_jax.control.batch.loop_batch` raise on it when called outside a trace.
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
    edge_overflow: object


def check_edge_slots(res: LoopResult, config) -> None:
    """Raise when a period of a concrete loop result held more edges than the estimator's slots.

    The scan cannot raise, so the kernel drops the excess edges and flags the period; the
    Python layers call this on their result so that nothing is lost silently.

    Parameters
    ----------
    res : LoopResult
        Any batch shape.
    config : LoopConfig
        The loop's choices (names the estimator and its slots in the message).

    Raises
    ------
    ValueError
        When any period is flagged.
    """
    flags = res.edge_overflow
    if is_concrete(flags) and bool(jnp.any(flags)):
        n = int(jnp.sum(flags))
        raise ValueError(f"{n} controller period(s) held more encoder edges than the {config.estimator!r} "
                         f"estimator's edge slots: its edge stream would lose edges; give it more slots or "
                         "lower the reference speed")


def measured_position(count, spec: EncoderSpec, config, offset):
    """The measured position ``x_m`` the PD law and the position differences see.

    ``x_m = R*count - phase``, with ``phase`` the encoder phase of :func:`closed_loop`: the
    count in the plant's frame.  With ``count = "floor"`` (``phase = offset``) ``x - R < x_m <= x``;
    with ``"round"`` the kernel's ``offset`` carries half a count more (``phase = offset - R/2``)
    and ``|x_m - x| <= R/2``.

    Parameters
    ----------
    count : array
        Encoder count (float).
    spec : EncoderSpec
        Gives the resolution R.
    config : LoopConfig
        Gives the count convention.
    offset : float
        The kernel's encoder phase in m (:func:`rollout`'s).

    Returns
    -------
    array
        ``x_m`` in m.
    """
    R = spec.resolution
    phase = offset - 0.5 * R if config.plant.count == "round" else offset
    return R * count - phase


def _control(ctrl, config: LoopConfig, state: LoopState, seen, x_m, v_ref, a_ref, x_ref, a_e, Ts):
    """The controller at ``t_k``: ``(u, saturated, integral_next)``."""
    if config.law.velocity == "mt":
        v = seen.v
    else:  # the differences' acceleration is not used: Ka acts on the estimator's a_e
        v, _ = differences(x_m, state.xm1, state.xm2, Ts, config.law.velocity)
    if isinstance(ctrl, PDPosition):
        raw = pd_unsaturated(ctrl, x_ref, x_m, v, a_ref, a_e, config.law)
        return jnp.clip(raw, -ctrl.u_max, ctrl.u_max), jnp.abs(raw) > ctrl.u_max, state.integral
    return pi_velocity(ctrl, v_ref, v, a_ref, a_e, state.integral, Ts, config.law)


def _encoder_frame(x, v, plant: RigModel, config: LoopConfig):
    """Position and velocity as the encoder reads them: with its cyclic error when switched on."""
    if not config.encoder_cyclic:
        return x, v
    cyc = plant.encoder_cyclic
    slope = cyc.amplitude * (2 * math.pi / cyc.period) * jnp.cos((2 * math.pi) * x / cyc.period + cyc.phase)
    return x + periodic(x, cyc), v * (1.0 + slope)


def _plant_input(state: LoopState, u_applied, u_dist, plant: RigModel, ctrl, spec: EncoderSpec, config: LoopConfig):
    """What the plant receives over the period, the period's mean of it and the next command history."""
    if config.input_disturbance:  # the rig's disturbance rides on the command, as in the rig simulation
        u_applied = jnp.clip(u_applied + u_dist, -ctrl.u_max, ctrl.u_max)
    if not config.input_delay_periods:
        return u_applied, u_applied, state.inputs
    hist = state.inputs
    pushed = jnp.concatenate([hist.buf[1:], u_applied[None]])
    buf = jnp.where(hist.started, pushed, jnp.full_like(hist.buf, u_applied))
    u_in = delayed_inputs(buf, plant.input_delay / spec.Ts, spec.substeps)
    return u_in, jnp.mean(u_in), InputHistory(buf, jnp.ones((), bool))


def _loop_step(state: LoopState, inputs, plant: RigModel, ctrl, est: LoopEstimators,
               spec: EncoderSpec, config: LoopConfig, offset):
    v_ref, a_ref, disturbance, x_ref, u_dist = inputs
    R, Ts = spec.resolution, spec.Ts
    # -- measurement at t_k
    x_enc, _ = _encoder_frame(state.plant.x, state.plant.v, plant, config)
    count = qz.apply(config.quantizer, (x_enc + offset) / R)
    x_m = measured_position(count, spec, config, offset)
    seen = mt_output(state.mt, spec, config.stale_bound)
    now = _reading(count, seen, state.last_edge, state.last_slots)
    monitor_state, paper = est.monitor.step(state.monitor, now, est.monitor_params)
    a_nd, a_lae, on_lae = paper.aux.a_nd, paper.aux.a_lae, paper.aux.use_lae
    chosen_state, chosen = est.chosen.step(state.estimator, now, est.params)
    a_e = chosen.a
    # -- controller: PI or PD on the chosen velocity, Ka (a_r - a_e)
    u, saturated, integral = _control(ctrl, config, state, seen, x_m, v_ref, a_ref, x_ref, a_e, Ts)
    u_in, u_applied, inputs_next = _plant_input(state, state.u_prev if config.computation_delay else u, u_dist,
                                                plant, ctrl, spec, config)
    # -- plant over the period, and the encoder on its path
    plant_next, path = plant_period(state.plant, u_in, plant, spec, disturbance, options=config.plant)
    path_x, path_v = _encoder_frame(path.x, path.v, plant, config)
    scale = spec.substep_period / R
    reading = period_readings((path_x + offset) / R, path_v * scale, spec, config.quantizer)
    mt_next = mt_update(state.mt, seen, reading, spec)
    slots = state.last_slots
    overflow = jnp.zeros((), bool)
    if est.chosen.needs_edge_slots:  # every edge of the period, not only the first
        stream, most = edge_rows(path_x, path_v, offset, spec, est.chosen.needs_edge_slots)
        slots = jax.tree_util.tree_map(lambda f: f[0], stream)
        overflow = most[0] > est.chosen.needs_edge_slots
    out = LoopResult(
        x=state.plant.x, v=state.plant.v, counts=count, v_mt=seen.v, dv=seen.dv, published=seen.published,
        window_ticks=seen.window_ticks, pulses=seen.pulses,
        has_edge=reading.has_edge, edge_tick=reading.edge_tick, edge_count=reading.edge_count,
        a_nd=a_nd, a_lae=a_lae, a_e=a_e, use_lae=on_lae, u=u, u_applied=u_applied, saturated=saturated,
        integral=state.integral, edge_overflow=overflow,
    )
    last_edge = EncoderReadings(count, reading.has_edge, reading.edge_tick, reading.edge_count)
    return LoopState(plant_next, mt_next, monitor_state, integral, u, chosen_state, last_edge, slots, x_m,
                     state.xm1, inputs_next), out


def loop_init(x0, spec: EncoderSpec, config: LoopConfig = LoopConfig(), offset=0.0, dtype=None,
              peer_params=None, gains: EstimatorGains | None = None, plant: RigModel | None = None) -> LoopState:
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
        The kernel's encoder phase in m (:func:`rollout`'s).
    dtype : dtype, optional
        Floating dtype.
    peer_params : NamedTuple, optional
        Parameters of a peer estimator (``EstimatorGains.peer``), when ``gains`` is not given.
    gains : EstimatorGains, optional
        The loop's estimator gains (what the estimators' ``init`` may read).
    plant : RigModel, optional
        The rig, required when ``config.encoder_cyclic`` (the first count reads its cyclic error).

    Returns
    -------
    LoopState
    """
    rig = plant
    if config.encoder_cyclic and rig is None:
        raise ValueError("config.encoder_cyclic needs the rig (plant=) for the first count")
    plant = plant_init(x0, dtype)
    x_enc, _ = _encoder_frame(plant.x, plant.v, rig, config)
    count0 = qz.apply(config.quantizer, (x_enc + offset) / spec.resolution)
    zero = jnp.zeros_like(plant.x)
    est = loop_estimators(config, spec, gains if gains is not None else EstimatorGains(None, SwitchParams(), peer_params))
    mt0 = mt_init(plant.x.dtype)
    no_edge = EncoderReadings(count0, jnp.zeros((), bool), zero, count0)
    P = est.chosen.needs_edge_slots
    slots = None
    if P:
        empty = jnp.zeros((P,), plant.x.dtype)
        slots = EdgeStream(empty, empty, jnp.zeros((P,), bool), jnp.zeros((), jnp.int32))
    first = _reading(count0, mt_output(mt0, spec, config.stale_bound), no_edge, slots)
    monitor = est.monitor.init(est.monitor_params, first)
    xm0 = measured_position(count0, spec, config, offset)
    inputs = None
    if config.input_delay_periods:
        inputs = InputHistory(jnp.zeros((config.input_delay_periods + 2,), plant.x.dtype), jnp.zeros((), bool))
    return LoopState(plant, mt0, monitor, zero, zero, est.chosen.init(est.params, first), no_edge, slots, xm0, xm0,
                     inputs)


def rollout(state: LoopState, v_ref, a_ref, disturbance, plant: RigModel, controller: ControllerGains,
            estimator: EstimatorGains, spec: EncoderSpec, config: LoopConfig = LoopConfig(), offset=0.0, *,
            x_ref=None, t0=0.0):
    """Scan the loop from a given state (the kernel under :func:`closed_loop`).

    Exposed so that long horizons can be cut into segments (truncated back-propagation,
    multiple shooting) by the tuning code.

    Parameters
    ----------
    state : LoopState
        State at the first instant (see :func:`loop_init`).
    v_ref, a_ref, disturbance : array [K]
        Reference velocity, acceleration and input disturbance force.
    plant, controller, estimator, spec, config
        As in :func:`closed_loop`.
    offset : float
        The kernel's encoder phase in m: :func:`closed_loop`'s, plus ``R/2`` with
        ``count = "round"``.
    x_ref : array [K], optional
        Reference position in m; required by :class:`lae_jax.control.law.PDPosition` (a
        segment's own, e.g. from :func:`reference_position`), ignored by the PI law.
    t0 : float
        Time of the first instant in s (where the rig's input disturbance is read; a segment's own).

    Returns
    -------
    tuple
        ``(final_state, LoopResult)``.
    """
    est = loop_estimators(config, spec, estimator)
    if isinstance(controller, PDPosition) and x_ref is None:
        raise ValueError("x_ref is required by the PDPosition controller (see reference_position)")
    if not isinstance(controller, PDPosition):
        x_ref = None  # the PI law reads no position reference
    step = partial(_loop_step, plant=plant, ctrl=controller, est=est, spec=spec, config=config, offset=offset)
    if config.checkpoint:
        step = jax.checkpoint(step)
    u_dist = None
    if config.input_disturbance:
        t = t0 + spec.Ts * jnp.arange(jnp.shape(v_ref)[0], dtype=jnp.asarray(v_ref).dtype)
        u_dist = input_disturbance(t, plant.input_disturbance)
    return jax.lax.scan(step, state, (v_ref, a_ref, disturbance, x_ref, u_dist))


def reference_position(v_ref, Ts, x0=0.0):
    """The default position reference: the trapezoidal integral of ``v_ref`` from ``x0``.

    ``x_ref[0] = x0``, ``x_ref[k] = x0 + Ts * sum_{j<k} (v_ref[j] + v_ref[j+1]) / 2``: where a
    mover starting at ``x0`` that tracked ``v_ref`` (piecewise linear between the instants)
    would be at ``t_k``.

    Parameters
    ----------
    v_ref : array [K]
        Reference velocity in m/s at ``t_k``.
    Ts : float
        Sampling period in s.
    x0 : float
        Initial position in m.

    Returns
    -------
    array [K]
        ``x_ref`` in m, in the dtype of ``v_ref``.
    """
    v_ref = jnp.asarray(v_ref)
    steps = jnp.cumsum(0.5 * Ts * (v_ref[1:] + v_ref[:-1]))
    return jnp.asarray(x0, v_ref.dtype) + jnp.concatenate([jnp.zeros((1,), v_ref.dtype), steps])


@partial(jax.jit, static_argnames=("spec", "config", "absent"))
def _closed_loop(v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, x0, offset, x_ref, absent=()):
    plant = without_forces(plant, absent)  # the traced rig's known zeros, so the sub-steps skip them
    init = loop_init(x0, spec, config, offset, v_ref.dtype, gains=estimator, plant=plant)
    if isinstance(controller, PDPosition) and x_ref is None:
        x_ref = reference_position(v_ref, spec.Ts, x0)
    return rollout(init, v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, offset,
                   x_ref=x_ref)[1]


def closed_loop(
    v_ref,
    a_ref,
    plant: RigModel,
    controller: ControllerGains,
    estimator: EstimatorGains,
    spec: EncoderSpec,
    *,
    config: LoopConfig = LoopConfig(),
    x0=0.0,
    offset=0.0,
    disturbance=None,
    x_ref=None,
) -> LoopResult:
    """Simulate the velocity (or position) loop with acceleration feedback.

    Parameters
    ----------
    v_ref, a_ref : array [K]
        Reference velocity (m/s) and acceleration (m/s^2) at ``t_k = k*Ts``.
    plant : lae_jax.plant.effects.RigModel
        The axis (see :func:`lae_jax.plant.axis.plant_params`).
    controller : PIVelocity or PDPosition
        The law of :mod:`lae_jax.control.law` and its gains (``ControllerGains`` is the PI law):
        Kp, Ki, Ka, or kp, kv, Ka, and the saturation.
    estimator : EstimatorGains
        LAE gains and switching thresholds, and the parameters of a peer estimator
        (:func:`loop_params`).
    spec : EncoderSpec
        Encoder, sampling and sub-steps.
    config : LoopConfig
        Static choices (estimator, stale bound, delay, surrogates, checkpointing).
    x0 : float
        Initial position in m (the axis starts at rest).
    offset : float
        Encoder phase in m: counts are ``floor((x + offset)/R)`` (``round`` with
        ``count = "round"``), and the measured position is ``R*count - offset``.
    disturbance : array [K], optional
        Extra force in N over each period.
    x_ref : array [K], optional
        Reference position in m at ``t_k`` for the PD position law (default
        :func:`reference_position` of ``v_ref`` from ``x0``); ignored by the PI law.

    Returns
    -------
    LoopResult
        Time-major responses of length K.
    """
    loop_estimators(config, spec, estimator)  # an unknown name or missing peer parameters raise here
    if jnp.ndim(v_ref) != 1 or jnp.shape(v_ref) != jnp.shape(a_ref):
        raise ValueError(f"v_ref and a_ref must be 1-D of equal length, got {jnp.shape(v_ref)} and {jnp.shape(a_ref)}")
    check_finite_array("v_ref", v_ref)
    check_finite_array("a_ref", a_ref)
    check_controller(controller)
    check_options(config.plant)
    check_law(config.law, Ts=spec.Ts)
    check_effects(plant, config, spec.Ts)
    if config.law.velocity_filter_hz:  # the loop carries no filter state; the rig simulation does
        raise ValueError(f"config.law.velocity_filter_hz = {config.law.velocity_filter_hz!r} Hz: the tuning loop "
                         "feeds back the unfiltered difference only; a filtered velocity is simulated by "
                         "lae_jax.plant.rigsim.simulate_closed_loop")
    if config.plant.count == "round":  # round(x/R) = floor(x/R + 1/2): half a count more phase
        offset = offset + 0.5 * spec.resolution
    v_ref = jnp.asarray(v_ref)
    a_ref = jnp.asarray(a_ref, v_ref.dtype)
    disturbance = jnp.zeros_like(v_ref) if disturbance is None else jnp.asarray(disturbance, v_ref.dtype)
    if disturbance.shape != v_ref.shape:
        raise ValueError(f"disturbance must have the shape of v_ref {v_ref.shape}, got {disturbance.shape}")
    if x_ref is not None and isinstance(controller, PDPosition):
        if jnp.shape(x_ref) != v_ref.shape:
            raise ValueError(f"x_ref must have the shape of v_ref {v_ref.shape}, got {jnp.shape(x_ref)}")
        check_finite_array("x_ref", x_ref)
        x_ref = jnp.asarray(x_ref, v_ref.dtype)
    else:
        x_ref = None  # computed in the kernel for the PD law; the PI law reads none
    res = _closed_loop(v_ref, a_ref, disturbance, plant, controller, estimator, spec, config, x0, offset, x_ref,
                       absent=absent_forces(plant))
    check_edge_slots(res, config)
    return res
