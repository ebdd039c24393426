"""Is the group lasso worth it? Every method at every sensing budget, side by side.

``sparselqg compare`` designs, on one scenario (the paper's formation game by
default), the group-lasso estimator over a range of λ sized to the problem
(:func:`lambda_grid`, then bisected until the designs' sensor usage has no gap of
more than :data:`MAX_USAGE_GAP` between neighbouring λ) and the sensor schedules
of :mod:`sparselqg.schedules` over a range of budgets, each with both gain
options (``"paper"``: :math:`K^\\star[\\rho]` on the used sensors, eq. reset_rule;
``"refit"``: the optimal gain for the used sensors), and evaluates every design
the same way: the exact expected cost of every player
(:func:`~sparselqg.expected_cost`), the sensor usage (convention 13), the mean trace
of the posterior covariances, and a Monte Carlo mean cost with a modest number
of rollouts as a sanity check of the exact one.

The output folder holds

* ``comparison.csv``: one row per method, parameter and gain option;
* ``comparison.png`` (and ``.pdf``): expected cost against sensor usage, one
  curve per method and gain option (its own Pareto front) and the Pareto front
  of all designs;
* ``comparison.md``: which method has the lowest expected cost in each band of
  sensor usage, with the numbers, and what refitting the gains changes.

Every (method, parameter) pair is one task, giving the rows of both gain
options. With more than :data:`DASK_MIN_TASKS` tasks they run on Dask (a
:class:`distributed.LocalCluster`, or the cluster of ``--scheduler``), else in
this process; BLAS runs on one thread in every task, so the numbers are the same
on any engine.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ScenarioError, ScenarioWarning
from ..scenarios.base import Scenario
from .engine import (
    CONNECT_TIMEOUT,
    WORKER_TIMEOUT,
    check_local_workers,
    check_scheduler_address,
    check_seconds,
    dask_client,
    run_tasks,
)
from .outputs import atomic_write_csv, atomic_write_text, results_folder
from .tables import Penalty, Solver

if TYPE_CHECKING:
    from ..design import EstimatorDesign
    from ..nash import NashStrategy
    from ..observation import Observations

#: A row of ``comparison.csv`` (:func:`run_compare_task`): column -> value.
Row = dict[str, Any]

__all__ = ["PAPER_LAMBDAS", "PERIODS", "PROBABILITIES", "METHODS", "USAGE_BINS",
           "DASK_MIN_TASKS", "N_LAMBDAS", "MAX_USAGE_GAP", "MAX_LAMBDAS", "CompareTask",
           "CompareSetting", "UsageGap", "zero_lambda", "lambda_grid", "usage_gaps",
           "comparison_tasks", "run_compare_task", "run_comparison", "write_comparison",
           "compare"]

#: The λ grid sized for the paper's formation game (earlier versions' default; pass it
#: as ``lambdas`` to compare with them).
PAPER_LAMBDAS = (0.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 2000.0, 5000.0)
#: Positive λ of the default grid, log-spaced (decision 56), besides λ = 0.
N_LAMBDAS = 20
#: The grid's lowest positive λ is the dense design's zero threshold over this: there
#: the penalty is far below every group's gradient and the design uses every sensor.
BELOW_DENSE = 1000.0
#: Periods k of the periodic schedules.
PERIODS = tuple(range(1, 11))
#: Probabilities p of the random schedules (all drawn from the run's seed).
PROBABILITIES = (0.05, 0.1, 0.25, 0.5, 0.75)
#: The methods, in the order of the rows; greedy budgets run from 0 to the
#: largest number of sensors of an agent.
METHODS = ("group_lasso", "whitened_lasso", "dense", "periodic", "round_robin", "random",
           "greedy")
#: What each method's ``parameter`` column holds.
PARAMETER_NAMES = {"group_lasso": "λ", "whitened_lasso": "λ", "periodic": "k", "random": "p",
                   "greedy": "budget"}
#: The group lasso's penalty form of each lasso method (decision 60).
LASSO_PENALTIES: dict[str, Penalty] = {"group_lasso": "paper", "whitened_lasso": "whitened"}
#: What ``penalties`` / ``--penalty`` may say.
PENALTY_CHOICES: dict[str, tuple[Penalty, ...]] = {"paper": ("paper",), "whitened": ("whitened",),
                   "both": ("paper", "whitened")}
#: Bands of overall sensor usage for the summary: (low, high], the first [0, 0.1].
USAGE_BINS = ((0.0, 0.10), (0.10, 0.25), (0.25, 0.50), (0.50, 1.0))
#: Sensing budgets of the summary's table (usage at most this fraction).
BUDGETS = (0.05, 0.10, 0.25, 1 / 3, 0.50, 0.75, 1.0)
#: Costs this close (relative) count as tied in the summary.
TIE_RTOL = 1e-9
#: The default grid is refined until neighbouring λ differ by at most this in usage.
MAX_USAGE_GAP = 0.10
#: Usages closer than this count as equal (they are ratios of counts).
USAGE_ATOL = 1e-9
#: At most this many λ per penalty form after refinement (a gap left is said so).
MAX_LAMBDAS = 80
#: A gap between λ this close (relative) is a jump of usage that bisection leaves.
JUMP_RTOL = 1e-3
#: A gap from λ = 0 whose upper λ is below the grid's top times this is a jump at 0.
ZERO_FLOOR = 1e-18
#: More tasks than this run on Dask unless ``workers=0``.
DASK_MIN_TASKS = 20
GAIN_OPTIONS: tuple[Literal["paper", "refit"], ...] = ("paper", "refit")

CSV_NAME = "comparison.csv"
FIGURE_STEM = "comparison"
REPORT_NAME = "comparison.md"


@dataclass(frozen=True)
class CompareTask:
    """One method at one parameter (None for ``dense`` and ``round_robin``)."""

    method: str
    parameter: float | int | None = None

    @property
    def label(self) -> str:
        if self.parameter is None:
            return self.method
        return f"{self.method} {PARAMETER_NAMES[self.method]}={self.parameter:g}"


@dataclass(frozen=True, eq=False)
class CompareSetting:
    """What every task shares: the scenario, its Nash strategy and how to evaluate."""

    scenario: Scenario
    strategy: NashStrategy
    r_th: float
    solver: Solver
    n_rollouts: int
    seed: int
    sensor_costs: Sequence[ArrayLike] | None = None


def _largest_zero_threshold(design: EstimatorDesign, observations: Observations,
                            sensor_costs: Sequence[ArrayLike] | None = None) -> float:
    """The largest ‖2(SM)[ρ]‖_F / c_ρ over agents, steps and sensors, from the design's
    own prior covariances (S = Σ⁻Cᵀ, M = CΣ⁻Cᵀ + V; gains module docstring; c_ρ the
    sensor's cost, which multiplies its λ, 1 where none is given)."""
    from ..gains import block_norms, group_layout, innovation

    assert design.Sigma_prior is not None, "the designs of _problem and lambda_grid store it"
    largest = 0.0
    for i in range(observations.n_agents):
        starts, _ = group_layout(observations.groups[i])
        costs = 1.0 if sensor_costs is None else np.asarray(sensor_costs[i], dtype=float)
        for t, Sigma in enumerate(design.Sigma_prior[i]):
            M, S = innovation(Sigma, observations.C[i][t], observations.V[i][t])
            largest = max(largest, float(np.max(2.0 * block_norms(S @ M, starts) / costs)))
    return largest


def _observations_for(scenario: Scenario, penalty: Penalty) -> Observations:
    """The observations whose lasso the penalty form solves: the scenario's, or
    their whitened model (:func:`sparselqg.design.whitened_observations`)."""
    # over the game's horizon: constant observations hold one step (Observations.over)
    observations = scenario.observations.over(scenario.game.horizon)
    if penalty == "whitened":
        from ..design import whitened_observations

        return whitened_observations(observations)[0]
    return observations


def zero_lambda(scenario: Scenario, strategy: NashStrategy | None = None,
                penalty: Penalty = "paper",
                sensor_costs: Sequence[ArrayLike] | None = None) -> float:
    """The smallest constant λ at which the group lasso uses no sensor at all.

    K = 0 is the lasso's minimiser iff ‖2(SM)[ρ]‖_F ≤ λ for every sensor ρ
    (:func:`sparselqg.gains.zero_is_optimal`). A design that uses no sensor has,
    at every step, the priors of the schedule that uses none (from the same
    initial prior, step by step), so the largest threshold over agents and steps
    of that schedule's priors is exactly the smallest λ that zeroes every block of
    every step (decision 56).

    Parameters
    ----------
    scenario : sparselqg.scenarios.Scenario
        A problem bundle with ``game``, ``observations`` and ``prior_cov``.
    strategy : sparselqg.NashStrategy, optional
        The game's feedback Nash strategy (solved when not given).
    penalty : {"paper", "whitened"}
        The lasso's form: the whitened one reads the thresholds of the whitened
        measurement model (the priors are the same in either coordinates).
    sensor_costs : sequence of N sequences of float, optional
        Each sensor's cost, which multiplies its λ (as in
        :func:`~sparselqg.design_estimator`): its threshold is divided by it.

    Returns
    -------
    float
        0.0 where no sensor informs any agent (every threshold is zero).

    Examples
    --------
    >>> import sparselqg as sl
    >>> from sparselqg.studies.cases import builtin_scenario
    >>> sc = builtin_scenario("formation", {"horizon": 10})
    >>> lam = zero_lambda(sc)
    >>> d = sl.design_estimator(sc.game, sl.solve_feedback_nash(sc.game),
    ...                         sc.observations, sc.prior_cov,
    ...                         sl.ConstantRegularization(lam))
    >>> all(not u.any() for u in d.used)
    True
    """
    _, unused = _problem(scenario, strategy)
    return _largest_zero_threshold(unused, _observations_for(scenario, penalty),
                                   _checked_costs(scenario, sensor_costs))


def _checked_costs(scenario: Scenario, sensor_costs: Sequence[ArrayLike] | None,
                   ) -> list[np.ndarray] | None:
    """The sensor costs as :func:`~sparselqg.design_estimator` checks them (None: none)."""
    from ..design import check_sensor_costs

    return None if sensor_costs is None else check_sensor_costs(sensor_costs,
                                                                scenario.observations)


def _problem(scenario: Scenario, strategy: NashStrategy | None,
             ) -> tuple[NashStrategy, EstimatorDesign]:
    """(strategy, the design that uses no sensor, keeping its priors)."""
    from .. import schedules
    from ..nash import solve_feedback_nash

    sc = scenario
    strategy = solve_feedback_nash(sc.game) if strategy is None else strategy
    unused = schedules.schedule_design(sc.game, strategy, sc.observations, sc.prior_cov,
                                       schedules.greedy(0), store=("Sigma_prior",))
    return strategy, unused


def lambda_grid(scenario: Scenario, strategy: NashStrategy | None = None, n: int = N_LAMBDAS,
                penalty: Penalty = "paper",
                sensor_costs: Sequence[ArrayLike] | None = None) -> tuple[float, ...]:
    """The default λ grid of ``compare``: 0 and ``n`` values log-spaced up to
    :func:`zero_lambda`, so that sensor usage spans 100 % to 0 % on any problem.

    The lowest positive λ is the dense design's (λ = 0) largest zero threshold
    divided by :data:`BELOW_DENSE`: far below the gradient of every group, where
    the design still uses every sensor; the highest is :func:`zero_lambda`, where
    it uses none (decision 56).

    Parameters
    ----------
    scenario : sparselqg.scenarios.Scenario
    strategy : sparselqg.NashStrategy, optional
        The game's feedback Nash strategy (solved when not given).
    n : int
        How many positive λ.
    penalty : {"paper", "whitened"}
        The lasso's form (see :func:`zero_lambda`).
    sensor_costs : sequence of N sequences of float, optional
        As for :func:`zero_lambda`.

    Returns
    -------
    tuple of float
        Increasing, starting with 0.0; just ``(0.0,)`` where no sensor informs
        any agent.

    Examples
    --------
    >>> from sparselqg.studies.cases import builtin_scenario
    >>> grid = lambda_grid(builtin_scenario("formation", {"horizon": 10}))
    >>> grid[0], len(grid)
    (0.0, 21)
    """
    from .. import schedules

    n = _check_count("n", n, 1)
    sensor_costs = _checked_costs(scenario, sensor_costs)
    strategy, unused = _problem(scenario, strategy)
    sc = scenario
    observations = _observations_for(sc, penalty)
    top = _largest_zero_threshold(unused, observations, sensor_costs)
    if top == 0.0:
        return (0.0,)
    dense = schedules.schedule_design(sc.game, strategy, sc.observations, sc.prior_cov,
                                      schedules.dense(), store=("Sigma_prior",))
    low = min(_largest_zero_threshold(dense, observations, sensor_costs), top) / BELOW_DENSE
    return (0.0, *(float(lam) for lam in np.geomspace(low, top, n)))


@dataclass(frozen=True)
class UsageGap:
    """Two neighbouring λ of a grid whose sensor usages differ by more than
    :data:`MAX_USAGE_GAP`, and why bisection leaves the gap (:data:`GAP_REASONS`)."""

    low: float
    high: float
    usage_low: float
    usage_high: float
    reason: str

    @property
    def size(self) -> float:
        return abs(self.usage_high - self.usage_low)


def usage_gaps(lambdas: Sequence[float], usage: Sequence[float]) -> list[UsageGap]:
    """The gaps in sensor usage of more than :data:`MAX_USAGE_GAP` between neighbouring λ.

    A gap is ``"open"`` while bisection can still close it; ``"jump"`` where its
    two λ are within :data:`JUMP_RTOL` of each other (or the lower is 0 and the
    upper :data:`ZERO_FLOOR` times the grid's top): usage is a step function of λ
    (a sensor at a step is used or not, and the reset rule drops a sensor whole),
    so a gap that narrowing λ no longer shrinks is a discontinuity; ``"cap"`` where
    the grid already holds :data:`MAX_LAMBDAS` values.

    Parameters
    ----------
    lambdas : sequence of float
        Increasing.
    usage : sequence of float
        The sensor usage of the design at each λ.

    Examples
    --------
    >>> [(g.low, g.high, g.reason) for g in usage_gaps([0.0, 1.0, 2.0, 2.001],
    ...                                                [1.0, 0.95, 0.5, 0.2])]
    [(1.0, 2.0, 'open'), (2.0, 2.001, 'jump')]
    """
    if len(lambdas) < 2:
        return []
    top = lambdas[-1]
    gaps = []
    for low, high, u_low, u_high in zip(lambdas[:-1], lambdas[1:], usage[:-1], usage[1:],
                                        strict=True):
        if abs(u_high - u_low) <= MAX_USAGE_GAP + USAGE_ATOL:
            continue
        narrow = high <= top * ZERO_FLOOR if low == 0 else high <= low * (1 + JUMP_RTOL)
        reason = "jump" if narrow else "cap" if len(lambdas) >= MAX_LAMBDAS else "open"
        gaps.append(UsageGap(low, high, u_low, u_high, reason))
    return gaps


def _between(low: float, high: float) -> float:
    """The λ that bisects (low, high) in log λ; from 0, :data:`BELOW_DENSE` below high."""
    return high / BELOW_DENSE if low == 0 else float(np.sqrt(low) * np.sqrt(high))


def _curve(found: dict[CompareTask, list[Row]], method: str) -> tuple[list[float], list[float]]:
    """(λ increasing, usage of each) of one lasso method's tasks run so far."""
    points = sorted((task.parameter, rows[0]["sensor_usage"]) for task, rows in found.items()
                    if task.method == method)
    return [cast(float, lam) for lam, _ in points], [u for _, u in points]   # λ of a lasso


def _bisections(found: dict[CompareTask, list[Row]], method: str) -> list[CompareTask]:
    """The tasks that bisect a lasso method's open gaps, the widest first, within
    :data:`MAX_LAMBDAS`: a function of the usages alone, so the same on any engine."""
    lambdas, usage = _curve(found, method)
    gaps = sorted((gap for gap in usage_gaps(lambdas, usage) if gap.reason == "open"),
                  key=lambda gap: (-gap.size, gap.low))
    return [CompareTask(method, _between(gap.low, gap.high))
            for gap in gaps[:MAX_LAMBDAS - len(lambdas)]]


def comparison_tasks(max_sensors: int, lambdas: Sequence[float] = PAPER_LAMBDAS,
                     periods: Iterable[int] = PERIODS,
                     probabilities: Iterable[float] = PROBABILITIES, *,
                     whitened_lambdas: Sequence[float] = ()) -> tuple[CompareTask, ...]:
    """Every method over its range of budgets, in :data:`METHODS` order.

    Parameters
    ----------
    max_sensors : int
        The largest number of sensors :math:`P_i` of an agent: the greedy budgets
        are 0..max_sensors.
    lambdas : sequence of float
        The group lasso's λ (default the paper's grid, :data:`PAPER_LAMBDAS`;
        :func:`lambda_grid` sizes one to a problem, as :func:`run_comparison` does).
    periods, probabilities : sequences
        The periodic schedules' k, the random schedules' p.
    whitened_lambdas : sequence of float
        The λ of the whitened group lasso (``penalty="whitened"``, docs/penalty.md),
        none by default.

    Returns
    -------
    tuple of CompareTask
        The group lasso at each λ, dense, periodic at each k, round robin, random
        at each p, greedy at each budget 0..max_sensors.

    Examples
    --------
    >>> [task.label for task in comparison_tasks(1, lambdas=[0, 50], periods=[2],
    ...                                          probabilities=[0.5])]
    ['group_lasso λ=0', 'group_lasso λ=50', 'dense', 'periodic k=2', 'round_robin', \
'random p=0.5', 'greedy budget=0', 'greedy budget=1']
    """
    _check_count("max_sensors", max_sensors, 0)
    lambdas, whitened_lambdas = (check_lambdas(name, grid) if len(grid) else ()
                                 for name, grid in (("lambdas", lambdas),
                                                    ("whitened_lambdas", whitened_lambdas)))
    return (*(CompareTask("group_lasso", float(lam)) for lam in lambdas),
            *(CompareTask("whitened_lasso", float(lam)) for lam in whitened_lambdas),
            CompareTask("dense"),
            *(CompareTask("periodic", int(k)) for k in periods),
            CompareTask("round_robin"),
            *(CompareTask("random", float(p)) for p in probabilities),
            *(CompareTask("greedy", b) for b in range(max_sensors + 1)))


def _designs(task: CompareTask, setting: CompareSetting) -> list[tuple[str, EstimatorDesign]]:
    """(gains, design) for both gain options of one task."""
    from .. import schedules
    from ..design import design_estimator
    from ..regularization import ConstantRegularization

    sc = setting.scenario
    args = (sc.game, setting.strategy, sc.observations, sc.prior_cov)
    # every method but dense and round_robin has its parameter (comparison_tasks):
    # k and the budget integers, λ and p numbers
    parameter = cast(float, task.parameter)
    if task.method in LASSO_PENALTIES:
        paper = design_estimator(*args, ConstantRegularization(parameter),
                                 r_th=setting.r_th, solver=setting.solver,
                                 penalty=LASSO_PENALTIES[task.method],
                                 sensor_costs=setting.sensor_costs)
        return [("paper", paper), ("refit", schedules.refit_design(*args, paper))]
    schedule = {
        "dense": schedules.dense,
        "periodic": lambda: schedules.periodic(cast(int, parameter)),
        "round_robin": schedules.round_robin,
        "random": lambda: schedules.random(parameter, setting.seed),
        "greedy": lambda: schedules.greedy(cast(int, parameter)),
    }[task.method]()
    return [(gains, schedules.schedule_design(*args, schedule, gains)) for gains in GAIN_OPTIONS]


def run_compare_task(task: CompareTask, setting: CompareSetting) -> list[Row]:
    """Design and evaluate one task with both gain options (on one thread:
    ``_parallel.one_core``).

    Returns
    -------
    list of two dict
        The rows of ``comparison.csv``: ``method``, ``parameter`` (λ, k, p or the
        budget; empty for none), ``gains``, ``sensor_usage`` (the fraction over
        agents, sensors and control steps), ``expected_cost_R<i>`` (exact) and
        their sum ``expected_cost``, ``mc_mean_cost`` and ``mc_std_error`` (the
        Monte Carlo mean of the total cost and its standard error), and
        ``mean_trace_Sigma_post`` (the agents' mean trace of Σ_post over the
        control steps).
    """
    from .._parallel import one_core
    from ..simulate import expected_cost, simulate
    from .metrics import mean_trace_post, overall_sensor_usage

    sc = setting.scenario
    rows: list[Row] = []
    with one_core():
        for gains, design in _designs(task, setting):
            exact = expected_cost(sc.game, setting.strategy, sc.observations, design,
                                  sc.x0_mean, sc.prior_cov)
            total = simulate(sc.game, setting.strategy, sc.observations, design, sc.x0_mean,
                             sc.prior_cov, setting.n_rollouts, setting.seed,
                             keep=()).cost.sum(axis=1)
            row: Row = {"method": task.method,
                   "parameter": "" if task.parameter is None else task.parameter,
                   "gains": gains, "sensor_usage": overall_sensor_usage(design)}
            for i, cost in enumerate(exact):
                row[f"expected_cost_R{i + 1}"] = float(cost)
            row["expected_cost"] = float(exact.sum())
            row["mc_mean_cost"] = float(total.mean())
            row["mc_std_error"] = float(total.std(ddof=1) / np.sqrt(total.size)
                                        if total.size > 1 else np.nan)
            row["mean_trace_Sigma_post"] = float(np.mean(mean_trace_post(design)))
            rows.append(row)
    return rows


def _check_count(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = "a positive" if minimum == 1 else "a non-negative"
        raise ScenarioError(f"{name} must be {kind} integer, got {value!r}")
    return value


def check_lambdas(name: str, lambdas: Iterable[float]) -> tuple[float, ...]:
    """A λ grid: a non-empty sequence of distinct finite numbers ≥ 0 (as floats)."""
    if isinstance(lambdas, (str, bytes)) or not hasattr(lambdas, "__iter__"):
        raise ScenarioError(f"{name} must be a sequence of numbers λ >= 0, got {lambdas!r}")
    values = []
    for value in lambdas:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                or not np.isfinite(value) or value < 0:
            raise ScenarioError(f"{name} must hold finite numbers λ >= 0, got {value!r}")
        values.append(float(value))
    if not values:
        raise ScenarioError(f"{name} must hold at least one λ")
    if len(set(values)) != len(values):
        raise ScenarioError(f"{name} lists a λ twice: {values}")
    return tuple(values)


def run_comparison(scenario: Scenario, *, r_th: float = 0.5, solver: Solver = "native",
                   n_rollouts: int = 200, seed: int = 0,
                   tasks: Iterable[CompareTask] | None = None,
                   lambdas: Iterable[float] | None = None,
                   penalty: Penalty | Literal["both"] = "paper",
                   sensor_costs: Sequence[ArrayLike] | None = None,
                   scheduler: str | None = None, workers: int | None = None,
                   show_progress: bool = False, connect_timeout: float = CONNECT_TIMEOUT,
                   worker_timeout: float = WORKER_TIMEOUT) -> list[Row]:
    """Every task's rows, in task order then gain order (see :func:`run_compare_task`).

    Parameters
    ----------
    scenario : sparselqg.scenarios.Scenario
    r_th, solver
        The group lasso's reset threshold and solver.
    n_rollouts, seed
        The Monte Carlo sanity check (every design plays the same random
        numbers); ``seed`` also draws the random schedules.
    tasks : sequence of CompareTask, optional
        Default :func:`comparison_tasks` for the scenario, with ``lambdas``.
    lambdas : sequence of float, optional
        The group lasso's λ when ``tasks`` is not given; default
        :func:`lambda_grid` of the scenario (usage from 100 % to 0 %), refined by
        bisection in log λ until no two neighbouring λ differ by more than
        :data:`MAX_USAGE_GAP` in sensor usage (at most :data:`MAX_LAMBDAS` λ;
        :func:`usage_gaps` says why a gap is left). Given λ are run as given.
    penalty : {"paper", "whitened", "both"}
        Which group lasso(s) the default tasks hold: the paper's penalty
        (``group_lasso``), the whitened one (``whitened_lasso``, with its own
        default grid), or both.
    sensor_costs : sequence of N sequences of float, optional
        Each sensor's cost, multiplying its λ in every group-lasso design (as in
        :func:`~sparselqg.design_estimator`; the default grid allows for them).
    scheduler : str, optional
        A Dask scheduler's address; None for a LocalCluster when there are more
        than :data:`DASK_MIN_TASKS` tasks (in this process otherwise).
    workers : int, optional
        The LocalCluster's worker processes (default the number of cores);
        0 runs every task in this process.
    show_progress : bool
        A progress bar on stderr.
    connect_timeout, worker_timeout
        With ``scheduler``: seconds to wait for the scheduler to answer, and for a
        cluster without workers to get one.

    Returns
    -------
    list of dict
        Two rows per task (paper's gains, then refitted), as
        :func:`run_compare_task` gives them; :func:`write_comparison` writes them.

    Raises
    ------
    sparselqg.errors.ScenarioError
        For a bad argument (naming it), before any design.
    sparselqg.errors.SparseLQGError
        For a task that failed, naming it (``group_lasso λ=250: ...``).

    Examples
    --------
    >>> from sparselqg.studies.cases import builtin_scenario
    >>> sc = builtin_scenario("formation", {"horizon": 10})
    >>> rows = run_comparison(sc, n_rollouts=20, workers=0,
    ...                       tasks=[CompareTask("group_lasso", 50.0), CompareTask("dense")])
    >>> [(row["method"], row["gains"]) for row in rows]
    [('group_lasso', 'paper'), ('group_lasso', 'refit'), ('dense', 'paper'), ('dense', 'refit')]
    """
    from .._checks import check_r_th
    from ..nash import solve_feedback_nash

    n_rollouts = _check_count("--rollouts", n_rollouts, 1)
    seed = _check_count("--seed", seed, 0)
    if workers is not None:
        _check_count("--workers", workers, 0)
        if scheduler is not None:
            raise ScenarioError("--workers sizes the local cluster: an existing cluster "
                                "(--scheduler) has the workers it has")
        check_local_workers(workers)
    if solver not in ("native", "clarabel"):
        raise ScenarioError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    for key in ("game", "observations", "prior_cov", "x0_mean"):
        if not hasattr(scenario, key):
            raise ScenarioError(f"scenario must be a Scenario (game, observations, prior_cov, "
                                f"x0_mean), got {type(scenario).__name__} without '{key}'")
    if tasks is not None and lambdas is not None:
        raise ScenarioError("give tasks or lambdas, not both: tasks already fix the λ")
    r_th = check_r_th(r_th)
    strategy = solve_feedback_nash(scenario.game)
    obs = scenario.observations
    if penalty not in PENALTY_CHOICES:
        raise ScenarioError(f"--penalty must be one of {sorted(PENALTY_CHOICES)}, got "
                            f"{penalty!r}")
    sensor_costs = _checked_costs(scenario, sensor_costs)
    refine: tuple[str, ...] = ()
    if tasks is None:
        grids = {form: (lambda_grid(scenario, strategy, penalty=form, sensor_costs=sensor_costs)
                        if lambdas is None else check_lambdas("--lambdas", lambdas))
                 for form in PENALTY_CHOICES[penalty]}
        tasks = comparison_tasks(max(obs.n_sensors(i) for i in range(obs.n_agents)),
                                 grids.get("paper", ()),
                                 whitened_lambdas=grids.get("whitened", ()))
        if lambdas is None:
            refine = tuple(method for method, form in LASSO_PENALTIES.items() if form in grids)
    tasks = tuple(tasks)
    for task in tasks:
        if not isinstance(task, CompareTask) or task.method not in METHODS:
            raise ScenarioError(f"task method must be one of {METHODS}, got "
                                f"{getattr(task, 'method', task)!r}")
    setting = CompareSetting(scenario, strategy, r_th, solver, n_rollouts, seed, sensor_costs)
    if scheduler is not None:
        check_scheduler_address(scheduler)
    connect_timeout = check_seconds("--connect-timeout", connect_timeout)
    worker_timeout = check_seconds("--worker-timeout", worker_timeout)
    in_process = workers == 0 or (scheduler is None and workers is None
                                  and len(tasks) <= DASK_MIN_TASKS)
    with contextlib.ExitStack() as stack:
        client = None
        if tasks and not in_process:        # one cluster for every round of bisection
            client = stack.enter_context(dask_client(scheduler, workers,
                                                     connect_timeout=connect_timeout,
                                                     worker_timeout=worker_timeout))
            # each round scatters the setting again, under the key Dask hashes from it:
            # this future holds it on the workers while a past round's is released
            held = client.scatter(setting, broadcast=True)
            stack.callback(held.release)
        found = _run_rounds(tasks, setting, refine, client=client, show_progress=show_progress,
                            worker_timeout=worker_timeout)
    return [row for task in _in_order(tasks, found, refine) for row in found[task]]


def _run_rounds(tasks: Sequence[CompareTask], setting: CompareSetting, refine: Sequence[str], *,
                client: Any, show_progress: bool,
                worker_timeout: float) -> dict[CompareTask, list[Row]]:
    """Every task's rows, then those of the bisections of the gaps in usage of the
    lasso methods ``refine`` (:func:`_bisections`), round after round until no gap
    is open: {task: rows}. In this process where ``client`` is None."""
    found: dict[CompareTask, list[Row]] = {}
    pending = list(tasks)
    while pending:
        results: dict[int, list[Row]] = {}
        run_tasks(run_compare_task, pending, results.__setitem__,
                  describe=lambda task: task.label, in_process=client is None, client=client,
                  shared=(setting,), lost_hint="; nothing was written: run the comparison again",
                  progress="compare" if not found else "compare: bisecting λ",
                  done=len(found), show_progress=show_progress, worker_timeout=worker_timeout)
        found.update((pending[k], rows) for k, rows in results.items())
        pending = [task for method in refine for task in _bisections(found, method)]
    return found


def _in_order(tasks: Sequence[CompareTask], found: dict[CompareTask, list[Row]],
              refine: Sequence[str]) -> list[CompareTask]:
    """The tasks as given, a refined lasso method's λ (its bisections too) in
    increasing order where its first task stands."""
    ordered, placed = [], set()
    for task in tasks:
        if task.method not in refine:
            ordered.append(task)
        elif task.method not in placed:
            placed.add(task.method)
            ordered += [CompareTask(task.method, lam) for lam in _curve(found, task.method)[0]]
    return ordered


# ----------------------------------------------------------------------------- outputs


def _cell(value: object) -> str:
    """A CSV cell; an undefined number (NaN: the standard error of one rollout) is empty."""
    if isinstance(value, float):
        return "" if np.isnan(value) else repr(value)
    return str(value)


def _columns(rows: list[dict]) -> list[str]:
    players = sorted({key for row in rows for key in row if key.startswith("expected_cost_R")},
                     key=lambda key: int(key.removeprefix("expected_cost_R")))
    return ["method", "parameter", "gains", "sensor_usage", *players, "expected_cost",
            "mc_mean_cost", "mc_std_error", "mean_trace_Sigma_post"]


def _name(row: dict) -> str:
    """A row as prose, e.g. ``greedy (budget=1, refit gains)``."""
    if row["parameter"] == "":
        return f"{row['method']} ({row['gains']} gains)"
    return (f"{row['method']} ({PARAMETER_NAMES[row['method']]}={row['parameter']:g}, "
            f"{row['gains']} gains)")


def _in_bin(usage: float, low: float, high: float) -> bool:
    return (low < usage <= high) or (low == 0.0 and usage == 0.0)


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def _short(row: dict) -> str:
    """A row's parameter and gain option, e.g. ``λ=50, refit``."""
    if row["parameter"] == "":
        return row["gains"]
    return f"{PARAMETER_NAMES[row['method']]}={row['parameter']:g}, {row['gains']}"


def _tied(a: float, b: float) -> bool:
    return abs(a - b) <= TIE_RTOL * abs(b)


def _how_much_more(a: float, best: float) -> str:
    """How much more ``a`` costs than ``best``: relative when ``best`` is positive, else
    the difference (a ratio to a cost of zero, or a negative one, says nothing)."""
    if best > 0:
        return f"{100 * (a / best - 1):.2f}%"
    return f"{a - best:,.4g} (absolute)"


def _excess(a: float, best: float) -> str:
    return "tied" if _tied(a, best) else f"+{_how_much_more(a, best)}"


def _change_cell(paper: np.ndarray, refit: np.ndarray) -> str:
    """The refit's min / median / max change against the paper's gains: relative
    when every paper cost is positive, else the differences."""
    if np.all(paper > 0):
        change = 100 * (refit / paper - 1)
        return " / ".join(f"{x:+.3f}%" for x in (change.min(), np.median(change),
                                                 change.max()))
    change = refit - paper
    return " / ".join(f"{x:+,.4g}" for x in (change.min(), np.median(change), change.max())) \
        + " (absolute)"


def _report(rows: list[dict], scenario: Scenario, parameters: dict) -> str:
    """``comparison.md``: the best method per band of sensor usage, refit against paper."""
    usage = np.array([row["sensor_usage"] for row in rows])
    cost = np.array([row["expected_cost"] for row in rows])
    methods = list(dict.fromkeys(row["method"] for row in rows))
    lassos = [method for method in LASSO_PENALTIES if method in methods]
    lines = _report_heading(rows, scenario, parameters, lassos)
    lines += _best_by_band(rows, usage, cost, lassos)
    lines += _budget_table(rows, usage, cost, methods)
    lines += _pareto_table(rows, usage, cost)
    lines += _refit_table(rows, methods)
    lines += ["## Monte Carlo sanity check", "", _monte_carlo_check(rows, cost, parameters), ""]
    return "\n".join(lines)


def _report_heading(rows: list[dict], scenario: Scenario, parameters: dict,
                    lassos: list[str]) -> list[str]:
    """The report's title, what was compared, and each lasso method's grid."""
    lines = [f"# Comparison of sensing methods: {scenario.name}", "",
             f"{len(rows)} designs ({len(rows) // 2} methods × parameters, each with the "
             "paper's gains, K*[ρ] on the used sensors, and refitted optimal gains), "
             f"horizon T = {scenario.game.horizon}, group lasso with r_th = "
             f"{parameters['r_th']:g} ({parameters['solver']} solver). Costs are the exact "
             "expected total cost of all players (sum of J^i, docs/conventions.md, 17); "
             "sensor usage is the fraction of sensors used over agents and control steps "
             "(docs/conventions.md, 13). "
             "Lower is better for both.", ""]
    for method in lassos:
        lines += [_grid_note(method, rows), ""]
    return lines


def _best_by_band(rows: list[dict], usage: np.ndarray, cost: np.ndarray, lassos: list[str]
                  ) -> list[str]:
    """Per band of sensor usage: the cheapest design, each other method's best, and
    where each lasso method stands."""
    lines = ["## Best method by sensing budget", ""]
    for low, high in USAGE_BINS:
        members = [k for k in range(len(rows)) if _in_bin(usage[k], low, high)]
        band = f"{_pct(low)}–{_pct(high)}" if low > 0 else f"≤ {_pct(high)}"
        if not members:
            lines += [f"- **usage {band}**: no design falls in this band.", ""]
            continue
        best = min(members, key=lambda k: (cost[k], usage[k], k))
        lines.append(f"- **usage {band}**: lowest expected cost {cost[best]:,.1f} by "
                     f"{_name(rows[best])} at usage {_pct(usage[best])}.")
        per_method: dict[str, int] = {}
        for k in sorted(members, key=lambda k: (cost[k], usage[k], k)):
            per_method.setdefault(rows[k]["method"], k)
        others = [k for method, k in per_method.items() if method != rows[best]["method"]]
        if others:
            lines.append("  Best of each other method in this band: " + "; ".join(
                f"{_name(rows[k])} {cost[k]:,.1f} at {_pct(usage[k])} "
                f"({_excess(cost[k], cost[best])})" for k in others) + ".")
        lines += [_lasso_standing(method, per_method.get(method), best, cost)
                  for method in lassos]
        lines.append("")
    return lines


def _budget_table(rows: list[dict], usage: np.ndarray, cost: np.ndarray, methods: list[str]
                  ) -> list[str]:
    """Each method's lowest expected cost within each sensing budget."""
    lines = ["## Lowest cost within a sensing budget", "",
             "Each method's lowest expected cost among its designs whose usage is at most "
             "the budget (its parameter in brackets; – where none is that sparse).", "",
             "| budget | " + " | ".join(methods) + " |",
             "|---:|" + "---:|" * len(methods)]
    for budget in BUDGETS:
        cells = []
        for method in methods:
            within = [k for k in range(len(rows))
                      if rows[k]["method"] == method and usage[k] <= budget + 1e-12]
            k = min(within, key=lambda k: (cost[k], usage[k], k)) if within else None
            cells.append("–" if k is None else
                         f"{cost[k]:,.0f} ({_short(rows[k])})")
        lines.append(f"| ≤ {_pct(budget)} | " + " | ".join(cells) + " |")
    return lines


def _pareto_table(rows: list[dict], usage: np.ndarray, cost: np.ndarray) -> list[str]:
    """The designs on the Pareto front of usage and cost, ties on one row."""
    from .plots import pareto_front

    lines = ["", "## Pareto front (no design uses fewer sensors and costs less)", "",
             "| usage | expected cost | designs |", "|---:|---:|---|"]
    same: dict = {}
    for k in pareto_front(usage, cost):
        same.setdefault((usage[k], cost[k]), []).append(_name(rows[k]))
    return lines + [f"| {_pct(u)} | {c:,.1f} | {'; '.join(names)} |"
                    for (u, c), names in same.items()]


def _refit_table(rows: list[dict], methods: list[str]) -> list[str]:
    """Per method: how the refitted gains' costs compare with the paper's gains'
    (rows come in pairs, paper then refit, of one method and parameter)."""
    lines = ["", "## Refitted gains against the paper's gains", "",
             "Same method and parameter; for the group lasso the refit keeps the paper "
             "design's support, for greedy the selection itself uses the gain option. "
             "Negative means the refit costs less.", "",
             "| method | designs | refit cheaper | identical | change in expected cost "
             "(min / median / max) |", "|---|---:|---:|---:|---|"]
    for method in methods:
        pairs = [(rows[k], rows[k + 1]) for k in range(0, len(rows) - 1, 2)
                 if rows[k]["method"] == method]
        paper = np.array([pair[0]["expected_cost"] for pair in pairs])
        refit = np.array([pair[1]["expected_cost"] for pair in pairs])
        tied = np.array([_tied(b, a) for a, b in zip(paper, refit, strict=True)])
        lines.append(f"| {method} | {len(pairs)} | {int(np.sum((refit < paper) & ~tied))} | "
                     f"{int(tied.sum())} | {_change_cell(paper, refit)} |")
    return lines + ["", "The refit minimises each agent's own posterior trace at every step "
                    "from the same prior (never worse there), but the cost of the game also "
                    "depends on the cross-covariances of the agents' errors and weighs the "
                    "state's components unequally, so over a whole play it need not be "
                    "cheaper.", ""]


#: Each lasso method in the report's prose.
LASSO_NAMES = {"group_lasso": "group lasso", "whitened_lasso": "whitened group lasso"}


def _lasso_standing(method: str, lasso: int | None, best: int, cost: np.ndarray) -> str:
    """Where a lasso method's best design of a band stands against the band's best."""
    what = LASSO_NAMES[method]
    if lasso is None:
        return f"  No {what} design falls in this band."
    if _tied(cost[lasso], cost[best]):
        return f"  The {what} is the best method in this band" + (
            " (tied)." if lasso != best else ".")
    return (f"  The best {what} design here costs {_how_much_more(cost[lasso], cost[best])} "
            "more than the best design.")


#: Why a gap of :func:`usage_gaps` is left, in the report's words.
GAP_WHY = {"jump": "usage jumps there: the λ are within 0.1 % of each other (or the lower "
                   "is 0), a discontinuity of the design in λ that bisection cannot close",
           "cap": f"the grid holds {MAX_LAMBDAS} λ, the most it is refined to",
           "open": "these λ were given, not refined"}


def _grid_note(method: str, rows: list[dict]) -> str:
    """A lasso method's λ and the largest gap in usage between neighbouring λ, with
    each gap of more than :data:`MAX_USAGE_GAP` and why it is left."""
    found = {CompareTask(method, row["parameter"]): [row] for row in rows[::2]
             if row["method"] == method}
    lambdas, usage = _curve(found, method)
    widest = max((abs(b - a) for a, b in zip(usage[:-1], usage[1:], strict=True)), default=0.0)
    what = LASSO_NAMES[method]
    note = (f"The {what} ({method}, docs/penalty.md) at {len(lambdas)} λ = "
            + ", ".join(f"{lam:.4g}" for lam in lambdas)
            + " (docs/compare.md: by default 0 and log-spaced up to the smallest λ that uses "
            f"no sensor, computed from the problem, then bisected in log λ until neighbouring "
            f"λ differ by at most {_pct(MAX_USAGE_GAP)} in usage). The largest gap in usage "
            f"between neighbouring λ is {100 * widest:.1f} points")
    gaps = usage_gaps(lambdas, usage)
    if not gaps:
        return note + "."
    return note + "; gaps of more than " + _pct(MAX_USAGE_GAP) + ": " + "; ".join(
        f"λ = {gap.low:.6g} to {gap.high:.6g}, usage {_pct(gap.usage_low)} to "
        f"{_pct(gap.usage_high)} ({GAP_WHY[gap.reason]})" for gap in gaps) + "."


def _monte_carlo_check(rows: list[dict], cost: np.ndarray, parameters: dict) -> str:
    """How far the Monte Carlo means lie from the exact costs, in standard errors,
    over the designs whose standard error is defined and positive."""
    se = np.array([row["mc_std_error"] for row in rows], dtype=float)
    mc = np.array([row["mc_mean_cost"] for row in rows], dtype=float)
    rollouts = parameters["rollouts"]
    head = (f"{rollouts} rollout{'s' if rollouts != 1 else ''} per design "
            f"(seed {parameters['seed']}): ")
    measured = np.isfinite(se) & (se > 0)
    if not measured.any():
        why = ("one rollout has no standard error" if rollouts == 1 else
               "no design's rollouts vary, so there is no standard error")
        return head + f"{why}: the check is undefined."
    z = np.abs(mc[measured] - cost[measured]) / se[measured]
    skipped = int(np.sum(~measured))
    return (head + f"the largest |Monte Carlo mean − exact| is {z.max():.2f} standard "
            f"errors (median {np.median(z):.2f})"
            + (f"; {skipped} designs whose rollouts do not vary have no standard error."
               if skipped else "."))


#: The keys of ``write_comparison``'s ``parameters``, as its report names them.
PARAMETER_KEYS = ("r_th", "solver", "rollouts", "seed")
#: The keys every row needs besides ``expected_cost_R<i>``.
ROW_KEYS = ("method", "parameter", "gains", "sensor_usage", "expected_cost", "mc_mean_cost",
            "mc_std_error", "mean_trace_Sigma_post")


def _check_outputs(rows: list[Row], scenario: Scenario, parameters: dict[str, Any]) -> None:
    """What :func:`write_comparison` reads, each missing piece named."""
    if not isinstance(parameters, dict):
        raise ScenarioError(f"parameters must be a dict with keys {PARAMETER_KEYS}, got "
                            f"{type(parameters).__name__}")
    missing = [key for key in PARAMETER_KEYS if key not in parameters]
    if missing:
        raise ScenarioError(f"parameters lacks {', '.join(map(repr, missing))} (it needs "
                            f"{', '.join(PARAMETER_KEYS)}: the group lasso's r_th and solver, "
                            "the Monte Carlo rollouts and seed)")
    for key in ("name", "game"):
        if not hasattr(scenario, key):
            raise ScenarioError(f"scenario must be the Scenario that the rows were computed "
                                f"on, got {type(scenario).__name__} without '{key}'")
    if not rows or len(rows) % 2:
        raise ScenarioError(f"rows must be run_comparison's rows, two per task (paper, "
                            f"refit gains), got {len(rows)}")
    for k, row in enumerate(rows):
        missing = [key for key in ROW_KEYS if key not in row]
        if missing:
            raise ScenarioError(f"rows[{k}] lacks {', '.join(map(repr, missing))}: pass the "
                                "rows of run_comparison")


def write_comparison(folder: str | os.PathLike[str], rows: list[Row], scenario: Scenario,
                     parameters: dict[str, Any]) -> None:
    """``comparison.csv``, ``comparison.png``/``.pdf`` and ``comparison.md`` in ``folder``.

    Parameters
    ----------
    folder : str or path-like
        An existing folder; the three outputs replace any of the same name
        (each written atomically).
    rows : list of dict
        :func:`run_comparison`'s rows.
    scenario : sparselqg.scenarios.Scenario
        The scenario they were computed on (its name and horizon head the report).
    parameters : dict
        ``r_th``, ``solver`` (the group lasso's), ``rollouts`` and ``seed`` (the
        Monte Carlo check's), as given to :func:`run_comparison`.

    Raises
    ------
    sparselqg.errors.ScenarioError
        Naming a missing key of ``parameters`` or of a row.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from sparselqg.studies.cases import builtin_scenario
    >>> sc = builtin_scenario("formation", {"horizon": 10})
    >>> rows = run_comparison(sc, n_rollouts=20, workers=0, tasks=[CompareTask("dense")])
    >>> folder = tempfile.TemporaryDirectory()
    >>> write_comparison(folder.name, rows, sc, {"r_th": 0.5, "solver": "native",
    ...                                          "rollouts": 20, "seed": 0})
    >>> sorted(path.name for path in Path(folder.name).iterdir())
    ['comparison.csv', 'comparison.md', 'comparison.pdf', 'comparison.png']
    >>> folder.cleanup()
    """
    from . import plots

    _check_outputs(rows, scenario, parameters)
    folder = Path(folder)
    atomic_write_csv(folder / CSV_NAME, _columns(rows), rows, _cell)
    plots.plot_comparison([row["sensor_usage"] for row in rows],
                          [row["expected_cost"] for row in rows],
                          [row["method"] for row in rows], [row["gains"] for row in rows],
                          folder / FIGURE_STEM)
    atomic_write_text(folder / REPORT_NAME, _report(rows, scenario, parameters))


def _with_horizon(doc: dict, horizon: int, path: str) -> dict:
    """A scenario file's document with ``--horizon`` in place of its horizon key:
    ``[scenario] horizon`` (a built-in) or ``[game] horizon`` (a custom game)."""
    if "scenario" in doc:
        return {**doc, "scenario": {**doc["scenario"], "horizon": horizon}}
    game = doc.get("game")
    if not isinstance(game, dict) or "horizon" not in game:
        raise ScenarioError(f"--horizon: {path} has no 'game.horizon' key (its horizon is "
                            "the length of its time-varying arrays): change the arrays "
                            "instead")
    return {**doc, "game": {**game, "horizon": horizon}}


def _load(scenario: str | None, horizon: int | None,
          ) -> tuple[Scenario, float, Solver, Penalty, Sequence[ArrayLike] | None]:
    """(scenario, r_th, solver, penalty, sensor_costs) of the default, a built-in name or
    a scenario file."""
    from .cases import BUILTINS, builtin_scenario, parse_run_spec, read_toml

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)   # e.g. convention 4, known
        if scenario is None or scenario in BUILTINS:
            overrides = {} if horizon is None else {"horizon": horizon}
            return builtin_scenario(scenario or "formation", overrides), 0.5, "native", \
                "paper", None
        path = Path(scenario)
        if not path.is_file():
            raise ScenarioError(f"SCENARIO {scenario!r} is neither a built-in scenario "
                                f"({', '.join(BUILTINS)}) nor a file")
        doc = read_toml(path)
        if horizon is not None:
            doc = _with_horizon(doc, horizon, scenario)
        spec = parse_run_spec(doc, path.parent, str(path))
    return spec.scenario, spec.r_th, spec.solver, spec.penalty, spec.sensor_costs


def compare(scenario: str | None = None, out: str | os.PathLike[str] | None = None, *,
            n_rollouts: int = 200, seed: int = 0, horizon: int | None = None,
            lambdas: Iterable[float] | None = None,
            penalty: Penalty | Literal["both"] | None = None, scheduler: str | None = None,
            workers: int | None = None, force: bool = False, show_progress: bool = True,
            connect_timeout: float = CONNECT_TIMEOUT,
            worker_timeout: float = WORKER_TIMEOUT) -> Path:
    """``sparselqg compare``: every method at every budget; csv, figure and summary.

    Parameters
    ----------
    scenario : str, optional
        A built-in scenario (``"formation"``, the default, or ``"swarm"``) or a
        scenario file (docs/scenarios.md), whose ``[design]`` table (``r_th``,
        ``solver``, ``penalty``, ``sensor_costs``) the group lasso uses (its
        rollouts and seed are not used: see ``n_rollouts`` and ``seed``).
    out : str or path-like, optional
        The output folder; default ``sparselqg-results/compare-<scenario>``.
        Written as a whole when everything is done.
    n_rollouts, seed
        The Monte Carlo sanity check; ``seed`` also draws the random schedules.
    horizon : int, optional
        Override T: a built-in scenario's ``horizon``, or a scenario file's
        ``[scenario] horizon`` or ``[game] horizon`` (a custom game's arrays must
        then be constant, or have the new length).
    lambdas : sequence of float, optional
        The group lasso's λ; default :func:`lambda_grid` of the scenario.
    penalty : {"paper", "whitened", "both"}, optional
        As for :func:`run_comparison`; default the scenario file's
        ``design.penalty`` (the paper's for a built-in scenario).
    scheduler, workers, connect_timeout, worker_timeout
        As for :func:`run_comparison`.
    force : bool
        Replace a folder that holds results.
    show_progress : bool

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    if horizon is not None:
        _check_count("--horizon", horizon, 1)
    if lambdas is not None:
        lambdas = check_lambdas("--lambdas", lambdas)
    name = "formation" if scenario is None else Path(scenario).stem
    out = Path(out) if out is not None else Path("sparselqg-results") / f"compare-{name}"
    from .cases import BUILTINS, scenario_inputs

    is_file = scenario is not None and scenario not in BUILTINS and Path(scenario).is_file()
    inputs = scenario_inputs(scenario) if scenario is not None and is_file else ()
    with results_folder(out, force, command="compare", inputs=inputs) as staging:
        sc, r_th, solver, own_penalty, sensor_costs = _load(scenario, horizon)
        rows = run_comparison(sc, r_th=r_th, solver=solver, n_rollouts=n_rollouts, seed=seed,
                              lambdas=lambdas, penalty=penalty or own_penalty,
                              sensor_costs=sensor_costs, scheduler=scheduler,
                              workers=workers,
                              show_progress=show_progress, connect_timeout=connect_timeout,
                              worker_timeout=worker_timeout)
        write_comparison(staging, rows, sc, {"r_th": r_th, "solver": solver,
                                             "rollouts": n_rollouts, "seed": seed})
    return out
