import pytest

from lae_jax.io.model_file import read_model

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
        # tables of the wrong type, named as such (not as "missing", not as a TypeError)
        (lambda s: "encoder = 5\n" + s.replace("[encoder]\nresolution = 5e-8\n", ""), r"\[encoder\] must be a table, got 5"),
        (lambda s: "effects = 5\n" + s, r"\[effects\] must be a table, got 5"),
        (lambda s: "schema_version = 3\ntuning = [1, 2]\n" + s, r"\[tuning\] must be a table"),
        (lambda s: s + "[effects]\ncogging = 5\n", r"\[effects.cogging\] must be a table, got 5"),
        # a zero Stribeck velocity is refused, not replaced by a default
        (lambda s: s + "[friction]\nstatic = 1.0\nstribeck_velocity = 0.0\n", r"stribeck_velocity must be > 0"),
        (lambda s: s + "[friction]\nstribeck_velcity = 0.01\n", "did you mean 'stribeck_velocity'"),
        # the controller's gains in their laws' signs
        (lambda s: s.replace("kv = 243.45", "kv = -243.45"), r"\[controller\] kv must be > 0"),
        (lambda s: s.replace("kp = 160.18", "kp = 0.0"), r"\[controller\] kp must be > 0"),
        (lambda s: s.replace("u_max = 10.0", "u_max = 0.0"), r"\[controller\] u_max must be > 0"),
        (lambda s: s.replace("u_max = 10.0", "u_max = 10.0\nKa = -1.0"), r"\[controller\] Ka must be >= 0"),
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


def test_rig_model_round_trips_through_an_extended_model_file(tmp_path):
    from lae_jax.plant import effects as ef
    from lae_jax.io.model_file import model_tables, rig_model, write_model

    base = read_model(_write(tmp_path, GOOD))
    rig = rig_model(base)._replace(
        coulomb=20.0, offset=-3.0, stribeck=ef.Stribeck(25.0, 0.004), cogging=ef.Periodic(1.5, 0.02, 0.3),
        encoder_cyclic=ef.Periodic(2e-5, 0.03, -1.0), input_delay=0.002,
        input_disturbance=ef.Disturbance(0.1, 0.2, 7.0, 0.5),
        position_force=ef.position_force_params((0.4, -0.2, 0.1, 0.05), 0.01, 0.03))
    added = ["coulomb", "offset", "stribeck", "cogging", "encoder_cyclic", "position_force", "input_delay",
             "input_disturbance"]
    path = write_model(tmp_path / "extended.toml", model_tables(rig, base, added))
    back = read_model(path)
    assert set(back["effects"]) == set(added)
    assert back["controller"] == base["controller"] and back["encoder"] == base["encoder"]
    assert rig_model(back) == rig


@pytest.mark.parametrize("table, match", [
    ("[effects.backlash]\nsize = 1.0\n", "unknown effect"),
    ("[effects.cogging]\namplitude = 1.0\nphase = 0.0\n", r"missing \['period'\]"),
    ("[effects.cogging]\namplitude = 1.0\nperiod = 0.0\nphase = 0.0\n", "period must be > 0"),
    ("[effects.input_delay]\ndelay = -0.001\n", "delay must be >= 0"),
    ("[effects.position_force]\ncoefficients = [1, 2, 3, 4, 5]\ncenter = 0.0\nhalf_range = 0.1\n", "1 to 4 numbers"),
    ("[effects.position_force]\ncoefficients = []\ncenter = 0.0\nhalf_range = 0.1\n", "1 to 4 numbers"),
    ("[effects.position_force]\ncoefficients = 1.0\ncenter = 0.0\nhalf_range = 0.1\n", "must be a list"),
    ("[effects.position_force]\ncoefficients = [1.0, nan]\ncenter = 0.0\nhalf_range = 0.1\n",
     r"coefficients\[1\] must be a finite number"),
    ("[effects.position_force]\ncoefficients = [1.0]\ncenter = 0.0\nhalf_range = 0.0\n", "half_range must be > 0"),
    ("[effects.position_force]\ncoefficients = [1.0]\nhalf_range = 0.1\n", r"missing \['center'\]"),
    ("[effects.coulomb]\ncoulomb = \"x\"\n", r"\[effects.coulomb\] coulomb must be a finite number"),
    ("[effects.stribeck]\nstatic = 5.0\nvelocity = 0.0\n", r"\[effects.stribeck\] velocity must be > 0"),
])
def test_bad_effect_tables_raise(tmp_path, table, match):
    from lae_jax.io.model_file import rig_model

    with pytest.raises(ValueError, match=match):
        rig_model(read_model(_write(tmp_path, GOOD + table)))


def test_a_short_coefficient_list_fills_the_higher_degrees_with_zeros(tmp_path):
    from lae_jax.io.model_file import rig_model

    table = "[effects.position_force]\ncoefficients = [0.5, -0.25]\ncenter = 0.02\nhalf_range = 0.04\n"
    p = rig_model(read_model(_write(tmp_path, GOOD + table))).position_force
    assert tuple(p.coefficients) == (0.5, -0.25, 0.0, 0.0) and (p.center, p.half_range) == (0.02, 0.04)


def test_write_model_refuses_a_wrong_suffix_and_a_bad_model(tmp_path):
    from lae_jax.io.model_file import write_model

    good = read_model(_write(tmp_path, GOOD))
    with pytest.raises(ValueError, match="must be a .toml file"):
        write_model(tmp_path / "m.json", good)
    with pytest.raises(ValueError, match="mass must be > 0"):
        write_model(tmp_path / "m.toml", {**good, "plant": {**good["plant"], "mass": 0.0}})
    assert not (tmp_path / "m.toml").exists()


V3 = "schema_version = 3\n" + GOOD.replace('kind = "pd_position"', 'kind = "pd_position"\nvelocity = "backward"')


def test_velocity_filter_is_read_into_the_controller_law(tmp_path):
    from lae_jax.io.model_file import controller

    gains, law = controller(read_model(_write(tmp_path, V3 + "velocity_filter_hz = 150.0\n")))
    assert (law.velocity, law.velocity_filter_hz) == ("backward", 150.0) and gains.kv == 243.45
    assert controller(read_model(_write(tmp_path, V3)))[1].velocity_filter_hz == 0.0


@pytest.mark.parametrize("text, match", [
    (V3 + "velocity_filter_hz = -1.0\n", "velocity_filter_hz must be >= 0"),
    (V3 + "velocity_filter_hz = 500.0\n", r"below the Nyquist frequency 1/\(2 Ts\) = 500"),
    (V3.replace('"backward"', '"mt"') + "velocity_filter_hz = 100.0\n", "not 'mt'"),
    (GOOD + "velocity_filter_hz = 100.0\n", "unknown key 'velocity_filter_hz'"),  # a version-1 file
])
def test_bad_velocity_filters_raise(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        read_model(_write(tmp_path, text))


def test_a_square_disturbance_round_trips_and_a_sine_stays_without_waveform_keys(tmp_path):
    from lae_jax.io.model_file import model_tables, rig_model, write_model
    from lae_jax.plant import effects as ef

    base = read_model(_write(tmp_path, GOOD))
    square = ef.Disturbance(2.5, 2.5, 1.3, -0.4, 1.0, 0.35)
    tables = model_tables(rig_model(base)._replace(input_disturbance=square), base, ["input_disturbance"])
    assert tables["effects"]["input_disturbance"]["waveform"] == "square"
    back = read_model(write_model(tmp_path / "square.toml", tables))
    assert rig_model(back).input_disturbance == square
    sine = model_tables(rig_model(base)._replace(input_disturbance=square._replace(square=0.0, duty=0.5)), base,
                        ["input_disturbance"])
    assert set(sine["effects"]["input_disturbance"]) == {"bias", "amplitude", "frequency", "phase"}
    with pytest.raises(ValueError, match="a sine .0. or a square wave .1."):
        model_tables(rig_model(base)._replace(input_disturbance=square._replace(square=0.5)), base,
                     ["input_disturbance"])


@pytest.mark.parametrize("keys, match", [
    ('waveform = "triangle"\n', "waveform must be one of"),
    ('waveform = "square"\nduty = 1.0\n', r"duty must lie in \(0, 1\)"),
    ("duty = 0.3\n", "needs waveform = 'square'"),
    ('wave = "square"\n', "did you mean 'waveform'"),
])
def test_bad_disturbance_waveforms_raise(tmp_path, keys, match):
    from lae_jax.io.model_file import rig_model

    table = "[effects.input_disturbance]\nbias = 0.0\namplitude = 1.0\nfrequency = 2.0\nphase = 0.0\n" + keys
    with pytest.raises(ValueError, match=match):
        rig_model(read_model(_write(tmp_path, GOOD + table)))
