"""The rig setup: the paper default reproduces the old numbers; a model file drives tune and evaluate."""
import json

import jax
import numpy as np
import pytest

from lae_jax.control.law import PDPosition, PIVelocity
from lae_jax.control.linear import lae_margins
from lae_jax.control.scores import LIMITS, RIPPLE_WINDOW
from lae_jax.io.model_file import check_model
from lae_jax.params import encoder_spec
from lae_jax.plant.draws import draw_plants
from lae_jax.plant.rig import paper_rig
from lae_jax.rig_setup import paper_setup, rig_setup

from tuning.cli import main
from tuning.optim import objectives as obj
from tuning.optim.gainsfile import gains_setup, make_gains, validate, write_gains
from tuning.optim.space import BOUNDS, PAPER, bounds_for

#: A rig whose encoder, clock and sampling differ from the paper's (R = 1 um, 0.5 us, Ts = 1 ms).
RIG_TOML = """schema_version = 3
[plant]
mass = 4.0
force_constant = 2.0
viscous = 20.0
coulomb = 0.15
offset = 0.0
[friction]
static = 0.2
stribeck_velocity = 0.001
[encoder]
resolution = 1e-6
clock_period = 5e-7
[sampling]
Ts = 0.001
substeps = 10
[controller]
kind = "pi_velocity"
Kp = 40.0
Ki = 800.0
Ka = 10.0
u_max = 10.0
velocity = "mt"
ka = "reference"
[tuning]
spread = 0.1
"""


def _model(text=RIG_TOML):
    import tomllib

    return tomllib.loads(text)


def test_paper_setup_reproduces_the_old_defaults():
    s = paper_setup()
    assert s.spec == encoder_spec()
    assert s.limits == LIMITS and s.ripple_window == RIPPLE_WINDOW
    assert bounds_for(s) == BOUNDS
    assert obj.baseline_gains(s) == PAPER
    key = jax.random.PRNGKey(3)
    old, new = draw_plants(key, 5, s.spec), draw_plants(key, 5, s.spec, nominal=s.rig, spread=s.spread)
    for a, b in zip(jax.tree_util.tree_leaves(old), jax.tree_util.tree_leaves(new)):
        np.testing.assert_array_equal(a, b)
    assert lae_margins(50.0, 0.707, 25.0, s.spec) == lae_margins(50.0, 0.707, 25.0, s.spec, plant=s.rig,
                                                                   controller=s.controller, law=s.law)
    np.testing.assert_array_equal(obj.calibration(s.spec).v, obj.calibration(s.spec, vmax=s.vmax).v)


def test_model_setup_reads_every_entry():
    s = rig_setup(check_model(_model()), "rig.toml")
    assert (s.spec.resolution, s.spec.Ts, s.spec.clock_period, s.spec.substeps) == (1e-6, 1e-3, 5e-7, 10)
    assert isinstance(s.controller, PIVelocity) and float(s.controller.Kp) == 40.0
    assert s.ripple_window == RIPPLE_WINDOW and s.spread == 0.1 and s.clock_source == "model file"
    assert bounds_for(s)["wb_hz"][1] == pytest.approx(160.0)  # 0.16 / Ts


def test_emps_clock_is_the_stated_default():
    from lae_jax.io.logs import emps_model_path
    from lae_jax.rig_setup import read_setup

    s = read_setup(emps_model_path())
    assert s.spec.clock_period == pytest.approx(s.spec.Ts / 1000) and s.clock_source.startswith("default")
    assert isinstance(s.controller, PDPosition)
    m = lae_margins(50.0, 0.707, 0.0, s.spec, plant=s.rig, controller=s.controller, law=s.law)
    assert np.isfinite(m.phase_margin_deg) and m.stable


@pytest.mark.parametrize("edit, key", [
    (lambda m: m["encoder"].update(clock_period=3e-7), "clock_period"),
    (lambda m: m["sampling"].update(substeps=7), "substeps"),
    (lambda m: m.setdefault("tuning", {}).update(wb_max_hz=600.0), "wb_max_hz"),
    (lambda m: m["tuning"].update(ripple_window_s=0.0025), "ripple_window_s"),
    (lambda m: m["encoder"].pop("resolution"), "resolution"),
    (lambda m: m["sampling"].pop("Ts"), "Ts"),
    (lambda m: m.pop("controller"), "controller"),
])
def test_bad_model_entries_are_named_and_nothing_is_written(edit, key, tmp_path, capsys):
    import tomli_w

    model = _model()
    edit(model)
    path = tmp_path / "rig.toml"
    path.write_text(tomli_w.dumps(model))
    out = tmp_path / "out"
    assert main(["tune", "--model", str(path), "--out", str(out), "--quiet"]) == 2
    assert key in capsys.readouterr().err
    assert not out.exists()


def test_gains_file_against_the_model_names_the_key():
    s = rig_setup(check_model(_model()), "rig.toml")
    gains = make_gains("lae", s.spec, 50.0, 0.707, 0.0012, 0.05, 5.0, controller=s.controller, law=s.law)
    assert gains_setup(gains, s) is s
    with pytest.raises(ValueError, match="controller.Kp"):
        gains_setup({**gains, "controller": {**gains["controller"], "Kp": 41.0}}, s)
    with pytest.raises(ValueError, match="Ts"):
        gains_setup(make_gains("lae", encoder_spec(), 50.0, 0.707, 0.0012, 0.05, 5.0), s)


def test_version_1_gains_are_still_read():
    spec = encoder_spec()
    v1 = make_gains("lae", spec, 50.0, 0.707, 0.0012, 0.05, 25.0)
    block = v1.pop("controller")
    v1.pop("substeps")
    v1.update(schema_version=1, Kp=block["Kp"], Ki=block["Ki"])
    validate(v1)
    s = gains_setup(v1)
    assert s.spec == spec and float(s.controller.Kp) == 60.0 and float(s.controller.Ka) == 25.0


def _evaluate(tmp_path, gains, name):
    write_gains(tmp_path / f"{name}.json", gains)
    out = tmp_path / name
    assert main(["evaluate", "--gains", str(tmp_path / f"{name}.json"), "--out", str(out), "--quiet",
                 "--profiles", "2", "--plants", "2", "--duration", "0.5"]) == 0
    return json.loads((out / "evaluation.json").read_text())


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_evaluate_runs_the_rig_of_the_gains_file(tmp_path):
    spec = encoder_spec(1e-6, 1e-3, 5e-7, 10)
    base = make_gains("lae", spec, 40.0, 0.707, 0.0012, 0.05, 10.0)
    held = _evaluate(tmp_path, base, "base")
    rig = held["setup"]["rig"]
    assert (rig["Ts"], rig["resolution"], rig["clock_period"]) == (1e-3, 1e-6, 5e-7)
    assert held["setup"]["n_periods"] == 500  # 0.5 s at 1 ms
    stiffer = _evaluate(tmp_path, {**base, "controller": {**base["controller"], "Kp": 30.0}}, "kp")
    lower = _evaluate(tmp_path, {**base, "u_max": 0.5}, "umax")
    ref = held["tuned"]["closed_loop"]["rms_velocity_error"]["mean"]
    assert stiffer["tuned"]["closed_loop"]["rms_velocity_error"]["mean"] != ref
    assert lower["tuned"]["closed_loop"]["saturation_fraction"]["mean"] > held["tuned"]["closed_loop"]["saturation_fraction"]["mean"]


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_tune_with_a_model_file_end_to_end(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(RIG_TOML)
    out = tmp_path / "tune"
    assert main(["tune", "--model", str(path), "--out", str(out), "--quiet", "--estimator", "lae", "--target",
                 "estimation", "--profiles", "2", "--duration", "0.5", "--budget", "8", "--grad-steps", "1",
                 "--plants", "2", "--ka-grid", "2", "--ka-steps", "1", "--eval-profiles", "2",
                 "--eval-plants", "2", "--no-blend"]) == 0  # the model file's rig is the subject: no blend stage
    gains = json.loads((out / "gains.json").read_text())
    assert gains["schema_version"] == 2
    assert (gains["Ts"], gains["resolution"], gains["clock_period"], gains["substeps"]) == (1e-3, 1e-6, 5e-7, 10)
    assert gains["controller"] == {"kind": "pi_velocity", "Kp": 40.0, "Ki": 800.0, "velocity": "mt", "ka": "reference"}
    report = json.loads((out / "report.json").read_text())
    assert report["setup"]["rig_setup"]["Ts"] == 1e-3
    assert report["setup"]["bounds"]["wb_hz"][1] == pytest.approx(160.0)
    assert report["held_out"]["paper"]["gains"]["Ka"] == 10.0  # the rig's own Ka is the baseline's
    header = (out / "lae_gains.h").read_text()
    assert "#define LAE_TS" in header and "0.001" in header and "LAE_TICKS_PER_PERIOD 2000" in header.replace("  ", " ").replace("  ", " ")
    assert paper_rig() is not None


EFFECTS_TOML = RIG_TOML + """[effects.input_delay]
delay = 0.0023
[effects.encoder_cyclic]
amplitude = 2e-6
period = 4e-5
phase = 0.3
[effects.input_disturbance]
bias = 0.05
amplitude = 0.2
frequency = 3.0
phase = 0.0
"""


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_model_files_loop_effects_reach_the_tuning_loop():
    """Input delay, cyclic error and disturbance of a model file are simulated by every tuning loop."""
    setup, plain = rig_setup(_model(EFFECTS_TOML)), rig_setup(_model())
    config = obj.loop_config(setup)
    assert (config.input_delay_periods, config.encoder_cyclic, config.input_disturbance) == (3, True, True)  # 2.3 ms x 1.1
    plain_config = obj.loop_config(plain)
    assert (plain_config.input_delay_periods, plain_config.encoder_cyclic, plain_config.input_disturbance) == (0, False, False)
    ref = obj.calibration(setup.spec, 0.6, vmax=setup.vmax)
    runs = {}
    for name, s in (("effects", setup), ("plain", plain)):
        draws = draw_plants(jax.random.PRNGKey(0), 3, s.spec, s.rig, s.spread)
        runs[name] = obj.loop_batch(obj.baseline_gains(s), draws, ref.v, ref.a, s.spec, obj.loop_config(s),
                                    controller=s.controller)
    assert np.all(np.isfinite(np.asarray(runs["effects"].x)))
    u_gap = np.abs(np.asarray(runs["effects"].u_applied) - np.asarray(runs["plain"].u_applied))
    assert u_gap.max() > 0.1  # the 0.2 V disturbance rides on the applied command
