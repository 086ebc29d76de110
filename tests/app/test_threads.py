"""Independent programs a thread each: the same answers, in order, as one after another."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tuning.optim.threads import thread_count, thread_map


def test_thread_map_keeps_the_order_and_the_values_of_a_plain_loop():
    step = jax.jit(lambda x: jnp.cumsum(jnp.sin(x)))
    items = [jnp.linspace(0.0, k, 50) for k in range(7)]
    want = [np.asarray(step(x)) for x in items]
    for workers in (1, 2, 3):
        got = thread_map(lambda x: np.asarray(step(x)), items, workers)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
    assert thread_map(step, [], 2) == []


def test_thread_map_raises_what_a_call_raised():
    def fail(x):
        if x == 2:
            raise ValueError("item 2 is bad")
        return x

    with pytest.raises(ValueError, match="item 2 is bad"):
        thread_map(fail, range(4), 2)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_thread_count_is_named(bad):
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        thread_count(bad)
    assert thread_count(None) >= 1 and thread_count(3) == 3
