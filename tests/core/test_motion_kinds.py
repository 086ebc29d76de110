"""Tests of lae_jax.motion_kinds: exact truth of every kind, peak speed, and disjoint data sets."""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lae_jax import motion_kinds as mk  # noqa: E402
from lae_jax.estimation_set import estimation_set  # noqa: E402
from lae_jax.params import encoder_spec  # noqa: E402

H = 40e-6
T = np.arange(25001) * H  # 1 s on the 40 us sub-step grid
EPS = np.finfo(float).eps


def _fd_error_and_bound(f, df, h):
    """Central-difference error of ``f`` against ``df`` and its bound h^2/6 max|f'''| + rounding.

    ``f'''`` is the second derivative of ``df``, taken by a second difference of the exact ``df``.
    """
    fd = (f[2:] - f[:-2]) / (2 * h)
    err = np.abs(fd - df[1:-1])
    third = np.abs(df[2:] - 2 * df[1:-1] + df[:-2]) / h**2
    bound = 1.5 * h**2 / 6 * third.max() + 8 * EPS * np.abs(f).max() / h
    return err.max(), bound


@pytest.mark.parametrize("kind", mk.KINDS)
def test_truth_is_exact(kind):
    batch = mk.motion_batch(jax.random.PRNGKey(3), kind, 4, T)
    x, v, a = (np.asarray(getattr(batch, f)) for f in ("x", "v", "a"))
    assert x.shape == (T.size, 4) and np.allclose(x[0], 0.0)
    for f, df in ((x, v), (v, a)):
        err, bound = _fd_error_and_bound(f, df, H)
        assert err <= bound, (kind, err, bound)
    # peak speed is a parameter: never above it, and it scales the motion
    assert np.abs(v).max() <= 0.1 * (1 + 1e-12)
    slow = mk.motion_batch(jax.random.PRNGKey(3), kind, 4, T, vmax=0.02)
    assert np.abs(np.asarray(slow.v)).max() <= 0.02 * (1 + 1e-12)
    np.testing.assert_allclose(np.asarray(slow.v), 0.2 * v, rtol=1e-9, atol=1e-15)


def test_kinds_have_their_character():
    p2p = np.asarray(mk.motion_batch(jax.random.PRNGKey(1), "point_to_point", 8, T).v)
    assert (np.mean(p2p == 0.0, axis=0) > 0.02).all()  # dwells at exactly zero speed
    cs = np.asarray(mk.motion_batch(jax.random.PRNGKey(1), "constant_speed", 64, T).v)
    assert (np.abs(cs).min(axis=0) > 0).all()  # no reversal in a run
    assert np.abs(cs).max(axis=0).min() < 0.005  # some runs at very low speed
    ripple = (np.abs(cs).max(axis=0) - np.abs(cs).min(axis=0)) / np.abs(cs).mean(axis=0)
    assert (ripple > 0.01).all() and (ripple < 0.7).all()
    ms = np.asarray(mk.motion_batch(jax.random.PRNGKey(1), "multi_sine", 8, T).v)
    assert (np.abs(ms).max(axis=0) >= 0.02 - 1e-12).all()


def test_one_motion_is_a_batch_column():
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    batch = mk.motion_batch(jax.random.PRNGKey(5), "multi_sine", 3, T[:2501])
    one = mk.motion(keys[1], "multi_sine", T[:2501])
    np.testing.assert_array_equal(np.asarray(one.a), np.asarray(batch.a[:, 1]))


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_sets_are_disjoint_and_fixed():
    spec = encoder_spec()
    seed = 0
    training_key, _ = jax.random.split(jax.random.PRNGKey(seed))  # as tuning draws it
    keys = {"training": training_key, "validation": mk.validation_key(seed),
            "test": jax.random.fold_in(jax.random.PRNGKey(0), mk.TEST_SUITE_TAG)}
    raw = {name: tuple(np.asarray(jax.random.key_data(k)).ravel()) for name, k in keys.items()}
    assert len(set(raw.values())) == 3
    val = mk.motion_set(mk.validation_key(seed), 2, 2500, spec)
    test = mk.test_suite(spec, 2, 2500)
    again = mk.test_suite(spec, 2, 2500)
    train = estimation_set(training_key, 6, 2500, spec)
    np.testing.assert_array_equal(np.asarray(test.data.counts), np.asarray(again.data.counts))
    assert test.kinds == val.kinds == mk.KINDS and list(test.kind) == [0, 0, 1, 1, 2, 2]
    # no profile of one set appears in another
    cols = lambda s: {tuple(np.round(np.asarray(s.a_true[:, i]), 12)) for i in range(s.a_true.shape[1])}  # noqa: E731
    assert not cols(val.data) & cols(test.data)
    assert not cols(train) & (cols(val.data) | cols(test.data))
    phases = np.asarray(val.data.offsets)
    assert ((phases >= 0) & (phases < spec.resolution)).all() and np.unique(phases).size == phases.size


@pytest.mark.parametrize("call, match", [
    (lambda: mk.motion(jax.random.PRNGKey(0), "burst", T[:100]), "kind"),
    (lambda: mk.motion(jax.random.PRNGKey(0), "multi_sine", T[:100], vmax=0.0), "vmax"),
    (lambda: mk.motion(jax.random.PRNGKey(0), "multi_sine", T[:100][::-1]), "t must"),
    (lambda: mk.motion_batch(jax.random.PRNGKey(0), "multi_sine", 0, T[:100]), "n must"),
    (lambda: mk.motion_set(jax.random.PRNGKey(0), 1, 100, encoder_spec()), "n_periods"),
    (lambda: mk.motion_set(jax.random.PRNGKey(0), 1, 250, encoder_spec(), kinds=("multi_sine",) * 2), "kinds"),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
