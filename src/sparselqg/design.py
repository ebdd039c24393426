"""The offline design of every agent's sparse estimation gains (Algorithm 1).

The gains depend only on covariances, so the whole schedule
:math:`K^i_t` is computed once, before any game is played; Monte Carlo rollouts
then reuse it (:func:`sparselqg.simulate`). Per step t = 0..T:

1. prediction of the stacked error covariance (skipped at t = 0, where it is the
   common prior, convention 2);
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
from .errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    SolverError,
    SparseLQGError,
)
from .game import LQGame
from .lasso import (
    CLARABEL_ZERO,
    KKT_TOL,
    MAX_ITER,
    group_lasso_gain,
    group_norms,
    kernels,
    solve_globalised,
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
#: How many solved problems per agent the lasso design remembers for warm starts.
WARM_HISTORY = 8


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
        """Fraction of the T control steps at which each sensor is used (convention 13)."""
        return [u[:-1].mean(axis=0) for u in self.used]


def prior_solve(Sigma_prior, C, V):
    """:math:`S = \\Sigma^{i-}C^\\top`, :math:`M = CS + V` and :math:`K^\\star = SM^{-1}`
    (eq. alternating_kalman), batched over agents: shapes (k, n, n), (k, p, n), (k, p, p).

    Raises :class:`~sparselqg.errors.NotPositiveDefiniteError` if some M is not
    positive definite (only possible with a V that is not).
    """
    k, n, p = Sigma_prior.shape[0], Sigma_prior.shape[1], C.shape[1]
    S, M, K_star = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p))
    definite = kernels().prior_batch(*(np.ascontiguousarray(x) for x in (Sigma_prior, C, V)),
                                     S, M, K_star, np.empty(k))
    if not definite.all():
        raise _not_definite()
    return S, M, K_star


def _not_definite():
    return NotPositiveDefiniteError("C Σ Cᵀ + V is not positive definite")


class _TheoremBound:
    """The Theorem's bound per agent and step, from the extreme eigenvalues of the
    prior blocks Σ^{i-}_t (collected during the loop) and of V^i_t; NaN where
    C^i_t ≠ I (convention 12) or no reset threshold applies (sensor schedules)."""

    def __init__(self, batches, T, N, r_th):
        self.identity = np.zeros((T + 1, N), dtype=bool)
        self.V_extremes = np.full((T + 1, N, 2), np.nan)
        self.n_groups = np.zeros(N, dtype=int)
        for batch in batches:
            self.identity[:, batch.agents] = batch.identity
            self.V_extremes[:, batch.agents] = batch.V_extremes
            self.n_groups[batch.agents] = len(batch.groups)
        self.active = bool(np.isfinite(r_th)) and self.identity.any()
        self.r_th = r_th
        self.Sigma_extremes = np.full((T + 1, N, 2), np.nan)

    def observe(self, t, own):
        """Record the extreme eigenvalues of step t's prior blocks (N, n, n)."""
        if self.active and self.identity[t].any():
            ev = np.linalg.eigvalsh(own[self.identity[t]])
            self.Sigma_extremes[t, self.identity[t]] = ev[:, [0, -1]]

    def bound(self):
        """(N, T+1)."""
        if not self.active:
            return np.full(self.identity.shape[::-1], np.nan)
        s, v = self.Sigma_extremes, self.V_extremes
        with np.errstate(invalid="ignore"):
            value = bound_from_extremes(s[..., 0], s[..., 1], v[..., 0], v[..., 1], self.r_th,
                                        self.n_groups[None, :])
        return np.where(self.identity, value, np.nan).T


def _check_store(store):
    if isinstance(store, str) or not isinstance(store, Sequence | set | frozenset):
        raise SparseLQGError(f"store must be a sequence of names from {STORABLE} "
                             f"(store=() keeps none), got {store!r}")
    unknown = set(store) - set(STORABLE)
    if unknown:
        raise SparseLQGError(f"store may name {STORABLE}, got {sorted(unknown)}")


def _lambda_schedule(regularization, strategy, observations):
    """Every agent's λ^{iρ}_t, (T+1, P_i) each."""
    n_sensors = [observations.n_sensors(i) for i in range(observations.n_agents)]
    return schedule(regularization, strategy, n_sensors, observations.horizon)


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
    sizes: np.ndarray             # the same, as an int64 array
    col_group: np.ndarray         # the group of each column
    starts: np.ndarray            # first column of each group
    C: list                       # per agent (T+1, p, n)
    V: list
    identity: np.ndarray          # (T+1, k) bool: C^i_t = I
    V_extremes: np.ndarray        # (T+1, k, 2): smallest and largest eigenvalue of V^i_t

    def at(self, t):
        return (np.stack([c[t] for c in self.C]), np.stack([v[t] for v in self.V]))


def _eig_extremes(mats):
    """(smallest, largest) eigenvalue of each step's matrix, (T+1, p, p) -> (T+1, 2)."""
    if mats.strides[0] == 0:                               # one matrix for every step
        ev = np.linalg.eigvalsh(mats[0])
        return np.tile([ev[0], ev[-1]], (mats.shape[0], 1))
    diagonal = np.einsum("tii->ti", mats)
    if np.count_nonzero(mats) == np.count_nonzero(diagonal):  # diagonal matrices
        return np.stack([diagonal.min(axis=1), diagonal.max(axis=1)], axis=1)
    return np.linalg.eigvalsh(mats)[:, [0, -1]]


def _is_identity(mats):
    """Per step, whether the (T+1, p, n) matrices are the identity."""
    if mats.shape[1] != mats.shape[2]:
        return np.zeros(mats.shape[0], dtype=bool)
    if mats.strides[0] == 0:
        return np.full(mats.shape[0], np.array_equal(mats[0], np.eye(mats.shape[1])))
    return (mats == np.eye(mats.shape[1])).all(axis=(1, 2))


def agent_batches(observations: Observations) -> list[AgentBatch]:
    """Group the agents by observation layout, so that a step is a few batched calls."""
    layout = {}
    for i in range(observations.n_agents):
        layout.setdefault(observations.groups[i], []).append(i)
    batches = []
    for groups, agents in layout.items():
        C = [observations.C[i] for i in agents]
        V = [observations.V[i] for i in agents]
        identity = np.stack([_is_identity(c) for c in C], axis=1)
        extremes = np.stack([_eig_extremes(v) for v in V], axis=1)
        starts = np.concatenate([[0], np.cumsum(groups)[:-1]]).astype(int)
        sizes = np.array(groups, dtype=np.int64)
        batches.append(AgentBatch(np.array(agents), groups, sizes,
                                  np.repeat(np.arange(sizes.size), sizes), starts, C, V, identity,
                                  extremes))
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
    _check_store(store)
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
    theorem = _TheoremBound(batches, T, N, r_th)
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
            estimation.check_overflow(Sigma, t, "prior", n)
        if stacked_prior is not None:
            stacked_prior[t] = Sigma
        own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]          # (N, n, n)
        trace_prior[:, t] = np.einsum("kaa->k", own)
        if blocks_prior is not None:
            blocks_prior[t] = own
        theorem.observe(t, own)
        gains, Cs, Vs = [None] * N, [None] * N, [None] * N
        for b, batch in enumerate(batches):
            C_t, V_t = batch.at(t)
            with contextlib.nullcontext() if whole_single else single_blas_thread():
                g = choose(t, batch, own[batch.agents], C_t, V_t, states[b])
            states[b] = g.states
            for k, i in enumerate(batch.agents):
                gains[i], Cs[i], Vs[i] = g.K[k], C_t[k], V_t[k]
                used[i][t], lam[i][t] = g.used[k], g.lam[k]
                if K is not None:
                    K[i][t] = g.K[k]
                if K_star is not None:
                    K_star[i][t] = g.K_star[k]
        Sigma = update(Sigma, gains, Cs, Vs)
        estimation.check_overflow(Sigma, t, "posterior", n)
        if stacked_post is not None:
            stacked_post[t] = Sigma
        own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]
        trace_post[:, t] = np.einsum("kaa->k", own)
        with np.errstate(over="ignore"):           # an overflowed norm is redone in _finish
            norm_post[:, t] = np.linalg.norm(own, axis=(1, 2))
        if S_post is not None:
            for i in range(N):
                S_post[i][t] = own[i]
    if S_prior is not None:
        for i in range(N):
            S_prior[i][:] = blocks_prior[:, i]
    return _finish(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post, used, lam,
                   theorem.bound(), stacked_prior, stacked_post, r_th, method)


def _rescaled_norms(norm_post, S_post):
    """The posterior Frobenius norms, redone with a scale where the plain sum of
    squares overflowed (entries beyond about 1e154, though the norm is a float)."""
    overflowed = ~np.isfinite(norm_post)
    if not overflowed.any():
        return norm_post
    if S_post is None:
        i, t = (int(k[0]) for k in np.nonzero(overflowed))
        raise NotFiniteError(f"the norm of agent {i}'s posterior covariance at t={t} "
                             "overflows: store 'Sigma_post' to have it computed with a scale")
    for i, t in zip(*np.nonzero(overflowed), strict=True):
        scale = np.abs(S_post[i][t]).max()
        norm_post[i, t] = scale * np.linalg.norm(S_post[i][t] / scale)
    return norm_post


def _finish(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post, used, lam, bound,
            stacked_prior, stacked_post, r_th, method) -> EstimatorDesign:
    """The design's outputs, read-only, with the theorem's verdict per agent and step."""
    max_lam = np.array([np.max(np.nan_to_num(x, nan=-np.inf), axis=1, initial=0.0)
                        for x in lam])
    guaranteed = max_lam <= bound            # NaN bounds compare False: never guaranteed
    norm_post = _rescaled_norms(norm_post, S_post)
    for series_list in (K, K_star, S_prior, S_post, used, lam):
        for a in series_list or ():
            a.setflags(write=False)
    return EstimatorDesign(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post,
                           used, lam, bound, guaranteed, stacked_prior, stacked_post,
                           r_th, method)


class _WarmStarts:
    """Warm starts for the lasso design: per agent of a batch, its last
    ``WARM_HISTORY`` problems (M, S and λ, each scaled to unit norm) and the group
    norms of their minimisers, in rings that the compiled step reads and fills.
    The solver starts from the most similar problem: observation models that
    cycle (the formation game's resets repeat every few steps) make the previous
    step a poor guess. A warm start changes the cost of a solve, never its result."""

    def __init__(self, k: int, n: int, p: int, n_groups: int):
        self.features = np.zeros((WARM_HISTORY, k, p * p + n * p + n_groups))
        self.eta = np.zeros((WARM_HISTORY, k, n_groups))
        self.filled = np.zeros(k, dtype=np.int64)

    def solve_pending(self, j, M, S, groups, lam):
        """Agent j's problem that the compiled step handed back, solved by the
        globalised solver and remembered; its minimiser's group norms."""
        eta = solve_globalised(M, S, groups, lam).eta
        kernels().record(self.features, self.eta, self.filled, j, M, S, lam, eta)
        return eta


#: Up to this condition number of M, a reset decision round-off can flip is a tie
#: of the data (the block on its threshold), not the conditioning's doing.
WELL_CONDITIONED = 1e4


def _check_decisions(agent, t, lasso_norms, star_norms, r_th, condition):
    """Refuse a step whose reset decision round-off could flip
    (:func:`sparselqg._kernels.uncertain_decision`): M = CΣCᵀ + V too ill
    conditioned for double precision to tell on which side of r_th‖K*[ρ]‖ the
    lasso gain's block lies."""
    rho = kernels().uncertain_decision(lasso_norms, star_norms, r_th, condition)
    if rho >= 0 and condition <= WELL_CONDITIONED:
        raise SolverError(
            f"agent {agent} at t={t}: sensor {rho}'s gain block lies on its reset threshold "
            f"r_th |K*[rho]| (eq. reset_rule) to within round-off (M = C Sigma C^T + V has a "
            f"condition number of only {condition:.1e}), so round-off decides whether the "
            f"sensor is used; a slightly different r_th or lambda decides it")
    if rho >= 0:
        raise SolverError(
            f"agent {agent} at t={t}: M = C Sigma C^T + V has a condition number up to "
            f"{condition:.1e}, so round-off decides whether sensor {rho}'s gain block "
            f"reaches r_th |K*[rho]| (eq. reset_rule); the design cannot be computed "
            f"reliably in double precision (a larger V or a smaller prior_cov helps)"
        )


def _settled_by_native(norms, star_norms, r_th, M, S, groups, lam):
    """Clarabel's group norms, or the native solver's (from them) where one lies
    within Clarabel's accuracy (``CLARABEL_ZERO`` of ‖K*‖_F) of its reset
    threshold: there the interior-point answer cannot say on which side it falls,
    and the exact answer then meets the round-off check like any native one."""
    margin = CLARABEL_ZERO * float(np.sqrt(np.sum(star_norms**2)))
    if np.all(np.abs(norms - r_th * star_norms) > margin):
        return norms
    return solve_globalised(M, S, groups, lam, norms).eta


@contextlib.contextmanager
def _naming(agent, t):
    """A solver failure (or an overflow in the solver) names the agent and the step
    whose group lasso failed."""
    try:
        yield
    except (SolverError, NotFiniteError) as exc:
        raise type(exc)(f"agent {agent} at t={t}: {exc}") from None


def lasso_chooser(strategy, observations, regularization, r_th, solver):
    """The group-lasso gain with the reset rule, as a chooser for :func:`run_design`.

    The design needs the decisions of eq. reset_rule, which the exact minimiser
    (convention 11: it is unique) determines. One compiled call per batch and step
    (:func:`sparselqg._kernels.lasso_batch`) computes K*, settles the closed
    forms (K = 0 is optimal when every :math:`\\|2(SM)[\\rho]\\|_F \\le
    \\lambda_\\rho`; with every λ = 0 the minimiser is K*) and solves the rest
    exactly, warm-started from the agent's most similar recent problem. What it
    leaves pending is solved here by the globalised native solver, or, with
    ``solver="clarabel"``, every non-closed-form case by Clarabel.
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    lam_all = _lambda_schedule(regularization, strategy, observations)
    compiled = kernels()
    lam_of_batch = {}

    def choose(t, batch, Sigma_prior, C, V, previous):
        key = batch.agents.tobytes()
        if key not in lam_of_batch:
            lam_of_batch[key] = np.stack([lam_all[i] for i in batch.agents], axis=1)
        lam = lam_of_batch[key][t]
        (k, n_groups), n, p = lam.shape, Sigma_prior.shape[1], C.shape[1]
        history = previous if previous is not None else _WarmStarts(k, n, p, n_groups)
        S, M, K_star = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p))
        star_norms, lasso_norms = np.empty((k, n_groups)), np.empty((k, n_groups))
        status, condition = np.empty(k, dtype=np.int64), np.empty(k)
        compiled.lasso_batch(Sigma_prior, C, V, lam, batch.sizes, solver == "native", KKT_TOL,
                             MAX_ITER, history.features, history.eta, history.filled,
                             S, M, K_star, star_norms, lasso_norms, status, np.zeros(k, bool),
                             condition)
        if (status == compiled.NOT_PD).any():
            raise _not_definite()
        for j in np.flatnonzero(status == compiled.PENDING):
            with _naming(batch.agents[j], t):
                if solver == "native":
                    lasso_norms[j] = history.solve_pending(j, M[j], S[j], batch.groups, lam[j])
                else:
                    K = group_lasso_gain(Sigma_prior[j], C[j], V[j], batch.groups, lam[j],
                                         solver="clarabel")
                    lasso_norms[j] = _settled_by_native(group_norms(K[None], batch.starts)[0],
                                                        star_norms[j], r_th, M[j], S[j],
                                                        batch.groups, lam[j])
        for j in range(k):
            _check_decisions(batch.agents[j], t, lasso_norms[j], star_norms[j], r_th,
                             condition[j])
        # eq. reset_rule, taken literally as in sparselqg.lasso.reset_rule
        used = lasso_norms >= r_th * star_norms
        K_reset = K_star * used[:, batch.col_group][:, None, :]
        return BatchGain(K_reset, used, lam, K_star, history)

    return choose


def _compiled_design(game, strategy, observations, P0, batch, lam_all, r_th, store,
                     store_stacked, method) -> EstimatorDesign:
    """:func:`design_estimator` with the native solver through the compiled loop
    (:func:`sparselqg._kernels.lasso_design`): the same steps as :func:`run_design`
    with :func:`lasso_chooser`, for agents sharing one layout and a small stack.
    The problems the compiled solver leaves pending are solved here."""
    compiled = kernels()
    T, n, N = game.horizon, game.n_states, game.n_players
    p, n_groups = batch.C[0].shape[1], len(batch.groups)

    def contiguous(x):
        return np.ascontiguousarray(x, dtype=float)

    A, B, Gamma, W = (contiguous(x) for x in (game.A, game.B, strategy.Gamma, game.W))
    C = contiguous(np.stack(batch.C, axis=1))                     # (T+1, N, p, n)
    V = contiguous(np.stack(batch.V, axis=1))
    lam = np.stack(lam_all, axis=1)                               # (T+1, N, P)
    starts = estimation.control_starts(game.control_slices)

    def output(name, *shape):
        return np.zeros((T + 1, *shape)) if name in store else np.zeros((0, *shape))

    K, K_star = output("K", N, n, p), output("K_star", N, n, p)
    prior, post = output("Sigma_prior", N, n, n), output("Sigma_post", N, n, n)
    stacked_prior, stacked_post = (np.zeros((T + 1 if store_stacked else 0, n * N, n * N))
                                   for _ in range(2))
    trace_prior, trace_post, norm_post = (np.zeros((N, T + 1)) for _ in range(3))
    used = np.zeros((T + 1, N, n_groups), dtype=bool)
    theorem = _TheoremBound([batch], T, N, r_th)
    history = _WarmStarts(N, n, p, n_groups)
    S_buf, M_buf, K_star_buf = np.empty((N, n, p)), np.empty((N, p, p)), np.empty((N, n, p))
    star_norms, lasso_norms = np.empty((N, n_groups)), np.empty((N, n_groups))
    status, condition = np.empty(N, dtype=np.int64), np.empty(N)
    given = np.zeros(N, dtype=bool)
    Sigma = estimation.initial_stacked_prior(P0, N)
    t = 0
    with single_blas_thread():
        while True:
            t = compiled.lasso_design(
                t, Sigma, given, A, B, Gamma, W, starts, C, V, lam, batch.sizes, r_th, KKT_TOL,
                MAX_ITER, batch.identity, history.features, history.eta, history.filled,
                S_buf, M_buf, K_star_buf, star_norms, lasso_norms, status, K, K_star, prior,
                post, stacked_prior, stacked_post, trace_prior, trace_post, norm_post, used,
                theorem.Sigma_extremes, condition)
            if t > T:
                break
            if (status == compiled.NOT_PD).any():
                raise _not_definite()
            for j in np.flatnonzero(status == compiled.UNCERTAIN):
                _check_decisions(batch.agents[j], t, lasso_norms[j], star_norms[j], r_th,
                                 condition[j])
            for j in np.flatnonzero(status == compiled.PENDING):
                with _naming(batch.agents[j], t):
                    lasso_norms[j] = history.solve_pending(j, M_buf[j], S_buf[j], batch.groups,
                                                           lam[t, j])
            given[:] = True           # every row of step t now has its minimiser's norms

    def per_agent(x):
        return [np.ascontiguousarray(x[:, i]) for i in range(N)] if x.shape[0] else None

    stacked = (stacked_prior, stacked_post) if store_stacked else (None, None)
    return _finish(per_agent(K), per_agent(K_star), per_agent(prior), per_agent(post),
                   trace_prior, trace_post, norm_post, per_agent(used), per_agent(lam),
                   theorem.bound(), *stacked, r_th, method)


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
        convention 11).
    propagation : {"structured", "dense"}
        How the stacked covariance is propagated (same mathematics). With
        ``"structured"`` and the native solver, a game whose agents share one
        sensor layout and whose stack nN is at most 128 runs the whole loop
        compiled (:mod:`sparselqg._kernels`); ``"dense"`` is the literal
        reference of the paper's matrices.
    store : sequence of str
        Which per-step arrays to keep (``"K"``, ``"K_star"``, ``"Sigma_prior"``,
        ``"Sigma_post"``); traces, norms, decisions and bounds are always kept.
    store_stacked : bool
        Also keep the full stacked covariances (memory ``2(T+1)(nN)^2``).

    Returns
    -------
    EstimatorDesign

    Raises
    ------
    SolverError
        Naming the agent and the step, where no group-lasso answer passes the
        optimality check (:func:`sparselqg.lasso.check_residual`), or where
        :math:`C\\Sigma C^\\top + V` is so ill conditioned that round-off could
        flip a reset decision (:func:`sparselqg._kernels.uncertain_decision`).
    """
    r_th = check_r_th(r_th)
    _check_consistent(game, observations, strategy)     # before the schedule reads them
    method = f"group lasso, {describe(regularization)}, solver {solver}"
    batches = agent_batches(observations)
    if (solver == "native" and propagation == "structured" and len(batches) == 1
            and game.n_states * game.n_players <= estimation.COMPILED_SIZE):
        _check_store(store)
        lam_all = _lambda_schedule(regularization, strategy, observations)
        try:
            return _compiled_design(game, strategy, observations,
                                    _check_prior(prior_cov, game.n_states), batches[0],
                                    lam_all, r_th, store, store_stacked, method)
        except np.linalg.LinAlgError:
            pass    # a covariance overflowed: the loop below names the step where it did
    choose = lasso_chooser(strategy, observations, regularization, r_th, solver)
    return run_design(game, strategy, observations, prior_cov, choose, r_th=r_th,
                      propagation=propagation, store=store, store_stacked=store_stacked,
                      method=method)
