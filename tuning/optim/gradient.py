"""Gradient tuning with optax: Adam, gradient clipping, a NaN guard, and an annealed switch.

The objective is evaluated with the smooth switching rule whose temperature falls geometrically
from ``t_start`` to ``t_end`` over the run, so early steps see useful gradients and late steps
optimise almost the hard rule; the hard objective is recorded along the way and the best hard
point is returned (tuned gains are always judged by the hard rule).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax


class GradientResult(NamedTuple):
    """Outcome of a gradient run.

    Attributes
    ----------
    theta : numpy.ndarray [5]
        Best point by the hard objective.
    value : float
        Its hard objective.
    evaluations : int
        Gradient evaluations spent.
    history : list of (int, float, float)
        ``(step, surrogate value, hard value)`` at each recorded step.
    """

    theta: np.ndarray
    value: float
    evaluations: int
    history: list


def annealing(steps: int, t_start: float = 1.0, t_end: float = 0.02) -> Callable:
    """Geometric temperature schedule of the smooth switching rule.

    Parameters
    ----------
    steps : int
        Length of the run.
    t_start, t_end : float
        First and last temperature, > 0.

    Returns
    -------
    callable
        ``step -> temperature``.
    """
    if not (t_start > 0 and t_end > 0):
        raise ValueError(f"temperatures must be > 0, got {t_start!r}, {t_end!r}")
    ratio = (t_end / t_start) ** (1.0 / max(steps - 1, 1))
    return lambda step: t_start * ratio**step


def make_optimizer(learning_rate: float = 0.05, clip: float = 1.0) -> optax.GradientTransformation:
    """Adam behind global-norm clipping, skipping any update whose gradient is not finite.

    Parameters
    ----------
    learning_rate : float
        Adam step size in unconstrained units.
    clip : float
        Global-norm clip of the gradient.

    Returns
    -------
    optax.GradientTransformation
    """
    return optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip), optax.adam(learning_rate)), 10)


def make_step(surrogate: Callable, learning_rate: float = 0.05) -> Callable:
    """The compiled optimiser step of :func:`gradient_tune`, to share between runs on one surrogate.

    Parameters
    ----------
    surrogate : callable
        ``(theta, temperature) -> scalar``, differentiable.
    learning_rate : float
        Adam step size.

    Returns
    -------
    callable
        ``(theta, state, temperature, active) -> (theta, state, value)``, jitted; ``state`` is
        ``make_optimizer(learning_rate).init(theta)``.
    """
    opt = make_optimizer(learning_rate)

    @jax.jit
    def step(theta, state, temperature, active):
        value, grad = jax.value_and_grad(surrogate)(theta, temperature)
        grad = jnp.where(active, grad, 0.0)
        updates, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, updates), state, value

    return step


def gradient_tune(surrogate: Callable, hard: Callable, theta0, active, steps: int = 60, learning_rate: float = 0.05,
                  t_start: float = 1.0, t_end: float = 0.02, record_every: int = 5, progress=None,
                  step: Callable | None = None) -> GradientResult:
    """Minimise ``surrogate(theta, temperature)`` from ``theta0`` over the active gains.

    Parameters
    ----------
    surrogate : callable
        ``(theta [5], temperature) -> scalar``, differentiable.
    hard : callable
        ``theta [5] -> scalar``, the hard objective used to pick the result.
    theta0 : array [5]
        Start (e.g. the best point of a batched search).
    active : bool array [5]
        Which gains move (the others' gradients are zeroed).
    steps : int
        Optimiser steps, >= 1.
    learning_rate : float
        Adam step size.
    t_start, t_end : float
        Temperature schedule.
    record_every : int
        Steps between evaluations of the hard objective.
    progress : tqdm, optional
        Progress bar updated per step.
    step : callable, optional
        :func:`make_step` of this ``surrogate`` and ``learning_rate`` (runs from several starts
        then compile it once); made here when None.

    Returns
    -------
    GradientResult
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    active = jnp.asarray(active)
    step = step or make_step(surrogate, learning_rate)
    schedule = annealing(steps, t_start, t_end)
    theta = jnp.asarray(theta0)
    theta = jnp.asarray(theta, theta.dtype)  # a strong type, as the updates return it: one compiled step
    state = make_optimizer(learning_rate).init(theta)
    best_theta, best_value = np.asarray(theta), float(hard(theta))
    history = []
    for i in range(steps):
        theta, state, value = step(theta, state, schedule(i), active)
        if i == 0:  # the first step's value is the surrogate at the start (no forward-only program)
            history.append((0, float(value), best_value))
        if progress is not None:
            progress.update(1)
        if (i + 1) % record_every == 0 or i + 1 == steps:
            h = float(hard(theta))
            history.append((i + 1, float(value), h))
            if h < best_value:
                best_theta, best_value = np.asarray(theta), h
    return GradientResult(best_theta, best_value, steps, history)
