"""The hard quantiser's fast path (tick-level search, pieces only where an edge can be) and the
compiled loop of ``lae-tune bench`` against the general path and the NumPy reference."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles, reference
from lae_jax.encoder import quantizer as qz
from lae_jax.encoder.edges import period_readings, read_encoder, substep_times
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.pipeline import open_loop_batch

SPECS = {
    "paper": encoder_spec(),
    "other": encoder_spec(resolution=1e-6, Ts=1e-3, clock_period=0.5e-6, substeps=8),
}


def _turning_periods(rng, n, S):
    """Periods in counts that turn near count boundaries: the hull test's uncertain cases."""
    p0 = rng.integers(-5, 5, n)[:, None] + rng.uniform(0.6, 1.0, (n, 1))
    u = np.linspace(0.0, 1.0, S + 1)[None]
    turn = rng.uniform(0.0, 1.0, (n, 1))
    depth = rng.uniform(0.01, 0.8, (n, 1)) * rng.choice([-1.0, 1.0], (n, 1))
    p = p0 + depth * (1.0 - ((u - turn) / np.maximum(turn, 1 - turn)) ** 2)  # a parabola per period
    m = np.gradient(p, axis=1)
    return p, m


@pytest.mark.parametrize("name", ["paper", pytest.param("other", marks=pytest.mark.slow)])  # 5-10 s each
def test_hard_fast_path_equals_bisection_path(name):
    """Counts, edges and latched ticks of the fast path equal ``floor`` of the 44-step bisection."""
    spec = SPECS[name]
    rng = np.random.default_rng(3)
    p, m = _turning_periods(rng, 4000, spec.substeps)
    # plus fast monotone periods with several edges per sub-step
    speed = rng.uniform(-4.0, 4.0, (2000, 1))
    p = np.concatenate([p, rng.uniform(0, 1, (2000, 1)) + speed * np.arange(spec.substeps + 1)[None]])
    m = np.concatenate([m, np.broadcast_to(speed, (2000, spec.substeps + 1))])
    hard = period_readings(jnp.asarray(p), jnp.asarray(m), spec, qz.Quantizer())
    ste = period_readings(jnp.asarray(p), jnp.asarray(m), spec, qz.quantizer("ste"))  # value: floor
    assert 0.2 < float(jnp.mean(hard.has_edge)) < 1.0  # both kinds of period are there
    for field in ("counts", "has_edge", "edge_tick", "edge_count"):
        np.testing.assert_array_equal(np.asarray(getattr(hard, field)), np.asarray(getattr(ste, field)), err_msg=field)


@pytest.mark.slow  # 12 s each (the NumPy reader, sample by sample): in the slow run
@pytest.mark.parametrize("name", sorted(SPECS))
def test_fast_path_matches_reference_readings(name):
    spec = SPECS[name]
    K = 300
    t = substep_times(K, spec)
    fam = profiles.random_family(jax.random.PRNGKey(7), 6, t)
    for b in range(6):
        got = read_encoder(fam.x[:, b], fam.v[:, b], spec)
        want = reference.read_encoder(np.asarray(fam.x[:, b]), np.asarray(fam.v[:, b]), spec)
        np.testing.assert_array_equal(np.asarray(got.counts), want.counts)
        np.testing.assert_array_equal(np.asarray(got.has_edge), want.has_edge)
        np.testing.assert_array_equal(np.asarray(got.edge_tick), want.edge_tick)
        np.testing.assert_array_equal(np.asarray(got.edge_count), want.edge_count)


@pytest.mark.slow  # numba compiles the bench's yardstick for 10-15 s: in the slow run
@pytest.mark.parametrize("name", sorted(SPECS))
def test_compiled_loop_equals_jax_pipeline(name):
    """The yardstick of ``lae-tune bench`` computes what the kernels compute."""
    from tuning.perf import compiled
    from tuning.perf.bench import check_compiled

    assert compiled.available()  # numba is in the test extra
    spec = SPECS[name]
    t = substep_times(400, spec)
    fam = profiles.random_family(jax.random.PRNGKey(1), 8, t)
    gains, switch = lae_gains(50.0, 0.707, spec.Ts), SwitchParams(jnp.asarray(0.0012), jnp.asarray(0.05))
    x, v = np.asarray(fam.x).T.copy(), np.asarray(fam.v).T.copy()
    args = (spec, float(gains.KD1), float(gains.KD2), 0.0012, 0.05)
    agreement = check_compiled(fam, x, v, args, gains, switch)
    assert agreement["periods"] == 8 * 400 and set(agreement["differing"].values()) == {0}
    # and it really is the chain: its combined output follows the JAX one sample by sample
    ref = open_loop_batch(fam.x, fam.v, spec, gains, switch)
    loop = compiled.open_loop(x, v, *args, threads=1)
    np.testing.assert_allclose(loop.a_combined, np.asarray(ref.combined.a).T, rtol=1e-12, atol=1e-9)
    assert np.sum(loop.has_edge) > 100


def test_compiled_loop_refuses_bad_shapes():
    from tuning.perf import compiled

    with pytest.raises(ValueError, match=r"\[B, K\*substeps \+ 1\]"):
        compiled.open_loop(np.zeros((2, 12)), np.zeros((2, 12)), encoder_spec(), 1.0, 1.0, 1e-3, 0.05)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_batch_reader_equals_vmapped_reader_and_refuses_bad_shapes():
    from lae_jax.encoder.edges import read_encoder_batch

    spec = SPECS["other"]
    t = substep_times(200, spec)
    fam = profiles.random_family(jax.random.PRNGKey(11), 5, t)
    batch = read_encoder_batch(fam.x, fam.v, spec, offset=0.3e-6)
    one = jax.vmap(lambda x, v: read_encoder(x, v, spec, offset=0.3e-6), in_axes=1, out_axes=1)(fam.x, fam.v)
    for field in ("counts", "has_edge", "edge_tick", "edge_count"):
        np.testing.assert_array_equal(np.asarray(getattr(batch, field)), np.asarray(getattr(one, field)), err_msg=field)
    with pytest.raises(ValueError, match=r"\[K\*substeps \+ 1, B\]"):
        read_encoder_batch(fam.x[:, 0], fam.v[:, 0], spec)
    with pytest.raises(ValueError, match="K\\*substeps \\+ 1"):
        read_encoder_batch(fam.x[:-1], fam.v[:-1], spec)
    bad = fam.x.at[3, 1].set(jnp.nan)
    with pytest.raises(ValueError, match="x"):
        read_encoder_batch(bad, fam.v, spec)
