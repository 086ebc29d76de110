import pytest

from lae_jax.model_file import read_model

GOOD = """
[plant]
mass = 95.0
force_constant = 35.15
viscous = 200.0
coulomb = 0.0
offset = 0.0
[encoder]
resolution = 5e-8
[sampling]
Ts = 1e-3
[controller]
kind = "pd_position"
kp = 160.18
kv = 243.45
u_max = 10.0
"""


def _write(tmp_path, text, name="model.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_the_emps_style_nominal_model(tmp_path):
    model = read_model(_write(tmp_path, GOOD))
    assert model["plant"]["mass"] == 95.0 and model["controller"]["kind"] == "pd_position"


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: s.replace("mass = 95.0\n", ""), r"\[plant\] is missing \['mass'\]"),
        (lambda s: s.replace("mass = 95.0", "mass = -1.0"), r"\[plant\] mass must be > 0"),
        (lambda s: s.replace("viscous = 200.0", "viscous = -3.0"), r"\[plant\] viscous must be >= 0"),
        (lambda s: s.replace("[encoder]\nresolution = 5e-8\n", ""), r"missing table \[encoder\]"),
        (lambda s: s.replace('kind = "pd_position"', 'kind = "lqr"'), "kind must be one of"),
        (lambda s: s.replace("kv = 243.45\n", ""), "pd_position needs 'kv'"),
        (lambda s: s.replace("coulomb = 0.0", "coulomb = 5.0") + "[friction]\nstatic = 1.0\n", "Fs < Fc"),
        (lambda s: s.replace("mass = 95.0", 'mass = "heavy"'), "must be a finite number"),
        (lambda s: s.replace("[plant]", "[plant"), "not valid TOML"),
    ],
)
def test_bad_models_raise(tmp_path, edit, match):
    with pytest.raises(ValueError, match=match):
        read_model(_write(tmp_path, edit(GOOD)))


def test_wrong_suffix_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="must be a .toml file"):
        read_model(_write(tmp_path, GOOD, "model.yaml"))
    with pytest.raises(ValueError, match="does not exist"):
        read_model(tmp_path / "none.toml")
