"""The search helpers' contracts, on toy objectives (quick: no loop, no encoder)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tuning.optim.gradient import gradient_tune
from tuning.optim.space import mask


def _toy(theta):
    return jnp.sum((theta - jnp.array([1.0, -0.5, 0.3, 0.0, 0.0])) ** 2)


def test_in_batches_scores_any_count_in_one_compiled_shape():
    from tuning.optim.search import batched, in_batches

    traces = []

    def one(theta):
        traces.append(1)
        return jnp.sum(theta**2)

    hard = in_batches(batched(one), batch=4)
    for n in (1, 4, 7):
        thetas = jnp.arange(5.0 * n).reshape(n, 5) / 10
        np.testing.assert_allclose(hard(thetas), np.sum(np.asarray(thetas) ** 2, axis=1), rtol=1e-12)
    assert len(traces) == 1  # one shape for 1, 4 and 7 points
    with pytest.raises(ValueError, match="batch must be >= 1"):
        in_batches(batched(one), batch=0)


def test_gradient_tune_scores_the_start_and_every_recorded_point_in_one_batched_call():
    calls = []

    def hard(thetas):
        calls.append(np.asarray(thetas).shape)
        return jax.vmap(_toy)(thetas)

    surrogate = lambda theta, temperature: _toy(theta)  # noqa: E731
    res = gradient_tune(surrogate, hard, jnp.full(5, 0.5), mask(("wb_hz",)), 6, learning_rate=0.05, record_every=2)
    assert calls == [(4, 5)]  # start, steps 2, 4 and 6
    assert [h[0] for h in res.history] == [0, 2, 4, 6]
    assert res.value == min(h[2] for h in res.history)
    with pytest.raises(ValueError, match="one value per point: 2 points gave shape"):
        gradient_tune(surrogate, lambda thetas: jnp.zeros(3), jnp.zeros(5), mask(("wb_hz",)), 1)
