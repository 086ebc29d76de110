"""The one rig type, plant kernel and model-file schema: both former behaviours, files that drive the loop."""
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import reference
from lae_jax.control.loop import EstimatorGains, LoopConfig, closed_loop
from lae_jax.estimators.gains import lae_gains
from lae_jax.io.model_file import SCHEMA_VERSION, check_model, model_tables, read_model, rig_model, rig_options, write_model
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.plant import axis
from lae_jax.plant import effects as ef
from lae_jax.plant import rigsim as rs
from lae_jax.plant.rig import paper_controller, paper_rig


def test_kernel_with_paper_options_is_the_paper_plant():
    spec = encoder_spec()
    rig = paper_rig()._replace(cogging=ef.Periodic(0.3, 3e-5, 0.2))
    state = axis.PlantState(*(jnp.asarray(v) for v in (1e-6, 0.01, 0.5, 0.0)))
    end, path = axis.plant_period(state, 1.2, rig, spec, disturbance=0.05)
    xs, vs, u_amp = reference.plant_period(1e-6, 0.01, 0.5, 1.2, spec, mass=5.0, force_constant=2.0, back_emf=20.0,
                                           coulomb=0.18, viscous=0.5, static=0.234, stribeck_velocity=1e-3,
                                           amplifier_hz=2500.0, cogging_amplitude=0.3, cogging_period=3e-5,
                                           cogging_phase=0.2, disturbance=0.05)
    np.testing.assert_allclose(np.asarray(path.x), xs, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.asarray(path.v), vs, rtol=1e-12, atol=1e-15)


def test_kernel_with_diagnosis_options_is_the_rig_simulation():
    spec = rs.sim_spec(4e-4, 5e-7, 4)
    rig = ef.RigModel(5.0, 2.0, viscous=20.5, coulomb=0.3, offset=0.1, cogging=ef.Periodic(0.3, 6e-3, 0.7))
    u = np.linspace(0.0, 1.0, 40)
    tr = rs.simulate_open_loop(rig, spec, u, 0.01, 0.0)
    state = axis.plant_init(0.01)
    for k in range(u.size - 1):
        state, _ = axis.plant_period(state, jnp.full(4, u[k]), rig, spec, options=axis.DIAGNOSIS_OPTIONS, unroll=True)
        # eager here, compiled there: equal to the last bits
        np.testing.assert_allclose([float(state.x), float(state.v)], [float(tr.x[k + 1]), float(tr.v[k + 1])],
                                   rtol=1e-12, atol=1e-18)


def test_unknown_options_raise():
    with pytest.raises(ValueError, match="friction_law must be one of"):
        axis.check_options(axis.RigOptions(friction_law="dahl"))
    with pytest.raises(ValueError, match="velocity must be one of"):
        closed_loop(jnp.zeros(5), jnp.zeros(5), paper_rig(), paper_controller(), _est(), encoder_spec(),
                    config=LoopConfig(law=LoopConfig().law._replace(velocity="forward")))


def _est():
    return EstimatorGains(lae_gains(50.0, 0.707, 400e-6), SwitchParams())


def test_a_diagnosis_model_file_drives_the_loop(tmp_path):
    from lae_jax.diagnosis.synthetic import hidden_case, write_case

    _, model_path = write_case(hidden_case(1, "cogging", 1.0), tmp_path)
    model = read_model(model_path)
    rig, options = rig_model(model), rig_options(model)
    assert options == axis.DIAGNOSIS_OPTIONS
    spec = encoder_spec(model["encoder"]["resolution"], model["sampling"]["Ts"])
    t = jnp.arange(1500) * spec.Ts
    v_ref = 0.02 * jnp.sin(2 * np.pi * 1.0 * t)
    r = closed_loop(v_ref, 0.02 * 2 * np.pi * jnp.cos(2 * np.pi * t), rig, paper_controller(25.0), _est(), spec,
                    config=LoopConfig(plant=options))
    v = np.asarray(r.v)
    assert np.all(np.isfinite(v)) and np.sqrt(np.mean((v[500:] - np.asarray(v_ref)[500:]) ** 2)) < 2e-3


def test_unknown_key_is_refused_with_the_nearest_known_key():
    tables = {"plant": {"mass": 1.0, "force_constant": 1.0, "viscous": 0.0, "coulomb": 0.0, "ofset": 0.0},
              "encoder": {"resolution": 1e-6}, "sampling": {"Ts": 1e-3}}
    with pytest.raises(ValueError, match=r"unknown key 'ofset' in \[plant\]; did you mean 'offset'"):
        check_model(tables)
    tables["plant"]["offset"] = tables["plant"].pop("ofset")
    with pytest.raises(ValueError, match="did you mean 'back_emf'"):
        check_model({**tables, "schema_version": 2, "plant": {**tables["plant"], "back_emfs": 1.0}})
    with pytest.raises(ValueError, match="did you mean 'cogging'"):
        rig_model(check_model({**tables, "effects": {"coging": {}}}))
    with pytest.raises(ValueError, match="schema_version must be one of"):
        check_model({**tables, "schema_version": 9})


def test_schema_round_trip(tmp_path):
    base = {"plant": {"mass": 5.0, "force_constant": 2.0, "viscous": 0.5, "coulomb": 0.18, "offset": 0.0},
            "encoder": {"resolution": 5e-7}, "sampling": {"Ts": 4e-4},
            "controller": {"kind": "pi_velocity", "Kp": 60.0, "Ki": 2000.0, "Ka": 25.0, "u_max": 10.0,
                           "velocity": "mt", "ka": "reference"}}
    v1 = {k: {kk: vv for kk, vv in v.items() if kk not in ("velocity", "ka")} for k, v in base.items()}
    assert check_model(v1)["controller"]["Kp"] == 60.0  # a version-1 file (no schema_version) reads
    with pytest.raises(ValueError, match="unknown key 'velocity'"):  # its key set has no version-2 keys
        check_model({k: dict(v) for k, v in base.items()})
    base["schema_version"] = 2
    rig = paper_rig()._replace(lugre=ef.LuGre(1e7, 1000.0), cogging=ef.Periodic(0.3, 6e-3, 0.7))
    tables = model_tables(rig, base, ["cogging"])
    tables["plant"].update(back_emf_law="explicit", input_law="lag")
    tables["friction"]["law"] = "lugre"
    tables["encoder"]["count"] = "floor"
    back = read_model(write_model(tmp_path / "rig.toml", tables))
    assert back["schema_version"] == SCHEMA_VERSION
    assert rig_model(back) == rig
    assert rig_options(back) == axis.RigOptions(friction_law="lugre")
    assert back["controller"] == base["controller"]


def test_position_force_is_the_legendre_series_and_its_rms_the_uniform_mean_over_its_range():
    from numpy.polynomial import legendre as npl

    coefficients = (0.3, -0.7, 0.2, 0.45)
    p = ef.position_force_params(coefficients, center=0.01, half_range=0.04)
    x = np.linspace(-0.03, 0.05, 20001)  # exactly the range
    want = npl.legval((x - 0.01) / 0.04, (0.0, *coefficients))
    np.testing.assert_allclose(np.asarray(ef.position_force(x, p)), want, rtol=1e-12, atol=1e-12)
    # beyond the range the series holds its end values
    assert float(ef.position_force(0.2, p)) == pytest.approx(npl.legval(1.0, (0.0, *coefficients)), rel=1e-12)
    assert float(ef.position_force(-0.2, p)) == pytest.approx(npl.legval(-1.0, (0.0, *coefficients)), rel=1e-12)
    mid = 0.5 * (want[1:] ** 2 + want[:-1] ** 2)  # trapezoid mean square over the range
    assert ef.position_force_rms(p) == pytest.approx(np.sqrt(np.mean(mid)), rel=1e-6)
    assert ef.has_effect(ef.RigModel(1.0, 1.0, position_force=p), "position_force")
    assert not ef.has_effect(ef.RigModel(1.0, 1.0), "position_force")
