import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import random_motion
from lae_jax import reference
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.estimators.paper import combined, lae, nd
from lae_jax.estimators.gains import lae_gains
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import SwitchParams, encoder_spec


def _readings(seed, spec, K=400):
    m = random_motion(seed, K, spec)
    r = read_encoder(m.x, m.v, spec, offset=0.33e-6)
    return m, r, mt_velocity(r, spec)


@pytest.mark.parametrize("wb_hz, zeta", [(50.0, 0.707), (150.0, 0.707), (20.0, 1.0), (90.0, 1.7)])
def test_lae_matches_literal_reference(wb_hz, zeta, spec):
    _, r, _ = _readings(20, spec)
    g = lae_gains(wb_hz, zeta, spec.Ts)
    got = lae(r.counts, g, spec)
    a, x1, x2 = reference.lae(np.asarray(r.counts), float(g.KD1), float(g.KD2), spec)
    scale = np.abs(a).max()
    np.testing.assert_allclose(np.asarray(got.a), a, atol=1e-9 * scale)
    np.testing.assert_allclose(np.asarray(got.x), x1, atol=1e-15, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(got.v), x2, atol=1e-12 * np.abs(x2).max())


def test_lae_tracks_constant_acceleration_exactly(spec):
    """With negligible quantisation the LAE is a type-2 loop: zero steady-state error on a ramp in v."""
    fine = encoder_spec(resolution=1e-12)
    K = 2000
    t = np.arange(K) * fine.Ts
    acc = 0.37
    counts = jnp.asarray(np.floor(0.5 * acc * t**2 / fine.resolution))
    est = lae(counts, lae_gains(50.0, 0.707, fine.Ts), fine)
    np.testing.assert_allclose(np.asarray(est.a)[-200:], acc, rtol=1e-5)


def test_lae_float32_keeps_the_small_increment(spec):
    m, r, _ = _readings(21, spec, K=2500)
    g = lae_gains(50.0, 0.707, spec.Ts)
    a64 = np.asarray(lae(r.counts, g, spec).a)
    with jax.enable_x64(False):
        c32 = jnp.asarray(np.asarray(r.counts), jnp.float32)
        g32 = jax.tree_util.tree_map(lambda z: jnp.float32(z), g)
        out = lae(c32, g32, spec)
        assert out.a.dtype == jnp.float32
    # error state in counts keeps float32 within ~1e-5 of the peak over 2,500 samples
    assert np.max(np.abs(np.asarray(out.a) - a64)) < 1e-4 * np.abs(a64).max()


def test_nd_matches_reference_with_and_without_window(spec):
    _, _, mt = _readings(22, spec)
    for use_window in (False, True):
        np.testing.assert_allclose(
            np.asarray(nd(mt, spec, use_window=use_window)),
            reference.nd(mt, spec, use_window=use_window), rtol=1e-12, atol=1e-12,
        )


@pytest.mark.parametrize("hysteresis", [0.0, 0.5])
@pytest.mark.parametrize("vmin, C", [(0.0012, 0.05), (0.01, 0.002)])
def test_combined_hard_rule_matches_reference(hysteresis, vmin, C, spec):
    _, r, mt = _readings(23, spec)
    a_nd = nd(mt, spec)
    a_lae = lae(r.counts, lae_gains(50.0, 0.707, spec.Ts), spec).a
    got = combined(mt, a_nd, a_lae, SwitchParams(vmin, C), hysteresis=hysteresis)
    a, use = reference.combined(np.asarray(mt.v), np.asarray(mt.dv), np.asarray(a_nd), np.asarray(a_lae), vmin, C, hysteresis)
    assert 0 < np.mean(use) < 1
    np.testing.assert_array_equal(np.asarray(got.use_lae), use)
    np.testing.assert_array_equal(np.asarray(got.a), a)


def test_smooth_rule_tends_to_hard_rule(spec):
    _, r, mt = _readings(24, spec)
    a_nd = nd(mt, spec)
    a_lae = lae(r.counts, lae_gains(50.0, 0.707, spec.Ts), spec).a
    hard = combined(mt, a_nd, a_lae)
    disagree = []
    for temp in (0.3, 0.1, 0.01):
        soft = combined(mt, a_nd, a_lae, rule="smooth", temperature=temp)
        disagree.append(float(jnp.mean(jnp.abs(soft.use_lae - hard.use_lae))))
    assert disagree[0] > disagree[1] > disagree[2] and disagree[2] < 0.02


def test_smooth_rule_gradient_matches_finite_differences(spec):
    _, r, mt = _readings(25, spec, K=300)
    a_nd = nd(mt, spec)
    a_lae = lae(r.counts, lae_gains(50.0, 0.707, spec.Ts), spec).a

    def loss(p):
        out = combined(mt, a_nd, a_lae, SwitchParams(jnp.exp(p[0]), jnp.exp(p[1])), rule="smooth", temperature=0.5)
        return jnp.mean(out.a**2)

    p = jnp.log(jnp.array([0.003, 0.05]))
    g = jax.grad(loss)(p)
    for i in range(2):
        dp = jnp.zeros(2).at[i].set(1e-6)
        fd = (loss(p + dp) - loss(p - dp)) / 2e-6
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5)


def test_lae_gradient_through_wb_and_zeta_matches_finite_differences(spec):
    m, r, _ = _readings(26, spec, K=300)
    a_true = m.a[: 300 * spec.substeps : spec.substeps]

    def loss(p):
        est = lae(r.counts, lae_gains(p[0], p[1], spec.Ts), spec)
        return jnp.mean((est.a - a_true) ** 2)

    p = jnp.array([60.0, 0.8])
    g = jax.grad(loss)(p)
    for i, h in enumerate((1e-4, 1e-6)):
        dp = jnp.zeros(2).at[i].set(h)
        fd = (loss(p + dp) - loss(p - dp)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5)


def test_estimators_run_under_strict_dtype_promotion(strict_promotion, spec):
    t = substep_times(50, spec)
    x = 0.01 * jnp.sin(3.0 * t)
    v = 0.03 * jnp.cos(3.0 * t)
    r = read_encoder(x, v, spec)
    mt = mt_velocity(r, spec)
    g = lae_gains(50.0, 0.707, spec.Ts)
    out = combined(mt, nd(mt, spec), lae(r.counts, g, spec).a, SwitchParams(jnp.float64(0.0012), jnp.float64(0.05)))
    assert out.a.dtype == jnp.float64


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(switch=SwitchParams(0.0, 0.05)), "vmin must be finite and > 0"),
        (dict(switch=SwitchParams(0.001, -1.0)), "C must be finite and > 0"),
        (dict(hysteresis=-0.1), "hysteresis must be finite and >= 0"),
        (dict(rule="fuzzy"), "rule must be one of"),
        (dict(rule="smooth", temperature=0.0), "temperature must be finite and > 0"),
    ],
)
def test_bad_switch_parameters_raise(kwargs, match, spec):
    _, r, mt = _readings(27, spec, K=50)
    with pytest.raises(ValueError, match=match):
        combined(mt, mt.v, mt.v, **kwargs)
