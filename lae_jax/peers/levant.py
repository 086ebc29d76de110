"""Levant's robust exact differentiator of second order: the sliding-mode peer of the LAE.

Continuous equations (Levant, "Higher-order sliding modes, differentiation and output-feedback
control", Int. J. Control 76(9/10), 2003), on the measured position ``x = (n(t_k) + 1/2)*R``
with ``e = z0 - x`` and a bound ``L`` on ``|jerk|`` (m/s^3)::

    z0' = -k0 |e|^(2/3) sign(e) + z1,   k0 = 3 L^(1/3)
    z1' = -k1 |e|^(1/3) sign(e) + z2,   k1 = 1.5*sqrt(3) L^(2/3)
    z2' = -k2 sign(e),                  k2 = 1.1 L

This is the non-recursive form of Levant's recursive differentiator with the standard gains
(3, 1.5, 1.1): there ``z1' = -1.5 L^(1/2) |z1 - v0|^(1/2) sign(z1 - v0) + z2`` with ``z1 - v0 =
3 L^(1/3) |e|^(2/3) sign(e)``, which is ``1.5*sqrt(3) L^(2/3) |e|^(1/3)`` (the only
dimensionally consistent power of ``L`` next to ``|e|^(1/3)``).

Discretisation: implicit Euler, ``n_sub`` steps of ``h = Ts/n_sub`` per sampling period, the
measured position interpolated linearly between ``x(t_{k-1})`` and ``x(t_k)`` (both known at
``t_k``; ``n_sub = 1`` uses ``x(t_k)`` only).  With ``e+`` the error after the step and ``s`` an
element of ``Sign(e+)`` (the set-valued sign: ``[-1, 1]`` at 0)::

    z2+ = z2 - h k2 s
    z1+ = z1 + h z2+ - h k1 |e+|^(1/3) s
    z0+ = z0 + h z1+ - h k0 |e+|^(2/3) s

Substituting gives one scalar equation for ``e+``.  With ``w = z0 + h z1 + h^2 z2 - x+`` (the
explicit prediction error), ``Lam = L h^3`` and ``|e+| = Lam rho^3``::

    |w| <= 1.1 Lam :  e+ = 0,  s = w/(1.1 Lam)           (sliding: exact tracking of x+)
    otherwise      :  s = sign(w),  rho^3 + 3 rho^2 + 1.5*sqrt(3) rho = |w|/Lam - 1.1

so ``s = clip(w/(1.1 Lam), -1, 1)`` and ``rho`` is the root of a cubic increasing on ``rho >= 0``
(Newton from an upper bound converges monotonically; its value is cancelled once so that the
gradient is the implicit-function one).  Every fractional power disappears (``h k1 |e+|^(1/3) =
1.5*sqrt(3) Lam rho / h``, ...), so no derivative is infinite at ``e+ = 0``.

Why implicit: explicit Euler at Ts = 400 us does not diverge on the paper's sine but chatters
numerically, ``z2`` jumping by ``~ 1.1 L Ts`` every step even on exact data (1e-12 m counts, 5 Hz
sine: RMS acceleration error 0.35 m/s^2 at L = 1e3 m/s^3, 3.5 at 1e4); the implicit step is the
unique solution of a monotone inclusion, stable for every ``L > 0`` and ``h > 0``, and sits exactly
in the sliding set whenever it can (same data: error at most 0.016 m/s^2 at L = 1e2 and 1e3;
Acary & Brogliato, "Implicit Euler numerical scheme and chattering-free implementation of
sliding mode systems", Syst. Control Lett. 2010; Carvajal-Rubio et al., "Implicit and explicit
discrete-time realizations of homogeneous differentiators", Int. J. Robust Nonlinear Control
2021).  In the sliding set it reduces to backward differences, ``z1 = (x_k - x_{k-1})/h`` and
``z2 = (z1_k - z1_{k-1})/h``, which lag by ``h/2`` and ``h`` (``a`` is off by ``~ jerk*h``).
Tested: bounded at Ts = 400 us for ``L`` from 1 to 1e6 m/s^3 on the paper's 5 Hz sine
(``tests/peers/test_peers_levant_foaw.py``).

What quantisation does: the sliding set is ``|w| <= 1.1 L h^3`` (6e-9 m at L = 100 m/s^3 and
Ts = 400 us), far inside one count (5e-7 m), so on the paper's encoder the differentiator spends
most steps outside it, with ``z2`` moving by ``1.1 L h`` per step: the method's own response to
the quantisation noise, not a numerical artefact.  Over long stretches outside the sliding set
the sensitivity of the output to ``L`` (and to rounding) grows geometrically, each sliding step
feeding the accumulated velocity sensitivity back into ``z2``, until a run of sliding steps
resets it.  On the default random profiles at L ~ 100-300 m/s^3, ``d a/d L`` reaches 1e4 to 1e8
within 500 samples: the gradient is exact but only locally meaningful there, and float32 and
float64 runs drift apart (with the same accuracy against the truth).  At L >= 1e3 or L ~ 30 it
stays tame.  ``n_sub > 1`` integrates the differentiator on the piecewise-linear interpolation of
the measurement; with large ``L`` it follows that interpolation's kinks (at L = 1e5 the
acceleration at the sampling instants is then ~0), so keep ``n_sub = 1`` unless
``L (Ts/n_sub)^3`` stays well below ``R``.

The kernel runs in scaled units so float32 keeps its digits: the tracking error ``e`` in counts
(the state ``z0`` itself is never formed: counts enter as exact whole-count differences),
``z1`` in counts per sub-step, ``z2`` in counts per sub-step^2.  Initial state ``z0 = x(t_0)``,
``z1 = z2 = 0``: the output at ``t_0`` is ``a = v = 0``; the output at ``t_k`` uses data up to
``t_k``.

One instant at a time (for a closed loop): :func:`levant_init` / :func:`levant_step`,
``levant_step(state, count, edge, params, spec, n_sub=1) -> (state, (a, v))`` (``edge`` ignored);
the kernel is the open-loop scan of :class:`Levant`.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.params import EncoderSpec
from lae_jax.encoder.readings import EncoderReadings
from lae_jax.validation import check_positive
from lae_jax.peers import PeerResult
from lae_jax.estimators.interface import EstimatorOutput, readings_of, run

#: Levant's standard gains of the second-order differentiator (recursive form, Levant 2003).
LAMBDAS = (3.0, 1.5, 1.1)
_L0, _L2 = LAMBDAS[0], LAMBDAS[2]
_L1 = LAMBDAS[1] * math.sqrt(LAMBDAS[0])  # the non-recursive gain of |e|^(1/3)
#: Newton iterations for the cubic (monotone from an upper bound; 12 reach float64 rounding).
NEWTON_STEPS = 12


class LevantParams(NamedTuple):
    """Lipschitz constant of the second-order Levant differentiator (a pytree: differentiable).

    Parameters
    ----------
    L : array
        Bound on ``|d^3 x/dt^3|`` (jerk) in m/s^3, > 0.
    """

    L: object


def check_levant_params(params: LevantParams) -> None:
    """Raise ValueError unless ``L`` is finite and > 0 (tracers are not checked).

    Parameters
    ----------
    params : LevantParams
        Parameters to check.
    """
    check_positive("L", params.L, "m/s^3")


def levant_params(L) -> LevantParams:
    """Build validated :class:`LevantParams`.

    Parameters
    ----------
    L : array_like
        Jerk bound in m/s^3, > 0.

    Returns
    -------
    LevantParams
    """
    params = LevantParams(L)
    check_levant_params(params)
    return params


def _cubic(rho):
    return rho * (rho * (rho + _L0) + _L1)


def _cubic_root(b):
    """Root ``rho >= 0`` of ``rho^3 + 3 rho^2 + k rho = b`` for ``b >= 0``, with its gradient."""
    b0 = jax.lax.stop_gradient(b)
    # both are upper bounds of the root; Newton on a convex increasing function then descends
    rho = jnp.minimum(b0 / _L1, jnp.cbrt(b0))
    for _ in range(NEWTON_STEPS):
        rho = rho - (_cubic(rho) - b0) / (rho * (3 * rho + 2 * _L0) + _L1)
    # one more Newton step on the traced b: its value is unchanged, its derivative is 1/g'(rho)
    return rho - (_cubic(rho) - b) / (rho * (3 * rho + 2 * _L0) + _L1)


def levant_substep(e, z1, z2, dx, lam):
    """One implicit-Euler step of the differentiator in scaled units.

    Parameters
    ----------
    e : array
        Tracking error ``z0 - x`` before the step, in counts.
    z1, z2 : array
        Velocity (counts per step) and acceleration (counts per step^2) before the step.
    dx : array
        Increase of the measured position over the step, in counts.
    lam : array
        ``L h^3 / R`` in counts (the jerk bound over one step).

    Returns
    -------
    tuple
        ``(e, z1, z2)`` after the step.
    """
    w = e - dx + z1 + z2  # prediction error of the explicit Taylor step
    s = jnp.clip(w / (_L2 * lam), -1.0, 1.0)
    rho = _cubic_root(jnp.maximum(jnp.abs(w) / lam - _L2, 0.0))
    z2 = z2 - _L2 * lam * s
    z1 = z1 + z2 - _L1 * lam * rho * s
    return s * lam * rho**3, z1, z2


class LevantState(NamedTuple):
    """State of the differentiator between two sampling instants (a pytree of arrays).

    Attributes
    ----------
    e : array
        Tracking error ``z0 - x`` in counts.
    z1 : array
        Velocity in counts per sub-step.
    z2 : array
        Acceleration in counts per sub-step^2.
    last : array
        Count at the latest instant, ``n(t_{k-1})``.
    """

    e: object
    z1: object
    z2: object
    last: object


def _check_n_sub(n_sub):
    if not isinstance(n_sub, int) or isinstance(n_sub, bool) or n_sub < 1:
        raise ValueError(f"n_sub must be an integer >= 1, got {n_sub!r}")


def levant_init(count0, params: LevantParams, spec: EncoderSpec, dtype=None) -> LevantState:
    """State before the first instant: ``z0 = x(t_0)``, ``z1 = z2 = 0``.

    The step at ``t_0`` then sees no motion (``w = 0``), leaves the state as it is and outputs
    ``a = v = 0``.

    Parameters
    ----------
    count0 : array
        First count ``n(t_0)``.
    params : LevantParams
        Jerk bound (unused: the initial state does not depend on it).
    spec : EncoderSpec
        Resolution and sampling period (unused).
    dtype : dtype, optional
        Floating dtype (default: that of ``count0``, or JAX's default float for an integer).

    Returns
    -------
    LevantState
    """
    del params, spec
    count0 = jnp.asarray(count0, dtype)
    if not jnp.issubdtype(count0.dtype, jnp.floating):
        count0 = count0.astype(jnp.result_type(float))
    zero = jnp.zeros((), count0.dtype)
    return LevantState(zero, zero, zero, count0)


def levant_step(state: LevantState, count, edge, params: LevantParams, spec: EncoderSpec, *, n_sub: int = 1):
    """One sampling period of the differentiator: ``n_sub`` implicit-Euler steps up to ``t_k``.

    The measured position moves linearly from ``n(t_{k-1})`` to ``n(t_k)`` over the period.

    Parameters
    ----------
    state : LevantState
        From :func:`levant_init` or the previous step.
    count : array
        Count ``n(t_k)``.
    edge : EncoderReadings
        Row of the previous period; ignored (the differentiator only uses counts).
    params : LevantParams
        Jerk bound ``L`` in m/s^3.
    spec : EncoderSpec
        Resolution and sampling period (static).
    n_sub : int, optional
        Implicit-Euler steps per sampling period (static), >= 1.

    Returns
    -------
    tuple
        ``(state, (a, v))``: the next state and ``z2`` (m/s^2) and ``z1`` (m/s) at ``t_k``.
    """
    del edge
    _check_n_sub(n_sub)
    e, z1, z2, last = state
    dtype = e.dtype
    n = jnp.asarray(count, dtype)
    h = spec.Ts / n_sub
    dx = (n - last) / n_sub  # whole-count difference: exact in float32

    def sub(_, sub_state):
        # lam = L h^3 / R, constant folded in Python; formed inside the sub-step loop, from
        # where XLA hoists it, so the kernel rounds as it did when it got lam from outside
        lam = jnp.asarray(params.L, dtype) * (h**3 / spec.resolution)
        return levant_substep(*sub_state, dx, lam)

    e, z1, z2 = jax.lax.fori_loop(0, n_sub, sub, (e, z1, z2))
    R = spec.resolution
    return LevantState(e, z1, z2, n), (z2 * (R / h**2), z1 * (R / h))


class Levant(NamedTuple):
    """The differentiator as an estimator of the interface (:mod:`lae_jax.estimators.interface`).

    Reads ``count``; ``params`` is :class:`LevantParams`.

    Parameters
    ----------
    spec : EncoderSpec
        Resolution and sampling period.
    n_sub : int
        Implicit-Euler steps per sampling period, >= 1.
    """

    spec: EncoderSpec
    n_sub: int = 1
    needs_edge_slots = 0

    def init(self, params: LevantParams, reading0) -> LevantState:
        """:func:`levant_init` at the first count.

        Parameters
        ----------
        params : LevantParams
            Unused by the state.
        reading0 : Reading
            First reading.

        Returns
        -------
        LevantState
        """
        _check_n_sub(self.n_sub)
        return levant_init(reading0.count, params, self.spec)

    def step(self, state: LevantState, reading, params: LevantParams):
        """:func:`levant_step`.

        Parameters
        ----------
        state : LevantState
            Previous state.
        reading : Reading
            Needs ``count``.
        params : LevantParams
            Jerk bound.

        Returns
        -------
        tuple
            ``(state, EstimatorOutput)``.
        """
        state, (a, v) = levant_step(state, reading.count, None, params, self.spec, n_sub=self.n_sub)
        return state, EstimatorOutput(a, v)


@partial(jax.jit, static_argnames=("spec", "n_sub"))
def _levant(readings, params, spec, n_sub):
    out = run(Levant(spec, n_sub), params, readings_of(readings))
    return PeerResult(a=out.a, v=out.v)


def levant(readings: EncoderReadings, params: LevantParams, spec: EncoderSpec, n_sub: int = 1) -> PeerResult:
    """Second-order Levant differentiator on the counts at the sampling instants.

    Implicit Euler with ``n_sub`` steps per period (see the module docstring): stable and free
    of numerical chattering for every ``L > 0``.

    Parameters
    ----------
    readings : EncoderReadings
        Encoder readings; only ``counts`` is used.
    params : LevantParams
        Jerk bound ``L`` in m/s^3; see :func:`levant_params`.
    spec : EncoderSpec
        Resolution and sampling period.
    n_sub : int, optional
        Implicit-Euler steps per sampling period (static), >= 1; the measured position is
        interpolated linearly inside the period.

    Returns
    -------
    PeerResult
        Acceleration ``z2`` (m/s^2) and velocity ``z1`` (m/s) at each sampling instant, in the
        dtype of ``readings.counts``; ``a = v = 0`` at ``t_0``.
    """
    check_levant_params(params)
    _check_n_sub(n_sub)
    return _levant(readings, params, spec, n_sub)
