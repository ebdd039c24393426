"""``sparselqg show FILE.npz``: a short human summary of a saved design.

What a file holds (:mod:`sparselqg.saved`): for a design, its agents, horizon,
each agent's usage of each sensor over the control steps (convention 13), by
the sensors' names where the file holds them (saved with the observations), the
method, engine and penalty; for a strategy, its sizes. Agents are numbered R1,
R2, ... as in the rest of the command line's outputs. The file is read with
:func:`sparselqg.saved.inspect`, so a damaged one is refused with its error.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

from ..saved import inspect

if TYPE_CHECKING:
    import numpy as np

    from ..design import EstimatorDesign

__all__ = ["saved_summary", "saved_json"]


def saved_summary(path: str | os.PathLike) -> list[str]:
    """The lines ``sparselqg show`` prints for the file at ``path``."""
    contents, names = inspect(path)
    lines = [f"{os.fspath(path)}: " + " and ".join(contents)]
    design, strategy = contents.get("design"), contents.get("strategy")
    if design is not None:
        lines += _design_lines(design, names)
    if strategy is not None:
        lines.append(f"strategy: {strategy!r}")
    return lines


def _design_lines(design: EstimatorDesign, names: Sequence[Sequence[str]] | None) -> list[str]:
    lines = [f"method: {design.method or '?'}",
             f"engine: {design.engine or '?'}, penalty: {design.penalty or 'none'}, "
             f"r_th: {design.r_th:g}",
             f"agents: {design.n_agents} (R1..R{design.n_agents}), horizon T = "
             f"{design.horizon}, sensor usage {design.overall_usage():.3f} overall",
             "sensor usage (fraction of the T control steps):"]
    for i, usage in enumerate(design.sensor_usage()):
        lines.append(f"  R{i + 1}: " + ", ".join(
            f"{label} {u:.3f}" for label, u in zip(_labels(names, i, usage), usage, strict=True)))
    return lines


def _labels(names: Sequence[Sequence[str]] | None, agent: int,
            usage: np.ndarray) -> Sequence[str]:
    """Agent ``agent``'s sensor names, ``sensor 0``, ... where the file holds none."""
    return names[agent] if names is not None else [f"sensor {rho}" for rho in range(len(usage))]


def saved_json(path: str | os.PathLike) -> dict:
    """What :func:`saved_summary` says, as JSON-ready values (``sparselqg show --json``):
    ``file``, ``contents``, and where the file holds them ``design`` (method, engine,
    penalty, r_th, agents, horizon, overall usage, per agent its usage of each named
    sensor) and ``strategy`` (its sizes N, T, n, m)."""
    contents, names = inspect(path)
    summary = {"file": os.fspath(path), "contents": list(contents)}
    design, strategy = contents.get("design"), contents.get("strategy")
    if design is not None:
        usage = design.sensor_usage()
        summary["design"] = {
            "method": design.method or None, "engine": design.engine or None,
            "penalty": design.penalty or None,
            "r_th": None if math.isnan(design.r_th) else float(design.r_th),
            "agents": design.n_agents, "horizon": design.horizon,
            "overall_usage": design.overall_usage(),
            "sensor_usage": {
                f"R{i + 1}": {label: float(u)
                              for label, u in zip(_labels(names, i, row), row, strict=True)}
                for i, row in enumerate(usage)}}
    if strategy is not None:
        summary["strategy"] = strategy._sizes()
    return summary
