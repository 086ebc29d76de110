"""The position force in the search: named and recovered when the force is not periodic within the
travel, and never preferred to cogging when it is."""
from functools import cache

import pytest

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis.recovery import TOLERANCE, parameter_errors
from lae_jax.diagnosis.resimulate import controller_output
from lae_jax.diagnosis.search import EFFECT_PARAMS, search
from lae_jax.diagnosis.synthetic import hidden_case
from lae_jax.io.model_file import check_model, rig_model

DURATION = 4.0


@cache
def _searched(seed, effect):
    case = hidden_case(seed, effect, DURATION)
    model = check_model(case.model)
    prep = idf.prepare(case.log.t, case.log.x, case.log.u, case.log.Ts, u_law=controller_output(case.log, model),
                       u_max=model["controller"]["u_max"])
    return case, prep, search(prep, rig_model(model), max_effects=1, n_boot=200)


def _round(found):
    return {c["name"]: c for c in found["rounds"][0]}


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("seed", [0, 1])
def test_a_slow_position_force_is_named_and_its_size_recovered(seed):
    case, prep, found = _searched(seed, "position_force")
    first = found["effects"][0]
    assert first["name"] == "position_force" and first["significant"], _round(found)
    p = found["final"].rig.position_force
    assert (p.center, p.half_range) == pytest.approx(idf.position_range(prep))
    errors = parameter_errors("position_force", case.params, EFFECT_PARAMS["position_force"](found["final"].rig))
    assert errors["force"] <= TOLERANCE["position_force"]["force"], (errors, case.params)
    # a sine up to two travels long does not describe it
    candidates = _round(found)
    assert candidates["cogging"]["rmse_held"] > 2 * candidates["position_force"]["rmse_held"]


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_periodic_force_within_the_travel_is_cogging_not_a_position_force():
    _, _, found = _searched(0, "cogging")
    assert found["effects"][0]["name"] == "cogging" and found["effects"][0]["significant"]
    candidates = _round(found)
    assert candidates["position_force"]["rmse_held"] > 2 * candidates["cogging"]["rmse_held"]
