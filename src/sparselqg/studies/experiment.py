"""Running cases (design, Monte Carlo, exact costs) and writing their results.

``sparselqg reproduce`` is :func:`reproduce`: the paper's four cases on the
formation game (Section IV). ``sparselqg run`` uses the same machinery for one
scenario file.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._optional import FIGURES_SKIPPED, available
from .._version import __version__
from ..design import EstimatorDesign, design_estimator
from ..errors import MissingExtraWarning, ScenarioWarning
from ..nash import NashStrategy, solve_feedback_nash
from ..regularization import ConstantRegularization, ControlAdaptiveRegularization, Regularization
from ..scenarios import Scenario, formation_game
from ..simulate import Rollouts, expected_cost, simulate
from .metrics import case_summary, overall_sensor_usage, to_builtin
from .outputs import atomic_write_text, results_folder, write_json
from .tables import Penalty, Solver

#: The cases of a run: name -> (label, regularisation).
Cases = dict[str, tuple[str, Regularization]]
#: What ``seed=`` takes (:func:`sparselqg.simulate`).
Seed = int | np.random.Generator

__all__ = ["CaseResult", "paper_cases", "run_case", "run_cases", "write_case_outputs",
           "write_designs", "results_summary", "reproduce", "DESIGNS_FOLDER"]

#: The folder of a results folder that holds each case's saved design
#: (``designs/<case>.npz``, docs/deploy.md).
DESIGNS_FOLDER = "designs"


@dataclass(frozen=True)
class CaseResult:
    """One case: its design, its rollouts and its exact expected costs."""

    name: str
    label: str
    regularization: Regularization
    design: EstimatorDesign
    rollouts: Rollouts
    expected_cost: NDArray[np.float64]


def paper_cases(sensor_targets: list[list[int]] | None = None) -> Cases:
    """The four cases of Section IV: λ = 0, 50, 1000 and control-adaptive (1000, 250)."""
    return {
        "lambda_0": ("λ = 0", ConstantRegularization(0.0)),
        "lambda_50": ("λ = 50", ConstantRegularization(50.0)),
        "lambda_1000": ("λ = 1000", ConstantRegularization(1000.0)),
        "adaptive": ("adaptive (L1 = 1000, L2 = 250)",
                     ControlAdaptiveRegularization(1000.0, 250.0,
                                                   sensor_targets=sensor_targets)),
    }


def run_case(scenario: Scenario, strategy: NashStrategy, name: str, label: str,
             regularization: Regularization, *, r_th: float, solver: Solver, n_rollouts: int,
             seed: Seed, keep: Sequence[str] = ("x",), penalty: Penalty = "paper",
             sensor_costs: Sequence[ArrayLike] | None = None) -> CaseResult:
    """Design, simulate and evaluate one regularisation on one scenario.

    Every case of a run uses the same seed (common random numbers), so that the
    differences between cases are not noise (docs/decisions.md).
    """
    design = design_estimator(scenario.game, strategy, scenario.observations,
                              scenario.prior_cov, regularization, r_th=r_th, solver=solver,
                              penalty=penalty, sensor_costs=sensor_costs)
    rollouts = simulate(scenario.game, strategy, scenario.observations, design,
                        scenario.x0_mean, scenario.prior_cov, n_rollouts, seed, keep=keep)
    exact = expected_cost(scenario.game, strategy, scenario.observations, design,
                          scenario.x0_mean, scenario.prior_cov)
    return CaseResult(name, label, regularization, design, rollouts, exact)


def run_cases(scenario: Scenario, cases: Cases, *, r_th: float, solver: Solver,
              n_rollouts: int, seed: Seed, progress: Any = None, keep: Sequence[str] = ("x",),
              penalty: Penalty = "paper", sensor_costs: Sequence[ArrayLike] | None = None,
              ) -> tuple[NashStrategy, dict[str, CaseResult]]:
    """Run every case; ``progress`` (a tqdm bar or None) advances once per case."""
    strategy = solve_feedback_nash(scenario.game)
    results: dict[str, CaseResult] = {}
    for name, (label, regularization) in cases.items():
        if progress is not None:
            progress.set_postfix_str(label)
        results[name] = run_case(scenario, strategy, name, label, regularization, r_th=r_th,
                                 solver=solver, n_rollouts=n_rollouts, seed=seed, keep=keep,
                                 penalty=penalty, sensor_costs=sensor_costs)
        if progress is not None:
            progress.update(1)
    return strategy, results


def _agent_names(scenario: Scenario) -> list[str]:
    return [f"R{i + 1}" for i in range(scenario.game.n_players)]


def write_case_outputs(folder: Path, scenario: Scenario, strategy: NashStrategy,
                       results: dict[str, CaseResult],
                       parameters: dict[str, Any]) -> dict[str, Any]:
    """``summary.json``, each case's saved design and the figures for a set of cases
    (where matplotlib is installed; else a :class:`~sparselqg.errors.MissingExtraWarning`
    says they were skipped); returns the summary."""
    summary = {
        "package": "sparselqg",
        "version": __version__,
        "scenario": scenario.name,
        "seed": to_builtin(parameters.get("seed")),
        "parameters": to_builtin(parameters),
        "scenario_parameters": to_builtin(scenario.params),
        "cases": {name: case_summary(r.design, r.rollouts, r.expected_cost,
                                     scenario.observations.names, r.label)
                  for name, r in results.items()},
    }
    write_json(folder / "summary.json", summary)
    write_designs(folder / DESIGNS_FOLDER, scenario, strategy, results)
    if available("matplotlib"):
        _write_figures(folder, scenario, strategy, results)
    else:
        warnings.warn(FIGURES_SKIPPED, MissingExtraWarning, stacklevel=2)
    return summary


def _write_figures(folder: Path, scenario: Scenario, strategy: NashStrategy,
                   results: dict[str, CaseResult]) -> None:
    """Figs. 2, 3 (a control-adaptive case) and 4 (a scenario with a reference) of the
    cases."""
    from . import plots

    dt = float(scenario.params.get("dt", 1.0))
    names = scenario.observations.names
    sparse_cases = {r.label: r.design for r in results.values()
                    if overall_sensor_usage(r.design) < 1.0 or len(results) == 1}
    plots.plot_sensor_usage(sparse_cases or {r.label: r.design for r in results.values()},
                            names, _agent_names(scenario), dt, folder / "fig2_sensor_usage")
    for r in results.values():
        if isinstance(r.regularization, ControlAdaptiveRegularization):
            reg = r.regularization
            T = scenario.game.horizon
            norms = [np.array([reg.block_norms(t, i, strategy, scenario.observations)
                               for t in range(T + 1)])
                     for i in range(scenario.game.n_players)]
            plots.plot_adaptive_lambda(list(r.design.lam), norms, names, _agent_names(scenario),
                                       dt, reg.L1, reg.L2, folder / "fig3_adaptive_lambda")
            break
    if scenario.reference is not None and all(r.rollouts.x is not None
                                              for r in results.values()):
        plots.plot_trajectories({r.label: {"x": x} for r in results.values()
                                 if (x := r.rollouts.x) is not None},
                                scenario.reference, folder / "fig4_trajectories")


def write_designs(folder: Path, scenario: Scenario, strategy: NashStrategy,
                  results: dict[str, CaseResult]) -> list[Path]:
    """``<case>.npz`` for every case: its design with the strategy, the game and the
    observations, all that :meth:`sparselqg.AgentEstimator.from_file` needs to run an
    agent (:func:`sparselqg.saved.save`)."""
    return [r.design.save(folder / f"{name}.npz", strategy=strategy, game=scenario.game,
                          observations=scenario.observations)
            for name, r in results.items()]


def results_summary(summary: dict[str, Any]) -> list[str]:
    """A few lines on each case of a ``summary.json``: sensor usage, each player's exact
    expected cost and Monte Carlo mean cost (what ``sparselqg run`` prints)."""
    lines = []
    rollouts = summary["parameters"]["rollouts"]
    for case in summary["cases"].values():
        players = [f"R{i + 1}" for i in range(len(case["expected_cost"]))]
        usage = ", ".join(f"{name} {np.mean(u):.3f}"
                          for name, u in zip(players, case["sensor_usage"], strict=True))
        lines += [f"{case['regularization']}: sensor usage {case['overall_sensor_usage']:.3f} "
                  f"({usage})",
                  "  expected cost " + ", ".join(
                      f"{name} {cost:,.2f}" for name, cost in
                      zip(players, case["expected_cost"], strict=True))
                  + f"; total {sum(case['expected_cost']):,.2f}",
                  f"  Monte Carlo mean cost ({rollouts} rollouts) " + ", ".join(
                      f"{name} {cost:,.2f}" for name, cost in
                      zip(players, case["mean_cost"], strict=True))]
    return lines


def reproduce(out: str | os.PathLike[str] = "sparselqg-results", n_rollouts: int = 1000,
              seed: int = 0, solver: Solver = "native", force: bool = False,
              horizon: int = 150, r_th: float = 0.5,
              show_progress: bool = True) -> dict[str, Any]:
    """The paper's experiment (Section IV): four cases, figures, summary, saved designs,
    report."""
    from .engine import progress_bar
    from .report import paper_report

    with results_folder(out, force, command="reproduce") as staging:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)   # reported in report.md
            scenario = formation_game("paper", horizon=horizon)
        cases = paper_cases(scenario.sensor_targets)
        with progress_bar(show_progress, total=len(cases), desc="reproduce",
                          unit="case") as bar:
            strategy, results = run_cases(scenario, cases, r_th=r_th, solver=solver,
                                          n_rollouts=n_rollouts, seed=seed, progress=bar)
        parameters = {"r_th": r_th, "solver": solver, "rollouts": n_rollouts, "seed": seed,
                      "horizon": horizon}
        summary = write_case_outputs(staging, scenario, strategy, results, parameters)
        atomic_write_text(staging / "report.md", paper_report(scenario, results, summary))
    return summary
