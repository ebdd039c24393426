"""Running a nonlinear scenario file: ``[nonlinear]`` names the scenario, ``[solver]``
the options of solve_ilq_game, ``[receding]`` (optional) the number of steps.

``run_nonlinear(document, out)`` takes the parsed TOML document and a staging
folder (the caller owns the results folder: studies.outputs.results_folder) and
writes summary.json and trajectory.png.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from .outputs import write_json

__all__ = ["run_nonlinear", "build_nonlinear_scenario", "NONLINEAR_SCENARIOS"]

NONLINEAR_SCENARIOS = ("intersection", "unicycle", "unicycle_formation")
SOLVER_KEYS = ("max_iterations", "tolerance", "trust_region", "max_halvings", "regularization")


def build_nonlinear_scenario(section: dict):
    """The scenario named by a ``[nonlinear]`` section (its other keys: parameters)."""
    from ..nonlinear import scenarios as ns
    params = dict(section)
    name = params.pop("scenario", None)
    if name not in NONLINEAR_SCENARIOS:
        raise ScenarioError(f"[nonlinear] scenario must be one of {list(NONLINEAR_SCENARIOS)}, "
                            f"got {name!r}")
    try:
        if name == "intersection":
            return ns.intersection(**params)
        if name == "unicycle":
            return ns.unicycle_example(**params)
        from ..scenarios.formation import (
            CONSISTENT_DISPLACEMENTS,
            PAPER_DISPLACEMENTS,
            paper_reference,
        )
        variant = params.pop("variant", "consistent")
        displacements = CONSISTENT_DISPLACEMENTS if variant == "consistent" else (
            PAPER_DISPLACEMENTS)
        horizon, dt = params.get("horizon", 150), params.get("dt", 0.05)
        extra = params.pop("reference_steps", horizon)
        return ns.unicycle_formation(paper_reference(horizon + extra, dt), displacements,
                                     **params)
    except TypeError as exc:
        raise ScenarioError(f"[nonlinear] {name}: {exc}") from None


def run_nonlinear(document: dict, out) -> dict:
    """Solve (or run receding horizon), certify, write summary.json and trajectory.png."""
    from ..nonlinear import receding_horizon, solve_ilq_game
    section = document.get("nonlinear")
    if not isinstance(section, dict):
        raise ScenarioError("a nonlinear scenario file needs a [nonlinear] table")
    solver = dict(document.get("solver", {}))
    unknown = sorted(set(solver) - set(SOLVER_KEYS))
    if unknown:
        raise ScenarioError(f"[solver] has unknown keys {unknown}; allowed: {list(SOLVER_KEYS)}")
    scenario = build_nonlinear_scenario(section)
    result = solve_ilq_game(scenario.game, scenario.x0, certify=True, **solver)
    summary = {"scenario": scenario.name, "params": scenario.params,
               "converged": result.converged, "reason": result.reason,
               "iterations": result.iterations, "costs": result.costs.tolist(),
               "regularized": result.regularized,
               "certificate": {"improvement": result.certificate.improvement.tolist(),
                               "stationarity": result.certificate.stationarity.tolist()}}
    states = result.x
    steps = document.get("receding", {}).get("steps")
    if steps is not None:
        run = receding_horizon(scenario.game, scenario.x0, steps, **solver)
        states = run.x
        summary["receding"] = {"steps": steps, "converged": run.converged,
                               "iterations": run.iterations.tolist(),
                               "seconds": run.seconds.tolist()}
    out = Path(out)
    write_json(out / "summary.json", summary)
    _trajectory_figure(scenario, states, out / "trajectory.png")
    return summary


def _trajectory_figure(scenario, states: np.ndarray, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, line in scenario.paths.items():
        ax.plot(line[:, 0], line[:, 1], ":", color="grey", label=name)
    for k, (ix, iy) in enumerate(scenario.positions):
        ax.plot(states[:, ix], states[:, iy], "-", label=f"agent {k + 1}")
        ax.plot(states[0, ix], states[0, iy], "o", color=ax.lines[-1].get_color())
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(scenario.name)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
