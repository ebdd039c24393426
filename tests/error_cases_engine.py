"""``engine=`` wherever a compiled twin can be chosen (issue 31, item 3): one
reading of it (:func:`sparselqg._optional.resolve_engine_name`), one message. The
format is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import Case, game, obs, strategy
from sparselqg import covariance, schedules
from sparselqg.design import batch_prior
from sparselqg.errors import SparseLQGError

TWIN_MESSAGE = "engine must be one of ['auto', 'compiled', 'numpy'], got "


def closed_loop():
    """The catalogue's game at t = 0: (Σ, A, B, Γ, W, control slices)."""
    g = game()
    return (np.eye(g.n_states * g.n_players), g.A[0], g.B[0], strategy().Gamma[0], g.W[0],
            g.control_slices)


CASES = [
    Case("nash-engine", "solve_feedback_nash", "engine='jit'",
         lambda tmp: sl.solve_feedback_nash(game(), engine="jit"), SparseLQGError,
         TWIN_MESSAGE + "'jit'"),
    Case("nash-engine-bool", "solve_feedback_nash", "engine=True (the old compiled=True)",
         lambda tmp: sl.solve_feedback_nash(game(), engine=True), SparseLQGError,
         TWIN_MESSAGE + "True"),
    Case("covariance-engine", "covariance.predict_structured", "engine='fast'",
         lambda tmp: covariance.predict_structured(*closed_loop(), engine="fast"),
         SparseLQGError, TWIN_MESSAGE + "'fast'"),
    Case("propagation-engine", "covariance.propagation", "engine='reference'",
         lambda tmp: covariance.propagation("dense", "reference", 4), SparseLQGError,
         TWIN_MESSAGE + "'reference'"),
    Case("batch-prior-engine", "design.batch_prior", "engine='gpu'",
         lambda tmp: batch_prior(np.eye(2)[None], np.eye(2)[None], np.eye(2)[None],
                                 engine="gpu"), SparseLQGError, TWIN_MESSAGE + "'gpu'"),
    Case("lasso-engine", "group_lasso_gain", "engine='fast'",
         lambda tmp: sl.group_lasso_gain(np.eye(2), np.eye(2), np.eye(2), [1, 1], 1.0,
                                         engine="fast"), SparseLQGError,
         TWIN_MESSAGE + "'fast'"),
    Case("schedule-engine", "schedules.schedule_design", "engine='fast'",
         lambda tmp: schedules.schedule_design(game(), strategy(), obs(), np.eye(2),
                                               schedule=schedules.dense(), engine="fast"),
         SparseLQGError,
         "engine must be one of ['auto', 'compiled', 'numpy', 'reference'], got 'fast'"),
]

CLI_CASES: list = []
