"""Figures of ``lae-tune diagnose``: the evidence behind a diagnosis."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lae_jax.io.atomic import save_figure_atomic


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

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, log.x, "k", lw=1.0, label="measured")
    ax[0].plot(t, x_before, lw=0.8, label="nominal model")
    ax[0].plot(t, x_after, lw=0.8, label=label_after)
    ax[0].set_ylabel("position (m)")
    ax[0].set_title(f"Re-simulation ({report['simulation'].replace('_', ' ')})")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, x_before - log.x, lw=0.8, label=f"nominal (held-out RMS {report['position_rmse_before']:.3g} m)")
    ax[1].plot(t, x_after - log.x, lw=0.8, label=f"extended (held-out RMS {report['position_rmse_after']:.3g} m)")
    for a in ax:
        a.axvline(split, color="grey", ls="--", lw=0.8)
    ax[1].set_ylabel("simulated - measured (m)")
    ax[1].set_xlabel("time (s); dashed: start of the held-out block")
    ax[1].legend(fontsize=8)
    paths.append(save_figure_atomic(fig, out_dir / "simulation.png"))
    plt.close(fig)

    rb, ra = np.where(used, before.residual, np.nan), np.where(used, after.residual, np.nan)
    fig, ax = plt.subplots(3, 2, figsize=(11, 10))
    ax = ax.ravel()
    ax[0].plot(t, rb, lw=0.6, label=f"nominal (held-out RMS {report['rmse_before']:.3g} N)")
    ax[0].plot(t, ra, lw=0.6, label=f"extended ({report['rmse_after']:.3g} N)")
    ax[0].axvline(split, color="grey", ls="--", lw=0.8)
    ax[0].set_xlabel("time (s)")
    ax[0].legend(fontsize=8)
    shown = thinned(np.flatnonzero(used))
    for a, xs, lab in ((ax[1], np.asarray(prep.v), "velocity (m/s)"), (ax[2], np.asarray(prep.x), "position (m)")):
        a.plot(xs[shown], np.asarray(before.residual)[shown], ".", ms=1, alpha=0.4, label="nominal")
        a.plot(xs[shown], np.asarray(after.residual)[shown], ".", ms=1, alpha=0.4, label="extended")
        a.set_xlabel(lab)
        a.legend(fontsize=8, markerscale=8)
    for r, lab in ((before.residual, "nominal"), (after.residual, "extended")):
        f, p = welch(np.where(used, r, 0.0), fs=1.0 / log.Ts, nperseg=min(4096, t.shape[0] // 4))
        ax[3].loglog(f[1:], p[1:], lw=0.8, label=lab)
    ax[3].axvline(prep.cutoff_hz, color="grey", ls=":", lw=0.8)
    ax[3].set_xlabel("frequency (Hz); dotted: cut-off of the estimates")
    ax[3].set_ylabel("PSD (N^2/Hz)")
    ax[3].legend(fontsize=8)
    lags = np.arange(-int(0.5 / log.Ts), int(0.5 / log.Ts) + 1)
    for r, lab in ((before.residual, "nominal"), (after.residual, "extended")):
        r0 = np.where(used, r - r[used].mean(), 0.0)
        ax[4].plot(lags * log.Ts, cross_correlation(r0, log.u, lags), lw=0.8, label=lab)
    ax[4].set_xlabel("lag of u (s)")
    ax[4].set_ylabel("normalised cross-correlation")
    ax[4].legend(fontsize=8)
    ax[5].axis("off")
    ax[5].text(0, 1, report["summary"], va="top", ha="left", fontsize=6.5, family="monospace", wrap=True)
    for a, title in zip(ax[:5], ("force residual against time", "against velocity", "against position",
                                 "spectrum", "cross-correlation with the input u")):
        a.set_title(title, fontsize=10)
    for a in ax[:3]:
        a.set_ylabel("force residual (N)")
    fig.tight_layout()
    paths.append(save_figure_atomic(fig, out_dir / "residual.png"))
    plt.close(fig)

    if before.residual_u is not None:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        mask = np.asarray(prep.train_u) | np.asarray(prep.held_u)
        ax.plot(t, np.where(mask, before.residual_u, np.nan), lw=0.6, label="nominal: Kf (u - u_law)")
        ax.plot(t, np.where(mask, after.residual_u, np.nan), lw=0.6, label="extended: Kf (u - u_law - d)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("controller residual (N)")
        ax.set_title("What the logged u holds beyond the controller law")
        ax.legend(fontsize=8)
        paths.append(save_figure_atomic(fig, out_dir / "controller_residual.png"))
        plt.close(fig)
    return paths
