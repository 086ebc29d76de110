"""Low-speed evidence: sticks, reversal windows, their re-simulation against the NumPy oracle, and a
Stribeck hump fitted where it acts (recovered, and no gain on a log without one)."""
from functools import cache

import numpy as np
import pytest

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import lowspeed as ls
from lae_jax.diagnosis import synthetic as hd
from lae_jax.diagnosis.resimulate import controller_output
from lae_jax.io.model_file import check_model, rig_model
from lae_jax.plant import effects as ef
from lae_jax.reference import rigsim as rr

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

#: Long enough for a few reversals and stops in the held-out block (the last 30 %).
DURATION = 24.0
#: A strong hump: break-away twice the Coulomb level, vs = 4 mm/s.
STATIC, VS = 2 * hd.COULOMB, 4e-3
MIN_GAIN = 0.02  # as the search: significant when the 95 % upper bound of the ratio is below 0.98


def _nominal():
    return rig_model(check_model(hd.nominal_tables()))


@cache
def _case(hump: bool, duration=DURATION, seed=0):
    truth = _nominal()._replace(stribeck=ef.Stribeck(STATIC, VS)) if hump else _nominal()
    case = hd.case_with_truth(seed, "stribeck", truth, duration)
    model = check_model(case.model)
    prep = idf.prepare(case.log.t, case.log.x, case.log.u, case.log.Ts, u_law=controller_output(case.log, model),
                       u_max=model["controller"]["u_max"])
    return case, model, prep


@cache
def _fit(hump: bool):
    case, model, prep = _case(hump)
    return ls.fit_stribeck_lowspeed(case.log, model, prep, _nominal())


def test_sticks_hold_the_break_away_force_of_the_truth():
    case, _, prep = _case(True)
    nominal = _nominal()
    sticks = ls.stick_events(prep, nominal)
    assert sticks.start.size >= 3
    assert np.all(sticks.duration_s >= ls.STICK_S) and set(np.unique(sticks.sign)) <= {-1.0, 1.0}
    x = prep.x_measured
    for s, e, sign in zip(sticks.start, sticks.stop, sticks.sign):
        assert np.ptp(x[s:e]) == 0 and x[e] != x[e - 1] and np.sign(x[e] - x[e - 1]) == sign
    # each departure is pulled by at least the truth's break-away force (it held until then), and
    # not much more (the reading changes within a count of motion)
    pull = sticks.sign * sticks.breakaway
    assert np.all(pull > 0.95 * STATIC) and np.median(pull) < 1.25 * STATIC
    np.testing.assert_allclose(sticks.model_level, sticks.sign * hd.COULOMB)
    # the model the log was made with sees its own level
    truth = ls.stick_events(prep, case.truth)
    np.testing.assert_allclose(truth.model_level, truth.sign * STATIC)


def test_windows_cover_the_slow_samples_and_keep_to_their_block():
    _, _, prep = _case(True)
    speed = ls.WINDOW_SPEED_FRACTION * float(np.percentile(np.abs(prep.v), 99))
    w = ls.reversal_windows(prep)
    n = prep.t.size
    split = int(round(idf.TRAIN_FRACTION * n))
    assert np.all(w.stop > w.start) and np.all(w.start[1:] >= w.stop[:-1])
    assert np.all((w.stop - w.start) * prep.Ts <= ls.MAX_WINDOW_S + prep.Ts)
    assert np.array_equal(w.held, w.start >= split) and np.all(w.held | (w.stop <= split))
    inside = np.zeros(n, bool)
    for s, e in zip(w.start, w.stop):
        inside[s:e] = True
    slow = np.abs(prep.v) < speed
    # outside the windows a slow sample is in a stick's inside or in a window across the split
    x = prep.x_measured
    held_still = np.r_[False, x[1:] == x[:-1]]
    near_split = np.abs(np.arange(n) - split) < int(ls.MAX_WINDOW_S / prep.Ts) + int(0.5 / prep.Ts)
    assert np.all(inside | ~slow | held_still | near_split)
    assert w.held.sum() >= 5 and (~w.held).sum() >= 5
    with pytest.raises(ValueError, match="speed must be > 0"):
        ls.reversal_windows(prep, speed=0.0)


def test_window_errors_match_the_numpy_oracle_per_window():
    """The batched windows against lae_jax.reference.rigsim.open_loop, window by window, on a rig
    with a delay and an encoder error (whose history and start inversion the windows handle)."""
    case, model, prep = _case(True, duration=4.0)
    rig = case.truth._replace(input_delay=2.5 * case.log.Ts, encoder_cyclic=ef.Periodic(2e-6, 0.013, 0.4))
    w = ls.reversal_windows(prep)
    w = ls.Windows(w.start[:4], w.stop[:4], w.held[:4])
    got = ls.reversal_error(case.log, model, rig, prep, w)
    spec = ls._spec(case.log, model)
    for k, (s, e) in enumerate(zip(w.start, w.stop)):
        x0 = rr._invert(float(case.log.x[s]), rig.encoder_cyclic)
        sim = rr.open_loop(rig, spec, case.log.u[s:e], x0, float(prep.v[s]))["x"]
        sim = sim + np.array([rr._sin_term(xi, rig.encoder_cyclic) for xi in sim])
        want = np.sqrt(np.mean((sim - case.log.x[s:e]) ** 2))
        assert got[k] == pytest.approx(want, rel=1e-6, abs=1e-12), k


def test_a_strong_hump_is_recovered_where_it_acts_and_the_held_out_reversals_improve():
    fit = _fit(True)
    assert float(fit.rig.stribeck.static) == pytest.approx(STATIC, rel=0.10)
    assert float(fit.rig.stribeck.velocity) == pytest.approx(VS, rel=0.25)
    assert fit.vs_grid[0] == pytest.approx(hd.PAPER_RESOLUTION / hd.PAPER_TS)
    # only the hump moved
    assert fit.rig._replace(stribeck=_nominal().stribeck) == _nominal()
    held = fit.windows.held
    ratio, lo, hi = ls.window_ratio(fit.errors_base[held], fit.errors_cand[held])
    assert lo <= ratio <= hi < 1 - MIN_GAIN
    case, model, prep = _case(True)
    rig, base, cand = ls.stribeck_candidate(case.log, model, prep, _nominal())
    assert rig == fit.rig
    np.testing.assert_array_equal(base, fit.errors_base[held])
    np.testing.assert_array_equal(cand, fit.errors_cand[held])


def test_without_a_hump_the_candidate_gains_nothing_significant():
    fit = _fit(False)
    held = fit.windows.held
    _, _, hi = ls.window_ratio(fit.errors_base[held], fit.errors_cand[held])
    assert hi >= 1 - MIN_GAIN
    assert float(fit.rig.stribeck.static) < 1.1 * hd.COULOMB


def test_window_ratio_and_bad_input():
    base = np.array([1.0, 2.0, 3.0])
    assert ls.window_ratio(base, base) == (1.0, 1.0, 1.0)
    ratio, lo, hi = ls.window_ratio(base, 0.5 * base)
    assert ratio == pytest.approx(0.5) and lo == pytest.approx(0.5) and hi == pytest.approx(0.5)
    with pytest.raises(ValueError, match="same length"):
        ls.window_ratio(base, base[:2])
    _, _, prep = _case(True, duration=4.0)
    with pytest.raises(ValueError, match="stick_s must be > 0"):
        ls.stick_events(prep, _nominal(), stick_s=0.0)
    case, model, prep = _case(True, duration=4.0)
    empty = ls.Windows(np.zeros(0, int), np.zeros(0, int), np.zeros(0, bool))
    with pytest.raises(ValueError, match="windows is empty"):
        ls.reversal_error(case.log, model, _nominal(), prep, empty)
    with pytest.raises(ValueError, match="both blocks"):
        w = ls.reversal_windows(prep)
        ls.fit_stribeck_lowspeed(case.log, model, prep, _nominal(), windows=w._replace(held=np.zeros_like(w.held)))


def test_the_report_keeps_a_hump_the_reversals_confirm_and_none_without_one():
    for hump in (True, False):
        case, model, prep = _case(hump)
        nominal = _nominal()
        low, kept = ls.low_speed_report(case.log, model, prep, nominal, nominal, MIN_GAIN)
        rev, fit = low["reversals"], low["stribeck_lowspeed"]
        assert min(rev["windows_held"], rev["windows_train"]) >= ls.MIN_WINDOWS
        assert rev["ratio"] == 1.0 and rev["rmse_before"] == rev["rmse_after"] > 0  # final = nominal
        assert fit is not None and fit["significant"] == hump == (kept is not None)
        if hump:
            assert fit["static"] == pytest.approx(STATIC, rel=0.10) and fit["ratio_ci95"][1] < 1 - MIN_GAIN
            assert kept._replace(stribeck=nominal.stribeck) == nominal
            assert float(kept.stribeck.static) == fit["static"]
            # with the hump in the final model the reversals improve and nothing is fitted again
            again, none = ls.low_speed_report(case.log, model, prep, nominal, kept, MIN_GAIN)
            assert again["stribeck_lowspeed"] is None and none is None
            assert again["reversals"]["ratio_ci95"][1] < 1 - MIN_GAIN
        # not asked: not fitted
        skipped, none = ls.low_speed_report(case.log, model, prep, nominal, nominal, MIN_GAIN, fit_hump=False)
        assert skipped["stribeck_lowspeed"] is None and none is None


def test_a_short_log_has_too_few_windows_to_fit_a_hump():
    case, model, prep = _case(True, duration=4.0)
    low, kept = ls.low_speed_report(case.log, model, prep, _nominal(), _nominal(), MIN_GAIN)
    assert low["reversals"]["windows_held"] < ls.MIN_WINDOWS
    assert low["stribeck_lowspeed"] is None and kept is None


@pytest.mark.slow
def test_a_hump_the_force_search_does_not_offer_is_named_from_the_reversals(monkeypatch):
    """The wiring: with ``stribeck`` taken out of the search's candidates (a force residual that
    cannot see the hump, since it leaves the slow samples out), the diagnosis still names it, from
    the held-out reversals, with its parameters, and the extended model carries it."""
    from lae_jax.diagnosis import api
    from lae_jax.diagnosis.recovery import TOLERANCE, parameter_errors

    real = api.search

    def blind(*args, exclude=(), **kwargs):
        return real(*args, exclude=(*exclude, "stribeck"), **kwargs)

    monkeypatch.setattr(api, "search", blind)
    case, model, _ = _case(True)
    d = api.run_diagnosis(case.log, model)
    report = d.report
    assert "stribeck" in report["named"], report["summary"]
    hump = report["low_speed"]["stribeck_lowspeed"]
    assert hump["significant"] and report["effects"][-1]["test"] == "low_speed_reversals"
    errors = parameter_errors("stribeck", case.params, {"static": hump["static"], "velocity": hump["velocity"]})
    assert all(errors[k] <= TOLERANCE["stribeck"][k] for k in errors), errors
    assert d.extended["effects"]["stribeck"]["static"] == pytest.approx(hump["static"])
    assert "A Stribeck hump fitted at low speed" in report["summary"] and ": kept." in report["summary"]
