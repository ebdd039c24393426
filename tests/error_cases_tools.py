"""``compare``'s λ grid, horizon and Python API (issue 14, part D). The format is that
of ``error_cases.py``."""

from __future__ import annotations

from pathlib import Path

from error_cases import CUSTOM, Case, CliCase
from sparselqg.errors import ScenarioError
from sparselqg.studies.compare import CompareTask, compare, comparison_tasks, write_comparison

PARAMETERS = {"r_th": 0.5, "solver": "native", "rollouts": 2, "seed": 0}
ROWS = [{"method": "dense", "parameter": "", "gains": gains} for gains in ("paper", "refit")]


def without_horizon(tmp: Path) -> None:
    """A custom scenario whose horizon is not a key (CUSTOM without its ``horizon``)."""
    (tmp / "s.toml").write_text(CUSTOM.replace("horizon = 3\n", "", 1))


CASES = [
    Case("compare-lambdas-negative", "comparison_tasks", "a negative λ",
         lambda tmp: comparison_tasks(2, lambdas=[0.0, -1.0]), ScenarioError,
         "lambdas must hold finite numbers λ >= 0, got -1.0"),
    Case("compare-lambdas-twice", "comparison_tasks", "a λ listed twice",
         lambda tmp: comparison_tasks(2, lambdas=[0.0, 5.0, 5]), ScenarioError,
         "lambdas lists a λ twice: [0.0, 5.0, 5.0]"),
    Case("compare-parameters-missing", "write_comparison", "parameters without rollouts, seed",
         lambda tmp: write_comparison(tmp, ROWS, None, {"r_th": 0.5, "solver": "native"}),
         ScenarioError,
         "parameters lacks 'rollouts', 'seed' (it needs r_th, solver, rollouts, seed: the "
         "group lasso's r_th and solver, the Monte Carlo rollouts and seed)"),
    Case("compare-scenario-missing", "write_comparison", "a task in place of the scenario",
         lambda tmp: write_comparison(tmp, ROWS, CompareTask("dense"), PARAMETERS),
         ScenarioError,
         "scenario must be the Scenario that the rows were computed on, got CompareTask "
         "without 'name'"),
    Case("compare-horizon-not-a-key", "compare", "--horizon for a file whose horizon is the "
         "length of its arrays",
         lambda tmp: (without_horizon(tmp), compare(str(tmp / "s.toml"), tmp / "out",
                                                    horizon=5, show_progress=False)),
         ScenarioError,
         "--horizon: {tmp}/s.toml has no 'game.horizon' key (its horizon is the length of its "
         "time-varying arrays): change the arrays instead"),
]

CLI_CASES = [
    CliCase("cli-compare-lambdas", "--lambdas with a word", ("compare", "--lambdas", "0,ten"),
            "sparselqg: error: argument --lambdas: expected numbers λ >= 0 separated by "
            "commas, got 'ten'"),
]
