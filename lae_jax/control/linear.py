"""Stability margins of the linearised velocity loop (sampled-data model, NumPy).

Without friction and quantisation the loop of :mod:`lae_jax.control.loop` is linear at the sampling
instants: the ZOH-discretised mover ``m dv/dt = Ku*u - (Kb + Fv)*v``, the M/T velocity read one
period late as the mean speed of the previous period, the LAE (or ND) on the position, and the
PI + Ka controller.  Breaking the loop at ``u`` gives ``L(z)``; its gain and phase margins bound how
much a larger ``Ka`` (which adds the estimator's lag inside the loop) may be trusted.

Both laws of :mod:`lae_jax.control.law` are linearised, on any fed-back velocity (docs/closed_loop.md)::

    pi_velocity:  L = (Kp + Ki Ts/(z - 1)) V(z) + Ka A(z)
    pd_position:  L = kp kv X(z) + kv V(z) + Ka A(z)

with ``X`` the sampled position per unit of u, ``A`` the LAE's estimate of it and ``V`` the
velocity: ``"mt"`` the mean speed of the previous period read one period late,
``(z - 1)/(z^2 Ts) X``; ``"backward"`` ``(1 - 1/z)/Ts X``; ``"central"`` ``(1 - 1/z^2)/(2 Ts) X``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lae_jax.control.law import PDPosition
from lae_jax.control.loop import ControllerGains
from lae_jax.estimators.gains import lae_gains
from lae_jax.plant.rig import paper_rig


class Margins(NamedTuple):
    """Classical margins of the loop transfer ``L(z)`` broken at the controller output.

    Attributes
    ----------
    gain_margin_db : float
        ``-20 log10 |L|`` at the worst phase crossover (inf when the phase never crosses -180).
    phase_margin_deg : float
        ``180 + angle(L)`` at the worst gain crossover (inf when ``|L|`` never crosses 1).
    crossover_hz : float
        Frequency of the worst gain crossover.
    stable : bool
        Whether both margins are positive; the open loop has no pole outside the unit circle
        (the PI integrator sits on it), so this is the Nyquist condition for stability.
    """

    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    stable: bool


def _lae_x_to_a(z, KD1, KD2, Ts):
    """LAE transfer from position to estimated acceleration, ``a_e(z)/x(z)``.

    ``KD1 - k (zI - A)^-1 b KD1`` with ``A = [[1, Ts], [0, 1]] - b k``, ``b = [Ts^2/2, Ts]``,
    ``k = [KD1, KD2]``; the 2 x 2 inverse is written out so that every frequency is one array
    operation (a solve per point cost up to 0.2 s a margin, and a tuning computes hundreds).
    """
    z = np.asarray(z, dtype=complex)
    b1, b2 = Ts * Ts / 2.0, Ts
    a11, a12 = 1.0 - b1 * KD1, Ts - b1 * KD2
    a21, a22 = -b2 * KD1, 1.0 - b2 * KD2
    det = (z - a11) * (z - a22) - a12 * a21
    y1 = ((z - a22) * b1 + a12 * b2) * KD1 / det
    y2 = (a21 * b1 + (z - a11) * b2) * KD1 / det
    return KD1 - (KD1 * y1 + KD2 * y2)


def loop_transfer(z, plant, ctrl, KD1, KD2, Ts, estimator: str = "lae", computation_delay: bool = False,
                  velocity: str = "mt"):
    """Loop transfer ``L(z)`` of the linearised loop, broken at ``u``.

    Parameters
    ----------
    z : complex array
        Points of the z-plane (``exp(1j*w*Ts)`` for a frequency response).
    plant : lae_jax.plant.effects.RigModel
        Mass, force constant, back-EMF, viscous friction and the input delay are used; friction
        nonlinearities, cogging and the amplifier lag are left out.
    ctrl : PIVelocity or PDPosition
        Kp, Ki, Ka, or kp, kv, Ka.
    KD1, KD2 : float
        LAE gains.
    Ts : float
        Sampling period.
    estimator : {"lae", "nd", "combined"}
        Estimator feeding Ka ("combined" is linearised as the LAE, which it uses at low speed).
    computation_delay : bool
        One extra period of delay on ``u``.
    velocity : {"mt", "central", "backward"}
        The fed-back velocity (:class:`lae_jax.control.law.ControllerLaw`).

    Returns
    -------
    complex array
        ``L(z)``.
    """
    z = np.asarray(z, dtype=complex)
    m = float(plant.mass)
    ku = float(plant.force_constant)
    damping = float(plant.back_emf) + float(plant.viscous)
    alpha = damping / m
    # ZOH on m dv/dt = Ku u - damping v; expm1 forms stay finite as the damping goes to 0
    decay = -np.expm1(-alpha * Ts)  # 1 - p
    p = 1.0 - decay
    if alpha > 0:
        gain_v = decay * ku / damping
        spread = decay / alpha  # integral of exp(-alpha t) over one period
        gain_x = ku / damping * (Ts - spread)
    else:
        gain_v, spread, gain_x = ku * Ts / m, Ts, ku * Ts * Ts / (2 * m)
    v_u = gain_v / (z - p)
    x_u = (spread * v_u + gain_x) / (z - 1.0)
    vm_u = (z - 1.0) / (z * z * Ts) * x_u  # M/T: mean speed of the previous period, read one late
    if estimator == "nd":
        a_u = (1.0 - 1.0 / z) / Ts * vm_u
    else:
        a_u = _lae_x_to_a(z, KD1, KD2, Ts) * x_u
    if velocity == "mt":
        v_u = vm_u
    elif velocity == "backward":
        v_u = (1.0 - 1.0 / z) / Ts * x_u
    elif velocity == "central":
        v_u = (1.0 - 1.0 / (z * z)) / (2.0 * Ts) * x_u
    else:
        raise ValueError(f"velocity must be one of ('mt', 'central', 'backward'), got {velocity!r}")
    if isinstance(ctrl, PDPosition):
        L = float(ctrl.kp) * float(ctrl.kv) * x_u + float(ctrl.kv) * v_u + float(ctrl.Ka) * a_u
    else:
        L = (float(ctrl.Kp) + float(ctrl.Ki) * Ts / (z - 1.0)) * v_u + float(ctrl.Ka) * a_u
    delay = float(getattr(plant, "input_delay", 0.0)) / Ts  # the rig's input delay, in periods
    if delay > 0:  # e^{-jw tau} on the unit circle (the aliases of a fractional delay are neglected)
        L = L * z ** (-delay)
    return L / z if computation_delay else L


def margins(plant, ctrl, KD1, KD2, Ts, estimator: str = "lae", computation_delay: bool = False, n: int = 4000,
            velocity: str = "mt") -> Margins:
    """Gain and phase margins of the linearised loop, and its closed-loop stability.

    Parameters
    ----------
    plant : lae_jax.plant.effects.RigModel
        The axis.
    ctrl : PIVelocity or PDPosition
        Controller gains.
    KD1, KD2 : float
        LAE gains.
    Ts : float
        Sampling period.
    estimator : {"lae", "nd", "combined"}
        Estimator feeding Ka.
    computation_delay : bool
        One extra period of delay.
    n : int
        Frequency points between 0.01 Hz and Nyquist.
    velocity : {"mt", "central", "backward"}
        The fed-back velocity.

    Returns
    -------
    Margins
    """
    f = np.geomspace(0.01, 0.5 / Ts * 0.999, n)
    z = np.exp(2j * np.pi * f * Ts)
    L = loop_transfer(z, plant, ctrl, KD1, KD2, Ts, estimator, computation_delay, velocity)
    mag = np.abs(L)
    gm, pm, fc = np.inf, np.inf, float("nan")
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]:  # gain crossovers
        pm_i = (np.degrees(np.angle(L[i])) + 180.0) % 360.0
        pm_i = pm_i - 360.0 if pm_i > 180.0 else pm_i
        if pm_i < pm:
            pm, fc = pm_i, float(f[i])
    for i in np.nonzero((np.diff(np.sign(L.imag)) != 0) & (L.real[:-1] < 0))[0]:  # phase crossovers
        gm = min(gm, -20.0 * np.log10(mag[i]))
    # the open loop has no pole outside the unit circle, so positive margins mean stability
    return Margins(float(gm), float(pm), fc, bool(gm > 0 and pm > 0))


def lae_margins(wb_hz, zeta, Ka, spec, plant=None, mapping: str = "pole_matched", controller=None,
                law=None) -> Margins:
    """Margins of the linearised loop (default: the paper's PI 60 / 2000) with Ka on an LAE design.

    Parameters
    ----------
    wb_hz, zeta : float
        Bandwidth and damping of the LAE that Ka multiplies.
    Ka : float
        Acceleration feedback gain in V s^2/m.
    spec : EncoderSpec
        Sampling.
    plant : lae_jax.plant.effects.RigModel, optional
        Plant (default: the paper-like rig).
    mapping : str
        LAE gain mapping (:func:`lae_jax.estimators.gains.lae_gains`).
    controller : PIVelocity or PDPosition, optional
        The rig's controller (its Ka is replaced by ``Ka``); default the paper's PI 60 / 2000.
    law : lae_jax.control.law.ControllerLaw, optional
        Its fed-back velocity (default ``"mt"``).

    Returns
    -------
    Margins
    """
    g = lae_gains(float(wb_hz), float(zeta), spec.Ts, mapping)
    base = controller if controller is not None else ControllerGains(60.0, 2000.0, 0.0, 10.0)
    ctrl = base._replace(Ka=float(Ka))
    velocity = law.velocity if law is not None else "mt"
    return margins(plant if plant is not None else paper_rig(), ctrl, float(g.KD1), float(g.KD2), spec.Ts,
                   velocity=velocity)
