import os
import subprocess
import sys

import pytest

from tuning.cli import build_parser, main


def test_every_subcommand_has_help_out_and_seed_where_something_is_random():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"paper", "bench"} <= set(sub.choices)
    for name, p in sub.choices.items():
        help_text = p.format_help()
        assert "--out" in help_text, name
        # the paper reproduction draws nothing at random: a seed there would do nothing
        assert ("--seed" in help_text) == (name != "paper"), name


def test_paper_refuses_a_seed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["paper", "--seed", "1", "--quiet"])
    assert exc.value.code == 2
    assert "--seed" in capsys.readouterr().err


@pytest.mark.parametrize("flag", [["--target", "loop"], ["--plants", "4"], ["--ka-grid", "5"], ["--ka-steps", "2"],
                                  ["--eval-plants", "4"]])
def test_tune_refuses_loop_options_for_a_peer(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tune", "--estimator", "kalman", *flag, "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag[0] in err and "--estimator kalman" in err and "open loop only" in err


@pytest.mark.parametrize("flag", [["--profiles", "4"], ["--eval-profiles", "4"]])
def test_tune_refuses_profile_counts_with_motion_files(flag, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["tune", "--motion", str(tmp_path / "log.npz"), *flag, "--out", str(tmp_path / "out"), "--quiet"])
    assert exc.value.code == 2
    assert flag[0] in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_tune_takes_loop_options_for_the_lae_and_peers_without_them():
    from tuning.cli import _check_tune

    parser = build_parser()
    for argv in (["tune", "--estimator", "lae", "--plants", "4", "--target", "loop"], ["tune", "--plants", "4"],
                 ["tune", "--estimator", "kalman", "--profiles", "4", "--budget", "8"]):
        args = parser.parse_args(argv)
        args.check(args)  # no SystemExit
    args = parser.parse_args(["tune", "--estimator", "pll"])
    assert args.target == "both" and args.plants == 8 and not getattr(args, "given", ())
    _check_tune(parser, args)


def test_help_runs_as_a_program():
    out = subprocess.run([sys.executable, "-m", "tuning.cli", "--help"], capture_output=True, text=True, check=True)
    assert "paper" in out.stdout and "bench" in out.stdout


def test_bad_argument_reports_a_clear_error(capsys):
    from tuning.perf.bench import run_bench

    with pytest.raises(ValueError, match="batch must be an integer >= 1"):  # the API, past the flag's own check
        run_bench(batch=0, progress=False)
    assert main(["bench", "--horizons", "0.1,fast", "--quiet"]) == 2
    assert "--horizons must be comma-separated numbers" in capsys.readouterr().err


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_small_bench_reports_both_throughputs(tmp_path):
    # a program of its own: --cpu-devices must reach JAX before it starts
    args = ["bench", "--batch", "4", "--samples", "60", "--reference-batch", "1", "--grad-batch", "2",
            "--memory-periods", "100", "--repeats", "2", "--horizons", "0.01,0.02", "--out", str(tmp_path), "--quiet",
            "--cpu-devices", "2"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "LAE_JAX_CACHE_DIR": ""}
    run = subprocess.run([sys.executable, "-m", "tuning.cli", *args], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    import json

    report = json.loads((tmp_path / "bench.json").read_text())["open_loop"]
    assert report["jax_samples_per_s"] > 0 and report["reference_samples_per_s"] > 0
    assert report["speedup_vs_reference"] == pytest.approx(report["jax_samples_per_s"] / report["reference_samples_per_s"])
    loop = json.loads((tmp_path / "bench.json").read_text())["closed_loop"]
    assert loop["jax_periods_per_s"] > 0 and loop["gradient"]["cost_ratio"] > 0
    grad = loop["gradient"]
    assert grad["value_and_grad_periods_per_s"] == pytest.approx(grad["batch"] * grad["periods"] / grad["value_and_grad_s"])
    compiled = report["compiled_loop"]  # numba comes with the test extra
    assert compiled["available"] and set(compiled["agreement"]["differing"].values()) == {0}
    assert compiled["jax_over_loop_all_threads"] == pytest.approx(
        compiled["jax_samples_per_s"] / compiled["loop_all_threads_samples_per_s"])
    closed = loop["compiled_loop"]
    assert closed["available"] and set(closed["agreement"]["differing"].values()) == {0}
    assert grad["value_and_grad_over_loop_forward"] == pytest.approx(
        grad["value_and_grad_periods_per_s"] / closed["loop_all_threads_periods_per_s"])
    machine = json.loads((tmp_path / "bench.json").read_text())["machine"]
    assert machine["device_use"]["count"] == 2 and machine["device_use"]["platform"] == machine["backend"]
    for timed, unit in ((compiled, "samples"), (closed, "periods")):  # the kernels on both devices and on one
        assert timed["jax_1_device_over_loop_1_thread"] == pytest.approx(
            timed[f"jax_1_device_{unit}_per_s"] / timed[f"loop_1_thread_{unit}_per_s"])
    assert [round(r["horizon_s"], 4) for r in loop["gradient_vs_horizon"]["rows"]] == [0.01, 0.02]


def test_tune_targets_both_by_default():
    args = build_parser().parse_args(["tune"])
    assert args.target == "both"
    tune = next(a for a in build_parser()._actions if a.dest == "command").choices["tune"]
    target = next(a for a in tune._actions if a.dest == "target")
    assert set(target.choices) == {"estimation", "loop", "both"}



def test_the_compilation_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    from tuning.cli import CACHE_ENV, cache_dir

    monkeypatch.setenv(CACHE_ENV, "")
    assert cache_dir() is None  # off
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "lae_jax" / "xla"


@pytest.mark.slow  # a command in a subprocess
def test_a_command_fills_the_compilation_cache(tmp_path):
    import os

    env = {**os.environ, "LAE_JAX_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-m", "tuning.cli", "paper", "--out", str(tmp_path / "p"), "--quiet"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    names = [f.name for f in (tmp_path / "cache").iterdir()]
    assert any(n.startswith("jit_") for n in names)
    # the small eager programs (tens of ms each) are kept too: the threshold is 0, not 0.5 s
    assert any(n.startswith(("jit_multiply-", "jit_add-", "jit_subtract-")) for n in names), sorted(names)[:20]


def test_the_bench_refuses_kernels_that_differ_between_device_sets():
    from tuning.perf.bench import _same_on_every_device_set

    _same_on_every_device_set({"jax": (1.0, 3.0e6), "jax_1_device": (1.0 + 1e-9, 0.0)}, "open loop")  # rounding
    with pytest.raises(RuntimeError, match="open loop on jax_1_device differs"):
        _same_on_every_device_set({"jax": (1.0, 10.0), "jax_1_device": (1.001, 0.0)}, "open loop")
