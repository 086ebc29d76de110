"""The legibility check finds each kind of unreadable figure and passes a readable one.

The conftest runs :func:`figure_check.legibility_problems` on every figure a test saves; these
tests show that each of its rules can fail.
"""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from figure_check import legibility_problems  # noqa: E402
from tuning.figures import shared_legend  # noqa: E402

T = np.linspace(0.0, 1.0, 400)


def legend_beside(ax):
    """The legend to the right of the axes, outside them."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)


@pytest.fixture(autouse=True)
def close_all():
    yield
    plt.close("all")


def two_lines(ax):
    ax.plot(T, np.sin(2 * np.pi * T), label="sine")
    ax.plot(T, np.cos(2 * np.pi * T), label="cosine")


def test_a_readable_figure_has_no_problem():
    fig, ax = plt.subplots(2, 1, sharex=True, layout="constrained")
    for a in ax:
        two_lines(a)
        a.set_ylabel("signal (V)")
    ax[1].set_xlabel("time (s)")
    shared_legend(fig, ax)
    assert legibility_problems(fig) == []


def test_a_legend_beside_the_axes_covers_nothing():
    fig, ax = plt.subplots(layout="constrained")
    two_lines(ax)
    legend_beside(ax)
    assert legibility_problems(fig) == []


def test_a_legend_over_the_lines_is_found():
    fig, ax = plt.subplots()
    two_lines(ax)
    ax.legend(loc="center")  # the sine crosses the middle; the cosine is at its trough there
    problems = legibility_problems(fig, "f.png")
    assert any(p.startswith("f.png: 'axes': the legend covers sine") for p in problems)
    assert not any("covers cosine" in p for p in problems)


def test_a_legend_over_a_horizontal_limit_line_is_found():
    # the line has two points, both outside the legend: only its segment crosses it
    fig, ax = plt.subplots()
    ax.plot(T, T, label="ramp")
    ax.axhline(0.95, color="r", label="limit")
    ax.legend(loc="upper left")
    assert any("legend covers limit" in p for p in legibility_problems(fig))


def test_a_legend_over_bars_is_found():
    fig, ax = plt.subplots()
    ax.bar([0, 1], [1.0, 1.0], label="a")
    ax.bar([0.4, 1.4], [1.0, 1.0], label="b")
    ax.legend(loc="upper right")
    assert any("legend covers" in p for p in legibility_problems(fig))


def test_a_line_without_a_legend_entry_is_found():
    fig, ax = plt.subplots(layout="constrained")
    two_lines(ax)
    ax.axvline(0.5, color="grey", ls="--")  # drawn, explained nowhere
    legend_beside(ax)
    assert [p for p in legibility_problems(fig) if "no legend entry" in p] == [
        "figure: 'axes': <unlabelled Line2D> has no legend entry"]


def test_one_series_needs_no_legend_and_a_stem_plot_is_one_series():
    fig, ax = plt.subplots(layout="constrained")
    ax.stem(T[::40], np.sin(T[::40]), basefmt=" ")
    assert legibility_problems(fig) == []


def test_a_name_given_twice_is_found():
    fig, ax = plt.subplots(layout="constrained")
    ax.plot(T, T, label="model")
    ax.plot(T, T ** 2, label="model")
    legend_beside(ax)
    assert any("names 'model' more than once" in p for p in legibility_problems(fig))


def test_a_label_past_the_figure_edge_is_found():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot(T, T)
    ax.set_xlabel("time (s)")
    fig.subplots_adjust(bottom=0.0)  # the tick labels and the x label below the figure
    assert any("passes the figure's edge" in p for p in legibility_problems(fig))


def test_a_figure_text_past_the_edge_is_found():
    fig, ax = plt.subplots(layout="constrained")
    ax.plot(T, T)
    fig.text(0.9, 0.5, "a note that runs on past the right edge of the figure")
    assert any("figure text" in p for p in legibility_problems(fig))


def test_plots_whose_labels_overlap_are_found():
    fig, ax = plt.subplots(2, 1, figsize=(4, 3))
    for a in ax:
        a.plot(T, T)
        a.set_title("a title")
        a.set_xlabel("time (s)")
    fig.subplots_adjust(hspace=0.0)  # the upper plot's x label over the lower plot's title
    assert any("overlap" in p for p in legibility_problems(fig))
