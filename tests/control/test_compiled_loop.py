"""The compiled closed loop of ``lae-tune bench`` is the JAX loop, period by period."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.control.loop import EstimatorGains, closed_loop
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.plant.effects import Periodic
from lae_jax.plant.rig import paper_controller, paper_rig


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_compiled_closed_loop_equals_jax_loop():
    from tuning.perf import compiled

    spec = encoder_spec()
    K, B = 600, 4
    fam = profiles.random_family(jax.random.PRNGKey(5), B, jnp.arange(K) * spec.Ts, 0.05)
    g = lae_gains(50.0, 0.707, spec.Ts)
    est = EstimatorGains(g, SwitchParams(jnp.asarray(0.0012), jnp.asarray(0.05)))
    ref = jax.vmap(lambda vr, ar: closed_loop(vr, ar, paper_rig(), paper_controller(25.0), est, spec),
                   in_axes=(1, 1), out_axes=1)(fam.v, fam.a)
    loop = compiled.closed_loop(np.asarray(fam.v).T, np.asarray(fam.a).T, spec, paper_rig(), paper_controller(25.0),
                                float(g.KD1), float(g.KD2), threads=1)
    for name in ("counts", "has_edge", "edge_tick"):
        np.testing.assert_array_equal(getattr(loop, name), np.asarray(getattr(ref, name)).T, err_msg=name)
    for name in ("x", "v", "u"):
        want = np.asarray(getattr(ref, name)).T
        np.testing.assert_allclose(getattr(loop, name), want, rtol=0, atol=1e-11 * np.max(np.abs(want)), err_msg=name)
    assert loop.has_edge.sum() > 200 and np.abs(loop.u).max() > 0.1  # the loop moved


def test_compiled_closed_loop_refuses_what_it_does_not_model():
    from tuning.perf import compiled

    rig = paper_rig()._replace(cogging=Periodic(amplitude=0.1, period=1e-3))
    with pytest.raises(ValueError, match="cogging"):
        compiled.closed_loop(np.zeros((1, 10)), np.zeros((1, 10)), encoder_spec(), rig, paper_controller(25.0), 1.0, 1.0)
    with pytest.raises(ValueError, match=r"\[B, K\]"):
        compiled.closed_loop(np.zeros(10), np.zeros(10), encoder_spec(), paper_rig(), paper_controller(25.0), 1.0, 1.0)
