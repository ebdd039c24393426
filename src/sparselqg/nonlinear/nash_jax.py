"""The feedback Nash recursion of :func:`sparselqg.solve_feedback_nash` as a JAX program.

The same equations as :func:`sparselqg.nash._nash_recursion`, term by term (the
coupled Riccati recursion of the feedback Nash equilibrium, the paper's LQ game
with cross weights S and drift d), written as one ``jax.lax.scan`` backward in time
over raw arrays, so that the iterative LQ games can solve their subproblem inside
the same compiled call as the quadraticisation and the line search
(:mod:`sparselqg.nonlinear.ilq`). It does not raise: it says whether every step was
settled (each player's second-order condition :math:`R^i_{ii} + B_i^\\top P^i B_i
\\succ 0` held, the stacked system's exact reciprocal 1-norm condition number was at
least 10·:data:`~sparselqg.nash.RCOND_MIN`, every quantity finite), as the
recursion's numba twin does; where it was not, the caller hands the game to the
Python recursion, which names what failed. tests/test_nonlinear.py checks it
against the Python recursion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..nash import RCOND_MIN
from ._jax import require_jax

__all__ = ["nash_recursion"]


def nash_recursion(A: Any, B: Any, Q: Any, q: Any, R: Any, r: Any, S: Any, d: Any, W: Any,
                   c: Any, bounds: tuple) -> tuple:
    """``(Γ, α, P, p, κ, settled)`` of the LQ game in LQGame's arrays (A (T, n, n),
    B (T, n, m), Q (N, T+1, n, n), q (N, T+1, n), R (N, T, m, m), r (N, T, m),
    S (N, T, n, m), d (T, n), W (T, n, n), c (N, T+1)); ``bounds`` the players'
    control offsets ``(0, m_1, m_1 + m_2, ..., m)``, a static tuple. Traceable."""
    jax, jnp = require_jax()
    n, m = A.shape[1], B.shape[2]
    slices = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    own = np.zeros((m, m))      # each player's own control block
    for ui in slices:
        own[ui, ui] = 1.0

    def swap(M: Any) -> Any:
        return jnp.swapaxes(M, -1, -2)

    def one_step(carry: tuple[Any, Any, Any, Any], inputs: tuple[Any, ...]
                 ) -> tuple[tuple[Any, Any, Any, Any], tuple[Any, Any, Any, Any, Any]]:
        Pn, pn, kn, settled = carry
        At, Bt, dt, Wt, Qt, qt, Rt, rt, St, ct = inputs
        H = jnp.concatenate([Rt[i, ui, :] + Bt[:, ui].T @ Pn[i] @ Bt
                             for i, ui in enumerate(slices)])
        Y = jnp.concatenate([
            jnp.concatenate([Bt[:, ui].T @ Pn[i] @ At + St[i][:, ui].T,
                             (Bt[:, ui].T @ (pn[i] + Pn[i] @ dt) + rt[i, ui])[:, None]], axis=1)
            for i, ui in enumerate(slices)])
        # the second-order conditions at once: a block-diagonal matrix is positive
        # definite where each block is (Cholesky: NaN where not)
        settled &= jnp.all(jnp.isfinite(jnp.linalg.cholesky(H * own)))
        both = jnp.linalg.solve(H, jnp.concatenate([Y, jnp.eye(m)], axis=1))   # one LU
        sol, inverse = both[:, :n + 1], both[:, n + 1:]
        norm_1 = jnp.abs(H).sum(axis=0).max() * jnp.abs(inverse).sum(axis=0).max()
        settled &= 1.0 / norm_1 >= 10.0 * RCOND_MIN
        G, al = sol[:, :n], sol[:, n]
        F = At - Bt @ G                     # closed loop
        beta = -(Bt @ al) + dt              # closed-loop offset
        SG = St @ G                         # u = -Γx - α in x^T S u
        Pt = Qt - SG - swap(SG) + G.T @ Rt @ G + F.T @ Pn @ F
        P = 0.5 * Pt + 0.5 * swap(Pt)
        p = (qt - St @ al + (G.T @ (Rt @ al - rt)[..., None])[..., 0]
             + (F.T @ (pn + Pn @ beta)[..., None])[..., 0])
        kappa = (kn + ct + 0.5 * jnp.einsum("m,imk,k->i", al, Rt, al) - rt @ al
                 + 0.5 * jnp.einsum("a,iab,b->i", beta, Pn, beta) + pn @ beta
                 + 0.5 * jnp.sum(Pn * Wt, axis=(1, 2)))
        settled &= (jnp.all(jnp.isfinite(sol)) & jnp.all(jnp.isfinite(P))
                    & jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(kappa)))
        return (P, p, kappa, settled), (G, al, P, p, kappa)

    def by_time(M: Any) -> Any:
        return jnp.swapaxes(M, 0, 1)
    last = (Q[:, -1], q[:, -1], c[:, -1], jnp.array(True))
    inputs = (A, B, d, W, by_time(Q[:, :-1]), by_time(q[:, :-1]), by_time(R), by_time(r),
              by_time(S), by_time(c[:, :-1]))
    (_, _, _, settled), (Gamma, alpha, P, p, kappa) = jax.lax.scan(one_step, last, inputs,
                                                                    reverse=True)
    P = jnp.concatenate([by_time(P), Q[:, -1:]], axis=1)
    p = jnp.concatenate([by_time(p), q[:, -1:]], axis=1)
    kappa = jnp.concatenate([by_time(kappa), c[:, -1:]], axis=1)
    return Gamma, alpha, P, p, kappa, settled
