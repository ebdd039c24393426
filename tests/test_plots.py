"""Figures: every plot returns its Figure, writes nothing without a stem and a
readable PNG and PDF, atomically, with one; the Pareto front.

The designs here are stand-ins with only the attributes the plots read
(``used``, ``norm_post``), filled with seeded random data, N = 3, small T.
"""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import matplotlib.figure
import matplotlib.image
import numpy as np
import pytest

from sparselqg.errors import DimensionError
from sparselqg.studies import plots
from sparselqg.studies.engine import IN_PROCESS

T, N, DT = 12, 3, 0.05
SENSORS = [["R1", "R2", "R3"]] * N
AGENTS = ["R1", "R2", "R3"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def fake_design(rng, p_used, horizon=T):
    """Sensor masks and covariance norms shaped like an EstimatorDesign's."""
    return SimpleNamespace(
        used=[rng.random((horizon + 1, 3)) < p_used for _ in range(N)],
        norm_post=rng.random((N, horizon + 1)) + 0.5,
    )


def check_outputs(figure, folder, stem_name):
    """The figure is returned, and exactly ``<stem>.png`` and ``<stem>.pdf`` exist,
    valid, and nothing else."""
    assert isinstance(figure, matplotlib.figure.Figure)
    png, pdf = folder / f"{stem_name}.png", folder / f"{stem_name}.pdf"
    assert sorted(p.name for p in folder.iterdir()) == sorted([png.name, pdf.name])
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert pdf.read_bytes()[:4] == b"%PDF"


def test_plot_sensor_usage_writes_png_and_pdf(tmp_path):
    rng = np.random.default_rng(0)
    cases = {"λ = 50": fake_design(rng, 0.7), "adaptive": fake_design(rng, 0.3)}
    figure = plots.plot_sensor_usage(cases, SENSORS, AGENTS, DT, tmp_path / "fig2")
    check_outputs(figure, tmp_path, "fig2")


def test_plot_sensor_usage_all_agents_and_dotted_stem(tmp_path):
    rng = np.random.default_rng(1)
    cases = {"λ = 0.5": fake_design(rng, 0.5)}
    figure = plots.plot_sensor_usage(cases, SENSORS, AGENTS, DT, tmp_path / "lam_0.5", agents=None)
    check_outputs(figure, tmp_path, "lam_0.5")


def test_plot_sensor_usage_refuses_different_horizons(tmp_path):
    rng = np.random.default_rng(2)
    cases = {"a": fake_design(rng, 0.5), "b": fake_design(rng, 0.5, horizon=T + 1)}
    with pytest.raises(DimensionError, match="same horizon"):
        plots.plot_sensor_usage(cases, SENSORS, AGENTS, DT, tmp_path / "fig2")


def test_plot_adaptive_lambda_writes_png_and_pdf(tmp_path):
    rng = np.random.default_rng(3)
    L1, L2 = 1000.0, 250.0
    gain_norms = [rng.random((T + 1, 3)) + 0.1 for _ in range(N)]
    gain_norms[0][:, 1:] = 0.0  # the leader's gains on the followers vanish (convention 15)
    lam = [np.where(g > 0, L1 / np.maximum(g, 1e-300), L2) for g in gain_norms]
    figure = plots.plot_adaptive_lambda(
        lam, gain_norms, SENSORS, AGENTS, DT, L1, L2, tmp_path / "fig3"
    )
    check_outputs(figure, tmp_path, "fig3")


def test_plot_trajectories_writes_png_and_pdf(tmp_path):
    rng = np.random.default_rng(4)
    k = np.arange(T + 1)
    reference = np.stack([30 * np.cos(k * DT), 30 * np.sin(3 * k * DT)], axis=1)
    cases = {}
    for name in ("λ = 0", "λ = 50", "λ = 1000", "adaptive"):
        x = rng.normal(size=(25, T + 1, 4 * N)).cumsum(axis=1)
        cases[name] = {"x": x}
    cases["adaptive"]["x_mean"] = cases["adaptive"]["x"].mean(axis=0)
    figure = plots.plot_trajectories(cases, reference, tmp_path / "fig4")
    check_outputs(figure, tmp_path, "fig4")


def test_plot_trajectories_refuses_bad_state_size(tmp_path):
    reference = np.zeros((T + 1, 2))
    cases = {"a": {"x": np.zeros((2, T + 1, 6))}}
    with pytest.raises(DimensionError, match="4 \\* n_robots"):
        plots.plot_trajectories(cases, reference, tmp_path / "fig4")


def test_plot_tradeoff_writes_png_and_pdf_reproducibly(tmp_path):
    rng = np.random.default_rng(5)
    usage = rng.random(8)
    cost = 100 + 50 / (usage + 0.1) + rng.normal(0, 10, 8)
    labels = [f"design {k}" for k in range(8)]
    groups = ["constant"] * 4 + ["adaptive"] * 4
    first = plots.plot_tradeoff(usage, cost, labels, tmp_path / "a" / "tradeoff", groups=groups)
    check_outputs(first, tmp_path / "a", "tradeoff")
    plots.plot_tradeoff(usage, cost, labels, tmp_path / "b" / "tradeoff", groups=groups)
    pdfs = [(tmp_path / folder / "tradeoff.pdf").read_bytes() for folder in "ab"]
    assert pdfs[0] == pdfs[1]  # no timestamp in the PDF


def test_plot_tradeoff_without_labels_or_front(tmp_path):
    figure = plots.plot_tradeoff([0.2, 0.8], [3.0, 1.0], None, tmp_path / "t", pareto=False)
    check_outputs(figure, tmp_path, "t")


def test_plot_tradeoff_refuses_mismatched_lengths(tmp_path):
    with pytest.raises(DimensionError, match="groups must have 2 entries"):
        plots.plot_tradeoff([0.2, 0.8], [3.0, 1.0], None, tmp_path / "t", groups=["a"])


def test_failed_save_leaves_no_temporary_file(tmp_path, monkeypatch):
    def broken_savefig(self, handle, **kwargs):
        handle.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken_savefig)
    with pytest.raises(OSError, match="disk full"):
        plots.plot_tradeoff([0.2, 0.8], [3.0, 1.0], None, tmp_path / "t")
    assert list(tmp_path.iterdir()) == []


def plot_data(rng) -> dict:
    """Arguments (all but the stem) of every plotting function, by name."""
    k = np.arange(T + 1)
    gain_norms = [rng.random((T + 1, 3)) + 0.1 for _ in range(N)]
    return {
        "plot_sensor_usage": ({"a": fake_design(rng, 0.5)}, SENSORS, AGENTS, DT),
        "plot_adaptive_lambda": ([1000.0 / g for g in gain_norms], gain_norms, SENSORS, AGENTS,
                                 DT, 1000.0, 250.0),
        "plot_trajectories": ({"a": {"x": rng.normal(size=(3, T + 1, 4 * N))}},
                              np.stack([np.cos(k * DT), np.sin(k * DT)], axis=1)),
        "plot_tradeoff": (rng.random(4), rng.random(4) + 1.0),
        "plot_comparison": (rng.random(4), rng.random(4) + 1.0, ["a", "a", "b", "b"],
                            ["paper", "refit", "paper", "refit"]),
    }


def test_every_plotting_function_is_covered():
    plotting = sorted(name for name in plots.__all__ if name.startswith("plot_"))
    assert plotting == sorted(plot_data(np.random.default_rng(0)))


@pytest.mark.parametrize("name", sorted(plot_data(np.random.default_rng(0))))
def test_a_figure_without_a_stem_writes_nothing(name, tmp_path, monkeypatch):
    """What a notebook does: the figure comes back, and no file is written, neither
    where a stem would have gone nor in the working folder."""
    monkeypatch.chdir(tmp_path)
    args = plot_data(np.random.default_rng(7))[name]
    figure = getattr(plots, name)(*args)
    assert isinstance(figure, matplotlib.figure.Figure)
    assert figure.axes and list(tmp_path.iterdir()) == []
    assert getattr(plots, name)(*args, stem=None).axes
    assert list(tmp_path.iterdir()) == []
    written = getattr(plots, name)(*args, stem=tmp_path / "out" / name)
    check_outputs(written, tmp_path / "out", name)


@pytest.mark.parametrize(
    ("usage", "cost", "expected"),
    [
        # (0.3, 4) is dominated by (0.2, 3); given out of order on purpose
        ([0.5, 0.1, 0.3, 0.2], [1.0, 5.0, 4.0, 3.0], [1, 3, 0]),
        # equal usage: the higher cost is dominated; equal cost: the higher usage
        ([0.2, 0.2, 0.3, 0.5], [4.0, 3.0, 1.0, 1.0], [1, 2]),
        # duplicates do not dominate each other: both copies stay, in index order
        ([0.4, 0.2, 0.2, 0.1], [2.0, 3.0, 3.0, 3.0], [3, 0]),
        ([0.4, 0.2, 0.2, 0.6], [2.0, 3.0, 3.0, 1.0], [1, 2, 0, 3]),
        # equal cost at higher usage is dominated, as is anything worse in both
        ([0.1, 0.2, 0.3], [1.0, 2.0, 1.0], [0]),
        # NaN or infinite points are never on the front
        ([0.1, np.nan, 0.3, np.inf], [5.0, 0.0, 1.0, 0.0], [0, 2]),
        ([], [], []),
    ],
)
def test_pareto_front_hand_made(usage, cost, expected):
    front = plots.pareto_front(usage, cost)
    assert front.dtype.kind == "i"
    assert front.tolist() == expected


def test_pareto_front_matches_the_definition_on_a_grid_with_ties():
    rng = np.random.default_rng(6)
    usage = rng.integers(0, 6, 60) / 5  # few values: many ties and duplicates
    cost = rng.integers(0, 6, 60).astype(float)
    dominated = [
        any(
            usage[a] <= usage[b]
            and cost[a] <= cost[b]
            and (usage[a], cost[a]) != (usage[b], cost[b])
            for a in range(60)
        )
        for b in range(60)
    ]
    expected = sorted(
        (k for k in range(60) if not dominated[k]), key=lambda k: (usage[k], cost[k], k)
    )
    assert plots.pareto_front(usage, cost).tolist() == expected


def test_pareto_front_refuses_mismatched_shapes():
    with pytest.raises(DimensionError, match="same length"):
        plots.pareto_front([0.1, 0.2], [1.0])


def test_importing_the_package_does_not_import_matplotlib():
    code = "import sys, sparselqg; print('matplotlib' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"


# ------------------------------------------------------- figures for N > 3 and for humans


def agents_design(rng, n_agents, n_sensors, horizon=T):
    return SimpleNamespace(used=[rng.random((horizon + 1, n_sensors)) < 0.5
                                 for _ in range(n_agents)],
                           norm_post=rng.random((n_agents, horizon + 1)) + 0.5)


def inside(box, outer, slack=0.5):
    """``box`` lies within ``outer`` (display units, half a pixel of rounding)."""
    return (outer.x0 - slack <= box.x0 and box.x1 <= outer.x1 + slack
            and outer.y0 - slack <= box.y0 and box.y1 <= outer.y1 + slack)


def rendered(figure):
    """The figure drawn as it is saved, and its renderer."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    return canvas.get_renderer()


def test_fig2_of_a_four_agent_game_shows_every_agent_and_its_whole_legend():
    """A platoon's four agents with six sensors each: one row of lanes per agent, and
    the legend's seven entries inside the figure (wrapped onto rows as needed)."""
    rng = np.random.default_rng(10)
    sensors = [["gps1", "gps2", "gps3", "gps4", "radar gap", "wheel speed"]] * 4
    agents = ["R1", "R2", "R3", "R4"]
    cases = {"λ = 50": agents_design(rng, 4, 6), "adaptive": agents_design(rng, 4, 6)}
    figure = plots.plot_sensor_usage(cases, sensors, agents, DT)
    renderer = rendered(figure)
    rows = [ax.get_ylabel() for ax in figure.axes if ax.get_ylabel().endswith("sensors")]
    assert rows == [f"{name}\nsensors" for name in agents]
    (legend,) = figure.legends
    assert len(legend.get_texts()) == 7
    assert inside(legend.get_window_extent(renderer), figure.bbox)
    assert not figure.get_suptitle()


def test_fig2_of_some_agents_says_which_in_its_title():
    rng = np.random.default_rng(11)
    cases = {"a": agents_design(rng, 4, 2)}
    figure = plots.plot_sensor_usage(cases, [["x", "y"]] * 4, ["R1", "R2", "R3", "R4"], DT,
                                     agents=plots.PAPER_AGENTS)
    assert [ax.get_ylabel() for ax in figure.axes if ax.get_ylabel().endswith("sensors")] == \
        ["R1\nsensors", "R2\nsensors"]
    assert figure.get_suptitle() == "agents shown: R1, R2 (of 4)"


def test_every_legend_below_the_axes_fits_the_figure():
    rng = np.random.default_rng(12)
    names = [[f"a long sensor name {k}" for k in range(6)]] * 2
    gains = [rng.random((T + 1, 6)) + 0.1 for _ in range(2)]
    figure = plots.plot_adaptive_lambda([1000.0 / g for g in gains], gains, names,
                                        ["R1", "R2"], DT, 1000.0, 250.0)
    renderer = rendered(figure)
    assert inside(figure.legends[0].get_window_extent(renderer), figure.bbox)
    k = np.arange(T + 1)
    x = rng.normal(size=(2, T + 1, 4 * 8))
    figure = plots.plot_trajectories({"a": {"x": x}},
                                     np.stack([np.cos(k * DT), np.sin(k * DT)], axis=1))
    renderer = rendered(figure)
    assert inside(figure.legends[0].get_window_extent(renderer), figure.bbox)


def test_tradeoff_labels_do_not_overlap():
    """Twenty designs, some at nearly one point (a sweep over r_th that changes little):
    no two labels' boxes overlap, each stays in the figure, and a label that has no
    room is left out and counted."""
    rng = np.random.default_rng(13)
    usage = np.concatenate([0.3 + 0.002 * rng.random(10), rng.random(10)])
    cost = np.concatenate([100 + 0.1 * rng.random(10), 100 + 50 * rng.random(10)])
    labels = [f"constant λ={k}, r_th=0.{k}" for k in range(20)]
    figure = plots.plot_tradeoff(usage, cost, labels, groups=["a"] * 10 + ["b"] * 10)
    renderer = rendered(figure)
    ax = figure.axes[0]
    notes = [t for t in ax.texts if t.get_text() in labels]
    boxes = [t.get_window_extent(renderer) for t in notes]
    assert all(not a.overlaps(b) for k, a in enumerate(boxes) for b in boxes[k + 1:])
    assert all(inside(box, figure.bbox) for box in boxes)
    left = len(labels) - len(notes)
    counted = [t.get_text() for t in ax.texts if "left out" in t.get_text()]
    assert counted == ([f"{left} label{'s' if left != 1 else ''} left out: no room beside "
                        "the point"] if left else [])
    assert len(notes) >= 10


def test_a_name_that_is_not_mathtext_is_drawn_as_typed(tmp_path):
    """Sensor names are kept as given (the observation model does not check them);
    a figure draws one whose $...$ does not parse literally, and still saves."""
    rng = np.random.default_rng(14)
    sensors = [["$a_^b$", "$x_1$"]] * 2
    figure = plots.plot_sensor_usage({"a": agents_design(rng, 2, 2)}, sensors, ["R1", "R2"],
                                     DT, tmp_path / "fig2")
    ticks = [t.get_text() for ax in figure.axes for t in ax.get_yticklabels()]
    assert "\\$a_^b\\$ " in " ".join(ticks) and "$x_1$ " in " ".join(ticks)
    assert plots.drawn("cost \\$5 or $5") == "cost \\$5 or $5"      # one $: literal already
    assert plots.drawn("$a$ and \\$ and $_^$") == "\\$a\\$ and \\$ and \\$_^\\$"
    check_outputs(figure, tmp_path, "fig2")


def test_a_sweep_over_penalties_colours_its_points_by_penalty(tmp_path, monkeypatch):
    """grid.penalty: one colour per penalty (and kind of regularisation), one legend
    entry each."""
    from sparselqg.studies import sweep

    figures = []
    original = plots.plot_tradeoff
    monkeypatch.setattr(plots, "plot_tradeoff",
                        lambda *args, **kw: figures.append(original(*args, **kw)))
    path = tmp_path / "sweep.toml"
    path.write_text('scenario = "formation"\nrollouts = 2\nseeds = [0]\n\n[overrides]\n'
                    'horizon = 3\n\n[grid]\npenalty = ["paper", "whitened"]\n'
                    'regularization = [{kind = "constant", value = 0.0}, '
                    '{kind = "constant", value = 50.0}]\n')
    sweep.run_sweep(path, tmp_path / "out", scheduler=IN_PROCESS, show_progress=False)
    (figure,) = figures
    ax = figure.axes[0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["constant, paper penalty", "constant, whitened penalty", "Pareto front"]
    points = [c for c in ax.collections if c.get_label() in legend]
    assert [len(c.get_offsets()) for c in points] == [2, 2]
    colours = [tuple(c.get_facecolor()[0]) for c in points]
    assert colours[0] != colours[1]
