r"""The group lasso (eq. lasso_sparse_estimation) as the paper's second-order cone
program, through cvxpy and Clarabel: the reference against which the tests check
the native solver (:mod:`sparselqg.lasso.native`). cvxpy is imported only here,
on first use.

An interior-point answer is checked like a native one (:func:`check_residual`,
at its own accuracy); one that fails is refined by the globalised native solver
from Clarabel's group norms.
"""

from __future__ import annotations

import threading
import warnings

import numpy as np
from numpy.typing import NDArray

from .._checks import offsets
from .._optional import require
from ..errors import SolverError
from ..gains import group_layout
from .checks import (
    CHECK_TOL,
    CLARABEL_CHECK_TOL,
    CLARABEL_ZERO,
    NATIVE_INSTEAD,
    ROUNDOFF_SHARE,
    Groups,
    check_residual,
)
from .native import solve_globalised

__all__ = ["clarabel_gain", "CLARABEL_TOLERANCES", "CLARABEL_MAX_ITER"]

#: Clarabel tolerances (gap and feasibility), tried in turn while Clarabel stops
#: short of ``optimal`` (at 1e-10 it does on about 1% of random problems). An
#: interior-point method gives K only to about the square root of its duality
#: gap (1e-6 to 1e-5 relative to ‖K*‖ here), so the native solver is the accurate
#: one and Clarabel the independent check.
CLARABEL_TOLERANCES = (1e-10, 1e-9, 1e-8)
CLARABEL_MAX_ITER = 500


class _ClarabelProblem:
    r"""The SOCP for one shape, compiled once (DPP) and reused under a lock.

    The loss enters through its epigraph, :math:`\|KM - S\|_F^2 \le u`, as the
    rotated cone :math:`\|(u - 1, 2\,\mathrm{vec}(KM - S))\| \le u + 1`, and each
    group through :math:`\|K[\rho]\|_F \le s_\rho`: a pure second-order cone
    program, the paper's proposition. Clarabel reaches ``optimal`` on it at the
    tolerances of ``CLARABEL_TOLERANCES`` where the quadratic-objective form of the
    same problem often stops at ``optimal_inaccurate``.
    """

    def __init__(self, n: int, p: int, groups: tuple[int, ...]) -> None:
        cp = require("cvxpy", "solver='clarabel'")

        self.K = cp.Variable((n, p))
        self.M = cp.Parameter((p, p))
        self.S = cp.Parameter((n, p))
        self.lam = cp.Parameter(len(groups), nonneg=True)
        loss = cp.Variable()
        residual = cp.vec(self.K @ self.M - self.S, order="F")
        norms = cp.hstack([cp.norm(self.K[:, sl], "fro") for sl in offsets(groups)])
        self.problem = cp.Problem(
            cp.Minimize(loss + self.lam @ norms),
            [cp.SOC(loss + 1, cp.hstack([loss - 1, 2 * residual]))],
        )
        self.lock = threading.Lock()
        self.solver = cp.CLARABEL

    def solve(self, M: NDArray[np.float64], S: NDArray[np.float64],
              lam: NDArray[np.float64]) -> NDArray[np.float64]:
        with self.lock:
            self.M.value = M
            self.S.value = S
            self.lam.value = lam
            for tol in CLARABEL_TOLERANCES:
                try:
                    with warnings.catch_warnings():
                        # An inaccurate status is handled here: a looser retry, then an error.
                        warnings.simplefilter("ignore", UserWarning)
                        self.problem.solve(
                            solver=self.solver,
                            # from scratch every time: a warm start from the previous
                            # call's problem makes the answer depend on call history
                            warm_start=False,
                            tol_gap_abs=tol,
                            tol_gap_rel=tol,
                            tol_feas=tol,
                            max_iter=CLARABEL_MAX_ITER,
                        )
                except Exception as exc:  # cvxpy wraps solver failures in its own error type
                    raise SolverError(f"Clarabel failed ({_own_words(exc)}); {NATIVE_INSTEAD}") \
                        from None
                if self.problem.status == "optimal":
                    return np.array(self.K.value)
            raise SolverError(
                f"Clarabel returned status {self.problem.status!r}, not 'optimal', at each of its "
                f"tolerances {', '.join(f'{tol:g}' for tol in CLARABEL_TOLERANCES)}; "
                f"{NATIVE_INSTEAD}")


def _own_words(exc: Exception) -> str:
    """cvxpy's error without its advice ("Try another solver, or solve with
    verbose=True"), which names neither the problem nor what this package offers."""
    return str(exc).split(" Try another solver")[0].rstrip(". ") or type(exc).__name__


_CLARABEL_CACHE: dict[tuple[int, int, tuple[int, ...]], _ClarabelProblem] = {}
_CACHE_LOCK = threading.Lock()


def clarabel_gain(M: NDArray[np.float64], S: NDArray[np.float64], K_star: NDArray[np.float64],
                  groups: Groups, lam: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve by Clarabel after scaling the problem to order one.

    With K = κ K̃, M̃ = M/μ, S̃ = S/(κμ) and λ̃ = λ/(κμ²), the objective is
    κ²μ² (‖K̃ M̃ − S̃‖² + Σ λ̃ ‖K̃[ρ]‖): the same minimiser, with K̃ and M̃ of
    unit size, which keeps the interior-point tolerances meaningful.
    """
    n, p = S.shape
    key = (n, p, tuple(groups))
    with _CACHE_LOCK:
        problem = _CLARABEL_CACHE.get(key)
        if problem is None:
            problem = _CLARABEL_CACHE[key] = _ClarabelProblem(n, p, key[2])
    mu = float(np.linalg.norm(M, 2))
    kappa = float(np.linalg.norm(K_star)) or 1.0
    with np.errstate(over="ignore"):
        lam_scale = kappa * np.float64(mu) ** 2
    # a scale beyond the floats (M near 1e308) divided out step by step instead
    lam_scaled = lam / lam_scale if np.isfinite(lam_scale) else lam / kappa / mu / mu
    K_scaled = problem.solve(M / mu, S / (kappa * mu), lam_scaled)
    return _checked_clarabel(kappa * K_scaled, M, S, K_star, groups, lam)


def _checked_clarabel(K: NDArray[np.float64], M: NDArray[np.float64], S: NDArray[np.float64],
                      K_star: NDArray[np.float64], groups: Groups,
                      lam: NDArray[np.float64]) -> NDArray[np.float64]:
    """Clarabel's gain if it passes the check, else the minimiser refined from it.

    An interior-point method never returns exact zeros, so the check reads the
    blocks below ``CLARABEL_ZERO`` of ‖K*‖_F as zero, and allows the accuracy an
    interior-point method has (``CLARABEL_CHECK_TOL``). Where Clarabel misses
    that (a badly scaled or ill-conditioned M: its objective can then be off by
    orders of magnitude), the globalised native solver goes on from Clarabel's
    group norms to an answer that passes the native check, or raises.
    """
    sizes = np.asarray(groups, dtype=np.int64)
    starts, group_of_col = group_layout(sizes)
    norms = np.sqrt(np.add.reduceat(np.einsum("ij,ij->j", K, K), starts))
    zero = norms <= CLARABEL_ZERO * np.linalg.norm(K_star)
    snapped = np.where(zero[group_of_col], 0.0, K)
    # the native check's round-off allowance (30 ε ρ_M), with λ's share loosened
    floor_share = ROUNDOFF_SHARE * CHECK_TOL / CLARABEL_CHECK_TOL
    if check_residual(snapped, M, S, sizes, lam, floor_share) <= CLARABEL_CHECK_TOL:
        return K
    return solve_globalised(M, S, sizes, lam, np.where(zero, 0.0, norms)).K
