"""The iterated update of a nonlinear agent's filter: Gauss–Newton on its read.

Where an agent reads a sensor that its design found nonlinear over its spread, one
gain step from the prior, :math:`\\hat x_0 = \\hat x^- + K_t\\nu`, leaves the estimate
where the sensor's linearisation about the prior put it, which at a wide prior and a
precise read (a bearing to a robot a few of its spreads away) is far from the
posterior. The iterated extended Kalman filter's step (Bell and Cathey, "The iterated
Kalman filter update as a Gauss-Newton method", IEEE TAC 38(2), 1993) relinearises
the read sensors about the last iterate,

.. math::

    H_k = \\frac{\\partial h_S}{\\partial x}(\\hat x_k),\\qquad
    \\hat x_{k+1} = \\hat x^- + \\Sigma^- H_k^\\top (H_k \\Sigma^- H_k^\\top + N_S)^{-1}
    \\big[y_S - h_S(\\hat x_k) - H_k(\\hat x^- - \\hat x_k)\\big],

which is Gauss–Newton on the posterior's mode. :math:`\\Sigma^-` is the design's
prior covariance of the agent at the step and :math:`N = V + \\Omega` the design's
noise of its reads (the statistical linearisation's, residual included); S the
scheduled rows. Its fixed point's gain is the optimal one for the sensors read, so
the design that predicts it refits its gains on the group lasso's support
(:func:`sparselqg.nonlinear.estimation.design_about_nominal`,
``linearization="iterated"``). With linear sensors the step changes nothing, so it
runs only at the steps where a nonlinear sensor is scheduled.

One function, :func:`gauss_newton`, for numpy (the step-by-step engine and the
deployed estimator) and jax.numpy (the fused Monte Carlo), on a batch of rollouts
with the scheduled rows as a mask (a fixed shape for a compiled program).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["IteratedUpdate", "gauss_newton", "cholesky_solve", "traced_refinement",
           "ITERATIONS"]

#: The Gauss–Newton steps after the design's gain step. On the formation at three times
#: its noise, one leaves 0.6-1.2 % of the rollouts outlying, two 0.07-0.3 %, three the
#: same as two (BENCHMARKS.md, issue 30, third pass).
ITERATIONS = 2


@dataclass(frozen=True)
class IteratedUpdate:
    """What an agent's iterated update reads from its design (:func:`gauss_newton`)."""

    prior_cov: NDArray        # (T+1, n, n) the design's Σ^{i-}_t
    noise: NDArray            # (T+1, p, p) the design's V^i + Ω^i_t
    steps: NDArray            # (T+1,) bool: a nonlinear sensor is scheduled at t
    iterations: int = ITERATIONS


def gauss_newton(prior: Any, x: Any, y: Any, mask: Any, prior_cov: Any, noise: Any,
                 residual: Callable[[Any, Any], Any], jacobian: Callable[[Any], Any],
                 iterations: int, xp: ModuleType = np) -> Any:
    """The iterated update (module docstring) of a batch: ``prior`` and the first
    iterate ``x`` ``(R, n)``, the reads ``y`` ``(R, p)`` of which the rows in ``mask``
    ``(p,)`` are scheduled, Σ⁻ ``(n, n)`` and N ``(p, p)``; ``residual(y, x) -> (R, p)``
    is :math:`y - h(x)` (angle rows wrapped), ``jacobian(x) -> (R, p, n)``. An
    unscheduled row reads nothing: its Jacobian row and residual are zero and its
    noise one, apart from the others."""
    keep = mask[:, None] & mask[None, :]
    noise = xp.where(keep, noise, 0.0) + xp.diag(xp.where(mask, 0.0, 1.0))
    for _ in range(iterations):
        H = xp.where(mask[:, None], jacobian(x), 0.0)                     # (R, p, n)
        r = xp.where(mask, residual(y, x), 0.0) + xp.einsum("rpn,rn->rp", H, x - prior)
        gain_left = prior_cov @ xp.swapaxes(H, -1, -2)                      # (R, n, p)
        x = prior + xp.einsum("rnp,rp->rn", gain_left, cholesky_solve(H @ gain_left + noise, r, xp))
    return x


def cholesky_solve(S: Any, r: Any, xp: ModuleType = np) -> Any:
    """:math:`S^{-1} r` for a batch of symmetric positive definite ``S`` ``(R, p, p)`` and
    ``r`` ``(R, p)``, by a Cholesky factorisation written out entry by entry (p is a
    handful of sensor rows): elementwise operations only, so that the fused Monte
    Carlo's compiled program holds no LAPACK call (one inside its scan, with the chunks
    in flight at once, stalled the program on this machine's CPU)."""
    p = S.shape[-1]
    L: list[list[Any]] = [[None] * p for _ in range(p)]
    for j in range(p):
        L[j][j] = xp.sqrt(S[..., j, j] - sum(L[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, p):
            L[i][j] = (S[..., i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    z: list[Any] = []
    for i in range(p):                                          # L z = r
        z.append((r[..., i] - sum(L[i][k] * z[k] for k in range(i))) / L[i][i])
    x: list[Any] = [None] * p
    for i in reversed(range(p)):                                # Lᵀ x = z
        x[i] = (z[i] - sum(L[k][i] * x[k] for k in range(i + 1, p))) / L[i][i]
    return xp.stack(x, axis=-1)


def traced_refinement(update: IteratedUpdate, h: Callable[[Any, Any], Any],
                      residual: Callable[[Any, Any, Any], Any], masks: Any,
                      start: int) -> Callable[[Any, Any, Any, Any], Any]:
    """The fused Monte Carlo's twin of
    :meth:`~sparselqg.nonlinear.closed_loop.NonlinearModel.refine`: ``(t, y, prior,
    x_hat) -> posterior`` on a batch, traceable with t traced; ``h(x, t)`` and
    ``residual(y, x, t)`` the agent's stacked sensors and innovation of one state,
    ``masks`` (T+1, p) its scheduled rows. The iterations run only at the steps where
    a nonlinear sensor is read (a branch of the compiled program)."""
    from ._jax import require_jax

    jax, jnp = require_jax()
    prior_cov, noise, steps = (jnp.asarray(a) for a in (update.prior_cov, update.noise,
                                                       update.steps))
    jacobian = jax.vmap(jax.jacfwd(h), in_axes=(0, None))
    batched = jax.vmap(residual, in_axes=(0, 0, None))

    def iterate(t: Any, y: Any, prior: Any, x_hat: Any) -> Any:
        return gauss_newton(prior, x_hat, y, masks[t], prior_cov[t], noise[t],
                            lambda y, x: batched(y, x, start + t),
                            lambda x: jacobian(x, start + t), update.iterations, jnp)

    def refine(t: Any, y: Any, prior: Any, x_hat: Any) -> Any:
        return jax.lax.cond(steps[t], iterate, lambda t, y, prior, x_hat: x_hat,
                            t, y, prior, x_hat)
    return refine
