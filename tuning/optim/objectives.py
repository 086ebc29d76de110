"""Objectives of the tuning: pure functions of the gains, vmapped over profiles and plant draws.

* Open loop: RMS acceleration error of the chosen estimator over a batch of the default profile
  family (pooled over all samples after the first 50 ms), plus weighted RMS errors in the
  low-velocity and low-acceleration regions, on the readings of :mod:`lae_jax.estimation_set`.
* Closed loop: on the calibration profile, over random draws of the plant and of the encoder
  phase, the stop region at the reversal, the velocity tracking error, the ripple that
  ``Ka*a_e`` puts into ``u`` and the time in saturation (:func:`lae_jax.control.scores.loop_scores`);
  and the margins of the linearised loop (:func:`lae_jax.control.linear.lae_margins`).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.control import batch
from lae_jax.control.scores import LIMITS, SETTLE_S
from lae_jax.estimation_set import EstimationSet, estimation_set, estimation_set_from_motion, pooled_errors  # noqa: F401
from lae_jax.estimators.interface import Reading, run_columns
from lae_jax.estimators.paper import LAE, Combined, CombinedGains, check_switch
from lae_jax.estimators.gains import lae_gains
from lae_jax.control.loop import EstimatorGains, LoopConfig, loop_effects
from lae_jax.params import EncoderSpec, SwitchParams
from lae_jax.plant.draws import PLANT_RANGES, PlantDraws, draw_plants  # noqa: F401  (re-exported)
from lae_jax.plant.effects import check_absent
from lae_jax.plant.rig import calibration_reference, paper_controller, paper_rig

from tuning.optim.space import TunableGains

CLOSED_LOOP_DURATION_S = 4.0  # reversals at 1.25 s and 3.75 s
#: Ka acts on the LAE output in the loop (paper Fig. 14): ND's noise times Ka saturates u.
LOOP_ESTIMATOR = "lae"
CLOSED_LOOP_SETTLE_S = SETTLE_S  # only the second reversal counts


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
    out = run_columns(Combined(spec, rule=rule), CombinedGains(g, switch, temperature), reading)
    return out.a, out.aux.use_lae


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


def loop_batch(gains: TunableGains, draws: PlantDraws, v_ref, a_ref, spec, config=LoopConfig(), mapping="pole_matched",
               peer=None, controller=None, fields=None, absent=None):
    """Closed loop over every plant draw for the given gains (:func:`lae_jax.control.batch.loop_batch`).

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
    controller : PIVelocity or PDPosition, optional
        The rig's controller (:attr:`lae_jax.rig_setup.RigSetup.controller`), its Ka replaced by
        ``gains.Ka``; default the paper's PI.
    fields : tuple of str, optional
        The result fields wanted, the others None (``fields`` of
        :func:`lae_jax.control.batch.loop_batch`); default all.
    absent : tuple of str, optional
        The forces zero in every draw (``absent`` of :func:`lae_jax.control.batch.loop_batch`);
        default: those of ``draws``, which a caller with traced draws passes from concrete ones.

    Returns
    -------
    LoopResult
        Fields of shape [K, D].
    """
    # Python floats and arrays of gains compile one loop, not two (weak and strong types)
    dtype = jnp.asarray(v_ref).dtype
    gains = TunableGains(*(jnp.asarray(x, dtype) for x in gains))
    return _loop_batch(gains, draws, v_ref, a_ref, spec, config, mapping, peer, controller, batch.result_fields(fields),
                       check_absent(draws.plants, absent))


@partial(jax.jit, static_argnames=("spec", "config", "mapping", "fields", "absent"))
def _loop_batch(gains, draws, v_ref, a_ref, spec, config, mapping, peer, controller, fields=None, absent=()):
    est = EstimatorGains(lae_gains(gains.wb_hz, gains.zeta, spec.Ts, mapping), SwitchParams(gains.vmin, gains.C), peer)
    ctrl = (paper_controller() if controller is None else controller)._replace(Ka=gains.Ka)
    return batch.loop_batch(ctrl, est, draws, v_ref, a_ref, spec, config, fields, absent)


def closed_loop_score(scores: dict, margin, limits=LIMITS, reference=None) -> tuple:
    """Scalar, dimensionless closed-loop objective with the limits as penalties.

    The objective is the 95th percentile of the stop region over the draws relative to the
    reference's, plus the mean RMS velocity error relative to the reference's, plus 100 per unit
    of relative violation of each limit.  The reference is the same rig's loop with its own
    controller and the paper's estimator gains on the same draws (:func:`reference_scores`), so
    that loop scores 2 and the two terms weigh the same for any rig (docs/tuning.md).

    Parameters
    ----------
    scores : dict
        Output of :func:`lae_jax.control.scores.loop_scores`.
    margin : Margins
        Linearised margins of the nominal loop.
    limits : dict
        The limits (default :data:`lae_jax.control.scores.LIMITS`; a rig's own:
        :attr:`lae_jax.rig_setup.RigSetup.limits`).
    reference : dict, optional
        ``{"stop_region_p95_ms", "rms_velocity_error"}`` of the reference loop; None: 1 ms and
        1 mm/s (the units of the objective before it was made relative).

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
    ref = reference or {"stop_region_p95_ms": 1.0, "rms_velocity_error": 1e-3}
    objective = (p95(scores["stop_region_ms"]) / ref["stop_region_p95_ms"]
                 + float(np.mean(scores["rms_velocity_error"])) / ref["rms_velocity_error"])
    return objective + 100.0 * sum(violations.values()), violations


def reference_scores(scores: dict, Ts: float) -> dict:
    """The normalisers of :func:`closed_loop_score` from the reference loop's scores.

    Parameters
    ----------
    scores : dict
        :func:`lae_jax.control.scores.loop_scores` of the rig's controller with the paper's
        estimator gains, on the draws being scored.
    Ts : float
        Sampling period: the stop region's normaliser is at least one period (a loop that never
        stops would otherwise divide by nothing).

    Returns
    -------
    dict
        ``{"stop_region_p95_ms", "rms_velocity_error"}``.
    """
    stops = np.asarray(scores["stop_region_ms"], float)
    p95 = float(np.nanpercentile(stops, 95)) if np.isfinite(stops).any() else 0.0
    err = float(np.mean(scores["rms_velocity_error"]))
    if not err > 0:
        raise ValueError("the reference loop tracks its reference exactly: the velocity error cannot normalise")
    return {"stop_region_p95_ms": max(p95, 1e3 * Ts), "rms_velocity_error": err}


def loop_config(setup, **choices) -> LoopConfig:
    """The loop configuration of a rig: its plant options, controller law and effects, Ka on the LAE.

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig.
    **choices
        Other :class:`lae_jax.control.loop.LoopConfig` fields (``quantizer``...).

    Returns
    -------
    LoopConfig
    """
    return LoopConfig(**{"estimator": LOOP_ESTIMATOR, **rig_choices(setup), **choices})


def rig_choices(setup) -> dict:
    """The loop choices a rig fixes: plant options, controller law and the model's loop effects.

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig (its spread sizes the input-delay buffer).

    Returns
    -------
    dict
        ``plant``, ``law`` and :func:`lae_jax.control.loop.loop_effects`.
    """
    return {"plant": setup.options, "law": setup.law, **loop_effects(setup.rig, setup.spec.Ts, setup.spread or 0.0)}


def baseline_gains(setup) -> TunableGains:
    """The paper's estimator gains with the rig's own Ka: the reference every tuned result is set beside.

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig (the paper setup gives the paper's gains, Ka = 25).

    Returns
    -------
    TunableGains
    """
    from tuning.optim.space import PAPER

    return PAPER._replace(Ka=float(setup.controller.Ka))


def calibration(spec: EncoderSpec, duration_s: float = CLOSED_LOOP_DURATION_S, vmax: float | None = None):
    """The closed-loop tuning reference (calibration profile).

    Parameters
    ----------
    spec : EncoderSpec
        Sampling.
    duration_s : float
        Length.
    vmax : float, optional
        Peak speed of the rig's profile family; the calibration amplitude is 0.4 vmax (the paper's
        0.04 m/s at its 0.1 m/s; default).

    Returns
    -------
    lae_jax.plant.rig.Reference
    """
    from lae_jax.plant.rig import CALIBRATION_AMPLITUDE
    from lae_jax.rig_setup import PAPER_VMAX

    if vmax is None:
        return calibration_reference(duration_s, spec.Ts)
    return calibration_reference(duration_s, spec.Ts, amplitude=CALIBRATION_AMPLITUDE * (vmax / PAPER_VMAX))
