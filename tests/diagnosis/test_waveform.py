"""Waveform fits on signals without the shape they look for."""

import numpy as np
import pytest

from lae_jax.diagnosis import waveform as wf


@pytest.mark.parametrize("level, chosen", [(0.0, "none"), (3.0, "bias")])
def test_a_constant_signal_fits_every_waveform_and_is_chosen_as_the_simplest(level, chosen):
    # a level without two values has no two-level split: the square-wave search scored -inf
    # everywhere and used to stop with an AttributeError (diagnose-bench --duration 2)
    t = np.arange(500) * 1e-3
    r = np.full(500, level)
    w = np.ones(500, bool)
    fits = wf.fit_all(t, r, w, 1e-3)
    assert np.allclose(fits["square"].prediction, level, atol=1e-12)
    assert wf.choose(fits, r, w) == chosen


def test_a_record_too_short_for_any_fit_is_refused_by_name():
    t = np.arange(5) * 1e-3
    with pytest.raises(ValueError, match="at least 10 samples"):
        wf.fit(t, np.zeros(5), np.ones(5, bool), 1e-3, "square")
