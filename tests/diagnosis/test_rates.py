"""Rates of the diagnosis on both generators, several seeds per effect, and the failing rigs met.

Every effect each generator can hide is diagnosed on seeds 0 and 1 (8 s logs); the rates over
them must meet the bench's targets (:data:`tuning.diagnose.bench.TARGET_CORRECT` named correctly,
at most :data:`~tuning.diagnose.bench.TARGET_FALSE_ALARM` false alarms on clean logs).  The
rigs the full bench (five seeds) got wrong are kept below by seed, so that a change that fixes or
breaks one shows.  Minutes of work: behind the ``slow`` marker (``python -m pytest -q -m slow``).
"""
from functools import cache

import pytest

from tuning.diagnose.bench import GENERATOR_EFFECTS, TARGET_CORRECT, TARGET_FALSE_ALARM, run_case, summarise

pytestmark = pytest.mark.slow

SEEDS = (0, 1)
DURATION = 8.0


@cache
def _rows(generator: str) -> tuple:
    return tuple(run_case(seed, effect, DURATION, generator)
                 for effect in GENERATOR_EFFECTS[generator] for seed in SEEDS)


def _failures(rows) -> list:
    return [(r["effect"], r["seed"], r["outcome"], r["all_named"]) for r in rows
            if r["outcome"] not in ("correct", "none")]


@pytest.mark.parametrize("generator", ["synthetic", "independent"])
def test_rates_on_every_effect_meet_the_targets(generator):
    rows = _rows(generator)
    s = summarise(list(rows))
    assert s["hidden_logs"] == len(SEEDS) * (len(GENERATOR_EFFECTS[generator]) - 1)
    assert s["none_logs"] == len(SEEDS)
    assert s["within_tolerance_rate"] >= TARGET_CORRECT, _failures(rows)
    assert s["false_alarm_rate"] <= TARGET_FALSE_ALARM, _failures(rows)
    assert s["outcomes"]["error"] == 0, [r.get("error") for r in rows if r["outcome"] == "error"]


#: Rigs the five-seed bench gets wrong, with what goes wrong: open limits of the diagnosis, kept
#: as strict expected failures so that the day one is fixed the test says so.
MET = [
    ("synthetic", "input_delay", 2, "a delay at the bottom of its range is missed (named none)"),
    ("independent", "encoder_cyclic", 3, "the encoder cyclic error is missed (named none)"),
    ("independent", "position_force", 3, "the position force is named cogging first, then position_force"),
    ("independent", "cogging", 3, "the cogging period is fitted 2.7 % off (tolerance 1 %)"),
]


@pytest.mark.parametrize("generator, effect, seed, what",
                         [pytest.param(*m, marks=pytest.mark.xfail(strict=True, reason=m[3])) for m in MET],
                         ids=[f"{g}-{e}-{s}" for g, e, s, _ in MET])
def test_a_rig_met_failing_is_diagnosed(generator, effect, seed, what):
    row = run_case(seed, effect, DURATION, generator)
    assert row["outcome"] == "correct", (what, row["outcome"], row["all_named"], row.get("errors"))
