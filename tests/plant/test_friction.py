"""Friction models: static maps, the stick-slip step, LuGre and cogging."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.plant.effects import Periodic as CoggingParams
from lae_jax.plant.effects import cogging_params
from lae_jax.plant.effects import periodic as cogging_force
from lae_jax.plant.friction import (
    FrictionParams,
    friction_params,
    lugre_params,
    lugre_step,
    lugre_step_mass,
    lugre_steady_state,
    sliding_friction,
    smooth_friction,
    step_mass,
    stribeck_magnitude,
)

H = 40e-6  # the plant's sub-step


def _rig(**kw):
    """A rig with Coulomb, viscous and Stribeck friction (values of a small linear axis)."""
    args = dict(coulomb=8.0, viscous=25.0, static=12.0, stribeck_velocity=2e-3)
    args.update(kw)
    return friction_params(**args)


def _coast(v0, force, p, mass, h=H):
    """Run step_mass over a force sequence; returns (v_k, F_k) for k = 1..K."""

    def body(v, f):
        v_new, fr = step_mass(v, f, p, mass, h)
        return v_new, (v_new, fr)

    _, (v, fr) = jax.lax.scan(body, jnp.asarray(v0, jnp.result_type(force)), force)
    return np.asarray(v), np.asarray(fr)


def _lugre_mass(force, p, mass, h=H, z0=0.0, v0=0.0):
    """Run lugre_step_mass over a force sequence; returns (x_k, v_k, z_k)."""

    def body(carry, f):
        x, z, v = carry
        z, v, _ = lugre_step_mass(z, v, f, p, mass, h)
        x = x + h * v
        return (x, z, v), (x, v, z)

    zero = jnp.zeros((), force.dtype)
    _, (x, v, z) = jax.lax.scan(body, (zero, zero + z0, zero + v0), force)
    return np.asarray(x), np.asarray(v), np.asarray(z)


# -- static maps ------------------------------------------------------------------------------


def test_sliding_friction_values_by_hand():
    p = friction_params(coulomb=2.0, viscous=3.0, static=5.0, stribeck_velocity=1e-3)
    v = jnp.array([0.0, 1e-3, -2e-3, 0.5])
    want = [
        0.0,
        2.0 + 3.0 * math.exp(-1.0) + 3.0 * 1e-3,
        -(2.0 + 3.0 * math.exp(-4.0)) - 3.0 * 2e-3,
        2.0 + 3.0 * 0.5,
    ]
    np.testing.assert_allclose(np.asarray(sliding_friction(v, p)), want, rtol=1e-14)
    np.testing.assert_allclose(float(stribeck_magnitude(0.0, p)), 5.0)


def test_sliding_friction_is_odd_and_coulomb_viscous_far_from_stribeck():
    p = _rig()
    v = jnp.asarray(np.random.default_rng(0).uniform(-0.2, 0.2, 200))
    np.testing.assert_allclose(np.asarray(sliding_friction(-v, p)), -np.asarray(sliding_friction(v, p)))
    fast = jnp.array([-0.3, -0.1, 0.1, 0.3])  # 50 vs and more: the hump is gone
    np.testing.assert_allclose(
        np.asarray(sliding_friction(fast, p)), 8.0 * np.sign(fast) + 25.0 * np.asarray(fast), rtol=1e-14
    )


def test_bare_params_default_static_means_no_hump():
    bare = FrictionParams(coulomb=4.0, viscous=1.0)  # static = 0 < coulomb
    v = jnp.array([-1e-4, 1e-5, 0.01])
    np.testing.assert_allclose(np.asarray(sliding_friction(v, bare)), 4.0 * np.sign(v) + np.asarray(v))
    assert friction_params(coulomb=4.0).static == 4.0


def test_smooth_friction_tends_to_hard_map_away_from_zero():
    p = _rig()
    v = jnp.concatenate([-jnp.logspace(-3, -1, 50), jnp.logspace(-3, -1, 50)])
    hard = np.asarray(sliding_friction(v, p))
    errors = [np.abs(np.asarray(smooth_friction(v, p, eps)) - hard).max() for eps in (3e-4, 1e-4, 3e-5)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-9


def test_smooth_friction_gradient_matches_central_differences():
    eps = 5e-4

    def f(v, fc, fs, vs, fv):
        return smooth_friction(v, FrictionParams(fc, fv, fs, vs), eps)

    args = (1.3e-3, 8.0, 12.0, 2e-3, 25.0)
    grads = jax.grad(f, argnums=range(5))(*args)
    for i, g in enumerate(grads):
        d = 1e-6 * max(abs(args[i]), 1e-3)
        up = list(args); up[i] += d
        dn = list(args); dn[i] -= d
        fd = (f(*up) - f(*dn)) / (2 * d)
        np.testing.assert_allclose(float(g), float(fd), rtol=1e-6, err_msg=f"argument {i}")
    assert np.isfinite(float(jax.grad(f)(0.0, *args[1:])))


# -- step_mass --------------------------------------------------------------------------------


@pytest.mark.parametrize("v0", [0.05, -0.03, 1e-4])
@pytest.mark.parametrize("mass", [1.0, 20.0])
def test_coasting_mover_loses_energy_and_stops_exactly(v0, mass):
    p = _rig(coulomb=30.0, viscous=300.0, static=40.0)
    v, fr = _coast(v0, jnp.zeros(20000), p, mass)
    ke = 0.5 * mass * np.concatenate([[v0], v]) ** 2
    assert np.all(np.diff(ke) <= 0.0)
    stop = int(np.argmax(v == 0.0))
    assert v[stop] == 0.0 and np.all(v[stop:] == 0.0)
    assert np.all(np.sign(v[:stop]) == np.sign(v0))  # never reversed by friction
    # work of friction over each step (trapezoidal displacement) is never positive
    vv = np.concatenate([[v0], v])
    assert np.all(-fr * H * (vv[:-1] + vv[1:]) / 2 <= 0.0)
    assert np.all(fr[stop + 1:] == 0.0)


def test_constant_force_below_breakaway_sticks_above_accelerates():
    p = _rig()
    below, _ = _coast(0.0, jnp.full(5000, 11.9), p, 5.0)
    assert np.all(below == 0.0)
    _, fr = _coast(0.0, jnp.full(10, -11.9), p, 5.0)
    np.testing.assert_allclose(fr, -11.9)  # friction balances the force exactly
    above, _ = _coast(0.0, jnp.full(5000, 12.5), p, 5.0)
    assert np.all(above > 0.0) and np.all(np.diff(above) > 0.0)
    # once sliding, the Stribeck drop lets a force between Fc and Fs keep it moving
    sliding, _ = _coast(0.05, jnp.full(2000, 10.0), p, 5.0)
    assert np.all(sliding > 0.0)


def test_small_oscillating_force_near_rest_never_chatters():
    p = _rig()
    t = np.arange(50000) * H  # 2 s
    small = jnp.asarray(0.95 * 12.0 * np.sin(2 * np.pi * 5.0 * t))
    v, _ = _coast(1e-6, small, p, 2.0)
    assert np.all(v[1:] == 0.0)
    # above break-away: it moves, but every reversal passes through rest
    large = jnp.asarray(1.5 * 12.0 * np.sin(2 * np.pi * 2.0 * t))
    v, _ = _coast(0.0, large, p, 2.0)
    assert np.any(v != 0.0)
    assert not np.any(v[:-1] * v[1:] < 0.0)
    moving = np.sign(v[v != 0.0])
    assert np.count_nonzero(np.diff(moving)) <= 2 * 2.0 * t[-1]  # at most one per force half-cycle


def test_step_mass_never_injects_energy_on_random_inputs():
    rng = np.random.default_rng(1)
    p = _rig()
    v = jnp.asarray(rng.normal(0.0, 0.01, 4000) * (rng.random(4000) < 0.7))
    force = jnp.asarray(rng.normal(0.0, 20.0, 4000))
    v_new, fr = jax.vmap(lambda a, b: step_mass(a, b, p, 3.0, H))(v, force)
    v_new, fr = np.asarray(v_new), np.asarray(fr)
    assert np.all(fr * v_new >= 0.0)  # friction power over the step (displacement h v_new)
    np.testing.assert_allclose(fr, np.asarray(force) - 3.0 * (v_new - np.asarray(v)) / H, atol=1e-8)
    assert np.all(np.abs(fr[v_new == 0.0]) <= 12.0 + 1e-9)


def test_viscous_only_matches_exponential_to_first_order():
    mass, fv, v0, T = 2.0, 300.0, 0.04, 0.02
    p = friction_params(viscous=fv)
    errors = []
    for h in (40e-6, 20e-6):
        n = int(round(T / h))
        v, _ = _coast(v0, jnp.zeros(n), p, mass, h)
        t = np.arange(1, n + 1) * h
        errors.append(np.abs(v - v0 * np.exp(-fv * t / mass)).max())
        assert errors[-1] < 0.5 * v0 * fv * h / mass  # first order in h
    assert 1.8 < errors[0] / errors[1] < 2.2


def test_coulomb_only_deceleration_is_exact_until_stop():
    mass, fc, v0 = 4.0, 10.0, 0.03
    p = friction_params(coulomb=fc)
    v, _ = _coast(v0, jnp.zeros(2000), p, mass)
    t = np.arange(1, 2001) * H
    want = np.maximum(v0 - fc * t / mass, 0.0)
    np.testing.assert_allclose(v, want, rtol=0, atol=1e-15)
    t_stop = t[np.argmax(v == 0.0)]
    assert abs(t_stop - v0 * mass / fc) <= 1.01 * H  # stops in the step where v0 - Fc t/m hits 0
    v_neg, _ = _coast(-v0, jnp.zeros(2000), p, mass)
    np.testing.assert_allclose(v_neg, -v, atol=1e-15)


# -- LuGre ------------------------------------------------------------------------------------


def _lugre(sigma0=1e6, sigma1=300.0, **kw):
    return lugre_params(sigma0, sigma1, _rig(**kw))


def test_lugre_sticks_below_breakaway_and_slides_above():
    p = _lugre(sigma0=1e6, sigma1=2000.0)
    n_ramp, n_hold = 5000, 5000  # 0.2 s ramp, 0.2 s hold
    ramp = np.concatenate([np.linspace(0.0, 1.0, n_ramp), np.ones(n_hold)])
    x, v, _ = _lugre_mass(jnp.asarray(0.8 * 12.0 * ramp), p, 5.0)
    assert np.abs(x).max() < 10 * 0.8 * 12.0 / 1e6  # pre-sliding only: order F/sigma0
    assert abs(v[-1]) < 1e-6
    x, v, _ = _lugre_mass(jnp.asarray(1.2 * 12.0 * ramp), p, 5.0)
    assert x[-1] > 1e3 * 12.0 / 1e6 and np.all(v[-100:] > 0) and np.all(np.diff(x[-n_hold:]) > 0)


@pytest.mark.parametrize("h", [40e-6, 400e-6])
def test_lugre_step_stable_for_stiff_bristles(h):
    p = _lugre(sigma0=1e7, sigma1=1e4)
    rng = np.random.default_rng(2)
    v = jnp.asarray(np.repeat(rng.uniform(-0.5, 0.5, 200), 20))  # jumps and reversals

    def body(z, vk):
        z, F = lugre_step(z, vk, p, h)
        return z, (z, F)

    _, (z, F) = jax.lax.scan(body, jnp.zeros(()), v)
    z, F = np.asarray(z), np.asarray(F)
    assert np.all(np.isfinite(F))
    assert np.abs(z).max() <= 12.0 / 1e7 * (1 + 1e-12)
    # the coupled mass step stays bounded and decays too
    x, vm, zm = _lugre_mass(jnp.zeros(5000), p, 1.0, h, v0=0.1)
    assert np.all(np.isfinite(vm)) and abs(vm[-1]) < 1e-6 and np.abs(zm).max() <= 12.0 / 1e7 * 1.01


@pytest.mark.parametrize("v", [-0.2, -1.5e-3, 4e-4, 0.05])
def test_lugre_step_converges_to_steady_state(v):
    p = _lugre()

    def body(z, _):
        z, F = lugre_step(z, v, p, H)
        return z, F

    _, F = jax.lax.scan(body, jnp.zeros(()), None, length=200000)
    np.testing.assert_allclose(float(F[-1]), float(lugre_steady_state(v, p)), rtol=1e-9)
    np.testing.assert_allclose(float(lugre_steady_state(v, p)), float(sliding_friction(v, p.friction)))


@pytest.mark.parametrize("sigma0, sigma1", [(1e5, 0.0), (1e5, 632.0), (1e7, 50.0)])
@pytest.mark.parametrize("h", [40e-6, 400e-6])
def test_coasting_mover_under_lugre_never_gains_energy(sigma0, sigma1, h):
    mass, v0 = 1.0, 0.05
    p = lugre_params(sigma0, sigma1, friction_params(10.0, 10.0, 15.0, 1e-3))
    # inside the region where the LuGre model is passive, |v| <= 4 g (sigma1 + Fv) / sigma1^2
    assert sigma1 == 0 or v0 <= 4 * 10.0 * (sigma1 + 10.0) / sigma1**2
    _, v, z = _lugre_mass(jnp.zeros(20000), p, mass, h, v0=v0)
    energy = np.concatenate([[0.5 * mass * v0**2], 0.5 * mass * v**2 + 0.5 * sigma0 * z**2])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 1e-6 * energy[0]


def test_lugre_gradient_through_100_steps_matches_finite_differences():
    t = np.arange(100) * H
    v = jnp.asarray(0.003 * np.sin(2 * np.pi * 130.0 * t + 0.3))  # reversals between samples

    def loss(sigma0, fc):
        p = lugre_params(sigma0, 500.0, friction_params(fc, 20.0, 12.0, 2e-3))

        def body(z, vk):
            z, F = lugre_step(z, vk, p, H)
            return z, F

        _, F = jax.lax.scan(body, jnp.zeros(()), v)
        return jnp.mean(F**2)

    args = (2e5, 8.0)
    grads = jax.grad(loss, argnums=(0, 1))(*args)
    for i, g in enumerate(grads):
        assert np.isfinite(float(g))
        d = 1e-5 * args[i]
        up = list(args); up[i] += d
        dn = list(args); dn[i] -= d
        fd = (loss(*up) - loss(*dn)) / (2 * d)
        np.testing.assert_allclose(float(g), float(fd), rtol=1e-6, err_msg=f"argument {i}")


# -- cogging ----------------------------------------------------------------------------------


def test_cogging_periodic_with_zero_mean():
    p = cogging_params(amplitude=1.7, period=2.5e-3, phase=0.4)
    x = jnp.linspace(-0.01, 0.01, 101)
    np.testing.assert_allclose(np.asarray(cogging_force(x + 2.5e-3, p)), np.asarray(cogging_force(x, p)), atol=1e-12)
    grid = 0.37e-3 + jnp.arange(1000) * (2.5e-3 / 1000)
    assert abs(float(jnp.mean(cogging_force(grid, p)))) < 1e-12
    assert float(jnp.max(cogging_force(grid, p))) == pytest.approx(1.7, rel=1e-5)
    assert float(cogging_force(0.0, CoggingParams())) == 0.0


# -- dtypes, transformations ------------------------------------------------------------------


def _all_calls(dtype):
    one = jnp.ones((3,), dtype)
    p = _rig()
    lp = lugre_params(1e6, 300.0, p)
    return {
        "stribeck_magnitude": [stribeck_magnitude(0.01 * one, p)],
        "sliding_friction": [sliding_friction(0.01 * one, p)],
        "smooth_friction": [smooth_friction(0.01 * one, p, 1e-4)],
        "step_mass": list(step_mass(0.01 * one, 5.0 * one, p, 2.0, H)),
        "lugre_step": list(lugre_step(1e-6 * one, 0.01 * one, lp, H)),
        "lugre_step_mass": list(lugre_step_mass(1e-6 * one, 0.01 * one, 5.0 * one, lp, 2.0, H)),
        "lugre_steady_state": [lugre_steady_state(0.01 * one, lp)],
        "cogging_force": [cogging_force(0.01 * one, cogging_params(1.0, 1e-3))],
    }


def test_float32_in_float32_out(strict_promotion):
    with jax.enable_x64(False):
        for name, outs in _all_calls(jnp.float32).items():
            for out in outs:
                assert out.dtype == jnp.float32, name
                assert np.all(np.isfinite(np.asarray(out))), name
    for name, outs in _all_calls(jnp.float32).items():  # float32 data while x64 is on
        assert all(out.dtype == jnp.float32 for out in outs), name
    for name, outs in _all_calls(jnp.float64).items():
        assert all(out.dtype == jnp.float64 for out in outs), name


def test_float32_step_mass_sticks_and_stops():
    with jax.enable_x64(False):
        p = _rig()
        v, _ = _coast(jnp.float32(0.05), jnp.zeros(20000, jnp.float32), p, 5.0)
        assert v.dtype == np.float32 and v[-1] == 0.0 and np.all(np.diff(np.abs(v)) <= 0)
        stuck, _ = _coast(jnp.float32(0.0), jnp.full(1000, 11.9, jnp.float32), p, 5.0)
        assert np.all(stuck == 0.0)


def test_jit_and_vmap_agree_with_eager():
    p = _rig()
    lp = lugre_params(1e6, 300.0, p)
    rng = np.random.default_rng(3)
    v = jnp.asarray(rng.normal(0, 0.01, 64))
    f = jnp.asarray(rng.normal(0, 15.0, 64))
    z = jnp.asarray(rng.normal(0, 5e-6, 64))
    batched = jax.jit(jax.vmap(lambda a, b: step_mass(a, b, p, 2.0, H)))(v, f)
    lug = jax.jit(jax.vmap(lambda a, b: lugre_step(a, b, lp, H)))(z, v)
    for i in (0, 17, 63):
        for got, want in zip(batched, step_mass(v[i], f[i], p, 2.0, H)):
            np.testing.assert_allclose(float(got[i]), float(want), rtol=1e-14, atol=1e-18)
        for got, want in zip(lug, lugre_step(z[i], v[i], lp, H)):
            np.testing.assert_allclose(float(got[i]), float(want), rtol=1e-14, atol=1e-18)
    # batched parameters vmap too
    ps = FrictionParams(jnp.array([1.0, 5.0]), jnp.array([0.0, 10.0]), jnp.array([2.0, 6.0]), jnp.array([1e-3, 2e-3]))
    out = jax.vmap(lambda q: step_mass(0.0, 3.0, q, 1.0, H))(ps)[0]
    assert float(out[0]) > 0.0 and float(out[1]) == 0.0


def test_step_mass_gradient_matches_finite_differences():
    t = np.arange(300) * H
    force = jnp.asarray(20.0 * np.sin(2 * np.pi * 30.0 * t))

    def loss(fc, fv):
        p = friction_params(fc, fv, 1.2 * fc, 2e-3)
        v, _ = jax.lax.scan(lambda vk, f: (step_mass(vk, f, p, 1.0, H)[0],) * 2, jnp.asarray(0.02), force)
        return jnp.sum(v**2)

    grads = jax.grad(loss, argnums=(0, 1))(6.0, 40.0)
    for i, (g, x) in enumerate(zip(grads, (6.0, 40.0))):
        d = 1e-6 * x
        args_up = [6.0, 40.0]; args_up[i] += d
        args_dn = [6.0, 40.0]; args_dn[i] -= d
        fd = (loss(*args_up) - loss(*args_dn)) / (2 * d)
        np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


# -- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: friction_params(coulomb=-1.0), ["coulomb", "-1.0", ">= 0"]),
        (lambda: friction_params(viscous=-0.5), ["viscous", "-0.5", ">= 0"]),
        (lambda: friction_params(coulomb=5.0, static=4.0), ["Fs < Fc", "static", "coulomb", "4.0", "5.0"]),
        (lambda: friction_params(stribeck_velocity=0.0), ["stribeck_velocity", "0.0", "> 0"]),
        (lambda: friction_params(stribeck_velocity=-1e-3), ["stribeck_velocity", "> 0"]),
        (lambda: friction_params(coulomb=float("nan")), ["coulomb", "NaN"]),
        (lambda: friction_params(viscous=np.array([1.0, np.nan])), ["viscous", "NaN"]),
        (lambda: friction_params(static=float("inf")), ["static", "inf"]),
        (lambda: lugre_params(0.0, 1.0, friction_params()), ["sigma0", "0.0", "> 0"]),
        (lambda: lugre_params(-1e5, 1.0, friction_params()), ["sigma0", "> 0"]),
        (lambda: lugre_params(1e5, -1.0, friction_params()), ["sigma1", "-1.0", ">= 0"]),
        (lambda: lugre_params(1e5, 1.0, FrictionParams(coulomb=-2.0)), ["coulomb", ">= 0"]),
        (lambda: lugre_params(1e5, 1.0, (1.0, 0.0)), ["friction", "FrictionParams"]),
        (lambda: cogging_params(period=0.0), ["period", "0.0", "> 0"]),
        (lambda: cogging_params(period=-1e-3), ["period", "> 0"]),
        (lambda: cogging_params(amplitude=-1.0), ["amplitude", "-1.0", ">= 0"]),
        (lambda: cogging_params(phase=float("nan")), ["phase", "nan"]),
        (lambda: smooth_friction(0.1, _rig(), 0.0), ["smoothing_velocity", "> 0"]),
        (lambda: step_mass(0.0, 1.0, _rig(), 0.0, H), ["mass", "> 0"]),
        (lambda: step_mass(0.0, 1.0, _rig(), 1.0, -H), ["h", "> 0"]),
        (lambda: lugre_step(0.0, 0.0, _lugre(), 0.0), ["h", "> 0"]),
    ],
)
def test_invalid_inputs_raise_value_error_naming_the_parameter(make, words):
    with pytest.raises(ValueError) as info:
        make()
    message = str(info.value)
    for word in words:
        assert word.lower() in message.lower(), (word, message)


def test_traced_parameters_are_not_checked():
    def f(fc):
        p = friction_params(coulomb=fc, static=fc)
        return step_mass(0.01, 0.0, p, 1.0, H)[0]

    assert np.isfinite(float(jax.jit(f)(-1.0)))  # a tracer is not validated, no error
    assert np.isfinite(float(jax.grad(f)(3.0)))
