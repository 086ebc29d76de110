import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import ramp, random_motion, sine_motion
from lae_jax import reference
from lae_jax.encoder.edges import edges_per_substep, find_edge_ticks, find_edges, read_encoder, substep_times
from lae_jax.encoder.quantizer import quantizer


def _all_edges(edges):
    valid = np.asarray(edges.valid)
    return np.asarray(edges.time)[valid], np.asarray(edges.count_after)[valid]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edge_times_match_fine_grid_reference(seed, spec):
    m = random_motion(seed, 150, spec)
    offset = 0.37e-6 * (seed + 1) % spec.resolution  # an encoder phase that avoids exact ties
    times, counts = _all_edges(find_edges(m.x, m.v, spec, offset=offset, max_edges=64))
    ref_t, ref_n = reference.find_edges(np.asarray(m.x), np.asarray(m.v), spec, offset=offset)
    assert times.size == ref_t.size > 100
    order = np.argsort(times, kind="stable")
    np.testing.assert_allclose(times[order], ref_t, atol=1e-11)
    np.testing.assert_array_equal(counts[order], ref_n)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edge_ticks_are_the_fine_grid_edges_latched(seed, spec):
    # the tick-level search latches every edge at floor(t_e/dt) + 1 of the oracle's edge times
    m = random_motion(seed, 150, spec)
    offset = 0.37e-6 * (seed + 1) % spec.resolution
    edges = find_edge_ticks(m.x, m.v, spec, offset=offset, max_edges=64)
    valid = np.asarray(edges.valid)
    ticks, counts = np.asarray(edges.tick)[valid], np.asarray(edges.count_after)[valid]
    ref_t, ref_n = reference.find_edges(np.asarray(m.x), np.asarray(m.v), spec, offset=offset)
    assert ticks.size == ref_t.size > 100
    order = np.argsort(ticks, kind="stable")
    np.testing.assert_array_equal(ticks[order], np.floor(ref_t / spec.clock_period) + 1)
    np.testing.assert_array_equal(counts[order], ref_n)
    n_edges = np.asarray(find_edges(m.x, m.v, spec, offset=offset, max_edges=64).n_edges)
    np.testing.assert_array_equal(np.asarray(edges.n_edges), n_edges)
    np.testing.assert_array_equal(np.asarray(edges_per_substep(m.x, m.v, spec, offset)), n_edges)


@pytest.mark.parametrize("seed", [3, 4, 5, 6])
def test_readings_match_reference(seed, spec):
    m = random_motion(seed, 200, spec)
    offset = 0.11e-6 * seed
    got = read_encoder(m.x, m.v, spec, offset=offset)
    want = reference.read_encoder(np.asarray(m.x), np.asarray(m.v), spec, offset=offset)
    assert np.asarray(want.has_edge).sum() > 20
    for name in got._fields:
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), err_msg=name)


def test_several_edges_per_substep_at_speed(spec):
    x, v = ramp(0.24, 5, spec, x0=0.123e-6)
    edges = find_edges(x, v, spec, max_edges=32)
    per_substep = 0.24 * spec.substep_period / spec.resolution  # 19.2 counts per 40 us
    assert set(np.asarray(edges.n_edges).tolist()) <= {19, 20}
    assert np.asarray(edges.n_edges).mean() == pytest.approx(per_substep, rel=0.01)
    times, counts = _all_edges(edges)
    np.testing.assert_allclose(np.diff(np.sort(times)), spec.resolution / 0.24, rtol=1e-7)
    np.testing.assert_array_equal(np.diff(counts[np.argsort(times)]), 1)


def test_reversal_inside_one_substep_gives_two_edges(spec):
    # apex 0.1 count above a boundary in the middle of sub-step 2: the mover crosses the boundary
    # up and back down inside that sub-step while both its end points read the same count
    R, h = spec.resolution, spec.substep_period
    t = substep_times(1, spec)
    tc, acc = 2.5 * h, 500.0
    apex = 100 * R + 0.1 * R
    x = apex - 0.5 * acc * (t - tc) ** 2
    v = -acc * (t - tc)
    assert np.floor(float(x[2]) / R) == np.floor(float(x[3]) / R) == 99
    edges = find_edges(x, v, spec)
    assert int(edges.n_edges[2]) == 2
    ticks = find_edge_ticks(x, v, spec)  # both crossings, each in its own clock tick
    assert int(ticks.n_edges[2]) == 2
    np.testing.assert_array_equal(np.asarray(ticks.tick)[2, :2], np.floor(np.asarray(edges.time)[2, :2] / spec.clock_period) + 1)
    times = np.asarray(edges.time)[2, :2]
    dt = np.sqrt(2 * 0.1 * R / acc)
    # Hermite interpolation of a parabola is exact, so the times are the analytic ones.
    np.testing.assert_allclose(times, [tc - dt, tc + dt], atol=1e-12)
    np.testing.assert_array_equal(np.asarray(edges.count_after)[2, :2], [100, 99])


def test_latched_tick_is_next_clock_tick(spec):
    speed = 0.0123
    x, v = ramp(speed, 40, spec, x0=0.2e-6)
    r = read_encoder(x, v, spec)
    t_edges = (np.arange(1, 2000) * spec.resolution - 0.2e-6) / speed
    period = np.floor(t_edges / spec.Ts).astype(int)
    for k in range(40):
        first = t_edges[period == k].min()
        want = np.floor(first / spec.clock_period) + 1 - k * spec.ticks_per_period
        assert float(r.edge_tick[k]) == want
        assert 1 <= want <= spec.ticks_per_period


def test_no_motion_no_edges_and_noise_makes_an_edge_chatter(spec):
    K = 200
    t = substep_times(K, spec)
    x = jnp.full_like(t, 500 * spec.resolution + 1e-12)  # resting just past an edge
    v = jnp.zeros_like(t)
    quiet = read_encoder(x, v, spec)
    assert not bool(quiet.has_edge.any())
    noisy = read_encoder(x, v, spec, noise_std=0.02 * spec.resolution, key=jax.random.PRNGKey(0))
    counts = np.asarray(noisy.counts)
    assert set(np.unique(counts)) == {499, 500}
    assert np.asarray(noisy.has_edge).mean() > 0.5


def test_float32_readings_agree_with_float64(spec):
    m = random_motion(7, 200, spec, vmax=0.05)
    r64 = read_encoder(m.x, m.v, spec)
    with jax.enable_x64(False):
        x32, v32 = jnp.asarray(np.asarray(m.x), jnp.float32), jnp.asarray(np.asarray(m.v), jnp.float32)
        r32 = read_encoder(x32, v32, spec)
        assert r32.counts.dtype == jnp.float32 and r32.edge_tick.dtype == jnp.float32
    # float32 keeps ~1e-3 count at these positions: a count or an edge may move at a tie only
    assert np.mean(np.asarray(r32.counts) == np.asarray(r64.counts)) > 0.99
    assert np.mean(np.abs(np.asarray(r32.edge_tick) - np.asarray(r64.edge_tick)) <= 1) > 0.98


def _shifted_ramp_readings(tau, spec, kind):
    t = substep_times(30, spec)
    speed = 0.0021
    x = speed * (t - tau) + 0.3e-6
    v = jnp.full_like(t, speed)
    return read_encoder(x, v, spec, quantizer=quantizer(kind, 0.3))


def test_edge_tick_gradient_ste_is_implicit_derivative(spec):
    # shifting the motion later by tau delays every edge by tau: d tick / d tau = 1/clock_period
    g = jax.grad(lambda tau: jnp.sum(_shifted_ramp_readings(tau, spec, "ste").edge_tick))(3e-6)
    n_edges = int(_shifted_ramp_readings(3e-6, spec, "hard").has_edge.sum())
    assert float(g) == pytest.approx(n_edges / spec.clock_period, rel=1e-6)


def test_smooth_surrogate_gradients_match_finite_differences(spec):
    def loss(tau, offset):
        t = substep_times(30, spec)
        x = 0.0021 * (t - tau) + 0.3e-6 + 0.05 * jnp.sin(40 * t) * 1e-5
        v = jnp.full_like(t, 0.0021) + 0.05 * 40 * jnp.cos(40 * t) * 1e-5
        r = read_encoder(x, v, spec, offset=offset, quantizer=quantizer("smooth", 0.3))
        return jnp.sum(r.edge_tick * jnp.arange(30)) + jnp.sum(r.counts ** 2)

    args = (3.3e-6, 0.17e-6)
    grads = jax.grad(loss, argnums=(0, 1))(*args)
    for i, h in enumerate((1e-10, 1e-13)):  # both move edges by ~1e-4 tick
        up = list(args)
        dn = list(args)
        up[i] += h
        dn[i] -= h
        fd = (loss(*up) - loss(*dn)) / (2 * h)
        assert float(grads[i]) == pytest.approx(float(fd), rel=1e-4)


def test_count_gradient_through_ste(spec):
    m = sine_motion(1.0, 50, spec)
    g = jax.grad(lambda off: jnp.sum(read_encoder(m.x, m.v, spec, offset=off, quantizer=quantizer("ste")).counts))(0.0)
    assert float(g) == pytest.approx(50 / spec.resolution)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda t: (t.at[3].set(jnp.nan), jnp.zeros_like(t)), "x must be finite"),
        (lambda t: (t, jnp.zeros_like(t).at[0].set(jnp.inf)), "v must be finite"),
        (lambda t: (t[:-1], jnp.zeros_like(t[:-1])), "K\\*substeps \\+ 1"),
        (lambda t: (t, jnp.zeros_like(t)[:-2]), "equal length"),
        (lambda t: (jnp.stack([t, t], 1), jnp.stack([t, t], 1)), "1-D"),
    ],
)
def test_bad_motion_raises(make, match, spec):
    x, v = make(substep_times(5, spec) * 1e-3)
    with pytest.raises(ValueError, match=match):
        read_encoder(x, v, spec)


def test_noise_needs_key_and_nonnegative_std(spec):
    x, v = ramp(0.01, 5, spec)
    with pytest.raises(ValueError, match="PRNG key"):
        read_encoder(x, v, spec, noise_std=1e-8)
    with pytest.raises(ValueError, match="noise_std"):
        read_encoder(x, v, spec, noise_std=-1.0, key=jax.random.PRNGKey(0))


@pytest.mark.parametrize("finder", [find_edges, find_edge_ticks])
def test_strings_for_positions_are_refused_by_name(finder, spec):
    import warnings

    zeros = [0.0] * (spec.substeps + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no dtype-name deprecation from JAX on the way
        for bad in ("abc", ["a"] * (spec.substeps + 1)):
            with pytest.raises(ValueError, match="x and v must be arrays of numbers, got dtype <U"):
                finder(bad, zeros, spec)


def test_too_many_edges_for_slots_raises(spec):
    x, v = ramp(0.24, 2, spec)
    with pytest.raises(ValueError, match="max_edges"):
        find_edges(x, v, spec, max_edges=8)
