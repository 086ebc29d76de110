import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.params import encoder_spec
from lae_jax.estimation_set import estimation_set
from tuning.optim import objectives as obj
from tuning.optim.gainsfile import make_gains, read_gains, validate, write_gains
from tuning.optim.gradient import gradient_tune, make_step
from tuning.optim.search import batched, cross_entropy, random_search
from tuning.optim.space import BOUNDS, NAMES, PAPER, from_unconstrained, mask, to_unconstrained

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SPEC = encoder_spec()


def test_every_unconstrained_point_maps_inside_the_bounds():
    theta = jax.random.normal(jax.random.PRNGKey(0), (1000, 5)) * 30
    g = from_unconstrained(theta)
    for name in NAMES:
        lo, hi, _ = BOUNDS[name]
        vals = np.asarray(getattr(g, name))
        assert np.all((vals >= lo) & (vals <= hi)), name


def test_unconstrained_round_trip():
    back = from_unconstrained(to_unconstrained(PAPER))
    for name in NAMES:
        assert float(getattr(back, name)) == pytest.approx(float(getattr(PAPER, name)), rel=1e-9)
    with pytest.raises(ValueError, match="wb_hz must lie in"):
        to_unconstrained(PAPER._replace(wb_hz=5000.0))
    with pytest.raises(ValueError, match="unknown gain"):
        mask(("wb_hz", "Kd"))


def _toy(theta):
    return jnp.sum((theta - jnp.array([1.0, -0.5, 0.3, 0.0, 0.0])) ** 2)


def test_random_search_and_cross_entropy_find_a_quadratic_minimum():
    objective = batched(_toy)
    theta0 = jnp.zeros(5)
    active = mask(("wb_hz", "zeta", "vmin"))
    rs = random_search(objective, jax.random.PRNGKey(1), theta0, active, 256)
    ce = cross_entropy(objective, jax.random.PRNGKey(2), theta0, active, 12, 32)
    assert rs.evaluations == 256 and ce.evaluations == 12 * 32
    assert ce.value < rs.value < float(_toy(theta0))
    assert ce.value < 1e-2
    for r in (rs, ce):
        hist = [h[1] for h in r.history]
        assert all(b <= a for a, b in zip(hist, hist[1:]))  # best-so-far never rises
        np.testing.assert_array_equal(r.theta[3:], 0.0)  # inactive gains stay put


def test_gradient_tune_converges_skips_nan_updates_and_compiles_once():
    traces = []

    def surrogate(theta, temperature):
        traces.append(1)
        return _toy(theta) * (1 + 0 * temperature)

    res = gradient_tune(surrogate, jax.jit(_toy), jnp.zeros(5), mask(("wb_hz", "zeta", "vmin")), 200, learning_rate=0.05)
    assert res.value < 1e-3
    assert len(traces) == 1  # one trace for the jitted step (its first value starts the history)
    assert res.history[0][1] == pytest.approx(float(_toy(jnp.zeros(5))), rel=1e-12)
    # runs from two starts on one surrogate share one compiled step
    step = make_step(surrogate, 0.05)
    for start in (jnp.zeros(5), jnp.full(5, 0.3)):
        gradient_tune(surrogate, jax.jit(_toy), start, mask(("wb_hz",)), 3, learning_rate=0.05, step=step)
    assert len(traces) == 2

    nan_loss = lambda theta, temperature: jnp.sqrt(-jnp.sum(theta**2) - 1.0)  # noqa: E731
    res = gradient_tune(nan_loss, jax.jit(_toy), jnp.ones(5), mask(("wb_hz",)), 5)
    np.testing.assert_array_equal(res.theta, np.ones(5))  # every non-finite update was skipped


@pytest.fixture(scope="module")
def small_set():
    return estimation_set(jax.random.PRNGKey(3), 4, 500, SPEC)


def test_smooth_objective_tends_to_hard_objective(small_set):
    hard = float(obj.open_loop_objective(PAPER, small_set, SPEC))
    gaps = [abs(float(obj.open_loop_objective(PAPER, small_set, SPEC, rule="smooth", temperature=t)) - hard)
            for t in (1.0, 0.1, 0.01)]
    assert gaps[2] < gaps[0] and gaps[2] < 0.05 * hard


def test_open_loop_objective_gradient_matches_finite_differences(small_set):
    f = lambda th: obj.open_loop_objective(from_unconstrained(th), small_set, SPEC, rule="smooth", temperature=0.3)  # noqa: E731
    theta = to_unconstrained(PAPER._replace(wb_hz=70.0, C=0.02))
    g = jax.grad(f)(theta)
    for i in range(4):
        d = jnp.zeros(5).at[i].set(1e-6)
        fd = (f(theta + d) - f(theta - d)) / 2e-6
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-9)
    assert float(g[4]) == 0.0  # Ka plays no part in the open loop


def test_zero_profiles_and_plants_are_refused():
    with pytest.raises(ValueError, match="n_profiles must be an integer >= 1"):
        estimation_set(jax.random.PRNGKey(0), 0, 500, SPEC)
    with pytest.raises(ValueError, match="n_periods"):
        estimation_set(jax.random.PRNGKey(0), 2, 10, SPEC)
    with pytest.raises(ValueError, match="plant draws"):
        obj.draw_plants(jax.random.PRNGKey(0), 0, SPEC)


def test_plant_draws_stay_in_their_ranges():
    d = obj.draw_plants(jax.random.PRNGKey(4), 200, SPEC)
    nominal = obj.paper_rig()
    ratio = np.asarray(d.plants.mass) / nominal.mass
    assert ratio.min() >= 0.8 and ratio.max() <= 1.2
    fs_fc = np.asarray(d.plants.stribeck.static) / np.asarray(d.plants.coulomb)
    assert fs_fc.min() >= 1.1 and fs_fc.max() <= 1.5
    assert np.all((np.asarray(d.offsets) >= 0) & (np.asarray(d.offsets) < SPEC.resolution))


def _gains(**change):
    g = make_gains("combined", SPEC, 80.0, 0.6, 0.003, 0.01, 10.0, provenance={"seed": 0})
    g.update(change)
    return g


def test_gains_file_round_trip(tmp_path):
    path = write_gains(tmp_path / "gains.json", _gains())
    assert read_gains(path) == json.loads(path.read_text())
    assert not [p for p in tmp_path.iterdir() if p.name != "gains.json"]  # nothing left from the atomic write


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(schema_version=3), "schema_version 3"),
        (dict(KD2=1e5), "KD2 must lie in the Jury region"),
        (dict(KD1=-5.0), "KD1 must be finite and > 0"),
        (dict(wb_hz=81.0), "disagrees with wb_hz"),
        (dict(estimator="wiener"), "estimator must be one of"),
        (dict(Ka=-1.0), "Ka must be >= 0"),
        (dict(vmin=float("nan")), "vmin must be a finite number"),
    ],
)
def test_bad_gains_are_refused(change, match):
    with pytest.raises(ValueError, match=match):
        validate(_gains(**change))


def _loop_gains():
    return make_gains("combined", SPEC, 80.0, 0.6, 0.003, 0.01, 40.0, loop_wb_hz=40.0, loop_zeta=1.0)


def test_loop_block_round_trip_and_absent_by_default(tmp_path):
    g = _loop_gains()
    assert set(g["loop"]) == {"wb_hz", "zeta", "KD1", "KD2"}
    want = obj.lae_gains(40.0, 1.0, SPEC.Ts, g["mapping"])
    assert g["loop"]["KD1"] == float(want.KD1) and g["loop"]["KD2"] == float(want.KD2)
    assert g["loop"]["KD1"] != g["KD1"]  # its own LAE, not the estimation one
    assert read_gains(write_gains(tmp_path / "gains.json", g)) == g
    assert "loop" not in _gains()  # files without it (Ka on the main LAE) stay valid
    with pytest.raises(ValueError, match="give both or neither"):
        make_gains("combined", SPEC, 80.0, 0.6, 0.003, 0.01, 40.0, loop_wb_hz=40.0)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda b: b.pop("KD1"), "missing key\\(s\\): loop.KD1"),
        (lambda b: b.pop("zeta"), "missing key\\(s\\): loop.zeta"),
        (lambda b: b.update(KD2=1e5), "loop.KD2 must lie in the Jury region"),
        (lambda b: b.update(KD1=-3.0), "loop.KD1 must be > 0"),
        (lambda b: b.update(KD1=1.001 * b["KD1"]), "loop.KD1 = .* disagrees with loop.wb_hz"),
        (lambda b: b.update(wb_hz=41.0), "loop.KD1 = .* disagrees with loop.wb_hz"),
        (lambda b: b.update(zeta=float("inf")), "loop.zeta must be a finite number"),
        (lambda b: b.update(wb_hz="40"), "loop.wb_hz must be a finite number"),
    ],
    ids=["no-KD1", "no-zeta", "outside-jury", "negative-KD1", "KD1-disagrees", "wb-disagrees", "inf-zeta", "string"],
)
def test_bad_loop_block_is_refused(edit, match):
    g = _loop_gains()
    edit(g["loop"])
    with pytest.raises(ValueError, match=match):
        validate(g)


def test_loop_block_must_be_an_object():
    with pytest.raises(ValueError, match="loop must be a JSON object"):
        validate(_gains(loop=[40.0, 1.0]))


def test_missing_key_and_bad_files_are_refused(tmp_path):
    g = _gains()
    del g["Ka"]
    with pytest.raises(ValueError, match="missing key\\(s\\): Ka"):
        validate(g)
    bad = tmp_path / "gains.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_gains(bad)
    with pytest.raises(ValueError, match="must be a .json file"):
        read_gains(tmp_path / "gains.toml")
    with pytest.raises(ValueError, match="does not exist"):
        read_gains(tmp_path / "missing.json")


def test_tune_end_to_end_small(tmp_path, monkeypatch):
    from tuning.optim import tune as tune_module
    from tuning.cli import main

    # the default target "both": one loop design beside the estimation shortlist keeps the test short
    monkeypatch.setattr(tune_module, "LOOP_BANDWIDTHS_HZ", (30.0,))
    monkeypatch.setattr(tune_module, "LOOP_DAMPINGS", (1.0,))
    args = ["tune", "--out", str(tmp_path), "--quiet", "--profiles", "3", "--duration", "0.2", "--budget", "16",
            "--grad-steps", "3", "--plants", "2", "--ka-grid", "4", "--ka-steps", "2", "--eval-profiles", "3",
            "--eval-plants", "2"]
    assert main(args) == 0
    for name in ("gains.json", "lae_gains.h", "report.json", "convergence.png", "errors_vs_paper.png",
                 "heldout_estimates.png", "ka_tradeoff.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    gains = read_gains(tmp_path / "gains.json")
    report = json.loads((tmp_path / "report.json").read_text())
    stage = report["open_loop_stage"]
    # the paper's gains are the first search candidate, so the chosen point is never worse
    best = min(m["best_objective"] for m in stage["methods"].values())
    assert best <= stage["paper_objective"] + 1e-12
    assert gains["provenance"]["seed"] == 0
    assert set(report["held_out"]) >= {"tuned", "paper", "ratios"}
    assert report["target"] == "both"
    # the estimation LAE is the candidate with the best validation objective; Ka's LAE is the Ka stage's
    val = stage["validation"]
    rows = {r["candidate"]: r for r in val["candidates"]}
    chosen = rows[val["chosen"]]
    assert chosen["validation_objective"] == min(r["validation_objective"] for r in rows.values())
    assert gains["wb_hz"] == pytest.approx(chosen["wb_hz"], rel=1e-12)
    assert gains["zeta"] == pytest.approx(chosen["zeta"], rel=1e-12)
    assert report["lae_design"] == val["selection"]["estimator"]
    # the blend is tuned beside the M/T design and reported where validation prefers it
    blend = stage["blend"]
    assert gains["estimator"] == report["exported_estimator"] == blend["selection"]["estimator"]
    assert blend["selection"]["incumbent"] == report["lae_design"]
    assert ("blend" in gains) == blend["exported"] == (gains["estimator"] == "lae_edge_blend")
    if blend["exported"]:
        assert gains["blend"] == blend["values"] and "#define LAE_USE_BLEND        1" in (tmp_path / "lae_gains.h").read_text()
        assert report["generalisation"]["exported_estimator"] == "lae_edge_blend"
        assert report["generalisation"]["lae_design"]["exported_estimator"] == report["lae_design"]
        noise = report["generalisation"]["noise_gain"]  # the blend's: its slow LAE's at constant speed
        assert noise == blend["noise_gain"] and noise["bounded"] and noise["noise_gain_db"] <= noise["limit_db"]
    best = report["ka_stage"]["grid_best"]
    loop = report["loop_lae"]
    assert (loop["wb_hz"], loop["zeta"]) == pytest.approx((best["wb_hz"], best["zeta"]), rel=1e-12)
    assert {r["origin"] for r in report["ka_stage"]["grid"]} == {"estimation_shortlist", "loop_designs"}
    assert ("loop" in gains) == loop["separate"]
    if loop["separate"]:
        assert (gains["loop"]["wb_hz"], gains["loop"]["zeta"]) == (loop["wb_hz"], loop["zeta"])
        assert "#define LAE_LOOP_KD1" in (tmp_path / "lae_gains.h").read_text()
    else:
        assert (gains["wb_hz"], gains["zeta"]) == pytest.approx((loop["wb_hz"], loop["zeta"]), rel=1e-9)
    held = report["held_out"]["tuned"]
    assert (held["loop_lae"]["wb_hz"], held["loop_lae"]["zeta"]) == pytest.approx((loop["wb_hz"], loop["zeta"]))
    def evaluate_file(g, name):
        write_gains(tmp_path / f"{name}.json", g)
        assert main(["evaluate", "--gains", str(tmp_path / f"{name}.json"), "--out", str(tmp_path / name),
                     "--quiet", "--profiles", "2", "--duration", "0.2", "--plants", "2"]) == 0
        return json.loads((tmp_path / name / "evaluation.json").read_text())["tuned"]

    ev = evaluate_file(gains, "ev")
    assert ev["loop_lae"]["source"] == ("loop" if "loop" in gains else "estimation")
    # on the tuning's held-out sizes evaluate gives back its held-out open loop (the blend's, if reported)
    assert main(["evaluate", "--gains", str(tmp_path / "gains.json"), "--out", str(tmp_path / "ev3"), "--quiet",
                 "--profiles", "3", "--duration", "0.2", "--plants", "2"]) == 0
    ev3 = json.loads((tmp_path / "ev3" / "evaluation.json").read_text())
    assert ev3["tuned"]["open_loop"] == report["held_out"]["tuned"]["open_loop"]
    assert ev3["paper"]["open_loop"] == report["held_out"]["paper"]["open_loop"]

    # evaluate reads the loop block: the closed loop runs the loop LAE, the open loop the estimation LAE
    base = (report["lae_design"], SPEC, gains["wb_hz"], gains["zeta"], gains["vmin"], gains["C"], gains["Ka"])
    one = evaluate_file(make_gains(*base), "one_lae")
    two = evaluate_file(make_gains(*base, loop_wb_hz=40.0, loop_zeta=1.0), "two_lae")
    slow = evaluate_file(make_gains(*base[:2], 40.0, 1.0, *base[4:]), "slow_lae")
    assert one["loop_lae"]["source"] == "estimation" and two["loop_lae"] == {"wb_hz": 40.0, "zeta": 1.0,
                                                                             "source": "loop"}
    assert two["open_loop"] == one["open_loop"]
    assert two["closed_loop"] == slow["closed_loop"]
    assert two["closed_loop"]["margins"] != one["closed_loop"]["margins"]


def test_bad_tune_arguments_are_refused(tmp_path):
    from tuning.optim.tune import tune

    with pytest.raises(ValueError, match="target must be one of"):
        tune(tmp_path, target="speed")
    with pytest.raises(ValueError, match="estimator must be one of"):
        tune(tmp_path, estimator="wiener")
    with pytest.raises(ValueError, match="n_profiles must be an integer >= 1"):
        tune(tmp_path, n_profiles=0)


def test_loop_designs_are_slower_lae_designs_with_paper_thresholds(small_set):
    from tuning.optim.tune import LOOP_BANDWIDTHS_HZ, _loop_shortlist

    designs = _loop_shortlist(small_set, SPEC, "lae")
    wbs = sorted({round(float(from_unconstrained(jnp.asarray(th)).wb_hz), 6) for th, _ in designs})
    assert wbs == sorted(LOOP_BANDWIDTHS_HZ)
    assert all(np.isfinite(v) and v > 0 for _, v in designs)
