"""The controller stage of ``lae-tune tune --tune-controller``: controller gains, Ka and the loop LAE.

The two gains of the rig's controller (``Kp, Ki`` of the PI velocity law or ``kp, kv`` of the PD
position law, :mod:`lae_jax.control.law`), the acceleration gain ``Ka`` and the bandwidth and
damping of the loop LAE (the one Ka multiplies) are tuned jointly, in a bounded parametrisation
around the nominal controller (:data:`GAIN_RATIO` in log space, Ka in :data:`KA_RANGE`, the LAE in
the search space's bounds):

1. batched search with the hard quantiser: random search, then the cross-entropy method, every
   candidate's loop vmapped over the candidates and the plant draws;
2. a gradient refinement on the smooth surrogate (smooth quantiser,
   :func:`lae_jax.metrics.soft_stop_time`), kept only if the hard objective improves.

The hard objective (:func:`constrained_objective`) is the 95th percentile of the stop region over
the draws, subject to the limits (ripple, saturation, linearised gain and phase margins of the
loop's own law and velocity, :func:`lae_jax.control.linear.margins`) and to "mean RMS velocity error no
worse than the nominal controller's": a candidate that breaks any of them ranks behind every
candidate that meets them all (:data:`INFEASIBLE`), so velocity tracking is never traded for stop
region.  docs/tuning.md ("Tuning the controller") gives the measured numbers.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax.control import batch
from lae_jax.control.law import PAPER_LAW, PDPosition, PIVelocity
from lae_jax.control.linear import margins
from lae_jax.control.loop import EstimatorGains, LoopConfig, loop_effects
from lae_jax.control.scores import LIMITS, RIPPLE_WINDOW, SCORED_FIELDS, SETTLE_S, loop_scores, ripple
from lae_jax.encoder.quantizer import quantizer
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import SwitchParams
from lae_jax.rig_setup import controller_kind

from tuning.optim.gradient import gradient_tune
from tuning.optim.search import cross_entropy, cross_entropy_plan, random_search
from tuning.optim.space import BOUNDS, squash, unsquash

#: The two tuned gains of each controller law.
KIND_GAINS = {"pi_velocity": ("Kp", "Ki"), "pd_position": ("kp", "kv")}
#: Each controller gain is searched within these factors of its nominal value (log scale).
GAIN_RATIO = (0.25, 4.0)
#: Range of Ka in V s^2/m.
KA_RANGE = (0.0, 150.0)
#: Names of the unconstrained coordinates, in order.
COORDINATES = ("gain_1", "gain_2", "Ka", "wb_hz", "zeta")
#: Added to the objective of a candidate that breaks a limit or the velocity-error constraint.
INFEASIBLE = 1000.0
#: Weight of each unit of relative violation (it only ranks infeasible candidates).
VIOLATION_WEIGHT = 100.0


class Candidate(NamedTuple):
    """A point of the controller stage.

    Attributes
    ----------
    controller : PIVelocity or PDPosition
        Controller gains with Ka and the nominal ``u_max``.
    wb_hz, zeta : float
        Loop LAE design.
    """

    controller: object
    wb_hz: object
    zeta: object


def _bounds(nominal):
    """(lo, hi, log) of each coordinate for the nominal controller."""
    kind = controller_kind(nominal)
    out = []
    for name in KIND_GAINS[kind]:
        value = float(getattr(nominal, name))
        if not value > 0 or not math.isfinite(value):
            raise ValueError(f"controller.{name} must be finite and > 0 to be tuned around it, got {value!r}")
        out.append((value * GAIN_RATIO[0], value * GAIN_RATIO[1], True))
    return tuple(out) + ((*KA_RANGE, False), tuple(BOUNDS["wb_hz"]), tuple(BOUNDS["zeta"]))


def decode(theta, nominal, bounds=None) -> Candidate:
    """Controller, Ka and loop LAE of an unconstrained point (traceable in ``theta``).

    Parameters
    ----------
    theta : array [5]
        Unconstrained coordinates (:data:`COORDINATES`).
    nominal : PIVelocity or PDPosition
        The nominal controller: its gains centre the bounds, its ``u_max`` is kept.
    bounds : tuple, optional
        ``(lo, hi, log)`` of each coordinate, computed from a concrete ``nominal`` (give them
        when ``nominal`` is traced).

    Returns
    -------
    Candidate
    """
    b = bounds if bounds is not None else _bounds(nominal)
    vals = [squash(theta[..., i], *b[i]) for i in range(len(COORDINATES))]
    g1, g2 = KIND_GAINS[controller_kind(nominal)]
    return Candidate(nominal._replace(**{g1: vals[0], g2: vals[1], "Ka": vals[2]}), vals[3], vals[4])


def encode(candidate: Candidate, nominal) -> np.ndarray:
    """Inverse of :func:`decode` for concrete values inside the bounds.

    Parameters
    ----------
    candidate : Candidate
        Controller, Ka and loop LAE.
    nominal : PIVelocity or PDPosition
        The nominal controller.

    Returns
    -------
    numpy.ndarray [5]
    """
    g1, g2 = KIND_GAINS[controller_kind(nominal)]
    values = (getattr(candidate.controller, g1), getattr(candidate.controller, g2), candidate.controller.Ka,
              candidate.wb_hz, candidate.zeta)
    names = ("controller." + g1, "controller." + g2, "Ka", "wb_hz", "zeta")
    return np.array([unsquash(n, v, *b) for n, v, b in zip(names, values, _bounds(nominal))])


def describe(candidate: Candidate) -> dict:
    """Plain numbers of a candidate (controller gains, Ka, loop LAE).

    Parameters
    ----------
    candidate : Candidate

    Returns
    -------
    dict
    """
    ctrl = candidate.controller
    return {"kind": controller_kind(ctrl), **{k: float(v) for k, v in ctrl._asdict().items()},
            "wb_hz": float(candidate.wb_hz), "zeta": float(candidate.zeta)}


def candidate_margins(candidate: Candidate, spec, plant, law=PAPER_LAW, mapping: str = "pole_matched"):
    """Linearised margins of the nominal plant's loop for one concrete candidate.

    Parameters
    ----------
    candidate : Candidate
        Controller and loop LAE.
    spec : EncoderSpec
        Sampling.
    plant : lae_jax.plant.effects.RigModel
        Nominal plant.
    law : lae_jax.control.law.ControllerLaw
        Velocity the law feeds back.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    lae_jax.control.linear.Margins
    """
    g = lae_gains(float(candidate.wb_hz), float(candidate.zeta), spec.Ts, mapping)
    ctrl = jax.tree_util.tree_map(float, candidate.controller)
    return margins(plant, ctrl, float(g.KD1), float(g.KD2), spec.Ts, velocity=law.velocity)


def _estimator(candidate: Candidate, spec, mapping):
    return EstimatorGains(lae_gains(candidate.wb_hz, candidate.zeta, spec.Ts, mapping), SwitchParams())


@partial(jax.jit, static_argnames=("spec", "config", "mapping", "bounds"))
def run_candidates(thetas, nominal, draws, v_ref, a_ref, spec, config, mapping="pole_matched", bounds=None):
    """The loop of every candidate over every plant draw: its scored fields, each ``[n, K, D]``.

    Parameters
    ----------
    thetas : array [n, 5]
        Unconstrained candidates.
    nominal : PIVelocity or PDPosition
        Nominal controller (:func:`decode`).
    draws : lae_jax.plant.draws.PlantDraws
        Plants and encoder phases.
    v_ref, a_ref : array [K]
        Reference.
    spec : EncoderSpec
        Encoder and sampling.
    config : LoopConfig
        Loop choices (law, estimator, quantiser).
    mapping : str
        LAE gain mapping.
    bounds : tuple
        The coordinates' bounds for the concrete nominal controller (``_bounds``).

    Returns
    -------
    lae_jax.control.loop.LoopResult
        :data:`lae_jax.control.scores.SCORED_FIELDS` and ``edge_overflow``; the others None.
    """
    def one(theta):
        c = decode(theta, nominal, bounds)
        return batch.loop_batch(c.controller, _estimator(c, spec, mapping), draws, v_ref, a_ref, spec, config,
                                SCORED_FIELDS)

    return jax.vmap(one)(thetas)


def constrained_objective(scores: dict, margin, rms_cap: float, limits=LIMITS) -> tuple:
    """p95 stop region (ms) subject to the limits and to the velocity-error cap.

    Parameters
    ----------
    scores : dict
        :func:`lae_jax.control.scores.loop_scores` of one candidate.
    margin : Margins
        Its linearised margins.
    rms_cap : float
        Largest allowed mean RMS velocity error (m/s): the nominal controller's.
    limits : dict
        Ripple, saturation and margin limits.

    Returns
    -------
    tuple
        ``(objective, violations)``; the objective is the p95 stop region when every violation
        is 0, else :data:`INFEASIBLE` + the p95 + :data:`VIOLATION_WEIGHT` x the violations.
    """
    p95 = lambda a: float(np.nanpercentile(a, 95))  # noqa: E731
    violations = {
        "rms_velocity_error": max(0.0, float(np.mean(scores["rms_velocity_error"])) / rms_cap - 1.0),
        "ripple_rms_v": max(0.0, p95(scores["ripple_rms_v"]) / limits["ripple_rms_v"] - 1.0),
        "saturation_fraction": max(0.0, p95(scores["saturation_fraction"]) / limits["saturation_fraction"] - 1.0),
        "gain_margin_db": max(0.0, 1.0 - margin.gain_margin_db / limits["gain_margin_db"]),
        "phase_margin_deg": max(0.0, 1.0 - margin.phase_margin_deg / limits["phase_margin_deg"]),
    }
    stop = p95(scores["stop_region_ms"])
    if not math.isfinite(stop):  # no stop at all: the loop does not follow the reversal
        return math.inf, violations
    total = sum(violations.values())
    return (stop if total == 0 else INFEASIBLE + stop + VIOLATION_WEIGHT * total), violations


class ControllerProblem(NamedTuple):
    """What the controller stage scores candidates on.

    Attributes
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    plant : RigModel
        Nominal plant (linearised margins).
    nominal : PIVelocity or PDPosition
        Nominal controller gains with its Ka.
    nominal_lae : tuple of float
        ``(wb_hz, zeta)`` of the LAE the nominal Ka multiplies.
    law : ControllerLaw
        The law's velocity and Ka convention.
    draws : PlantDraws
        Training plant draws.
    reference : lae_jax.plant.rig.Reference
        Calibration reference.
    limits : dict
        Ripple, saturation and margin limits.
    mapping : str
        LAE gain mapping.
    options : RigOptions or None
        Plant options of the loop (None: the loop's default).
    ripple_window : int
        Samples of the ripple's moving average.
    chunk : int
        Candidates per compiled call; every score, a single candidate's too, runs in a batch of
        this size, because the hard quantiser turns the last-bit differences between batch shapes
        into different stop regions.
    """

    spec: object
    plant: object
    nominal: object
    nominal_lae: tuple
    law: object
    draws: object
    reference: object
    limits: dict = LIMITS
    mapping: str = "pole_matched"
    options: object = None
    ripple_window: int = RIPPLE_WINDOW
    chunk: int = 16

    def config(self, quantiser=None) -> LoopConfig:
        """The loop's static choices (the hard quantiser unless another is given).

        Parameters
        ----------
        quantiser : Quantizer, optional

        Returns
        -------
        LoopConfig
        """
        rigs = self.plant if self.draws is None else self.draws.plants  # the buffer holds the longest drawn delay
        cfg = LoopConfig(estimator="lae", law=self.law, **loop_effects(rigs, self.spec.Ts))
        if self.options is not None:
            cfg = cfg._replace(plant=self.options)
        return cfg if quantiser is None else cfg._replace(quantizer=quantiser)


def score_candidates(problem: ControllerProblem, thetas, rms_cap: float) -> list:
    """Hard scores of candidates: ``[(objective, violations, scores, margins)]``.

    Parameters
    ----------
    problem : ControllerProblem
    thetas : array [n, 5]
        Unconstrained candidates.
    rms_cap : float
        Velocity-error cap (:func:`constrained_objective`).

    Returns
    -------
    list of tuple
    """
    thetas = np.atleast_2d(np.asarray(thetas, float))
    ref, out, chunk = problem.reference, [], problem.chunk  # the last chunk is padded: one shape
    for i in range(0, thetas.shape[0], chunk):
        part = thetas[i:i + chunk]
        n = part.shape[0]
        padded = np.concatenate([part, np.repeat(part[-1:], chunk - n, axis=0)]) if n < chunk else part
        runs = run_candidates(jnp.asarray(padded), problem.nominal, problem.draws, ref.v, ref.a, problem.spec,
                              problem.config(), problem.mapping, _bounds(problem.nominal))
        for j in range(n):
            run = jax.tree_util.tree_map(lambda f, j=j: f[j], runs)
            scores = loop_scores(run, ref.v, problem.spec, ripple_window=problem.ripple_window)
            margin = candidate_margins(decode(jnp.asarray(part[j]), problem.nominal), problem.spec, problem.plant,
                                       problem.law, problem.mapping)
            value, violations = constrained_objective(scores, margin, rms_cap, problem.limits)
            out.append((value, violations, scores, margin))
    return out


def surrogate_objective(problem: ControllerProblem, rms_cap: float, temperature: float = 0.25):
    """The smooth surrogate of :func:`constrained_objective`: ``theta -> scalar``, differentiable.

    Mean soft stop time (smooth quantiser, :func:`lae_jax.metrics.soft_stop_time`) plus relative
    violations of the velocity-error cap and the ripple limit as hinge penalties; the margins,
    which are not traceable, are left to the hard objective that judges the result.

    Parameters
    ----------
    problem : ControllerProblem
    rms_cap : float
        Velocity-error cap.
    temperature : float
        Width of the soft stop time.

    Returns
    -------
    callable
        ``(theta, temperature_of_the_schedule) -> scalar`` (the schedule's temperature is unused:
        this stage has no switching rule).
    """
    spec, ref = problem.spec, problem.reference
    settle = int(round(SETTLE_S / spec.Ts))
    window = jnp.zeros(ref.v.shape[0], bool).at[settle:].set(True)[:, None]
    config = problem.config(quantizer("smooth", 0.3))
    limit = problem.limits["ripple_rms_v"]
    bounds = _bounds(problem.nominal)

    def surrogate(theta, schedule_temperature):
        del schedule_temperature
        c = decode(theta, problem.nominal, bounds)
        res = batch.loop_batch(c.controller, _estimator(c, spec, problem.mapping), problem.draws, ref.v, ref.a, spec,
                               config, SCORED_FIELDS)
        stop_ms = 1e3 * metrics.soft_stop_time(res.v, spec.Ts, spec.resolution, temperature, window)
        mean_sq = jnp.sum(jnp.where(window, (ref.v[:, None] - res.v) ** 2, 0.0), axis=0) / jnp.sum(window)
        rms = jnp.mean(jnp.sqrt(mean_sq))
        rip = jnp.sqrt(jnp.sum(jnp.where(window, ripple(res.u, problem.ripple_window) ** 2, 0.0), axis=0) / jnp.sum(window))
        penalty = jax.nn.relu(rms / rms_cap - 1.0) + jnp.mean(jax.nn.relu(rip / limit - 1.0))
        return jnp.mean(stop_ms) + VIOLATION_WEIGHT * penalty

    return surrogate


def refine(problem: ControllerProblem, start, start_value: float, rms_cap: float, steps: int,
           learning_rate: float = 0.1, surrogate=None, progress=None) -> dict:
    """Gradient refinement of every coordinate from ``start``, kept only if the hard objective improves.

    Parameters
    ----------
    problem : ControllerProblem
    start : array [5]
        Best point of the batched search.
    start_value : float
        Its hard objective.
    rms_cap : float
        Velocity-error cap.
    steps : int
        Gradient steps, >= 1.
    learning_rate : float
        Adam step size in unconstrained units.
    surrogate : callable, optional
        ``(theta, temperature) -> scalar`` (default :func:`surrogate_objective`).
    progress : tqdm, optional

    Returns
    -------
    dict
        ``theta`` (the refined point when it is better by the hard objective, else ``start``),
        ``value``, ``kept`` and the run's ``history`` and ``best_objective``.
    """
    surrogate = surrogate or surrogate_objective(problem, rms_cap)
    hard = lambda th: score_candidates(problem, np.asarray(th)[None], rms_cap)[0][0]  # noqa: E731
    gr = gradient_tune(surrogate, hard, jnp.asarray(start), np.ones(len(COORDINATES), bool), steps,
                       learning_rate=learning_rate, record_every=max(1, steps // 4), progress=progress)
    kept = gr.value < start_value
    return {"theta": np.asarray(gr.theta) if kept else np.asarray(start), "value": gr.value if kept else start_value,
            "kept": bool(kept), "best_objective": gr.value, "evaluations": gr.evaluations,
            "history": [list(h) for h in gr.history]}


def nominal_theta(problem: ControllerProblem) -> np.ndarray:
    """The nominal controller with its Ka and LAE as an unconstrained point.

    Parameters
    ----------
    problem : ControllerProblem

    Returns
    -------
    numpy.ndarray [5]
    """
    return encode(Candidate(problem.nominal, *problem.nominal_lae), problem.nominal)


def controller_stage(problem: ControllerProblem, seed: int = 0, budget: int = 256, population: int = 32,
                     grad_steps: int = 8, progress=None) -> tuple:
    """Tune the controller gains, Ka and the loop LAE jointly (module docstring).

    Parameters
    ----------
    problem : ControllerProblem
        Rig, nominal controller, training draws, reference and limits.
    seed : int
        Seed of the searches.
    budget : int
        Candidates of the random search, >= 4; the cross-entropy method gets at most as many
        (:func:`tuning.optim.search.cross_entropy_plan`).
    population : int
        Largest population of a cross-entropy generation, >= 4.
    grad_steps : int
        Gradient steps of the refinement (0: none).
    progress : tqdm, optional

    Returns
    -------
    tuple
        ``(Candidate, stage report)``; the candidate is the best by the hard objective.
    """
    for name, val in (("budget", budget), ("population", population), ("problem.chunk", problem.chunk)):
        if not isinstance(val, int) or val < (1 if name == "problem.chunk" else 4):
            raise ValueError(f"{name} must be an integer >= {1 if name == 'problem.chunk' else 4}, got {val!r}")
    if not isinstance(grad_steps, int) or grad_steps < 0:
        raise ValueError(f"grad_steps must be an integer >= 0, got {grad_steps!r}")
    controller_kind(problem.nominal)
    theta0 = nominal_theta(problem)
    nominal_run = score_candidates(problem, theta0[None], math.inf)[0]
    rms_cap = float(np.mean(nominal_run[2]["rms_velocity_error"]))
    def objective(thetas):
        return np.asarray([r[0] for r in score_candidates(problem, np.asarray(thetas), rms_cap)])

    active = np.ones(len(COORDINATES), bool)
    keys = jax.random.split(jax.random.PRNGKey(seed), 2)
    rs = random_search(objective, keys[0], jnp.asarray(theta0), active, budget, batch=problem.chunk,
                       progress=progress)
    ce_start = rs.theta if np.isfinite(rs.value) else theta0
    ce = cross_entropy(objective, keys[1], jnp.asarray(ce_start), active, *cross_entropy_plan(budget, population),
                       sigma0=0.75, progress=progress)
    search_best = (rs.theta, rs.value) if rs.value <= ce.value else (ce.theta, ce.value)
    if grad_steps:
        ref = refine(problem, search_best[0], search_best[1], rms_cap, grad_steps, progress=progress)
    else:
        ref = {"theta": np.asarray(search_best[0]), "value": search_best[1], "kept": False}
    theta = np.asarray(ref["theta"])
    value, violations, scores, margin = score_candidates(problem, theta[None], rms_cap)[0]
    chosen = decode(jnp.asarray(theta), problem.nominal)
    chosen = Candidate(jax.tree_util.tree_map(float, chosen.controller), float(chosen.wb_hz), float(chosen.zeta))
    if np.array_equal(theta, theta0):  # the nominal itself: its exact values, not their sigmoid round trip
        chosen = Candidate(jax.tree_util.tree_map(float, problem.nominal), *map(float, problem.nominal_lae))
    p95 = lambda a: float(np.nanpercentile(a, 95))  # noqa: E731
    stage = {
        "objective": "p95 stop region (ms) subject to: mean RMS velocity error <= the nominal controller's, "
                     "ripple, saturation, linearised gain and phase margins (a candidate that breaks one ranks "
                     f"behind every one that meets all: +{INFEASIBLE:g})",
        "kind": controller_kind(problem.nominal),
        "bounds": {"gain_ratio": list(GAIN_RATIO), "Ka": list(KA_RANGE), "wb_hz": list(BOUNDS["wb_hz"][:2]),
                   "zeta": list(BOUNDS["zeta"][:2])},
        "limits": dict(problem.limits),
        "nominal": {**describe(Candidate(problem.nominal, *problem.nominal_lae)), "objective": nominal_run[0],
                    "stop_region_p95_ms": p95(nominal_run[2]["stop_region_ms"]), "rms_velocity_error_mean": rms_cap},
        "rms_velocity_cap": rms_cap,
        "methods": {
            "random_search": {"best_objective": rs.value, "evaluations": rs.evaluations,
                              "history": [list(h) for h in rs.history]},
            "cross_entropy": {"best_objective": ce.value, "evaluations": ce.evaluations,
                              "history": [list(h) for h in ce.history]},
            "gradient": {k: v for k, v in ref.items() if k != "theta"},
        },
        "chosen": "gradient" if ref["kept"] else ("random_search" if rs.value <= ce.value else "cross_entropy"),
        "tuned": {**describe(chosen), "objective": value, "feasible": not any(violations.values()),
                  "violations": violations, "stop_region_p95_ms": p95(scores["stop_region_ms"]),
                  "rms_velocity_error_mean": float(np.mean(scores["rms_velocity_error"])),
                  "ripple_p95_v": p95(scores["ripple_rms_v"]), "saturation_p95": p95(scores["saturation_fraction"]),
                  "gain_margin_db": margin.gain_margin_db, "phase_margin_deg": margin.phase_margin_deg},
    }
    return chosen, stage


def held_out_comparison(tuned: Candidate, nominal: Candidate, draws, spec, plant, law=PAPER_LAW, reference=None,
                        limits=LIMITS, mapping: str = "pole_matched", options=None, stop_target: float = 0.7,
                        rms_target: float = 1.0, ripple_window: int = RIPPLE_WINDOW) -> dict:
    """The tuned and the nominal loop on the same held-out draws (hard quantiser), and the targets.

    Parameters
    ----------
    tuned, nominal : Candidate
        The two loops (controller with Ka, loop LAE).
    draws : PlantDraws
        Held-out plant draws (never used in tuning).
    spec : EncoderSpec
        Encoder and sampling.
    plant : RigModel
        Nominal plant (margins).
    law : ControllerLaw
        The law's choices.
    reference : Reference, optional
        Default: the calibration reference of :func:`tuning.optim.objectives.calibration`.
    limits : dict
        Limits reported beside the margins.
    mapping : str
        LAE gain mapping.
    options : RigOptions, optional
        Plant options of the loop.
    stop_target, rms_target : float
        Largest ratios tuned / nominal of the p95 stop region and of the mean RMS velocity error.
    ripple_window : int
        Samples of the ripple's moving average.

    Returns
    -------
    dict
        ``tuned`` and ``nominal`` (mean / median / p95 of every score, margins, gains) and
        ``targets`` with both ratios and whether each is met.
    """
    from tuning.optim.evaluate import summarise
    from tuning.optim.objectives import calibration

    ref = reference if reference is not None else calibration(spec)
    config = LoopConfig(estimator="lae", law=law, **loop_effects(draws.plants, spec.Ts))
    if options is not None:
        config = config._replace(plant=options)
    out = {"n_plants": int(np.shape(draws.offsets)[0]), "quantiser": "hard"}
    for name, c in (("tuned", tuned), ("nominal", nominal)):
        res = batch.loop_batch(c.controller, _estimator(c, spec, mapping), draws, ref.v, ref.a, spec, config,
                               SCORED_FIELDS)
        scores = loop_scores(res, ref.v, spec, ripple_window=ripple_window)
        m = candidate_margins(c, spec, plant, law, mapping)
        out[name] = {"gains": describe(c), **{k: summarise(v) for k, v in scores.items()},
                     "margins": {"gain_margin_db": m.gain_margin_db, "phase_margin_deg": m.phase_margin_deg,
                                 "stable": m.stable}}
    t, n = out["tuned"], out["nominal"]
    stop = t["stop_region_ms"]["p95"] / n["stop_region_ms"]["p95"]
    rms = t["rms_velocity_error"]["mean"] / n["rms_velocity_error"]["mean"]
    out["targets"] = {
        "stop_region_p95": {"tuned_ms": t["stop_region_ms"]["p95"], "nominal_ms": n["stop_region_ms"]["p95"],
                            "ratio": stop, "target": f"<= {stop_target:g}", "met": bool(stop <= stop_target)},
        "rms_velocity_error": {"tuned": t["rms_velocity_error"]["mean"], "nominal": n["rms_velocity_error"]["mean"],
                               "ratio": rms, "target": f"<= {rms_target:g}", "met": bool(rms <= rms_target)},
    }
    out["limits"] = dict(limits)
    return out


#: Held-out plant draws the targets need (docs/tuning.md, "Tuning the controller").
TARGET_PLANTS = 128


def setup_problem(setup, draws, mapping: str = "pole_matched") -> ControllerProblem:
    """The controller problem of a rig setup: its plant, controller, law, limits and calibration.

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig; its controller (with its own Ka) is the nominal one, on the paper's LAE design.
    draws : PlantDraws
        Training plant draws.
    mapping : str
        LAE gain mapping.

    Returns
    -------
    ControllerProblem
    """
    from lae_jax.constants import PAPER_WB_HZ, PAPER_ZETA
    from tuning.optim.objectives import calibration

    controller_kind(setup.controller)
    return ControllerProblem(setup.spec, setup.rig, setup.controller, (PAPER_WB_HZ, PAPER_ZETA), setup.law, draws,
                             calibration(setup.spec, vmax=setup.vmax), setup.limits, mapping, setup.options,
                             setup.ripple_window)


def held_out_targets(setup, tuned: Candidate, seed: int, n_plants: int, mapping: str = "pole_matched") -> dict:
    """:func:`held_out_comparison` on the held-out draws of :func:`tuning.optim.evaluate.evaluate`.

    Parameters
    ----------
    setup : lae_jax.rig_setup.RigSetup
        The rig; its controller on the paper's LAE is the nominal loop.
    tuned : Candidate
        The tuned loop.
    seed : int
        Run seed (the held-out key derives from it).
    n_plants : int
        Held-out plant draws (the targets count from :data:`TARGET_PLANTS`).
    mapping : str
        LAE gain mapping.

    Returns
    -------
    dict
    """
    from lae_jax.plant.draws import draw_plants
    from tuning.optim.evaluate import held_out_key

    problem = setup_problem(setup, None, mapping)
    draws = draw_plants(jax.random.split(held_out_key(seed))[1], n_plants, setup.spec, nominal=setup.rig,
                        spread=setup.spread)
    out = held_out_comparison(tuned, Candidate(problem.nominal, *problem.nominal_lae), draws, setup.spec, setup.rig,
                              setup.law, problem.reference, problem.limits, mapping, setup.options,
                              ripple_window=setup.ripple_window)
    out["enough_plants"] = bool(n_plants >= TARGET_PLANTS)
    return out


def merge_held_out(held: dict, comparison: dict) -> dict:
    """Put the tuned controller's held-out loop into :func:`tuning.optim.evaluate.evaluate`'s report.

    ``evaluate`` runs the closed loop with the rig's controller gains; with a tuned controller
    the ``tuned`` closed loop is the comparison's (same draws), and the stop-region ratio with it.

    Parameters
    ----------
    held : dict
        Output of ``evaluate`` (changed in place).
    comparison : dict
        Output of :func:`held_out_comparison`.

    Returns
    -------
    dict
        ``held``.
    """
    tuned = {k: v for k, v in comparison["tuned"].items() if k != "gains"}
    held["tuned"]["closed_loop"] = {**tuned, "controller": comparison["tuned"]["gains"]}
    held["ratios"]["stop_region_p95_tuned_over_paper"] = comparison["targets"]["stop_region_p95"]["ratio"]
    held["ratios"]["rms_velocity_error_tuned_over_paper"] = comparison["targets"]["rms_velocity_error"]["ratio"]
    held["controller_targets"] = comparison["targets"]
    return held
