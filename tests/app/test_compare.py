import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.params import encoder_spec
from lae_jax.estimation_set import estimation_set
from tuning.optim import objectives as obj
from tuning.optim import registry
from lae_jax.estimation_set import with_edge_slots
from tuning.optim.gainsfile import validate

SPEC = encoder_spec()
ROW_KEYS = {"estimator", "rms_all", "rms_low_velocity", "rms_low_acceleration", "max_error", "delay_s",
            "ns_per_sample", "stop_region_ms"}


@pytest.fixture(scope="module")
def tiny():
    return estimation_set(jax.random.PRNGKey(7), 2, 400, SPEC)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name", sorted(registry.REGISTRY))
def test_every_registered_estimator_runs_at_its_start_and_bounds(name, tiny):
    entry = registry.get(name)
    if entry.choices:  # discrete settings: the first, the start and the last
        candidates = [entry.choices[0], entry.start, entry.choices[-1]]
    else:
        candidates = [jnp.asarray([pick(*entry.bounds[p][:2], entry.start[p]) for p in entry.params])
                      for pick in (lambda lo, hi, s: s, lambda lo, hi, s: lo, lambda lo, hi, s: hi)]
    data = registry.prepare(entry, tiny, SPEC)
    for vals in candidates:
        a = entry.estimate(vals, data, SPEC, None)
        assert a.shape == tiny.a_true.shape and np.all(np.isfinite(np.asarray(a))), name
    theta = registry.from_values(entry, entry.start)
    back = registry.to_values(entry, theta)
    np.testing.assert_allclose(np.asarray(back), [entry.start[p] for p in entry.params], rtol=1e-9)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_edge_slots_are_attached_once_and_required(tiny):
    entry = registry.get("timestamp")
    with pytest.raises(ValueError, match="edge slots per period"):
        entry.estimate(entry.start, tiny, SPEC, None)
    data = registry.prepare(entry, tiny, SPEC)
    assert data.edges.tick.shape == (tiny.a_true.shape[0], entry.edge_slots, tiny.a_true.shape[1])
    assert registry.prepare(entry, data, SPEC) is data  # already attached: nothing recomputed
    assert registry.prepare(registry.get("lae"), tiny, SPEC) is tiny
    with pytest.raises(ValueError, match="more than the 2 edge slots"):
        with_edge_slots(tiny, SPEC, 2)


def test_unknown_estimator_and_out_of_bounds_values_are_refused():
    with pytest.raises(ValueError, match="estimator must be one of"):
        registry.get("wiener")
    with pytest.raises(ValueError, match="bw_hz must lie in"):
        registry.from_values(registry.get("pll"), {"bw_hz": 5000.0})


def test_peer_gains_files_are_checked():
    good = {"schema_version": 1, "estimator": "pll", "Ts": SPEC.Ts, "resolution": SPEC.resolution,
            "clock_period": SPEC.clock_period, "params": {"bw_hz": 60.0}, "provenance": {}}
    validate(good)
    with pytest.raises(ValueError, match="params of pll is missing 'bw_hz'"):
        validate({**good, "params": {}})
    with pytest.raises(ValueError, match="bw_hz must lie in"):
        validate({**good, "params": {"bw_hz": -1.0}})
    with pytest.raises(ValueError, match="missing key"):
        validate({k: v for k, v in good.items() if k != "params"})
    # the rig a peer's file names is checked as an LAE file's is (Ts = -1 and a NaN resolution ran)
    for key, value in (("Ts", -1.0), ("resolution", float("nan")), ("clock_period", True), ("Ts", "4e-4")):
        with pytest.raises(ValueError, match=f"{key} must be a finite number > 0"):
            validate({**good, key: value})
    with pytest.raises(ValueError, match="params must be a JSON object"):
        validate({**good, "params": [60.0]})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['bw'\]"):
        validate({**good, "params": {"bw_hz": 60.0, "bw": 1.0}})
    with pytest.raises(ValueError, match="bw_hz must lie in"):
        validate({**good, "params": {"bw_hz": True}})
    # a peer of discrete settings (time-stamping) takes one of its settings, nothing else
    stamp = {**good, "estimator": "timestamp", "params": {"n_edges": 16, "order": 2, "skip": 4}}
    validate(stamp)
    for bad in ({"n_edges": 5, "order": 2, "skip": 4}, {"n_edges": 16, "order": 2}, {"bw_hz": 60.0}):
        with pytest.raises(ValueError, match="params of timestamp must be one of its settings"):
            validate({**stamp, "params": bad})
    # the blend's file carries its rule beside the fast LAE, each in its box
    from tuning.optim import blend_rule

    blend = {**good, "estimator": "lae_edge_blend", "params": dict(blend_rule.START)}
    validate(blend)
    for key in ("smoothing", "slow_zeta"):  # a file from before the slow damping was chosen lacks slow_zeta
        with pytest.raises(ValueError, match=f"params of lae_edge_blend is missing '{key}'"):
            validate({**blend, "params": {k: v for k, v in blend_rule.START.items() if k != key}})
    with pytest.raises(ValueError, match=r"smoothing must lie in \[0.01, 1\]"):
        validate({**blend, "params": {**blend_rule.START, "smoothing": 1.5}})


def test_a_gains_file_that_is_a_folder_or_binary_is_named_as_such(tmp_path):
    from tuning.optim.gainsfile import read_gains

    (tmp_path / "folder.json").mkdir()
    with pytest.raises(ValueError, match="is a folder, not a file"):
        read_gains(tmp_path / "folder.json")
    (tmp_path / "binary.json").write_bytes(bytes(range(128, 256)))
    with pytest.raises(ValueError, match="is not UTF-8 text"):
        read_gains(tmp_path / "binary.json")


def _compare_small(out, workers):
    from lae_jax.rig_setup import paper_setup
    from tuning.optim.compare import compare

    return compare(out, n_profiles=2, duration_s=0.2, budget=8, grad_steps=2, eval_profiles=2, n_plants=1,
                   names=["nd", "lae", "lae_edge", "pll"], ka_grid=[0.0, 10.0], progress=False,
                   setup=paper_setup(), workers=workers)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_compare_end_to_end_small(tmp_path):
    from tuning.cli import main

    args = ["compare", "--out", str(tmp_path), "--quiet", "--estimators", "nd,lae,lae_edge,pll", "--profiles", "2",
            "--duration", "0.2", "--budget", "8", "--grad-steps", "2", "--eval-profiles", "2", "--plants", "1",
            "--ka-grid", "0,10", "--workers", "2"]
    assert main(args) == 0
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert [r["estimator"] for r in rows] == ["nd", "lae", "lae_edge", "pll", "lae_paper"]
    # the jobs ran two at a time; one at a time gives the same rows (their timing aside)
    alone = json.loads(json.dumps(_compare_small(tmp_path / "one", workers=1)))
    for r, s in zip(rows, alone):
        assert {k: v for k, v in r.items() if k != "ns_per_sample"} == {k: v for k, v in s.items() if k != "ns_per_sample"}
    for r in rows:
        assert ROW_KEYS <= set(r)
        assert r["rms_all"] > 0 and r["ns_per_sample"] > 0
        assert len(r["frequency_response"]["magnitude_db"]) == len(r["frequency_response"]["freq_hz"])
    table = (tmp_path / "compare.md").read_text()
    assert table.count("\n") == len(rows) + 2
    for name in ("compare_errors.png", "compare_frequency_response.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_probe_motions_follow_the_rig():
    """Sweeps and constant-speed runs scale with the rig's peak speed; sweeps stay below 0.2/Ts."""
    from lae_jax.params import encoder_spec
    from tuning.optim import compare as cmp

    paper = cmp.probe_motions(0.1)
    # the paper rig's speeds to the last bit: at them edges fall on clock ticks (see the module)
    assert paper["sweep_speed"] == 0.02 and paper["noise_speeds"] == [0.002, 0.01, 0.05]
    fast = cmp.probe_motions(2.0)
    assert fast["sweep_speed"] == pytest.approx(0.4) and fast["noise_speeds"][-1] == pytest.approx(1.0)
    assert cmp.sweep_hz(encoder_spec()) == cmp.SWEEP_HZ  # 80 Hz at 2.5 kHz
    slow = encoder_spec(1e-6, 0.01, 1e-5, 10)
    assert cmp.sweep_hz(slow) == (1.0, 2.0, 5.0, 10.0, 20.0)  # 20 Hz = 0.2 / 10 ms
    assert encoder_spec().resolution * cmp.RAMP_PHASE_50THS / 50 == 0.21e-6  # the paper rig's phase, exactly
    ramps = cmp._ramp_set(slow, 50, fast["noise_speeds"])
    np.testing.assert_allclose(np.asarray(ramps.v_true[0]), fast["noise_speeds"])
