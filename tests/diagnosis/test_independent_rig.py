"""The independent rig generator: a separate world (imports), its physics against closed forms, its
steady state against the friction curve, hidden-force fractions, the nominal model, and the bench's
scoring on its logs."""
import ast
import math
import subprocess
import sys
import textwrap
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from lae_jax.diagnosis import independent_rig as ir
from lae_jax.io.model_file import check_model

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SOURCE = Path(ir.__file__)
DURATION = 3.0
#: What the generator may import: the standard library bits, numpy, jax, the log container and the
#: model-file checker.
ALLOWED = {"__future__", "math", "functools", "typing", "numpy", "jax", "jax.numpy", "lae_jax.io.logs",
           "lae_jax.io.model_file"}
FORBIDDEN = ("lae_jax.plant", "lae_jax.control", "lae_jax.encoder", "lae_jax.diagnosis.identify",
             "lae_jax.diagnosis.search", "lae_jax.diagnosis.synthetic", "lae_jax.diagnosis.api",
             "lae_jax.diagnosis.resimulate", "lae_jax.diagnosis.recovery")


@cache
def case(seed, effect, duration=DURATION, nominal_error=ir.NOMINAL_ERROR):
    return ir.independent_case(seed, effect, duration, nominal_error)


def test_the_module_imports_only_numpy_jax_the_log_and_the_model_checker():
    imported = set()
    for node in ast.walk(ast.parse(SOURCE.read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    assert imported <= ALLOWED, imported - ALLOWED


def test_a_case_runs_where_the_diagnosis_world_cannot_be_imported():
    # lae_jax's own __init__ imports the plant; stub the packages so that only the modules named are
    # loaded, and refuse every forbidden one
    root = SOURCE.parents[2]
    script = textwrap.dedent(f"""
        import importlib.abc, importlib.util, sys, types
        FORBIDDEN = {FORBIDDEN!r}
        class Refuse(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name.startswith(FORBIDDEN):
                    raise ImportError("forbidden: " + name)
                return None
        sys.meta_path.insert(0, Refuse())
        for pkg in ("lae_jax", "lae_jax.io", "lae_jax.diagnosis"):
            m = types.ModuleType(pkg)
            m.__path__ = [{str(root)!r} + "/" + pkg.replace(".", "/")]
            sys.modules[pkg] = m
        spec = importlib.util.spec_from_file_location("lae_jax.diagnosis.independent_rig", {str(SOURCE)!r})
        ir = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = ir
        spec.loader.exec_module(ir)
        c = ir.independent_case(0, "cogging", 1.5)
        loaded = sorted(m for m in sys.modules if m.startswith("lae_jax."))
        print(c.effect, c.fraction > 0, loaded)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=root, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("cogging True"), out.stdout
    assert not any(name in out.stdout for name in FORBIDDEN)


def _bare(**changes):
    """Simulation parameters of a free mass: no force, no controller, no encoder error."""
    p = {k: 0.0 for k in ir.SIM_KEYS}
    p.update(mass=2.0, force_constant=3.0, stribeck_velocity=1e-2, v_eps=1e-4, cogging_period=1e-2,
             cyclic_period=1e-2, half_range=1.0, alpha=1.0, u_max=100.0)
    p.update(changes)
    return p


def test_with_no_force_the_mass_coasts_and_viscous_friction_decays_it_exponentially():
    n, x0, v0 = 2000, 0.02, 0.05
    t = np.arange(n) * ir.TS
    coast = ir.simulate(_bare(), "pd_position", np.zeros(n), x0=x0, v0=v0)
    np.testing.assert_allclose(coast.v, v0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(coast.x, x0 + v0 * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(coast.x_m, np.round(coast.x / ir.RESOLUTION) * ir.RESOLUTION, rtol=0, atol=1e-15)
    assert np.all(coast.u == 0.0)
    m, fv = 2.0, 7.0
    decay = ir.simulate(_bare(viscous=fv), "pd_position", np.zeros(n), x0=x0, v0=v0)
    np.testing.assert_allclose(decay.v, v0 * np.exp(-fv * t / m), rtol=1e-11)
    np.testing.assert_allclose(decay.x, x0 + v0 * m / fv * (1 - np.exp(-fv * t / m)), rtol=0, atol=1e-13)
    # energy: the kinetic energy lost is what the viscous force dissipated
    dissipated = np.trapezoid(fv * decay.v ** 2, t)
    assert 0.5 * m * (v0 ** 2 - decay.v[-1] ** 2) == pytest.approx(dissipated, rel=1e-6)


@pytest.mark.parametrize("periods", [2.5, 2.513])
def test_a_constant_input_accelerates_the_mass_after_the_delay(periods):
    n, m, kf, level = 500, 2.0, 3.0, 0.4
    t = np.arange(n) * ir.TS
    delay = periods * ir.TS
    tr = ir.simulate(_bare(delay=delay), "pd_position", np.zeros(n), disturbance=np.full(n, level), x0=0.0)
    a = kf * level / m
    lag = np.clip(t - delay, 0.0, None)
    np.testing.assert_allclose(tr.x, 0.5 * a * lag ** 2, rtol=0, atol=a * (ir.TS / ir.SUBSTEPS) ** 2)
    np.testing.assert_allclose(tr.u, level)  # the logged input holds the disturbance
    np.testing.assert_allclose(tr.u_plant[5:], level)
    assert np.all(tr.u_plant[:2] == 0.0)  # nothing reached the plant before the delay


def test_regularised_friction_is_the_nominal_curve_above_ten_v_eps_and_the_step_is_stable():
    c = case(0, "stribeck")
    p = c.truth
    v = np.r_[-np.geomspace(10 * p["v_eps"], 0.2, 400), np.geomspace(10 * p["v_eps"], 0.2, 400)]
    curve = np.sign(v) * (p["coulomb"] + (p["static"] - p["coulomb"]) * np.exp(-(v / p["stribeck_velocity"]) ** 2))
    curve += p["viscous"] * v
    np.testing.assert_allclose(np.asarray(ir.friction(v, p)), curve, rtol=0.01)
    assert p["static"] > p["coulomb"]
    for effect in ("stribeck", "coulomb", "mass"):
        q = case(0, effect).truth
        assert ir.TS / ir.SUBSTEPS * max(q["static"], q["coulomb"]) / (q["v_eps"] * q["mass"]) < 1
        assert q["stability_number"] < 1


def _constant_speed_windows(log, settle_s=0.2, least_s=0.1):
    v_ref = log.v_ref if log.v_ref is not None else np.gradient(log.x_ref, log.t)
    steady = (np.abs(np.gradient(v_ref, log.t)) < 1e-9) & (np.abs(v_ref) > 1e-4)
    edges = np.flatnonzero(np.diff(np.r_[0, steady.astype(int), 0]))
    settle, least = int(settle_s / log.Ts), int(least_s / log.Ts)
    return [slice(a + settle, b) for a, b in zip(edges[::2], edges[1::2]) if b - a - settle >= least]


@pytest.mark.parametrize("seed", [1, 3])  # a PD and a PI loop
def test_steady_state_force_on_constant_speed_segments_is_the_true_friction_curve(seed):
    c = case(seed, "none", 4.0, 0.0)
    p = c.truth
    speeds, forces = [], []
    for w in _constant_speed_windows(c.log):
        speeds.append(np.polyfit(c.log.t[w], c.log.x[w], 1)[0])
        forces.append(p["force_constant"] * np.mean(c.log.u[w]))
    speeds, forces = np.array(speeds), np.array(forces)
    assert speeds.size >= 3 and speeds.min() < 0 < speeds.max()
    fit = np.linalg.lstsq(np.c_[np.sign(speeds), speeds], forces, rcond=None)[0]
    assert fit[0] == pytest.approx(p["coulomb"], rel=0.02) and fit[1] == pytest.approx(p["viscous"], rel=0.01)
    np.testing.assert_allclose(forces, np.sign(speeds) * p["coulomb"] + p["viscous"] * speeds, rtol=0.01)


def _law(log, truth, kind):
    """The documented controller law, per sample, on the logged position."""
    ctrl = truth["controller"]
    alpha = 1 - math.exp(-2 * math.pi * ctrl["velocity_filter_hz"] * log.Ts)
    u, prev, vf, integral = np.zeros(log.x.size), log.x[0], 0.0, 0.0
    for k, xm in enumerate(log.x):
        vf += alpha * ((xm - prev) / log.Ts - vf)
        prev = xm
        if kind == "pd_position":
            u[k] = ctrl["kp"] * ctrl["kv"] * (log.x_ref[k] - xm) - ctrl["kv"] * vf
        else:
            err = log.v_ref[k] - vf
            u[k] = ctrl["Kp"] * err + ctrl["Ki"] * integral
            integral += log.Ts * err
    return u


@pytest.mark.parametrize("seed", [0, 2])
def test_the_logged_u_is_the_documented_law_and_the_librarys_own(seed):
    from lae_jax.diagnosis.resimulate import controller_output

    c = case(seed, "cogging")
    assert c.controller == ir.CONTROLLERS[(seed // 2) % 2]
    np.testing.assert_allclose(c.log.u, _law(c.log, c.truth, c.controller), rtol=0, atol=1e-9)
    assert np.abs(c.log.u).max() < c.model["controller"]["u_max"]
    if ir.filter_key_known():  # the model file states the filter: the diagnosis's law is the same
        np.testing.assert_allclose(controller_output(c.log, c.model), c.log.u, rtol=0, atol=1e-9)


def test_the_log_is_on_the_grid_and_follows_a_reference_within_its_ranges():
    for seed in (0, 2):
        c = case(seed, "none")
        log = c.log
        n = round(DURATION / ir.TS)
        assert log.t.shape == log.x.shape == log.u.shape == log.x_ref.shape == (n,) and log.Ts == ir.TS
        assert (log.v_ref is None) == (c.controller == "pd_position")
        np.testing.assert_allclose(log.x / ir.RESOLUTION, np.round(log.x / ir.RESOLUTION), atol=1e-6)
        travel, speed = c.truth["travel"], c.truth["peak_speed"]
        assert ir.TRAVEL[0] <= travel <= ir.TRAVEL[1] and ir.PEAK_SPEED[0] <= speed <= ir.PEAK_SPEED[1]
        assert ir.X_LOW - 1e-12 <= log.x_ref.min() and log.x_ref.max() <= ir.X_LOW + travel + 1e-12
        v_ref = np.gradient(log.x_ref, log.t)
        assert np.abs(v_ref).max() <= speed * 1.01 and np.all(np.abs(v_ref[: int(0.25 / ir.TS)]) < 1e-9)
        assert np.max(np.abs(log.x - log.x_ref)) < 0.01
    again = ir.independent_case(0, "none", DURATION)
    np.testing.assert_array_equal(again.log.x, case(0, "none").log.x)


def _recomputed_fraction(c):
    """RMS of the hidden force from the log and the stated parameters, over RMS of Kf u."""
    p, x, t, kf = c.params, c.log.x, c.log.t, c.truth["force_constant"]
    if c.effect == "offset":
        force = np.full_like(x, p["offset"])
    elif c.effect == "cogging":
        force = p["amplitude"] * np.sin(2 * np.pi * x / p["period"] + p["phase"])
    elif c.effect == "position_force":
        s = np.clip((x - p["center"]) / p["half_range"], -1, 1)
        force = sum(p[f"p{k}"] * np.polynomial.legendre.Legendre.basis(k)(s) for k in range(1, 5))
    else:
        d = c.truth["disturbance"]
        if d["waveform"] == "sine":
            force = kf * (d["bias"] + d["amplitude"] * np.sin(2 * np.pi * d["frequency"] * t + d["phase"]))
        else:
            on = np.mod(d["frequency"] * t + d["phase"] / (2 * np.pi), 1.0) < d["duty"]
            force = kf * np.where(on, d["bias"] + d["amplitude"], 0.0)  # a 0/U pulse train
            assert d["bias"] == d["amplitude"] > 0
    return np.sqrt(np.mean(force ** 2) / np.mean((kf * c.log.u) ** 2))


@pytest.mark.parametrize("effect", ["offset", "cogging", "position_force", "input_disturbance"])
def test_a_hidden_force_is_the_target_fraction_of_the_drive(effect):
    for seed in (0, 2):
        c = case(seed, effect)
        assert ir.FRACTION[0] <= c.target <= ir.FRACTION[1]
        assert c.fraction == pytest.approx(c.target, rel=0.10)
        assert _recomputed_fraction(c) == pytest.approx(c.fraction, rel=0.01)


@pytest.mark.parametrize("effect", ["stribeck", "encoder_cyclic", "input_delay", "mass", "viscous", "coulomb"])
def test_an_effect_misses_its_fraction_only_at_the_bound_of_its_strength(effect):
    c = case(0, effect)
    p, nominal = c.params, c.model["plant"]
    at_bound = {
        "stribeck": lambda: p["static"] >= 0.99 * ir.STRIBECK_RATIO * c.truth["coulomb"],
        "encoder_cyclic": lambda: 2 * math.pi * p["amplitude"] / p["period"] >= 0.99 * ir.CYCLIC_SLOPE,
        "input_delay": lambda: p["delay"] >= 0.999 * ir.MAX_DELAY_PERIODS * ir.TS,
    }.get(effect, lambda: min(abs(abs(p[effect] / nominal[effect] - 1) - b) for b in ir.PARAMETER_CHANGE) < 1e-9)
    assert c.fraction == pytest.approx(c.target, rel=0.10) or at_bound()
    if effect in ir.PARAMETER_EFFECTS:
        change = abs(p[effect] / nominal[effect] - 1)
        assert ir.PARAMETER_CHANGE[0] - 1e-9 <= change <= ir.PARAMETER_CHANGE[1] + 1e-9


@pytest.mark.parametrize("effect", ["none", "mass", "cogging", "coulomb"])
def test_the_nominal_model_lacks_the_effect_and_is_off_by_the_stated_error(effect):
    c = case(2, effect)
    model = check_model(c.model)
    plant, truth = model["plant"], c.truth
    assert plant["force_constant"] == truth["force_constant"] and plant["offset"] == 0.0
    assert model["encoder"] == {"resolution": ir.RESOLUTION, "count": "round"} and model["sampling"]["Ts"] == ir.TS
    assert model["controller"]["kind"] == c.controller and model["controller"]["velocity"] == "backward"
    assert ("velocity_filter_hz" in model["controller"]) == ir.filter_key_known()
    assert "effects" not in model and "friction" not in model
    for key in ir.PARAMETER_EFFECTS:
        rel = plant[key] / truth[key] - 1
        if key == effect:
            assert ir.PARAMETER_CHANGE[0] - 1e-9 <= abs(truth[key] / plant[key] - 1) <= ir.PARAMETER_CHANGE[1] + 1e-9
        else:
            assert 0 < abs(rel) <= ir.NOMINAL_ERROR
    if effect == "cogging":
        assert truth["cogging_amplitude"] == c.params["amplitude"] > 0
        assert ir.COGGING_PERIOD[0] <= c.params["period"] <= ir.COGGING_PERIOD[1] * truth["travel"]
    exact = ir.independent_case(2, effect, DURATION, nominal_error=0.0).model["plant"]
    for key in ir.PARAMETER_EFFECTS:
        if key != effect:
            assert exact[key] == truth[key]


def test_bad_arguments_are_refused():
    for kwargs, match in (({"seed": -1, "effect": "none"}, "seed"), ({"seed": 0, "effect": "backlash"}, "unknown effect"),
                          ({"seed": 0, "effect": "none", "duration_s": 0.5}, "duration_s"),
                          ({"seed": 0, "effect": "none", "nominal_error": 0.7}, "nominal_error")):
        with pytest.raises(ValueError, match=match):
            ir.independent_case(**kwargs)
    with pytest.raises(ValueError, match="kind"):
        ir.simulate(_bare(), "p_velocity", np.zeros(10))
    with pytest.raises(ValueError, match="delay"):
        ir.simulate(_bare(delay=11 * ir.TS), "pd_position", np.zeros(10))


# -- the bench on the independent generator ---------------------------------------------------------
def test_scoring_of_parameters_handles_zero_truths_missing_keys_and_position_forces():
    from tuning.diagnose.bench import score_params

    sine = {"bias": 0.0, "amplitude": 2.0, "frequency": 1.0, "phase": 0.0}
    err = score_params("input_disturbance", sine, {"bias": 0.2, "amplitude": 2.0, "frequency": 1.0, "phase": 6.2})
    assert err["bias"] == pytest.approx(0.1) and err["amplitude"] == 0.0  # a zero bias against the amplitude
    assert err["phase"] == pytest.approx(2 * math.pi - 6.2) and "duty" not in err
    square = {**sine, "bias": 1.0, "amplitude": 1.0, "duty": 0.4}
    assert score_params("input_disturbance", square, sine)["duty"] is None  # a sine fitted to a square wave
    assert score_params("input_disturbance", square, {**square, "duty": 0.43})["duty"] == pytest.approx(0.03)
    assert score_params("offset", {"offset": 1.0}, {})["offset"] is None
    truth = {"p1": 0.3, "p2": -1.0, "p3": 0.2, "p4": 0.0, "center": 0.05, "half_range": 0.03}
    # the same force as a series on another range (numpy's own change of domain), but for a constant
    from numpy.polynomial import Legendre

    series = Legendre([0.7, 0.3, -1.0, 0.2], domain=[0.02, 0.08]).convert(domain=[0.025, 0.075])
    other = {**dict(zip(("p1", "p2", "p3", "p4"), np.r_[series.coef, 0.0][1:5])), "center": 0.05, "half_range": 0.025}
    assert score_params("position_force", truth, other)["force"] < 1e-9
    assert score_params("position_force", truth, {**truth, "p2": -1.1})["force"] == pytest.approx(
        0.1 / math.sqrt(0.3 ** 2 * 5 / 3 + 1.0 + 0.2 ** 2 * 5 / 7), rel=0.02)
    assert score_params("position_force", truth, {"p1": 0.3})["force"] is None


@pytest.fixture(scope="module")
def rows():
    from tuning.diagnose.bench import run_case

    # two seeds (a PD and a PI loop), three effects: a parameter change, a new force and nothing
    return [run_case(seed, effect, DURATION, "independent") for seed, effect in
            ((0, "none"), (0, "mass"), (2, "offset"), (2, "mass"))]


def test_run_case_scores_independent_logs(rows):
    from lae_jax.diagnosis.recovery import TOLERANCE
    from tuning.diagnose.bench import OUTCOMES, summarise

    for r in rows:
        assert r["generator"] == "independent" and r["seconds"] > 0 and r["controller"] in ir.CONTROLLERS
        assert r["named"] == r["all_named"][0] if r["all_named"] else r["named"] in ("none", "error")
        if r["effect"] == "none":
            assert r["outcome"] == {"none": "none", "error": "error"}.get(r["named"], "false_alarm") and not r["extra"]
            continue
        assert r["outcome"] in OUTCOMES and r["correct"] == (r["named"] == r["effect"])
        if r["outcome"] == "error":  # the diagnosis failed on the log: kept as a failure with its message
            assert r["error"] and not r["correct"] and not r["extra"]
            continue
        assert r["outcome"] == {True: "correct" if r.get("within_tolerance") else "out_of_tolerance",
                                False: "miss" if r["named"] == "none" else "wrong"}[r["correct"]]
        assert r["extra"] == (r["correct"] and len(r["all_named"]) > 1)
        if r["correct"]:
            assert set(r["errors"]) == set(TOLERANCE[r["effect"]])
            assert r["within_tolerance"] == all(r["errors"][k] <= TOLERANCE[r["effect"]][k] for k in r["errors"])
    s = summarise(rows)
    assert s["hidden_logs"] == 3 and s["none_logs"] == 1
    assert sum(s["outcomes"].values()) == 3
    assert sum(s["per_effect"]["none"]["outcomes"].values()) == 1
    assert s["within_tolerance_rate"] == s["outcomes"]["correct"] / 3


def test_the_bench_runs_both_generators_and_lists_their_rates(tmp_path, monkeypatch):
    import json

    from tuning.diagnose import bench as bn

    seen = []

    def named_offset(log, model, seed=0, **options):  # the plumbing only: rows above run the diagnosis itself
        seen.append(log.meta)
        return {"cause": "offset", "named": ["offset"], "cause_params": {"offset": 0.1}, "gain": 0.5, "effects": []}

    monkeypatch.setattr(bn, "diagnose", named_offset)
    out = bn.bench(tmp_path, seeds=[0], effects=("none",), duration_s=DURATION, progress=False, generator="both")
    assert len(seen) == 2 and {m.get("synthetic", False) for m in seen} == {True, False}
    assert out["by_generator"]["independent"]["false_alarm_rate"] == 1.0
    written = json.loads((tmp_path / "bench.json").read_text())
    assert set(written["by_generator"]) == {"synthetic", "independent"} and "summary" not in written
    assert {r["generator"] for r in out["rows"]} == {"synthetic", "independent"}
    md = (tmp_path / "bench.md").read_text()
    assert "### synthetic generator" in md and "### independent generator" in md and "### Both generators" in md
    with pytest.raises(ValueError, match="generator"):
        bn.bench(tmp_path, seeds=[0], generator="other", progress=False)


def test_a_failed_diagnosis_is_a_failure_of_the_log_not_of_the_bench(monkeypatch):
    from tuning.diagnose import bench as bn

    def fails(log, model, seed=0, **options):
        raise ValueError("model.coulomb must be finite and >= 0")

    monkeypatch.setattr(bn, "diagnose", fails)
    row = bn.run_case(0, "offset", DURATION, "independent")
    assert row["outcome"] == "error" and "coulomb" in row["error"] and not row["correct"]
    s = bn.summarise([row])
    assert s["outcomes"]["error"] == 1 and s["within_tolerance_rate"] == 0.0
