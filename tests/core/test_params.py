import pytest

from lae_jax.params import encoder_spec


def test_paper_defaults():
    s = encoder_spec()
    assert (s.resolution, s.Ts, s.clock_period, s.substeps) == (0.5e-6, 400e-6, 1e-6, 10)
    assert s.ticks_per_period == 400 and s.ticks_per_substep == 40


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(resolution=0.0), "resolution must be finite and > 0"),
        (dict(resolution=-1e-6), "resolution"),
        (dict(Ts=0.0), "Ts must be finite and > 0"),
        (dict(Ts=-4e-4), "Ts"),
        (dict(clock_period=4e-4), "clock_period must be smaller than Ts"),
        (dict(clock_period=1e-3), "clock_period must be smaller than Ts"),
        (dict(clock_period=0.0), "clock_period"),
        (dict(clock_period=3e-6), "whole number of ticks"),
        (dict(substeps=0), "substeps must be an integer >= 1"),
        (dict(substeps=3), "substeps must divide"),
        (dict(resolution=float("nan")), "resolution"),
    ],
)
def test_bad_encoder_spec_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        encoder_spec(**kwargs)
