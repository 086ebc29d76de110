"""A table of bad inputs walked through every command that reads a file.

Each case is one command line with one bad file (or flag) in it. The command must exit with
status 2 and one error line that names what is wrong, print no traceback, write nothing to
``--out`` and refuse before its work starts (the work is replaced by a function that fails the
test). Flags and ``--out`` alone are walked in ``test_flags.py``.
"""
import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lae_jax.io.model_file import read_model
from tuning import cli

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
MODEL_TEXT = (EXAMPLES / "pd_position.toml").read_text()


def _model_with(edit):
    """The example model's text with one line edited: ``(old, new)``, or a whole new text."""
    if isinstance(edit, str):
        return edit
    old, new = edit
    assert old in MODEL_TEXT, old
    return MODEL_TEXT.replace(old, new)


#: (what is wrong, the model file's text or an edit of the example, a word the message must hold)
BAD_MODELS = [
    ("NaN mass", ("mass = 5.0 ", "mass = nan "), "mass"),
    ("misspelt key", ("coulomb = 0.18", "coulomb = 0.18\nstribeck_velcity = 0.001"), "stribeck_velocity"),
    ("unknown controller kind", ('kind = "pd_position"', 'kind = "pid"'), "kind"),
    ("negative kv", ("kv = 215.0 ", "kv = -215.0 "), "kv"),
    ("Ts not whole clock ticks", ("Ts = 4e-4 ", "Ts = 4e-4\nclock_period = 3e-7 "), "clock_period"),
    ("sub-step not whole ticks", ("Ts = 4e-4 ", "Ts = 4e-4\nsubsteps = 7 "), "substeps"),
    ("no sampling table", ("[sampling]\nTs = 4e-4                # s", ""), "[sampling]"),
    ("effects not a table", ("schema_version = 3", "schema_version = 3\neffects = 5"), "effects"),
    ("unknown schema", ("schema_version = 3", "schema_version = 9"), "schema_version"),
    ("text where a number belongs", ("mass = 5.0 ", 'mass = "5 kg" '), "mass"),
    ("not TOML", "mass = = 5\n[plant\n", "TOML"),
    ("zero Stribeck velocity", ("[encoder]", "[friction]\nstatic = 0.2\nstribeck_velocity = 0.0\n\n[encoder]"),
     "stribeck_velocity"),
]


def _gains():
    from lae_jax.rig_setup import paper_setup
    from tuning.optim.gainsfile import make_gains

    setup = paper_setup()
    return json.loads(json.dumps(make_gains("combined", setup.spec, 50.0, 0.707, 0.0012, 0.05, 25.0,
                                            controller=setup.controller, law=setup.law)))


def _gains_with(**changes):
    g = copy.deepcopy(_gains())
    for key, value in changes.items():
        if value is None:
            del g[key]
        else:
            g[key] = value
    return json.dumps(g, allow_nan=True)


#: A loop file's blend block (tuning.optim.blend_rule.PARAMS).
BLEND_VALUES = {"wb_hz": 137.6, "zeta": 0.301, "slow_wb_hz": 75.7, "slow_zeta": 0.39, "speed_scale": 0.198,
                "floor": 0.0205, "smoothing": 0.1}
#: (what is wrong, the gains file's text, a word the message must hold)
BAD_GAINS = [
    ("negative Ts", lambda: _gains_with(Ts=-1.0), "Ts"),
    ("NaN resolution", lambda: _gains_with(resolution=math.nan), "resolution"),
    ("negative bandwidth", lambda: _gains_with(wb_hz=-5.0), "wb_hz"),
    ("zero damping", lambda: _gains_with(zeta=0.0), "zeta"),
    ("infinite Ka", lambda: _gains_with(Ka=math.inf), "Ka"),
    ("no damping", lambda: _gains_with(zeta=None), "zeta"),
    ("unknown key", lambda: _gains_with(bandwith=50.0), "bandwith"),
    ("unknown schema", lambda: _gains_with(schema_version=99), "schema_version"),
    ("a peer's name on LAE gains", lambda: _gains_with(estimator="nd"), "params"),
    ("a blend block on LAE gains", lambda: _gains_with(blend=dict(BLEND_VALUES)), "blend"),
    ("the blend without its block", lambda: _gains_with(estimator="lae_edge_blend"), "blend"),
    ("a blend value out of range", lambda: _gains_with(estimator="lae_edge_blend",
                                                        blend={**BLEND_VALUES, "floor": -1.0}), "floor"),
    ("a blend value missing", lambda: _gains_with(estimator="lae_edge_blend",
                                                   blend={k: v for k, v in BLEND_VALUES.items() if k != "zeta"}), "zeta"),
    ("a list, not an object", lambda: "[1, 2, 3]", "object"),
    ("not JSON", lambda: "{wb_hz: 50", "JSON"),
]


@pytest.fixture(scope="module")
def log_arrays():
    """A short clean log of the diagnosis's paper-like axis (the example model's rig)."""
    from lae_jax.diagnosis.synthetic import hidden_case

    log = hidden_case(0, "none", duration_s=2.0).log
    return {"t": np.asarray(log.t), "x": np.asarray(log.x), "u": np.asarray(log.u), "x_ref": np.asarray(log.x_ref)}


def _csv(columns: dict, sep=",") -> str:
    names = list(columns)
    rows = zip(*(columns[n] for n in names))
    return sep.join(names) + "\n" + "".join(sep.join(repr(float(v)) for v in row) + "\n" for row in rows)


def _log_with(arrays, **changes):
    out = dict(arrays)
    for key, value in changes.items():
        if value is None:
            del out[key]
        else:
            out[key] = value(out[key]) if callable(value) else value
    return out


def _nan_at(i):
    def put(a):
        a = a.copy()
        a[i] = np.nan
        return a
    return put


def _jitter(t):
    t = t.copy()
    t[10] += 0.3 * (t[1] - t[0])
    return t


#: (what is wrong, a function of the clean arrays giving the columns, a word the message must hold)
BAD_LOGS = [
    ("NaN position", lambda a: _log_with(a, x=_nan_at(100)), "x"),
    ("NaN command", lambda a: _log_with(a, u=_nan_at(7)), "u"),
    ("non-uniform time", lambda a: _log_with(a, t=_jitter), "uniform"),
    ("time running backwards", lambda a: _log_with(a, t=lambda t: t[::-1].copy()), "t"),
    ("no u column", lambda a: _log_with(a, u=None), "u"),
    ("no t column", lambda a: _log_with(a, t=None), "t"),
    ("positions in mm", lambda a: _log_with(a, x=lambda x: 1000 * x, x_ref=lambda x: 1000 * x), "mm"),
    ("u with the wrong sign", lambda a: _log_with(a, u=lambda u: -u), "sign"),
    ("one sample", lambda a: {k: v[:1] for k, v in a.items()}, "at least 2"),
]

#: Problems any input file can have: (what is wrong, how to make it, a word the message must hold).
GENERIC = [
    ("missing", "missing", "does not exist"),
    ("a folder", "folder", "folder"),
    ("empty", "empty", "empty"),
    ("binary", "binary", "not UTF-8"),
]


def _make_generic(kind, path):
    if kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Every command's work fails the test: a bad input must be refused before it."""
    import lae_jax.diagnosis.api as api
    import tuning.optim.compare as compare
    import tuning.optim.evaluate as evaluate
    import tuning.optim.tune as tune

    def started(*args, **kwargs):
        pytest.fail("the work started on a bad input")

    for module, name in ((tune, "_open_loop_stage"), (compare, "tune_entry"), (evaluate, "evaluate"),
                         (api, "search")):
        monkeypatch.setattr(module, name, started)


def _refused(argv, word, capsys, out):
    """Run ``argv``; assert exit 2, one clean error line holding ``word``, nothing written."""
    try:
        status = cli.main([*argv, "--out", str(out), "--quiet"])
    except SystemExit as exc:  # refused while parsing (argparse's own exit)
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2, (argv, status, err)
    assert "Traceback" not in err and "np.float64" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    assert word.lower() in lines[0].lower(), (word, lines[0])
    assert not out.exists(), f"{argv} wrote {out}"
    return lines[0]


#: Commands that read a model file, and the file's place in their command line.
MODEL_COMMANDS = [["tune", "--model", "{}"], ["compare", "--model", "{}"], ["evaluate", "--gains", "{gains}", "--model", "{}"],
                  ["diagnose", "{log}", "--model", "{}"]]


@pytest.fixture
def good_gains(tmp_path):
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(_gains()))
    return path


@pytest.mark.parametrize("command", MODEL_COMMANDS, ids=lambda c: c[0])
@pytest.mark.parametrize("what, edit, word", BAD_MODELS, ids=[c[0] for c in BAD_MODELS])
def test_a_bad_model_file_is_refused_by_every_command(command, what, edit, word, tmp_path, capsys, no_work, good_gains,
                                                     log_arrays):
    path = tmp_path / "rig.toml"
    path.write_text(_model_with(edit))
    log = _write_log(log_arrays, tmp_path / "log.csv")
    _refused([a.format(path, gains=good_gains, log=log) for a in command], word, capsys, tmp_path / "out")


@pytest.mark.parametrize("what, text, word", BAD_GAINS, ids=[c[0] for c in BAD_GAINS])
def test_a_bad_gains_file_is_refused(what, text, word, tmp_path, capsys, no_work):
    path = tmp_path / "gains.json"
    path.write_text(text())
    _refused(["evaluate", "--gains", str(path)], word, capsys, tmp_path / "out")


def _write_log(columns, path):
    if path.suffix == ".npz":
        np.savez(path, **columns)
    else:
        path.write_text(_csv(columns))
    return path


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@pytest.mark.parametrize("what, make, word", BAD_LOGS, ids=[c[0] for c in BAD_LOGS])
def test_a_bad_log_is_refused_by_diagnose(what, make, word, suffix, log_arrays, tmp_path, capsys, no_work):
    model = tmp_path / "rig.toml"
    model.write_text(MODEL_TEXT)
    log = _write_log(make(log_arrays), tmp_path / f"log{suffix}")
    _refused(["diagnose", str(log), "--model", str(model)], word, capsys, tmp_path / "out")


@pytest.mark.parametrize("what, make, word", BAD_LOGS[:5], ids=[c[0] for c in BAD_LOGS[:5]])
def test_a_bad_validation_log_is_refused(what, make, word, log_arrays, tmp_path, capsys, no_work):
    model = tmp_path / "rig.toml"
    model.write_text(MODEL_TEXT)
    log = _write_log(log_arrays, tmp_path / "log.csv")
    second = _write_log(make(log_arrays), tmp_path / "second.csv")
    _refused(["diagnose", str(log), "--model", str(model), "--validate", str(second)], word, capsys, tmp_path / "out")


#: (what is wrong in a motion file, its columns from the clean log, a word the message must hold)
BAD_MOTION = [
    ("measured x alone", lambda a: {"t": a["t"], "x": a["x"]}, "x_ref"),
    ("NaN reference", lambda a: _log_with(a, x_ref=_nan_at(50)), "x_ref"),
    ("non-uniform time", lambda a: _log_with(a, t=_jitter), "uniform"),
    ("shorter than one window", lambda a: {k: v[:100] for k, v in a.items()}, "duration"),
]


@pytest.mark.parametrize("what, make, word", BAD_MOTION, ids=[c[0] for c in BAD_MOTION])
def test_a_bad_motion_file_is_refused_by_tune(what, make, word, log_arrays, tmp_path, capsys, no_work):
    motion = _write_log(make(log_arrays), tmp_path / "motion.csv")
    _refused(["tune", "--motion", str(motion), "--duration", "0.5"], word, capsys, tmp_path / "out")


#: Every flag that names an input file, in a command line that is otherwise good.
FILE_FLAGS = [
    ("tune --model", ["tune", "--model", "{}"], ".toml"),
    ("tune --motion", ["tune", "--motion", "{}"], ".csv"),
    ("compare --model", ["compare", "--model", "{}"], ".toml"),
    ("compare --motion", ["compare", "--motion", "{}"], ".csv"),
    ("evaluate --motion", ["evaluate", "--gains", "{gains}", "--motion", "{}"], ".csv"),
    ("evaluate --gains", ["evaluate", "--gains", "{}"], ".json"),
    ("evaluate --model", ["evaluate", "--gains", "{gains}", "--model", "{}"], ".toml"),
    ("diagnose LOG", ["diagnose", "{}", "--model", "{model}"], ".csv"),
    ("diagnose --model", ["diagnose", "emps", "--model", "{}"], ".toml"),
    ("diagnose --validate", ["diagnose", "emps", "--validate", "{}"], ".csv"),
]


@pytest.mark.parametrize("flag, template, suffix", FILE_FLAGS, ids=[f[0] for f in FILE_FLAGS])
@pytest.mark.parametrize("what, kind, word", GENERIC, ids=[g[0] for g in GENERIC])
def test_a_missing_folder_empty_or_binary_file_is_named_as_such(flag, template, suffix, what, kind, word, tmp_path,
                                                                capsys, no_work, good_gains):
    model = tmp_path / "rig.toml"
    model.write_text(MODEL_TEXT)
    path = _make_generic(kind, tmp_path / f"input{suffix}")
    argv = [a.format(path, gains=good_gains, model=model) for a in template]
    line = _refused(argv, word, capsys, tmp_path / "out")
    assert str(path) in line or path.name in line, line


@pytest.mark.parametrize("flag, template, suffix", FILE_FLAGS, ids=[f[0] for f in FILE_FLAGS])
def test_an_unknown_file_format_is_refused(flag, template, suffix, tmp_path, capsys, no_work, good_gains):
    model = tmp_path / "rig.toml"
    model.write_text(MODEL_TEXT)
    path = tmp_path / "input.xlsx"
    path.write_text("t,x,u\n0,0,0\n")
    argv = [a.format(path, gains=good_gains, model=model) for a in template]
    line = _refused(argv, ".xlsx", capsys, tmp_path / "out")
    assert "input.xlsx" in line


def test_the_table_covers_every_command_that_reads_a_file():
    """A command that gains a file flag must be added to the walk."""
    parser = cli.build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    walked = {f[0] for f in FILE_FLAGS}
    file_flags = {"--model", "--motion", "--gains", "--validate"}
    for name, sub in commands.items():
        for action in sub._actions:
            for option in set(action.option_strings) & file_flags:
                assert f"{name} {option}" in walked, f"{name} {option} is not in the walk"
        if name == "diagnose":
            assert "diagnose LOG" in walked
    assert read_model(EXAMPLES / "pd_position.toml")  # the walk's good model is good
