"""Overflowing moments, an M that is not positive definite in double precision, and
Clarabel's failures, each naming the agent and the step (issue 28, items 5 and 10).
The format is that of ``error_cases.py``."""

from __future__ import annotations

import contextlib
from unittest import mock

import numpy as np

from error_cases import Case, clarabel_reports, design, obs
from sparselqg.errors import NotFiniteError, NotPositiveDefiniteError, SolverError


def twin_sensors(engine: str):
    """Two sensors reading the same state with V = 1e-9 I under prior_cov = 1e8 I:
    V is positive definite, but 1e8 + 1e-9 is 1e8 in double precision, so M = C Σ Cᵀ
    + V is singular to the last bit."""
    def call(tmp):
        return design(observations=obs(C=[np.array([[1.0, 0.0], [1.0, 0.0]])] * 2,
                                       V=[1e-9 * np.eye(2)] * 2),
                      prior_cov=1e8 * np.eye(2), engine=engine)
    return call


@contextlib.contextmanager
def clarabel_raises():
    """Every Clarabel solve raises cvxpy's own error, with cvxpy's advice."""
    import cvxpy

    def fail(self, **kwargs):
        raise cvxpy.error.SolverError("Solver 'CLARABEL' failed. Try another solver, or "
                                      "solve with verbose=True for more information.")

    with mock.patch.object(cvxpy.Problem, "solve", fail):
        yield


def in_clarabel(context, **kw):
    def call(tmp):
        with context:
            return design(solver="clarabel", **kw)
    return call


def rollouts_of(cost, statistic):
    from sparselqg.simulate import Rollouts

    return lambda tmp: getattr(Rollouts(cost=np.array(cost)), statistic)


def summary_holding_inf(tmp):
    from sparselqg.studies.metrics import to_builtin

    return to_builtin({"cases": {"adaptive": {"std_cost": np.array([1.0, np.inf])}}})


NOT_DEFINITE = ("agent 0 at t=0: M = C Sigma C^T + V is not positive definite in double "
                "precision (its Cholesky factorisation fails: V is too small beside C Sigma "
                "C^T); a larger V or a smaller prior_cov helps")
NATIVE_INSTEAD = "solver='native' solves the same problem exactly"

CASES = [
    Case("round3-M-not-definite", "design_estimator",
         "two sensors of one state, V = 1e-9 I, prior_cov = 1e8 I: M singular in double "
         "precision (was: 'C Σ Cᵀ + V is not positive definite', no agent, no step)",
         twin_sensors("compiled"), NotPositiveDefiniteError, NOT_DEFINITE),
    Case("round3-M-not-definite-numpy", "design_estimator", "the same with engine='numpy'",
         twin_sensors("numpy"), NotPositiveDefiniteError, NOT_DEFINITE),
    Case("round3-M-not-definite-reference", "design_estimator",
         "the same with engine='reference'", twin_sensors("reference"),
         NotPositiveDefiniteError,
         "agent 0 at t=0: M = C_i Sigma_prior_i C_i^T + V_i is not positive definite in double "
         "precision (its Cholesky factorisation fails: V_i is too small beside C_i "
         "Sigma_prior_i C_i^T); a larger V_i or a smaller Sigma_prior_i helps"),
    Case("round3-clarabel-raises", "design_estimator",
         "cvxpy raises its own SolverError inside the design (was: cvxpy's 'Try another "
         "solver, or solve with verbose=True')", in_clarabel(clarabel_raises()), SolverError,
         f"agent 0 at t=0: Clarabel failed (Solver 'CLARABEL' failed); {NATIVE_INSTEAD}"),
    Case("round3-clarabel-status-reference", "design_estimator",
         "Clarabel reports infeasible inside engine='reference' (was: no agent, no step)",
         in_clarabel(clarabel_reports("infeasible"), engine="reference"), SolverError,
         "agent 0 at t=0: Clarabel returned status 'infeasible', not 'optimal', at each of its "
         f"tolerances 1e-10, 1e-09, 1e-08; {NATIVE_INSTEAD}"),
    Case("round3-mean-not-finite", "Rollouts.mean_cost", "a rollout's cost is inf",
         rollouts_of([[np.inf], [1.0]], "mean_cost"), NotFiniteError,
         "mean_cost: player 0's realised costs hold NaN or inf"),
    Case("round3-std-beyond-floats", "Rollouts.std_cost",
         "costs -1.7e308 and 1.7e308: their spread, 2.4e308, is no float (was: inf and a "
         "numpy RuntimeWarning)",
         rollouts_of([[-1.7e308], [1.7e308]], "std_cost"), NotFiniteError,
         "std_cost of player 0 exceeds the largest float (about 1.8e308): its realised costs "
         "spread too far for double precision"),
    Case("round3-json-inf", "summary.json", "a result that is inf (was: 'Out of range float "
         "values are not JSON compliant', exit 1)", summary_holding_inf, NotFiniteError,
         "cases.adaptive.std_cost[1] is inf: it overflows double precision (the inputs' scale "
         "is too large)"),
]

CLI_CASES: list = []
