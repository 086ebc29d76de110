"""Tests of tuning.optim.generalise: validation choice, the selection rule on real estimates, bounds, noise bound."""
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lae_jax import motion_kinds as mk  # noqa: E402
from lae_jax.params import encoder_spec  # noqa: E402
from tuning.optim import generalise as gen  # noqa: E402
from tuning.optim import objectives as obj  # noqa: E402
from tuning.optim.space import BOUNDS, PAPER  # noqa: E402

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SPEC = encoder_spec()


@pytest.fixture(scope="module")
def val():
    return mk.motion_set(mk.validation_key(0), 4, 500, SPEC)


def test_selection_on_estimates(val):
    # thresholds above every speed: the combined rule always uses its LAE, so it is not better
    same = PAPER._replace(vmin=1.0)
    sel = gen.combined_or_lae(same, val.data, SPEC)
    assert sel.estimator == "lae" and sel.ratio == pytest.approx(1.0)
    # a slow LAE lags on fast motion, where a tight Condition 2 hands over to ND: clearly better
    slow = PAPER._replace(wb_hz=5.0, C=0.01)
    sel = gen.combined_or_lae(slow, val.data, SPEC)
    assert sel.estimator == "combined" and sel.ratio < 0.97 and sel.ci_high < 1.0


def test_choose_on_validation_takes_the_best_validation_objective(val):
    stage = {"methods": {"a": {"gains": PAPER._asdict(), "best_objective": 0.1},
                         "b": {"gains": PAPER._replace(wb_hz=8.0)._asdict(), "best_objective": 0.05}}}
    gains, table = gen.choose_on_validation(stage, [], val.data, SPEC, "combined")
    rows = {r["candidate"]: r for r in table["candidates"]}
    assert table["chosen"] == min(rows, key=lambda k: rows[k]["validation_objective"])
    assert gains == type(gains)(**stage["methods"][table["chosen"]]["gains"])
    # the 8 Hz LAE is better on training here (by construction) but not on validation
    assert rows["a"]["validation_objective"] < rows["b"]["validation_objective"] and table["chosen"] == "a"


def test_noise_bound_penalises_light_damping(val):
    light, damped = PAPER._replace(zeta=0.15), PAPER
    assert float(gen.noise_gain_db(light, SPEC)) > gen.NOISE_LIMIT_DB > float(gen.noise_gain_db(damped, SPEC))
    for g in (light, damped):
        plain = float(obj.open_loop_objective(g, val.data, SPEC, "combined"))
        bounded = float(gen.bounded_objective(g, val.data, SPEC, "combined"))
        excess = max(0.0, float(gen.noise_gain_db(g, SPEC)) - gen.NOISE_LIMIT_DB)
        assert bounded == pytest.approx(plain * (1 + gen.NOISE_PENALTY_PER_DB * excess), rel=1e-12)
        assert (bounded > plain) == (g is light)


def test_bounds_report():
    lo, hi, _ = BOUNDS["zeta"]
    on_lower = PAPER._replace(zeta=lo + 0.005 * (hi - lo))
    rep = gen.bounds_report(on_lower, "combined")
    assert rep["on_bound"] == ["zeta"] and rep["parameters"]["zeta"]["on_bound"] == "lower"
    wlo, whi, _ = BOUNDS["wb_hz"]
    top = PAPER._replace(wb_hz=whi * (wlo / whi) ** 0.004)  # 0.4 % below the top, in log space
    rep = gen.bounds_report(top, "lae")
    assert rep["on_bound"] == ["wb_hz"] and rep["parameters"]["wb_hz"]["on_bound"] == "upper"
    assert set(rep["parameters"]) == {"wb_hz", "zeta"}
    assert gen.bounds_report(PAPER, "combined")["on_bound"] == []
    with pytest.raises(ValueError, match="tol"):
        gen.bounds_report(PAPER, "lae", tol=0.6)


def test_scores_and_targets(val):
    s = gen.set_scores(PAPER, "combined", val.data, SPEC, val.kind, val.kinds)
    assert s["pooled"]["ratio"] == pytest.approx(1.0) and set(s["per_kind"]) == set(mk.KINDS)
    t = gen.targets(s)
    assert not t["pooled"]["met"] and not t["per_kind"]["met"] and t["pooled"]["target"] == 0.30


def test_peer_generalisation_scores_a_peer_against_the_paper():
    """The peer's report equals its own estimates scored by hand; the paper's LAE alone is not the paper's rule."""
    from lae_jax.estimation_set import estimation_set, pooled_errors
    from tuning.optim import registry

    train = estimation_set(jax.random.PRNGKey(3), 3, 500, SPEC)
    entry = registry.get("lae_edge")
    values = np.array([120.0, 0.4])
    rep = gen.peer_generalisation(entry, values, train, SPEC, seed=0, per_kind=2)
    assert set(rep["sets"]) == {"training", "validation", "test"} and rep["exported_estimator"] == "lae_edge"
    a = entry.estimate(values, train, SPEC, None)
    a_p, _ = obj.estimate(PAPER, train, SPEC, "combined", "hard")
    expected = float(pooled_errors(a, train)[0]) / float(pooled_errors(a_p, train)[0])
    assert rep["sets"]["training"]["pooled"]["ratio"] == pytest.approx(expected, rel=1e-12)
    assert set(rep["sets"]["test"]["per_kind"]) == set(mk.KINDS)
    assert rep["targets"]["pooled"]["met"] == (rep["sets"]["test"]["pooled"]["ratio"] <= gen.TARGET_POOLED)
