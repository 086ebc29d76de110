"""Legends that never cover data, for the figures the commands write.

Each figure is made with ``layout="constrained"`` so that a legend outside the axes gets its own
room and no label is cut at the figure's edge (the tests check every saved figure for both).
"""
from __future__ import annotations


def shared_legend(fig, axes, ncol: int | None = None, fontsize: float = 8):
    """One legend below the panels for every series the ``axes`` draw, each named once.

    Panels that draw the same series in the same style (nominal and extended model, paper and
    tuned gains) share the entry; the legend sits outside every panel, so it covers none.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Made with ``layout="constrained"``.
    axes : iterable of matplotlib.axes.Axes
    ncol : int, optional
        Columns (default: every entry on one row, at most 4).
    fontsize : float

    Returns
    -------
    matplotlib.legend.Legend
    """
    entries = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    return fig.legend(list(entries.values()), list(entries), loc="outside lower center",
                      ncol=ncol or min(4, len(entries)), fontsize=fontsize, frameon=False)
