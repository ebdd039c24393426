"""Group lassos that double precision cannot decide (issue 12, item 5): a step whose
innovation covariance M = CΣCᵀ + V is so ill conditioned (two identical sensors,
V = 1e-7 I, under a prior of 1e8 I: condition number about 2e15) that round-off
decides which side of the reset threshold a sensor falls; refused with the agent
and the step, never answered. The format is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from conftest import rank_deficient_step
from error_cases import CUSTOM, Case, CliCase, T, design, obs, write
from sparselqg.errors import NotFiniteError, SolverError

ROUND_OFF = ("agent 0 at t=0: M = C Sigma C^T + V has a condition number up to {≈1.9e+15}, so "
             "round-off decides whether sensor 0's gain block reaches r_th |K*[rho]| "
             "(eq. reset_rule); the design cannot be computed reliably in double precision "
             "(a larger V or a smaller prior_cov helps)")


NOT_MINIMISER = ("the group-lasso answer is not the minimiser (objective {}, another point "
                 "reaches {}): M = C Sigma C^T + V has condition number {}, too ill "
                 "conditioned for double precision (a larger V or a smaller Sigma_prior helps)")


M_OVERFLOWS = ("the group lasso's optimality conditions overflow: M = C Sigma C^T + V overflows; "
               "the prior error covariance is too large for double precision")


TIE = ("agent 0 at t=0: sensor 0's gain block lies on its reset threshold r_th |K*[rho]| "
       "(eq. reset_rule) to within round-off (M = C Sigma C^T + V has a condition number of "
       "only 2.0e+00), so round-off decides whether the sensor is used; a slightly different "
       "r_th or lambda decides it")


def twin_sensors() -> sl.Observations:
    """Agent 0 measures state 0 twice, with V = 1e-7 I; agent 1 both states."""
    C = np.array([[1.0, 0.0], [1.0, 0.0]])
    return sl.Observations(C=[C, np.eye(2)], V=[1e-7 * np.eye(2), np.eye(2)],
                           groups=[[1, 1]] * 2, horizon=T)


TWIN_FILE = (CUSTOM
             .replace("C = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
                      "C = [[[1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]]")
             .replace("V = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
                      "V = [[[1e-7, 0.0], [0.0, 1e-7]], [[1.0, 0.0], [0.0, 1.0]]]")
             .replace("cov = [[1.0, 0.0], [0.0, 1.0]]", "cov = [[1e8, 0.0], [0.0, 1e8]]")
             + '[regularization]\nkind = "constant"\nvalue = 1.0\n[simulation]\nrollouts = 2\n')

CASES = [
    Case("numerics-round-off-decision", "design_estimator",
         "two identical sensors with V = 1e-7 I under prior_cov = 1e8 I (cond(M) ≈ 2e15)",
         lambda tmp: design(observations=twin_sensors(), prior_cov=1e8 * np.eye(2)),
         SolverError, ROUND_OFF),
    Case("numerics-round-off-decision-clarabel", "design_estimator",
         "the same with solver='clarabel'",
         lambda tmp: design(observations=twin_sensors(), prior_cov=1e8 * np.eye(2),
                            solver="clarabel"),
         SolverError, "agent 0 at t=0: " + NOT_MINIMISER.format("{≈3.79}", "{≈1}", "{≈1.9e+15}"),
         ROUND_OFF),
    Case("numerics-kkt-not-minimiser", "group_lasso_gain",
         "Σ = 1e8 I, V = 1e-2 I, C of rank 3 with singular values 1 to 1e-5 "
         "(cond(M) = 1e10), λ = 1e-5: the native answer meets the KKT check 1e4 times "
         "above the minimum",
         lambda tmp: sl.group_lasso_gain(*rank_deficient_step(1e-5)),
         SolverError, NOT_MINIMISER.format("{≈6.25e+03}", "{≈0.726}", "1.0e+10")),
    Case("numerics-kkt-not-minimiser-clarabel", "group_lasso_gain",
         "the same with solver='clarabel'",
         lambda tmp: sl.group_lasso_gain(*rank_deficient_step(1e-5), solver="clarabel"),
         SolverError, NOT_MINIMISER.format("{≈6.19e+03}", "{≈0.726}", "1.0e+10")),
]

CASES += [
    Case("numerics-overflow-innovation-clarabel", "design_estimator",
         "C = 1e200 I with solver='clarabel' (was a numpy overflow warning)",
         lambda tmp: design(observations=obs(C=[1e200 * np.eye(2)] * 2), solver="clarabel"),
         NotFiniteError, "agent 0 at t=0: " + M_OVERFLOWS),
    Case("numerics-tie-native", "design_estimator",
         "V = 1e-77 I, C = I, prior_cov = I, λ = 1: every gain block lies exactly on "
         "r_th ‖K*[ρ]‖ (‖K[ρ]‖ = 1 − λ/2 = 0.5)",
         lambda tmp: design(observations=obs(V=[1e-77 * np.eye(2)] * 2)),
         SolverError, TIE),
    Case("numerics-tie-clarabel", "design_estimator",
         "the same with solver='clarabel' (its answer near the threshold settled by the "
         "native solver; was a decision taken at Clarabel's accuracy)",
         lambda tmp: design(observations=obs(V=[1e-77 * np.eye(2)] * 2), solver="clarabel"),
         SolverError, TIE),
    Case("numerics-overflow-group-lasso", "group_lasso_gain",
         "C_i = 1e200 I: M = C Σ Cᵀ + V overflows (was a numpy overflow warning)",
         lambda tmp: sl.group_lasso_gain(np.eye(2), 1e200 * np.eye(2), np.eye(2), [1, 1], 1.0),
         NotFiniteError, M_OVERFLOWS),
]

CLI_CASES = [
    CliCase("cli-numerics-round-off-decision",
            "run two identical sensors with V = 1e-7 I under a prior of 1e8 I",
            ("run", "twin.toml", "--out", "out", "--quiet"),
            "sparselqg: error: " + ROUND_OFF,
            write("twin.toml", TWIN_FILE)),
]
