"""Objectives of the tuning: pure functions of the gains, vmapped over profiles and plant draws.

* Open loop: RMS acceleration error of the chosen estimator over a batch of the default profile
  family (pooled over all samples after the first 50 ms), plus weighted RMS errors in the
  low-velocity and low-acceleration regions.  The encoder and the M/T method do not depend on the
  estimator gains, so their readings are computed once (hard quantiser) and reused.
* Closed loop: on the calibration profile, over random draws of the plant and of the encoder
  phase, the stop region at the reversal, the velocity tracking error, the ripple that
  ``Ka*a_e`` puts into ``u`` and the time in saturation; and the margins of the linearised loop.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.estimators.interface import Reading, run_columns
from lae_jax.estimators.paper import LAE, Combined, CombinedGains, check_switch, nd
from lae_jax.plant.friction import FrictionParams
from lae_jax.estimators.gains import lae_gains
from lae_jax.control.linear import margins
from lae_jax.control.loop import ControllerGains, EstimatorGains, LoopConfig, closed_loop
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import EncoderSpec, SwitchParams
from lae_jax.plant.axis import PlantParams
from lae_jax.plant.rig import calibration_reference, paper_controller, paper_rig

from tuning.optim.space import TunableGains

#: Multiplicative ranges of the plant draws (uniform), and the ratio Fs/Fc.
PLANT_RANGES = {
    "mass": (0.8, 1.2),
    "coulomb": (0.5, 1.5),
    "static_ratio": (1.1, 1.5),
    "viscous": (0.5, 1.5),
    "back_emf": (0.9, 1.1),
}
#: Limits the closed-loop tuning must respect (the objective carries them as penalties).
LIMITS = {
    "ripple_rms_v": 0.5,  # RMS of u's high-pass part (what Ka*a_e adds), V
    "saturation_fraction": 0.01,  # share of samples with |u| at u_max
    "gain_margin_db": 6.0,  # linearised loop
    "phase_margin_deg": 12.0,
}
CLOSED_LOOP_DURATION_S = 4.0  # reversals at 1.25 s and 3.75 s
#: Ka acts on the LAE output in the loop (paper Fig. 14): ND's noise times Ka saturates u.
LOOP_ESTIMATOR = "lae"
CLOSED_LOOP_SETTLE_S = 2.0  # only the second reversal counts


class EstimationSet(NamedTuple):
    """Encoder readings and truth of a batch of profiles, time-major ``[K, B]``.

    Attributes
    ----------
    counts, v, dv, a_nd : array [K, B]
        Counts, M/T velocity and its change, ND (fixed by the encoder).
    a_true, v_true : array [K, B]
        Truth at the sampling instants.
    keep, low_acc, low_vel : bool array [K, B]
        Samples after 50 ms, and the two regions of DESIGN.md section 4.
    readings : EncoderReadings
        The hard encoder readings ([K, B] fields), for estimators that use edges.
    path_x, path_v : array [K*substeps + 1, B]
        The true motion on the sub-step grid (for estimators that need every edge).
    offsets : array [B]
        Encoder phases in metres.
    """

    counts: object
    v: object
    dv: object
    a_nd: object
    a_true: object
    v_true: object
    keep: object
    low_acc: object
    low_vel: object
    readings: object = None
    path_x: object = None
    path_v: object = None
    offsets: object = None


def estimation_set(key, n_profiles: int, n_periods: int, spec: EncoderSpec, vmax: float = 0.1,
                   stale_bound: bool = True) -> EstimationSet:
    """Draw profiles of the default family and read them with the hard encoder.

    Parameters
    ----------
    key : jax.Array
        PRNG key (profiles and encoder phases are drawn from it).
    n_profiles : int
        Profiles in the batch, >= 1.
    n_periods : int
        Sampling periods per profile, >= 200.
    spec : EncoderSpec
        Encoder and sampling.
    vmax : float
        Peak speed bound of the family in m/s.
    stale_bound : bool
        M/T stale bound (on, as deployed in the loop).

    Returns
    -------
    EstimationSet
    """
    if not isinstance(n_profiles, (int, np.integer)) or n_profiles < 1:
        raise ValueError(f"n_profiles must be an integer >= 1, got {n_profiles!r}")
    if not isinstance(n_periods, (int, np.integer)) or n_periods < 200:
        raise ValueError(f"n_periods must be an integer >= 200 (80 ms at the paper's Ts), got {n_periods!r}")
    return _estimation_set(key, int(n_profiles), int(n_periods), spec, float(vmax), bool(stale_bound))


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5))
def _estimation_set(key, n_profiles, n_periods, spec, vmax, stale_bound):
    k_prof, k_phase = jax.random.split(key)
    t = substep_times(n_periods, spec)
    fam = profiles.random_family(k_prof, n_profiles, t, vmax)
    offsets = jax.random.uniform(k_phase, (n_profiles,), maxval=spec.resolution)
    return estimation_set_from_motion(fam, offsets, spec, stale_bound)


def estimation_set_from_motion(motion, offsets, spec: EncoderSpec, stale_bound: bool = True) -> EstimationSet:
    """Read a batch of motions with the hard encoder.

    Parameters
    ----------
    motion : lae_jax.profiles.Trajectory
        True motions on the sub-step grid, ``x``, ``v``, ``a`` of shape [K*substeps + 1, B].
    offsets : array [B]
        Encoder phases in metres.
    spec : EncoderSpec
        Encoder and sampling.
    stale_bound : bool
        M/T stale bound.

    Returns
    -------
    EstimationSet
    """

    def one(x, v, offset):
        r = read_encoder(x, v, spec, offset=offset)
        mt = mt_velocity(r, spec, stale_bound=stale_bound)
        return r, mt.v, mt.dv, nd(mt, spec)

    readings, v, dv, a_nd = jax.vmap(one, in_axes=(1, 1, 0), out_axes=1)(motion.x, motion.v, offsets)
    S = spec.substeps
    n_periods = (motion.x.shape[0] - 1) // S
    a_true = motion.a[: n_periods * S : S]
    v_true = motion.v[: n_periods * S : S]
    keep, low_acc, low_vel = metrics.region_masks(v_true, a_true, spec.Ts)
    return EstimationSet(readings.counts, v, dv, a_nd, a_true, v_true, keep, low_acc, low_vel, readings,
                         motion.x, motion.v, offsets)


def estimate(gains: TunableGains, data: EstimationSet, spec: EncoderSpec, estimator: str = "combined",
             rule: str = "hard", temperature: float = 0.1, mapping: str = "pole_matched"):
    """Acceleration estimates of the batch for the given gains.

    Parameters
    ----------
    gains : TunableGains
        Bandwidth, damping and thresholds (Ka is unused here).
    data : EstimationSet
        Readings and truth.
    spec : EncoderSpec
        Encoder and sampling.
    estimator : {"lae", "combined"}
        Which estimate to return.
    rule : {"hard", "smooth"}
        Switching rule of the combined estimator.
    temperature : float
        Gate width of the smooth rule.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    tuple
        ``(a, use_lae)`` arrays [K, B].
    """
    g = lae_gains(gains.wb_hz, gains.zeta, spec.Ts, mapping)
    reading = Reading(data.counts, v=data.v, dv=data.dv)
    if estimator == "lae":
        a = run_columns(LAE(spec), g, reading).a
        return a, jnp.ones(a.shape, bool)
    switch = SwitchParams(gains.vmin, gains.C)
    check_switch(switch)
    est = Combined(spec, rule=rule, temperature=temperature)
    out = run_columns(est, CombinedGains(g, switch), reading)
    return out.a, out.aux.use_lae


def pooled_errors(a, data: EstimationSet):
    """RMS errors pooled over every sample of the batch: all, low velocity, low acceleration.

    Parameters
    ----------
    a : array [K, B]
        Estimates.
    data : EstimationSet
        Truth and masks.

    Returns
    -------
    tuple of arrays
        ``(rms_all, rms_low_velocity, rms_low_acceleration)`` in m/s^2.
    """
    err = a - data.a_true
    return tuple(metrics.masked_rms(err, m, axis=None) for m in (data.keep, data.low_vel, data.low_acc))


def open_loop_objective(gains: TunableGains, data: EstimationSet, spec: EncoderSpec, estimator="combined",
                        rule="hard", temperature=0.1, weights=(1.0, 1.0), mapping="pole_matched"):
    """Scalar open-loop objective: ``rms_all + w_v*rms_low_velocity + w_a*rms_low_acceleration``.

    Parameters
    ----------
    gains : TunableGains
        Gains (traced or concrete).
    data : EstimationSet
        Training batch.
    spec : EncoderSpec
        Encoder and sampling.
    estimator, rule, temperature, mapping
        As in :func:`estimate`.
    weights : tuple of float
        Weights of the low-velocity and low-acceleration terms.

    Returns
    -------
    array
        The objective in m/s^2.
    """
    a, _ = estimate(gains, data, spec, estimator, rule, temperature, mapping)
    rms_all, rms_lv, rms_la = pooled_errors(a, data)
    return rms_all + weights[0] * rms_lv + weights[1] * rms_la


# -- closed loop ---------------------------------------------------------------------------


class PlantDraws(NamedTuple):
    """A batch of perturbed plants (leaves of shape [D]) and encoder phases.

    Attributes
    ----------
    plants : PlantParams
        Plant parameters, one draw per index.
    offsets : array [D]
        Encoder phases in metres.
    """

    plants: PlantParams
    offsets: object


def draw_plants(key, n: int, spec: EncoderSpec, nominal: PlantParams | None = None) -> PlantDraws:
    """Perturb the nominal plant within :data:`PLANT_RANGES` and draw encoder phases.

    Parameters
    ----------
    key : jax.Array
        PRNG key.
    n : int
        Number of draws, >= 1.
    spec : EncoderSpec
        Encoder (for the phase range [0, R)).
    nominal : PlantParams, optional
        Plant to perturb (default: the paper-like rig).

    Returns
    -------
    PlantDraws
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (plant draws) must be an integer >= 1, got {n!r}")
    nominal = nominal or paper_rig()
    keys = jax.random.split(key, len(PLANT_RANGES) + 1)
    u = {name: jax.random.uniform(k, (n,), minval=lo, maxval=hi) for k, (name, (lo, hi)) in zip(keys, PLANT_RANGES.items())}
    f = nominal.friction
    coulomb = f.coulomb * u["coulomb"]
    friction = FrictionParams(coulomb, f.viscous * u["viscous"], coulomb * u["static_ratio"],
                              jnp.full((n,), f.stribeck_velocity))
    full = lambda value: jnp.full((n,), value)  # noqa: E731
    plants = PlantParams(
        mass=nominal.mass * u["mass"], force_constant=full(nominal.force_constant),
        back_emf=nominal.back_emf * u["back_emf"], friction=friction,
        cogging=jax.tree_util.tree_map(full, nominal.cogging), amplifier_hz=full(nominal.amplifier_hz),
    )
    return PlantDraws(plants, jax.random.uniform(keys[-1], (n,), maxval=spec.resolution))


@partial(jax.jit, static_argnames=("spec", "config", "mapping"))
def loop_batch(gains: TunableGains, draws: PlantDraws, v_ref, a_ref, spec, config=LoopConfig(), mapping="pole_matched",
               peer=None):
    """Closed loop over every plant draw for the given gains (vmapped, time-major ``[K, D]``).

    Parameters
    ----------
    gains : TunableGains
        Estimator gains and Ka.
    draws : PlantDraws
        Plants and encoder phases.
    v_ref, a_ref : array [K]
        Reference.
    spec : EncoderSpec
        Encoder and sampling.
    config : LoopConfig
        Loop choices (estimator, surrogates).
    mapping : str
        LAE gain mapping.
    peer : NamedTuple, optional
        Parameters of a peer estimator in the loop (``config.estimator = "pll"``).

    Returns
    -------
    LoopResult
        Fields of shape [K, D].
    """
    est = EstimatorGains(lae_gains(gains.wb_hz, gains.zeta, spec.Ts, mapping), SwitchParams(gains.vmin, gains.C), peer)
    ctrl = paper_controller()._replace(Ka=gains.Ka)
    run = lambda plant, offset: closed_loop(v_ref, a_ref, plant, ctrl, est, spec, config=config, offset=offset)  # noqa: E731
    return jax.vmap(run, out_axes=1)(draws.plants, draws.offsets)


def ripple(u, window: int = 6):
    """RMS of what is left of ``u`` after a moving average over ``window`` samples.

    Parameters
    ----------
    u : array [K, ...]
        Control signal.
    window : int
        Moving-average length (6 samples = 2.4 ms at the paper's Ts).

    Returns
    -------
    array [K, ...]
        The high-pass part of ``u``.
    """
    kernel = jnp.ones(window) / window
    smooth = jax.vmap(lambda col: jnp.convolve(col, kernel, mode="same"), in_axes=1, out_axes=1)(u.reshape(u.shape[0], -1))
    return u - smooth.reshape(u.shape)


def loop_scores(res, v_ref, spec: EncoderSpec, settle_s: float = CLOSED_LOOP_SETTLE_S) -> dict:
    """Hard closed-loop metrics per draw (NumPy; for search, selection and evaluation).

    Parameters
    ----------
    res : LoopResult
        Output of :func:`loop_batch` ([K, D]).
    v_ref : array [K]
        Reference velocity.
    spec : EncoderSpec
        Encoder and sampling.
    settle_s : float
        Start-up left out.

    Returns
    -------
    dict
        Arrays [D]: ``stop_region_ms``, ``rms_velocity_error``, ``ripple_rms_v``,
        ``saturation_fraction``.
    """
    v = np.asarray(res.v)
    keep = np.arange(v.shape[0]) * spec.Ts >= settle_s
    stops = []
    for d in range(v.shape[1]):
        regions = metrics.stop_regions(v[:, d], v_ref, spec.Ts, spec.resolution, skip_s=settle_s)
        stops.append(1e3 * np.mean([r.duration_s for r in regions]) if regions else np.nan)
    err = np.asarray(v_ref)[:, None] - v
    rip = np.asarray(ripple(res.u))
    return {
        "stop_region_ms": np.asarray(stops),
        "rms_velocity_error": np.sqrt(np.mean(err[keep] ** 2, axis=0)),
        "ripple_rms_v": np.sqrt(np.mean(rip[keep] ** 2, axis=0)),
        "saturation_fraction": np.mean(np.asarray(res.saturated)[keep], axis=0),
    }


def loop_margins(gains: TunableGains, spec: EncoderSpec, plant: PlantParams | None = None, mapping="pole_matched"):
    """Margins of the linearised nominal loop for the given gains.

    Parameters
    ----------
    gains : TunableGains
        Estimator gains and Ka.
    spec : EncoderSpec
        Sampling.
    plant : PlantParams, optional
        Plant (default: the paper-like rig).
    mapping : str
        LAE gain mapping.

    Returns
    -------
    lae_jax.control.linear.Margins
    """
    g = lae_gains(float(gains.wb_hz), float(gains.zeta), spec.Ts, mapping)
    ctrl = ControllerGains(60.0, 2000.0, float(gains.Ka), 10.0)
    return margins(plant or paper_rig(), ctrl, float(g.KD1), float(g.KD2), spec.Ts)


def closed_loop_score(scores: dict, margin, limits=LIMITS) -> tuple:
    """Scalar closed-loop objective with the limits as penalties.

    The objective is the 95th percentile of the stop region over the draws (ms) plus the mean
    velocity error in mm/s, plus 100 per unit of relative violation of each limit.

    Parameters
    ----------
    scores : dict
        Output of :func:`loop_scores`.
    margin : Margins
        Linearised margins of the nominal loop.
    limits : dict
        The limits (default :data:`LIMITS`).

    Returns
    -------
    tuple
        ``(objective, violations)`` with the relative violation of each limit (0 when met).
    """
    p95 = lambda a: float(np.nanpercentile(a, 95))  # noqa: E731
    violations = {
        "ripple_rms_v": max(0.0, p95(scores["ripple_rms_v"]) / limits["ripple_rms_v"] - 1.0),
        "saturation_fraction": max(0.0, p95(scores["saturation_fraction"]) / limits["saturation_fraction"] - 1.0),
        "gain_margin_db": max(0.0, 1.0 - margin.gain_margin_db / limits["gain_margin_db"]),
        "phase_margin_deg": max(0.0, 1.0 - margin.phase_margin_deg / limits["phase_margin_deg"]),
    }
    objective = p95(scores["stop_region_ms"]) + 1e3 * float(np.mean(scores["rms_velocity_error"]))
    return objective + 100.0 * sum(violations.values()), violations


def calibration(spec: EncoderSpec, duration_s: float = CLOSED_LOOP_DURATION_S):
    """The closed-loop tuning reference (calibration profile).

    Parameters
    ----------
    spec : EncoderSpec
        Sampling.
    duration_s : float
        Length.

    Returns
    -------
    lae_jax.plant.rig.Reference
    """
    return calibration_reference(duration_s, spec.Ts)
