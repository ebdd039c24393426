"""``sparselqg show FILE.npz``: a short human summary of a saved design.

What a file holds (:mod:`sparselqg.saved`): for a design, its agents, horizon,
each agent's usage of each sensor over the control steps (convention 13), the
method, engine and penalty; for a strategy, its sizes. The file is read with
:func:`sparselqg.saved.load`, so a damaged one is refused with its error.
"""

from __future__ import annotations

import os

from ..saved import load

__all__ = ["saved_summary"]


def saved_summary(path: str | os.PathLike) -> list[str]:
    """The lines ``sparselqg show`` prints for the file at ``path``."""
    contents = load(path)
    lines = [f"{os.fspath(path)}: " + " and ".join(contents)]
    design, strategy = contents.get("design"), contents.get("strategy")
    if design is not None:
        lines += _design_lines(design)
    if strategy is not None:
        lines.append(f"strategy: {strategy!r}")
    return lines


def _design_lines(design) -> list[str]:
    lines = [f"method: {design.method or '?'}",
             f"engine: {design.engine or '?'}, penalty: {design.penalty or 'none'}, "
             f"r_th: {design.r_th:g}",
             f"agents: {design.n_agents}, horizon T = {design.horizon}, sensor usage "
             f"{design.overall_usage():.3f} overall",
             "sensor usage (fraction of the T control steps):"]
    for i, usage in enumerate(design.sensor_usage()):
        lines.append(f"  agent {i}: " + ", ".join(f"sensor {rho} {u:.3f}"
                                                  for rho, u in enumerate(usage)))
    return lines
