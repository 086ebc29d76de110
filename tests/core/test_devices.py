"""Batches over every device: the same numbers on one device and on two.

The two-device run forces two host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``),
which must be set before JAX starts: it runs in a subprocess, and so does the one-device run it is
compared with.
"""
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.devices import batch_mesh, device_report, over_devices

#: A profile batch, a search population and plant draws, each of a size two devices do not divide.
SCRIPT = textwrap.dedent("""
    import json
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from lae_jax.estimation_set import estimation_set
    from lae_jax.params import encoder_spec
    from lae_jax.plant.rig import paper_rig
    from tuning.optim import generalise as gen
    from tuning.optim import objectives as obj
    from tuning.optim.search import batched, random_search
    from tuning.optim.space import ESTIMATOR_PARAMS, PAPER, from_unconstrained, mask, to_unconstrained

    spec = encoder_spec()
    data = estimation_set(jax.random.PRNGKey(1), 5, 400, spec)
    one = lambda th: gen.bounded_objective(from_unconstrained(th), data, spec, "combined", mapping="pole_matched")
    rs = random_search(batched(one), jax.random.PRNGKey(2), to_unconstrained(PAPER), mask(ESTIMATOR_PARAMS["combined"]),
                       7, batch=7)
    draws = obj.draw_plants(jax.random.PRNGKey(3), 3, spec, nominal=paper_rig())
    ref = obj.calibration(spec)
    loop = obj.loop_batch(PAPER, draws, ref.v[:1500], ref.a[:1500], spec)
    from lae_jax import profiles
    from lae_jax.devices import over_devices, place_batch
    from lae_jax.encoder.edges import read_encoder_batch, substep_times
    fam = profiles.random_family(jax.random.PRNGKey(4), 5, substep_times(300, spec))
    ticks = over_devices(lambda x, v: read_encoder_batch(x, v, spec).edge_tick, (fam.x, fam.v), (1, 1), 1,
                         per_device=True)  # one program per device, as the bench runs its batches
    inner = lambda k: jnp.sum(over_devices(jax.vmap(lambda v: jnp.sin(k * v)), (fam.v[:, 0],), (0,)))
    nested = over_devices(jax.vmap(inner), (jnp.arange(5.0),), (0,), per_device=True)  # a split inside a split
    placed = place_batch(np.zeros((3, 4)), 1)  # 4 columns: split over 2 devices; 5 would not be
    odd = place_batch(np.zeros((3, 5)), 1)
    print(json.dumps({"devices": jax.device_count(), "ticks": np.asarray(ticks).tolist(),
                      "nested": np.asarray(nested).tolist(), "placed_on": len(placed.sharding.device_set),
                      "odd_placed_on": len(odd.sharding.device_set), "a_nd": np.asarray(data.a_nd).tolist(),
                      "counts": np.asarray(data.counts).tolist(), "values": np.asarray(rs.values).tolist(),
                      "v": np.asarray(loop.v).tolist(), "u": np.asarray(loop.u).tolist()}))
""")


def _run(n_devices: int) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n_devices}", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600,
                         cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # two subprocesses that compile the encoder, the objective and the loop
def test_two_devices_give_the_numbers_of_one():
    one, two = _run(1), _run(2)
    assert (one["devices"], two["devices"]) == (1, 2)
    assert (one["placed_on"], two["placed_on"], two["odd_placed_on"]) == (1, 2, 1)  # laid out as over_devices splits
    assert one["counts"] == two["counts"]  # the latched counts: identical
    assert one["ticks"] == two["ticks"] and len(one["ticks"][0]) == 5  # per-device programs: the same ticks
    for key in ("a_nd", "values", "v", "u", "nested"):
        a, b = np.asarray(one[key]), np.asarray(two[key])
        assert a.shape == b.shape and np.isfinite(a).all()
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a))), key


def test_a_batch_the_devices_do_not_divide_is_padded_and_the_padding_dropped():
    x = jnp.arange(5.0)
    out = jax.jit(lambda x: over_devices(jax.vmap(lambda v: v ** 2), (x,), (0,)))(x)
    assert out.shape == (5,) and np.array_equal(out, x ** 2)


def test_arguments_batched_on_other_axes_and_replicated_ones():
    x = jnp.arange(12.0).reshape(3, 4)  # batch on axis 1
    scale = jnp.asarray(2.0)             # not batched
    fn = jax.vmap(lambda col, s: s * col.sum(), in_axes=(1, None))
    out = over_devices(fn, (x, scale), (1, None))
    assert np.array_equal(out, 2.0 * x.sum(axis=0))


def test_it_runs_under_grad_and_keeps_the_dtype():
    def loss(w, xs):
        return over_devices(jax.vmap(lambda x: jnp.sin(w * x)), (xs,), (0,)).sum()

    for dtype in (jnp.float32, jnp.float64):
        xs = jnp.linspace(0.0, 1.0, 7, dtype=dtype)
        w = jnp.asarray(0.7, dtype)
        g = jax.grad(loss)(w, xs)
        assert g.dtype == dtype and np.isclose(g, np.sum(xs * np.cos(0.7 * xs)), rtol=1e-5)


def test_batched_arguments_of_different_sizes_are_refused():
    with pytest.raises(ValueError, match="one batch size"):
        over_devices(lambda a, b: a + b, (jnp.ones(3), jnp.ones(4)), (0, 0))


def test_the_device_report_names_what_runs():
    report = device_report()
    assert report["count"] == jax.device_count() == batch_mesh().size
    assert report["platform"] == jax.devices()[0].platform and report["process_count"] == 1


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_float32_run_keeps_the_float64_errors():
    """What a GPU run in float32 changes: a count at a tie, and the RMS errors by far less than 1 %."""
    from lae_jax import profiles
    from lae_jax.encoder.edges import substep_times
    from lae_jax.estimators.gains import lae_gains
    from lae_jax.params import encoder_spec
    from lae_jax.pipeline import open_loop_batch

    spec = encoder_spec()
    t = substep_times(1000, spec)
    fam = profiles.random_family(jax.random.PRNGKey(0), 16, t, 0.1)
    gains = lae_gains(50.0, 0.707, spec.Ts)
    r64 = open_loop_batch(fam.x, fam.v, spec, gains)
    with jax.enable_x64(False):
        f32 = lambda a: jnp.asarray(np.asarray(a), jnp.float32)  # noqa: E731
        r32 = jax.tree_util.tree_map(np.asarray, open_loop_batch(f32(fam.x), f32(fam.v), spec,
                                                                 jax.tree_util.tree_map(f32, gains)))
    assert r32.lae.a.dtype == np.float32 and r32.combined.a.dtype == np.float32
    assert np.mean(np.asarray(r64.readings.counts) == r32.readings.counts) > 0.999
    a_true = np.asarray(fam.a[: 1000 * spec.substeps : spec.substeps])
    for est64, est32 in ((r64.lae.a, r32.lae.a), (r64.combined.a, r32.combined.a)):
        e64 = np.sqrt(np.mean((np.asarray(est64) - a_true) ** 2))
        e32 = np.sqrt(np.mean((est32 - a_true) ** 2))
        assert abs(e32 / e64 - 1) < 0.01, (e32, e64)
