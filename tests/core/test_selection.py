"""Tests of lae_jax.selection: the combined rule is exported only when clearly better than its LAE."""
import numpy as np
import pytest

from lae_jax.selection import bootstrap_ratio, profile_sums, select_estimator


def _sums(rng, n_profiles, ratio, spread):
    """Per-profile squared-error sums of a reference and of an estimator ``ratio`` times its RMS."""
    ref = rng.uniform(0.5, 2.0, n_profiles)
    other = ref * ratio**2 * rng.lognormal(0.0, spread, n_profiles)
    return other, ref


def test_combined_chosen_when_clearly_better():
    rng = np.random.default_rng(1)
    ss_c, ss_l = _sums(rng, 48, 0.8, 0.05)
    sel = select_estimator(ss_c, ss_l, np.full(48, 2400))
    assert sel.estimator == "combined"
    assert sel.ratio == pytest.approx(np.sqrt(ss_c.sum() / ss_l.sum()))
    assert sel.ci_low < sel.ratio < sel.ci_high < 1.0
    assert "combined" in sel.reason and f"{sel.ratio:.4f}" in sel.reason


def test_lae_chosen_when_gain_too_small():
    rng = np.random.default_rng(2)
    ss_c, ss_l = _sums(rng, 48, 0.99, 0.001)  # significant but only 1 % better
    sel = select_estimator(ss_c, ss_l, np.full(48, 2400))
    assert sel.ci_high < 1.0 and sel.ratio > 0.97
    assert sel.estimator == "lae" and "not 3 % below" in sel.reason


def test_lae_chosen_when_not_significant():
    # better on average by 10 %, but one profile where the combined is much worse: the
    # paired interval reaches 1
    ss_l = np.ones(12)
    ss_c = np.full(12, 0.5)
    ss_c[0] = 4.6
    sel = select_estimator(ss_c, ss_l, np.full(12, 100))
    assert sel.ratio <= 0.97 and sel.ci_high >= 1.0
    assert sel.estimator == "lae" and "interval reaches 1" in sel.reason


def test_the_same_rule_under_other_names():
    """The default run's blend-or-design choice: the candidate and incumbent are named, the rule the same."""
    rng = np.random.default_rng(1)
    ss_b, ss_d = _sums(rng, 48, 0.8, 0.05)
    names = ("lae_edge_blend", "lae")
    sel = select_estimator(ss_b, ss_d, np.full(48, 2400), names=names)
    plain = select_estimator(ss_b, ss_d, np.full(48, 2400))
    assert (sel.estimator, sel.candidate, sel.incumbent) == ("lae_edge_blend", *names)
    assert (sel.ratio, sel.ci_low, sel.ci_high, sel.rms_candidate) == (plain.ratio, plain.ci_low, plain.ci_high,
                                                                       plain.rms_candidate)
    assert "(lae_edge_blend)" in sel.reason and "combined" not in sel.reason
    kept = select_estimator(ss_d, ss_b, np.full(48, 2400), names=names)  # the candidate worse: the incumbent
    assert kept.estimator == "lae" and "not 3 % below lae" in kept.reason


def test_bootstrap_is_paired_and_seeded():
    rng = np.random.default_rng(3)
    ss = rng.uniform(0.1, 3.0, 20)
    r, lo, hi = bootstrap_ratio(ss, ss)  # identical estimators: every resample gives exactly 1
    assert r == lo == hi == pytest.approx(1.0)
    other = ss * rng.uniform(0.5, 1.5, 20)
    assert bootstrap_ratio(other, ss, seed=4) == bootstrap_ratio(other, ss, seed=4)


def test_profile_sums():
    a = np.array([[1.0, 0.0], [2.0, 1.0], [0.0, 5.0]])
    truth = np.zeros((3, 2))
    mask = np.array([[True, True], [True, False], [False, True]])
    ss, n = profile_sums(a, truth, mask)
    np.testing.assert_allclose(ss, [5.0, 25.0])
    np.testing.assert_allclose(n, [2, 2])


@pytest.mark.parametrize("args, match", [
    ((np.ones(3), np.ones(2)), "same length"),
    ((np.ones(3), np.zeros(3)), "sums to 0"),
    ((np.array([1.0, np.nan]), np.ones(2)), "ss_num"),
])
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        bootstrap_ratio(*args)
    with pytest.raises(ValueError, match="min_gain"):
        select_estimator(np.ones(3), np.ones(3), np.ones(3), min_gain=1.0)
