"""The exact expected cost of the play that :func:`~sparselqg.simulate` samples, from
the propagated first two moments of the state and every agent's estimation error.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from .. import covariance
from .._checks import first_non_finite
from ..errors import NotFiniteError, SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy
from ..numerics import symmetric_part
from ..observation import Observations
from ..problem import Problem
from .play import Play, validate_play

__all__ = ["expected_cost", "joint_moments"]


def joint_moments(play: Play) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield, for t = 0..T, the mean of :math:`x_t` and the covariance of
    :math:`z_t = (x_t, e^1_t, \\dots, e^N_t)` after the measurement update at t.

    The errors :math:`e^i = x - \\hat x^i` have mean zero. With
    :math:`F_t = A_t - B_t\\Gamma_t` and :math:`G^j_t = B_t E^j \\Gamma_t`,

    .. math::

        x_{t+1} &= F_t x_t + \\textstyle\\sum_j G^j_t e^j_t - B_t\\alpha_t + d_t + w_t
        \\quad\\text{(eq. x_update)},\\\\
        e^{i-}_{t+1} &= F_t e^i_t + \\textstyle\\sum_j G^j_t e^j_t + w_t
        \\quad\\text{(eq. ind_err_prior_update)},\\\\
        e^i_{t+1} &= (I - K^i_{t+1} C^i_{t+1}) e^{i-}_{t+1} - K^i_{t+1} v^i_{t+1}
        \\quad\\text{(eq. ind_err_post_update)},

    the same :math:`w_t` entering every row (convention 1), and initially
    :math:`x_0 - \\bar x = e^{i-}_0` for every i, so the prior covariance of
    :math:`z_0` is :math:`(1 1^\\top) \\otimes \\Sigma^-_x` (convention 2).

    The stacked prediction and Joseph update of :mod:`sparselqg.covariance`
    (``predict_dense``, ``update_dense``) on z would give these moments to round-off
    only: they mirror the upper triangle after each step where this recursion
    averages the two after the update, and form :math:`K V K^\\top` as one
    block-diagonal product; on the formation games the moments differ by up to
    4.4e-16 relative and the expected costs by one unit in the last place, so the
    published numbers keep this recursion (its transition from
    :func:`~sparselqg.covariance.closed_loop_terms`, the same bits).
    """
    T, n, N = play.T, play.n, play.N
    blocks = N + 1
    ones = np.ones((blocks, blocks))
    mean = play.x0_mean.copy()
    cov = covariance.initial_stacked_prior(play.prior_cov, blocks)
    update = np.zeros((T + 1, blocks * n, blocks * n))
    update[:, :n, :n] = np.eye(n)
    noise_cov = np.zeros((T + 1, blocks * n, blocks * n))
    for i in range(N):
        zi = slice((i + 1) * n, (i + 2) * n)
        update[:, zi, zi] = np.eye(n) - play.K[i] @ play.C[i]
        noise_cov[:, zi, zi] = play.K[i] @ play.V[i] @ np.swapaxes(play.K[i], -1, -2)
    for t in range(T + 1):
        cov = update[t] @ cov @ update[t].T + noise_cov[t]    # Joseph form, blockwise
        cov = symmetric_part(cov)
        yield mean, cov
        if t == T:
            return
        F, G = covariance.closed_loop_terms(play.A[t], play.B[t], play.Gamma[t],
                                            play.control_slices)
        # I ⊗ F + 1 ⊗ [0, G^1, ..., G^N]: no player's control reads block 0, the state
        transition = (np.kron(np.eye(blocks), F)
                      + np.kron(np.ones((blocks, 1)), np.hstack([np.zeros((n, n)), G])))
        cov = transition @ cov @ transition.T + np.kron(ones, play.W[t])
        # the drift is deterministic and known to every agent: it moves the mean
        # only, and the estimation errors not at all
        mean = F @ mean - play.B[t] @ play.alpha[t] + play.d[t]


def _joint_moments_structured(play: Play) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """:func:`joint_moments` through the block formulas of
    :mod:`sparselqg.covariance`, :math:`O(T n^3 (N+1)^2)` instead of
    :math:`O(T n^3 (N+1)^3)`: z's transition is :math:`I_{N+1}\\otimes F_t +
    1_{N+1}\\otimes[0, G^1_t, \\dots, G^N_t]`, the stacked prediction's form with a
    first block (the state) that no player's control reads, and its update is
    the Joseph update of N + 1 agents of which the first measures nothing. The
    same moments as the dense recursion, to round-off."""
    T, n = play.T, play.n
    # block 0 is x: no control columns of its own (G^0 = 0) and no sensors (K = 0)
    slices = [slice(0, 0)] + list(play.control_slices)
    nothing = (np.zeros((n, 1)), np.zeros((1, n)), np.eye(1))
    mean = play.x0_mean.copy()
    cov = covariance.initial_stacked_prior(play.prior_cov, len(slices))
    for t in range(T + 1):
        cov = covariance.update_structured(
            cov, [nothing[0]] + [K[t] for K in play.K], [nothing[1]] + [C[t] for C in play.C],
            [nothing[2]] + [V[t] for V in play.V])
        yield mean, cov
        if t == T:
            return
        cov = covariance.predict_structured(cov, play.A[t], play.B[t], play.Gamma[t],
                                            play.W[t], slices)
        mean = (play.A[t] - play.B[t] @ play.Gamma[t]) @ mean - play.B[t] @ play.alpha[t] \
            + play.d[t]


def _control_moments_structured(play: Play, t: int, cov: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """(Cov(u_t), Cov(x_t, u_t)) from z's covariance, with the control map of
    :func:`_control_map` applied block by block (each player's rows read its own
    error block only): :math:`O(m n^2 (N+1)^2)` instead of the dense map's products
    over all of z."""
    n, Gamma = play.n, play.Gamma[t]
    z_u = -cov[:, :n] @ Gamma.T                            # Cov(z, u) = Σ_z Lᵀ
    for j, cj in enumerate(play.control_slices):
        z_u[:, cj] += cov[:, (j + 1) * n:(j + 2) * n] @ Gamma[cj].T
    cov_u = -Gamma @ z_u[:n]
    for j, cj in enumerate(play.control_slices):
        cov_u[cj] += Gamma[cj] @ z_u[(j + 1) * n:(j + 2) * n]
    return cov_u, z_u[:n]


def _control_map(play: Play, t: int) -> np.ndarray:
    """:math:`L` with :math:`u_t = L z_t - \\alpha_t`, i.e.
    :math:`[-\\Gamma_t, E^1\\Gamma_t, \\dots, E^N\\Gamma_t]` (eq. actual_control)."""
    n, m, N = play.n, play.m, play.N
    L = np.zeros((m, (N + 1) * n))
    L[:, :n] = -play.Gamma[t]
    for j, cj in enumerate(play.control_slices):
        L[cj, (j + 1) * n:(j + 2) * n] = play.Gamma[t][cj]
    return L


def expected_cost(game: LQGame | Problem, strategy: NashStrategy,
                  observations: Observations | None = None, design: Any = None,
                  x0_mean: ArrayLike | None = None, prior_cov: ArrayLike | None = None, *,
                  per_step: bool = False,
                  propagation: Literal["auto", "dense", "structured"] = "auto") -> np.ndarray:
    """Each player's exact expected cost of the play that :func:`~sparselqg.simulate` samples.

    From the mean :math:`\\mu_t` of :math:`x_t` and the covariance of
    :math:`z_t = (x_t, e^1_t, \\dots, e^N_t)` (see the propagation below), with
    :math:`u_t = -\\Gamma_t x_t - \\alpha_t + \\sum_j E^j\\Gamma_t e^j_t`
    (eq. actual_control), so :math:`\\mathbb E u_t = -\\Gamma_t\\mu_t - \\alpha_t`,

    .. math::

        \\mathbb E[x^\\top Q x] = \\operatorname{tr}(Q\\,\\Sigma_{xx}) + \\mu^\\top Q \\mu,
        \\qquad
        \\mathbb E[u^\\top R u] = \\operatorname{tr}(R\\, L \\Sigma_z L^\\top)
        + \\bar u^\\top R \\bar u,
        \\qquad
        \\mathbb E[x^\\top S u] = \\operatorname{tr}(S^\\top \\Sigma_{xz} L^\\top)
        + \\mu^\\top S \\bar u,

    summed over t in the game's cost convention. No sampling: exact up to round-off.

    Parameters
    ----------
    game, strategy, observations, design, x0_mean, prior_cov
        As for :func:`~sparselqg.simulate` (a Problem in place of the game gives
        ``observations``, ``x0_mean`` and ``prior_cov``).
    per_step : bool
        Return the ``(N, T+1)`` expected cost of every step (stage costs with
        their constants, the terminal cost last) instead of the ``(N,)`` total.
    propagation : {"auto", "dense", "structured"}
        The formulas of the moments' covariance, as for
        :func:`~sparselqg.design.design_estimator`: ``"dense"`` the stacked
        matrices, ``"structured"`` the block formulas, ``"auto"`` dense up to
        (N+1)n = 128 (``covariance.DENSE_SIZE``), structured above. The same
        numbers to round-off.

    Returns
    -------
    (N,) or (N, T+1) ndarray

    Raises
    ------
    NotFiniteError
        When a moment or a cost overflows, naming it, the player and the step.

    Notes
    -----
    The covariance has :math:`(N+1)n` rows: the dense formulas cost
    :math:`O(T (N+1)^3 n^3)`, instant for a few players; the structured ones
    :math:`O(T (N+1)^2 n^3)`, the cost of the swarm's design.
    """
    if not isinstance(per_step, bool | np.bool_):
        raise SparseLQGError(f"per_step must be True or False, got {per_step!r}")
    if propagation not in covariance.FORMULAS:
        raise SparseLQGError(
            f"propagation must be one of {sorted(covariance.FORMULAS)}, got {propagation!r}")
    play = validate_play(game, strategy, observations, design, x0_mean, prior_cov,
                         who="expected_cost")
    if propagation == "auto":
        propagation = ("dense" if (play.N + 1) * play.n <= covariance.DENSE_SIZE
                       else "structured")
    # every step is checked (_check_moments), so an overflow is an error, not a warning
    with np.errstate(over="ignore", invalid="ignore"):
        costs = _expected_step_costs(play, propagation == "structured")
    total = costs.sum(axis=1)
    _check_moments("the sum over the steps of the expected cost", None, total, "player")
    return costs if per_step else total


def _check_moments(name: str, t: int | None, values: np.ndarray,
                   per: str | None = None) -> None:
    """Raise :class:`NotFiniteError` if ``values`` (one per ``per`` on axis 0) of step
    t (None: of no one step) overflowed."""
    first = first_non_finite(values)
    if first is not None:
        who = f" of {per} {first[0]}" if per else ""
        when = "" if t is None else f" at t={t}"
        raise NotFiniteError(
            f"expected_cost: {name}{who} overflows{when}: the play's numbers exceed the "
            "largest float; the game is unbounded over this horizon or its scales "
            "(x0_mean, prior_cov, W, V, costs) are too large")


def _expected_step_costs(play: Play, structured: bool) -> np.ndarray:
    """The (N, T+1) expected cost of every step (see :func:`expected_cost`), checked."""
    T, n, N = play.T, play.n, play.N
    costs = np.empty((N, T + 1))
    moments = _joint_moments_structured(play) if structured else joint_moments(play)
    for t, (mean, cov) in enumerate(moments):
        _check_moments("the mean of the state", t, mean)
        _check_moments("the covariance of the state and the estimation errors", t, cov)
        cov_x = cov[:n, :n]
        costs[:, t] = (0.5 * (np.einsum("iab,ba->i", play.Q[:, t], cov_x)
                              + np.einsum("a,iab,b->i", mean, play.Q[:, t], mean))
                       + play.q[:, t] @ mean + play.c[:, t])
        if t == T:
            break
        if structured:
            cov_u, cov_xu = _control_moments_structured(play, t, cov)
        else:
            L = _control_map(play, t)
            cov_u = L @ cov @ L.T
            cov_xu = cov[:n] @ L.T
        mean_u = -play.Gamma[t] @ mean - play.alpha[t]
        costs[:, t] += (0.5 * (np.einsum("iab,ba->i", play.R[:, t], cov_u)
                               + np.einsum("a,iab,b->i", mean_u, play.R[:, t], mean_u))
                        + play.r[:, t] @ mean_u
                        + np.einsum("iab,ab->i", play.S[:, t], cov_xu)         # E[x^T S u]
                        + np.einsum("a,iab,b->i", mean, play.S[:, t], mean_u))
        _check_moments("the expected cost", t, costs[:, t], "player")
    _check_moments("the expected cost (with the terminal cost)", T, costs[:, T], "player")
    return costs
