import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import random_motion, sine_motion
from lae_jax.encoder.edges import read_encoder
from lae_jax.estimators.paper import lae
from lae_jax.estimators.gains import lae_gains
from lae_jax.peers.lae_edge import lae_edge
from lae_jax.reference import lae_edge as ref


@pytest.mark.parametrize("seed", [50, 51])
def test_matches_numpy_reference(seed, spec):
    m = random_motion(seed, 500, spec)
    r = read_encoder(m.x, m.v, spec, offset=0.17e-6)
    g = lae_gains(120.0, 0.7, spec.Ts)
    got = lae_edge(r, g, spec)
    a, v = ref.lae_edge(r, float(g.KD1), float(g.KD2), spec)
    scale = np.abs(a).max()
    np.testing.assert_allclose(np.asarray(got.a), a, atol=1e-9 * scale)
    np.testing.assert_allclose(np.asarray(got.v), v, atol=1e-9 * np.abs(v).max())


def test_beats_the_plain_lae_where_the_staircase_hurts(spec):
    """At a wide bandwidth the plain LAE follows the counts; the interpolated position does not."""
    m = sine_motion(1.0, 2500, spec)
    r = read_encoder(m.x, m.v, spec, offset=0.1e-6)
    a_true = np.asarray(m.a[: 2500 * spec.substeps : spec.substeps])[125:]
    g = lae_gains(150.0, 0.707, spec.Ts)
    err_edge = np.sqrt(np.mean((np.asarray(lae_edge(r, g, spec).a)[125:] - a_true) ** 2))
    err_lae = np.sqrt(np.mean((np.asarray(lae(r.counts, g, spec).a)[125:] - a_true) ** 2))
    assert err_edge < 0.5 * err_lae, (err_edge, err_lae)


def test_float32_and_no_recompile(spec):
    m = random_motion(52, 400, spec, vmax=0.05)
    r64 = read_encoder(m.x, m.v, spec)
    g = lae_gains(100.0, 0.7, spec.Ts)
    a64 = np.asarray(lae_edge(r64, g, spec).a)
    with jax.enable_x64(False):
        r32 = jax.tree_util.tree_map(lambda z: jnp.asarray(np.asarray(z), jnp.float32) if np.asarray(z).dtype != bool else jnp.asarray(z), r64)
        out = lae_edge(r32, jax.tree_util.tree_map(jnp.float32, g), spec)
        assert out.a.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(out.a) - a64)) < 1e-3 * np.abs(a64).max()
    before = lae_edge._cache_size()
    lae_edge(r64, lae_gains(60.0, 1.0, spec.Ts), spec)
    assert lae_edge._cache_size() == before
