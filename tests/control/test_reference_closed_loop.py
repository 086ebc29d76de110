"""Self-consistency and physics checks of the plain-numpy closed velocity loop.

:func:`lae_jax.reference.closed_loop` is the oracle of the closed loop (paper Sec. IV, eq. 13).
Here it is checked against facts that need no other implementation: the recorded path re-derives
the measurements through the open-loop oracle, the controller and plant bookkeeping hold sample by
sample, and a few physical behaviours (settling, sticking at a reversal, saturation, delay, the
friction step, the amplifier lag) come out as they must.
"""
import math

import numpy as np
import pytest

from lae_jax import reference as ref
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import encoder_spec

SPEC = encoder_spec()
R, TS, S, N = SPEC.resolution, SPEC.Ts, SPEC.substeps, SPEC.ticks_per_period
H = SPEC.substep_period
_G = lae_gains(50.0, 0.707, SPEC.Ts)
PLANT = dict(mass=5.0, force_constant=2.0, back_emf=10.0, coulomb=1.0, static=1.2,
             stribeck_velocity=1e-3, viscous=1.0)
CTRL = dict(u_max=10.0, Kp=60.0, Ki=2000.0, KD1=float(_G.KD1), KD2=float(_G.KD2))
NO_FRICTION = dict(PLANT, coulomb=0.0, static=0.0, viscous=0.0)
FRICTION_ARGS = ("coulomb", "viscous", "static", "stribeck_velocity")


def run(v_ref, a_ref=None, plant=PLANT, **kw):
    v_ref = np.asarray(v_ref, dtype=float)
    a_ref = np.zeros_like(v_ref) if a_ref is None else a_ref
    args = {**plant, **CTRL, "Ka": 0.0, **kw}
    return ref.closed_loop(v_ref, a_ref, SPEC, **args)


def reversal(K=1000, t0=1.0, **kw):
    """v_ref = 0.04 cos(2 pi 0.2 t) from t0; it reverses at t = 1.25 s."""
    t = t0 + np.arange(K) * TS
    w = 2 * np.pi * 0.2
    return t, run(0.04 * np.cos(w * t), -0.04 * w * np.sin(w * t), **kw)


def runs_of(mask):
    """(start, stop) of each run of True."""
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


@pytest.mark.parametrize("estimator", ["nd", "lae", "combined"])
def test_path_reproduces_open_loop_measurements(estimator):
    """The recorded sub-step path, fed to the open-loop oracle, gives the same measurements."""
    offset, x0 = 0.3 * R, 1.7e-6
    _, out = reversal(K=600, t0=1.0, estimator=estimator, Ka=0.8, offset=offset, x0=x0,
                      hysteresis=0.1, cogging_amplitude=0.2, cogging_period=2e-5, C=0.002)
    K = 600
    assert out["x_path"].shape == (K * S + 1,)
    assert out["x"][0] == x0 and out["v"][0] == 0
    assert np.array_equal(out["x"], out["x_path"][:-1:S])
    assert np.array_equal(out["v"], out["v_path"][:-1:S])
    assert out["x_end"] == out["x_path"][-1] and out["v_end"] == out["v_path"][-1]
    ol = ref.open_loop(out["x_path"], out["v_path"], SPEC, CTRL["KD1"], CTRL["KD2"], 0.0012, 0.002,
                       offset=offset, stale_bound=True, hysteresis=0.1)
    assert out["published"].sum() > 20
    for key in ("counts", "v_mt", "dv", "published", "a_nd", "a_lae", "use_lae"):
        assert np.array_equal(out[key], ol[key]), key
    want = {"nd": ol["a_nd"], "lae": ol["a_lae"], "combined": ol["a_combined"]}[estimator]
    assert np.array_equal(out["a_e"], want)
    assert not out["use_lae"].all() and out["use_lae"].any()


def test_path_follows_the_plant_under_the_applied_voltage():
    """Each period of the path is plant_period under u_applied, from the recorded state."""
    kw = dict(amplifier_hz=300.0, computation_delay=True, cogging_amplitude=0.3,
              cogging_period=3e-5, cogging_phase=0.4)
    K = 300
    dist = 0.2 * np.sin(np.arange(K) / 7.0)
    _, out = reversal(K=K, t0=1.0, disturbance=dist, **kw)
    plant = {**PLANT, "amplifier_hz": 300.0, "cogging_amplitude": 0.3, "cogging_period": 3e-5,
             "cogging_phase": 0.4}
    for k in range(K):
        xs, vs, u_amp = ref.plant_period(out["x"][k], out["v"][k], out["u_amp"][k],
                                         out["u_applied"][k], SPEC, disturbance=dist[k], **plant)
        assert np.array_equal(xs, out["x_path"][k * S:(k + 1) * S + 1])
        assert np.array_equal(vs, out["v_path"][k * S:(k + 1) * S + 1])
        if k + 1 < K:
            assert u_amp == out["u_amp"][k + 1]


def test_constant_reference_settles_within_mt_error():
    """No friction, Ka = 0: the PI loop settles on v_ref; the integral carries back-EMF and load."""
    K, vr, load = 1500, 0.01, 0.5
    for dist in (None, np.full(K, load)):
        out = run(np.full(K, vr), plant=NO_FRICTION, stale_bound=False, disturbance=dist)
        late = slice(K - 200, K)
        mt_err = vr / (N - 1)  # one clock tick in a window of about N ticks
        assert np.all(np.abs(out["v"][late] - vr) < mt_err)
        assert np.all(np.abs(out["v_mt"][late] - out["v"][late]) < 1.5 * mt_err)
        # steady state: Kf*Ki*I = Ke*v_ref - load
        d = 0.0 if dist is None else load
        want = (NO_FRICTION["back_emf"] * vr - d) / (NO_FRICTION["force_constant"] * CTRL["Ki"])
        assert np.mean(out["integral"][late]) == pytest.approx(want, rel=0.05)
        assert not out["saturated"].any()


@pytest.mark.parametrize("estimator, Ka", [("lae", 0.0), ("lae", 2.5)])
def test_coulomb_friction_sticks_around_the_reversal(estimator, Ka):
    t, out = reversal(K=1000, t0=1.0, estimator=estimator, Ka=Ka)
    v = out["v"]
    moving = np.nonzero(np.abs(v) > 1e-3)[0]
    assert moving.size and t[moving[0]] < 1.1  # broke away from the initial rest
    runs = [(a, b) for a, b in runs_of(np.abs(v) < 1.25e-4) if a > moving[0]]
    long = [(a, b) for a, b in runs if b - a >= 50]
    assert len(long) == 1
    a, b = long[0]
    assert abs(t[a] - 1.25) < 0.05  # the dwell starts as the reference reverses
    assert v[a - 1] > 0 and b < len(v) and v[b] < 0  # forward before, backward after
    # a true stick: exactly zero velocity, apart from the slow ends of the dwell
    zero_runs = runs_of(v[a:b] == 0)
    assert max(e - s for s, e in zero_runs) >= 0.8 * (b - a)
    # and the mover does not move at all while stuck
    stuck = np.nonzero(v[a:b] == 0)[0] + a
    stuck = stuck[np.isin(stuck + 1, stuck)]
    assert np.all(out["x"][stuck + 1] == out["x"][stuck])


def test_saturation_clamps_and_freezes_the_integrator():
    K = 300
    v_ref = np.where(np.arange(K) < 150, 0.002, 0.5)
    a_ref = np.full(K, 0.3)
    out = run(v_ref, a_ref, estimator="lae", Ka=1.5)
    e = v_ref - out["v_mt"]
    u_raw = CTRL["Kp"] * e + CTRL["Ki"] * out["integral"] + 1.5 * (a_ref - out["a_e"])
    u_max = CTRL["u_max"]
    sat = out["saturated"]
    assert np.array_equal(sat, np.abs(u_raw) > u_max)
    assert np.allclose(out["u"], np.clip(u_raw, -u_max, u_max), rtol=0, atol=1e-12)
    assert np.all(np.abs(out["u"]) <= u_max)
    assert np.all(np.abs(out["u"][sat]) == u_max)
    assert sat[150:].all() and not sat[:150].all()
    step = np.diff(out["integral"])
    assert np.all(step[sat[:-1]] == 0)
    assert np.allclose(step[~sat[:-1]], TS * e[:-1][~sat[:-1]], rtol=1e-12, atol=0)
    assert out["integral"][0] == 0 and np.any(out["integral"][:150] != 0)
    assert np.all(out["integral"][151:] == out["integral"][150])
    assert np.array_equal(out["u_applied"], out["u"])


def test_computation_delay_shifts_the_applied_voltage():
    _, now = reversal(K=300)
    _, late = reversal(K=300, computation_delay=True)
    assert np.array_equal(now["u_applied"], now["u"])
    assert late["u_applied"][0] == 0
    assert np.array_equal(late["u_applied"][1:], late["u"][:-1])
    # the first period runs at rest under 0 V either way; then the runs part
    assert late["x"][1] == now["x"][0] and late["x_end"] != now["x_end"]


@pytest.mark.parametrize("v", [0.5, 1e-3, 3e-6, 1e-9, -2e-4, -0.07])
def test_friction_step_never_accelerates_a_coasting_mover(v):
    args = {k: PLANT[k] for k in FRICTION_ARGS}
    v_new, friction = ref.friction_step(v, 0.0, PLANT["mass"], H, **args)
    assert abs(v_new) <= abs(v) and v_new * v >= 0
    assert friction * v_new >= 0  # friction never does positive work
    # coasting to rest through a chain of steps, then staying exactly at rest
    vs = [v]
    for _ in range(200000):
        vs.append(ref.friction_step(vs[-1], 0.0, PLANT["mass"], H, **args)[0])
        if vs[-1] == 0:
            break
    vs = np.abs(vs)
    assert vs[-1] == 0 and np.all(np.diff(vs) <= 0)
    assert ref.friction_step(0.0, 0.0, PLANT["mass"], H, **args) == (0.0, 0.0)
    # without friction and force the velocity is kept exactly
    free = dict(coulomb=0.0, viscous=0.0, static=0.0, stribeck_velocity=1e-3)
    assert ref.friction_step(v, 0.0, PLANT["mass"], H, **free)[0] == v


def test_friction_step_sticks_exactly_below_break_away():
    args = {k: PLANT[k] for k in FRICTION_ARGS}
    m, fs = PLANT["mass"], PLANT["static"]
    for force in (0.3, -0.9, 1.19, -1.1999):
        v_new, friction = ref.friction_step(0.0, force, m, H, **args)
        assert v_new == 0.0 and friction == pytest.approx(force, rel=1e-12)
    v_new, _ = ref.friction_step(0.0, 1.3, m, H, **args)
    assert v_new == pytest.approx(H * (1.3 - fs) / (m + H * PLANT["viscous"]), rel=1e-12)
    # a slow mover pushed back by less than break-away stops exactly instead of reversing
    assert ref.friction_step(1e-6, -1.1, m, H, **args)[0] == 0.0
    # sliding uses the Stribeck curve at |v|; at rest the break-away force
    curve = {k: PLANT[k] for k in ("coulomb", "static", "stribeck_velocity")}
    assert ref.stribeck(0.0, **curve) == fs
    assert ref.stribeck(5e-3, 1.0, 1.2, 1e-3) == pytest.approx(1.0 + 0.2 * math.exp(-25.0))
    # a static below coulomb means no hump
    assert ref.stribeck(0.0, 1.0, 0.0, 1e-3) == 1.0


def test_friction_step_matches_the_package_step_mass():
    """The numpy friction step reproduces lae_jax.plant.friction.step_mass (the plant's step)."""
    friction = pytest.importorskip("lae_jax.plant.friction")
    rng = np.random.default_rng(3)
    p = friction.friction_params(PLANT["coulomb"], PLANT["viscous"], PLANT["static"],
                                 PLANT["stribeck_velocity"])
    args = {k: PLANT[k] for k in FRICTION_ARGS}
    vs = np.r_[rng.normal(0, 2e-3, 200), 0.0, 0.0, 1e-7, -1e-7]
    fs = np.r_[rng.normal(0, 2.0, 200), 1.19, 1.21, -1.0, 1.0]
    for v, f in zip(vs, fs):
        want_v, want_f = (float(a) for a in friction.step_mass(v, f, p, PLANT["mass"], H))
        got_v, got_f = ref.friction_step(v, f, PLANT["mass"], H, **args)
        assert got_v == pytest.approx(want_v, rel=1e-13, abs=1e-18)
        assert got_f == pytest.approx(want_f, rel=1e-12, abs=1e-12)
        assert (got_v == 0) == (want_v == 0)


def test_amplifier_lag_is_a_first_order_response():
    K, f = 60, 200.0
    out = run(np.full(K, 0.5), amplifier_hz=f)  # far from v_ref: u = u_max throughout
    assert out["saturated"].all() and np.all(out["u_applied"] == CTRL["u_max"])
    k = np.arange(K)
    q = math.exp(-2 * np.pi * f * H)
    assert np.allclose(out["u_amp"], CTRL["u_max"] * (1 - q ** (S * k)), rtol=1e-12, atol=1e-12)
    tau = 1 / (2 * np.pi * f)
    k_tau = int(round(tau / TS))
    assert out["u_amp"][k_tau] / CTRL["u_max"] == pytest.approx(1 - math.exp(-k_tau * TS / tau))
    ideal = run(np.full(K, 0.5))
    assert np.all(ideal["u_amp"][1:] == CTRL["u_max"])
    assert np.all(out["x"][2:] < ideal["x"][2:]) and out["v_end"] < ideal["v_end"]


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="estimator"):
        run(np.zeros(3), estimator="kalman")
    with pytest.raises(ValueError, match="disturbance"):
        run(np.zeros(3), disturbance=np.zeros(2))
    with pytest.raises(ValueError, match="equal length"):
        ref.closed_loop(np.zeros(3), np.zeros(4), SPEC, **PLANT, **CTRL, Ka=0.0)


@pytest.mark.parametrize("controller, velocity, ka", [("pd_position", "central", "measured"),
                                                      ("pd_position", "mt", "reference"),
                                                      ("pi_velocity", "backward", "reference")])
def test_controller_family_bookkeeping_holds_sample_by_sample(controller, velocity, ka):
    """The PD law, the position differences and the Ka conventions, recomputed from the record."""
    offset, x0, Ka, kp, kv = 0.3 * R, 1.7e-6, 0.5, 40.0, 60.0
    t, out = reversal(K=600, t0=1.0, estimator="lae", Ka=Ka, offset=offset, x0=x0, controller=controller,
                      kp=kp, kv=kv, velocity=velocity, ka=ka)
    v_ref = 0.04 * np.cos(2 * np.pi * 0.2 * t)
    a_ref = -0.04 * 2 * np.pi * 0.2 * np.sin(2 * np.pi * 0.2 * t)
    x_m = out["x_m"]
    assert np.array_equal(x_m, R * out["counts"] - offset)
    assert np.all((x_m > out["x"] - R) & (x_m <= out["x"]))
    prev1, prev2 = np.r_[x_m[0], x_m[:-1]], np.r_[x_m[0], x_m[0], x_m[:-2]]
    v_c = {"mt": out["v_mt"], "central": (x_m - prev2) / (2 * TS), "backward": (x_m - prev1) / TS}[velocity]
    a_term = Ka * (a_ref - out["a_e"]) if ka == "reference" else -Ka * out["a_e"]
    if controller == "pd_position":
        x_ref = x0 + np.r_[0.0, np.cumsum(TS * (v_ref[1:] + v_ref[:-1]) / 2)]
        u_raw = kp * kv * (x_ref - x_m) - kv * v_c + a_term
        assert np.all(out["integral"] == 0)
    else:
        u_raw = CTRL["Kp"] * (v_ref - v_c) + CTRL["Ki"] * out["integral"] + a_term
        free = ~out["saturated"][:-1]
        # atol: the rounding of I + Ts e - I where I is far larger than the step
        assert np.allclose(np.diff(out["integral"])[free], TS * (v_ref - v_c)[:-1][free], rtol=1e-12, atol=1e-18)
    assert np.array_equal(out["saturated"], np.abs(u_raw) > CTRL["u_max"])
    assert np.allclose(out["u"], np.clip(u_raw, -CTRL["u_max"], CTRL["u_max"]), rtol=0, atol=1e-9)
    assert np.abs(out["v"]).max() > 1e-3  # it moves


def test_pd_position_follows_an_explicit_reference():
    """A constant x_ref is a set point: the PD loop settles on it within a count."""
    K, target = 1500, 40 * R
    out = run(np.zeros(K), plant=NO_FRICTION, controller="pd_position", kp=40.0, kv=60.0, x_ref=np.full(K, target))
    assert abs(out["x"][-1] - target) < R and abs(out["v"][-1]) < 1e-4
    with pytest.raises(ValueError, match="x_ref"):
        run(np.zeros(3), controller="pd_position", kp=40.0, kv=60.0, x_ref=np.zeros(2))
    with pytest.raises(ValueError, match="velocity"):
        run(np.zeros(3), velocity="forward")
