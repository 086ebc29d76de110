import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import random_motion
from lae_jax.encoder.edges import read_encoder
from lae_jax.estimators.gains import lae_gains
from lae_jax.peers.lae_edge import lae_edge
from lae_jax.peers.lae_edge_blend import RULE, BlendRule, blend_params, lae_edge_blend
from lae_jax.reference import lae_edge as ref


def _params(spec, **rule):
    return blend_params(lae_gains(130.0, 0.35, spec.Ts), spec.Ts, RULE._replace(**rule))


@pytest.mark.parametrize("seed", [60, 61])
def test_matches_numpy_reference(seed, spec):
    m = random_motion(seed, 600, spec)
    r = read_encoder(m.x, m.v, spec, offset=0.23e-6)
    p = _params(spec)
    got = lae_edge_blend(r, p, spec)
    a, v, w = ref.lae_edge_blend(r, (float(p.fast.KD1), float(p.fast.KD2)), (float(p.slow.KD1), float(p.slow.KD2)),
                                 p.speed_scale, p.floor, p.smoothing, spec)
    assert 0.0 < w.mean() < 1.0, "the motion must exercise both ends of the blend"
    np.testing.assert_allclose(np.asarray(got.a), a, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(got.v), v, atol=1e-9 * np.abs(v).max())


def test_limits_are_the_two_lae(spec):
    """A huge noise level keeps the slow LAE, a tiny one with no smoothing lag the fast one."""
    m = random_motion(62, 500, spec)
    r = read_encoder(m.x, m.v, spec, offset=0.05e-6)
    slow = lae_edge(r, lae_gains(RULE.slow_wb_hz, RULE.slow_zeta, spec.Ts), spec).a
    fast = lae_edge(r, lae_gains(130.0, 0.35, spec.Ts), spec).a
    np.testing.assert_allclose(lae_edge_blend(r, _params(spec, floor=1e9), spec).a, slow, rtol=0, atol=1e-12)
    tight = lae_edge_blend(r, _params(spec, floor=1e-12, speed_scale=1e-12, smoothing=1.0), spec).a
    moving = np.abs(np.asarray(fast - slow)) > 1e-6
    np.testing.assert_allclose(np.asarray(tight)[moving], np.asarray(fast)[moving], rtol=0, atol=1e-9)


@pytest.mark.parametrize("bad, match", [(dict(speed_scale=0.0), "speed_scale"), (dict(floor=float("nan")), "floor"),
                                        (dict(smoothing=1.5), "smoothing"), (dict(slow_zeta=-1.0), "zeta")])
def test_bad_rule_is_refused(spec, bad, match):
    with pytest.raises(ValueError, match=match):
        blend_params(lae_gains(100.0, 0.5, spec.Ts), spec.Ts, BlendRule(**{**RULE._asdict(), **bad}))


def test_float32_gradient_and_no_recompile(spec):
    m = random_motion(63, 400, spec, vmax=0.05)
    r64 = read_encoder(m.x, m.v, spec)
    p = _params(spec)
    a64 = np.asarray(lae_edge_blend(r64, p, spec).a)
    with jax.enable_x64(False):
        r32 = jax.tree_util.tree_map(lambda z: jnp.asarray(np.asarray(z), jnp.float32) if np.asarray(z).dtype != bool
                                     else jnp.asarray(z), r64)
        out = lae_edge_blend(r32, jax.tree_util.tree_map(jnp.float32, p), spec)
        assert out.a.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(out.a) - a64)) < 1e-3 * np.abs(a64).max()
    before = lae_edge_blend._cache_size()
    lae_edge_blend(r64, _params(spec, speed_scale=0.5), spec)
    assert lae_edge_blend._cache_size() == before

    # the tuned fast gains reach the output: the gradient in KD1 against a central difference
    def loss(kd1):
        return jnp.mean(lae_edge_blend(r64, p._replace(fast=p.fast._replace(KD1=kd1)), spec).a[50:] ** 2)

    kd1, h = float(p.fast.KD1), 1e-4 * float(p.fast.KD1)
    fd = (loss(kd1 + h) - loss(kd1 - h)) / (2 * h)
    np.testing.assert_allclose(jax.grad(loss)(kd1), fd, rtol=1e-4)
