"""Batched search over the tuning space: random search and the cross-entropy method.

Both evaluate candidates with the hard rule (what is reported), in vmapped batches, and keep a
history of the best value against the number of evaluations so the report can compare them with
the gradient run.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.devices import over_devices
from tuning.optim.space import from_unconstrained


class SearchResult(NamedTuple):
    """Outcome of a search.

    Attributes
    ----------
    theta : numpy.ndarray [5]
        Best unconstrained point.
    value : float
        Its objective.
    evaluations : int
        Objective evaluations spent.
    history : list of (int, float)
        Best value so far after each batch, against evaluations.
    thetas : numpy.ndarray [n, 5]
        Every point evaluated.
    values : numpy.ndarray [n]
        Their objectives.
    """

    theta: np.ndarray
    value: float
    evaluations: int
    history: list
    thetas: np.ndarray
    values: np.ndarray


def _evaluate(objective: Callable, thetas, batch: int):
    values = []
    for i in range(0, thetas.shape[0], batch):
        chunk = thetas[i : i + batch]
        pad = batch - chunk.shape[0]
        if pad:  # keep one compiled shape
            chunk = jnp.concatenate([chunk, jnp.repeat(chunk[-1:], pad, axis=0)])
        values.append(np.asarray(objective(chunk))[: batch - pad])
    vals = np.concatenate(values)
    return np.where(np.isfinite(vals), vals, np.inf)


def batched(objective_one: Callable) -> Callable:
    """Turn an objective of one ``theta`` into a jitted objective of a batch of them.

    Parameters
    ----------
    objective_one : callable
        ``theta [5] -> scalar``, written with JAX.

    Returns
    -------
    callable
        ``thetas [n, 5] -> values [n]``, the population split over every device
        (:func:`lae_jax.devices.over_devices`).
    """
    return jax.jit(lambda thetas: over_devices(jax.vmap(objective_one), (thetas,), (0,)))


def random_search(objective: Callable, key, theta0, active, n: int, batch: int = 64, scale: float = 2.5,
                  progress=None) -> SearchResult:
    """Uniform-in-the-bounds random search over the active gains.

    Parameters
    ----------
    objective : callable
        Batched objective ``thetas [n, 5] -> values [n]``.
    key : jax.Array
        PRNG key.
    theta0 : array [5]
        Values of the inactive gains (and the first candidate).
    active : bool array [5]
        Which gains move.
    n : int
        Candidates, >= 1.
    batch : int
        Candidates per compiled call.
    scale : float
        Candidates are ``theta0`` with active entries drawn uniformly in ``[-scale, scale]``
        (``sigmoid`` covers 8 % - 92 % of each range).
    progress : tqdm, optional
        Progress bar updated per batch.

    Returns
    -------
    SearchResult
    """
    if n < 1:
        raise ValueError(f"n (random-search candidates) must be >= 1, got {n!r}")
    active = jnp.asarray(active)
    draws = jax.random.uniform(key, (n, theta0.shape[0]), minval=-scale, maxval=scale)
    thetas = jnp.where(active, draws, theta0).at[0].set(theta0)
    values = _evaluate(objective, thetas, batch)
    if progress is not None:
        progress.update(n)
    best = np.minimum.accumulate(values)
    history = [(i + 1, float(best[i])) for i in range(batch - 1, n, batch)] + [(n, float(best[-1]))]
    i = int(np.argmin(values))
    return SearchResult(np.asarray(thetas[i]), float(values[i]), n, history, np.asarray(thetas), values)


def cross_entropy_plan(budget: int, population: int = 64) -> tuple:
    """Generations and population of a cross-entropy search held within ``budget`` evaluations.

    The population is a quarter of the budget (at least 4, at most ``population``), so a small
    budget still gets several generations, and ``generations * population <= budget``.

    Parameters
    ----------
    budget : int
        Most evaluations, >= 4 (a generation needs 4 candidates).
    population : int
        Largest population.

    Returns
    -------
    (int, int)
        ``(iterations, population)``.
    """
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 4:
        raise ValueError(f"budget must be an integer >= 4 (a cross-entropy generation needs 4 candidates), "
                         f"got {budget!r}")
    size = int(min(population, max(4, budget // 4)))
    return int(budget) // size, size


def cross_entropy(objective: Callable, key, theta0, active, iterations: int = 10, population: int = 64,
                  elite: float = 0.125, sigma0: float = 1.5, progress=None) -> SearchResult:
    """Cross-entropy method: refit a diagonal Gaussian to the elite of each population.

    Parameters
    ----------
    objective : callable
        Batched objective ``thetas [n, 5] -> values [n]``.
    key : jax.Array
        PRNG key.
    theta0 : array [5]
        Initial mean (inactive gains stay there).
    active : bool array [5]
        Which gains move.
    iterations : int
        Generations, >= 1.
    population : int
        Candidates per generation, >= 4.
    elite : float
        Fraction kept to refit the distribution.
    sigma0 : float
        Initial standard deviation in unconstrained units.
    progress : tqdm, optional
        Progress bar updated per generation.

    Returns
    -------
    SearchResult
    """
    if iterations < 1 or population < 4:
        raise ValueError(f"iterations must be >= 1 and population >= 4, got {iterations!r}, {population!r}")
    active = jnp.asarray(active)
    mean = jnp.asarray(theta0)
    sigma = jnp.where(active, sigma0, 0.0)
    n_elite = max(2, int(round(elite * population)))
    best_theta, best_value, history, seen, scores = np.asarray(theta0), np.inf, [], [], []
    for it, k in enumerate(jax.random.split(key, iterations)):
        thetas = mean + sigma * jax.random.normal(k, (population, mean.shape[0]))
        values = _evaluate(objective, thetas, population)
        seen.append(np.asarray(thetas))
        scores.append(values)
        order = np.argsort(values)
        if values[order[0]] < best_value:
            best_value, best_theta = float(values[order[0]]), np.asarray(thetas[order[0]])
        elites = thetas[order[:n_elite]]
        mean = jnp.where(active, elites.mean(axis=0), mean)
        sigma = jnp.where(active, elites.std(axis=0) + 0.05, 0.0)  # a floor keeps it exploring
        history.append(((it + 1) * population, best_value))
        if progress is not None:
            progress.update(population)
    return SearchResult(best_theta, best_value, iterations * population, history, np.concatenate(seen),
                        np.concatenate(scores))


def describe(theta, bounds=None) -> dict:
    """Gains of an unconstrained point, as plain floats.

    Parameters
    ----------
    theta : array [5]
        Unconstrained point.
    bounds : dict, optional
        Bounds of the space (:func:`tuning.optim.space.bounds_for`); default the paper's.

    Returns
    -------
    dict
    """
    return {k: float(v) for k, v in from_unconstrained(jnp.asarray(theta), bounds)._asdict().items()}
