"""Every numeric flag and ``--out`` is checked before any work: a bad value exits with status 2
and a message naming the flag; an interrupt exits with one line and status 130; a run's files are
staged and swapped in whole."""
import argparse
import json

import pytest

from tuning import cli, flags, outdir

#: (command line, the flag the message must name); each is refused while parsing, before any work.
BAD = [
    (["tune", "--grad-steps", "-5"], "--grad-steps"),
    (["tune", "--grad-steps", "1.5"], "--grad-steps"),
    (["tune", "--budget", "0"], "--budget"),
    (["tune", "--profiles", "x"], "--profiles"),
    (["tune", "--duration", "inf"], "--duration"),
    (["tune", "--duration", "nan"], "--duration"),
    (["tune", "--duration", "-1"], "--duration"),
    (["tune", "--duration", "0"], "--duration"),
    (["tune", "--spread", "1"], "--spread"),
    (["tune", "--spread", "0"], "--spread"),
    (["tune", "--seed", "-1"], "--seed"),
    (["tune", "--plants", "0"], "--plants"),
    (["tune", "--ka-grid", "-5"], "--ka-grid"),
    (["tune", "--ka-steps", "0"], "--ka-steps"),
    (["tune", "--eval-profiles", "0"], "--eval-profiles"),
    (["tune", "--eval-plants", "-3"], "--eval-plants"),
    (["evaluate", "--gains", "g.json", "--profiles", "0"], "--profiles"),
    (["evaluate", "--gains", "g.json", "--duration", "1e400"], "--duration"),
    (["evaluate", "--gains", "g.json", "--plants", "-1"], "--plants"),
    (["compare", "--budget", "-1"], "--budget"),
    (["compare", "--grad-steps", "0"], "--grad-steps"),
    (["compare", "--duration=-inf"], "--duration"),
    (["compare", "--workers", "0"], "--workers"),
    (["bench", "--cpu-devices", "0"], "--cpu-devices"),
    (["diagnose", "emps", "--cutoff-hz", "0"], "--cutoff-hz"),
    (["diagnose", "emps", "--cutoff-hz", "nan"], "--cutoff-hz"),
    (["diagnose", "emps", "--min-gain", "1.5"], "--min-gain"),
    (["diagnose", "emps", "--min-gain", "0"], "--min-gain"),
    (["diagnose", "emps", "--max-effects", "-1"], "--max-effects"),
    (["diagnose", "emps", "--parameter-tolerance", "-0.1"], "--parameter-tolerance"),
    (["diagnose-bench", "--seeds", "0"], "--seeds"),
    (["diagnose-bench", "--duration", "0"], "--duration"),
    (["bench", "--batch", "0"], "--batch"),
    (["bench", "--samples", "1"], "--samples"),
    (["bench", "--reference-batch", "0"], "--reference-batch"),
    (["bench", "--grad-batch", "0"], "--grad-batch"),
    (["bench", "--memory-periods", "0"], "--memory-periods"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["chain", "--fraction", "0.5"], "--fraction"),
    (["chain", "--fraction", "0.01"], "--fraction"),
    (["chain", "--log-duration", "-8"], "--log-duration"),
    (["chain", "--draws", "0"], "--draws"),
    (["chain", "--duration", "nan"], "--duration"),
]


@pytest.mark.parametrize("argv, flag", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_flag_is_refused_by_name_before_any_work(argv, flag, capsys, monkeypatch):
    monkeypatch.setattr(cli, "_start_jax", lambda: pytest.fail("work started"))
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}:" in err and "must be" in err, err
    assert "np.float64" not in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["tune"], ["compare"], ["paper"], ["diagnose", "emps"], ["bench"]])
def test_an_out_that_is_a_file_or_below_one_is_refused_before_any_work(command, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "_start_jax", lambda: pytest.fail("work started"))
    a_file = tmp_path / "taken"
    a_file.write_text("a user's file\n")
    for out, why in ((a_file, "is a file, not a folder"), (a_file / "sub", f"{a_file} is a file")):
        with pytest.raises(SystemExit) as exc:
            cli.main([*command, "--out", str(out)])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert f"--out {out}: {why}" in err, err
    assert a_file.read_text() == "a user's file\n"


def test_an_unwritable_out_is_refused(tmp_path, capsys, monkeypatch):
    import os

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root writes anywhere: nothing to refuse
            pytest.skip("running as a user who can write into a read-only folder")
        monkeypatch.setattr(cli, "_start_jax", lambda: pytest.fail("work started"))
        with pytest.raises(SystemExit):
            cli.main(["tune", "--out", str(locked / "run")])
        assert f"{locked} is not writable" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def test_a_list_flag_refuses_negative_and_non_finite_values():
    assert cli._floats("--ka-grid", "0,5,10") == (0.0, 5.0, 10.0)
    for text in ("-5", "0,inf", "nan", "1,x"):
        with pytest.raises(ValueError, match="--ka-grid"):
            cli._floats("--ka-grid", text)
    with pytest.raises(ValueError, match="> 0"):
        cli._floats("--horizons", "0,1", positive=True)


def test_good_values_parse_to_their_numbers():
    assert flags.count(0)("0") == 0 and flags.count(1)("7") == 7
    assert flags.seconds("0.25") == 0.25
    fraction = flags.real(0.05, 0.3, low_open=False, high_open=False)
    assert fraction("0.05") == 0.05 and fraction("0.3") == 0.3
    for bad in ("0.0499", "0.31", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"\[0.05, 0.3\]"):
            fraction(bad)
    assert flags.real()("1e300") == 1e300


def test_an_interrupt_exits_with_one_line_and_status_130(capsys, monkeypatch):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_paper", interrupted)  # looked up when main builds the parser
    assert cli.main(["paper", "--out", "out/never"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "lae-tune paper: interrupted"


def _fake_run(files, fail=None):
    """A command that writes ``files`` into its folder, then fails with ``fail`` when given."""
    def run(args):
        from pathlib import Path

        for name in files:
            (Path(args.out) / name).write_text(name)
        if fail is not None:
            raise fail
        print(f"wrote to {args.out_name}")
        return 0
    return run


def test_a_run_replaces_its_own_previous_output_set_whole(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    monkeypatch.setattr(cli, "_cmd_paper", _fake_run(["a.png", "results.json"]))
    assert cli.main(["paper", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote to {out}"
    manifest = json.loads((out / outdir.MANIFEST).read_text())
    assert manifest["command"] == "paper" and manifest["files"] == ["a.png", "results.json"]
    monkeypatch.setattr(cli, "_cmd_paper", _fake_run(["results.json"]))
    assert cli.main(["paper", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [outdir.MANIFEST, "results.json"]  # no stale a.png
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging folder left


@pytest.mark.parametrize("failure, status", [(ValueError("bad input"), 2), (KeyboardInterrupt(), 130)])
def test_a_failed_or_interrupted_run_leaves_the_folder_as_it_was(tmp_path, monkeypatch, failure, status):
    out = tmp_path / "run"
    monkeypatch.setattr(cli, "_cmd_paper", _fake_run(["results.json"]))
    assert cli.main(["paper", "--out", str(out)]) == 0
    before = {p.name: p.read_text() for p in out.iterdir()}
    monkeypatch.setattr(cli, "_cmd_paper", _fake_run(["half.png"], fail=failure))
    assert cli.main(["paper", "--out", str(out)]) == status
    assert {p.name: p.read_text() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_folder_of_the_users_own_files_or_holding_an_input_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_start_jax", lambda: pytest.fail("work started"))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(SystemExit):
        cli.main(["paper", "--out", str(mine)])
    assert "no lae-tune run wrote" in capsys.readouterr().err and (mine / "notes.txt").read_text() == "keep me"
    run = tmp_path / "run"
    run.mkdir()
    (run / outdir.MANIFEST).write_text("{}")
    (run / "gains.json").write_text("{}")
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "--gains", str(run / "gains.json"), "--out", str(run)])
    assert "holds the input" in capsys.readouterr().err and (run / "gains.json").exists()
