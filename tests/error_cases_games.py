"""General LQ games (issue 14, items 1, 5 and 6): cross weights S, a drift, the
second-order condition of a player whose Q is indefinite, a time series of the
wrong length, a strategy of another game, a Problem in place of the game (a
design without its gains is error_cases.py's sim-design-K). The format is that of
``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import Case, T, design, game, obs, simulate, strategy, varying
from sparselqg.errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    SparseLQGError,
)


def problem() -> sl.problem.Problem:
    return sl.problem.Problem(game(), obs(), np.eye(2), np.zeros(2))


CASES = [
    Case("game-S-shape", "LQGame", "player 1's cross weight S is 2x3 for n = m = 2",
         lambda tmp: game(S=[np.zeros((2, 2)), np.zeros((2, 3))]), DimensionError,
         "S[1] has shape (3, 2, 3), expected (3, 2, 2)"),
    Case("game-S-count", "LQGame", "S for one player of two",
         lambda tmp: game(S=[np.zeros((2, 2))]), DimensionError,
         "S has 1 entries, expected 2 (one per player)"),
    Case("game-S-nan", "LQGame", "NaN in player 0's S at t=1",
         lambda tmp: game(S=[varying(np.zeros((2, 2)), T, 1, np.nan), np.zeros((2, 2))]),
         NotFiniteError, "S[0] at t=1 holds NaN or inf"),
    Case("game-drift-steps", "LQGame", "the drift has T-1 steps",
         lambda tmp: game(drift=np.zeros((T - 1, 2))), DimensionError,
         "drift has 2 time steps, expected 3"),
    Case("game-drift-shape", "LQGame", "a drift of length 3 for n = 2",
         lambda tmp: game(drift=np.zeros(3)), DimensionError,
         "drift has shape (3, 3), expected (3, 2)"),
    Case("game-series-against-A", "LQGame",
         "A has T+1 steps (no horizon=), Q the T+1 steps that are right for T",
         lambda tmp: game(A=varying(np.eye(2), T + 1), horizon=None,
                          Q=[varying(np.eye(2), T + 1), np.eye(2)]), DimensionError,
         "Q[0] has 4 time steps, expected 5: the horizon T=4 is A's number of steps, so "
         "Q[0] needs T+1 (pass horizon= if A is the one of the wrong length)"),
    Case("nash-unbounded-player", "solve_feedback_nash",
         "player 1's terminal weight -2 I with a unit control weight",
         lambda tmp: sl.solve_feedback_nash(
             game(Q=[np.eye(2), varying(np.eye(2), T + 1, T, -2 * np.eye(2))])),
         NotPositiveDefiniteError,
         "player 1's problem is unbounded below at t=2: R_ii + B_i^T P_{t+1} B_i is not "
         "positive definite (smallest eigenvalue -1): its control is too cheap beside what "
         "its state weight rewards; raise its own control weight R_ii, weaken the negative "
         "part of its Q or shorten the horizon"),
    Case("sim-strategy-other-game", "simulate",
         "a strategy solved for a game with other costs (same shapes)",
         lambda tmp: simulate(strategy=sl.solve_feedback_nash(game(Q=[2 * np.eye(2)] * 2))),
         SparseLQGError,
         "the strategy was solved for another game (its dynamics or costs differ from this "
         "game's): solve this game's with solve_feedback_nash(game)"),
    Case("sim-problem-no-design", "simulate", "a Problem in place of the game, no design",
         lambda tmp: sl.simulate(problem(), strategy(), n_rollouts=5, seed=0),
         SparseLQGError,
         "simulate: design is missing: pass design=, the estimator design (from "
         "design_estimator or a schedule design)"),
    Case("cost-problem-twice", "expected_cost",
         "a Problem in place of the game and observations by name",
         lambda tmp: sl.expected_cost(problem(), strategy(), obs(), design()),
         SparseLQGError,
         "expected_cost: observations given twice, by the Problem in place of the game and "
         "by name; give one"),
]

CLI_CASES: list = []
