"""The group lasso's penalty and sensor costs, and a design given a Problem
(issue 14, items 2, 5 and 6): a missing or misplaced argument is named, never
reported as another. The format is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import Case, design, game, obs, strategy
from sparselqg import schedules
from sparselqg.errors import DimensionError, SparseLQGError
from sparselqg.problem import Problem

REG = sl.ConstantRegularization(1.0)


def problem() -> Problem:
    return Problem(game(), obs(), np.eye(2), np.zeros(2))


CASES = [
    Case("penalty-unknown", "design_estimator", "penalty='unit-free'",
         lambda tmp: design(penalty="unit-free"), SparseLQGError,
         "penalty must be one of ['paper', 'whitened'], got 'unit-free'"),
    Case("penalty-sensor-costs-agents", "design_estimator",
         "sensor_costs with one list for two agents",
         lambda tmp: design(sensor_costs=[[1.0, 2.0]]), DimensionError,
         "sensor_costs must hold one list of sensor costs per agent (2 agents), "
         "got [[1.0, 2.0]]"),
    Case("penalty-sensor-costs-sensors", "design_estimator",
         "sensor_costs[1] with three costs for two sensors",
         lambda tmp: design(sensor_costs=[[1.0, 2.0], [1.0, 2.0, 3.0]]), DimensionError,
         "sensor_costs[1] has shape (3,), expected (2,): one cost per sensor of agent 1"),
    Case("penalty-sensor-costs-negative", "design_estimator",
         "a negative cost for agent 1's sensor 0",
         lambda tmp: design(sensor_costs=[[1.0, 2.0], [-1.0, 2.0]], penalty="whitened"),
         SparseLQGError,
         "sensor_costs[1][0] (agent 1, sensor 0) must be a positive finite number, got -1.0"),
    Case("problem-prior-forgotten", "design_estimator",
         "the regularization given fourth, where prior_cov belongs (prior_cov forgotten; "
         "was reported as a missing regularization)",
         lambda tmp: sl.design_estimator(game(), strategy(), obs(), REG), SparseLQGError,
         "design_estimator: prior_cov (the covariance of the initial state, (n, n)) got "
         "ConstantRegularization(1.0): is prior_cov missing? The arguments are (game, "
         "strategy, observations, prior_cov, regularization, ...), or a Scenario (a Problem) "
         "in place of the game"),
    Case("problem-regularization-third", "design_estimator",
         "a Problem in place of the game and the regularization given third, where "
         "observations belong",
         lambda tmp: sl.design_estimator(problem(), strategy(), REG), SparseLQGError,
         "design_estimator: the Problem in place of the game brings the observations and "
         "prior_cov, so the third argument is not the regularization: got "
         "ConstantRegularization(1.0); pass regularization= by name"),
    Case("problem-regularization-missing", "design_estimator",
         "a Problem and no regularization",
         lambda tmp: sl.design_estimator(problem(), strategy()), SparseLQGError,
         "design_estimator: regularization is missing: pass one, e.g. "
         "regularization=ConstantRegularization(50.0)"),
    Case("problem-observations-twice", "design_estimator",
         "a Problem and observations= too",
         lambda tmp: sl.design_estimator(problem(), strategy(), obs(), regularization=REG),
         SparseLQGError,
         "design_estimator: observations given twice, by the Problem in place of the game "
         "and by name; give one"),
    Case("problem-loose-prior-missing", "design_estimator",
         "the loose form without prior_cov (regularization by name)",
         lambda tmp: sl.design_estimator(game(), strategy(), obs(), regularization=REG),
         SparseLQGError,
         "design_estimator: prior_cov (the covariance of the initial state) is missing: pass "
         "it, or a Scenario (a Problem) in place of the game"),
    Case("problem-schedule-third", "schedule_design",
         "a Problem and the schedule given third",
         lambda tmp: schedules.schedule_design(problem(), strategy(), schedules.periodic(2)),
         SparseLQGError,
         "schedule_design: the Problem in place of the game brings the observations and "
         "prior_cov, so the third argument is not the schedule: got _Periodic(k=2); pass "
         "schedule= by name"),
    Case("problem-schedule-missing", "schedule_design", "a Problem and no schedule",
         lambda tmp: schedules.schedule_design(problem(), strategy()), SparseLQGError,
         "schedule_design: schedule is missing: pass one, e.g. "
         "schedule=sparselqg.schedules.periodic(2)"),
    Case("problem-refit-design-missing", "refit_design", "a Problem and no design",
         lambda tmp: schedules.refit_design(problem(), strategy()), SparseLQGError,
         "refit_design: design (the EstimatorDesign whose support is refitted) is missing: "
         "pass design="),
]

CLI_CASES = []

CASES += [
    Case("design-strategy-of-another-game", "design_estimator",
         "a strategy solved for another game of the same shapes (A = 0.5 I)",
         lambda tmp: design(strategy=sl.solve_feedback_nash(game(A=0.5 * np.eye(2)))),
         SparseLQGError,
         "the strategy was solved for another game (its dynamics or costs differ from this "
         "game's): solve this game's with solve_feedback_nash(game)"),
]
