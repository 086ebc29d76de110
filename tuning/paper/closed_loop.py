"""Reproduction of the paper's closed-loop results (Sec. IV): Figs. 4, 11 and 15.

The paper-like rig (:mod:`lae_jax.plant.rig`) follows the calibration profile (eq. (3), 0.2 Hz,
V = 0.04 m/s) under the PI velocity loop, without and with acceleration feedback through the
50 Hz LAE; the stop region at each reversal and the velocity tracking error are reported, and the
loop's frequency response with and without Ka is measured from sine sweeps of the reference.
"""
from __future__ import annotations

import textwrap
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax.constants import PAPER_KA
from lae_jax.estimators.gains import lae_gains
from lae_jax.control.loop import EstimatorGains, LoopConfig, LoopResult, closed_loop
from lae_jax.control.scores import ripple
from lae_jax.params import EncoderSpec, SwitchParams
from lae_jax.plant.rig import calibration_reference, paper_controller, paper_rig
from lae_jax.sweeps import sine_projection

from tuning.figures import shared_legend

DURATION_S = 8.0  # reversals at 1.25, 3.75 and 6.25 s
SETTLE_S = 2.0  # start-up transient left out of every closed-loop metric
SWEEP_HZ = (0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0)
SWEEP_AMPLITUDE = 0.02  # m/s
SWEEP_DURATION_S = 4.0
CAPTIONS = {
    "fig4": "Fig. 4. Number of encoder pulses m and auxiliary period dT at low velocity: with the "
    "stick-slip of the closed loop with friction (paper: experiment), against Fig. 3 without friction.",
    "fig11": "Fig. 11. Acceleration responses: (a) based on ND and (b) based on LAE "
    "(closed loop, 0.2 Hz reference).",
    "fig15": "Fig. 15. Velocity responses and control signals for conventional PI controller (dashed) "
    "with Kp = 60, Ki = 2000, and friction compensation controller with LAE (solid) with Ka = 25 V s^2/m.",
    "frequency_response": "Closed-loop frequency response v/v_r from sine sweeps of the reference "
    "(amplitude 0.02 m/s), PI against PI + Ka = 25 with the LAE.",
}


class LoopRuns(NamedTuple):
    """The two calibration runs of Fig. 15.

    Attributes
    ----------
    t, v_ref, a_ref : array [K]
        Time and reference.
    pi : LoopResult
        PI only (Ka = 0).
    pi_ka : LoopResult
        PI with Ka = 25 through the 50 Hz LAE.
    """

    t: object
    v_ref: object
    a_ref: object
    pi: LoopResult
    pi_ka: LoopResult


@partial(jax.jit, static_argnames=("spec", "config"))
def _run(v_ref, a_ref, Ka, spec, config):
    est = EstimatorGains(lae_gains(50.0, 0.707, spec.Ts), SwitchParams())
    return closed_loop(v_ref, a_ref, paper_rig(), paper_controller(Ka), est, spec, config=config)


def calibration_runs(spec: EncoderSpec, duration_s: float = DURATION_S) -> LoopRuns:
    """PI and PI + Ka = 25 on the calibration profile.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    duration_s : float
        Length of the runs.

    Returns
    -------
    LoopRuns
    """
    ref = calibration_reference(duration_s, spec.Ts)
    config = LoopConfig(estimator="lae")
    return LoopRuns(ref.t, ref.v, ref.a, _run(ref.v, ref.a, 0.0, spec, config), _run(ref.v, ref.a, PAPER_KA, spec, config))


def loop_metrics(runs: LoopRuns, spec: EncoderSpec, settle_s: float = SETTLE_S) -> dict:
    """Stop regions (with floor and excess) and velocity error of both runs.

    Parameters
    ----------
    runs : LoopRuns
        Output of :func:`calibration_runs`.
    spec : EncoderSpec
        Sampling configuration.
    settle_s : float
        Start-up time left out.

    Returns
    -------
    dict
        The ``closed_loop`` entry of results.json (ms and m/s).
    """
    out = {"stop_region_ms": {}, "stop_region_floor_ms": {}, "stop_region_excess_ms": {},
           "stop_regions_each_ms": {}, "rms_velocity_error": {}, "max_abs_u": {}, "rms_u_ripple": {}}
    keep = np.asarray(runs.t) >= settle_s
    for name, res in (("pi", runs.pi), ("pi_ka", runs.pi_ka)):
        stops = metrics.stop_regions(res.v, runs.v_ref, spec.Ts, spec.resolution, skip_s=settle_s)
        out["stop_region_ms"][name] = 1e3 * float(np.mean([s.duration_s for s in stops]))
        out["stop_region_floor_ms"][name] = 1e3 * float(np.mean([s.floor_s for s in stops]))
        out["stop_region_excess_ms"][name] = 1e3 * float(np.mean([s.excess_s for s in stops]))
        out["stop_regions_each_ms"][name] = [1e3 * s.duration_s for s in stops]
        err = np.asarray(runs.v_ref) - np.asarray(res.v)
        out["rms_velocity_error"][name] = float(np.sqrt(np.mean(err[keep] ** 2)))
        u = np.asarray(res.u)
        out["max_abs_u"][name] = float(np.abs(u[keep]).max())
        # ripple: what is left of u after a 2.4 ms moving average (the Ka*a_e noise)
        out["rms_u_ripple"][name] = float(np.sqrt(np.mean(np.asarray(ripple(u[:, None]))[keep, 0] ** 2)))
    return out


def frequency_response(spec: EncoderSpec, freqs_hz=SWEEP_HZ, amplitude=SWEEP_AMPLITUDE, duration_s=SWEEP_DURATION_S) -> dict:
    """Closed-loop ``v/v_r`` from sine sweeps, without and with Ka = 25 (vmapped over frequency).

    Each run tracks ``v_r = A sin(2 pi f t)``; magnitude and phase come from projecting the
    second half of the true velocity on the reference's sine and cosine.

    Parameters
    ----------
    spec : EncoderSpec
        Encoder and sampling.
    freqs_hz : sequence of float
        Frequencies of the sweep.
    amplitude : float
        Reference amplitude in m/s.
    duration_s : float
        Length of each run.

    Returns
    -------
    dict
        ``freq_hz`` and, for ``pi`` and ``pi_ka``, ``magnitude_db`` and ``phase_deg``.
    """
    K = int(round(duration_s / spec.Ts))
    t = jnp.arange(K) * spec.Ts
    w = 2 * jnp.pi * jnp.asarray(freqs_hz)[:, None]
    v_ref = amplitude * jnp.sin(w * t)
    a_ref = amplitude * w * jnp.cos(w * t)
    config = LoopConfig(estimator="lae")
    tail = slice(K // 2, K)
    out = {"freq_hz": [float(f) for f in freqs_hz], "amplitude": amplitude}
    for name, Ka in (("pi", 0.0), ("pi_ka", PAPER_KA)):
        res = jax.vmap(lambda vr, ar: _run(vr, ar, Ka, spec, config))(v_ref, a_ref)
        resp = sine_projection(res.v, t, freqs_hz, axis=1) * 2 / amplitude
        out[name] = {
            "magnitude_db": [float(x) for x in 20 * np.log10(np.abs(np.asarray(resp)))],
            "phase_deg": [float(x) for x in np.degrees(np.angle(np.asarray(resp)))],
        }
    return out


def _titled(fig, key, width=95):
    fig.suptitle("\n".join(textwrap.wrap(CAPTIONS[key], width)), fontsize=9)


def _reversal_slice(runs: LoopRuns, spec: EncoderSpec, half_width_s: float, settle_s: float = SETTLE_S):
    t = np.asarray(runs.t)
    v = np.asarray(runs.v_ref)
    flips = np.nonzero((np.sign(v[1:]) != np.sign(v[:-1])) & (t[1:] > settle_s))[0]
    centre = t[flips[0] + 1]
    return (t >= centre - half_width_s) & (t <= centre + half_width_s)


def figure_4(runs: LoopRuns, open_loop_run, spec: EncoderSpec):
    """Paper Fig. 4 against Fig. 3: M/T pulses and dT around a reversal, with and without friction.

    Parameters
    ----------
    runs : LoopRuns
        Closed-loop runs (the PI run has stick-slip at the reversal).
    open_loop_run : tuning.paper.open_loop.ProfileRun
        The frictionless 1 Hz sine of Fig. 3.
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 5.5), sharey="row")
    t3 = np.asarray(open_loop_run.truth.t)
    v3 = np.asarray(open_loop_run.truth.v)
    rev = t3[np.nonzero(np.sign(v3[1:]) != np.sign(v3[:-1]))[0][0] + 1]
    columns = (
        ("closed loop with friction (Fig. 4)", np.asarray(runs.t), runs.pi, _reversal_slice(runs, spec, 0.06)),
        ("open loop, no friction (Fig. 3)", t3, open_loop_run.result.mt, np.abs(t3 - rev) < 0.012),
    )
    for j, (title, t, mt, sel) in enumerate(columns):
        pub = np.asarray(mt.published) & sel
        axes[0, j].stem(t[pub], np.asarray(mt.pulses)[pub], basefmt=" ")
        axes[1, j].stem(t[pub], 1e6 * (np.asarray(mt.window_ticks)[pub] * spec.clock_period - spec.Ts), basefmt=" ")
        axes[0, j].set_title(title, fontsize=9)
        axes[1, j].set_xlabel("time (s)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("pulses m")
    axes[1, 0].set_ylabel("dT = T_v - Ts (us)")
    _titled(fig, "fig4")
    fig.tight_layout()
    return fig


def figure_11(runs: LoopRuns, spec: EncoderSpec):
    """Paper Fig. 11: ND and LAE estimates in the loop on the 0.2 Hz reference.

    Parameters
    ----------
    runs : LoopRuns
        Closed-loop runs; the PI run is shown (the estimators only observe it).
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    t = np.asarray(runs.t)
    keep = t >= SETTLE_S
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, est, label in zip(axes, (runs.pi.a_nd, runs.pi.a_lae), ("(a) ND", "(b) LAE 50 Hz")):
        ax.plot(t[keep], np.asarray(est)[keep], lw=0.6, label=label)
        ax.plot(t[keep], np.asarray(runs.a_ref)[keep], "k--", lw=1.0, label="reference a_r")
        ax.set_ylabel("acceleration (m/s$^2$)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-1.0, 1.0)
    axes[-1].set_xlabel("time (s)")
    _titled(fig, "fig11")
    fig.tight_layout()
    return fig


def figure_15(runs: LoopRuns, spec: EncoderSpec):
    """Paper Fig. 15: velocity and control signal at a reversal, PI against PI + Ka.

    Parameters
    ----------
    runs : LoopRuns
        Output of :func:`calibration_runs`.
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    sel = _reversal_slice(runs, spec, 0.08)
    t = np.asarray(runs.t)[sel]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(t, 1e3 * np.asarray(runs.v_ref)[sel], "k:", lw=1, label="reference")
    a1.plot(t, 1e3 * np.asarray(runs.pi.v)[sel], "--", label="PI")
    a1.plot(t, 1e3 * np.asarray(runs.pi_ka.v)[sel], "-", label="PI + Ka = 25 (LAE)")
    a1.set_ylabel("velocity (mm/s)")
    a1.legend(fontsize=8)
    a2.plot(t, np.asarray(runs.pi.u)[sel], "--", label="PI")
    a2.plot(t, np.asarray(runs.pi_ka.u)[sel], "-", lw=0.7, label="PI + Ka = 25 (LAE)")
    a2.set_ylabel("control signal u (V)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    _titled(fig, "fig15")
    fig.tight_layout()
    return fig


def figure_frequency_response(fr: dict):
    """Bode plot of the closed loop from :func:`frequency_response`.

    Parameters
    ----------
    fr : dict
        Output of :func:`frequency_response`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, layout="constrained")
    for name, label, style in (("pi", "PI", "o--"), ("pi_ka", "PI + Ka = 25 (LAE)", "s-")):
        a1.semilogx(fr["freq_hz"], fr[name]["magnitude_db"], style, label=label)
        a2.semilogx(fr["freq_hz"], fr[name]["phase_deg"], style, label=label)
    a1.set_ylabel("|v / v_r| (dB)")
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    shared_legend(fig, (a1, a2))
    for ax in (a1, a2):
        ax.grid(alpha=0.3, which="both")
    _titled(fig, "frequency_response")
    return fig
