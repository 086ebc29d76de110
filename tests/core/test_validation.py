import numpy as np
import pytest

from lae_jax.validation import (
    check_finite_array,
    check_nonnegative,
    check_open_interval,
    check_positive,
    check_uniform_time,
)


def test_messages_name_parameter_value_and_range():
    with pytest.raises(ValueError, match=r"Ts must be finite and > 0 s, got -1\.0"):
        check_positive("Ts", -1.0, "s")
    with pytest.raises(ValueError, match=r"Ka must be finite and >= 0, got -2\.0"):
        check_nonnegative("Ka", -2.0)
    with pytest.raises(ValueError, match=r"zeta must lie in \(0, 5\), got 7\.0"):
        check_open_interval("zeta", 7.0, 0.0, 5.0)
    with pytest.raises(ValueError, match="must be a number, got NaN"):
        check_positive("wb_hz", float("nan"))
    with pytest.raises(ValueError, match="must be a real number"):
        check_positive("wb_hz", "fast")


def test_finite_array_reports_first_bad_index():
    x = np.zeros(10)
    x[7] = np.inf
    with pytest.raises(ValueError, match=r"x must be finite everywhere; found 1 NaN/inf value\(s\), first at index 7 "
                                         r"\(value inf\)"):
        check_finite_array("x", x)
    with pytest.raises(ValueError, match=r"first at index \(1, 2\) \(value nan\)"):  # 2-D: the index pair
        check_finite_array("x", np.where(np.arange(6).reshape(2, 3) == 5, np.nan, 0.0))


def test_uniform_time_accepts_jitter_and_returns_step():
    t = np.arange(1000) * 1e-3 + np.random.default_rng(0).uniform(-2e-8, 2e-8, 1000)
    assert check_uniform_time("t", t, Ts=1e-3) == pytest.approx(1e-3, rel=1e-6)


@pytest.mark.parametrize(
    "t, match",
    [
        (np.array([0.0, 1.0, 1.0, 2.0]), "strictly increasing"),
        (np.array([0.0, 2.0, 1.0, 3.0]), "strictly increasing"),
        (np.array([0.0, 1.0, 2.5, 3.0]), "uniformly spaced"),
        (np.array([0.0, np.nan, 2.0]), "finite"),
        (np.array([[0.0, 1.0]]), "1-D"),
    ],
)
def test_bad_time_raises(t, match):
    with pytest.raises(ValueError, match=match):
        check_uniform_time("t", t)


def test_time_step_must_match_Ts():
    with pytest.raises(ValueError, match="Ts"):
        check_uniform_time("t", np.arange(10) * 2e-3, Ts=1e-3)
