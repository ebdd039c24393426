"""The compiled twin of the design loop (:func:`sparselqg.design.run_design`
with the lasso chooser), for agents that share one sensor layout.

One call runs Algorithm 1's steps t = t0..T: the dense prediction
(:func:`~sparselqg._compiled.covariance.predict_dense`), every agent's step
(:func:`~sparselqg._compiled.lasso.lasso_batch`), the decision guard, the reset
rule and the Joseph update
(:func:`~sparselqg._compiled.covariance.update_dense`). It stops at the first
step where some agent's problem is handed back, so that the Python code solves
it (or raises) and calls again from that step, and at a step the caller names:
the Theorem's eigen-solves (:func:`prior_extremes`), which nothing in the loop
reads, then run in a thread beside the steps still to do.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import OPTIONS as _OPTIONS
from . import SOLVED, UNCERTAIN
from .covariance import predict_dense, update_dense
from .lasso import lasso_batch, uncertain_decision
from .linalg import column_groups, eigen_work, extreme_eigenvalues, frobenius


@njit(**_OPTIONS)
def lasso_design(t0, t_stop, Sigma, given, dynamics, sensors, settings, history, step,
                 out):
    """Run the design from step ``t0``, whose prior is ``Sigma``, filling ``out``.

    ``dynamics``, ``sensors``, ``settings``, ``history``, ``step`` and ``out`` are
    the named tuples of :mod:`sparselqg._compiled`. Returns T + 1 when done;
    ``t_stop`` (> t0) when it gets there, with ``Sigma`` that step's prior and the
    step not begun; or the first step t where some agent's ``step.status`` is not
    SOLVED, with ``Sigma`` that step's prior and ``step`` its problems: the
    caller solves them, puts the norms in ``step.lasso_norms``, sets ``given``
    (which applies to step t0 alone) and calls again from t.
    """
    C, V, lam, sizes = sensors.C, sensors.V, sensors.lam, sensors.sizes
    T = C.shape[0] - 1
    k, n = C.shape[1], dynamics.A.shape[1]
    r_th = settings.r_th
    col_group = column_groups(sizes)
    not_given = np.zeros(k, np.bool_)
    own = np.empty((k, n, n))
    K = np.empty(step.K_star.shape)
    for t in range(t0, T + 1):
        if t > t0:                                        # eq. prior_cov_update
            Sigma[:] = predict_dense(Sigma, dynamics.A[t - 1], dynamics.B[t - 1],
                                     dynamics.Gamma[t - 1], dynamics.W[t - 1],
                                     dynamics.control_starts)
            if t == t_stop:
                return t
        for j in range(k):
            own[j] = Sigma[j * n:(j + 1) * n, j * n:(j + 1) * n]
        # K*, the closed forms and the group lasso of every agent
        lasso_batch(own, C[t], V[t], lam[t], sizes, True, settings.tol, settings.max_iter,
                    history, step, given if t == t0 else not_given)
        if np.any(step.status != SOLVED):
            return t
        for j in range(k):
            if uncertain_decision(step.lasso_norms[j], step.star_norms[j], r_th,
                                  step.condition[j]) >= 0:
                step.status[j] = UNCERTAIN
        if np.any(step.status != SOLVED):
            return t
        for j in range(k):
            out.trace_prior[j, t] = np.trace(own[j])
            for r in range(sizes.size):                   # eq. reset_rule, literally
                out.used[t, j, r] = step.lasso_norms[j, r] >= r_th * step.star_norms[j, r]
            for a in range(n):
                for b in range(K.shape[2]):
                    K[j, a, b] = step.K_star[j, a, b] if out.used[t, j, col_group[b]] else 0.0
        if out.prior.shape[0]:
            out.prior[:, t] = own
        if out.stacked_prior.shape[0]:
            out.stacked_prior[t] = Sigma
        if out.K.shape[0]:
            out.K[:, t] = K
        if out.K_star.shape[0]:
            out.K_star[:, t] = step.K_star
        Sigma[:] = update_dense(Sigma, K, C[t], V[t])     # eq. post_cov_update
        if out.stacked_post.shape[0]:
            out.stacked_post[t] = Sigma
        for j in range(k):
            block = Sigma[j * n:(j + 1) * n, j * n:(j + 1) * n]
            out.trace_post[j, t] = np.trace(block)
            out.norm_post[j, t] = frobenius(block)           # np.sum(block * block)'s bits
            if out.post.shape[0]:
                out.post[j, t] = block
    return T + 1


@njit(**_OPTIONS)
def prior_extremes(prior, identity, t_lo, t_hi, extremes):
    """``extremes[t, j]`` = (smallest, largest) eigenvalue of ``prior[j, t]`` for
    t_lo <= t < t_hi where ``identity[t, j]`` (C^j_t = I): the Theorem's
    eigen-solves of :func:`lasso_design`'s steps (numpy's LAPACK:
    :func:`~sparselqg._compiled.linalg.extreme_eigenvalues`)."""
    eigen = eigen_work(prior.shape[2])
    for t in range(t_lo, t_hi):
        for j in range(prior.shape[0]):
            if identity[t, j]:
                extremes[t, j, 0], extremes[t, j, 1] = extreme_eigenvalues(prior[j, t], eigen)
