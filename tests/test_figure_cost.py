"""A figure is laid out once for both of its files (the PNG's layout, the one savefig
computes), keeps its layout engine afterwards, and Fig. 2's y labels stay aligned
down the labelled column.

The designs are stand-ins with only what the plots read (``used``, ``norm_post``),
seeded random data, N = 3, small T.
"""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.layout_engine import ConstrainedLayoutEngine

from sparselqg.studies import plots

T, N, DT = 12, 3, 0.05
SENSORS = [["gps", "range", "a much longer sensor name"]] * N
AGENTS = ["R1", "R2", "R3"]


def sensor_usage(stem=None):
    rng = np.random.default_rng(7)
    cases = {name: SimpleNamespace(used=[rng.random((T + 1, 3)) < 0.5 for _ in range(N)],
                                   norm_post=rng.random((N, T + 1)) * 100 + 0.5)
             for name in ("λ = 50", "λ = 1000", "adaptive (L1 = 1000, L2 = 250)")}
    return plots.plot_sensor_usage(cases, SENSORS, AGENTS, DT, stem, agents=None)


@pytest.fixture
def layouts(monkeypatch):
    """The number of constrained layouts computed meanwhile."""
    count = [0]
    execute = ConstrainedLayoutEngine.execute

    def counted(self, fig):
        count[0] += 1
        return execute(self, fig)

    monkeypatch.setattr(ConstrainedLayoutEngine, "execute", counted)
    return count


def test_the_png_and_the_pdf_are_laid_out_once(tmp_path, layouts):
    sensor_usage(tmp_path / "fig2")
    assert layouts[0] == 1
    assert {p.name for p in tmp_path.iterdir()} == {"fig2.png", "fig2.pdf"}


def test_the_png_is_the_one_savefig_lays_out_and_the_engine_is_kept(tmp_path):
    fig = sensor_usage(tmp_path / "fig2")
    assert isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)  # re-lays out if resized
    plain = io.BytesIO()                  # the same figure, laid out by savefig itself
    with plots.matplotlib.rc_context(plots.STYLE):
        sensor_usage().savefig(plain, format="png", dpi=plots.PNG_DPI)
    assert (tmp_path / "fig2.png").read_bytes() == plain.getvalue()


def test_the_first_columns_y_labels_are_aligned():
    fig = sensor_usage()
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    first_column = [ax for ax in fig.axes if ax.get_subplotspec().is_first_col()]
    assert len(first_column) == 2 * N
    # a rotated label's right edge faces its axis (one line or two)
    edges = {round(ax.yaxis.label.get_window_extent(renderer).x1, 3) for ax in first_column}
    assert len(edges) == 1, edges
