"""Results that cannot be given (issue 12): numbers that overflow, in the Nash
recursion, the design, the rollouts or the exact costs, named with the quantity
and the step where they first appear; trajectories that do not fit in memory; a
``keep`` that is not a list of names. The format is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import (
    CUSTOM,
    Case,
    CliCase,
    design,
    game,
    obs,
    simulate,
    strategy,
    write,
)
from sparselqg.errors import NotFiniteError, SparseLQGError

#: The end of every overflow message of the play (simulate and expected_cost).
PLAY_TAIL = ("the play's numbers exceed the largest float; the game is unbounded over this "
             "horizon or its scales (x0_mean, prior_cov, W, V, costs) are too large")
NASH_TAIL = ("exceeds the largest float (the game is unbounded over this horizon, or its "
             "numbers are too large)")
COVARIANCE_TAIL = ("the estimation errors grow beyond the largest float (the game is "
                   "unbounded over this horizon for the sensors used, or its scales, "
                   "prior_cov, W or V, are too large)")
HUGE_MEAN = np.full(2, 1e200)
LONG = 2000


def unbounded_game() -> sl.LQGame:
    """A = 1.5 I with no control (B = 0) over T = 2000: the value functions grow as
    2.25^(T-t)."""
    return game(A=1.5 * np.eye(2), B=np.zeros((2, 2)), horizon=LONG)


UNBOUNDED_FILE = (CUSTOM.replace("horizon = 3", f"horizon = {LONG}")
                  .replace("A = [[1.0, 0.0], [0.0, 1.0]]", "A = [[1.5, 0.0], [0.0, 1.5]]")
                  .replace("B = [[1.0, 0.0], [0.0, 1.0]]", "B = [[0.0, 0.0], [0.0, 0.0]]"))
HUGE_MEAN_FILE = CUSTOM.replace("mean = [0.0, 0.0]", "mean = [1e200, 1e200]")
SIMULATION = "[simulation]\nrollouts = 2\n"

CASES = [
    Case("outputs-nash-unbounded", "solve_feedback_nash",
         "A = 1.5 I, B = 0, T = 2000: the value functions overflow",
         lambda tmp: sl.solve_feedback_nash(unbounded_game()), NotFiniteError,
         "the Nash recursion overflows at t=1125: the value function's quadratic part P of "
         "player 0 " + NASH_TAIL),
    Case("outputs-nash-constants", "solve_feedback_nash",
         "cost constants c = 1e308 of every step: their sum overflows",
         lambda tmp: sl.solve_feedback_nash(game(c=[1e308, 1e308])), NotFiniteError,
         "the Nash recursion overflows at t=2: the value function's constant κ of player 0 "
         + NASH_TAIL),
    Case("outputs-simulate-mean", "simulate", "x0_mean = 1e200: the costs overflow",
         lambda tmp: simulate(x0_mean=HUGE_MEAN), NotFiniteError,
         "simulate: the realised cost of player 0 overflows at t=0 (rollout 0): " + PLAY_TAIL),
    Case("outputs-expected-mean", "expected_cost", "x0_mean = 1e200: the costs overflow",
         lambda tmp: sl.expected_cost(game(), strategy(), obs(), design(), HUGE_MEAN,
                                      np.eye(2)), NotFiniteError,
         "expected_cost: the expected cost of player 0 overflows at t=0: " + PLAY_TAIL),
    Case("outputs-simulate-constants", "simulate",
         "cost constants c = 1e308 with a strategy solved for another game",
         lambda tmp: simulate(game=game(c=[1e308, 1e308])), NotFiniteError,
         "simulate: the cost constants c of player 0 summed up to t=1 overflow (exceed the "
         "largest float)"),
    Case("outputs-simulate-keep-none", "simulate", "keep=None",
         lambda tmp: simulate(keep=None), SparseLQGError,
         "keep must be a sequence of trajectory names from ('x', 'x_hat', 'u', 'y') "
         "(keep=() keeps none), got None"),
    Case("outputs-simulate-keep-number", "simulate", "keep=5",
         lambda tmp: simulate(keep=5), SparseLQGError,
         "keep must be a sequence of trajectory names from ('x', 'x_hat', 'u', 'y') "
         "(keep=() keeps none), got 5"),
    Case("outputs-simulate-memory", "simulate",
         "10^15 rollouts keeping x: 80 PB that cannot be allocated",
         lambda tmp: simulate(n_rollouts=10**15, keep=("x",)), SparseLQGError,
         "simulate needs 80.0 PB of memory for the costs and the kept trajectories (x) of "
         "1000000000000000 rollouts over 4 steps, more than can be allocated: keep fewer "
         "trajectories (keep=()) or play fewer rollouts"),
    Case("outputs-simulate-memory-costs", "simulate",
         "10^15 rollouts keeping nothing: the costs alone are 16 PB",
         lambda tmp: simulate(n_rollouts=10**15, keep=()), SparseLQGError,
         "simulate needs 16.0 PB of memory for the costs and the kept trajectories (no "
         "trajectories) of 1000000000000000 rollouts over 4 steps, more than can be "
         "allocated: keep fewer trajectories (keep=()) or play fewer rollouts"),
]

CLI_CASES = [
    CliCase("cli-outputs-unbounded", "run A = 1.5 I, B = 0, T = 2000",
            ("run", "u.toml", "--out", "out", "--quiet"),
            "sparselqg: error: the Nash recursion overflows at t=1125: the value function's "
            "quadratic part P of player 0 " + NASH_TAIL,
            write("u.toml", UNBOUNDED_FILE)),
    CliCase("cli-outputs-constants", "run with cost constants c = 1e308",
            ("run", "c.toml", "--out", "out", "--quiet"),
            "sparselqg: error: the Nash recursion overflows at t=2: the value function's "
            "constant κ of player 0 " + NASH_TAIL,
            write("c.toml", CUSTOM.replace("r = [[0.0, 0.0], [0.0, 0.0]]\n",
                                           "r = [[0.0, 0.0], [0.0, 0.0]]\n"
                                           "c = [1e308, 1e308]\n") + SIMULATION)),
    CliCase("cli-outputs-mean", "run with a prior mean of 1e200",
            ("run", "m.toml", "--out", "out", "--quiet"),
            "sparselqg: error: simulate: the realised cost of player 0 overflows at t=0 "
            "(rollout 0): " + PLAY_TAIL,
            write("m.toml", HUGE_MEAN_FILE + SIMULATION)),
    CliCase("cli-outputs-compare-mean", "compare with a prior mean of 1e200",
            ("compare", "m.toml", "--out", "out", "--scheduler", "in-process", "--rollouts", "2",
             "--quiet"),
            "sparselqg: error: group_lasso λ=0: expected_cost: the expected cost of player 0 "
            "overflows at t=0: " + PLAY_TAIL,
            write("m.toml", HUGE_MEAN_FILE)),
]
