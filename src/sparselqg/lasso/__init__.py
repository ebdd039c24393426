r"""The group lasso of the paper (eq. lasso_sparse_estimation) and its solvers.

For one agent at one time step, with prior covariance :math:`\Sigma` (the
paper's :math:`\Sigma^{i-}_t`), observation matrix :math:`C` and noise
covariance :math:`V`, write

.. math::

    M = C \Sigma C^\top + V \succ 0, \qquad S = \Sigma C^\top, \qquad
    K^\star = S M^{-1} \quad \text{(eq. alternating_kalman)}.

The paper's group lasso (eq. lasso_sparse_estimation, no factor 1/2: convention 18) is

.. math::

    \min_K \; f(K) = \|K M - S\|_F^2 + \sum_\rho \lambda_\rho \|K[\rho]\|_F,

where :math:`K[\rho]` are contiguous column blocks, one per sensor. Since
:math:`\|KM - S\|_F^2 = \|(K - K^\star) M\|_F^2` it is strongly convex and has
exactly one minimiser (convention 11). With :math:`H = M^2` and :math:`G = S M =
K^\star H` its gradient is :math:`2(KH - G)`, and :math:`K` is optimal iff for
every group

.. math::

    2(KH - G)[\rho] + \lambda_\rho \frac{K[\rho]}{\|K[\rho]\|_F} = 0
    \quad (K[\rho] \ne 0), \qquad
    \|2(KH - G)[\rho]\|_F \le \lambda_\rho \quad (K[\rho] = 0).

Two solvers give that minimiser: ``"native"`` (:func:`solve_group_lasso`,
Newton's method on one weight per group, compiled first:
:mod:`sparselqg.lasso.native`), and ``"clarabel"``, the paper's second-order
cone program, the reference against which the tests check the native solver
(:mod:`sparselqg.lasso.clarabel`).

Every answer of either solver passes one check, :func:`check_residual`: the
optimality conditions above evaluated at the returned K, each group's violation
relative to :math:`\lambda_\rho` (or to the gradient's round-off where that is
larger), at most 1e-9 (native) or 1e-3 (Clarabel, the accuracy of an
interior-point answer, blocks below 1e-6 ‖K*‖ read as zero). Measured against
λ, not against ‖2G‖, the check sees the gains that an ill-conditioned M or a
λ far below ‖2G‖ leaves loose. An answer that fails is refined by the
globalised solver (from where it stopped, with the tolerance the check needs;
from Clarabel's group norms for a Clarabel answer); one that still fails
raises :class:`~sparselqg.errors.SolverError`. An answer that passes must then
beat simple points in the objective (:mod:`sparselqg.lasso.certify`).

K*, the closed forms and the reset rule (eq. reset_rule), which turns the
continuous gain into a binary sensor decision, are in :mod:`sparselqg.gains`.

The package, by job (each module imports only those above it):

=============  ==============================================================
``checks``     the tolerances, the data of one problem, the KKT check (what the
               compiled twin :mod:`sparselqg._compiled.lasso` imports)
``certify``    the objective test against simple points
``native``     the native solver: the compiled iteration, then the globalised one
``clarabel``   the SOCP through cvxpy and Clarabel
``api``        :func:`group_lasso_gain`, :func:`kkt_residual`, :func:`solve_step`
=============  ==============================================================
"""

from .api import StepResult, group_lasso_gain, kkt_residual, solve_step
from .checks import (
    ACCEPT_TOL,
    CHECK_TOL,
    CLARABEL_CHECK_TOL,
    CLARABEL_ZERO,
    KKT_TOL,
    MAX_ITER,
    OBJECTIVE_RTOL,
    ROUNDOFF_SHARE,
    check_residual,
)
from .native import LassoResult, compiled, solve_globalised, solve_group_lasso

__all__ = [
    "LassoResult",
    "StepResult",
    "group_lasso_gain",
    "solve_group_lasso",
    "solve_globalised",
    "solve_step",
    "kkt_residual",
    "check_residual",
    "compiled",
    "KKT_TOL",
    "ACCEPT_TOL",
    "MAX_ITER",
    "CHECK_TOL",
    "ROUNDOFF_SHARE",
    "CLARABEL_ZERO",
    "CLARABEL_CHECK_TOL",
    "OBJECTIVE_RTOL",
]
