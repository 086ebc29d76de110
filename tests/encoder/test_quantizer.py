import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.encoder.quantizer import apply, quantizer, smooth_floor, straight_through_floor


def test_hard_and_ste_values_are_floor():
    y = jnp.linspace(-5.3, 7.9, 1001)
    np.testing.assert_array_equal(apply(quantizer("hard"), y), np.floor(y))
    np.testing.assert_array_equal(straight_through_floor(y), np.floor(y))


def test_ste_gradient_is_one():
    g = jax.vmap(jax.grad(straight_through_floor))(jnp.linspace(-3.0, 3.0, 17))
    np.testing.assert_array_equal(g, np.ones(17))


def test_smooth_floor_is_continuous_and_tends_to_floor():
    y = jnp.linspace(-3.0, 3.0, 60001)
    for temp in (0.3, 0.1, 0.03):
        s = smooth_floor(y, temp)
        assert float(jnp.max(jnp.abs(jnp.diff(s)))) < 1e-3 / temp  # no jumps
    far = jnp.abs(y - jnp.round(y)) > 0.1
    err = jnp.abs(smooth_floor(y, 0.01) - jnp.floor(y))
    assert float(jnp.max(jnp.where(far, err, 0.0))) < 1e-4


def test_smooth_floor_gradient_matches_finite_differences():
    f = lambda y: smooth_floor(y, 0.2)  # noqa: E731
    for y0 in (-1.31, 0.02, 0.47, 2.97):
        h = 1e-6
        fd = (f(y0 + h) - f(y0 - h)) / (2 * h)
        assert float(jax.grad(f)(y0)) == pytest.approx(float(fd), rel=1e-6)


def test_smooth_floor_is_monotone():
    y = jnp.linspace(-2.0, 2.0, 4001)
    assert bool(jnp.all(jnp.diff(smooth_floor(y, 0.25)) >= 0))


def test_bad_quantizer_raises():
    with pytest.raises(ValueError, match="quantizer kind"):
        quantizer("round")
    with pytest.raises(ValueError, match="temperature"):
        quantizer("smooth", 0.0)
