"""Time-stamping peer (Merry et al. 2010): LS polynomial through the latest latched edges."""
import importlib
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import encoder_spec
from lae_jax.peers.timestamp import EdgeStream, edge_stream, timestamp, timestamp_params
from lae_jax.reference import core as ref_core

jax.config.update("jax_enable_x64", True)

# The modules themselves, even if a package re-exports a function of the same name.
ts_mod = importlib.import_module("lae_jax.peers.timestamp")
ref_ts = importlib.import_module("lae_jax.reference.timestamp")

SPEC = encoder_spec()
SKIP = 125  # the first 50 ms, left out of every metric (docs/design.md section 4)
OFFSET = 0.21e-6


def _motion(seed, K, spec=SPEC, vmax=0.05, dtype=None):
    return profiles.random_profile(jax.random.PRNGKey(seed), substep_times(K, spec, dtype), vmax=vmax)


def _stream(m, spec=SPEC, max_per_period=64):
    return edge_stream(m.x, m.v, spec, offset=OFFSET, max_per_period=max_per_period)


def _float32(stream):
    return EdgeStream(stream.tick.astype(jnp.float32), stream.boundary.astype(jnp.float32),
                      stream.valid, stream.n_edges)


K = 400  # one length (and 64 slots) for most tests: the stream and kernel compile once


@cache
def _cached(seed):
    m = _motion(seed, K)
    return m, _stream(m)


@pytest.fixture(scope="module")
def motion_400():
    return _cached(1)


def test_stream_lists_every_latched_edge_of_the_oracle(motion_400):
    m, s = motion_400
    times, after = ref_core.find_edges(m.x, m.v, SPEC, offset=OFFSET)
    N = SPEC.ticks_per_period
    latch = np.floor(times / SPEC.clock_period) + 1
    before = np.concatenate([[np.floor((float(m.x[0]) + OFFSET) / SPEC.resolution)], after[:-1]])
    keep = latch <= 400 * N
    valid = np.asarray(s.valid)
    rows = np.nonzero(valid)[0]
    got_latch = rows * N + np.asarray(s.tick)[valid]
    np.testing.assert_array_equal(got_latch, latch[keep])
    np.testing.assert_array_equal(np.asarray(s.boundary)[valid], np.maximum(before, after)[keep])
    np.testing.assert_array_equal(np.asarray(s.n_edges), valid.sum(axis=1))
    assert np.all(np.asarray(s.tick)[valid] >= 1) and np.all(np.asarray(s.tick)[valid] <= N)
    assert np.all(np.diff(got_latch) >= 0)


@pytest.mark.parametrize("seed, kw", [
    (1, {}),
    (2, {"n_edges": 6, "order": 3, "skip": 3}),
    (3, {"n_edges": 5, "order": 1, "skip": 2}),
    (4, {"n_edges": 16, "order": 2, "skip": 8}),
])
def test_kernel_matches_numpy_reference(seed, kw, motion_400):
    m, s = _cached(seed)
    got = timestamp(s, SPEC, **kw)
    a, v = ref_ts.timestamp(m.x, m.v, SPEC, offset=OFFSET, **kw)
    assert np.count_nonzero(v) > 300
    # measured: <= 7e-11 of the peak for a, <= 3e-12 for v
    np.testing.assert_allclose(np.asarray(got.v), v, rtol=0, atol=1e-9 * np.abs(v).max())
    if kw.get("order", 2) >= 2:
        np.testing.assert_allclose(np.asarray(got.a), a, rtol=0, atol=1e-9 * np.abs(a).max())
    else:
        assert np.all(np.asarray(got.a) == 0) and np.all(a == 0)


def test_output_is_causal(motion_400):
    _, s = motion_400
    k = 200
    later = lambda f, fill: f.at[k:].set(fill)
    changed = EdgeStream(later(s.tick, 7.0), later(s.boundary, 123.0), later(s.valid, True), s.n_edges)
    a0, a1 = timestamp(s, SPEC).a, timestamp(changed, SPEC).a
    np.testing.assert_array_equal(np.asarray(a0)[: k + 1], np.asarray(a1)[: k + 1])
    assert not np.allclose(np.asarray(a0)[k + 1:], np.asarray(a1)[k + 1:])


def test_zero_until_the_window_is_full(motion_400):
    _, s = motion_400
    out = timestamp(s, SPEC, n_edges=8, order=2, skip=3)
    seen = np.cumsum(np.asarray(s.n_edges))  # edges latched before t_{k+1}
    first = int(np.argmax(seen >= 7 * 3 + 1)) + 1
    assert np.all(np.asarray(out.v)[:first] == 0) and np.asarray(out.v)[first] != 0


@pytest.mark.parametrize("kw", [{}, {"n_edges": 16, "order": 2, "skip": 8}, {"n_edges": 6, "order": 3, "skip": 2}])
def test_float32_runs_and_stays_close_to_float64(kw):
    _, s = _cached(11)
    ref = timestamp(s, SPEC, **kw)
    with jax.numpy_dtype_promotion("strict"):  # the kernel (find_edges is not strict-clean)
        out = timestamp(_float32(s), SPEC, **kw)
    assert out.a.dtype == jnp.float32 and out.v.dtype == jnp.float32
    a32, v32 = np.asarray(out.a), np.asarray(out.v)
    assert np.all(np.isfinite(a32)) and np.all(np.isfinite(v32))
    ea = np.abs(a32 - np.asarray(ref.a)).max() / np.abs(np.asarray(ref.a)).max()
    ev = np.abs(v32 - np.asarray(ref.v)).max() / np.abs(np.asarray(ref.v)).max()
    # measured over 12 seeds and these settings: a <= 5.2e-5, v <= 2.7e-6 of the peak
    assert ea < 2e-4 and ev < 2e-5, (ea, ev)


def test_float32_stream_from_a_float32_path():
    m32 = _motion(11, K, dtype=jnp.float32)
    s32 = _stream(m32)
    assert s32.tick.dtype == jnp.float32 and s32.boundary.dtype == jnp.float32
    out = timestamp(s32, SPEC)
    assert out.a.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(out.a)))
    assert np.all(np.isfinite(np.asarray(out.v)))
    _, s = _cached(11)
    # The float32 profile is itself a slightly different path (its quadrature sum drifts by up to
    # 0.006 count in 0.16 s over 12 seeds), so edges near a tick move by a tick and, at a
    # reversal, an edge can come or go, which the extrapolation near a stop amplifies (up to the
    # peak speed in 1 of 12 seeds): compare the streams, not the estimates.  Measured on this
    # seed: no row differs in its edge count, 1.3 % of the ticks move by one.
    same = np.asarray(s.n_edges) == np.asarray(s32.n_edges)
    assert same.mean() > 0.99
    valid = np.asarray(s.valid)[same]
    dtick = np.abs(np.asarray(s.tick)[same] - np.asarray(s32.tick)[same])[valid]
    assert dtick.max() <= 2 and (dtick > 0).mean() < 0.05
    np.testing.assert_array_equal(np.asarray(s.boundary)[same][valid], np.asarray(s32.boundary)[same][valid])


def test_new_profile_does_not_recompile():
    _, s1 = _cached(21)
    a1 = timestamp(s1, SPEC).a
    kernel, stream = ts_mod.timestamp_kernel._cache_size(), ts_mod.edge_rows._cache_size()
    m2 = _motion(22, K)
    s2 = _stream(m2)
    a2 = timestamp(s2, SPEC).a
    assert ts_mod.timestamp_kernel._cache_size() == kernel and ts_mod.edge_rows._cache_size() == stream
    assert not np.allclose(np.asarray(a1), np.asarray(a2))


def test_vmap_over_streams():
    ss = [_cached(seed)[1] for seed in (1, 2)]
    batch = jax.tree_util.tree_map(lambda *f: jnp.stack(f), *ss)
    got = jax.vmap(lambda s: timestamp(s, SPEC).a)(batch)
    for i, s in enumerate(ss):
        np.testing.assert_allclose(np.asarray(got[i]), np.asarray(timestamp(s, SPEC).a), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kw", [{"n_edges": 16, "order": 1, "skip": 4}, {"n_edges": 16, "order": 2, "skip": 8}])
def test_beats_mt_velocity_at_low_speed(kw):
    """Slow sine (0.2 Hz, 0.01 m/s, 8 counts per period) around its peak speed at t = 5 s."""
    t = substep_times(K, SPEC) + 4.9  # t in [4.9, 5.06] s; metrics on [4.95, 5.06] s
    m = profiles.sine(t, amplitude=0.01, freq_hz=0.2)
    v_true = np.asarray(m.v)[:: SPEC.substeps][:-1]
    a_true = np.asarray(m.a)[:: SPEC.substeps][:-1]
    assert np.abs(a_true[SKIP:]).max() < 0.1 * 0.01 * 2 * np.pi * 0.2
    v_mt = np.asarray(mt_velocity(read_encoder(m.x, m.v, SPEC, offset=OFFSET), SPEC).v)
    s = edge_stream(m.x, m.v, SPEC, offset=OFFSET)
    v_ts = np.asarray(timestamp(s, SPEC, **kw).v)
    v_def = np.asarray(timestamp(s, SPEC).v)  # defaults (8 edges, order 2): too short a base here
    rms = lambda e: float(np.sqrt(np.mean(e[SKIP:] ** 2)))
    e_mt, e_ts, e_def = rms(v_mt - v_true), rms(v_ts - v_true), rms(v_def - v_true)
    # measured: M/T 9.1e-6 m/s; (16, 1, 4) 1.28e-6; (16, 2, 8) 1.58e-6; defaults 3.5e-5 (worse)
    assert e_ts < 0.25 * e_mt, (
        f"time-stamping {kw}: rms velocity error {e_ts:.3e} m/s, M/T {e_mt:.3e} m/s "
        f"(defaults {e_def:.3e} m/s)")


def test_order_2_recovers_constant_acceleration():
    fine = encoder_spec(resolution=1e-9)  # dense edges: position quantisation negligible
    acc, K = 0.01, 120
    t = substep_times(K, fine)
    x, v = 0.3e-9 + 0.5 * acc * t**2, acc * t
    s = edge_stream(x, v, fine, max_per_period=512)
    out = timestamp(s, fine, n_edges=32, order=2, skip=64)  # the window spans about 2 ms
    tk = np.arange(K) * fine.Ts
    late = slice(60, K)  # window full from k = 50
    err_a = np.abs(np.asarray(out.a)[late] / acc - 1).max()
    err_v = np.abs(np.asarray(out.v)[late] / (acc * tk[late]) - 1).max()
    # measured: 3.4e-3 and 2.0e-4 (the one-tick latch error is what is left)
    assert err_a < 1e-2 and err_v < 1e-3, (err_a, err_v)


@pytest.mark.parametrize("kw, match", [
    ({"order": 0}, r"order must be an integer in 1\.\.3 .*got 0"),
    ({"order": 4}, r"order must be an integer in 1\.\.3 .*got 4"),
    ({"order": 2.0}, r"order must be an integer"),
    ({"n_edges": 2, "order": 2}, r"n_edges must be an integer > order = 2 .*got n_edges = 2"),
    ({"n_edges": 1, "order": 1}, r"n_edges must be an integer > order = 1"),
    ({"skip": 0}, r"skip must be an integer >= 1, got 0"),
    ({"n_edges": 64, "skip": 65}, r"n_edges\*skip must be <= 4096 .*n_edges = 64 and skip = 65"),
])
def test_invalid_parameters_raise(kw, match, motion_400):
    _, s = motion_400
    with pytest.raises(ValueError, match=match):
        timestamp(s, SPEC, **kw)
    with pytest.raises(ValueError, match=match):
        timestamp_params(**kw)


def test_too_many_edges_per_period_raise(motion_400):
    m, s = motion_400
    most = int(np.max(np.asarray(s.n_edges)))
    with pytest.raises(ValueError, match=rf"period \d+ holds {most} edges but max_per_period = {most - 1}"):
        edge_stream(m.x, m.v, SPEC, offset=OFFSET, max_per_period=most - 1)
    with pytest.raises(ValueError, match=r"max_per_period = 2\b"):  # more than 2 in one sub-step
        edge_stream(m.x, m.v, SPEC, offset=OFFSET, max_per_period=2)
    with pytest.raises(ValueError, match=r"max_per_period must be an integer >= 1, got 0"):
        edge_stream(m.x, m.v, SPEC, max_per_period=0)


def test_a_substep_past_its_slots_is_reported_though_the_period_fits():
    """Each sub-step searches ``substep_slots(P, S)`` edges; one that holds more is an error, not a loss."""
    from lae_jax.peers.timestamp import edge_stream, substep_slots

    spec = encoder_spec()
    S, R = spec.substeps, spec.resolution
    assert substep_slots(64, S) == 16 and substep_slots(128, S) == 28 and substep_slots(4, S) == 4
    x = np.zeros(2 * S + 1)
    x[4:] = 20.5 * R  # 20 edges in sub-step 3 of period 0 (zero slopes: a monotone Hermite piece)
    v = np.zeros_like(x)
    with pytest.raises(ValueError, match="raise max_per_period"):
        edge_stream(jnp.asarray(x), jnp.asarray(v), spec, offset=0.1 * R, max_per_period=64)
    ok = edge_stream(jnp.asarray(x), jnp.asarray(v), spec, offset=0.1 * R, max_per_period=128)  # 28 per sub-step
    assert int(ok.n_edges[0]) == 20


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_fewer_substep_slots_give_the_same_stream_while_they_hold_every_edge(motion_400):
    """``edge_rows(..., Q)`` searches Q slots per sub-step: the same stream for Q >= the busiest
    sub-step's edges (what ``with_edge_slots`` picks), a reported overflow below it."""
    from lae_jax.encoder.edges import edges_per_substep
    from lae_jax.estimation_set import estimation_set, with_edge_slots

    m, full = motion_400
    need = int(jnp.max(edges_per_substep(m.x, m.v, SPEC, OFFSET)))
    assert need >= 2
    stream, most = ts_mod.edge_rows(m.x, m.v, OFFSET, SPEC, 64, need)
    for name in full._fields:
        np.testing.assert_array_equal(np.asarray(getattr(stream, name)), np.asarray(getattr(full, name)), err_msg=name)
    assert int(jnp.max(most)) <= 64
    _, most = ts_mod.edge_rows(m.x, m.v, OFFSET, SPEC, 64, need - 1)
    assert int(jnp.max(most)) > 64  # a sub-step lost an edge: reported as too many for the period
    data = estimation_set(jax.random.PRNGKey(3), 2, 300, SPEC, vmax=0.05)
    got = with_edge_slots(data, SPEC, 64).edges
    for b in range(2):
        want = edge_stream(data.path_x[:, b], data.path_v[:, b], SPEC, offset=data.offsets[b], max_per_period=64)
        for name in ("tick", "boundary", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(got, name))[..., b], np.asarray(getattr(want, name)))
