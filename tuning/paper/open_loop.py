"""Reproduction of the simulations of Lee & Song (2001), figure by figure.

Runs the paper's profiles (eq. (3) sines at 1 Hz and 5 Hz, eq. (12)) through the encoder, the
M/T method and the three estimators, and the paper-like rig through the velocity loop
(:mod:`tuning.paper.closed_loop`); writes one PNG per figure with the paper's caption, and
``results.json`` with the RMS errors by region, the longest M/T window near zero velocity, the
stop regions and velocity errors of the loop, and its frequency response.
"""
from __future__ import annotations

import textwrap
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax import profiles
from lae_jax.constants import PAPER_KA, PAPER_KI, PAPER_KP
from lae_jax.encoder.edges import substep_times
from lae_jax.estimators.paper import lae
from lae_jax.estimators.gains import lae_gains
from lae_jax.io.atomic import save_figure_atomic, write_json_atomic
from lae_jax.params import EncoderSpec, SwitchParams, encoder_spec
from lae_jax.pipeline import OpenLoopResult, open_loop

DURATION_S = 1.0
AMPLITUDE = 0.04  # m/s, paper eq. (3)
ZETA = 0.707
PROFILES = {
    "sine_1hz": partial(profiles.sine, amplitude=AMPLITUDE, freq_hz=1.0),
    "sine_5hz": partial(profiles.sine, amplitude=AMPLITUDE, freq_hz=5.0),
    "eq12": profiles.eq12,
}
CAPTIONS = {
    "fig3": "Fig. 3. Number of encoder pulses m and auxiliary period dT at low velocity (simulation).",
    "fig5": "Fig. 5. Analytic and numerical differentiation based accelerations for sine-wave velocity "
    "profile with amplitude of 0.04 m/s and frequency of 1 Hz.",
    "fig6": "Fig. 6. Analytic and numerical differentiation based accelerations for sine-wave velocity "
    "profile with amplitude of 0.04 m/s and frequency of 5 Hz.",
    "fig7": "Fig. 7. Velocity detection around zero velocity by M/T method.",
    "fig10": "Fig. 10. Analytic and LAE-based accelerations for sinewave velocity profile with amplitude "
    "of 0.04 m/s and frequency of 5 Hz.",
    "fig12": "Fig. 12. Estimated acceleration responses for different bandwidths: (a) wb = 50 Hz, "
    "zeta = 0.707 and (b) wb = 150 Hz, zeta = 0.707.",
    "fig13": "Fig. 13. Estimated accelerations of various estimation methods: (a) velocity profile, "
    "(b) acceleration by ND, (c) acceleration by LAE with wb = 50 Hz, zeta = 0.707, and (d) "
    "acceleration by a combination of ND and LAE (Vmin = 0.0012 m/s, C = 0.05).",
}


class ProfileRun(NamedTuple):
    """One paper profile through the open-loop chain.

    Attributes
    ----------
    truth : profiles.Trajectory
        True motion at the sampling instants.
    path : profiles.Trajectory
        True motion on the sub-step grid.
    result : OpenLoopResult
        Encoder, M/T and estimators with the 50 Hz LAE.
    a_lae_150 : array [K]
        The 150 Hz LAE on the same counts.
    """

    truth: profiles.Trajectory
    path: profiles.Trajectory
    result: OpenLoopResult
    a_lae_150: object


def run_profile(name: str, spec: EncoderSpec, mapping: str = "continuous", duration_s: float = DURATION_S) -> ProfileRun:
    """Run one of the paper's profiles through the encoder and every estimator.

    Parameters
    ----------
    name : {"sine_1hz", "sine_5hz", "eq12"}
        Profile.
    spec : EncoderSpec
        Encoder and sampling (the paper's by default).
    mapping : {"continuous", "pole_matched"}
        LAE gain mapping; the paper most likely ran the continuous gains.
    duration_s : float
        Length of the run in seconds.

    Returns
    -------
    ProfileRun
    """
    if name not in PROFILES:
        raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {name!r}")
    K = int(round(duration_s / spec.Ts))
    path = PROFILES[name](substep_times(K, spec))
    g50 = lae_gains(50.0, ZETA, spec.Ts, mapping)
    g150 = lae_gains(150.0, ZETA, spec.Ts, mapping)
    result = _open_loop_jit(path.x, path.v, spec, g50)
    a150 = _lae_jit(result.readings.counts, g150, spec).a
    S = spec.substeps
    truth = profiles.Trajectory(path.t[: K * S : S], path.x[: K * S : S], path.v[: K * S : S], path.a[: K * S : S])
    return ProfileRun(truth, path, result, a150)


@partial(jax.jit, static_argnums=(2,))
def _open_loop_jit(x, v, spec, gains):
    return open_loop(x, v, spec, gains, SwitchParams())


_lae_jit = jax.jit(lae, static_argnums=(2,))


def profile_metrics(run: ProfileRun, spec: EncoderSpec) -> dict:
    """The results.json entry of one profile.

    Parameters
    ----------
    run : ProfileRun
        Output of :func:`run_profile`.
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    dict
        ``max_window_us`` and, per method, ``rms_all``, ``rms_low_acceleration``,
        ``rms_low_velocity``, ``max_error`` (m/s^2), the RMS error after the best constant delay
        and that delay (s); the combined entry adds ``lae_fraction``.
    """
    a_ref, v_true = run.truth.a, run.truth.v
    out = {
        "max_window_us": 1e6
        * float(metrics.max_window_near_zero(run.result.mt.window_ticks, run.result.mt.published, v_true, spec.clock_period))
    }
    methods = {
        "nd": run.result.a_nd,
        "lae_50hz": run.result.lae.a,
        "lae_150hz": run.a_lae_150,
        "combined": run.result.combined.a,
    }
    for method, a_est in methods.items():
        err = metrics.region_errors(a_est, a_ref, v_true, spec.Ts)
        shifted, delay = metrics.best_shift_rms(a_est, a_ref, spec.Ts)
        out[method] = {
            "rms_all": float(err.rms_all),
            "rms_low_acceleration": float(err.rms_low_acceleration),
            "rms_low_velocity": float(err.rms_low_velocity),
            "max_error": float(err.max_error),
            "rms_all_after_best_shift": float(shifted),
            "best_shift_s": float(delay),
        }
    keep = metrics.valid_mask(a_ref.shape[0], spec.Ts)
    out["combined"]["lae_fraction"] = float(jnp.mean(run.result.combined.use_lae[keep]))
    return out


def _titled(ax_or_fig, key: str, width: int = 95):
    ax_or_fig.suptitle("\n".join(textwrap.wrap(CAPTIONS[key], width)), fontsize=9)


def _accel_figure(key, t, a_ref, a_est, label):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, a_est, lw=0.8, label=label)
    ax.plot(t, a_ref, "k--", lw=1.2, label="analytic (reference)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("acceleration (m/s$^2$)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    _titled(fig, key)
    fig.tight_layout()
    return fig


def _reversal_window(run: ProfileRun, half_width_s: float):
    """Index range around the first reversal of the true velocity after 50 ms."""
    v = np.asarray(run.truth.v)
    t = np.asarray(run.truth.t)
    sign_change = np.nonzero((np.sign(v[1:]) != np.sign(v[:-1])) & (t[1:] > 0.02))[0]
    centre = t[sign_change[0] + 1] if sign_change.size else t[len(t) // 2]
    return (t >= centre - half_width_s) & (t <= centre + half_width_s), centre


def figure_3(run: ProfileRun, spec: EncoderSpec):
    """Paper Fig. 3: pulses m and auxiliary time dT of every M/T publication around a reversal.

    Parameters
    ----------
    run : ProfileRun
        The 1 Hz sine run.
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    sel, _ = _reversal_window(run, 0.012)
    mt = run.result.mt
    pub = np.asarray(mt.published) & sel
    t = np.asarray(run.truth.t)[pub]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    a1.stem(t, np.asarray(mt.pulses)[pub], basefmt=" ")
    a1.set_ylabel("pulses m")
    a2.stem(t, 1e6 * (np.asarray(mt.window_ticks)[pub] * spec.clock_period - spec.Ts), basefmt=" ")
    a2.set_ylabel("dT = T_v - Ts (us)")
    a2.set_xlabel("time (s)")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    _titled(fig, "fig3")
    fig.tight_layout()
    return fig


def figure_7(run: ProfileRun, spec: EncoderSpec):
    """Paper Fig. 7: M/T velocity against the truth around zero velocity, and the counts behind it.

    Parameters
    ----------
    run : ProfileRun
        The 5 Hz sine run.
    spec : EncoderSpec
        Sampling configuration.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    sel, _ = _reversal_window(run, 0.004)
    t = np.asarray(run.truth.t)
    mt = run.result.mt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.step(t[sel], 1e3 * np.asarray(mt.v)[sel], where="post", label="M/T velocity")
    a1.plot(t[sel], 1e3 * np.asarray(run.truth.v)[sel], "k--", label="true velocity")
    glitch = sel & np.asarray(mt.published) & (np.asarray(mt.pulses) == -1)
    if glitch.any():
        a1.plot(t[glitch], 1e3 * np.asarray(mt.v)[glitch], "rv", label="first window with m = -1")
    a1.set_ylabel("velocity (mm/s)")
    a1.legend(fontsize=8)
    ps = (np.asarray(run.path.t) >= t[sel][0]) & (np.asarray(run.path.t) <= t[sel][-1])
    a2.plot(np.asarray(run.path.t)[ps], np.asarray(run.path.x)[ps] / spec.resolution, "k-", lw=1, label="x/R (true)")
    a2.step(t[sel], np.asarray(run.result.readings.counts)[sel], where="post", label="count n(t_k)")
    a2.set_ylabel("position (counts)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    _titled(fig, "fig7")
    fig.tight_layout()
    return fig


def figure_12(run: ProfileRun):
    """Paper Fig. 12: the LAE at 50 Hz and 150 Hz on the same counts.

    Parameters
    ----------
    run : ProfileRun
        The 1 Hz sine run.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    t = np.asarray(run.truth.t)
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, est, label in zip(axes, (run.result.lae.a, run.a_lae_150), ("(a) LAE 50 Hz", "(b) LAE 150 Hz")):
        ax.plot(t, np.asarray(est), lw=0.8, label=label)
        ax.plot(t, np.asarray(run.truth.a), "k--", lw=1.2, label="analytic")
        ax.set_ylabel("acceleration (m/s$^2$)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _titled(fig, "fig12")
    fig.tight_layout()
    return fig


def figure_13(run: ProfileRun):
    """Paper Fig. 13: eq. (12) velocity, ND, LAE and the combined estimator.

    Parameters
    ----------
    run : ProfileRun
        The eq. (12) run.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    t = np.asarray(run.truth.t)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axes[0].plot(t, np.asarray(run.truth.v), "k-")
    axes[0].set_ylabel("(a) velocity (m/s)")
    panels = (
        ("(b) ND", run.result.a_nd),
        ("(c) LAE 50 Hz", run.result.lae.a),
        ("(d) combined", run.result.combined.a),
    )
    for ax, (label, est) in zip(axes[1:], panels):
        ax.plot(t, np.asarray(est), lw=0.8, label=label)
        ax.plot(t, np.asarray(run.truth.a), "k--", lw=1.0, label="analytic")
        ax.set_ylabel("m/s$^2$")
        ax.legend(fontsize=8, loc="upper right")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _titled(fig, "fig13")
    fig.tight_layout()
    return fig


def reproduce(out_dir, spec: EncoderSpec | None = None, mapping: str = "continuous", progress: bool = True) -> dict:
    """Write the paper's open-loop figures and ``results.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (created).
    spec : EncoderSpec, optional
        Encoder and sampling; the paper's by default.
    mapping : {"continuous", "pole_matched"}
        LAE gain mapping.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The content of ``results.json``.
    """
    import matplotlib

    matplotlib.use("Agg")
    from tqdm import tqdm

    from tuning.paper import closed_loop as paper_loop

    spec = spec or encoder_spec()
    out_dir = Path(out_dir)
    steps = tqdm(total=len(PROFILES) + 13, desc="paper", disable=not progress, unit="step")
    runs = {}
    for name in PROFILES:
        runs[name] = run_profile(name, spec, mapping)
        steps.update()
    loop_runs = paper_loop.calibration_runs(spec)
    steps.update()
    sweep = paper_loop.frequency_response(spec)
    steps.update()
    s1, s5, e12 = runs["sine_1hz"], runs["sine_5hz"], runs["eq12"]
    figures = {
        "fig3": lambda: figure_3(s1, spec),
        "fig5": lambda: _accel_figure("fig5", s1.truth.t, s1.truth.a, s1.result.a_nd, "numerical differentiation"),
        "fig6": lambda: _accel_figure("fig6", s5.truth.t, s5.truth.a, s5.result.a_nd, "numerical differentiation"),
        "fig7": lambda: figure_7(s5, spec),
        "fig10": lambda: _accel_figure("fig10", s5.truth.t, s5.truth.a, s5.result.lae.a, "LAE (50 Hz, zeta 0.707)"),
        "fig12": lambda: figure_12(s1),
        "fig13": lambda: figure_13(e12),
        "fig4": lambda: paper_loop.figure_4(loop_runs, s1, spec),
        "fig11": lambda: paper_loop.figure_11(loop_runs, spec),
        "fig15": lambda: paper_loop.figure_15(loop_runs, spec),
        "frequency_response": lambda: paper_loop.figure_frequency_response(sweep),
    }
    for key, make in figures.items():
        save_figure_atomic(make(), out_dir / f"{key}.png")
        steps.update()
    steps.close()
    results = {
        "paper": "S.-H. Lee and J.-B. Song, IEEE/ASME Trans. Mechatronics 6(1):58-64, 2001",
        "setup": {
            "resolution": spec.resolution,
            "Ts": spec.Ts,
            "clock_period": spec.clock_period,
            "substeps": spec.substeps,
            "mapping": mapping,
            "zeta": ZETA,
            "vmin": float(SwitchParams().vmin),
            "C": float(SwitchParams().C),
            "duration_s": DURATION_S,
        },
        "open_loop": {name: profile_metrics(run, spec) for name, run in runs.items()},
        "closed_loop": paper_loop.loop_metrics(loop_runs, spec),
        "frequency_response": sweep,
    }
    results["setup"]["closed_loop"] = {
        "rig": "lae_jax.plant.rig.paper_rig",
        "reference": "eq. (3), 0.2 Hz, V = 0.04 m/s",
        "duration_s": paper_loop.DURATION_S,
        "settle_s": paper_loop.SETTLE_S,
        "Kp": PAPER_KP, "Ki": PAPER_KI, "Ka": PAPER_KA, "estimator": "lae 50 Hz, pole matched",
    }
    steps.update()
    write_json_atomic(out_dir / "results.json", results)
    return results
