"""Figures of the paper's Section IV, and trade-off plots for sweeps.

This is the only module that imports matplotlib; ``import sparselqg`` does not
load it. Figures are built on :class:`matplotlib.figure.Figure` directly (no
pyplot, no global figure state) and rendered by the Agg and PDF backends, so no
display is needed.

Every ``plot_*`` function takes plain data and returns the
:class:`~matplotlib.figure.Figure`, which a notebook shows. Given an output
*stem*, a path without suffix, it also writes ``<stem>.png`` (200 dpi) and
``<stem>.pdf``, each atomically (a temporary file in the same directory, then
:func:`os.replace`), creating missing parent directories; without one it writes
nothing. PDFs carry no creation date, so the same data give the same file.

Time axes show seconds: code step t = 0..T is drawn at ``t * dt`` (steps
0..T-1 are the T control steps, step T the terminal measurement).
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
import textwrap
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._optional import require

matplotlib = require("matplotlib", "figures")
from matplotlib import cbook  # noqa: E402  (after the check that matplotlib is there)
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.mathtext import MathTextParser  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ..errors import DimensionError  # noqa: E402
from .outputs import atomic_write_bytes  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.typing import ColorType, LineStyleType, RcKeyType

__all__ = [
    "pareto_front",
    "plot_sensor_usage",
    "plot_adaptive_lambda",
    "plot_trajectories",
    "plot_tradeoff",
    "plot_comparison",
]

PNG_DPI = 200
PAGE_WIDTH_IN = 7.0  # a two-column paper's full text width
PANEL_LETTERS = "abcdefghijklmnopqrstuvwxyz"
MAX_OVERLAID_ROLLOUTS = 20
#: The agents of the paper's Fig. 2, R1 and R2 (``agents=PAPER_AGENTS`` shows only them).
PAPER_AGENTS = (0, 1)
#: Where :func:`plot_tradeoff` tries a point's label, in points from it: nearest first.
LABEL_RADII = (4.0, 10.0, 18.0, 30.0)
LABEL_DIRECTIONS = ((1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1))

# Sizes for figures printed at page or column width: nothing below 7 pt.
STYLE: dict[RcKeyType, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "lines.linewidth": 1.0,
    "axes.linewidth": 0.6,
    "grid.linewidth": 0.4,
    "grid.alpha": 0.5,
    "pdf.fonttype": 42,  # embed TrueType, so text stays text in the PDF
}


def series_colors(count: int) -> list[ColorType]:
    """``count`` distinct colours, from matplotlib's tab10 (tab20 beyond ten)."""
    cmap = matplotlib.colormaps["tab10" if count <= 10 else "tab20"]
    return [cmap(k % cmap.N) for k in range(count)]


def drawn(text: str) -> str:
    """``text`` as a label draws it: as given where its ``$...$`` is mathtext that
    parses (matplotlib's own rule), else with every ``$`` escaped, drawn literally
    (a sensor named ``"$a_^b$"`` is kept as named and shown as typed)."""
    if "$" not in text or not cbook.is_math_text(text):
        return text
    try:
        MathTextParser("path").parse(text)
    except ValueError:
        return text.replace("\\$", "$").replace("$", "\\$")
    return text


def _legend_below(fig: Figure, handles: Sequence[Artist]) -> None:
    """The legend under the axes, in as many columns as fit the figure's width
    (one row where they all fit): never wider than the figure, so never clipped."""
    renderer = FigureCanvasAgg(fig).get_renderer()
    for ncols in range(len(handles), 0, -1):
        legend = fig.legend(handles=handles, loc="outside lower center", ncols=ncols,
                            frameon=False)
        if ncols == 1 or legend.get_window_extent(renderer).width <= fig.bbox.width:
            return
        legend.remove()


def finish_figure(fig: Figure, stem: str | os.PathLike[str] | None) -> Figure:
    """``fig``, written to ``<stem>.png`` and ``<stem>.pdf`` first when ``stem`` is
    given (called inside the style's context: the PDF reads its font type there)."""
    if stem is not None:
        _save(fig, stem)
    return fig


def _save(fig: Figure, stem: str | os.PathLike[str]) -> None:
    """Write ``fig`` to ``<stem>.png`` and ``<stem>.pdf`` atomically.

    ``stem`` is the output path without suffix; the suffixes are appended (so a
    stem such as ``"lambda_0.5"`` keeps its dot).
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    formats: tuple[tuple[str, dict[str, Any]], ...] = (
        ("png", {"dpi": PNG_DPI}),
        ("pdf", {"metadata": {"CreationDate": None}}),
    )
    with _laid_out_once(fig):
        for fmt, options in formats:
            buffer = io.BytesIO()
            fig.savefig(buffer, format=fmt, **options)
            atomic_write_bytes(stem.parent / f"{stem.name}.{fmt}", buffer.getvalue())


@contextlib.contextmanager
def _laid_out_once(fig: Figure) -> Iterator[None]:
    """``fig`` laid out once, at the PNG's resolution, and left so while it is saved;
    its layout engine is given back afterwards (a notebook's figure still lays itself
    out when resized).

    A figure with a layout engine is laid out again by every ``savefig``, after an
    extra pass over every artist to do it: for a PNG and a PDF, two layouts and two
    extra passes (half of Fig. 2's time) where one layout gives the same picture.
    """
    engine = fig.get_layout_engine()
    if engine is None:
        yield
        return
    dpi = fig.dpi
    fig.dpi = PNG_DPI         # the layout savefig computed for the PNG (text is measured)
    try:
        engine.execute(fig)
    finally:
        fig.dpi = dpi
    # None rather than "none" (a placeholder engine, for which savefig still makes its
    # extra pass); None takes the rc's engine where it names one, here none
    with matplotlib.rc_context({"figure.autolayout": False,
                                "figure.constrained_layout.use": False}):
        fig.set_layout_engine(None)
    try:
        yield
    finally:
        fig.set_layout_engine(engine)


def _points(usage: ArrayLike, cost: ArrayLike, **per_point: Sequence[object] | None,
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Checked 1-D arrays of sensor usage and cost, with one entry of every given
    ``per_point`` sequence (None: not given) per point."""
    usage = np.asarray(usage, dtype=float)
    cost = np.asarray(cost, dtype=float)
    if usage.ndim != 1 or usage.shape != cost.shape:
        raise DimensionError(
            f"usage and cost must be 1-D of the same length, got {usage.shape} and {cost.shape}"
        )
    for field, values in per_point.items():
        if values is not None and len(values) != usage.size:
            raise DimensionError(f"{field} must have {usage.size} entries, got {len(values)}")
    return usage, cost


def _fit_title(title: str, n_columns: int) -> str:
    """``title`` on as many lines as a panel of ``n_columns`` across the page needs
    (a long case name, "adaptive (L1 = 1000, L2 = 250)", would run past the
    figure's edge): broken before its parenthesis first, then between words. A
    character of the style's font is about half its size wide."""
    chars = max(12, int(0.8 * 72 * PAGE_WIDTH_IN / n_columns / (0.55 * STYLE["axes.titlesize"])))
    if len(title) <= chars:
        return title
    head, paren, rest = title.partition(" (")
    lines = [head, paren.strip() + rest] if paren else [title]
    return "\n".join(textwrap.fill(line, chars) for line in lines)


def _used_runs(used: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive True entries of a 1-D bool array, as (start, length)."""
    edges = np.diff(np.concatenate(([0], used.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return list(zip(starts.tolist(), (stops - starts).tolist(), strict=True))


def _shown_agents(agents: Sequence[int] | None, n_agents: int) -> list[int]:
    """The agents of :func:`plot_sensor_usage`'s rows, each one of the ``n_agents``."""
    if agents is None:
        return list(range(n_agents))
    if agents is PAPER_AGENTS:
        return list(PAPER_AGENTS[:n_agents])
    agents = list(agents)
    for k, i in enumerate(agents):
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)) \
                or not 0 <= i < n_agents:
            raise DimensionError(f"agents[{k}] is {i!r}, not one of the {n_agents} agents "
                                 f"(0 to {n_agents - 1})")
    if not agents:
        raise DimensionError("agents is empty: name at least one agent to show")
    return agents


def pareto_front(usage: ArrayLike, cost: ArrayLike) -> NDArray[np.int_]:
    """Indices of the points that no other point dominates, minimising both.

    Point a dominates point b when ``usage[a] <= usage[b]`` and
    ``cost[a] <= cost[b]`` with at least one inequality strict. Duplicated
    points do not dominate each other, so all copies of a non-dominated point
    are returned. Points with a NaN or infinite coordinate are never on the
    front.

    Parameters
    ----------
    usage, cost : (K,) array_like
        Sensor usage and cost of each point.

    Returns
    -------
    (F,) ndarray of int
        The non-dominated points, sorted by usage (then cost, then index).
    """
    usage = np.asarray(usage, dtype=float)
    cost = np.asarray(cost, dtype=float)
    if usage.ndim != 1 or usage.shape != cost.shape:
        raise DimensionError(
            f"usage and cost must be 1-D of the same length, got shapes "
            f"{usage.shape} and {cost.shape}"
        )
    finite = np.flatnonzero(np.isfinite(usage) & np.isfinite(cost))
    order = finite[np.lexsort((finite, cost[finite], usage[finite]))]
    front: list[int] = []
    for k in order:
        if not front or cost[k] < cost[front[-1]]:
            front.append(int(k))
        elif usage[k] == usage[front[-1]] and cost[k] == cost[front[-1]]:
            front.append(int(k))
    return np.array(front, dtype=int)


class UsageDesign(Protocol):
    """What :func:`plot_sensor_usage` reads of a design (an
    :class:`~sparselqg.EstimatorDesign`): its sensors used and covariance norms."""

    @property
    def used(self) -> Sequence[ArrayLike]: ...         # N × (T+1, P_i) bool

    @property
    def norm_post(self) -> ArrayLike: ...              # (N, T+1)


def plot_sensor_usage(
    cases: Mapping[str, UsageDesign],
    sensor_names: Sequence[Sequence[str]],
    agent_names: Sequence[str],
    dt: float,
    stem: str | os.PathLike[str] | None = None,
    agents: Sequence[int] | None = None,
) -> Figure:
    """The paper's Fig. 2: which sensors each agent uses, and its covariance norm.

    One column per case, two stacked panels per agent: above, one lane per
    sensor with a coloured bar at every step the sensor is used (the tick label
    gives its usage over the T control steps, convention 13); below, the Frobenius
    norm of the agent's own posterior covariance :math:`\\|\\Sigma^i_t\\|_F`, on a
    y axis shared across the cases.

    Parameters
    ----------
    cases : mapping of str to EstimatorDesign
        Column title -> design; each needs ``used`` (list of (T+1, P_i) bool)
        and ``norm_post`` ((N, T+1)). All designs must have the same T.
    sensor_names : sequence of sequence of str
        Sensor names of each agent; the same name gets the same colour
        everywhere.
    agent_names : sequence of str
    dt : float
        Time step in seconds.
    stem : str or path-like, optional
        Output path without suffix: write ``<stem>.png`` and ``<stem>.pdf``
        (default: write nothing).
    agents : sequence of int or None, optional
        Agents to show, as rows; by default (``None``) every agent.
        :data:`PAPER_AGENTS` shows R1 and R2 as the paper's Fig. 2 does; a figure
        of some agents only says which in its title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    agents = _shown_agents(agents, len(agent_names))
    designs = list(cases.values())
    time = np.arange(_common_steps(cases, sensor_names, agent_names)) * dt
    unique_names = list(dict.fromkeys(name for i in agents for name in sensor_names[i]))
    color_of = dict(zip(unique_names, series_colors(len(unique_names)), strict=True))

    with matplotlib.rc_context(STYLE):
        height_ratios = []
        for i in agents:
            height_ratios += [0.35 + 0.2 * len(sensor_names[i]), 1.4]
        fig = Figure(figsize=(PAGE_WIDTH_IN, 0.45 + sum(height_ratios)), layout="constrained")
        grid = fig.add_gridspec(len(height_ratios), len(designs), height_ratios=height_ratios)
        norm_axis_of_agent: dict[int, Axes] = {}  # the first column's, shared along the row
        labelled: list[Axes] = []  # the first column's panels, the only ones with y labels
        time_axis: Axes | None = None  # every panel shares the first one's time axis
        for col, (case, design) in enumerate(cases.items()):
            for row, i in enumerate(agents):
                lane_ax = fig.add_subplot(grid[2 * row, col], sharex=time_axis)
                time_axis = time_axis if time_axis is not None else lane_ax
                norm_ax = fig.add_subplot(
                    grid[2 * row + 1, col],
                    sharex=lane_ax,
                    sharey=norm_axis_of_agent.get(i),
                )
                norm_axis_of_agent.setdefault(i, norm_ax)
                _sensor_lanes(lane_ax, np.asarray(design.used[i], dtype=bool),
                              sensor_names[i], color_of, dt)
                if row == 0:
                    lane_ax.set_title(_fit_title(f"({PANEL_LETTERS[col]}) {case}",
                                                 len(designs)))
                if col == 0:
                    lane_ax.set_ylabel(f"{agent_names[i]}\nsensors")
                    labelled += [lane_ax, norm_ax]
                _norm_panel(norm_ax, time, np.asarray(design.norm_post)[i], dt,
                            agent_names[i] if col == 0 else None, row == len(agents) - 1)
        handles: list[Artist] = [
            Patch(color=color_of[name], label=f"sensor {drawn(name)} used")
            for name in unique_names
        ]
        handles.append(
            Line2D([], [], color="black", label=r"$\|\Sigma^i_t\|_F$ (own posterior covariance)")
        )
        _legend_below(fig, handles)
        if len(agents) < len(agent_names):
            shown = ", ".join(agent_names[i] for i in agents)
            fig.suptitle(f"agents shown: {shown} (of {len(agent_names)})")
        # only the labelled column: every aligned panel measures the tick labels of
        # all those aligned with it on every draw and layout pass (a third of the
        # figure's time when the other columns' unlabelled panels were aligned too)
        fig.align_ylabels(labelled)
        return finish_figure(fig, stem)


def _common_steps(cases: Mapping[str, UsageDesign], sensor_names: Sequence[Sequence[str]],
                  agent_names: Sequence[str]) -> int:
    """T+1, the same for every design, after checking one entry per agent everywhere."""
    for case, design in cases.items():
        if len(design.used) != len(agent_names) or len(sensor_names) != len(agent_names):
            raise DimensionError(
                f"case {case!r} has {len(design.used)} agents, sensor_names "
                f"{len(sensor_names)} and agent_names {len(agent_names)}: one entry per agent"
            )
    steps = {np.asarray(d.norm_post).shape[1] for d in cases.values()}
    if len(steps) != 1:
        raise DimensionError(f"all designs must have the same horizon, got T+1 in {sorted(steps)}")
    return steps.pop()


def _sensor_lanes(ax: Axes, used: NDArray[np.bool_], names: Sequence[str],
                  color_of: dict[str, ColorType],
                  dt: float) -> None:
    """One agent's lanes: a bar at every step a sensor is used, its usage on the tick."""
    n_sensors = used.shape[1]
    fractions = used[:-1].mean(axis=0)  # over the T control steps (convention 13)
    for rho, name in enumerate(names):
        lane = n_sensors - 1 - rho  # the first sensor on top
        runs = [((s - 0.5) * dt, length * dt) for s, length in _used_runs(used[:, rho])]
        ax.broken_barh(runs, (lane - 0.38, 0.76), facecolors=color_of[name])
    ax.set_yticks(
        range(n_sensors),
        [
            f"{drawn(name)} {100 * fraction:.0f}%"
            for name, fraction in zip(names[::-1], fractions[::-1], strict=True)
        ],
    )
    ax.set_ylim(-0.6, n_sensors - 0.4)
    ax.tick_params(axis="x", labelbottom=False, length=0)
    ax.tick_params(axis="y", length=0)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)


def _norm_panel(ax: Axes, time: np.ndarray, norm_post: np.ndarray, dt: float,
                agent_label: str | None, bottom: bool) -> None:
    """One agent's ‖Σ^i_t‖_F below its lanes: its y label in the first column only
    (``agent_label``), the time axis labelled on the bottom row only."""
    ax.plot(time, norm_post, color="black")
    ax.grid(True)
    ax.set_xlim(-0.5 * dt, time[-1] + 0.5 * dt)
    if agent_label is not None:
        ax.set_ylabel(rf"{agent_label}: $\|\Sigma^i_t\|_F$")
    else:
        ax.tick_params(axis="y", labelleft=False)
    if bottom:
        ax.set_xlabel("time [s]")
    else:
        ax.tick_params(axis="x", labelbottom=False)


def plot_adaptive_lambda(
    lam: Sequence[np.ndarray],
    gain_norms: Sequence[np.ndarray],
    sensor_names: Sequence[Sequence[str]],
    agent_names: Sequence[str],
    dt: float,
    L1: float,
    L2: float,
    stem: str | os.PathLike[str] | None = None,
) -> Figure:
    """The paper's Fig. 3: control-adaptive regularisation and the Nash gains behind it.

    One row per agent i. Left: :math:`\\lambda^{ij}_t` (log scale), one line per
    j, with a dotted line at :math:`L_2` and markers where
    :math:`\\lambda^{ij}_t = L_2`, the case :math:`\\Gamma^i_t[j] = 0` (convention 15).
    Right: :math:`\\|\\Gamma^i_t[j]\\|_F`, in the same colours, with the same
    markers at those steps (where the lines of several j coincide, the markers
    are staggered so each colour shows). Away from the
    :math:`L_2` case, :math:`\\lambda^{ij}_t = L_1 / \\|\\Gamma^i_t[j]\\|_F`.

    Parameters
    ----------
    lam : sequence of (T+1, P_i) ndarray
        Regularisation of each agent per sensor (NaN where none applies is
        drawn as a gap).
    gain_norms : sequence of (T+1, P_i) ndarray
        :math:`\\|\\Gamma^i_t[j]\\|_F` that produced ``lam``.
    sensor_names : sequence of sequence of str
        Names of agent i's sensors, i.e. of the j the lines stand for.
    agent_names : sequence of str
    dt : float
        Time step in seconds.
    L1, L2 : float
        The parameters of the control-adaptive rule.
    stem : str or path-like, optional
        Output path without suffix: write ``<stem>.png`` and ``<stem>.pdf``
        (default: write nothing).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if len(lam) != len(gain_norms) or len(lam) != len(agent_names):
        raise DimensionError(
            f"lam, gain_norms and agent_names must have one entry per agent, got "
            f"{len(lam)}, {len(gain_norms)} and {len(agent_names)}"
        )
    unique_names = list(dict.fromkeys(name for names in sensor_names for name in names))
    color_of = dict(zip(unique_names, series_colors(len(unique_names)), strict=True))

    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(PAGE_WIDTH_IN, 0.6 + 1.5 * len(lam)), layout="constrained")
        axes = fig.subplots(len(lam), 2, sharex=True, squeeze=False)
        for i, (lam_i, gain_i) in enumerate(zip(lam, gain_norms, strict=True)):
            lam_i = np.asarray(lam_i, dtype=float)
            gain_i = np.asarray(gain_i, dtype=float)
            if lam_i.shape != gain_i.shape or lam_i.shape[1] != len(sensor_names[i]):
                raise DimensionError(
                    f"lam[{i}] {lam_i.shape} and gain_norms[{i}] {gain_i.shape} must both be "
                    f"(T+1, {len(sensor_names[i])})"
                )
            time = np.arange(lam_i.shape[0]) * dt
            lam_ax, gain_ax = axes[i]
            lam_ax.axhline(L2, color="0.4", linestyle=":", linewidth=0.8)
            n_sensors = len(sensor_names[i])
            for j, name in enumerate(sensor_names[i]):
                color = color_of[name]
                lam_ax.plot(time, lam_i[:, j], color=color)
                gain_ax.plot(time, gain_i[:, j], color=color)
                # Lines at L2 (and at zero gain) coincide: stagger their markers by j.
                at_L2 = np.flatnonzero(np.isclose(lam_i[:, j], L2, rtol=1e-9, atol=0.0))
                spacing = max(n_sensors, at_L2.size // 15)
                for ax, values in ((lam_ax, lam_i), (gain_ax, gain_i)):
                    ax.plot(
                        time[at_L2],
                        values[at_L2, j],
                        linestyle="none",
                        marker="o",
                        markersize=3.5,
                        markerfacecolor="none",
                        markeredgecolor=color,
                        markevery=(j * spacing // n_sensors, spacing),
                    )
            lam_ax.set_yscale("log")
            lam_ax.set_ylabel(rf"{agent_names[i]}: $\lambda^{{ij}}_t$")
            gain_ax.set_ylabel(rf"{agent_names[i]}: $\|\Gamma^i_t[j]\|_F$")
            for ax in (lam_ax, gain_ax):
                ax.grid(True, which="major")
                ax.set_xlim(time[0], time[-1])
        axes[0, 0].set_title(rf"regularisation ($L_1 = {L1:g}$, $L_2 = {L2:g}$)")
        axes[0, 1].set_title("Nash gain block norm")
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        handles = [
            Line2D([], [], color=color_of[name], label=f"j = {drawn(name)}")
            for name in unique_names
        ]
        handles.append(
            Line2D(
                [],
                [],
                color="0.4",
                linestyle=":",
                marker="o",
                markerfacecolor="none",
                markersize=3.5,
                label=r"$\lambda^{ij}_t = L_2$ ($\Gamma^i_t[j] = 0$)",
            )
        )
        _legend_below(fig, handles)
        return finish_figure(fig, stem)


def plot_trajectories(
    cases: Mapping[str, Mapping[str, np.ndarray]],
    reference: ArrayLike,
    stem: str | os.PathLike[str] | None = None,
    robot_names: Sequence[str] | None = None,
) -> Figure:
    """The paper's Fig. 4: the robots' paths under each regularisation.

    One panel per case, in equal aspect: every robot's path in rollout 0 (solid),
    up to 20 rollouts as a light overlay to show the spread, the mean path
    (dotted) and the leader's reference path (dashed black). Robot j's
    position is ``x[..., 4j:4j+2]``.

    Parameters
    ----------
    cases : mapping of str to mapping
        Panel title -> ``{"x": (R, T+1, n) ndarray, "x_mean": (T+1, n) ndarray}``;
        ``x_mean`` (the mean over rollouts or the noise-free nominal path) is
        optional and defaults to the mean of ``x`` over rollouts. ``n`` is
        ``4 * n_robots``.
    reference : (T+1, 2) ndarray
        The leader's reference positions.
    stem : str or path-like, optional
        Output path without suffix: write ``<stem>.png`` and ``<stem>.pdf``
        (default: write nothing).
    robot_names : sequence of str, optional
        Defaults to ``R1, R2, ...``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    reference = np.asarray(reference, dtype=float)
    if reference.ndim != 2 or reference.shape[1] != 2:
        raise DimensionError(f"reference must be (T+1, 2), got {reference.shape}")
    n_cases = len(cases)
    if not n_cases:
        raise DimensionError("cases is empty: give at least one case's rollouts to draw")
    ncols = math.ceil(math.sqrt(n_cases))
    nrows = math.ceil(n_cases / ncols)

    with matplotlib.rc_context(STYLE):
        panel_width = PAGE_WIDTH_IN / ncols
        fig = Figure(figsize=(PAGE_WIDTH_IN, 0.5 + nrows * 0.9 * panel_width), layout="constrained")
        axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False).ravel()
        for ax in axes[n_cases:]:
            ax.set_visible(False)
        for k, (case, data) in enumerate(cases.items()):
            x = np.asarray(data["x"], dtype=float)
            if x.ndim != 3 or x.shape[2] % 4 != 0:
                raise DimensionError(
                    f"cases[{case!r}]['x'] must be (R, T+1, 4 * n_robots), got {x.shape}"
                )
            x_mean = np.asarray(data["x_mean"]) if "x_mean" in data else x.mean(axis=0)
            n_robots = x.shape[2] // 4
            names = robot_names or [f"R{j + 1}" for j in range(n_robots)]
            colors = series_colors(n_robots)
            ax = axes[k]
            ax.plot(
                reference[:, 0], reference[:, 1], color="black", linestyle="--", lw=0.9, zorder=3
            )
            for j in range(n_robots):
                px, py = 4 * j, 4 * j + 1
                overlay = x[1:MAX_OVERLAID_ROLLOUTS, :, px : py + 1]
                for path in overlay:
                    ax.plot(path[:, 0], path[:, 1], color=colors[j], alpha=0.12, lw=0.6)
                ax.plot(x[0, :, px], x[0, :, py], color=colors[j], lw=1.1)
                ax.plot(x_mean[:, px], x_mean[:, py], color=colors[j], lw=0.9, linestyle=":")
                ax.plot(x[0, 0, px], x[0, 0, py], marker="o", markersize=3, color=colors[j])
            ax.set_title(f"({PANEL_LETTERS[k]}) {case}")
            ax.set_aspect("equal", adjustable="box")
            ax.grid(True)
        for ax in axes[:n_cases]:
            if ax.get_subplotspec().is_last_row():
                ax.set_xlabel("x [m]")
            if ax.get_subplotspec().is_first_col():
                ax.set_ylabel("y [m]")
        # the last case's robots (set in the loop over the cases, of which there is one)
        handles = [Line2D([], [], color=colors[j], label=names[j])  # type: ignore[possibly-undefined]
                   for j in range(n_robots)]  # type: ignore[possibly-undefined]
        handles += [
            Line2D([], [], color="0.3", lw=1.1, label="rollout 0"),
            Line2D(
                [],
                [],
                color="0.3",
                lw=0.6,
                alpha=0.3,
                label=f"rollouts (up to {MAX_OVERLAID_ROLLOUTS})",
            ),
            Line2D([], [], color="0.3", lw=0.9, linestyle=":", label="mean path"),
            Line2D([], [], color="0.3", marker="o", markersize=3, linestyle="none", label="start"),
            Line2D([], [], color="black", lw=0.9, linestyle="--", label="reference (leader)"),
        ]
        _legend_below(fig, handles)
        return finish_figure(fig, stem)


def plot_tradeoff(
    usage: ArrayLike,
    cost: ArrayLike,
    labels: Sequence[str] | None = None,
    stem: str | os.PathLike[str] | None = None,
    pareto: bool = True,
    groups: Sequence[str] | None = None,
    title: str | None = None,
    cost_label: str = "mean cost",
) -> Figure:
    """Sensor usage against cost, with the Pareto front (minimising both).

    Parameters
    ----------
    usage : (K,) array_like
        Sensor usage of each design, a fraction in [0, 1].
    cost : (K,) array_like
        Mean cost of each design.
    labels : sequence of str, optional
        A short annotation per point (e.g. ``"λ = 50"``); default none.
    stem : str or path-like, optional
        Output path without suffix: write ``<stem>.png`` and ``<stem>.pdf``
        (default: write nothing).
    pareto : bool, optional
        Draw the Pareto front (:func:`pareto_front`) as a step line and ring its
        points.
    groups : sequence of str, optional
        Method name of each point; points are coloured by group with one
        legend entry per group.
    title : str, optional
        The figure's title (e.g. the sweep's name).
    cost_label : str
        What the cost axis shows.

    Returns
    -------
    matplotlib.figure.Figure
    """
    usage, cost = _points(usage, cost, labels=labels, groups=groups)
    group_of_point = list(groups) if groups is not None else ["designs"] * usage.size
    group_names = list(dict.fromkeys(group_of_point))
    color_of = dict(zip(group_names, series_colors(len(group_names)), strict=True))

    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(PAGE_WIDTH_IN, 3.4), layout="constrained")
        ax = fig.add_subplot()
        for name in group_names:
            members = [k for k, g in enumerate(group_of_point) if g == name]
            ax.scatter(
                usage[members], cost[members], s=16, color=color_of[name], label=name, zorder=3
            )
        if pareto:
            front = pareto_front(usage, cost)
            ax.plot(
                usage[front],
                cost[front],
                drawstyle="steps-post",
                color="black",
                lw=0.9,
                zorder=2,
                label="Pareto front",
            )
            ax.scatter(
                usage[front],
                cost[front],
                s=42,
                facecolors="none",
                edgecolors="black",
                linewidths=0.8,
                zorder=4,
            )
        ax.set_xlim(-0.03, 1.03)
        ax.set_xlabel("sensor usage (fraction of sensors × control steps used)")
        ax.set_ylabel(cost_label)
        if title is not None:
            ax.set_title(title)
        ax.grid(True)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        if labels is not None:
            _place_labels(fig, ax, usage, cost, labels)
        return finish_figure(fig, stem)


def _place_labels(fig: Figure, ax: Axes, usage: NDArray[np.float64], cost: NDArray[np.float64],
                  labels: Sequence[str]) -> None:
    """Each point's label at the nearest of :data:`LABEL_RADII` × :data:`LABEL_DIRECTIONS`
    where it overlaps no label placed before and stays inside the figure (a line to
    its point from afar); a label with no such place is left out, and the axes say
    how many. Placed once the layout is final (drawn first; the labels take no part
    in the layout, so it does not move them)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    placed: list[Any] = []         # the placed labels' boxes (matplotlib Bbox)
    left_out = 0
    for k in np.argsort(cost, kind="stable"):       # the cheapest designs' labels first
        if not labels[k] or not (np.isfinite(usage[k]) and np.isfinite(cost[k])):
            continue
        for radius, (dx, dy) in itertools.product(LABEL_RADII, LABEL_DIRECTIONS):
            note = ax.annotate(
                labels[k], (usage[k], cost[k]), xytext=(dx * radius, dy * radius),
                textcoords="offset points", fontsize=7,
                ha={1: "left", 0: "center", -1: "right"}[dx],
                va={1: "bottom", 0: "center", -1: "top"}[dy],
                arrowprops=(None if radius == LABEL_RADII[0] else
                            {"arrowstyle": "-", "color": "0.5", "lw": 0.5}),
                annotation_clip=False,
            )
            note.set_in_layout(False)
            box = note.get_window_extent(renderer)
            inside = fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 \
                and fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1
            if inside and not any(box.overlaps(other) for other in placed):
                placed.append(box)
                break
            note.remove()
        else:
            left_out += 1
    if left_out:
        ax.text(0.99, 0.99, f"{left_out} label{'s' if left_out != 1 else ''} left out: no "
                "room beside the point", transform=ax.transAxes, ha="right", va="top",
                fontsize=6, color="0.4")


def _zoom_top(lowest: float, highest: float, zoom: float) -> tuple[float, str]:
    """The top of :func:`plot_comparison`'s panel (b), and its title."""
    if lowest > 0:
        return min(lowest * zoom, highest), f"cost within {zoom:g}× the lowest"
    return (lowest + (zoom - 1) * (highest - lowest),
            f"the lowest {100 * (zoom - 1):g}% of the range of costs")


#: Marker and line style of each gain option in :func:`plot_comparison`.
GAIN_STYLES: dict[str, tuple[str, LineStyleType]] = {"paper": ("o", "-"), "refit": ("^", "--")}


def plot_comparison(
    usage: ArrayLike,
    cost: ArrayLike,
    methods: Sequence[str],
    gains: Sequence[str],
    stem: str | os.PathLike[str] | None = None,
    zoom: float = 1.25,
) -> Figure:
    """Expected cost against sensor usage for many methods, with Pareto fronts.

    Two panels: (a) every design, cost on a log scale (linear when some cost is
    not positive); (b) the designs that cost at most ``zoom`` times the cheapest
    (for a cheapest cost that is not positive, the lowest ``zoom - 1`` of the
    range of costs), on a linear scale. Sensor usage is the
    fraction of sensors used over agents and control steps (convention 13). Each method and gain
    option is one colour (the method) and one marker and line style (the gain
    option, :data:`GAIN_STYLES`): every design is a marker, and the curve joins
    that method's own Pareto front (:func:`pareto_front`). The Pareto front of
    all designs is the black step line.

    Parameters
    ----------
    usage : (K,) array_like
        Sensor usage of each design, a fraction in [0, 1].
    cost : (K,) array_like
        Its cost (positive, for the log scale).
    methods : sequence of K str
        Each design's method (e.g. ``"greedy"``).
    gains : sequence of K str
        Each design's gain option (``"paper"`` or ``"refit"``; another name is
        drawn with squares and dotted lines).
    stem : str or path-like, optional
        Output path without suffix: write ``<stem>.png`` and ``<stem>.pdf``
        (default: write nothing).
    zoom : float, optional
        The cost range of panel (b), as a multiple of the lowest cost.

    Returns
    -------
    matplotlib.figure.Figure
    """
    usage, cost = _points(usage, cost, methods=methods, gains=gains)
    method_names = list(dict.fromkeys(methods))
    color_of = dict(zip(method_names, series_colors(len(method_names)), strict=True))
    curves = list(dict.fromkeys(zip(methods, gains, strict=True)))
    front = pareto_front(usage, cost)
    finite = cost[np.isfinite(cost)]
    lowest, highest = float(np.min(finite)), float(np.max(finite))

    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(PAGE_WIDTH_IN, 3.0), layout="constrained")
        axes = fig.subplots(1, 2)
        for ax in axes:
            for method, gain in curves:
                members = np.array([k for k in range(usage.size)
                                    if methods[k] == method and gains[k] == gain])
                marker, line = GAIN_STYLES.get(gain, ("s", ":"))
                own = members[pareto_front(usage[members], cost[members])]
                ax.plot(usage[own], cost[own], linestyle=line, color=color_of[method], lw=0.9,
                        zorder=2)
                ax.scatter(usage[members], cost[members], s=14, marker=marker,
                           facecolors="none" if gain == "refit" else color_of[method],
                           edgecolors=color_of[method], linewidths=0.7, zorder=3)
            ax.plot(usage[front], cost[front], drawstyle="steps-post", color="black", lw=0.7,
                    zorder=4)
            ax.set_xlim(-0.03, 1.03)
            ax.set_xlabel("sensor usage")
            ax.grid(True)
        if lowest > 0:
            axes[0].set_yscale("log")
        axes[0].set_ylabel("expected cost (all players)")
        axes[0].set_title("(a) all designs", loc="left")
        top, title = _zoom_top(lowest, highest, zoom)
        if top > lowest:                    # else all costs are equal: matplotlib's limits
            axes[1].set_ylim(lowest - 0.05 * (top - lowest), top + 0.05 * (top - lowest))
        axes[1].set_title(f"(b) {title}", loc="left")
        handles: list[Artist] = [Patch(color=color_of[name], label=name)
                                 for name in method_names]
        handles += [Line2D([], [], color="0.3", marker=GAIN_STYLES[g][0],
                           linestyle=GAIN_STYLES[g][1], markerfacecolor="none" if g == "refit"
                           else "0.3", label=f"{g} gains") for g in GAIN_STYLES
                    if g in set(gains)]
        handles.append(Line2D([], [], color="black", lw=0.7, drawstyle="steps-post",
                              label="Pareto front (all)"))
        fig.legend(handles=handles, loc="outside right center", frameon=False)
        return finish_figure(fig, stem)
