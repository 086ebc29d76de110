"""``lae-tune evaluate`` on a peer's gains file: open loop and the test suite (tuning.optim.evaluate_peer)."""
import json
from pathlib import Path

import jax
import pytest

from lae_jax.params import encoder_spec
from tuning.cli import main
from tuning.optim import blend_rule
from tuning.optim.gainsfile import write_gains

jax.config.update("jax_enable_x64", True)

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def _blend_file(folder, spec):
    gains = {"schema_version": 2, "estimator": "lae_edge_blend", "Ts": spec.Ts, "resolution": spec.resolution,
             "clock_period": spec.clock_period, "substeps": spec.substeps, "params": dict(blend_rule.START),
             "provenance": {"seed": 0}}
    return write_gains(folder / "gains.json", gains)


@pytest.mark.parametrize("extra, match", [
    (["--plants", "4"], "--plants does not apply to 'lae_edge_blend' gains: a peer has no loop"),
    (["--spread", "0.1"], "--spread does not apply"),
], ids=["plants", "spread"])
def test_loop_options_are_refused_for_a_peer_and_nothing_written(extra, match, tmp_path, capsys):
    path = _blend_file(tmp_path, encoder_spec())
    out = tmp_path / "eval"
    assert main(["evaluate", "--gains", str(path), "--out", str(out), "--quiet", *extra]) == 2
    assert match in capsys.readouterr().err
    assert not out.exists()


def test_a_peer_tuned_for_another_rig_is_refused_with_the_key(tmp_path, capsys):
    path = _blend_file(tmp_path, encoder_spec(1e-6, 1e-3, 5e-7, 10))
    out = tmp_path / "eval"
    args = ["evaluate", "--gains", str(path), "--model", str(EXAMPLES / "paper_rig.toml"), "--out", str(out), "--quiet"]
    assert main(args) == 2
    assert "gains file Ts = 0.001 disagrees with the model" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow  # a small tune of the blend, then its evaluation: about 55 s
def test_evaluate_reproduces_the_tuning_report_from_the_gains_file(tmp_path):
    """The held-out profiles of the same seed and the fixed test suite give the tuning report's
    numbers back from ``gains.json`` alone, on the file's rig; the header is the file's."""
    from tuning.optim.export import header_text
    from tuning.optim.gainsfile import read_gains

    out = tmp_path / "blend"
    assert main(["tune", "--estimator", "lae_edge_blend", "--out", str(out), "--quiet", "--profiles", "2",
                 "--duration", "0.2", "--budget", "4", "--grad-steps", "1", "--eval-profiles", "3"]) == 0
    assert (out / "lae_gains.h").read_text() == header_text(read_gains(out / "gains.json"))
    ev = tmp_path / "eval"
    assert main(["evaluate", "--gains", str(out / "gains.json"), "--out", str(ev), "--quiet", "--profiles", "3",
                 "--duration", "0.2"]) == 0
    report = json.loads((out / "report.json").read_text())
    evaluation = json.loads((ev / "evaluation.json").read_text())
    assert evaluation["held_out"] == report["held_out"]
    test = report["generalisation"]["sets"]["test"]
    assert evaluation["test_suite"]["pooled"] == test["pooled"] and evaluation["test_suite"]["per_kind"] == test["per_kind"]
    assert evaluation["test_suite"]["targets"] == report["generalisation"]["targets"]
    other = tmp_path / "kalman"  # a peer without a header writes none
    assert main(["tune", "--estimator", "kalman", "--out", str(other), "--quiet", "--profiles", "2",
                 "--duration", "0.2", "--budget", "4", "--grad-steps", "1", "--eval-profiles", "2"]) == 0
    assert not (other / "lae_gains.h").exists()


@pytest.mark.slow  # the held-out windows and the test suite: about 7 s
def test_a_peer_is_scored_on_every_window_of_a_log(tmp_path):
    """With ``--motion`` every window is held out and is what the held-out block scores."""
    from tests.app.test_motion_tune import _write_log

    path = _blend_file(tmp_path, encoder_spec())
    log = _write_log(tmp_path / "moves.npz", n=1501)  # 1500 periods: three windows of 0.2 s
    out = tmp_path / "eval"
    assert main(["evaluate", "--gains", str(path), "--out", str(out), "--quiet", "--motion", str(log),
                 "--duration", "0.2"]) == 0
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert "moves.npz" in evaluation["setup"]["profiles"]
    assert evaluation["setup"]["motion"]["logs"][0]["held_out_windows"] == 3
    tuned, paper = evaluation["held_out"]["tuned"], evaluation["held_out"]["paper_lae"]
    assert tuned["params"] == dict(blend_rule.START) and paper["params"] == {"wb_hz": 50.0, "zeta": 0.707}
    assert 0 < tuned["pooled"]["rms_all"] < paper["pooled"]["rms_all"]  # the blend beats the paper's LAE here
