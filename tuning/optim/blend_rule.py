"""The blended edge LAE in the registry: its tunables, and its rule chosen on validation motion.

The slow LAE and the blend's constants (:class:`lae_jax.peers.lae_edge_blend.BlendRule`) cannot
be tuned on the training family: it has no constant-speed runs, which are what the slow LAE is
for.  The training search tunes the fast LAE, in the box of ``lae_edge``, with them held at
:data:`START`; :func:`choose` then scores every rule of a grid, with that fast LAE, on the
validation motions of :func:`lae_jax.motion_kinds.motion_set` (never on the test suite) and keeps
the one whose worst kind is best, the pooled ratio breaking ties.

The grid follows the rig and the fast LAE rather than fixed numbers: the fast LAE's acceleration
noise grows as ``w^2 sqrt(w Ts)`` times its position noise (``w = 2 pi wb``), which is a latch
error of ``|v| * clock_period`` at speed and a fraction of a count at rest, so the noise levels
are multiples of ``clock_period * w^2 sqrt(w Ts)`` (per unit speed) and ``resolution * w^2
sqrt(w Ts)`` (at rest), and the slow LAE a fraction of the fast one's bandwidth, its damping no
lower than the LAE's noise-gain bound allows.
"""
from __future__ import annotations

import itertools
import math

from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.response import PEAK_LIMIT_DB, peak_gain_db
from lae_jax.motion_kinds import motion_set, validation_key
from lae_jax.peers.lae_edge_blend import RULE, BlendRule, LAEEdgeBlend, blend_params

PARAMS = ("wb_hz", "zeta", "slow_wb_hz", "slow_zeta", "speed_scale", "floor", "smoothing")
#: What the validation choice sets; the search holds them at :data:`START`.
HELD = PARAMS[2:]
BOUNDS = {"wb_hz": (5.0, 400.0, True), "zeta": (0.3, 2.0, False), "slow_wb_hz": (5.0, 400.0, True),
          "slow_zeta": (0.3, 2.0, False), "speed_scale": (1e-3, 1e3, True), "floor": (1e-5, 10.0, True),
          "smoothing": (0.01, 1.0, False)}
#: The paper's LAE as the fast one and :data:`lae_jax.peers.lae_edge_blend.RULE`.
START = {"wb_hz": 50.0, "zeta": 0.707, "slow_wb_hz": RULE.slow_wb_hz, "slow_zeta": RULE.slow_zeta,
         "speed_scale": RULE.speed_scale, "floor": RULE.floor, "smoothing": RULE.smoothing}
#: The grid: the slow LAE's bandwidth over the fast one's and its damping (at constant speed with
#: ripple its error is mostly lag, which less damping cuts; 0.39 is the lowest two-decimal damping
#: whose noise-gain peak, 2.87 dB, is within the LAE's 3 dB bound, which :func:`rule_grid`
#: enforces by leaving out a slow LAE above it), the noise levels over their scales (module
#: docstring), and the low-pass weight.
GRID = {"slow_ratio": (0.33, 0.44, 0.55), "slow_zeta": (0.39, 0.55, 0.707),
        "speed_level": (0.45, 0.7, 1.15), "floor_level": (0.023, 0.046, 0.093), "smoothing": (0.1, 0.2)}


def params_of(values, spec):
    """:class:`~lae_jax.peers.lae_edge_blend.BlendParams` of a vector in :data:`PARAMS` order.

    Parameters
    ----------
    values : array [7]
        Fast wb (Hz) and damping, slow wb (Hz) and damping, noise per unit speed (1/s), at rest
        (m/s^2), the low-pass weight; may be traced.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    BlendParams
    """
    rule = BlendRule(*values[2:])
    return blend_params(lae_gains(values[0], values[1], spec.Ts), spec.Ts, rule)


def params_from(values: dict, spec):
    """:func:`params_of` of the values by name (a gains file's ``params``).

    Parameters
    ----------
    values : dict
        The seven values of :data:`PARAMS` by name.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    BlendParams
    """
    return params_of([values[name] for name in PARAMS], spec)


def noise_scales(wb_hz: float, spec) -> tuple:
    """Acceleration noise of an LAE per unit of position noise: per m/s of speed, and at rest.

    Parameters
    ----------
    wb_hz : float
        The LAE's bandwidth.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    tuple of float
        ``(clock_period * g, resolution * g)`` with ``g = w^2 sqrt(w Ts)``, in 1/s and m/s^2.
    """
    w = 2.0 * math.pi * float(wb_hz)
    g = w * w * math.sqrt(w * spec.Ts)
    return spec.clock_period * g, spec.resolution * g


def rule_grid(wb_hz: float, zeta: float, spec, seed: int = 0, vmax: float = 0.1, grid=None,
              n_periods: int = 2500, per_kind: int = 16) -> dict:
    """Score each rule of ``grid`` on the validation motions and choose the best worst kind.

    Parameters
    ----------
    wb_hz, zeta : float
        The fast LAE.
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed (the validation key is :func:`lae_jax.motion_kinds.validation_key`).
    vmax : float
        Peak speed of the validation motions in m/s.
    grid : dict, optional
        Multipliers (the keys of :data:`GRID`, which is the default) to combine.
    n_periods, per_kind : int
        Length and motions of each kind of the validation set.

    Returns
    -------
    dict
        ``rows`` (each rule with its grid levels, its pooled and per-kind ratios to the paper's
        gains in the paper's combined estimator, and its worst kind), ``chosen`` (a
        :class:`BlendRule`), ``on_grid_edge`` (the grid keys whose lowest or highest level the
        choice took: a grid edge may be what decides it; the lowest ``slow_zeta`` is the noise-gain
        bound's), ``left_out_over_noise_bound`` (rules not scored, their slow LAE above the bound)
        and ``scales``.

    Raises
    ------
    ValueError
        For a grid without exactly the keys of :data:`GRID`, a rule the LAE gains or
        :func:`~lae_jax.peers.lae_edge_blend.blend_params` refuse, or no slow LAE whose noise-gain
        peak is within :data:`lae_jax.estimators.response.PEAK_LIMIT_DB` (those above it are left
        out, and counted in ``left_out_over_noise_bound``).
    """
    from tuning.optim.generalise import paper_estimate, scores_against_paper
    from tuning.optim.registry import batch_estimate

    grid = dict(GRID if grid is None else grid)
    if set(grid) != set(GRID):
        raise ValueError(f"grid must have the keys {sorted(GRID)}, got {sorted(grid)}")
    per_speed, at_rest = noise_scales(wb_hz, spec)
    fast = lae_gains(wb_hz, zeta, spec.Ts)
    levels = [dict(zip(GRID, combo)) for combo in itertools.product(*(grid[k] for k in GRID))]
    rules = [BlendRule(lv["slow_ratio"] * wb_hz, lv["slow_zeta"], lv["speed_level"] * per_speed,
                       lv["floor_level"] * at_rest, lv["smoothing"]) for lv in levels]
    params = [blend_params(fast, spec.Ts, rule) for rule in rules]  # refuses a bad rule before any work
    # a slow LAE above the noise-gain bound is left out (on a coarse Ts the lowest damping's peak
    # creeps up at high bandwidth); a grid with nothing within it is refused
    quiet = _within_noise_bound({(r.slow_wb_hz, r.slow_zeta) for r in rules}, spec)
    kept = [i for i, r in enumerate(rules) if quiet[(r.slow_wb_hz, r.slow_zeta)]]
    if not kept:
        wb, z = min(quiet, key=lambda k: k[1])
        raise ValueError(f"every slow LAE of the grid has a noise-gain peak above the {PEAK_LIMIT_DB} dB bound "
                         f"(e.g. slow_zeta {z} at {wb:.1f} Hz)")
    left_out = len(rules) - len(kept)
    levels, rules, params = ([x[i] for i in kept] for x in (levels, rules, params))
    val = motion_set(validation_key(seed), per_kind, n_periods, spec, vmax)
    a_paper = paper_estimate(val.data, spec)  # the same baseline for every rule
    rows = []
    for rule, p, lv in zip(rules, params, levels):
        a = batch_estimate(LAEEdgeBlend(spec), p, val.data, spec)
        s = scores_against_paper(a, val.data, spec, val.kind, val.kinds, a_paper=a_paper)
        kinds = {k: v["ratio"] for k, v in s["per_kind"].items()}
        rows.append({"rule": rule._asdict(), "levels": lv, "pooled": s["pooled"]["ratio"], "per_kind": kinds,
                     "worst_kind": max(kinds.values())})
    best = min(rows, key=lambda r: (r["worst_kind"], r["pooled"]))
    edges = {k: ("lowest" if best["levels"][k] == min(grid[k]) else "highest")
             for k in GRID if len(set(grid[k])) > 1 and best["levels"][k] in (min(grid[k]), max(grid[k]))}
    return {"set": f"lae_jax.motion_kinds.motion_set(validation_key({seed})), {per_kind} of each kind",
            "fast": {"wb_hz": float(wb_hz), "zeta": float(zeta)},
            "scales": {"per_speed_1_s": per_speed, "at_rest_m_s2": at_rest}, "rows": rows,
            "chosen": BlendRule(**best["rule"]), "on_grid_edge": edges, "left_out_over_noise_bound": left_out}


def _within_noise_bound(slow_lae, spec) -> dict:
    """Whether each slow LAE ``(wb_hz, zeta)`` has its peak ``|a_e/a|`` within the LAE's bound."""
    return {(wb, z): float(peak_gain_db(lae_gains(wb, z, spec.Ts), spec.Ts)) <= PEAK_LIMIT_DB for wb, z in slow_lae}


def choose(values: dict, spec, seed: int, vmax: float) -> tuple:
    """The registry's validation step: the tuned fast LAE with the rule :func:`rule_grid` picks.

    Parameters
    ----------
    values : dict
        Tuned values by name (the held ones at their start).
    spec : EncoderSpec
        Encoder and sampling.
    seed : int
        Run seed.
    vmax : float
        Peak speed of the validation motions in m/s.

    Returns
    -------
    tuple
        ``(values, report)``: the values with the chosen rule, and what was chosen on which set.
    """
    grid = rule_grid(values["wb_hz"], values["zeta"], spec, seed, vmax)
    rule = grid["chosen"]
    chosen = dict(values, **{k: float(v) for k, v in rule._asdict().items()})
    best = next(r for r in grid["rows"] if r["rule"] == rule._asdict())
    report = {"set": grid["set"], "criterion": "worst kind's ratio to the paper's gains, then pooled",
              "rules": len(grid["rows"]), "scales": grid["scales"], "chosen": rule._asdict(),
              "on_grid_edge": grid["on_grid_edge"], "left_out_over_noise_bound": grid["left_out_over_noise_bound"],
              "validation": {k: best[k] for k in ("pooled", "per_kind", "worst_kind")}}
    return chosen, report

