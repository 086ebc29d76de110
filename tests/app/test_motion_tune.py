"""``lae-tune tune --motion FILE``: the user's windows as the training and held-out open-loop sets."""
import json

import numpy as np
import pytest

from lae_jax.params import encoder_spec

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

SPEC = encoder_spec()


def _write_log(path, n=3000, with_reference=True):
    t = np.arange(n) * SPEC.Ts
    v = 0.05 * np.sin(2 * np.pi * 1.3 * t) + 0.02 * np.sin(2 * np.pi * 4.1 * t)
    x = np.floor(np.cumsum(v) * SPEC.Ts / SPEC.resolution) * SPEC.resolution
    cols = {"t": t, "x": x, "u": np.zeros(n)}
    if with_reference:
        cols["v_ref"] = v
    np.savez(path, **cols)
    return path


def test_tune_with_motion_trains_and_scores_on_the_windows(tmp_path, monkeypatch, capsys):
    from tuning.cli import main
    from tuning.optim import tune as tune_module

    monkeypatch.setattr(tune_module, "LOOP_BANDWIDTHS_HZ", (30.0,))
    monkeypatch.setattr(tune_module, "LOOP_DAMPINGS", (1.0,))
    log = _write_log(tmp_path / "moves.npz", n=3600)
    out = tmp_path / "out"
    args = ["tune", "--out", str(out), "--quiet", "--motion", str(log), "--duration", "0.2", "--budget", "8",
            "--grad-steps", "2", "--plants", "2", "--ka-grid", "3", "--ka-steps", "1", "--eval-plants", "2"]
    assert main(args) == 0
    assert "open-loop training and held-out profiles: motion files moves.npz" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    motion = report["setup"]["motion"]
    assert motion["truth"] == "reference" and motion["logs"][0]["name"] == "moves.npz"
    n_train = motion["logs"][0]["train_windows"]
    n_held = motion["logs"][0]["held_out_windows"]
    assert (n_train, n_held) == (5, 2)  # 3599 periods: 2519 of training, 1079 held out, windows of 500
    assert "moves.npz" in report["setup"]["profile_family"]
    setup = report["held_out"]["setup"]
    assert "moves.npz" in setup["open_loop_profiles"] and setup["n_profiles"] == n_held


def test_tune_refuses_motion_without_a_reference_and_writes_nothing(tmp_path, capsys):
    from tuning.cli import main

    log = _write_log(tmp_path / "measured.npz", with_reference=False)
    out = tmp_path / "out"
    assert main(["tune", "--out", str(out), "--quiet", "--motion", str(log), "--duration", "0.2"]) == 2
    assert "measured.npz: the log has no x_ref or v_ref column; measured x holds" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())
    assert main(["tune", "--out", str(out), "--quiet", "--motion-truth", "closed_loop"]) == 2
    assert "--motion-truth applies to the windows of --motion" in capsys.readouterr().err


def test_tune_refuses_a_motion_file_at_another_time_step(tmp_path):
    from tuning.optim.tune import tune

    t = np.arange(3000) * 1e-3
    np.savez(tmp_path / "slow.npz", t=t, x=np.zeros_like(t), u=np.zeros_like(t), v_ref=0.01 * np.sin(t))
    with pytest.raises(ValueError, match="slow.npz: the log's time step 0.001 s differs from the spec's Ts = 0.0004 s"):
        tune(tmp_path / "out", motion=[tmp_path / "slow.npz"], duration_s=0.2, progress=False)
    assert not (tmp_path / "out").exists()


def test_a_peer_is_tuned_and_scored_on_the_windows(tmp_path):
    from tuning.cli import main

    log = _write_log(tmp_path / "moves.npz", n=3600)
    out = tmp_path / "peer"
    assert main(["tune", "--estimator", "kalman", "--out", str(out), "--quiet", "--motion", str(log), "--duration",
                 "0.2", "--budget", "4", "--grad-steps", "1"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert "moves.npz" in report["profiles"] and report["motion"]["logs"][0]["held_out_windows"] == 2
    gains = json.loads((out / "gains.json").read_text())
    assert "moves.npz" in gains["provenance"]["profile_family"]
    assert set(report["generalisation"]["sets"]) == {"training", "validation", "test"}


def test_a_peer_of_discrete_settings_is_tuned_and_its_gains_file_reads(tmp_path):
    """Time-stamping's settings are static sizes: tuned by trying them, exported as one of them."""
    from tuning.cli import main
    from tuning.optim.gainsfile import read_gains
    from tuning.optim.registry import get

    out = tmp_path / "stamp"
    assert main(["tune", "--estimator", "timestamp", "--out", str(out), "--quiet", "--profiles", "2", "--duration",
                 "0.2", "--budget", "4", "--eval-profiles", "2"]) == 0
    gains = read_gains(out / "gains.json")
    assert gains["params"] in [dict(c) for c in get("timestamp").choices[:4]]
    report = json.loads((out / "report.json").read_text())
    assert report["held_out"]["tuned"]["params"] == gains["params"]
    assert report["generalisation"]["exported_estimator"] == "timestamp"


def test_tune_controller_with_motion_trains_the_estimation_lae_on_the_windows(tmp_path, capsys):
    from tuning.cli import main

    log = _write_log(tmp_path / "moves.npz", n=3600)
    out = tmp_path / "out"
    args = ["tune", "--tune-controller", "--out", str(out), "--quiet", "--motion", str(log), "--duration", "0.2",
            "--budget", "8", "--grad-steps", "2", "--plants", "2", "--ka-steps", "1", "--eval-plants", "2"]
    assert main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["tune_controller"] is True
    assert report["setup"]["motion"]["logs"][0]["held_out_windows"] == 2
    assert "moves.npz" in report["setup"]["profile_family"]
    assert "moves.npz" in report["held_out"]["setup"]["open_loop_profiles"]
    assert report["held_out"]["setup"]["n_profiles"] == 2
    assert set(report["generalisation"]["sets"]) == {"training", "validation", "test"}
    gains = json.loads((out / "gains.json").read_text())
    assert gains["estimator"] == report["generalisation"]["exported_estimator"]


def test_evaluate_and_compare_score_on_the_users_windows(tmp_path, capsys):
    from tuning.cli import main
    from tuning.optim.gainsfile import make_gains, write_gains

    log = _write_log(tmp_path / "moves.npz", n=3600)
    gains = tmp_path / "gains.json"
    write_gains(gains, make_gains("lae", SPEC, 80.0, 0.5, 0.0012, 0.05, 20.0))
    out = tmp_path / "evaluate"
    assert main(["evaluate", "--gains", str(gains), "--out", str(out), "--quiet", "--motion", str(log),
                 "--duration", "0.2", "--plants", "2"]) == 0
    held = json.loads((out / "evaluation.json").read_text())
    assert held["setup"]["n_profiles"] == 7 == held["setup"]["motion"]["logs"][0]["held_out_windows"]  # 3599 // 500
    assert "every window held out" in held["setup"]["open_loop_profiles"]
    out = tmp_path / "compare"
    assert main(["compare", "--out", str(out), "--quiet", "--motion", str(log), "--duration", "0.2", "--estimators",
                 "nd,lae", "--budget", "4", "--grad-steps", "1", "--plants", "1", "--ka-grid", "0"]) == 0
    rows = json.loads((out / "compare.json").read_text())
    assert all("moves.npz" in r["profiles"] and "split by time" in r["profiles"] for r in rows)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["compare", "--out", str(tmp_path / "c2"), "--motion", str(log), "--eval-profiles", "3"])
    assert "--eval-profiles does not apply with --motion" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--gains", str(gains), "--out", str(tmp_path / "e2"), "--motion-truth", "closed_loop"])
    assert "--motion-truth applies" in capsys.readouterr().err
    assert not (tmp_path / "c2").exists() and not (tmp_path / "e2").exists()
