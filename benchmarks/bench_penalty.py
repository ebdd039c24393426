"""The whitened group lasso against the paper's and against sensor schedules, on
the highway merge (docs/penalty.md).

Run as ``python benchmarks/bench_penalty.py`` (about half a minute). Every design
of :func:`sparselqg.scenarios.highway_merge` is scored by its exact expected
cost (:func:`sparselqg.expected_cost`, player 0's; both players pay the same
merge cost) against its sensing budget, the fraction of (agent, sensor, step)
slots used. Rows: the group lasso with ``penalty="paper"`` and
``penalty="whitened"`` over a λ grid, ``periodic(k)`` and ``greedy(budget)``
(paper gains, and refitted gains for greedy); then the same GPS in kilometres
instead of metres, which the whitened form must not notice.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import platform  # noqa: E402
from datetime import date  # noqa: E402

import numpy as np  # noqa: E402

import sparselqg as sl  # noqa: E402
from sparselqg import schedules  # noqa: E402
from sparselqg.observation import Observations  # noqa: E402
from sparselqg.problem import Problem  # noqa: E402
from sparselqg.scenarios.merge import highway_merge  # noqa: E402

LAMBDAS = (0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
PERIODS = (1, 2, 3, 4, 6)
BUDGETS = (0, 1, 2, 3)


def usage(design) -> float:
    """The fraction of (agent, sensor, step) slots used, over the T control steps."""
    return float(np.mean(np.concatenate([u for u in design.sensor_usage()])))


def score(problem, strategy, design) -> tuple[float, float]:
    cost = sl.expected_cost(problem.game, strategy, problem.observations, design,
                            problem.x0_mean, problem.prior_cov)
    return usage(design), float(cost[0])


def in_kilometres(problem: Problem) -> Problem:
    """The same problem with every GPS reporting kilometres (row 0 of each agent's
    C divided by 1000, V's (0, 0) entry by 1000²). (Centimetres would put the
    tunnel's GPS variance, 3.6e7 cm², beyond 1e9 times the odometry's 0.01, which
    Observations refuses as not positive definite in double precision.)"""
    D = np.diag([1e-3, 1.0, 1.0, 1.0])
    obs = problem.observations
    C = [D @ c for c in obs.C]
    V = [D @ v @ D for v in obs.V]
    return Problem(problem.game, Observations(C, V, obs.groups, obs.names), problem.prior_cov,
                   problem.x0_mean)


def rows(problem, strategy):
    for penalty in ("paper", "whitened"):
        for lam in LAMBDAS:
            design = sl.design_estimator(problem, strategy,
                                         regularization=sl.ConstantRegularization(lam),
                                         penalty=penalty)
            yield (f"group lasso {penalty}", f"lambda={lam:g}", *score(problem, strategy, design))
    for k in PERIODS:
        design = schedules.schedule_design(problem, strategy, schedule=schedules.periodic(k))
        yield "periodic", f"k={k}", *score(problem, strategy, design)
    for gains in ("paper", "refit"):
        for budget in BUDGETS:
            design = schedules.schedule_design(problem, strategy,
                                               schedule=schedules.greedy(budget), gains=gains)
            yield f"greedy ({gains} gains)", f"budget={budget}", *score(problem, strategy,
                                                                         design)


def unit_rows(problem, strategy, lam=0.3):
    for name, case in (("GPS in m", problem), ("GPS in km", in_kilometres(problem))):
        for penalty in ("paper", "whitened"):
            design = sl.design_estimator(case, strategy,
                                         regularization=sl.ConstantRegularization(lam),
                                         penalty=penalty)
            gps = float(np.mean([u[0] for u in design.sensor_usage()]))
            yield name, penalty, gps, *score(case, strategy, design)


def main():
    problem = highway_merge()
    strategy = sl.solve_feedback_nash(problem.game)
    print(f"# bench_penalty, {date.today()}, {platform.machine()} {platform.processor() or ''}"
          f" Python {platform.python_version()}, sparselqg {sl.__version__}")
    print("\n| design | parameter | sensor usage | expected cost (player 0) |")
    print("|---|---|---:|---:|")
    for method, parameter, used, cost in rows(problem, strategy):
        print(f"| {method} | {parameter} | {used:.3f} | {cost:.3f} |")
    print("\nThe same GPS in kilometres, lambda = 0.3:\n")
    print("| units | penalty | GPS usage | sensor usage | expected cost (player 0) |")
    print("|---|---|---:|---:|---:|")
    for units, penalty, gps, used, cost in unit_rows(problem, strategy):
        print(f"| {units} | {penalty} | {gps:.3f} | {used:.3f} | {cost:.4f} |")


if __name__ == "__main__":
    main()
