"""The blend in the default run: its noise check and the gate it puts on the export (tuning.optim.blend_stage)."""
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from lae_jax.params import encoder_spec
from lae_jax.selection import Selection
from tuning.optim import blend_stage as bs

jax.config.update("jax_enable_x64", True)

SPEC = encoder_spec()
#: A blend as the default run tunes it on the paper rig (the fast LAE on its damping box).
QUIET = {"wb_hz": 137.6, "zeta": 0.301, "slow_wb_hz": 75.7, "slow_zeta": 0.39, "speed_scale": 0.198,
         "floor": 0.0205, "smoothing": 0.1}
#: The same LAEs with noise levels at the bottom of their boxes: the fast LAE's noise passes.
LEAKY = {**QUIET, "speed_scale": 1e-3, "floor": 1e-5}


def test_at_constant_speed_the_blend_is_its_slow_lae():
    """Noise only (zero true acceleration): the weight stays 0, the output is the slow LAE's exactly,
    so the blend's noise gain is the slow LAE's peak, within the 3 dB bound the fast LAE exceeds."""
    n = bs.noise_check(QUIET, SPEC, 0.1, n_periods=1000)
    assert n["fast_peak_db"] > n["limit_db"] >= n["slow_peak_db"]
    assert n["fast_fraction"] == 0.0 and n["rms_over_slow"] == 1.0 and n["fast_rms_over_slow"] > 2.0
    assert n["noise_gain_db"] == n["slow_peak_db"] and n["bounded"]


def test_a_blend_that_passes_the_fast_noise_is_not_exported(monkeypatch):
    leak = bs.noise_check(LEAKY, SPEC, 0.1, n_periods=1000)
    assert leak["fast_fraction"] > 0.1 and leak["rms_over_slow"] > 1.2 and not leak["bounded"]
    # validation prefers it, the noise check refuses it: the M/T design stays the reported estimator
    monkeypatch.setattr(bs, "tune_blend", lambda *a, **k: {"values": dict(LEAKY)})
    chosen = Selection("lae_edge_blend", "lae_edge_blend", "lae", 0.1, 0.2, 0.5, 0.4, 0.6, "preferred")
    monkeypatch.setattr(bs, "blend_or_design", lambda *a, **k: chosen)
    training = SimpleNamespace(a_true=np.zeros((500, 2)))  # the check runs its own length
    values, report = bs.blend_stage(training, None, None, "lae", SPEC, 0, 4, 1, 0.1)
    assert values is None and report["exported"] is False and "noise" in report["why_not"]
    monkeypatch.setattr(bs, "tune_blend", lambda *a, **k: {"values": dict(QUIET)})
    values, report = bs.blend_stage(training, None, None, "lae", SPEC, 0, 4, 1, 0.1)
    assert values == QUIET and report["exported"] is True and "why_not" not in report


def test_noise_check_needs_runs_longer_than_the_settling():
    with pytest.raises(ValueError, match="settling"):
        bs.noise_check(QUIET, SPEC, 0.1, n_periods=bs.NOISE_SETTLE)
