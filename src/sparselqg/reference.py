"""Algorithm 1 of the paper, literally: the reference every fast path is tested against.

The paper's matrices are built as printed, one step at a time, with nothing
batched, compiled or exploited: the stacked error covariance of all N agents is
a dense (nN, nN) matrix, propagated by eq. prior_cov_update and updated by the
Joseph form of eq. post_cov_update, and every agent picks its gain by its own
calls of the public group-lasso functions. :func:`design` is what
:func:`sparselqg.design_estimator` computes, :func:`rollout` one game that
:func:`sparselqg.simulate` plays, both at the cost of clarity only; every agent's
step of the rollout is the online estimator's rule,
:func:`sparselqg.online.filter_step`.

Time steps run t = 0..T (the paper's t = 1..T+1). The inputs are trusted: use
the checked public functions for data from outside.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .design.inputs import naming  # the design loop's wording of an agent's error
from .design.result import EstimatorDesign
from .gains import optimal_gain, reset_rule
from .game import LQGame
from .lasso import group_lasso_gain
from .nash import NashStrategy
from .numerics import symmetric_part
from .observation import Observations
from .online import LinearModel, filter_step
from .regularization import describe, schedule
from .theory import reset_guarantee_bound

__all__ = ["design", "rollout", "stacked_dynamics", "stacked_prior", "joseph_update",
           "agent_step", "AgentStep"]


class AgentStep(NamedTuple):
    """What one agent decides at one step."""

    K: np.ndarray          # (n, p_i) the gain after eq. reset_rule
    K_star: np.ndarray     # (n, p_i) the optimal gain of eq. alternating_kalman
    used: np.ndarray       # (P_i,) bool: the reset branch was taken
    bound: float           # the theorem's bound (NaN where C^i_t is not I, convention 12)


def selector(m: int, cu: slice) -> np.ndarray:
    """:math:`E^j`: the (m, m) diagonal selection of player j's control entries."""
    E = np.zeros((m, m))
    E[cu, cu] = np.eye(cu.stop - cu.start)
    return E


def stacked_dynamics(game: LQGame, strategy: NashStrategy, t: int) -> np.ndarray:
    """:math:`\\mathcal A_t + \\mathcal B_t = I_N \\otimes F + 1_N \\otimes [G^1 \\dots G^N]`
    with :math:`F = A_t - B_t\\Gamma_t` and :math:`G^j = B_t E^j \\Gamma_t`
    (eq. ind_err_prior_update, stacked)."""
    A, B, Gamma, N = game.A[t], game.B[t], strategy.Gamma[t], game.n_players
    F = A - B @ Gamma
    G = np.hstack([B @ selector(game.n_controls, cu) @ Gamma for cu in game.control_slices])
    return np.kron(np.eye(N), F) + np.kron(np.ones((N, 1)), G)


def stacked_prior(Sigma_post: np.ndarray, game: LQGame, strategy: NashStrategy,
                  t: int) -> np.ndarray:
    """Eq. prior_cov_update from step t to t+1, the same w_t in every agent's error
    (convention 1): :math:`(\\mathcal A+\\mathcal B)\\Sigma_t(\\mathcal A+\\mathcal B)^\\top
    + (1_N 1_N^\\top)\\otimes W_t`. The game's drift d_t is deterministic and in every
    agent's prediction, so it enters no error and no covariance."""
    AB, N = stacked_dynamics(game, strategy, t), game.n_players
    return symmetric_part(AB @ Sigma_post @ AB.T + np.kron(np.ones((N, N)), game.W[t]))


def joseph_update(Sigma_prior: np.ndarray, K: list, C: list, V: list) -> np.ndarray:
    """Eq. post_cov_update: :math:`(I - \\mathcal K)\\Sigma^-(I - \\mathcal K)^\\top
    + \\mathbb K V \\mathbb K^\\top` with :math:`\\mathcal K = \\mathrm{blockdiag}(K_iC_i)`,
    :math:`\\mathbb K = \\mathrm{blockdiag}(K_i)` and :math:`V = \\mathrm{blockdiag}(V_i)`
    (independent observation noise, convention 3)."""
    from scipy.linalg import block_diag  # on first use: numerics.lapack says why

    calK = block_diag(*[Ki @ Ci for Ki, Ci in zip(K, C, strict=True)])
    bbK = block_diag(*K)
    L = np.eye(Sigma_prior.shape[0]) - calK
    return symmetric_part(L @ Sigma_prior @ L.T + bbK @ block_diag(*V) @ bbK.T)


def own_block(Sigma: np.ndarray, i: int, n: int) -> np.ndarray:
    """Agent i's block :math:`\\Sigma^{i}` of the stacked covariance."""
    return Sigma[i * n:(i + 1) * n, i * n:(i + 1) * n]


def theorem_bound(Sigma_i: np.ndarray, C_i: np.ndarray, V_i: np.ndarray, r_th: float,
                  n_groups: int) -> float:
    """The theorem's bound where :math:`C^i_t = I`, else NaN (convention 12)."""
    if C_i.shape[0] != C_i.shape[1] or not np.array_equal(C_i, np.eye(C_i.shape[0])):
        return float("nan")
    return reset_guarantee_bound(Sigma_i, V_i, r_th, n_groups)


def agent_step(Sigma_i: np.ndarray, C_i: np.ndarray, V_i: np.ndarray, groups_i: Sequence[int],
               lam_i: np.ndarray, r_th: float, solver: Any) -> AgentStep:
    """One agent's gain from its own prior block :math:`\\Sigma^{i-}_t`."""
    K_star = optimal_gain(Sigma_i, C_i, V_i)                     # eq. alternating_kalman
    # eq. lasso_sparse_estimation
    K_lasso = group_lasso_gain(Sigma_i, C_i, V_i, groups_i, lam_i, solver=solver)
    K, used = reset_rule(K_lasso, K_star, groups_i, r_th)        # eq. reset_rule
    return AgentStep(K, K_star, used, theorem_bound(Sigma_i, C_i, V_i, r_th, len(groups_i)))


def design(game: LQGame, strategy: NashStrategy, observations: Observations,
           prior_cov: ArrayLike, regularization: Any, r_th: float = 0.5,
           solver: str = "native") -> EstimatorDesign:
    """Algorithm 1's estimation part, step by step: the design that
    :func:`sparselqg.design_estimator` computes, with every field filled (the
    stacked covariances and the optimal gains included). ``regularization`` is a
    schedule (:mod:`sparselqg.regularization`) or λ itself, a list of one
    (T+1, P_i) array per agent.

    Examples
    --------
    >>> import numpy as np
    >>> import sparselqg as sl
    >>> from sparselqg import reference
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=30)
    >>> strategy = sl.solve_feedback_nash(sc.game)
    >>> literal = reference.design(sc.game, strategy, sc.observations, sc.prior_cov,
    ...                            sl.ConstantRegularization(50.0))
    >>> fast = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
    ...                            sl.ConstantRegularization(50.0))
    >>> all(np.array_equal(a, b) for a, b in zip(literal.used, fast.used))
    True
    >>> literal.Sigma_stacked_prior.shape          # (T+1, nN, nN): dense, as printed
    (31, 36, 36)
    """
    T, n, N = game.horizon, game.n_states, game.n_players
    groups = observations.groups
    # a schedule, or its λ already evaluated, one (T+1, P_i) array per agent (what
    # design_estimator hands every engine: the sensor costs applied)
    given = isinstance(regularization, list)
    lam = regularization if given else schedule(regularization, strategy, observations)
    Sigma_prior = np.kron(np.ones((N, N)), np.asarray(prior_cov, dtype=float))   # convention 2
    priors: list[np.ndarray] = []
    posts: list[np.ndarray] = []
    steps: list[Any] = []
    for t in range(T + 1):
        if t > 0:
            Sigma_prior = stacked_prior(posts[-1], game, strategy, t - 1)  # eq. prior_cov_update
        C = [observations.C[i][t] for i in range(N)]
        V = [observations.V[i][t] for i in range(N)]
        step = []
        for i in range(N):
            with naming(i, t):                  # the agent and the step in any error
                step.append(agent_step(own_block(Sigma_prior, i, n), C[i], V[i], groups[i],
                                       lam[i][t], r_th, solver))
        Sigma_post = joseph_update(Sigma_prior, [s.K for s in step], C, V)  # eq. post_cov_update
        priors.append(Sigma_prior)
        posts.append(Sigma_post)
        steps.append(step)
    return _assembled(np.array(priors), np.array(posts), steps, lam, r_th,
                      f"group lasso, {'λ given' if given else describe(regularization)}, "
                      f"solver {solver}")


def _assembled(priors: np.ndarray, posts: np.ndarray, steps: list[list[Any]],
               lam: list[np.ndarray], r_th: float, method: str) -> EstimatorDesign:
    """The per-step results as the fields of an :class:`EstimatorDesign`."""
    N, n = len(steps[0]), priors.shape[1] // len(steps[0])

    def per_agent(field: str) -> list[np.ndarray]:
        return [np.array([getattr(step[i], field) for step in steps]) for i in range(N)]

    own_prior = [np.array([own_block(S, i, n) for S in priors]) for i in range(N)]
    own_post = [np.array([own_block(S, i, n) for S in posts]) for i in range(N)]
    bound = np.array(per_agent("bound"))
    max_lam = np.array([lam_i.max(axis=1) for lam_i in lam])
    return EstimatorDesign(
        K=per_agent("K"), K_star=per_agent("K_star"), Sigma_prior=own_prior,
        Sigma_post=own_post,
        trace_prior=np.array([np.trace(S, axis1=1, axis2=2) for S in own_prior]),
        trace_post=np.array([np.trace(S, axis1=1, axis2=2) for S in own_post]),
        norm_post=np.array([np.linalg.norm(S, axis=(1, 2)) for S in own_post]),
        used=per_agent("used"), lam=[np.array(lam_i, dtype=float) for lam_i in lam],
        bound=bound, guaranteed=max_lam <= bound,        # NaN compares False
        Sigma_stacked_prior=priors, Sigma_stacked_post=posts, r_th=r_th, method=method,
        engine="reference", propagation="dense")


def rollout(game: LQGame, strategy: NashStrategy, observations: Observations, design: Any,
            x0: ArrayLike, w: np.ndarray, v: Sequence[np.ndarray], *, x0_mean: ArrayLike
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One game of Algorithm 1 with the noise given: what :func:`sparselqg.simulate`
    plays for each of its rollouts.

    Parameters
    ----------
    game, strategy, observations
    design : object with attribute ``K``
        ``K[i] (T+1, n, p_i)``, agent i's gains.
    x0 : (n,) array_like
        The initial state :math:`x_0`.
    w : (T, n) array_like
        The process noise :math:`w_t`, the same for every agent (convention 1).
    v : sequence of N (T+1, p_i) arrays
        Agent i's measurement noise :math:`v^i_t`.
    x0_mean : (n,) array_like
        :math:`\\bar x`, every agent's prior estimate at t = 0 (convention 2).

    Returns
    -------
    x : (T+1, n), x_hat : (T+1, N, n) (the posterior estimates), u : (T, m),
    cost : (N,) every player's realised cost in the game's convention (with its ½,
    :class:`~sparselqg.game.LQGame`).
    """
    T, n, N = game.horizon, game.n_states, game.n_players
    x = np.zeros((T + 1, n))
    x_hat = np.zeros((T + 1, N, n))
    u = np.zeros((T, game.n_controls))
    cost = np.zeros(N)
    x[0] = x0
    agents = [LinearModel(game, strategy, observations, i) for i in range(N)]
    every_row = [np.arange(C.shape[1]) for C in observations.C]  # K^i_t says which count
    prior = [np.asarray(x0_mean, dtype=float) for _ in range(N)]          # convention 2
    u_hat: list[Any] = [None] * N                # each agent's estimate of u_t
    for t in range(T + 1):                         # measure, then update (convention 16)
        for i in range(N):
            y = observations.C[i][t] @ x[t] + v[i][t]                    # eq. ind_obs
            # eqs. post_x_update, estimated_control and prior_x_update
            x_hat[t, i], u_hat[i], prior[i] = filter_step(agents[i], t, prior[i], y,
                                                          design.K[i][t], every_row[i], T)
        if t == T:
            break
        for j, cu in enumerate(game.control_slices):
            u[t, cu] = u_hat[j][cu]                                      # eq. actual_control
        cost += stage_cost(game, t, x[t], u[t])
        # eq. lqgg_dyn, with the game's drift d_t (zero unless given)
        x[t + 1] = game.A[t] @ x[t] + game.B[t] @ u[t] + game.d[t] + w[t]
    return x, x_hat, u, cost + stage_cost(game, T, x[T], None)


def stage_cost(game: LQGame, t: int, x: np.ndarray, u: np.ndarray | None) -> np.ndarray:
    """Every player's cost of step t, :math:`\\tfrac12(x^\\top Q x + 2 x^\\top S u
    + u^\\top R u) + q^\\top x + r^\\top u + c`; the terminal cost (no control) at t = T."""
    cost = np.array([0.5 * x @ game.Q[i, t] @ x + game.q[i, t] @ x + game.c[i, t]
                     for i in range(game.n_players)])
    if u is not None:
        cost += [0.5 * u @ game.R[i, t] @ u + x @ game.S[i, t] @ u + game.r[i, t] @ u
                 for i in range(game.n_players)]
    return cost
