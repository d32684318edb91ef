"""Figures of a full-body marker set (a Plug-in Gait file holds 177 markers): the legend
used to push the axes off the figure (matplotlib: "bottom cannot be >= top")."""


import numpy as np
import pytest

from mocap.core.vocabulary import MEASURED
from mocap.report import figures



def _series(n_markers, n_frames=50):
    rng = np.random.default_rng(0)
    t = np.arange(n_frames) / 100.0
    values = rng.normal(size=(n_frames, n_markers, 3))
    status = np.full((n_frames, n_markers), MEASURED)
    markers = [f"M{i}" for i in range(n_markers)]
    return figures._series_figure(t, values, status, markers, labels=("x", "y", "z"), unit="m",
                                  title="positions", magnitude=False)


@pytest.mark.parametrize("n_markers", [2, 24, 25, 177])
def test_series_figure_keeps_its_axes_inside_with_any_marker_count(n_markers):
    fig = _series(n_markers)
    fig.canvas.draw()
    boxes = [ax.get_position() for ax in fig.axes]
    legend_top = fig.legends[0].get_window_extent().transformed(fig.transFigure.inverted()).y1
    for box in boxes:
        assert 0 < box.y0 < box.y1 <= 1
        assert box.height * fig.get_size_inches()[1] >= figures.MIN_AXES_IN * 0.99
        assert box.y0 > legend_top - 0.02         # the legend sits below the axes, not over them
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    if n_markers <= figures.LEGEND_MAX_MARKERS:
        assert labels == [f"M{i}" for i in range(n_markers)]
    else:
        assert labels[:figures.LEGEND_MAX_MARKERS - 1] == [f"M{i}" for i in range(figures.LEGEND_MAX_MARKERS - 1)]
        assert labels[figures.LEGEND_MAX_MARKERS - 1] == \
            f"and {n_markers - figures.LEGEND_MAX_MARKERS + 1} more markers"


def test_margins_larger_than_the_figure_grow_it():
    fig = figures._figure(10, 3)
    fig.subplots(3, 1, squeeze=False)
    figures._place(fig, top=0.4, bottom=5.0)
    w, h = fig.get_size_inches()
    assert h == pytest.approx(0.4 + 5.0 + 3 * figures.MIN_AXES_IN + 2 * 0.15)
    for ax in fig.axes:
        assert ax.get_position().height * h == pytest.approx(figures.MIN_AXES_IN, rel=1e-6)
