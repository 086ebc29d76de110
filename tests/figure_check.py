"""What makes a figure unreadable, found by geometry on the drawn figure.

:func:`legibility_problems` draws a matplotlib figure and returns one line per problem:

* a text (title, label, tick label, legend, note) outside the figure's box, i.e. cut off;
* two axes whose drawn extents (labels and ticks included) overlap, i.e. text over text;
* a drawn line, marker set or bar series without its own legend entry in an axes that draws
  more than one, or a legend that names an entry twice;
* a legend over data: a point of a line (the segments between points included), a marker or a
  bar inside the legend's box.

The conftest runs it on every figure a test saves, so every plot the commands write is checked
wherever a test makes it.
"""
from __future__ import annotations

import numpy as np

#: Pixels a box may pass the figure's edge or another box by (anti-aliasing, rounding).
SLACK_PX = 1.0
#: Spacing of the points a line's segments are sampled at when looking for a legend over them.
SEGMENT_STEP_PX = 2.0


def _inside(inner, outer, slack=SLACK_PX) -> bool:
    return (inner.x0 >= outer.x0 - slack and inner.y0 >= outer.y0 - slack
            and inner.x1 <= outer.x1 + slack and inner.y1 <= outer.y1 + slack)


def _overlap(a, b, slack=SLACK_PX) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > slack and min(a.y1, b.y1) - max(a.y0, b.y0) > slack


def _draws(line) -> bool:
    """A visible line with points that puts ink somewhere (a line style or a marker)."""
    return (line.get_visible() and np.asarray(line.get_xdata()).size >= 1
            and (line.get_linestyle() not in ("None", "none", "", " ") or line.get_marker() not in ("None", "none", "", " ", None)))


def _data_artists(axes):
    """Series drawn in ``axes`` (what a legend should name): lines, marker sets, bars and stems.

    A container (bars, stems) is one series; the lines and patches it is made of are not counted again.
    """
    from matplotlib.collections import PathCollection, PolyCollection

    parts = {id(child) for c in axes.containers for child in c.get_children()}
    out = [ln for ln in axes.lines if _draws(ln) and id(ln) not in parts]
    out += [c for c in axes.collections
            if isinstance(c, (PathCollection, PolyCollection)) and c.get_visible() and id(c) not in parts]
    return out + list(axes.containers)


def _name(artist) -> str:
    label = artist.get_label()
    return label if label and not label.startswith("_") else f"<unlabelled {type(artist).__name__}>"


def _display_points(artist, axes) -> np.ndarray:
    """Where ``artist`` puts ink, in display pixels, clipped to the axes' box."""
    from matplotlib.container import BarContainer, Container
    from matplotlib.lines import Line2D

    if isinstance(artist, Container) and not isinstance(artist, BarContainer):  # stems: their marker line
        return _display_points(artist.get_children()[0], axes)
    if isinstance(artist, BarContainer):
        pts = []
        for patch in artist.patches:
            bb = patch.get_window_extent()
            xs = np.linspace(bb.x0, bb.x1, max(2, int((bb.x1 - bb.x0) / SEGMENT_STEP_PX)))
            ys = np.linspace(bb.y0, bb.y1, max(2, int((bb.y1 - bb.y0) / SEGMENT_STEP_PX)))
            pts.append(np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2))
        p = np.concatenate(pts) if pts else np.zeros((0, 2))
    elif isinstance(artist, Line2D):
        xy = np.column_stack([np.asarray(artist.get_xdata(), float), np.asarray(artist.get_ydata(), float)])
        with np.errstate(invalid="ignore", divide="ignore"):
            p = artist.get_transform().transform(xy)
        if artist.get_linestyle() not in ("None", "none", "", " ") and p.shape[0] >= 2:
            a, b = p[:-1], p[1:]
            ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
            a, b = a[ok], b[ok]
            n = np.clip(np.ceil(np.hypot(*(b - a).T) / SEGMENT_STEP_PX), 1, 10_000).astype(int)
            seg = np.repeat(np.arange(a.shape[0]), n)
            frac = (np.arange(seg.shape[0]) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
            p = np.concatenate([a[seg] + (b - a)[seg] * frac[:, None], b[-1:]]) if a.shape[0] else p
    else:
        offsets = np.asarray(artist.get_offsets(), float)
        p = artist.get_offset_transform().transform(offsets) if offsets.size else np.zeros((0, 2))
    p = p[np.isfinite(p).all(1)]
    bb = axes.bbox
    keep = (p[:, 0] >= bb.x0) & (p[:, 0] <= bb.x1) & (p[:, 1] >= bb.y0) & (p[:, 1] <= bb.y1)
    return p[keep]


def _groups(fig):
    """Axes that share a box (twins) are one group: one set of data, legends and labels."""
    groups = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        box = tuple(np.round(ax.get_position().bounds, 6))
        for g in groups:
            if g[0] == box:
                g[1].append(ax)
                break
        else:
            groups.append((box, [ax]))
    return [axes for _, axes in groups]


def legibility_problems(fig, where: str = "figure") -> list:
    """Every reason ``fig`` is hard to read, one line each (empty: none found).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    where : str
        Name used in the messages (the file's name).

    Returns
    -------
    list of str
    """
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    problems = []
    groups = _groups(fig)
    boxes = []
    for i, axes in enumerate(groups):
        title = axes[0].get_title() or axes[0].get_ylabel() or f"axes {i}"
        box = None
        for ax in axes:
            tb = ax.get_tightbbox(renderer)
            if tb is None:
                continue
            if not _inside(tb, fig.bbox):
                problems.append(f"{where}: '{title}': a label, tick or legend passes the figure's edge")
            box = tb if box is None else type(tb).union([box, tb])
        boxes.append((title, box))
    for k, (ta, a) in enumerate(boxes):
        for tb_, b in boxes[k + 1:]:
            if a is not None and b is not None and _overlap(a, b):
                problems.append(f"{where}: '{ta}' and '{tb_}' overlap (text over another plot)")
    for text in fig.texts:
        if text.get_visible() and text.get_text().strip() and not _inside(text.get_window_extent(renderer), fig.bbox):
            problems.append(f"{where}: figure text '{text.get_text()[:40]}' passes the figure's edge")
    fig_legends = list(fig.legends)
    for leg in fig_legends:
        if not _inside(leg.get_window_extent(renderer), fig.bbox):
            problems.append(f"{where}: the figure legend passes the figure's edge")

    for axes in groups:
        title = axes[0].get_title() or axes[0].get_ylabel() or "axes"
        legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None] + fig_legends
        entries = [t.get_text() for leg in legends for t in leg.get_texts()]
        for leg in legends:
            names = [t.get_text() for t in leg.get_texts()]
            for dup in sorted({n for n in names if names.count(n) > 1}):
                problems.append(f"{where}: '{title}': the legend names '{dup}' more than once")
        drawn = [(ax, art) for ax in axes for art in _data_artists(ax)]
        if len(drawn) >= 2:
            for _, art in drawn:
                if _name(art) not in entries:
                    problems.append(f"{where}: '{title}': {_name(art)} has no legend entry")
        for leg in legends:
            lb = leg.get_window_extent(renderer)
            for ax, art in drawn:
                p = _display_points(art, ax)
                inside = (p[:, 0] > lb.x0) & (p[:, 0] < lb.x1) & (p[:, 1] > lb.y0) & (p[:, 1] < lb.y1)
                if inside.any():
                    problems.append(f"{where}: '{title}': the legend covers {_name(art)} "
                                    f"({int(inside.sum())} points)")
    return problems
