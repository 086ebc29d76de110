import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.buckets import call_bucketed, pad_batch
from lae_jax.encoder.edges import substep_times

es = importlib.import_module("lae_jax.estimation_set")  # the package exports a function of this name


def test_padding_is_dropped_and_the_kept_entries_are_the_unpadded_call():
    sizes = []

    @jax.jit
    def fn(x, s):
        sizes.append(x.shape[1])
        return jnp.cumsum(x, axis=0) * s

    x = jnp.arange(12.0).reshape(4, 3)
    got = call_bucketed(fn, (x, 2.0), (1, None), out_axis=1, bucket=8)
    assert got.shape == (4, 3) and sizes == [8]
    np.testing.assert_array_equal(got, jnp.cumsum(x, axis=0) * 2.0)
    np.testing.assert_array_equal(pad_batch(x, 2, 1)[:, 3:], jnp.repeat(x[:, -1:], 2, axis=1))
    assert pad_batch(x, 0, 1) is x


def test_inside_a_trace_the_function_runs_as_it_is():
    shapes = []

    def fn(x):
        shapes.append(x.shape)
        return 2 * x

    out = jax.jit(lambda x: call_bucketed(fn, (x,), (0,), bucket=8))(jnp.ones(3))
    assert out.shape == (3,) and shapes == [(3,)]


def test_batched_arguments_must_share_a_size():
    with pytest.raises(ValueError, match="share one batch size"):
        call_bucketed(lambda a, b: a, (jnp.ones(3), jnp.ones(4)), (0, 0))


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_one_compiled_reader_and_profile_program_serve_every_size(spec):
    """Sets of 3 and 5 profiles (one bucket) compile the reader and the profiles once, and each
    profile is the one its key gives in any batch."""
    key = jax.random.PRNGKey(11)
    es.estimation_set(key, 3, 200, spec)
    reader, family = es._read_jit._cache_size(), profiles._profiles_jit._cache_size()
    five = es.estimation_set(key, 5, 200, spec)
    assert es._read_jit._cache_size() == reader and profiles._profiles_jit._cache_size() == family
    k_prof, _ = es._phases(key, 5, spec.resolution)
    t = substep_times(200, spec)
    alone = profiles.random_profile(jax.random.split(k_prof, 5)[4], t, 0.1)
    np.testing.assert_allclose(five.path_x[:, 4], alone.x, rtol=0, atol=1e-15)
