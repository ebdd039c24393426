"""The compiled twin of the feedback Nash recursion (``sparselqg.nash._nash_recursion``;
the paper's Section II-C, Başar & Olsder Cor. 6.1 with linear terms): the same
equations term by term, about 20 times faster on the small games of the iterative
LQ solver (:mod:`sparselqg.nonlinear.ilq`), which calls it at every iteration.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import OPTIONS as _OPTIONS


@njit(**_OPTIONS)
def recursion(A, B, Q, q, R, r, S, d, W, c, bounds, rcond_min):
    """The feedback Nash recursion (the equations of
    :func:`sparselqg.nash._nash_recursion`, term by term): ``(Γ, α, P, p, κ, settled)``,
    ``settled`` False where it stopped: a second-order condition fails, a step's exact
    reciprocal 1-norm condition number is below ``rcond_min``, or a quantity is not
    finite (:func:`sparselqg.nash._compiled_recursion` then hands the game to the
    Python recursion, which raises the error that says why)."""
    T, n, m = B.shape[0], B.shape[1], B.shape[2]
    N = Q.shape[0]
    Gamma, alpha = np.zeros((T, m, n)), np.zeros((T, m))
    P, p, kappa = np.zeros((N, T + 1, n, n)), np.zeros((N, T + 1, n)), np.zeros((N, T + 1))
    P[:, T], p[:, T], kappa[:, T] = Q[:, T], q[:, T], c[:, T]
    for t in range(T - 1, -1, -1):
        At, Bt, dt = A[t], B[t], d[t]
        H, Y = np.empty((m, m)), np.empty((m, n + 1))
        for i in range(N):
            a, b = bounds[i], bounds[i + 1]
            Bi_T = np.ascontiguousarray(Bt[:, a:b].T)
            Bi_P = Bi_T @ P[i, t + 1]
            H[a:b] = R[i, t, a:b, :] + Bi_P @ Bt
            Y[a:b, :n] = Bi_P @ At + np.ascontiguousarray(S[i, t][:, a:b].T)
            Y[a:b, n] = Bi_T @ (p[i, t + 1] + P[i, t + 1] @ dt) + r[i, t, a:b]
        if not (np.isfinite(H).all() and np.isfinite(Y).all()):
            return Gamma, alpha, P, p, kappa, False
        for i in range(N):       # the second-order conditions: Cholesky of the upper
            a, k = bounds[i], bounds[i + 1] - bounds[i]   # triangle, as LAPACK's dpotrf
            U = np.zeros((k, k))
            for j in range(k):
                pivot = H[a + j, a + j] - np.sum(U[:j, j] ** 2)
                if not pivot > 0.0:
                    return Gamma, alpha, P, p, kappa, False
                U[j, j] = np.sqrt(pivot)
                for col in range(j + 1, k):
                    U[j, col] = (H[a + j, a + col] - np.sum(U[:j, j] * U[:j, col])) / U[j, j]
        norm_1 = np.abs(H).sum(axis=0).max()
        inverse_norm_1 = np.abs(np.linalg.inv(H)).sum(axis=0).max()
        if not 1.0 / (norm_1 * inverse_norm_1) >= rcond_min:
            return Gamma, alpha, P, p, kappa, False
        sol = np.linalg.solve(H, Y)
        G, al = np.ascontiguousarray(sol[:, :n]), np.ascontiguousarray(sol[:, n])
        Gamma[t], alpha[t] = G, al
        F = At - Bt @ G                  # closed loop
        beta = -(Bt @ al) + dt           # closed-loop offset
        for i in range(N):
            Ri, ri, Pn, pn = R[i, t], r[i, t], P[i, t + 1], p[i, t + 1]
            SG = S[i, t] @ G             # u = -Γx - α in x^T S u
            Pt = Q[i, t] - SG - SG.T + G.T @ Ri @ G + F.T @ Pn @ F
            P[i, t] = 0.5 * Pt + 0.5 * Pt.T
            p[i, t] = (q[i, t] - S[i, t] @ al + G.T @ (Ri @ al - ri)
                       + F.T @ (pn + Pn @ beta))
            kappa[i, t] = (kappa[i, t + 1] + c[i, t] + 0.5 * (al @ (Ri @ al)) - ri @ al
                           + 0.5 * (beta @ (Pn @ beta)) + pn @ beta + 0.5 * np.sum(Pn * W[t]))
            if not (np.isfinite(P[i, t]).all() and np.isfinite(p[i, t]).all()
                    and np.isfinite(kappa[i, t])):
                return Gamma, alpha, P, p, kappa, False
    return Gamma, alpha, P, p, kappa, True
