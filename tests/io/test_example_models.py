"""The example model files of docs/examples are what their comments say they are."""
from pathlib import Path

import pytest

from lae_jax.control.law import PDPosition
from lae_jax.diagnosis import synthetic as syn
from lae_jax.io.model_file import check_model, controller, read_model, rig_model
from lae_jax.rig_setup import paper_setup, rig_setup

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def test_every_example_reads():
    files = sorted(EXAMPLES.glob("*.toml"))
    assert {f.name for f in files} == {"paper_rig.toml", "pd_position.toml", "pd_position_backward_filtered.toml"}
    for f in files:
        assert read_model(f)["schema_version"] == 3, f.name


def test_the_paper_rig_file_is_the_embedded_default():
    from_file, embedded = rig_setup(read_model(EXAMPLES / "paper_rig.toml")), paper_setup()
    # the file's plant draws are its relative spread (0.2); the embedded default keeps the paper's ranges
    for field in set(embedded._fields) - {"name", "clock_source", "spread"}:
        assert getattr(from_file, field) == getattr(embedded, field), field
    assert from_file.spread == 0.2 and embedded.spread is None


def test_the_pd_position_file_is_the_diagnosis_axis_with_its_central_velocity():
    model = read_model(EXAMPLES / "pd_position.toml")
    gains, law = controller(model)
    assert gains == PDPosition(syn.KP, syn.KV, 0.0, syn.U_MAX)
    assert (law.velocity, law.velocity_filter_hz) == ("central", 0.0)
    nominal = check_model(syn.nominal_tables())
    assert rig_model(model) == rig_model(nominal)
    assert model["encoder"]["resolution"] == syn.PAPER_RESOLUTION and model["sampling"]["Ts"] == syn.PAPER_TS
    assert gains.kp * gains.kv == pytest.approx(6450.0)  # the stiffness its comment gives
    rig_setup(model)  # tunable as it is


def test_the_filtered_backward_file_names_its_velocity_and_is_refused_by_tuning():
    model = read_model(EXAMPLES / "pd_position_backward_filtered.toml")
    _, law = controller(model)
    assert (law.velocity, law.velocity_filter_hz) == ("backward", 200.0)
    with pytest.raises(ValueError, match="velocity_filter_hz"):
        rig_setup(model)
