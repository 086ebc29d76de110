"""The paper's claims, checked as properties of `lae-tune paper`'s results and traces."""
import json

import numpy as np
import pytest

from lae_jax.params import encoder_spec
from tuning.cli import main
from tuning.paper.open_loop import run_profile

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

METHODS = ("nd", "lae_50hz", "lae_150hz", "combined")
FIELDS = ("rms_all", "rms_low_acceleration", "rms_low_velocity")


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out), "--quiet"]) == 0
    return out


def test_results_json_layout(paper_out):
    results = json.loads((paper_out / "results.json").read_text())
    table = results["open_loop"]
    assert set(table) == {"sine_1hz", "sine_5hz", "eq12"}
    for entry in table.values():
        assert entry["max_window_us"] > 0
        for method in METHODS:
            for field in FIELDS:
                assert np.isfinite(entry[method][field]) and entry[method][field] >= 0


def test_every_figure_is_written(paper_out):
    for fig in ("fig3", "fig5", "fig6", "fig7", "fig10", "fig12", "fig13"):
        data = (paper_out / f"{fig}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_nd_is_several_times_worse_than_lae_at_low_acceleration(paper_out):
    """Paper Figs. 5 and 10: on the 1 Hz sine ND is useless where the acceleration is small."""
    s1 = json.loads((paper_out / "results.json").read_text())["open_loop"]["sine_1hz"]
    assert s1["nd"]["rms_low_acceleration"] > 3 * s1["lae_50hz"]["rms_low_acceleration"]
    assert s1["nd"]["rms_low_velocity"] > 3 * s1["lae_50hz"]["rms_low_velocity"]


def test_wider_bandwidth_follows_the_staircase(paper_out):
    """Paper Fig. 12: at 150 Hz the LAE follows the count steps and is noisier than at 50 Hz."""
    s1 = json.loads((paper_out / "results.json").read_text())["open_loop"]["sine_1hz"]
    assert s1["lae_150hz"]["rms_low_acceleration"] > 2 * s1["lae_50hz"]["rms_low_acceleration"]


def test_mt_window_grows_to_several_periods_near_zero_velocity(paper_out):
    """Paper Fig. 3: the M/T window stretches to several Ts around the reversal."""
    results = json.loads((paper_out / "results.json").read_text())["open_loop"]
    Ts_us = encoder_spec().Ts * 1e6
    assert results["sine_1hz"]["max_window_us"] > 4 * Ts_us
    assert results["sine_5hz"]["max_window_us"] > 2 * Ts_us


def test_near_reversal_nd_errs_by_several_peaks_while_lae_stays_small():
    spec = encoder_spec()
    run = run_profile("sine_1hz", spec)
    t = np.asarray(run.truth.t)
    a_ref = np.asarray(run.truth.a)
    peak = np.abs(a_ref).max()
    near = (np.abs(t - 0.25) < 0.01) | (np.abs(t - 0.75) < 0.01)
    nd_err = np.abs(np.asarray(run.result.a_nd) - a_ref)[near].max()
    lae_err = np.abs(np.asarray(run.result.lae.a) - a_ref)[near].max()
    assert nd_err > 3 * peak
    assert lae_err < 0.3 * peak


def test_literal_combined_rule_routes_most_samples_to_the_lae(paper_out):
    """docs/design.md section 4: with the paper's thresholds most eq. (12) samples satisfy a condition."""
    eq12 = json.loads((paper_out / "results.json").read_text())["open_loop"]["eq12"]
    assert eq12["combined"]["lae_fraction"] > 0.8


def test_closed_loop_results_and_figures(paper_out):
    results = json.loads((paper_out / "results.json").read_text())
    loop = results["closed_loop"]
    stop, rms = loop["stop_region_ms"], loop["rms_velocity_error"]
    assert set(stop) == set(rms) == {"pi", "pi_ka"}
    # paper Fig. 15: acceleration feedback through the LAE shortens the stop at reversal
    assert 25.0 < stop["pi"] < 45.0 and stop["pi_ka"] < stop["pi"] / 2
    assert loop["stop_region_floor_ms"]["pi"] > 0 and loop["stop_region_excess_ms"]["pi"] > 0
    assert all(np.isfinite(v) and v > 0 for v in rms.values())
    fr = results["frequency_response"]
    assert len(fr["pi"]["magnitude_db"]) == len(fr["freq_hz"])
    # tracking at the lowest frequency, roll-off of the PI loop at the highest
    assert abs(fr["pi"]["magnitude_db"][0]) < 1.0 and fr["pi"]["magnitude_db"][-1] < -10.0
    for fig in ("fig4", "fig11", "fig15", "frequency_response"):
        assert (paper_out / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
