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

import contextlib
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from . import estimation
from ._checks import as_float_array, check_matrix_covariance, check_r_th, check_shape
from .errors import DimensionError, NotPositiveDefiniteError, SparseLQGError
from .game import LQGame
from .lasso import (
    WarmStarts,
    certified_decisions,
    group_lasso_gain,
    group_norms,
    solve_group_lasso,
)
from .nash import NashStrategy
from .observation import Observations
from .regularization import describe, schedule
from .theory import bound_from_extremes

__all__ = [
    "EstimatorDesign",
    "BatchGain",
    "AgentBatch",
    "agent_batches",
    "design_estimator",
    "run_design",
    "prior_solve",
]

STORABLE = ("K", "K_star", "Sigma_prior", "Sigma_post")
#: Below this stacked size (nN) the whole design runs on one BLAS thread: OpenBLAS
#: threads on tiny matrices cost far more than they give on a few cores.
SINGLE_THREAD_SIZE = 512
#: Up to this observation size the certificate computes σ_min(M) exactly; above,
#: it uses the bound σ_min(V) (an eigen-solve per agent and step would dominate).
EXACT_SPECTRUM_SIZE = 64


@functools.cache
def _blas_controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_blas_thread():
    """A context in which BLAS and LAPACK use one thread (per-agent solves are tiny)."""
    return _blas_controller().limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class BatchGain:
    """What a gain chooser returns for a batch of k agents at one step."""

    K: np.ndarray                 # (k, n, p) the gains used
    used: np.ndarray              # (k, P) bool: eq. reset_rule took the reset branch
    lam: np.ndarray               # (k, P) regularisation (NaN where none applies)
    K_star: np.ndarray            # (k, n, p) the optimal full-sensor gains
    bound: np.ndarray             # (k,) the theorem's bound (NaN unless C^i = I)
    states: list                  # per agent, solver state carried to its next step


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

    @property
    def n_agents(self) -> int:
        return len(self.used)

    @property
    def horizon(self) -> int:
        return self.used[0].shape[0] - 1

    def sensor_usage(self) -> list[np.ndarray]:
        """Fraction of the T control steps at which each sensor is used (NOTES 13)."""
        return [u[:-1].mean(axis=0) for u in self.used]


def prior_solve(Sigma_prior, C, V):
    """:math:`S = \\Sigma^{i-}C^\\top`, :math:`M = CS + V` and :math:`K^\\star = SM^{-1}`
    (eq. alternating_kalman), batched over agents: shapes (k, n, n), (k, p, n), (k, p, p).

    Raises :class:`~sparselqg.errors.NotPositiveDefiniteError` if some M is not
    positive definite (only possible with a V that is not).
    """
    S = Sigma_prior @ np.swapaxes(C, 1, 2)
    M = C @ S + V
    M = 0.5 * (M + np.swapaxes(M, 1, 2))
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise NotPositiveDefiniteError("C Σ Cᵀ + V is not positive definite") from None
    K_star = np.swapaxes(np.linalg.solve(M, np.swapaxes(S, 1, 2)), 1, 2)
    return S, M, K_star


def _theorem_bounds(Sigma_prior, V_extremes, r_th, n_groups, identity):
    """The Theorem's bound per agent of a batch (NaN where C^i ≠ I, NOTES 12)."""
    out = np.full(Sigma_prior.shape[0], np.nan)
    if identity.any():
        ev = np.linalg.eigvalsh(Sigma_prior[identity])
        out[identity] = bound_from_extremes(ev[:, 0], ev[:, -1], V_extremes[identity, 0],
                                            V_extremes[identity, 1], r_th, n_groups)
    return out


def _check_prior(prior_cov, n):
    P0 = as_float_array("prior_cov", prior_cov)
    check_shape("prior_cov", P0, (n, n))
    check_matrix_covariance("prior_cov", P0, strict=False)
    return P0


def _check_consistent(game: LQGame, observations: Observations, strategy: NashStrategy):
    if not isinstance(game, LQGame):
        raise SparseLQGError(f"game must be an LQGame, got {type(game).__name__}")
    if not isinstance(observations, Observations):
        raise SparseLQGError(
            f"observations must be an Observations, got {type(observations).__name__}")
    if not isinstance(getattr(strategy, "Gamma", None), np.ndarray):
        raise SparseLQGError("strategy must be a NashStrategy (from solve_feedback_nash), "
                             f"got {type(strategy).__name__}")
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


@dataclass(frozen=True)
class AgentBatch:
    """Agents that share an observation layout (p and sensor groups), processed together."""

    agents: np.ndarray            # indices
    groups: tuple                 # sensor group sizes
    starts: np.ndarray            # first column of each group
    C: list                       # per agent (T+1, p, n)
    V: list
    identity: np.ndarray          # (T+1, k) bool: C^i_t = I
    V_extremes: np.ndarray        # (T+1, k, 2): smallest and largest eigenvalue of V^i_t

    def at(self, t):
        return (np.stack([c[t] for c in self.C]), np.stack([v[t] for v in self.V]))


def _eig_extremes(mats):
    """(smallest, largest) eigenvalue of each step's matrix, computed once per distinct one."""
    out = np.empty((mats.shape[0], 2))
    for t in range(mats.shape[0]):
        if t > 0 and (mats.strides[0] == 0 or np.array_equal(mats[t], mats[t - 1])):
            out[t] = out[t - 1]
        else:
            ev = np.linalg.eigvalsh(mats[t])
            out[t] = ev[0], ev[-1]
    return out


def agent_batches(observations: Observations) -> list[AgentBatch]:
    """Group the agents by observation layout, so that a step is a few batched calls."""
    layout = {}
    for i in range(observations.n_agents):
        layout.setdefault(observations.groups[i], []).append(i)
    batches = []
    for groups, agents in layout.items():
        C = [observations.C[i] for i in agents]
        V = [observations.V[i] for i in agents]
        identity = np.array([[c[t].shape[0] == c[t].shape[1] and np.array_equal(
            c[t], np.eye(c[t].shape[0])) for c in C] for t in range(C[0].shape[0])])
        extremes = np.stack([_eig_extremes(v) for v in V], axis=1)
        starts = np.concatenate([[0], np.cumsum(groups)[:-1]]).astype(int)
        batches.append(AgentBatch(np.array(agents), groups, starts, C, V, identity, extremes))
    return batches


def run_design(game: LQGame, strategy: NashStrategy, observations: Observations, prior_cov,
               choose: Callable[..., BatchGain], *, r_th: float = float("nan"),
               propagation: str = "structured",
               store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
               store_stacked: bool = False, method: str = "") -> EstimatorDesign:
    """Propagate the stacked covariance with gains picked by ``choose``.

    ``choose(t, batch, Sigma_prior, C, V, states)`` gets a batch of agents that
    share their observation layout (:class:`AgentBatch`), their prior blocks
    (k, n, n), observation matrices (k, p, n) and noise covariances (k, p, p) at
    step t, and what it returned as ``states`` for the same agents at the
    previous step (``None`` at t = 0), which lets a solver warm-start. It
    returns a :class:`BatchGain`.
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
    n, N = game.n_states, game.n_players
    P0 = _check_prior(prior_cov, n)
    batches = agent_batches(observations)
    whole_single = n * N <= SINGLE_THREAD_SIZE
    with single_blas_thread() if whole_single else contextlib.nullcontext():
        return _design_loop(game, strategy, observations, P0, choose, predict, update, batches,
                            store, store_stacked, r_th, method, whole_single)


def _design_loop(game, strategy, observations, P0, choose, predict, update, batches, store,
                 store_stacked, r_th, method, whole_single):
    """The loop of :func:`run_design` over t = 0..T (inputs already checked)."""
    T, n, N = game.horizon, game.n_states, game.n_players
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
    bound = np.zeros((N, T + 1))
    stacked_prior = np.zeros((T + 1, n * N, n * N)) if store_stacked else None
    stacked_post = np.zeros((T + 1, n * N, n * N)) if store_stacked else None
    diagonal = np.arange(N)
    Sigma = estimation.initial_stacked_prior(P0, N)
    states = [None] * len(batches)
    blocks_prior = np.empty((T + 1, N, n, n)) if S_prior is not None else None
    trace_prior, trace_post, norm_post = (np.zeros((N, T + 1)) for _ in range(3))
    for t in range(T + 1):
        if t > 0:
            Sigma = predict(Sigma, game.A[t - 1], game.B[t - 1], strategy.Gamma[t - 1],
                            game.W[t - 1], game.control_slices)
        if stacked_prior is not None:
            stacked_prior[t] = Sigma
        own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]          # (N, n, n)
        trace_prior[:, t] = np.einsum("kaa->k", own)
        if blocks_prior is not None:
            blocks_prior[t] = own
        gains, Cs, Vs = [None] * N, [None] * N, [None] * N
        for b, batch in enumerate(batches):
            C_t, V_t = batch.at(t)
            with contextlib.nullcontext() if whole_single else single_blas_thread():
                g = choose(t, batch, own[batch.agents], C_t, V_t, states[b])
            states[b] = g.states
            for k, i in enumerate(batch.agents):
                gains[i], Cs[i], Vs[i] = g.K[k], C_t[k], V_t[k]
                used[i][t], lam[i][t], bound[i, t] = g.used[k], g.lam[k], g.bound[k]
                if K is not None:
                    K[i][t] = g.K[k]
                if K_star is not None:
                    K_star[i][t] = g.K_star[k]
        Sigma = update(Sigma, gains, Cs, Vs)
        if stacked_post is not None:
            stacked_post[t] = Sigma
        own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]
        trace_post[:, t] = np.einsum("kaa->k", own)
        norm_post[:, t] = np.linalg.norm(own, axis=(1, 2))
        if S_post is not None:
            for i in range(N):
                S_post[i][t] = own[i]
    if S_prior is not None:
        for i in range(N):
            S_prior[i][:] = blocks_prior[:, i]
    max_lam = np.array([np.max(np.nan_to_num(x, nan=-np.inf), axis=1, initial=0.0)
                        for x in lam])
    guaranteed = max_lam <= bound            # NaN bounds compare False: never guaranteed
    for series_list in (K, K_star, S_prior, S_post, used, lam):
        for a in series_list or ():
            a.setflags(write=False)
    return EstimatorDesign(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post,
                           used, lam, bound, guaranteed, stacked_prior, stacked_post,
                           r_th, method)


def lasso_chooser(strategy, observations, regularization, r_th, solver):
    """The group-lasso gain with the reset rule, as a chooser for :func:`run_design`.

    The design needs the decisions of eq. reset_rule, which the exact minimiser
    (NOTES 11: it is unique) determines. Three exact routes avoid most solves:
    when every group's optimality condition at K = 0 holds,
    :math:`\\|2(SM)[\\rho]\\|_F \\le \\lambda_\\rho`, the minimiser is 0; when every λ is 0
    it is K*; otherwise a few Newton steps from the previous step's group norms
    and a duality-gap certificate usually prove every decision
    (:func:`~sparselqg.lasso.certified_decisions`). The rest are solved exactly
    (``solve_group_lasso``, warm-started from the same norms), or by Clarabel.
    The state carried from step to step is a :class:`~sparselqg.lasso.WarmStarts`:
    the group norms of each agent's recent minimisers.
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    n_sensors = [observations.n_sensors(i) for i in range(observations.n_agents)]
    lam_all = schedule(regularization, strategy, n_sensors, observations.horizon)

    def choose(t, batch, Sigma_prior, C, V, previous):
        S, M, K_star = prior_solve(Sigma_prior, C, V)
        lam = np.stack([lam_all[i][t] for i in batch.agents])
        star_norms = group_norms(K_star, batch.starts)
        zero = (group_norms(2.0 * S @ M, batch.starts) <= lam).all(axis=1)
        unpenalised = (lam == 0).all(axis=1)
        lasso_norms = np.where(unpenalised[:, None], star_norms, 0.0)
        pending = ~(zero | unpenalised)
        proved = np.zeros_like(pending)
        history = previous if previous is not None else WarmStarts(*lam.shape)
        if solver == "native" and pending.any():
            features = WarmStarts.describe(M, S, lam)
            eta = history.nearest(features)
            guessed = np.flatnonzero(pending & (eta > 0).any(axis=1))
            if guessed.size:
                # σ_min(M) ≥ σ_min(V): exact where an eigen-solve is cheap
                m_min = (None if M.shape[1] <= EXACT_SPECTRUM_SIZE
                         else batch.V_extremes[t][guessed, 0])
                decided, certified, refined = certified_decisions(
                    eta[guessed], K_star[guessed], M[guessed], S[guessed], lam[guessed],
                    batch.starts, r_th, m_min)
                rows = guessed[certified]
                proved[rows] = True
                lasso_norms[rows] = refined[certified]
            for j in np.flatnonzero(pending & ~proved):
                result = solve_group_lasso(M[j], S[j], batch.groups, lam[j],
                                           warm=eta[j] if (eta[j] > 0).any() else None)
                lasso_norms[j] = result.eta
            history.record(np.flatnonzero(pending), features, lasso_norms)
        elif solver == "clarabel":
            for j in np.flatnonzero(pending):
                K = group_lasso_gain(Sigma_prior[j], C[j], V[j], batch.groups, lam[j],
                                     solver="clarabel")
                lasso_norms[j] = group_norms(K[None], batch.starts)[0]
        # eq. reset_rule, taken literally as in sparselqg.lasso.reset_rule
        used = lasso_norms >= r_th * star_norms
        if proved.any():
            used[proved] = decided[certified]
        columns = np.repeat(used, batch.groups, axis=1)                   # (k, p)
        K_reset = K_star * columns[:, None, :]
        bound = _theorem_bounds(Sigma_prior, batch.V_extremes[t], r_th, len(batch.groups),
                                batch.identity[t])
        return BatchGain(K_reset, used, lam, K_star, bound, history)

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
    _check_consistent(game, observations, strategy)     # before the schedule reads them
    choose = lasso_chooser(strategy, observations, regularization, r_th, solver)
    return run_design(game, strategy, observations, prior_cov, choose, r_th=r_th,
                      propagation=propagation, store=store, store_stacked=store_stacked,
                      method=f"group lasso, {describe(regularization)}, solver {solver}")
