"""Self-consistency checks of the plain-numpy oracle :mod:`lae_jax.reference`.

The kernels are tested against the oracle elsewhere; here the oracle is checked against closed-form
facts about simple motions (constant velocity, a bump across one boundary, rest, a parabola).
"""
import numpy as np
import pytest

from lae_jax import reference as ref
from lae_jax.params import encoder_spec

SPEC = encoder_spec()
R, TS, CLK, S, N = SPEC.resolution, SPEC.Ts, SPEC.clock_period, SPEC.substeps, SPEC.ticks_per_period
H = SPEC.substep_period


def grid(K, spec=SPEC):
    """Sub-step times for K periods."""
    return np.arange(K * spec.substeps + 1) * spec.substep_period


def constant_velocity(K, vel, x0=0.1234567e-6):
    t = grid(K)
    return x0 + vel * t, np.full_like(t, vel)


@pytest.mark.parametrize("vel", [0.0123, -0.0123, 0.24])
def test_constant_velocity_edges_evenly_spaced(vel):
    K = 20 if abs(vel) > 0.1 else 60
    x, v = constant_velocity(K, vel)
    times, after = ref.find_edges(x, v, SPEC)
    expected = int(np.floor(x[-1] / R) - np.floor(x[0] / R))
    assert len(times) == abs(expected)
    assert np.all(np.diff(after) == np.sign(vel))
    assert np.allclose(np.diff(times), R / abs(vel), rtol=0, atol=1e-12)
    # each edge is at the exact crossing of its boundary
    boundary = after if vel > 0 else after + 1
    assert np.allclose(times, (boundary * R - x[0]) / vel, rtol=0, atol=2e-13)


def test_several_edges_per_substep_at_speed():
    x, v = constant_velocity(5, 0.24)
    times, _ = ref.find_edges(x, v, SPEC)
    per_substep = np.bincount(np.floor(times / H).astype(int), minlength=5 * S)
    assert per_substep.min() >= 19 and per_substep.max() <= 20  # 40 us / (R/v) = 19.2
    # a grid with only the sub-step ends (many counts per grid interval) finds the same edges
    t2, a2 = ref.find_edges(x, v, SPEC, grid_s=H)
    assert np.array_equal(a2, ref.find_edges(x, v, SPEC)[1])
    assert np.allclose(t2, times, rtol=0, atol=2e-13)


def test_reversal_inside_one_substep():
    K = 2
    x = np.full(K * S + 1, 0.9 * R)
    v = np.zeros_like(x)
    vel = 0.01  # Hermite p(s) = 0.9R + h*vel*(s - s^2): peak 0.9R + h*vel/4 > R
    v[3], v[4] = vel, -vel
    times, after = ref.find_edges(x, v, SPEC)
    assert list(after) == [1.0, 0.0]
    # crossing of R: h*vel*(s - s^2) = 0.1R
    q = 0.1 * R / (H * vel)
    s1, s2 = (1 - np.sqrt(1 - 4 * q)) / 2, (1 + np.sqrt(1 - 4 * q)) / 2
    assert np.allclose(times, [(3 + s1) * H, (3 + s2) * H], rtol=0, atol=2e-13)
    rd = ref.read_encoder(x, v, SPEC)
    assert list(rd.has_edge) == [True, False]
    assert rd.edge_count[0] == 1 and rd.counts[1] == 0
    assert rd.edge_tick[0] == np.floor(times[0] / CLK) + 1


def test_stationary_no_edges_zero_velocity():
    K = 30
    x = np.full(K * S + 1, 3 * R)  # exactly on a boundary
    v = np.zeros_like(x)
    times, _ = ref.find_edges(x, v, SPEC)
    assert times.size == 0
    rd = ref.read_encoder(x, v, SPEC)
    assert np.all(rd.counts == 3) and not rd.has_edge.any() and np.all(rd.edge_tick == 0)
    mt = ref.mt_velocity(rd, SPEC, stale_bound=True)
    assert np.all(mt.v == 0) and np.all(mt.dv == 0) and not mt.published.any()
    assert np.all(mt.open_ticks == 0)


@pytest.mark.parametrize("vel", [0.0123, -0.0037, 0.24])
def test_mt_constant_velocity_within_latch_bound(vel):
    K = 80
    x, v = constant_velocity(K, vel)
    rd = ref.read_encoder(x, v, SPEC)
    assert np.all(rd.edge_tick[rd.has_edge] >= 1) and np.all(rd.edge_tick[rd.has_edge] <= N)
    mt = ref.mt_velocity(rd, SPEC)
    seen = np.cumsum(mt.published) > 0
    assert seen[5]
    wt = mt.window_ticks[seen]
    # latched window differs from the true one by less than one tick
    assert np.all(np.abs(mt.v[seen] - vel) <= abs(vel) / (wt - 1))
    assert np.all(mt.pulses[seen] * np.sign(vel) >= 1)
    a = ref.nd(mt, SPEC)
    bound = 2 * abs(vel) / (wt.min() - 1) / TS
    assert np.all(np.abs(a[seen][1:]) <= bound)
    aw = ref.nd(mt, SPEC, use_window=True)
    assert np.all(aw[~seen] == 0)
    assert np.allclose(aw[seen], mt.dv[seen] / (wt * CLK))


def test_mt_publication_bookkeeping():
    K = 60
    t = grid(K)
    x = 2e-6 * np.sin(2 * np.pi * 60 * t) + 1e-3 * t
    v = 2e-6 * 2 * np.pi * 60 * np.cos(2 * np.pi * 60 * t) + 1e-3
    rd = ref.read_encoder(x, v, SPEC)
    mt = ref.mt_velocity(rd, SPEC)
    assert mt.published.sum() > 10
    assert not mt.published[0] and mt.v[0] == 0
    for k in range(1, K):
        if mt.published[k]:
            assert rd.has_edge[k - 1]
            assert np.isclose(mt.dv[k], mt.v[k] - mt.v[k - 1], rtol=0, atol=1e-15)
            assert np.isclose(mt.v[k], mt.pulses[k] * R / (mt.window_ticks[k] * CLK))
        else:
            assert mt.v[k] == mt.v[k - 1] and mt.dv[k] == mt.dv[k - 1]
        if rd.has_edge[k - 1]:
            assert mt.open_ticks[k] == N - rd.edge_tick[k - 1]


def test_zero_velocity_glitch():
    """Forward then backward over one boundary: pulses = -1 with no net displacement."""
    K = 12
    t = grid(K)
    t0, w = 5.0 * TS, 0.6 * TS  # crosses R at about 4.65 Ts and 5.35 Ts
    g = np.exp(-(((t - t0) / w) ** 2))
    x = R * (0.5 + 0.7 * g)
    v = R * 0.7 * g * (-2 * (t - t0) / w**2)
    rd = ref.read_encoder(x, v, SPEC)
    times, after = ref.find_edges(x, v, SPEC)
    assert list(after) == [1.0, 0.0]
    k_fwd, k_back = np.floor(times / TS).astype(int)
    assert k_back > k_fwd
    mt = ref.mt_velocity(rd, SPEC)
    assert mt.published.sum() == 1
    k = k_back + 1
    assert mt.published[k] and mt.pulses[k] == -1
    assert rd.counts[0] == rd.counts[-1]  # no net displacement
    ticks = (k_back - k_fwd) * N + rd.edge_tick[k_back] - rd.edge_tick[k_fwd]
    assert mt.window_ticks[k] == ticks
    assert np.isclose(mt.v[k], -R / (ticks * CLK))


def test_stale_bound_decays_after_stop():
    K = 100
    t = grid(K)
    vel, j_stop = 0.002, 40 * S  # stop at 40 Ts, on the sub-step grid (monotone Hermite)
    j = np.arange(t.size)
    x = 1e-7 + vel * t[np.minimum(j, j_stop)]
    v = np.where(j < j_stop, vel, 0.0)
    rd = ref.read_encoder(x, v, SPEC)
    held = ref.mt_velocity(rd, SPEC)
    capped = ref.mt_velocity(rd, SPEC, stale_bound=True)
    last = held.v[-1]
    assert abs(last - vel) < vel / 10
    late = np.arange(K) > 60
    assert np.all(held.v[late] == last)
    assert np.all(np.abs(capped.v[late]) <= R / (capped.open_ticks[late] * CLK) + 1e-18)
    assert np.all(np.diff(capped.v[late]) < 0) and capped.v[-1] < vel / 10
    # no publication while stopped: dv is held (it may differ from the uncapped run, being
    # measured against the capped value visible before each publication)
    assert not capped.published[late].any() and np.all(capped.dv[late] == capped.dv[-1])


def test_lae_constant_acceleration_converges():
    spec = encoder_spec(resolution=1e-12)
    K, acc = 1500, 1.3
    t = np.arange(K) * spec.Ts
    counts = np.floor(acc * t**2 / 2 / spec.resolution)
    wb = 2 * np.pi * 50
    a_e, x1, x2 = ref.lae(counts, wb**2, 2 * wb, spec)
    assert a_e[0] == 0 and x1[0] == 0 and x2[0] == 0
    assert np.all(np.abs(a_e[-200:] - acc) < 1e-4 * acc)
    # velocity state lags by KD2/KD1 in steady state (as in the continuous loop)
    assert np.allclose(x2[-200:], acc * (t[-200:] - 2 * wb / wb**2), rtol=0, atol=1e-6)
    # the update rule, checked once
    k = 700
    assert np.isclose(x1[k + 1], x1[k] + spec.Ts * x2[k] + spec.Ts**2 / 2 * a_e[k], rtol=1e-14)
    assert np.isclose(x2[k + 1], x2[k] + spec.Ts * a_e[k], rtol=1e-14)


def test_combined_rule_and_hysteresis():
    v = np.array([0.0005, 0.01, 0.01, -0.01, 0.00121, 0.0013])
    dv = np.array([0.1, 0.001, 0.0001, -0.002, 0.001, 0.001])
    a_nd, a_lae = np.full(6, 1.0), np.full(6, 2.0)
    a, use = ref.combined(v, dv, a_nd, a_lae, vmin=0.0012, C=0.05)
    assert list(use) == [True, False, True, False, False, False]
    assert np.array_equal(a, np.where(use, a_lae, a_nd))
    a0, use0 = ref.combined(v, dv, a_nd, a_lae, 0.0012, 0.05, hysteresis=0.0)
    assert np.array_equal(use0, use)
    _, useh = ref.combined(v, dv, a_nd, a_lae, 0.0012, 0.05, hysteresis=0.1)
    # here every LAE -> ND step clears the widened thresholds, so nothing changes ...
    assert list(useh) == [True, False, True, False, False, False]
    _, useh = ref.combined(v[[0, 4, 5, 1]], dv[[0, 4, 5, 1]], a_nd[:4], a_lae[:4], 0.0012, 0.05,
                           hysteresis=0.1)
    # ... but 0.00121 and 0.0013 lie below vmin*1.1 = 0.00132: the LAE is held until 0.01
    assert list(useh) == [True, True, True, False]


def test_open_loop_chains_the_stages():
    K = 40
    x, v = constant_velocity(K, 0.003)
    wb = 2 * np.pi * 50
    out = ref.open_loop(x, v, SPEC, wb**2, 2 * wb, 0.0012, 0.05)
    keys = {"counts", "v_mt", "dv", "published", "window_ticks", "pulses", "a_nd", "a_lae",
            "a_combined", "use_lae"}
    assert set(out) == keys and all(len(out[k]) == K for k in keys)
    rd = ref.read_encoder(x, v, SPEC)
    mt = ref.mt_velocity(rd, SPEC)
    assert np.array_equal(out["v_mt"], mt.v)
    assert np.array_equal(out["a_lae"], ref.lae(rd.counts, wb**2, 2 * wb, SPEC)[0])
    assert np.array_equal(out["a_combined"],
                          np.where(out["use_lae"], out["a_lae"], out["a_nd"]))


def test_offset_shifts_counts():
    x, v = constant_velocity(10, 0.001)
    rd0 = ref.read_encoder(x, v, SPEC)
    rd1 = ref.read_encoder(x, v, SPEC, offset=R)
    assert np.array_equal(rd1.counts, rd0.counts + 1)
    assert np.array_equal(rd1.edge_count, rd0.edge_count + 1)


def test_bad_motion_length_raises():
    with pytest.raises(ValueError, match="substeps"):
        ref.find_edges(np.zeros(12), np.zeros(12), SPEC)
