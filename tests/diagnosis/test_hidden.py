"""The synthetic hidden-effect rigs: fractions in range, the nominal model lacks only the effect."""
from functools import cache

import numpy as np
import pytest

from lae_jax.plant import effects as ef
from lae_jax.io.logs import read_log
from lae_jax.io.model_file import check_model, read_model, rig_model
from lae_jax.diagnosis import synthetic as hd

DURATION = 4.0
SEEDS = (0, 1)
#: The RigModel leaves each effect may change (everything else must equal the nominal model).
LEAVES = {
    "none": set(), "coulomb": {"coulomb"}, "viscous": {"viscous"}, "mass": {"mass"}, "offset": {"offset"},
    "stribeck": {"stribeck.static", "stribeck.velocity"},
    "cogging": {"cogging.amplitude", "cogging.period", "cogging.phase"},
    "encoder_cyclic": {"encoder_cyclic.amplitude", "encoder_cyclic.period", "encoder_cyclic.phase"},
    "position_force": {f"position_force.coefficients.{k}" for k in ef.Legendre._fields}
    | {"position_force.center", "position_force.half_range"},
    "input_delay": {"input_delay"},
    "input_disturbance": {"input_disturbance.bias", "input_disturbance.amplitude", "input_disturbance.frequency",
                          "input_disturbance.phase"},
}
PARAMS = {
    "none": set(), "coulomb": {"coulomb"}, "viscous": {"viscous"}, "mass": {"mass"}, "offset": {"offset"},
    "stribeck": {"static", "velocity"}, "cogging": {"amplitude", "period", "phase"},
    "encoder_cyclic": {"amplitude", "period", "phase"}, "input_delay": {"delay"},
    "position_force": {"p1", "p2", "p3", "p4", "center", "half_range", "rms_force"},
    "input_disturbance": {"bias", "amplitude", "frequency", "phase"},
}


@cache
def case(seed, effect):
    return hd.hidden_case(seed, effect, DURATION)


def leaves(model, prefix=""):
    out = {}
    for name, value in zip(model._fields, model):
        if isinstance(value, tuple):
            out.update(leaves(value, f"{prefix}{name}."))
        else:
            out[prefix + name] = float(value)
    return out


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("effect", hd.EFFECTS)
def test_fraction_in_range_and_only_the_effect_is_hidden(seed, effect):
    c = case(seed, effect)
    assert c.effect == effect and set(c.params) == PARAMS[effect]
    nominal = rig_model(check_model(c.model))
    got, want = leaves(nominal), leaves(c.truth)
    differ = {k for k in got if got[k] != want[k]}
    assert differ <= LEAVES[effect] and (differ or effect in ("none",))
    if effect == "none":
        assert c.fraction == 0.0 and c.truth == nominal
        return
    assert 0.05 <= c.fraction <= 0.30
    assert ef.has_effect(c.truth, effect)
    if effect not in ("mass", "viscous"):  # those are never zero: the nominal value is the truth's less the change
        assert not ef.has_effect(nominal, effect)
    assert nominal.mass == hd.MASS and nominal.viscous == hd.VISCOUS
    # the parameters reported are the truth's
    if effect == "position_force":
        assert c.params == ef.position_force_summary(c.truth.position_force)
        return
    names = {"delay": "input_delay"}
    for key, value in c.params.items():
        part = getattr(c.truth, effect) if len(PARAMS[effect]) > 1 else c.truth
        field = key if len(PARAMS[effect]) > 1 else names.get(key, key)
        assert float(getattr(part, field)) == value


def test_the_log_is_on_the_grid_and_the_loop_tracks():
    c = case(0, "none")
    log = c.log
    assert log.meta == {"synthetic": True, "effect": "none", "seed": 0}
    assert log.t.shape == log.x.shape == log.u.shape == log.x_ref.shape == (round(DURATION / hd.PAPER_TS),)
    assert log.v_ref is None and log.Ts == hd.PAPER_TS
    np.testing.assert_allclose(log.x / hd.PAPER_RESOLUTION, np.round(log.x / hd.PAPER_RESOLUTION), atol=1e-6)
    assert np.max(np.abs(log.x_ref - log.x)) < 5e-3 and np.max(np.abs(log.u)) < hd.U_MAX
    speed = np.abs(np.gradient(log.x_ref, log.t))
    assert 0.06 <= speed.max() <= 0.1 + 1e-9 and np.mean(speed < 2e-3) > 0.05  # dwells and slow motion


def test_write_case_round_trips(tmp_path):
    c = case(1, "cogging")
    log_path, model_path = hd.write_case(c, tmp_path / "cases")
    log = read_log(log_path, resolution=5e-7)
    for key in ("t", "x", "u", "x_ref"):
        np.testing.assert_array_equal(getattr(log, key), getattr(c.log, key))
    assert rig_model(read_model(model_path)) == rig_model(check_model(c.model))
    assert sorted(p.name for p in (tmp_path / "cases").iterdir()) == ["cogging-1.npz", "cogging-1.toml"]


def test_seeds_fix_everything():
    again = hd.hidden_case(0, "input_disturbance", DURATION)
    first = case(0, "input_disturbance")
    for key in ("x", "u", "x_ref"):
        np.testing.assert_array_equal(getattr(again.log, key), getattr(first.log, key))
    assert again.params == first.params and again.fraction == first.fraction
    other = case(1, "input_disturbance")
    assert not np.array_equal(other.log.x_ref, first.log.x_ref) and other.params != first.params
    # the trajectory family depends on the seed only, not on the effect
    np.testing.assert_array_equal(case(0, "offset").log.x_ref, first.log.x_ref)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="unknown effect 'friction'"):
        hd.hidden_case(0, "friction")
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        hd.hidden_case(-1, "none")
    with pytest.raises(ValueError, match="duration_s must be a finite number"):
        hd.hidden_case(0, "none", duration_s=0.0)
