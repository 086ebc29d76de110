"""Progress bars with true totals: every stage's bar ends exactly at the total it announced.

And a search budget is honoured: the cross-entropy method never evaluates more than ``--budget``.
"""
import jax.numpy as jnp
import numpy as np
import pytest

from tuning.optim.search import cross_entropy, cross_entropy_plan


@pytest.mark.parametrize("budget", [4, 5, 8, 31, 32, 33, 100, 512, 513, 4096])
def test_the_cross_entropy_plan_stays_within_the_budget(budget):
    iterations, population = cross_entropy_plan(budget)
    assert 4 <= population <= 64 and iterations >= 1
    assert iterations * population <= budget
    assert iterations * population > budget - population  # what is left would not fill a generation


def test_the_default_budget_keeps_its_eight_generations_of_64():
    assert cross_entropy_plan(512) == (8, 64)
    assert cross_entropy_plan(256, 32) == (8, 32)  # the controller stage's


@pytest.mark.parametrize("bad", [0, 3, -1, 2.5, True, "8"])
def test_a_budget_too_small_for_one_generation_is_refused(bad):
    with pytest.raises(ValueError, match="budget must be an integer >= 4"):
        cross_entropy_plan(bad)


def test_the_search_evaluates_what_the_plan_says():
    calls = []

    def objective(thetas):
        calls.append(thetas.shape[0])
        return np.asarray(jnp.sum(thetas ** 2, axis=1))

    result = cross_entropy(objective, __import__("jax").random.PRNGKey(0), jnp.ones(3), np.ones(3, bool),
                           *cross_entropy_plan(32))
    assert result.evaluations == sum(calls) == 32


class Recorder:
    """A stand-in for a tqdm bar: records its total and what it was advanced by."""

    made = []

    def __init__(self, command, index, count, name, total, disable=False):
        self.desc, self.total, self.n, self.closed = f"{command} {index}/{count}: {name}", total, 0, False
        Recorder.made.append(self)

    def update(self, n=1):
        assert not self.closed, self.desc
        self.n += n

    def close(self):
        self.closed = True


@pytest.fixture
def bars(monkeypatch):
    import tuning.optim.controller_tune as ct
    import tuning.optim.tune as tu

    Recorder.made = []
    monkeypatch.setattr(tu, "stage_bar", Recorder)
    monkeypatch.setattr(ct, "stage_bar", Recorder)
    return Recorder.made


SMALL = ["--quiet", "--profiles", "2", "--duration", "0.2", "--budget", "8", "--grad-steps", "2", "--eval-profiles", "2"]
LOOP = ["--plants", "2", "--ka-grid", "3", "--ka-steps", "1", "--eval-plants", "2"]


@pytest.mark.slow  # three small tunings end to end
@pytest.mark.parametrize("extra, stages", [
    (LOOP, ["tune 1/4: open-loop search", "tune 2/4: validation, blend and loop designs", "tune 3/4: Ka grid"]),
    (["--tune-controller", *LOOP], ["tune 1/4: open-loop search", "tune 2/4: validation, blend", "tune 3/4: controller stage"]),
    (["--estimator", "kalman"], ["tune kalman 1/1: search"]),
])
def test_every_stage_ends_at_its_total(tmp_path, bars, extra, stages):
    from tuning.cli import main

    assert main(["tune", "--out", str(tmp_path / "out"), *SMALL, *extra]) == 0
    assert [b.desc for b in bars] == stages
    for b in bars:
        assert b.closed and b.total > 0 and b.n == b.total, (b.desc, b.n, b.total)
