"""Figures of ``lae-tune diagnose``: the evidence behind a diagnosis."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lae_jax.io.atomic import save_figure_atomic
from tuning.figures import shared_legend


#: Most points of a scatter plot: a long log is thinned evenly (the cloud looks the same, and
#: drawing 300,000 markers took minutes).
MAX_SCATTER = 50_000


def thinned(index, limit: int = MAX_SCATTER):
    """Every k-th entry of ``index``, k the smallest stride that leaves at most ``limit``.

    Parameters
    ----------
    index : array [N]
    limit : int

    Returns
    -------
    numpy.ndarray
    """
    index = np.asarray(index)
    return index[::-(-index.shape[0] // limit)] if index.shape[0] > limit else index


def cross_correlation(r, u, lags):
    """Normalised cross-correlation of ``r`` with ``u`` at the given lags, by FFT (n log n).

    ``c[k] = sum_i r0[i + k] u0[i] / N`` with ``r0``, ``u0`` the signals less their means over
    their standard deviations: ``np.correlate(r0, u0, "full")[N - 1 + k] / N``, which is quadratic
    in the log's length.

    Parameters
    ----------
    r, u : array [N]
    lags : array of int
        Lags in samples, within ``(-N, N)``.

    Returns
    -------
    numpy.ndarray
        One value per lag.
    """
    from scipy.signal import correlate

    r, u = np.asarray(r, float), np.asarray(u, float)
    r0 = (r - r.mean()) / (r.std() + 1e-300)
    u0 = (u - u.mean()) / (u.std() + 1e-300)
    full = correlate(r0, u0, mode="full", method="fft") / r.shape[0]
    return full[r.shape[0] - 1 + np.asarray(lags)]


def write_plots(out_dir, log, prep, before, after, x_before, x_after, report) -> list:
    """Write the diagnosis PNGs.

    ``simulation.png`` (measured against simulated position, before and after), ``residual.png``
    (the force residual against time, velocity and position, its spectrum, and its
    cross-correlation with the input u), and ``controller_residual.png`` for closed-loop logs.

    Parameters
    ----------
    out_dir : str or Path
    log : Log
    prep : Prepared
    before, after : Fit
        Nominal and extended model.
    x_before, x_after : array [T]
        Re-simulated measured position.
    report : dict
        Content of ``diagnosis.json``.

    Returns
    -------
    list of Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.signal import welch

    out_dir = Path(out_dir)
    t = np.asarray(log.t)
    split = t[int(round(0.7 * t.shape[0]))]
    used = np.asarray(prep.train) | np.asarray(prep.held)
    label_after = "extended: + " + ", ".join(e["name"] for e in report["effects"] if e["significant"]) \
        if report["cause"] != "none" else "extended (nothing added)"
    paths = []

    held_label = "start of the held-out block"
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, layout="constrained")
    ax[0].plot(t, log.x, "k", lw=1.0, label="measured")
    for a, offset in ((ax[0], 0.0), (ax[1], np.asarray(log.x))):
        a.plot(t, x_before - offset, color="C0", lw=0.8, label="nominal model")
        a.plot(t, x_after - offset, color="C1", lw=0.8, label=label_after)
        a.axvline(split, color="grey", ls="--", lw=0.8, label=held_label)
    ax[0].set_ylabel("position (m)")
    ax[0].set_title(f"Re-simulation ({report['simulation'].replace('_', ' ')})", fontsize=10)
    ax[1].set_ylabel("simulated - measured (m)")
    ax[1].set_title(f"held-out RMS position error {report['position_rmse_before']:.3g} m (nominal) -> "
                    f"{report['position_rmse_after']:.3g} m (extended)", fontsize=9)
    ax[1].set_xlabel("time (s)")
    shared_legend(fig, ax)
    paths.append(save_figure_atomic(fig, out_dir / "simulation.png"))
    plt.close(fig)

    rb, ra = np.where(used, before.residual, np.nan), np.where(used, after.residual, np.nan)
    fig, ax = plt.subplots(3, 2, figsize=(11, 10.5), layout="constrained")
    ax = ax.ravel()
    ax[0].plot(t, rb, color="C0", lw=0.6, label="nominal model")
    ax[0].plot(t, ra, color="C1", lw=0.6, label=label_after)
    ax[0].axvline(split, color="grey", ls="--", lw=0.8, label=held_label)
    ax[0].set_xlabel("time (s)")
    shown = thinned(np.flatnonzero(used))
    for a, xs, lab in ((ax[1], np.asarray(prep.v), "velocity (m/s)"), (ax[2], np.asarray(prep.x), "position (m)")):
        a.plot(xs[shown], np.asarray(before.residual)[shown], ".", color="C0", ms=1, alpha=0.4, label="nominal model")
        a.plot(xs[shown], np.asarray(after.residual)[shown], ".", color="C1", ms=1, alpha=0.4, label=label_after)
        a.set_xlabel(lab)
    for r, lab, colour in ((before.residual, "nominal model", "C0"), (after.residual, label_after, "C1")):
        f, p = welch(np.where(used, r, 0.0), fs=1.0 / log.Ts, nperseg=min(4096, t.shape[0] // 4))
        ax[3].loglog(f[1:], p[1:], color=colour, lw=0.8, label=lab)
    ax[3].axvline(prep.cutoff_hz, color="grey", ls=":", lw=0.8, label="cut-off of the estimates")
    ax[3].set_xlabel("frequency (Hz)")
    ax[3].set_ylabel("PSD (N^2/Hz)")
    lags = np.arange(-int(0.5 / log.Ts), int(0.5 / log.Ts) + 1)
    for r, lab, colour in ((before.residual, "nominal model", "C0"), (after.residual, label_after, "C1")):
        r0 = np.where(used, r - r[used].mean(), 0.0)
        ax[4].plot(lags * log.Ts, cross_correlation(r0, log.u, lags), color=colour, lw=0.8, label=lab)
    ax[4].set_xlabel("lag of u (s)")
    ax[4].set_ylabel("normalised cross-correlation")
    ax[5].axis("off")
    ax[5].text(0, 1, report["summary"], va="top", ha="left", fontsize=6.5, family="monospace", wrap=True)
    rms = f"held-out RMS {report['rmse_before']:.3g} -> {report['rmse_after']:.3g} N"
    for a, title in zip(ax[:5], (f"force residual against time\n{rms}", "against velocity", "against position",
                                 "spectrum", "cross-correlation with the input u")):
        a.set_title(title, fontsize=10)
    for a in ax[:3]:
        a.set_ylabel("force residual (N)")
    legend = shared_legend(fig, ax[:5])
    for handle in legend.legend_handles:  # the scatter's 1-point markers, large enough to see
        handle.set_alpha(1.0)
    paths.append(save_figure_atomic(fig, out_dir / "residual.png"))
    plt.close(fig)

    if before.residual_u is not None:
        mask = np.asarray(prep.train_u) | np.asarray(prep.held_u)
        nominal_u = np.where(mask, before.residual_u, np.nan)
        extended_u = np.where(mask, after.residual_u, np.nan)
        same = np.allclose(nominal_u[mask], extended_u[mask], rtol=0.0, atol=1e-12 * (1 + np.abs(nominal_u[mask]).max()))
        fig, ax = plt.subplots(1 if same else 2, 1, figsize=(9, 3.4 if same else 5.8), sharex=True, sharey=True,
                               squeeze=False, layout="constrained")
        ax = ax[:, 0]
        ax[0].plot(t, nominal_u, color="C0", lw=0.6)
        ax[0].set_title("nominal model: Kf (u - u_law)" + ("; the extended model adds no input disturbance d"
                                                           if same else ""), fontsize=9)
        if not same:
            ax[1].plot(t, extended_u, color="C1", lw=0.6)
            ax[1].set_title("extended model: Kf (u - u_law - d), d the fitted input disturbance (V)", fontsize=9)
        for a in ax:
            a.set_ylabel("controller residual (N)")
        ax[-1].set_xlabel("time (s)")
        fig.suptitle("What the logged u holds beyond the controller law\n(u_law: the model's controller on the "
                     "logged positions; Kf: force constant, N/V)", fontsize=10)
        paths.append(save_figure_atomic(fig, out_dir / "controller_residual.png"))
        plt.close(fig)
    return paths
