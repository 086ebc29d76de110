"""Every estimator through the one interface (init/step, open-loop scan) equals its batch kernel."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax import reference
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.encoder.mt import mt_velocity
from lae_jax.estimators import interface as ifc
from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.paper import LAE, ND, Combined, CombinedGains, combined, lae, nd
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.peers import foaw, kalman, lae_edge, levant, pll, timestamp

SPEC = encoder_spec()
K = 400
GAINS = lae_gains(50.0, 0.707, SPEC.Ts)
SWITCH = SwitchParams(0.0012, 0.05)


def _motion(dtype=jnp.float64):
    t = substep_times(K, SPEC)
    w = 2 * np.pi * 5.0
    x = 0.13e-6 + 2e-4 * (1 - jnp.cos(w * t))
    v = 2e-4 * w * jnp.sin(w * t)
    return x.astype(dtype), v.astype(dtype)


def _stages(dtype=jnp.float64):
    x, v = _motion(dtype)
    enc = read_encoder(x, v, SPEC)
    mt = mt_velocity(enc, SPEC, stale_bound=True)
    stream = timestamp.edge_stream(x, v, SPEC, max_per_period=16)
    return enc, mt, stream, ifc.readings_of(enc, mt, stream)


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda f: jnp.asarray(f, dtype), tree)


# name -> (estimator, params, batch kernel (enc, mt, stream, params) -> a)
CASES = {
    "nd": (ND(SPEC), None, lambda e, m, s, p: nd(m, SPEC)),
    "nd_window": (ND(SPEC, use_window=True), None, lambda e, m, s, p: nd(m, SPEC, use_window=True)),
    "lae": (LAE(SPEC), GAINS, lambda e, m, s, p: lae(e.counts, p, SPEC).a),
    "combined": (Combined(SPEC), CombinedGains(GAINS, SWITCH),
                 lambda e, m, s, p: combined(m, nd(m, SPEC), lae(e.counts, p.lae, SPEC).a, p.switch).a),
    "combined_hysteresis": (Combined(SPEC, hysteresis=0.2), CombinedGains(GAINS, SWITCH),
                            lambda e, m, s, p: combined(m, nd(m, SPEC), lae(e.counts, p.lae, SPEC).a, p.switch,
                                                        hysteresis=0.2).a),
    "combined_smooth": (Combined(SPEC, rule="smooth"), CombinedGains(GAINS, SWITCH, 0.3),
                        lambda e, m, s, p: combined(m, nd(m, SPEC), lae(e.counts, p.lae, SPEC).a, p.switch,
                                                    rule="smooth", temperature=0.3).a),
    "lae_edge": (lae_edge.LAEEdge(SPEC), GAINS, lambda e, m, s, p: lae_edge.lae_edge(e, p, SPEC).a),
    "pll": (pll.PLL(SPEC), pll.PLLParams(60.0), lambda e, m, s, p: pll.pll(e, p, SPEC).a),
    "timestamp": (timestamp.Timestamp(SPEC, timestamp.TimestampParams(8, 2, 1), 16), None,
                  lambda e, m, s, p: timestamp.timestamp(s, SPEC).a),
    "kalman": (kalman.Kalman(SPEC), kalman.KalmanParams(1e3, 0.0), lambda e, m, s, p: kalman.kalman(e, p, SPEC).a),
    "kalman_edges": (kalman.KalmanEdges(SPEC), kalman.KalmanParams(1e3, 0.0),
                     lambda e, m, s, p: kalman.kalman_edges(e, p, SPEC).a),
    "levant": (levant.Levant(SPEC), levant.LevantParams(3e3), lambda e, m, s, p: levant.levant(e, p, SPEC).a),
    "levant_nsub2": (levant.Levant(SPEC, n_sub=2), levant.LevantParams(3e3),
                     lambda e, m, s, p: levant.levant(e, p, SPEC, n_sub=2).a),
    "foaw": (foaw.FOAW(SPEC, n_max=8), foaw.FOAWParams(5e-7), lambda e, m, s, p: foaw.foaw(e, p, SPEC, n_max=8).a),
}


@pytest.fixture(scope="module")
def stages():
    return _stages()


@pytest.mark.parametrize("name", sorted(CASES))
def test_interface_equals_batch_kernel(name, stages):
    estimator, params, batch = CASES[name]
    enc, mt, stream, reading = stages
    got = ifc.run_jit(estimator, params, reading)
    want = batch(enc, mt, stream, params)
    assert got.a.shape == (K,) and got.v.shape == (K,)
    np.testing.assert_allclose(np.asarray(got.a), np.asarray(want), rtol=1e-12, atol=1e-9)
    assert np.abs(np.asarray(want)).max() > 0


def test_paper_estimators_equal_the_numpy_reference(stages):
    enc, mt, _, reading = stages
    a_e, x1, x2 = reference.lae(np.asarray(enc.counts), float(GAINS.KD1), float(GAINS.KD2), SPEC)
    got = ifc.run_jit(LAE(SPEC), GAINS, reading)
    for mine, ref in ((got.a, a_e), (got.aux.x, x1), (got.v, x2)):
        np.testing.assert_allclose(np.asarray(mine), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_readings_hold_the_previous_period_edge(stages):
    enc, mt, stream, reading = stages
    assert not bool(reading.has_edge[0]) and float(reading.edge_count[0]) == float(enc.counts[0])
    np.testing.assert_array_equal(np.asarray(reading.has_edge[1:]), np.asarray(enc.has_edge[:-1]))
    np.testing.assert_array_equal(np.asarray(reading.edge_tick[1:]), np.asarray(enc.edge_tick[:-1]))
    np.testing.assert_array_equal(np.asarray(reading.v), np.asarray(mt.v))
    assert not np.asarray(reading.edges.valid[0]).any()
    np.testing.assert_array_equal(np.asarray(reading.edges.tick[1:]), np.asarray(stream.tick[:-1]))


def test_equal_configurations_are_equal_and_hashable():
    for name, (estimator, _, _) in CASES.items():
        ifc.check_estimator(estimator)
        again = type(estimator)(*estimator)
        assert again == estimator and hash(again) == hash(estimator), name
    assert Combined(SPEC, hysteresis=0.2) != Combined(SPEC)
    assert timestamp.Timestamp(SPEC).needs_edge_slots == 128 and LAE(SPEC).needs_edge_slots == 0
    assert len({LAE(SPEC), LAE(SPEC), ND(SPEC)}) == 2


def test_bad_estimator_raises():
    with pytest.raises(ValueError, match="estimator must have an init method"):
        ifc.check_estimator(object())
    with pytest.raises(ValueError, match="rule must be one of"):
        ifc.run(Combined(SPEC, rule="soft"), CombinedGains(GAINS, SWITCH), ifc.Reading(jnp.zeros(3)))
    with pytest.raises(ValueError, match="hysteresis must be"):
        ifc.run(Combined(SPEC, hysteresis=-1.0), CombinedGains(GAINS, SWITCH), ifc.Reading(jnp.zeros(3)))


@pytest.mark.parametrize("name", ["lae", "combined_smooth", "lae_edge", "pll", "kalman", "levant", "foaw"])
def test_new_gains_do_not_recompile(name, stages):
    estimator, params, _ = CASES[name]
    reading = stages[3]
    traces = []

    @jax.jit
    def f(p):
        traces.append(1)
        return ifc.run(estimator, p, reading).a

    params = _cast(params, jnp.float64)  # concrete arrays: new values, same types
    a1 = f(params)
    a2 = f(jax.tree_util.tree_map(lambda x: 2.5 * x, params))
    assert len(traces) == 1 and f._cache_size() == 1
    assert not np.allclose(np.asarray(a1), np.asarray(a2))
    before = ifc.run_jit._cache_size()
    ifc.run_jit(estimator, params, reading)
    ifc.run_jit(estimator, jax.tree_util.tree_map(lambda x: 0.9 * x, params), reading)
    assert ifc.run_jit._cache_size() <= before + 1  # at most this configuration's first compilation


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("name", sorted(CASES))
def test_float32_and_float64_are_preserved(name):
    estimator, params, _ = CASES[name]
    for dtype in (jnp.float32, jnp.float64):
        reading = _stages(dtype)[3]
        p = None if params is None else _cast(params, dtype)
        out = ifc.run_jit(estimator, p, reading)
        assert out.a.dtype == dtype and out.v.dtype == dtype, (name, dtype)
        assert np.isfinite(np.asarray(out.a)).all()
