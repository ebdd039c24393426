"""The group lasso of eq. lasso_sparse_estimation solved exactly, in extended precision.

An independent reference for the ill-conditioned problems of tests/test_conditioning.py:
nothing here comes from the package. The data (Σ, C, V, λ, all float64) are taken
as exact numbers and

    f(K) = ‖K M − S‖_F² + Σ_ρ λ_ρ ‖K[ρ]‖_F,   M = CΣCᵀ + V,  S = ΣCᵀ,

is minimised with mpmath at ``PREC`` bits by enumerating supports: on a support A
(the groups allowed to be nonzero) f is smooth and strictly convex where every
block of A is nonzero, so damped Newton on K itself reaches its minimiser; the
minimiser of f is the one whose blocks are all nonzero and whose zero groups
satisfy ‖2(KM − S)M[:, ρ]‖_F ≤ λ_ρ (f is strongly convex, so exactly one
support passes). At 256 bits a condition number of 1e16 for M (1e32 for the
Hessian) leaves about 45 correct digits.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mpmath as mp
import numpy as np

PREC = 192
_NEWTON_STEPS = 200


@dataclass(frozen=True)
class ExactSolution:
    K: mp.matrix            # the minimiser
    K_star: mp.matrix       # S M⁻¹
    objective: mp.mpf
    norms: list             # ‖K[ρ]‖_F, as floats
    star_norms: list        # ‖K*[ρ]‖_F, as floats

    def used(self, r_th):
        """Eq. reset_rule's decisions, ‖K[ρ]‖ ≥ r_th ‖K*[ρ]‖."""
        return np.array([a >= r_th * b for a, b in zip(self.norms, self.star_norms,
                                                       strict=True)])


def _mat(a):
    return mp.matrix([[mp.mpf(float(x)) for x in row] for row in np.atleast_2d(a)])


def _columns(groups):
    edges = np.concatenate([[0], np.cumsum(groups)]).astype(int)
    return [list(range(a, b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _frob(X):
    return mp.sqrt(mp.fsum(x * x for x in X))


def objective(K, M, S, groups, lam):
    """f(K) in extended precision (K an mp.matrix or a float array)."""
    K = K if isinstance(K, mp.matrix) else _mat(K)
    R = K * M - S
    fit = mp.fsum(x * x for x in R)
    return fit + mp.fsum(mp.mpf(float(lam[r])) * _frob(_block(K, cols))
                         for r, cols in enumerate(_columns(groups)))


def _block(K, cols):
    return [K[a, c] for a in range(K.rows) for c in cols]


def _restricted_minimiser(M, S, groups, lam, support):
    """Newton on f restricted to the support's columns; None if some block of the
    support goes to zero (the restricted minimiser is not smooth there)."""
    cols_of = _columns(groups)
    cols = [c for r in support for c in cols_of[r]]
    n, q = S.rows, len(cols)
    MA = mp.matrix(q, M.cols)
    for i, c in enumerate(cols):
        for j in range(M.cols):
            MA[i, j] = M[c, j]
    gram = MA * MA.T                                       # (q, q)
    target = S * MA.T                                      # (n, q)
    K = target * mp.inverse(gram)                          # unpenalised start
    local = {r: [cols.index(c) for c in cols_of[r]] for r in support}

    def index(a, i):                                       # vec(K), row-major
        return a * q + i

    def value(K):
        R = K * MA - S
        return mp.fsum(x * x for x in R) + mp.fsum(
            mp.mpf(float(lam[r])) * _frob([K[a, i] for a in range(n) for i in local[r]])
            for r in support)

    f = value(K)
    for _ in range(_NEWTON_STEPS):
        grad = 2 * (K * gram - target)
        hess = mp.zeros(n * q, n * q)
        for a in range(n):
            for i in range(q):
                for j in range(q):
                    hess[index(a, i), index(a, j)] = 2 * gram[i, j]
        for r in support:
            lr = mp.mpf(float(lam[r]))
            idx = [index(a, i) for a in range(n) for i in local[r]]
            k = [K[a, i] for a in range(n) for i in local[r]]
            norm = _frob(k)
            if norm == 0:
                return None
            for u, iu in enumerate(idx):
                grad[iu // q, iu % q] += lr * k[u] / norm
                for v, iv in enumerate(idx):
                    hess[iu, iv] += lr * ((1 if u == v else 0) / norm - k[u] * k[v] / norm**3)
        g = mp.matrix([grad[m // q, m % q] for m in range(n * q)])
        step = mp.lu_solve(hess, g)
        decrement = mp.fdot(g, step)              # the Newton decrement, squared
        if decrement <= mp.mpf(2) ** (-PREC + 40) * (1 + abs(f)):
            return K
        alpha = mp.mpf(1)
        while True:
            trial = K.copy()
            for m in range(n * q):
                trial[m // q, m % q] -= alpha * step[m]
            f_trial = value(trial)
            if f_trial <= f - mp.mpf("1e-4") * alpha * mp.fdot(g, step) or alpha < 1e-30:
                break
            alpha /= 2
        if alpha < 1e-30:
            return None       # no decrease: a block collapsing onto zero
        K, f = trial, f_trial
        if any(_frob([K[a, i] for a in range(n) for i in local[r]]) < mp.mpf(10) ** -60
               * (1 + _frob(target)) for r in support):
            return None
    return None


def _candidates(n_groups, hints):
    """The hinted supports first (a guess costs time, never correctness: each
    candidate is verified), then every nonempty support, largest first."""
    seen = []
    for hint in hints:
        support = tuple(int(r) for r in np.flatnonzero(hint))
        if support and support not in seen:
            seen.append(support)
    for size in range(n_groups, 0, -1):
        seen += [s for s in itertools.combinations(range(n_groups), size) if s not in seen]
    return seen


def solve_exact(Sigma, C, V, groups, lam, hints=()) -> ExactSolution:
    """The minimiser of f for float64 data taken as exact (see the module docstring).

    ``hints``: boolean masks of supports to try first (e.g. the groups some solver
    found nonzero); the answer does not depend on them, only the time it takes.
    """
    with mp.workprec(PREC):
        Sig, Cm, Vm = _mat(Sigma), _mat(C), _mat(V)
        S = Sig * Cm.T
        M = Cm * S + Vm
        n, p = S.rows, S.cols
        lam = np.broadcast_to(np.asarray(lam, dtype=float), (len(groups),))
        cols_of = _columns(groups)
        K_star = S * mp.inverse(M)
        G = S * M
        found = None
        if all(2 * _frob(_block(G, cols)) <= lam[r] for r, cols in enumerate(cols_of)):
            found = mp.zeros(n, p)
        for support in _candidates(len(groups), hints):
            if found is not None:
                break
            KA = _restricted_minimiser(M, S, groups, lam, support)
            if KA is None:
                continue
            K = mp.zeros(n, p)
            cols = [c for r in support for c in cols_of[r]]
            for a in range(n):
                for i, c in enumerate(cols):
                    K[a, c] = KA[a, i]
            grad = 2 * ((K * M - S) * M)
            if all(_frob(_block(grad, cols_of[r])) <= lam[r]
                   for r in range(len(groups)) if r not in support):
                found = K
        assert found is not None, "no support satisfies the optimality conditions"
        return ExactSolution(
            found, K_star, objective(found, M, S, groups, lam),
            [float(_frob(_block(found, cols))) for cols in cols_of],
            [float(_frob(_block(K_star, cols))) for cols in cols_of])


def exact_objective(K, Sigma, C, V, groups, lam):
    """f(K) of a float64 gain under the exact data."""
    with mp.workprec(PREC):
        Sig, Cm, Vm = _mat(Sigma), _mat(C), _mat(V)
        S = Sig * Cm.T
        M = Cm * S + Vm
        lam = np.broadcast_to(np.asarray(lam, dtype=float), (len(groups),))
        return objective(_mat(K), M, S, groups, lam)
