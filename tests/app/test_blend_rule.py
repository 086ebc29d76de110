"""Tests of tuning.optim.blend_rule: the blended edge LAE's rule is chosen on validation motion."""
import jax
import numpy as np
import pytest

from lae_jax.estimation_set import estimation_set
from lae_jax.params import encoder_spec
from tuning.optim import blend_rule, registry
from tuning.optim.compare import tune_entry

SPEC = encoder_spec()
SMALL = {"slow_ratio": (0.33, 0.55), "slow_zeta": (0.707,), "speed_level": (0.7,), "floor_level": (0.046, 5.0),
         "smoothing": (0.1,)}


@pytest.mark.slow  # a validation set and four rules: 5 s
def test_rule_grid_picks_the_best_worst_kind_on_validation():
    out = blend_rule.rule_grid(130.0, 0.35, SPEC, seed=3, grid=SMALL, n_periods=400, per_kind=2)
    assert len(out["rows"]) == 4
    worst = [r["worst_kind"] for r in out["rows"]]
    assert np.all(np.isfinite(worst)) and len(set(worst)) > 1, "the grid must tell its rules apart"
    best = out["rows"][int(np.argmin(worst))]["rule"]
    assert out["chosen"]._asdict() == best
    per_speed, at_rest = out["scales"]["per_speed_1_s"], out["scales"]["at_rest_m_s2"]
    assert out["chosen"].speed_scale == pytest.approx(0.7 * per_speed)
    assert out["chosen"].floor in (pytest.approx(0.046 * at_rest), pytest.approx(5.0 * at_rest))
    assert "validation_key(3)" in out["set"] and "2 of each kind" in out["set"]
    levels = out["rows"][int(np.argmin(worst))]["levels"]
    edge = {k: "lowest" if levels[k] == min(SMALL[k]) else "highest" for k in ("slow_ratio", "floor_level")}
    assert out["on_grid_edge"] == edge, "a one-level key is no edge; a two-level one always is"
    assert out["left_out_over_noise_bound"] == 0


@pytest.mark.slow  # a validation set and two rules: 4 s
def test_a_slow_lae_over_the_noise_bound_is_left_out():
    """Damping 0.35 peaks at 3.67 dB: of a grid with 0.35 and 0.707, only the 0.707 rules are scored."""
    grid = {**SMALL, "slow_ratio": (0.33,), "floor_level": (0.046,), "slow_zeta": (0.35, 0.707)}
    out = blend_rule.rule_grid(130.0, 0.35, SPEC, seed=3, grid=grid, n_periods=400, per_kind=1)
    assert out["left_out_over_noise_bound"] == 1
    assert [r["rule"]["slow_zeta"] for r in out["rows"]] == [0.707]


def test_noise_scales_follow_the_rig():
    """Twice the clock period doubles the noise per unit speed; twice the counts' size the floor."""
    base = blend_rule.noise_scales(100.0, SPEC)
    slow_clock = blend_rule.noise_scales(100.0, SPEC._replace(clock_period=2 * SPEC.clock_period))
    coarse = blend_rule.noise_scales(100.0, SPEC._replace(resolution=2 * SPEC.resolution))
    assert slow_clock[0] == pytest.approx(2 * base[0]) and slow_clock[1] == pytest.approx(base[1])
    assert coarse[1] == pytest.approx(2 * base[1]) and coarse[0] == pytest.approx(base[0])


@pytest.mark.parametrize("grid, match", [({"slow_ratio": (0.5,)}, "keys"),
                                         ({**SMALL, "slow_ratio": (-1.0,)}, "wb_hz"),
                                         ({**SMALL, "slow_zeta": (0.35,)}, "every slow LAE .* above the 3.0 dB")])
def test_bad_grid_is_refused(grid, match):
    with pytest.raises(ValueError, match=match):
        blend_rule.rule_grid(130.0, 0.35, SPEC, grid=grid, n_periods=400, per_kind=1)


@pytest.mark.slow  # a search and a validation grid: about 15 s
def test_the_search_holds_the_rule_and_validation_sets_it(monkeypatch):
    entry = registry.get("lae_edge_blend")
    assert set(entry.held) == {"slow_wb_hz", "slow_zeta", "speed_scale", "floor", "smoothing"}
    seen = {}

    def choose(values, spec, seed, vmax):
        seen.update(values=dict(values), vmax=vmax)
        return blend_rule.choose(values, spec, seed, vmax)

    monkeypatch.setattr(blend_rule, "GRID", SMALL)
    data = registry.prepare(entry, estimation_set(jax.random.PRNGKey(5), 2, 400, SPEC), SPEC)
    out = tune_entry(entry._replace(choose=choose), data, SPEC, 0, budget=16, grad_steps=2, vmax=0.05)
    for name in entry.held:  # the search left them at the start
        assert seen["values"][name] == pytest.approx(entry.start[name], rel=1e-9)
    assert seen["values"]["wb_hz"] != pytest.approx(entry.start["wb_hz"]) and seen["vmax"] == 0.05
    chosen = out["validation_choice"]["chosen"]
    assert {k: out["values"][k] for k in entry.held} == {k: chosen[k] for k in entry.held}
    assert out["validation_choice"]["rules"] == 4
