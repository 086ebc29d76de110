import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import metrics
from lae_jax.plant.friction import friction_params
from lae_jax.estimators.gains import lae_gains
from lae_jax.control.loop import ControllerGains, EstimatorGains, LoopConfig, closed_loop
from lae_jax.params import SwitchParams
from lae_jax.plant.axis import plant_params
from lae_jax.encoder.quantizer import quantizer
from lae_jax.plant.rig import calibration_reference, paper_controller, paper_rig


def _est(wb_hz=50.0, zeta=0.707, Ts=400e-6):
    return EstimatorGains(lae_gains(wb_hz, zeta, Ts), SwitchParams(0.0012, 0.05))


@pytest.fixture(scope="module")
def calibration(request):
    from lae_jax.params import encoder_spec

    spec = encoder_spec()
    ref = calibration_reference(5.0, spec.Ts)
    runs = {Ka: closed_loop(ref.v, ref.a, paper_rig(), paper_controller(Ka), _est(), spec) for Ka in (0.0, 25.0)}
    return spec, ref, runs


def test_paper_rig_stops_about_35_ms_with_pi_and_less_with_ka(calibration):
    """The rig is documented to reproduce the paper's 35 ms stop with PI (Fig. 15)."""
    spec, ref, runs = calibration
    pi = metrics.stop_regions(runs[0.0].v, ref.v, spec.Ts, spec.resolution, skip_s=2.0)
    ka = metrics.stop_regions(runs[25.0].v, ref.v, spec.Ts, spec.resolution, skip_s=2.0)
    assert len(pi) == len(ka) == 1
    assert 0.025 < pi[0].duration_s < 0.045
    assert ka[0].duration_s < 0.5 * pi[0].duration_s
    # the floor is what perfect tracking of the reference would show: 2*threshold/|a_r|
    threshold = 0.1 * spec.resolution / spec.Ts
    assert pi[0].floor_s == pytest.approx(2 * threshold / (0.04 * 2 * np.pi * 0.2), abs=2 * spec.Ts)


def test_pi_tracks_the_calibration_profile(calibration):
    spec, ref, runs = calibration
    keep = np.asarray(ref.t) > 2.0
    err = np.asarray(ref.v - runs[0.0].v)[keep]
    assert np.sqrt(np.mean(err**2)) < 0.02 * 0.04


def test_saturation_clamps_and_freezes_the_integrator(spec):
    ref = calibration_reference(0.2, spec.Ts)
    ctrl = ControllerGains(Kp=60.0, Ki=2000.0, Ka=0.0, u_max=0.3)
    r = closed_loop(ref.v, ref.a, paper_rig(), ctrl, _est(), spec)
    u, sat, integral = np.asarray(r.u), np.asarray(r.saturated), np.asarray(r.integral)
    assert sat.any() and np.all(np.abs(u) <= 0.3 + 1e-15)
    frozen = sat[:-1]
    np.testing.assert_array_equal(integral[1:][frozen], integral[:-1][frozen])
    free = ~sat[:-1]
    assert np.all(integral[1:][free] != integral[:-1][free])


def test_computation_delay_applies_the_previous_command(spec):
    ref = calibration_reference(0.1, spec.Ts)
    r = closed_loop(ref.v, ref.a, paper_rig(), paper_controller(), _est(), spec, config=LoopConfig(computation_delay=True))
    np.testing.assert_array_equal(np.asarray(r.u_applied)[1:], np.asarray(r.u)[:-1])
    assert float(r.u_applied[0]) == 0.0


def test_frictionless_mover_follows_a_constant_reference(spec):
    plant = plant_params(5.0, 2.0, 20.0)
    K = 2500
    v_ref = jnp.full(K, 0.01)
    r = closed_loop(v_ref, jnp.zeros(K), plant, paper_controller(), _est(), spec)
    tail = np.asarray(r.v)[-500:]
    assert np.abs(tail.mean() - 0.01) < 1e-4  # integral action removes the offset
    mt_tail = np.asarray(r.v_mt)[-500:]
    assert np.abs(mt_tail - tail).max() < 0.01 * 0.01 + 1e-5


def test_jitted_loop_does_not_recompile_for_new_gains(spec):
    ref = calibration_reference(0.05, spec.Ts)
    traces = []

    def run(ctrl, est):
        traces.append(1)
        return closed_loop(ref.v, ref.a, paper_rig(), ctrl, est, spec).v

    fn = jax.jit(run)
    fn(paper_controller(0.0), _est()).block_until_ready()
    fn(paper_controller(12.0), _est(80.0, 0.9)).block_until_ready()
    assert len(traces) == 1


def test_loop_runs_in_float32(spec):
    with jax.enable_x64(False):
        ref = calibration_reference(0.2, spec.Ts)
        f32 = lambda tree: jax.tree_util.tree_map(jnp.float32, tree)  # noqa: E731
        r = closed_loop(ref.v, ref.a, f32(paper_rig()), f32(paper_controller(25.0)), f32(_est()), spec)
        leaves = jax.tree_util.tree_leaves(r)
        assert all(leaf.dtype in (jnp.float32, jnp.bool_) for leaf in leaves)
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in leaves)


def _short_loss(params, spec, checkpoint=False, K=120):
    Kp, Ki, Ka, wb_hz, zeta = params
    t = jnp.arange(K) * spec.Ts
    v_ref = 0.02 * jnp.sin(2 * jnp.pi * 8.0 * t) + 0.01
    a_ref = 0.02 * 2 * jnp.pi * 8.0 * jnp.cos(2 * jnp.pi * 8.0 * t)
    est = EstimatorGains(lae_gains(wb_hz, zeta, spec.Ts), SwitchParams(0.0012, 0.05))
    config = LoopConfig(quantizer=quantizer("smooth", 0.3), checkpoint=checkpoint)
    r = closed_loop(v_ref, a_ref, paper_rig(), ControllerGains(Kp, Ki, Ka, 10.0), est, spec, config=config, x0=0.3e-6)
    return jnp.mean((v_ref - r.v) ** 2) * 1e6


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_loop_gradients_match_finite_differences_of_the_surrogate(spec):
    """Gradients wrt Kp, Ki, Ka, wb, zeta through the encoder surrogate and the M/T/LAE path."""
    p = jnp.array([60.0, 2000.0, 10.0, 50.0, 0.707])
    g = jax.grad(_short_loss)(p, spec)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) != 0)
    for i, rel in enumerate((1e-6, 1e-6, 1e-6, 1e-6, 1e-6)):
        h = rel * float(p[i])
        dp = jnp.zeros(5).at[i].set(h)
        fd = (_short_loss(p + dp, spec) - _short_loss(p - dp, spec)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=2e-3, abs=1e-6 * abs(float(fd)) + 1e-12), i


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_checkpointing_gives_the_same_gradient(spec):
    p = jnp.array([60.0, 2000.0, 10.0, 50.0, 0.707])
    g0 = jax.grad(_short_loss)(p, spec, False, 60)
    g1 = jax.grad(_short_loss)(p, spec, True, 60)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), rtol=1e-10)


def test_soft_stop_time_tends_to_the_hard_count(calibration):
    spec, ref, runs = calibration
    v = runs[0.0].v
    threshold = 0.1 * spec.resolution / spec.Ts
    hard = spec.Ts * float(jnp.sum(jnp.abs(v) < threshold))
    soft = [float(metrics.soft_stop_time(v, spec.Ts, spec.resolution, temp)) for temp in (0.5, 0.1, 0.02)]
    assert abs(soft[2] - hard) < abs(soft[0] - hard)
    assert soft[2] == pytest.approx(hard, rel=0.1)
    g = jax.grad(lambda vv: metrics.soft_stop_time(vv, spec.Ts, spec.resolution))(v)
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(ctrl=ControllerGains(float("nan"), 2000.0, 0.0, 10.0)), "Kp must be a number, got NaN"),
        (dict(ctrl=ControllerGains(60.0, float("nan"), 0.0, 10.0)), "Ki must be a number"),
        (dict(ctrl=ControllerGains(60.0, 2000.0, float("nan"), 10.0)), "Ka must be a number"),
        (dict(ctrl=ControllerGains(60.0, 2000.0, -1.0, 10.0)), "Ka must be finite and >= 0"),
        (dict(ctrl=ControllerGains(60.0, 2000.0, 0.0, 0.0)), "u_max must be finite and > 0"),
        (dict(config=LoopConfig(estimator="wiener")), "estimator must be one of"),
        (dict(v_ref=jnp.zeros(10)), "equal length"),
        (dict(v_ref=jnp.full(20, jnp.nan)), "v_ref must be finite"),
        (dict(disturbance=jnp.zeros(7)), "disturbance must have the shape"),
    ],
)
def test_bad_loop_input_raises(change, match, spec):
    args = dict(v_ref=jnp.zeros(20), a_ref=jnp.zeros(20), ctrl=paper_controller(), config=LoopConfig(), disturbance=None)
    args.update(change)
    with pytest.raises(ValueError, match=match):
        closed_loop(args["v_ref"], args["a_ref"], paper_rig(), args["ctrl"], _est(), spec,
                    config=args["config"], disturbance=args["disturbance"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mass=0.0), "mass must be finite and > 0"),
        (dict(mass=-2.0), "mass"),
        (dict(force_constant=0.0), "force_constant"),
        (dict(back_emf=-1.0), "back_emf must be finite and >= 0"),
        (dict(amplifier_hz=-5.0), "amplifier_hz"),
        (dict(friction="coulomb"), "friction must be FrictionParams or LuGreParams"),
    ],
)
def test_bad_plant_raises(kwargs, match):
    args = dict(mass=5.0, force_constant=2.0, back_emf=20.0, friction=friction_params(0.1, 0.1))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        plant_params(**args)


def _reference_kwargs(plant, ctrl, est, config, **extra):
    return dict(
        mass=float(plant.mass), force_constant=float(plant.force_constant), back_emf=float(plant.back_emf),
        coulomb=float(plant.coulomb), viscous=float(plant.viscous), static=float(plant.stribeck.static),
        stribeck_velocity=float(plant.stribeck.velocity), amplifier_hz=float(plant.amplifier_hz),
        cogging_amplitude=float(plant.cogging.amplitude), cogging_period=float(plant.cogging.period),
        cogging_phase=float(plant.cogging.phase),
        Kp=float(ctrl.Kp), Ki=float(ctrl.Ki), Ka=float(ctrl.Ka), u_max=float(ctrl.u_max),
        KD1=float(est.lae.KD1), KD2=float(est.lae.KD2), vmin=float(est.switch.vmin), C=float(est.switch.C),
        estimator=config.estimator, hysteresis=config.hysteresis, stale_bound=config.stale_bound,
        computation_delay=config.computation_delay, **extra,
    )


@pytest.mark.parametrize(
    "estimator, Ka, delay, cogging, C",
    [("lae", 25.0, False, 0.0, 0.05), ("nd", 5.0, True, 0.05, 0.05), ("combined", 25.0, False, 0.02, 0.004)],
)
def test_closed_loop_matches_numpy_reference(estimator, Ka, delay, cogging, C, spec):
    from lae_jax import reference
    from lae_jax.plant.effects import cogging_params

    t = 1.1 + jnp.arange(500) * spec.Ts  # through the reversal at 1.25 s
    w = 2 * np.pi * 0.2
    v_ref, a_ref = 0.04 * jnp.cos(w * t), -0.04 * w * jnp.sin(w * t)
    rig = paper_rig()
    plant = rig._replace(cogging=cogging_params(cogging, 2.3e-5, 0.4))
    ctrl = paper_controller(Ka)
    est = EstimatorGains(lae_gains(50.0, 0.707, spec.Ts), SwitchParams(0.0012, C))
    config = LoopConfig(estimator=estimator, computation_delay=delay, hysteresis=0.2 if estimator == "combined" else 0.0)
    dist = 0.05 * jnp.sin(jnp.arange(500) / 9.0)
    got = closed_loop(v_ref, a_ref, plant, ctrl, est, spec, config=config, x0=0.37e-6, offset=0.11e-6, disturbance=dist)
    want = reference.closed_loop(
        np.asarray(v_ref), np.asarray(a_ref), spec, x0=0.37e-6, offset=0.11e-6, disturbance=np.asarray(dist),
        **_reference_kwargs(plant, ctrl, est, config),
    )
    assert np.asarray(want["published"]).sum() > 50
    for name in ("x", "v", "counts", "v_mt", "dv", "published", "a_nd", "a_lae", "a_e", "use_lae", "u",
                 "u_applied", "saturated", "integral"):
        w_ = np.asarray(want[name], float)
        scale = max(np.abs(w_).max(), 1e-12)
        np.testing.assert_allclose(np.asarray(getattr(got, name), float), w_, atol=1e-8 * scale, err_msg=name)


def test_lugre_plant_sticks_at_reversal_in_the_loop(spec):
    from lae_jax.plant.axis import RigOptions
    from lae_jax.plant.effects import LuGre

    rig = paper_rig()
    plant = rig._replace(lugre=LuGre(1e7, 1000.0))  # stiff bristles: 0.04 um
    lugre = LoopConfig(plant=RigOptions(friction_law="lugre"))
    t = 1.1 + jnp.arange(600) * spec.Ts
    w = 2 * np.pi * 0.2
    r = closed_loop(0.04 * jnp.cos(w * t), -0.04 * w * jnp.sin(w * t), plant, paper_controller(), _est(), spec,
                    config=lugre)
    v = np.asarray(r.v)
    assert np.all(np.isfinite(v))
    stops = metrics.stop_regions(v, 0.04 * np.cos(w * np.asarray(t)), spec.Ts, spec.resolution, skip_s=0.0)
    # presliding lets the mover creep, but it still dwells well past the reference's own floor
    assert stops and stops[0].duration_s > 2 * stops[0].floor_s


def _loop_path(r, spec):
    """The sub-step path of a loop run on the paper rig, replayed from the applied voltages."""
    from lae_jax.plant.axis import plant_init, plant_period

    def step(state, u):
        state, path = plant_period(state, u, paper_rig(), spec)
        return state, (path.x[:-1], path.v[:-1])

    end, (x, v) = jax.lax.scan(step, plant_init(0.0), r.u_applied)
    np.testing.assert_allclose(np.asarray(x[:, 0]), np.asarray(r.x), rtol=1e-12, atol=1e-18)  # the replay is the run
    return jnp.append(x.reshape(-1), end.x), jnp.append(v.reshape(-1), end.v)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name", ["lae_edge", "lae_edge_blend", "pll", "timestamp", "kalman", "kalman_edges", "levant",
                                  "foaw"])
def test_peer_in_the_loop_matches_its_open_loop_kernel(name, spec):
    """The loop's a_e equals the peer kernel run afterwards on the loop's own readings."""
    from lae_jax.peers.lae_edge import lae_edge
    from lae_jax.peers.pll import PLLParams, pll
    from lae_jax.encoder.readings import EncoderReadings

    t = 1.1 + jnp.arange(400) * spec.Ts
    w = 2 * np.pi * 0.2
    from lae_jax.peers import foaw, kalman, levant

    from lae_jax.peers.lae_edge_blend import blend_params, lae_edge_blend

    peers = {"pll": PLLParams(60.0), "kalman": kalman.KalmanParams(1e3, 0.0), "kalman_edges": kalman.KalmanParams(1e3, 0.0),
             "levant": levant.LevantParams(3e3), "foaw": foaw.FOAWParams(5e-7),
             "lae_edge_blend": blend_params(lae_gains(120.0, 0.4, spec.Ts), spec.Ts)}
    est = EstimatorGains(lae_gains(80.0, 0.9, spec.Ts), SwitchParams(), peers.get(name, PLLParams(60.0)))
    r = closed_loop(0.04 * jnp.cos(w * t), -0.04 * w * jnp.sin(w * t), paper_rig(), paper_controller(10.0), est, spec,
                    config=LoopConfig(estimator=name))
    assert np.isfinite(np.asarray(r.a_e)).all()
    readings = EncoderReadings(r.counts, r.has_edge, r.edge_tick, r.edge_count)
    if name == "pll":
        want = pll(readings, PLLParams(60.0), spec).a
    elif name == "lae_edge":
        want = lae_edge(readings, est.lae, spec).a
    elif name == "lae_edge_blend":
        want = lae_edge_blend(readings, est.peer, spec).a
    elif name in ("kalman", "kalman_edges", "levant", "foaw"):
        kernel = {"kalman": kalman.kalman, "kalman_edges": kalman.kalman_edges, "levant": levant.levant,
                  "foaw": foaw.foaw}[name]
        want = kernel(readings, est.peer, spec).a
    else:  # the stream of every edge comes from the path, which the loop reproduces from x, v
        from lae_jax.peers.timestamp import edge_stream, timestamp

        path = _loop_path(r, spec)
        want = timestamp(edge_stream(path[0], path[1], spec, max_per_period=128), spec).a
    np.testing.assert_allclose(np.asarray(r.a_e), np.asarray(want), rtol=1e-9, atol=1e-9)


def _law_reference_kwargs(ctrl, law):
    """The reference loop's controller arguments for gains of either law."""
    from lae_jax.control.law import PDPosition

    if isinstance(ctrl, PDPosition):
        gains = dict(controller="pd_position", kp=float(ctrl.kp), kv=float(ctrl.kv), Kp=0.0, Ki=0.0)
    else:
        gains = dict(controller="pi_velocity", Kp=float(ctrl.Kp), Ki=float(ctrl.Ki))
    return dict(gains, Ka=float(ctrl.Ka), u_max=float(ctrl.u_max), velocity=law.velocity, ka=law.ka)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize(
    "kind, velocity, ka, Ka, estimator, delay, given_x_ref",
    [
        ("pd", "central", "reference", 0.0, "lae", False, False),
        ("pi", "backward", "measured", 10.0, "combined", False, False),
        ("pd", "mt", "reference", 25.0, "lae", False, False),
        ("pd", "backward", "measured", 5.0, "nd", True, True),
        ("pi", "central", "reference", 25.0, "lae", True, False),
    ],
)
def test_controller_family_in_the_loop_matches_numpy_reference(kind, velocity, ka, Ka, estimator, delay,
                                                                 given_x_ref, spec):
    """PD position and PI velocity on every velocity, against the plain per-sample loop."""
    from lae_jax import reference
    from lae_jax.control.law import ControllerLaw, PDPosition, PIVelocity
    from lae_jax.plant.effects import cogging_params

    K = 500
    t = 1.1 + jnp.arange(K) * spec.Ts  # through the reversal at 1.25 s
    w = 2 * np.pi * 0.2
    v_ref, a_ref = 0.04 * jnp.cos(w * t), -0.04 * w * jnp.sin(w * t)
    plant = paper_rig()._replace(cogging=cogging_params(0.02, 2.3e-5, 0.4))
    ctrl = PDPosition(40.0, 60.0, Ka, 10.0) if kind == "pd" else PIVelocity(60.0, 2000.0, Ka, 10.0)
    law = ControllerLaw(velocity, ka)
    est = EstimatorGains(lae_gains(50.0, 0.707, spec.Ts), SwitchParams(0.0012, 0.004))
    config = LoopConfig(estimator=estimator, computation_delay=delay, law=law)
    dist = 0.05 * jnp.sin(jnp.arange(K) / 9.0)
    x_ref = 0.37e-6 + 0.04 / w * (jnp.sin(w * t) - np.sin(w * 1.1)) + 2e-6 if given_x_ref else None
    got = closed_loop(v_ref, a_ref, plant, ctrl, est, spec, config=config, x0=0.37e-6, offset=0.11e-6,
                      disturbance=dist, x_ref=x_ref)
    kwargs = _reference_kwargs(plant, PIVelocity(), est, config)
    kwargs.update(_law_reference_kwargs(ctrl, law))
    want = reference.closed_loop(
        np.asarray(v_ref), np.asarray(a_ref), spec, x0=0.37e-6, offset=0.11e-6, disturbance=np.asarray(dist),
        x_ref=None if x_ref is None else np.asarray(x_ref), **kwargs,
    )
    assert np.abs(np.asarray(want["v"])).max() > 1e-3 and np.asarray(want["published"]).sum() > 50
    if kind == "pd":
        assert not np.any(np.asarray(got.integral))
    for name in ("x", "v", "counts", "v_mt", "a_e", "u", "u_applied", "saturated", "integral"):
        w_ = np.asarray(want[name], float)
        scale = max(np.abs(w_).max(), 1e-12)
        np.testing.assert_allclose(np.asarray(getattr(got, name), float), w_, atol=1e-8 * scale, err_msg=name)


def test_pd_loop_tracks_its_default_position_reference(spec):
    """x_ref defaults to the trapezoidal integral of v_ref from x0, and the PD loop follows it."""
    from lae_jax.control.law import ControllerLaw, PDPosition
    from lae_jax.control.loop import reference_position

    ref = calibration_reference(1.0, spec.Ts)
    x_ref = reference_position(ref.v, spec.Ts, 1e-6)
    np.testing.assert_allclose(np.asarray(x_ref[1:] - x_ref[:-1]), np.asarray(0.5 * spec.Ts * (ref.v[1:] + ref.v[:-1])),
                               rtol=1e-12, atol=1e-20)
    assert float(x_ref[0]) == 1e-6
    ctrl = PDPosition(40.0, 60.0, 0.0, 10.0)
    config = LoopConfig(law=ControllerLaw("central"))
    default = closed_loop(ref.v, ref.a, paper_rig(), ctrl, _est(), spec, config=config, x0=1e-6)
    given = closed_loop(ref.v, ref.a, paper_rig(), ctrl, _est(), spec, config=config, x0=1e-6, x_ref=x_ref)
    np.testing.assert_array_equal(np.asarray(default.u), np.asarray(given.u))
    late = np.asarray(ref.t) > 0.5
    # the PD law's following error: u = (Kb + Fv) v / Ku = kp kv e - kv v, about 1.2 mm at 0.04 m/s
    assert np.abs(np.asarray(default.x - x_ref)[late]).max() < 1.5e-3


def _pd_loss(params, spec, K=120):
    kp, kv, Ka = params
    from lae_jax.control.law import ControllerLaw, PDPosition

    t = jnp.arange(K) * spec.Ts
    v_ref = 0.02 * jnp.sin(2 * jnp.pi * 8.0 * t) + 0.01
    a_ref = 0.02 * 2 * jnp.pi * 8.0 * jnp.cos(2 * jnp.pi * 8.0 * t)
    config = LoopConfig(quantizer=quantizer("smooth", 0.3), law=ControllerLaw("central"))
    r = closed_loop(v_ref, a_ref, paper_rig(), PDPosition(kp, kv, Ka, 10.0), _est(), spec, config=config, x0=0.3e-6)
    return jnp.mean((v_ref - r.v) ** 2) * 1e6


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_pd_loop_gradients_match_finite_differences_of_the_surrogate(spec):
    """Gradients wrt kp, kv, Ka of the PD law on the central difference of the smooth count."""
    p = jnp.array([40.0, 60.0, 10.0])
    g = jax.grad(_pd_loss)(p, spec)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) != 0)
    for i in range(3):
        h = 1e-6 * float(p[i])
        dp = jnp.zeros(3).at[i].set(h)
        fd = (_pd_loss(p + dp, spec) - _pd_loss(p - dp, spec)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=2e-3, abs=1e-6 * abs(float(fd)) + 1e-12), i


def test_pd_loop_does_not_recompile_for_new_gains(spec):
    from lae_jax.control.law import ControllerLaw, PDPosition

    ref = calibration_reference(0.05, spec.Ts)
    traces = []

    def run(ctrl):
        traces.append(1)
        return closed_loop(ref.v, ref.a, paper_rig(), ctrl, _est(), spec, config=LoopConfig(law=ControllerLaw("backward"))).v

    fn = jax.jit(run)
    fn(PDPosition(40.0, 60.0, 0.0, 10.0)).block_until_ready()
    fn(PDPosition(20.0, 80.0, 12.0, 5.0)).block_until_ready()
    assert len(traces) == 1


def test_bad_controller_in_the_loop_raises(spec):
    from lae_jax.control.law import ControllerLaw, PDPosition
    from lae_jax.control.loop import loop_init, rollout

    z = jnp.zeros(20)
    with pytest.raises(ValueError, match="controller must be PDPosition or PIVelocity"):
        closed_loop(z, z, paper_rig(), (60.0, 2000.0, 0.0, 10.0), _est(), spec)
    with pytest.raises(ValueError, match="law.velocity must be one of"):
        closed_loop(z, z, paper_rig(), paper_controller(), _est(), spec, config=LoopConfig(law=ControllerLaw("forward")))
    with pytest.raises(ValueError, match="kv must be finite and >= 0"):
        closed_loop(z, z, paper_rig(), PDPosition(40.0, -1.0), _est(), spec)
    with pytest.raises(ValueError, match="x_ref must have the shape"):
        closed_loop(z, z, paper_rig(), PDPosition(40.0, 60.0), _est(), spec, x_ref=jnp.zeros(7))
    with pytest.raises(ValueError, match="x_ref must be finite"):
        closed_loop(z, z, paper_rig(), PDPosition(40.0, 60.0), _est(), spec, x_ref=jnp.full(20, jnp.nan))
    with pytest.raises(ValueError, match="x_ref is required"):
        rollout(loop_init(0.0, spec, gains=_est()), z, z, z, paper_rig(), PDPosition(40.0, 60.0), _est(), spec)


@pytest.mark.slow  # a time-stamping loop compiles for 10-30 s: in the slow run
def test_a_loop_whose_periods_hold_more_edges_than_the_time_stamping_slots_is_refused():
    """The scan drops edges past its slots and flags the period; closed_loop and loop_batch raise."""
    from lae_jax.control.batch import loop_batch
    from lae_jax.control.loop import TIMESTAMP_SLOTS
    from lae_jax.params import encoder_spec
    from lae_jax.plant.draws import PlantDraws

    fine = encoder_spec(resolution=0.05e-6)  # 0.04 m/s crosses 320 counts per 400 us period
    assert 0.04 * fine.Ts / fine.resolution > TIMESTAMP_SLOTS
    t = jnp.arange(300) * fine.Ts
    v_ref = 0.04 * jnp.minimum(t / 0.05, 1.0)
    a_ref = jnp.where(t < 0.05, 0.04 / 0.05, 0.0)
    est = EstimatorGains(_est().lae, SwitchParams())
    config = LoopConfig(estimator="timestamp")
    with pytest.raises(ValueError, match="more encoder edges than the 'timestamp' estimator's edge slots"):
        closed_loop(v_ref, a_ref, paper_rig(), paper_controller(), est, fine, config=config)
    draws = PlantDraws(jax.tree_util.tree_map(lambda f: jnp.stack([f, f]), paper_rig()), jnp.zeros(2))
    with pytest.raises(ValueError, match="edge slots"):
        loop_batch(paper_controller(), est, draws, v_ref, a_ref, fine, config)
    slow = closed_loop(v_ref / 4, a_ref / 4, paper_rig(), paper_controller(), est, fine, config=config)
    assert not np.asarray(slow.edge_overflow).any()  # 80 counts a period fit


def test_loop_batch_returns_only_the_fields_asked_for_with_the_same_values(spec):
    """``fields=`` drops the other results (XLA then skips what only they need), not the values kept."""
    from lae_jax.control.batch import loop_batch
    from lae_jax.control.scores import SCORED_FIELDS
    from lae_jax.plant.draws import PlantDraws

    ref = calibration_reference(0.6, spec.Ts)
    draws = PlantDraws(jax.tree_util.tree_map(lambda f: jnp.stack([f, 1.1 * f]), paper_rig()), jnp.array([0.0, 1e-7]))
    est, ctrl = _est(), paper_controller(25.0)
    full = loop_batch(ctrl, est, draws, ref.v, ref.a, spec)
    slim = loop_batch(ctrl, est, draws, ref.v, ref.a, spec, fields=SCORED_FIELDS)
    for name in full._fields:
        kept = getattr(slim, name)
        if name in SCORED_FIELDS or name == "edge_overflow":  # the overflow flag is always checked
            np.testing.assert_array_equal(np.asarray(kept), np.asarray(getattr(full, name)))
        else:
            assert kept is None, name
    with pytest.raises(ValueError, match=r"fields \['speed'\] are not loop results"):
        loop_batch(ctrl, est, draws, ref.v, ref.a, spec, fields=("v", "speed"))
