"""State-space models and exported tables (issue 32, item 6): a continuous or
unrecognised model given to ``LQGame.from_statespace``, a model given as ``A``, a
table asked for by a name it does not have. The format is that of
``error_cases.py``; scipy.signal's models stand for python-control's (the same
attributes, and scipy is a dependency)."""

from __future__ import annotations

import numpy as np
import scipy.signal

import sparselqg as sl
from error_cases import Case, design
from sparselqg.errors import DimensionError, SparseLQGError

COSTS = dict(Q=[np.eye(2)], q=[np.zeros(2)], R=[np.eye(1)], r=[np.zeros(1)],
             state_dims=[2], control_dims=[1])


def model(dt=0.1):
    """A two-state, one-input model; ``dt=None`` is scipy's continuous time."""
    args = (np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros((2, 1)))
    return scipy.signal.StateSpace(*args) if dt is None else \
        scipy.signal.StateSpace(*args, dt=dt)


CASES = [
    Case("statespace-continuous", "LQGame.from_statespace", "a continuous-time model",
         lambda tmp: sl.LQGame.from_statespace(model(None), **COSTS, horizon=3), DimensionError,
         "model (StateSpaceContinuous) is not discrete-time (dt=None): the game steps "
         "x_{t+1} = A x_t + B u_t, so sample it first (python-control: "
         "control.sample_system(model, Ts); scipy: model.to_discrete(Ts))"),
    Case("statespace-not-a-model", "LQGame.from_statespace", "a dict of matrices",
         lambda tmp: sl.LQGame.from_statespace({"A": np.eye(2), "B": np.ones((2, 1))},
                                               **COSTS, horizon=3), DimensionError,
         "model must be a state-space model with attributes A, B and dt (python-control's "
         "StateSpace, scipy.signal's dlti), got dict"),
    Case("statespace-as-A", "LQGame", "a state-space model given as A",
         lambda tmp: sl.LQGame(model(), np.ones((2, 1)), **COSTS, horizon=3), DimensionError,
         "A is a state-space model (StateSpaceDiscrete), not an array: build the game with "
         "LQGame.from_statespace(model, ...)"),
    Case("rollouts-table-name", "Rollouts.to_pandas", "a table named 'costs'",
         lambda tmp: sl.Rollouts(cost=np.zeros((2, 2))).to_pandas("costs"), SparseLQGError,
         "what must be 'cost' or 'trajectories', got 'costs'"),
    Case("rollouts-no-trajectory", "Rollouts.to_pandas", "trajectories of rollouts that kept "
         "none", lambda tmp: sl.Rollouts(cost=np.zeros((2, 2))).to_pandas("trajectories"),
         SparseLQGError, "these rollouts kept no trajectory: simulate with keep=('x', 'x_hat', "
         "'u', 'y') or some of them to tabulate them"),
    Case("design-table-name", "EstimatorDesign.to_pandas", "a table named 'usage'",
         lambda tmp: design().to_pandas("usage"), SparseLQGError,
         "what must be 'sensors' or 'agents', got 'usage'"),
]

CLI_CASES: list = []
