"""The offline design of every agent's sparse estimation gains (Algorithm 1).

The gains depend only on covariances, so the whole schedule
:math:`K^i_t` is computed once, before any game is played; Monte Carlo rollouts
then reuse it (:func:`sparselqg.simulate`). Per step t = 0..T:

1. prediction of the stacked error covariance (skipped at t = 0, where it is the
   common prior, NOTES 2);
2. for each agent, its own prior block :math:`\\Sigma^{i-}_t`, the optimal gain
   :math:`K^{i\\star}_t` (eq. alternating_kalman), the regularisation
   :math:`\\lambda^{i\\rho}_t`, the group lasso (eq. lasso_sparse_estimation) and the
   reset rule (eq. reset_rule);
3. the stacked Joseph-form update with the chosen gains (eq. post_cov_update).

The loop itself is :func:`run_design`; what picks each agent's gain is a
function passed to it, so sensor schedules and refitted gains use exactly the
same propagation as the group-lasso design.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from . import estimation
from ._checks import as_float_array, check_covariance, check_r_th, check_shape
from .errors import DimensionError, SparseLQGError
from .game import LQGame
from .lasso import group_lasso_gain, reset_rule, solve_group_lasso
from .nash import NashStrategy
from .observation import Observations
from .regularization import describe, evaluate
from .theory import reset_guarantee_bound

__all__ = ["EstimatorDesign", "AgentGain", "design_estimator", "run_design", "prior_solve"]

STORABLE = ("K", "K_star", "Sigma_prior", "Sigma_post")


@dataclass(frozen=True)
class AgentGain:
    """What a gain chooser returns for one agent at one step."""

    K: np.ndarray                 # (n, p_i) the gain used
    used: np.ndarray              # (P_i,) bool, sensor ρ's block is nonzero
    lam: np.ndarray               # (P_i,) regularisation (NaN where none applies)
    K_star: np.ndarray            # (n, p_i) the optimal full-sensor gain
    bound: float = float("nan")   # the theorem's bound (C^i = I only)
    state: object = None          # solver state carried to the agent's next step


@dataclass(frozen=True)
class EstimatorDesign:
    """The offline estimator design: gains, covariances and decisions over time.

    Attributes
    ----------
    K : list of (T+1, n, p_i) ndarray
        Each agent's gain after the reset rule (``None`` if not stored).
    K_star : list of (T+1, n, p_i) ndarray or None
        The optimal full-sensor gains (stored on request).
    Sigma_prior, Sigma_post : list of (T+1, n, n) ndarray
        Agent i's own blocks of the stacked prior and posterior covariance.
    trace_prior, trace_post, norm_post : (N, T+1) ndarray
        Traces and Frobenius norms of those blocks (always kept).
    used : list of (T+1, P_i) bool ndarray
    lam : list of (T+1, P_i) ndarray
    bound : (N, T+1) ndarray
        The theorem's bound (NaN where :math:`C^i_t \\neq I`).
    guaranteed : (N, T+1) bool ndarray
        Whether :math:`\\max_\\rho \\lambda^{i\\rho}_t` was at most the bound.
    Sigma_stacked_prior, Sigma_stacked_post : (T+1, nN, nN) ndarray or None
        The full stacked covariances, when ``store_stacked=True``.
    r_th : float
    method : str
        A readable description (regularisation, solver, gains).
    """

    K: list | None
    K_star: list | None
    Sigma_prior: list | None
    Sigma_post: list | None
    trace_prior: np.ndarray
    trace_post: np.ndarray
    norm_post: np.ndarray
    used: list
    lam: list
    bound: np.ndarray
    guaranteed: np.ndarray
    Sigma_stacked_prior: np.ndarray | None = None
    Sigma_stacked_post: np.ndarray | None = None
    r_th: float = float("nan")
    method: str = ""
    info: dict = field(default_factory=dict)

    @property
    def n_agents(self) -> int:
        return len(self.used)

    @property
    def horizon(self) -> int:
        return self.used[0].shape[0] - 1

    def sensor_usage(self) -> list[np.ndarray]:
        """Fraction of the T control steps at which each sensor is used (NOTES 13)."""
        return [u[:-1].mean(axis=0) for u in self.used]


def prior_solve(Sigma_prior_i, C_i, V_i):
    """Cholesky of :math:`M = C\\Sigma^{i-}C^\\top + V` and :math:`\\Sigma^{i-}C^\\top`.

    Returns ``(M, chol, SCt, K_star)`` where ``K_star`` is eq. alternating_kalman.
    """
    SCt = Sigma_prior_i @ C_i.T
    M = C_i @ SCt + V_i
    M = 0.5 * (M + M.T)
    chol = sla.cho_factor(M, lower=True, check_finite=False)
    K_star = sla.cho_solve(chol, SCt.T, check_finite=False).T
    return M, chol, SCt, K_star


def _check_prior(prior_cov, n):
    P0 = as_float_array("prior_cov", prior_cov)
    check_shape("prior_cov", P0, (n, n))
    check_covariance("prior_cov", P0[None], strict=False)
    return P0


def _check_consistent(game: LQGame, observations: Observations, strategy: NashStrategy):
    if observations.n_agents != game.n_players:
        raise DimensionError(
            f"the game has {game.n_players} players but the observations describe "
            f"{observations.n_agents} agents"
        )
    if observations.n_states != game.n_states:
        raise DimensionError(
            f"C[0] has {observations.n_states} columns, but the game's state has {game.n_states}"
        )
    if observations.horizon != game.horizon:
        raise DimensionError(
            f"the observations cover T={observations.horizon} steps, the game T={game.horizon}"
        )
    if strategy.Gamma.shape != (game.horizon, game.n_controls, game.n_states):
        raise DimensionError(
            f"strategy.Gamma has shape {strategy.Gamma.shape}, expected "
            f"{(game.horizon, game.n_controls, game.n_states)}: was it solved for this game?"
        )


def run_design(game: LQGame, strategy: NashStrategy, observations: Observations, prior_cov,
               choose: Callable[..., AgentGain], *, r_th: float = float("nan"),
               propagation: str = "structured", store: Sequence[str] = ("K", "Sigma_prior",
               "Sigma_post"), store_stacked: bool = False, method: str = "") -> EstimatorDesign:
    """Propagate the stacked covariance with gains picked by ``choose``.

    ``choose(t, agent, Sigma_prior_i, C_i, V_i, state)`` returns an
    :class:`AgentGain`; ``state`` is what it returned for the same agent at the
    previous step (``None`` at t = 0), which lets a solver warm-start.
    """
    _check_consistent(game, observations, strategy)
    if propagation not in estimation.PROPAGATIONS:
        raise SparseLQGError(
            f"propagation must be one of {sorted(estimation.PROPAGATIONS)}, got {propagation!r}"
        )
    unknown = set(store) - set(STORABLE)
    if unknown:
        raise SparseLQGError(f"store may name {STORABLE}, got {sorted(unknown)}")
    predict, update = estimation.PROPAGATIONS[propagation]
    T, n, N = game.horizon, game.n_states, game.n_players
    P0 = _check_prior(prior_cov, n)
    P = [observations.n_sensors(i) for i in range(N)]
    p = [observations.C[i].shape[1] for i in range(N)]

    def series(shape_of):
        return [np.zeros((T + 1, *shape_of(i))) for i in range(N)]

    K = series(lambda i: (n, p[i])) if "K" in store else None
    K_star = series(lambda i: (n, p[i])) if "K_star" in store else None
    S_prior = series(lambda i: (n, n)) if "Sigma_prior" in store else None
    S_post = series(lambda i: (n, n)) if "Sigma_post" in store else None
    used = [np.zeros((T + 1, P[i]), dtype=bool) for i in range(N)]
    lam = [np.zeros((T + 1, P[i])) for i in range(N)]
    trace_prior, trace_post, norm_post, bound = (np.zeros((N, T + 1)) for _ in range(4))
    guaranteed = np.zeros((N, T + 1), dtype=bool)
    stacked_prior = np.zeros((T + 1, n * N, n * N)) if store_stacked else None
    stacked_post = np.zeros((T + 1, n * N, n * N)) if store_stacked else None

    Sigma = estimation.initial_stacked_prior(P0, N)
    states = [None] * N
    for t in range(T + 1):
        if t > 0:
            Sigma = predict(Sigma, game.A[t - 1], game.B[t - 1], strategy.Gamma[t - 1],
                            game.W[t - 1], game.control_slices)
        gains = []
        for i in range(N):
            block = Sigma[i * n:(i + 1) * n, i * n:(i + 1) * n]
            g = choose(t, i, block, observations.C[i][t], observations.V[i][t], states[i])
            states[i] = g.state
            gains.append(g.K)
            used[i][t], lam[i][t], bound[i, t] = g.used, g.lam, g.bound
            guaranteed[i, t] = bool(np.nanmax(g.lam, initial=0.0) <= g.bound)
            trace_prior[i, t] = np.trace(block)
            if K is not None:
                K[i][t] = g.K
            if K_star is not None:
                K_star[i][t] = g.K_star
            if S_prior is not None:
                S_prior[i][t] = block
        if stacked_prior is not None:
            stacked_prior[t] = Sigma
        Sigma = update(Sigma, gains, [observations.C[i][t] for i in range(N)],
                       [observations.V[i][t] for i in range(N)])
        if stacked_post is not None:
            stacked_post[t] = Sigma
        for i in range(N):
            block = Sigma[i * n:(i + 1) * n, i * n:(i + 1) * n]
            trace_post[i, t] = np.trace(block)
            norm_post[i, t] = np.linalg.norm(block)
            if S_post is not None:
                S_post[i][t] = block
    arrays = [a for a in (K, K_star, S_prior, S_post) if a is not None]
    for series_list in (*arrays, used, lam):
        for a in series_list:
            a.setflags(write=False)
    return EstimatorDesign(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post,
                           used, lam, bound, guaranteed, stacked_prior, stacked_post,
                           r_th, method)


def _is_identity(C):
    return C.shape[0] == C.shape[1] and np.array_equal(C, np.eye(C.shape[0]))


def lasso_chooser(strategy, observations, regularization, r_th, solver):
    """The group-lasso gain with the reset rule, as a chooser for :func:`run_design`."""
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")

    def choose(t, i, Sigma_prior_i, C_i, V_i, warm):
        groups = observations.groups[i]
        lam = evaluate(regularization, t, i, strategy, len(groups))
        M, _, SCt, K_star = prior_solve(Sigma_prior_i, C_i, V_i)
        if solver == "native":
            result = solve_group_lasso(M, SCt, groups, lam, warm=warm)
            K_lasso, state = result.K, result
        else:
            K_lasso, state = group_lasso_gain(Sigma_prior_i, C_i, V_i, groups, lam,
                                              solver="clarabel"), None
        K_reset, used = reset_rule(K_lasso, K_star, groups, r_th)
        bound = (reset_guarantee_bound(Sigma_prior_i, V_i, r_th, len(groups))
                 if _is_identity(C_i) else float("nan"))
        return AgentGain(K_reset, used, lam, K_star, bound, state)

    return choose


def design_estimator(game: LQGame, strategy: NashStrategy, observations: Observations,
                     prior_cov, regularization, r_th: float = 0.5, solver: str = "native",
                     propagation: str = "structured", *,
                     store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
                     store_stacked: bool = False) -> EstimatorDesign:
    """Algorithm 1's estimation part: the sparse gains of every agent, offline.

    Parameters
    ----------
    game, strategy, observations
        The game, its feedback Nash strategy and every agent's observation model.
    prior_cov : (n, n) array_like
        :math:`\\Sigma^-_{x,1}`, the covariance of the initial state.
    regularization : callable ``(t, agent, strategy) -> λ``
        E.g. :class:`~sparselqg.ConstantRegularization` or
        :class:`~sparselqg.ControlAdaptiveRegularization`.
    r_th : float in (0, 1]
        The reset threshold of eq. reset_rule.
    solver : {"native", "clarabel"}
        The group-lasso solver (the paper uses Clarabel; both give one minimiser,
        NOTES 11).
    propagation : {"structured", "dense"}
        How the stacked covariance is propagated (same mathematics).
    store : sequence of str
        Which per-step arrays to keep (``"K"``, ``"K_star"``, ``"Sigma_prior"``,
        ``"Sigma_post"``); traces, norms, decisions and bounds are always kept.
    store_stacked : bool
        Also keep the full stacked covariances (memory ``2(T+1)(nN)^2``).

    Returns
    -------
    EstimatorDesign
    """
    r_th = check_r_th(r_th)
    choose = lasso_chooser(strategy, observations, regularization, r_th, solver)
    return run_design(game, strategy, observations, prior_cov, choose, r_th=r_th,
                      propagation=propagation, store=store, store_stacked=store_stacked,
                      method=f"group lasso, {describe(regularization)}, solver {solver}")
