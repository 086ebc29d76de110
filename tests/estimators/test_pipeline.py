import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import random_motion
from lae_jax import profiles
from lae_jax import reference
from lae_jax.encoder.edges import substep_times
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import SwitchParams
from lae_jax.pipeline import EstimatorOptions, open_loop, open_loop_batch


@pytest.mark.parametrize("seed, hysteresis", [(30, 0.0), (31, 0.3), (32, 0.0)])
def test_open_loop_matches_reference_on_random_profiles(seed, hysteresis, spec):
    m = random_motion(seed, 400, spec)
    g = lae_gains(50.0, 0.707, spec.Ts)
    opts = EstimatorOptions(stale_bound=seed == 32, hysteresis=hysteresis)
    got = open_loop(m.x, m.v, spec, g, SwitchParams(0.0012, 0.05), offset=0.07e-6, options=opts)
    want = reference.open_loop(
        np.asarray(m.x), np.asarray(m.v), spec, float(g.KD1), float(g.KD2), 0.0012, 0.05,
        offset=0.07e-6, stale_bound=opts.stale_bound, hysteresis=hysteresis,
    )
    pairs = {
        "counts": got.readings.counts, "v_mt": got.mt.v, "dv": got.mt.dv, "published": got.mt.published,
        "window_ticks": got.mt.window_ticks, "pulses": got.mt.pulses, "a_nd": got.a_nd,
        "a_lae": got.lae.a, "a_combined": got.combined.a, "use_lae": got.combined.use_lae,
    }
    for name, value in pairs.items():
        scale = max(1.0, float(np.abs(want[name]).max()))
        np.testing.assert_allclose(np.asarray(value, float), np.asarray(want[name], float), atol=1e-9 * scale, err_msg=name)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_batch_is_vmap_of_single_runs(spec):
    t = substep_times(150, spec)
    fam = profiles.random_family(jax.random.PRNGKey(3), 3, t)
    g = lae_gains(50.0, 0.707, spec.Ts)
    batch = open_loop_batch(fam.x, fam.v, spec, g)
    assert batch.lae.a.shape == (150, 3)
    for b in range(3):
        single = open_loop(fam.x[:, b], fam.v[:, b], spec, g)
        np.testing.assert_allclose(np.asarray(batch.combined.a[:, b]), np.asarray(single.combined.a), rtol=1e-12, atol=1e-12)


def test_batch_scan_equals_the_chain_of_single_runs_stage_by_stage(spec):
    # the batch runs encoder, M/T and estimator in one scan; each stage must be the single run's
    # (default options: test_batch_is_vmap_of_single_runs)
    options = EstimatorOptions(stale_bound=True, nd_use_window=True, hysteresis=0.2)
    t = substep_times(120, spec)
    fam = profiles.random_family(jax.random.PRNGKey(5), 2, t, 0.02)
    g, sw = lae_gains(60.0, 0.8, spec.Ts), SwitchParams(jnp.asarray(0.002), jnp.asarray(0.04))
    batch = open_loop_batch(fam.x, fam.v, spec, g, sw, offset=0.2e-6, options=options)
    assert int(jnp.sum(batch.readings.has_edge)) > 20 and bool(jnp.any(~batch.combined.use_lae))
    for b in range(2):
        single = open_loop(fam.x[:, b], fam.v[:, b], spec, g, sw, offset=0.2e-6, options=options)
        for got, want in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(single)):
            np.testing.assert_array_equal(np.asarray(got)[:, b], np.asarray(want))


def test_batch_refuses_bad_paths_and_gains_before_any_work(spec):
    t = substep_times(20, spec)
    one = profiles.sine(t)  # eager, no compilation: every refusal comes before any work
    fam = one._replace(x=jnp.stack([one.x, one.x], axis=1), v=jnp.stack([one.v, one.v], axis=1))
    g = lae_gains(50.0, 0.707, spec.Ts)
    with pytest.raises(ValueError, match=r"x.*finite"):
        open_loop_batch(fam.x.at[5, 1].set(jnp.nan), fam.v, spec, g)
    with pytest.raises(ValueError, match=r"\[K\*substeps \+ 1, B\]"):
        open_loop_batch(fam.x[:, 0], fam.v[:, 0], spec, g)
    with pytest.raises(ValueError, match="vmin"):
        open_loop_batch(fam.x, fam.v, spec, g, SwitchParams(jnp.asarray(-1.0), jnp.asarray(0.05)))
    with pytest.raises(ValueError, match="KD2"):
        open_loop_batch(fam.x, fam.v, spec, g._replace(KD2=jnp.asarray(5.0 / spec.Ts)))


def test_jitted_pipeline_does_not_recompile(spec):
    compiles = []

    def run(x, v, gains):
        compiles.append(1)  # runs once per trace
        return open_loop(x, v, spec, gains).combined.a

    fn = jax.jit(run)
    m1, m2 = random_motion(40, 100, spec), random_motion(41, 100, spec)
    fn(m1.x, m1.v, lae_gains(50.0, 0.707, spec.Ts)).block_until_ready()
    fn(m2.x, m2.v, lae_gains(80.0, 0.9, spec.Ts)).block_until_ready()
    assert len(compiles) == 1
    assert fn._cache_size() == 1


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_whole_pipeline_runs_in_float32(spec):
    m = random_motion(42, 300, spec, vmax=0.05)
    g = lae_gains(50.0, 0.707, spec.Ts)
    a64 = open_loop(m.x, m.v, spec, g).lae.a
    with jax.enable_x64(False):
        x32 = jnp.asarray(np.asarray(m.x), jnp.float32)
        v32 = jnp.asarray(np.asarray(m.v), jnp.float32)
        g32 = jax.tree_util.tree_map(jnp.float32, g)
        out = open_loop(x32, v32, spec, g32, SwitchParams(jnp.float32(0.0012), jnp.float32(0.05)))
        leaves = jax.tree_util.tree_leaves(out)
        assert all(leaf.dtype in (jnp.float32, jnp.bool_) for leaf in leaves)
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in leaves)
    # the LAE sees the same counts up to float32 ties, so it agrees closely with float64
    assert np.sqrt(np.mean((np.asarray(out.lae.a) - np.asarray(a64)) ** 2)) < 0.02 * np.abs(np.asarray(a64)).max()


def test_bad_public_inputs_are_refused_with_what_is_wrong(spec):
    from lae_jax.params import LAEGains

    m = random_motion(33, 40, spec)
    g = lae_gains(50.0, 0.707, spec.Ts)
    # gains outside the Jury region used to run and return NaN in most samples
    with pytest.raises(ValueError, match="Jury region"):
        open_loop(m.x, m.v, spec, LAEGains(1e6, 1e5))
    with pytest.raises(ValueError, match="KD1 and KD2 must be numbers"):
        open_loop(m.x, m.v, spec, LAEGains("a", "b"))
    # integer counts given as positions used to run and give accelerations of 1e5-1e6 m/s^2
    with pytest.raises(ValueError, match="x must be a float array.*int"):
        open_loop(jnp.round(m.x / spec.resolution).astype(jnp.int32), m.v, spec, g)
    with pytest.raises(ValueError, match="x and v must be arrays of numbers"):
        open_loop(["a"] * m.x.shape[0], m.v, spec, g)
    # lists are arrays: the same numbers as the arrays they hold
    got = open_loop(np.asarray(m.x).tolist(), np.asarray(m.v).tolist(), spec, g)
    np.testing.assert_array_equal(got.combined.a, open_loop(m.x, m.v, spec, g).combined.a)


def test_check_jury_names_the_first_unstable_member_of_a_batch(spec):
    from lae_jax.estimators.gains import check_jury
    from lae_jax.params import LAEGains

    good = lae_gains(50.0, 0.707, spec.Ts)
    check_jury(LAEGains(jnp.stack([good.KD1, good.KD1]), jnp.stack([good.KD2, good.KD2])), spec.Ts)
    with pytest.raises(ValueError, match=r"KD1 = 1e\+09"):
        check_jury(LAEGains(jnp.array([float(good.KD1), 1e9]), jnp.array([float(good.KD2), 50.0])), spec.Ts)
