"""The offline design of every agent's sparse estimation gains (Algorithm 1).

The gains depend only on covariances, so the whole schedule
:math:`K^i_t` is computed once, before any game is played; Monte Carlo rollouts
then reuse it (:func:`sparselqg.simulate`). Per step t = 0..T:

1. prediction of the stacked error covariance (skipped at t = 0, where it is the
   common prior, convention 2; :mod:`sparselqg.covariance`);
2. for each agent, its own prior block :math:`\\Sigma^{i-}_t`, the optimal gain
   :math:`K^{i\\star}_t` (eq. alternating_kalman), the regularisation
   :math:`\\lambda^{i\\rho}_t`, the group lasso (eq. lasso_sparse_estimation) and the
   reset rule (eq. reset_rule) (:mod:`sparselqg.gains`, :mod:`sparselqg.lasso`);
3. the stacked Joseph-form update with the chosen gains (eq. post_cov_update).

:mod:`sparselqg.reference` writes these steps literally, as the paper does.
Here the loop is :func:`run_design`; what picks each agent's gain is a
function passed to it, so sensor schedules and refitted gains use exactly the
same propagation as the group-lasso design. Which code runs is the
``engine`` (:func:`resolve_engine`):

``"compiled"``
    the agents' steps compiled (:mod:`sparselqg._compiled`); where every agent
    shares one sensor layout, the native solver is used and the propagation is
    dense, the whole loop runs compiled
    (:func:`sparselqg._compiled.design_loop.lasso_design`);
``"numpy"``
    every step in numpy and scipy (no numba): the readable twin;
``"reference"``
    :func:`sparselqg.reference.design`, the literal Algorithm 1 (dense
    matrices, one agent at a time, the public functions);
``"auto"`` (default)
    ``"compiled"``.

All give the same decisions and, to round-off, the same numbers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import html
import itertools
import numbers
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import covariance
from ._checks import as_float_array, check_matrix_covariance, check_r_th, check_shape
from ._optional import use_compiled
from ._parallel import chunks, help_until, run_shared, start, threads
from .errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    ScenarioWarning,
    SolverError,
    SparseLQGError,
)
from .gains import (
    block_norms,
    in_solver_units,
    not_definite,
    prior_solve,
    reset_decisions,
    restore_blocks,
    uncertain_decision,
    whiten,
    whitening_inverse,
)
from .game import LQGame
from .lasso import (
    CLARABEL_ZERO,
    KKT_TOL,
    MAX_ITER,
    compiled,
    group_lasso_gain,
    solve_globalised,
    solve_step,
)
from .nash import NashStrategy, check_strategy, strategy_fingerprint
from .numerics import hash_array, single_blas_thread
from .observation import Observations
from .problem import Problem, unpack
from .regularization import describe, schedule
from .theory import bound_from_extremes

__all__ = [
    "EstimatorDesign",
    "made_for",
    "check_made_for",
    "BatchGain",
    "AgentBatch",
    "Engine",
    "ENGINES",
    "PENALTIES",
    "check_sensor_costs",
    "whitened_observations",
    "agent_batches",
    "resolve_engine",
    "design_estimator",
    "run_design",
    "batch_prior",
]

#: What ``engine=`` may say (see the module docstring).
ENGINES = ("auto", "compiled", "numpy", "reference")
#: What the group lasso's ``penalty=`` may say (:func:`design_estimator`, docs/penalty.md).
PENALTIES = ("paper", "whitened")

#: From this ratio of two sensors' noise variances within one agent on, the
#: paper's penalty (which favours the small gains of noisy sensors) is warned of.
MIXED_NOISE_RATIO = 100.0

STORABLE = ("K", "K_star", "Sigma_prior", "Sigma_post")
#: How many solved problems per agent the lasso design remembers for warm starts.
WARM_HISTORY = 8

#: Where a compiled design's steps are cut (shares of the horizon): the Theorem's
#: eigen-solves of each part run in a thread beside the next part, the last
#: part's after the loop. They take a fifth of a step's time alone, more beside
#: the loop; so the parts shrink, and the last one, which nothing hides, is short.
EIGEN_PARTS = (0.45, 0.75, 0.92)


@dataclass(frozen=True)
class BatchGain:
    """What a gain chooser returns for a batch of k agents at one step."""

    K: np.ndarray                 # (k, n, p) the gains used
    used: np.ndarray              # (k, P) bool: eq. reset_rule took the reset branch
    lam: np.ndarray               # (k, P) regularisation (NaN where none applies)
    K_star: np.ndarray            # (k, n, p) the optimal full-sensor gains
    states: object                # solver state carried to the batch's next step
    handed_back: int = 0          # problems the compiled solver left to the Python one


@dataclass(frozen=True, repr=False)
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
    engine : str
        The engine that computed it: ``"compiled"``, ``"numpy"`` or ``"reference"``.
    propagation : str
        The covariance formulas it used: ``"dense"`` or ``"structured"``.
    handed_back : int
        How many group-lasso problems the compiled solver handed back to the
        globalised numpy solver (0 for the other engines): a handful at most on
        the formation game; many would mean the compiled path is not doing its job.
    penalty : str
        The group lasso's penalty, ``"paper"`` or ``"whitened"``
        (:func:`design_estimator`); empty for sensor schedules, which have none.
    made_for : dict or None
        The fingerprints of what the design was made from (:func:`made_for`): the
        game, its process noise, the strategy, the observations and the prior, which
        :func:`check_made_for` compares with the objects a design is used with
        (None: a design made by hand, accepted with any).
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
    engine: str = ""
    propagation: str = ""
    handed_back: int = 0
    penalty: str = ""
    made_for: dict | None = None

    @property
    def n_agents(self) -> int:
        return len(self.used)

    @property
    def horizon(self) -> int:
        return self.used[0].shape[0] - 1

    def sensor_usage(self) -> list[np.ndarray]:
        """Fraction of the T control steps at which each sensor is used (convention 13)."""
        return [u[:-1].mean(axis=0) for u in self.used]

    def overall_usage(self) -> float:
        """The fraction of (agent, sensor, control step) slots used."""
        return float(np.concatenate([u[:-1].ravel() for u in self.used]).mean())

    def to_dict(self) -> dict:
        """Every stored field by name (per-agent fields as lists of arrays; a field
        not stored, None, left out): the arrays themselves, not copies."""
        return {field.name: getattr(self, field.name) for field in dataclasses.fields(self)
                if getattr(self, field.name) is not None}

    def to_pandas(self, what: str = "sensors"):
        """A pandas DataFrame (pandas is needed, not a dependency of sparselqg).

        Parameters
        ----------
        what : {"sensors", "agents"}
            ``"sensors"``: one row per agent, step and sensor (index
            ``(agent, t, sensor)``, t = 0..T), columns ``used`` and ``lam``.
            ``"agents"``: one row per agent and step (index ``(agent, t)``),
            columns ``trace_prior``, ``trace_post``, ``norm_post``, ``bound`` and
            ``guaranteed``.

        Raises
        ------
        MissingDependencyError
            pandas is not installed.
        SparseLQGError
            ``what`` is neither.
        """
        from ._frames import require_pandas, table

        if what == "agents":
            names = ("trace_prior", "trace_post", "norm_post", "bound", "guaranteed")
            return table("EstimatorDesign.to_pandas",
                         {"agent": self.n_agents, "t": self.horizon + 1},
                         {name: getattr(self, name).ravel() for name in names})
        if what != "sensors":
            raise SparseLQGError(f"what must be 'sensors' or 'agents', got {what!r}")
        pandas = require_pandas("EstimatorDesign.to_pandas")
        return pandas.concat(   # agents may have different numbers of sensors
            [table("EstimatorDesign.to_pandas", {"t": used.shape[0], "sensor": used.shape[1]},
                   {"used": used.ravel(), "lam": lam.ravel()})
             for used, lam in zip(self.used, self.lam, strict=True)],
            keys=range(self.n_agents), names=["agent"])

    def __repr__(self) -> str:
        engine = f", engine {self.engine}" if self.engine else ""
        return (f"EstimatorDesign({self.method or 'design'}: N={self.n_agents}, "
                f"T={self.horizon}, sensor usage {self.overall_usage():.3f}{engine})")

    def _repr_html_(self) -> str:
        """A notebook's table: each agent's usage of each sensor over the control steps."""
        rows = "".join(
            f"<tr><td>{i}</td>" + "".join(f"<td>{u:.2f}</td>" for u in usage) + "</tr>"
            for i, usage in enumerate(self.sensor_usage()))
        return (f"<p><b>EstimatorDesign</b>: {html.escape(self.method)}; N = {self.n_agents}, "
                f"T = {self.horizon}, engine {html.escape(self.engine or '?')}, sensor usage "
                f"{self.overall_usage():.3f}</p><table><tr><th>agent</th><th colspan="
                f"{max(len(u) for u in self.sensor_usage())}>usage of sensor 0, 1, ...</th>"
                f"</tr>{rows}</table>")

    def save(self, path, *, strategy=None, game=None, observations=None):
        """Write this design (and optionally its strategy) to an ``.npz`` file, with
        the game's and observations' fingerprints and what an online estimator
        needs of them when given (:func:`sparselqg.saved.save`; read it back with
        :func:`sparselqg.load_design`, or run an agent from it with
        :meth:`sparselqg.AgentEstimator.from_file`)."""
        from .saved import save

        return save(path, design=self, strategy=strategy, game=game,
                    observations=observations)


#: What :func:`made_for` records: the object each fingerprint is of, and its part.
MADE_FOR = {"game": ("game", "its dynamics or costs"),
            "process_noise": ("game", "its process noise W"),
            "strategy": ("strategy", "its Γ or α"),
            "observations": ("observations", "their C, V or sensor groups"),
            "prior": ("prior covariance", "its numbers")}


def _prior_fingerprint(prior_cov) -> str:
    digest = hashlib.blake2b(digest_size=16)
    hash_array(digest, np.asarray(prior_cov, dtype=float))
    return digest.hexdigest()


def made_for(game: LQGame, strategy: NashStrategy, observations: Observations,
             prior_cov) -> dict:
    """The fingerprints of the objects a design is made from (:data:`MADE_FOR`):
    those of the game, the observations and the strategy are computed once per
    object (:attr:`LQGame.fingerprint`, :attr:`Observations.fingerprint`,
    :func:`~sparselqg.nash.strategy_fingerprint`); the prior's is an (n, n) hash."""
    return {"game": game.fingerprint, "process_noise": game.noise_fingerprint,
            "strategy": strategy_fingerprint(strategy),
            "observations": observations.fingerprint, "prior": _prior_fingerprint(prior_cov)}


def check_made_for(design, who: str, *, game=None, strategy=None, observations=None,
                   prior_cov=None) -> None:
    """Refuse a design used with a game, strategy, observations or prior other than
    those it was made from (its gains would be another problem's), naming which
    differs. A design without fingerprints (made by hand, or saved before they
    were recorded) is accepted, as is an object not given (None)."""
    recorded = getattr(design, "made_for", None)
    if not recorded:
        return
    if game is not None and observations is not None and observations.horizon is None:
        observations = observations.over(game.horizon)   # as the design read them
    given = {"game": game, "process_noise": game, "strategy": strategy,
             "observations": observations, "prior": prior_cov}
    for key, (noun, part) in MADE_FOR.items():
        obj = given[key]
        if obj is None or recorded.get(key) is None:
            continue
        if _fingerprint_of(key, obj) != recorded[key]:
            differ, one = ("differ", "those") if noun == "observations" else ("differs", "the one")
            raise SparseLQGError(
                f"{who}: the {noun} given {differ} from {one} the design was made for ({part}): "
                f"design again with these, or use the design with its own {noun}")


def _fingerprint_of(key: str, obj) -> str:
    if key == "strategy":
        return strategy_fingerprint(obj)
    if key == "prior":
        return _prior_fingerprint(obj)
    return obj.noise_fingerprint if key == "process_noise" else obj.fingerprint


def _stamped(design: EstimatorDesign, game, strategy, observations, prior_cov):
    """``design`` with the fingerprints of what it was made from."""
    return dataclasses.replace(design, made_for=made_for(game, strategy, observations,
                                                         prior_cov))


def batch_prior(Sigma_prior, C, V, compiled_engine: bool):
    """S, M and K* (eq. alternating_kalman) of a batch of agents,
    (k, n, n), (k, p, n), (k, p, p) -> (k, n, p), (k, p, p), (k, n, p), by
    :func:`sparselqg.gains.prior_solve` or its compiled twin.

    Raises :func:`sparselqg.gains.not_definite` of the first row whose M is not
    positive definite in double precision.
    """
    if not compiled_engine:
        return prior_solve(Sigma_prior, C, V)[:3]
    k, n, p = Sigma_prior.shape[0], Sigma_prior.shape[1], C.shape[1]
    S, M, K_star = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p))
    definite = compiled().prior_batch(*(np.ascontiguousarray(x) for x in (Sigma_prior, C, V)),
                                      S, M, K_star, np.empty(k))
    if not definite.all():
        raise not_definite(int(np.argmin(definite)))
    return S, M, K_star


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
    return schedule(regularization, strategy, observations)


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
    check_strategy(game, strategy)          # the same shapes, but another game's strategy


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
    steady: tuple | None = None   # (C, V) stacked once where constant in time (read them only)

    def at(self, t):
        """The agents' C and V of step t, stacked: (k, p, n), (k, p, p)."""
        if self.steady is not None:
            return self.steady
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
        steady = None
        if all(x.strides[0] == 0 for x in (*C, *V)):     # one matrix each, broadcast in time
            steady = (np.stack([c[0] for c in C]), np.stack([v[0] for v in V]))
        batches.append(AgentBatch(np.array(agents), groups, sizes,
                                  np.repeat(np.arange(sizes.size), sizes), starts, C, V, identity,
                                  extremes, steady))
    return batches


class Engine(NamedTuple):
    """What a design runs (:func:`resolve_engine`)."""

    name: str                          # "compiled", "numpy" or "reference"
    propagation: covariance.Propagation
    whole_loop: bool                   # the compiled design loop runs every step


def resolve_engine(engine: str, propagation: str, game: LQGame, observations: Observations,
                   solver: str = "native") -> Engine:
    """The one place that decides which code a design runs, from what the user
    asked (``engine``, ``propagation``) and the problem: ``"auto"`` is
    ``"compiled"`` where numba is installed (the ``[fast]`` extra) and ``"numpy"``
    otherwise, said once (:func:`sparselqg._optional.use_compiled`);
    ``propagation="auto"`` is ``"dense"`` up to a stacked size
    nN of ``covariance.DENSE_SIZE`` (128) and ``"structured"`` above; the whole
    loop runs compiled where the engine is compiled, the solver native, the
    propagation dense and every agent shares one sensor layout."""
    if engine not in ENGINES:
        raise SparseLQGError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    if propagation not in covariance.FORMULAS:
        raise SparseLQGError(
            f"propagation must be one of {sorted(covariance.FORMULAS)}, got {propagation!r}")
    name = engine
    if engine in ("auto", "compiled"):
        name = "compiled" if use_compiled(engine) else "numpy"
    if name == "reference" and propagation == "structured":
        raise SparseLQGError("engine='reference' is the literal Algorithm 1, with the "
                             "paper's dense matrices: propagation='structured' is not it")
    steps = covariance.propagation(propagation, name == "compiled",
                                   game.n_states * game.n_players)
    whole_loop = (name == "compiled" and solver == "native" and steps.formulas == "dense"
                  and len(set(observations.groups)) == 1)
    return Engine(name, steps, whole_loop)


def run_design(game: LQGame, strategy: NashStrategy, observations: Observations, prior_cov,
               choose: Callable[..., BatchGain], *, r_th: float = float("nan"),
               propagation: str = "auto", engine: str = "auto",
               store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
               store_stacked: bool = False, method: str = "") -> EstimatorDesign:
    """Propagate the stacked covariance with gains picked by ``choose``.

    ``choose(t, batch, Sigma_prior, C, V, states)`` gets a batch of agents that
    share their observation layout (:class:`AgentBatch`), their prior blocks
    (k, n, n), observation matrices (k, p, n) and noise covariances (k, p, p) at
    step t, and what it returned as ``states`` for the same agents at the
    previous step (``None`` at t = 0), which lets a solver warm-start. It
    returns a :class:`BatchGain`. ``propagation`` and ``engine`` choose the
    covariance steps (:func:`resolve_engine`; ``"reference"`` is refused here:
    the literal Algorithm 1 is :mod:`sparselqg.reference`).
    """
    _check_consistent(game, observations, strategy)
    resolved = resolve_engine(engine, propagation, game, observations)
    if resolved.name == "reference":
        raise SparseLQGError("engine='reference' is the literal Algorithm 1 of the "
                             "group-lasso design (design_estimator); this design runs "
                             "'compiled' or 'numpy'")
    _check_store(store)
    n, N = game.n_states, game.n_players
    P0 = _check_prior(prior_cov, n)
    batches = agent_batches(observations)
    whole_single = resolved.propagation.one_blas_thread(n * N)
    with single_blas_thread() if whole_single else contextlib.nullcontext():
        design = _design_loop(game, strategy, observations, P0, choose, resolved, batches,
                              store, store_stacked, r_th, method, whole_single)
    return _stamped(design, game, strategy, observations, P0)


def _design_loop(game, strategy, observations, P0, choose, engine, batches, store,
                 store_stacked, r_th, method, whole_single):
    """The loop of :func:`run_design` over t = 0..T (inputs already checked)."""
    predict, update = engine.propagation.predict, engine.propagation.update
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
    Sigma = covariance.initial_stacked_prior(P0, N)
    states = [None] * len(batches)
    blocks_prior = np.empty((T + 1, N, n, n)) if S_prior is not None else None
    trace_prior, trace_post, norm_post = (np.zeros((N, T + 1)) for _ in range(3))
    handed_back = [0]

    one_batch = len(batches) == 1 and np.array_equal(batches[0].agents, np.arange(N))

    def choose_step(t, own):
        """The gains of step t from the agents' prior blocks ``own`` (N, n, n), with
        their K, C and V (per agent, or stacked where one batch holds every agent in
        order); the step's rows of the stored series written."""
        gains, Cs, Vs = [None] * N, [None] * N, [None] * N
        for b, batch in enumerate(batches):
            C_t, V_t = batch.at(t)
            with contextlib.nullcontext() if whole_single else single_blas_thread(), \
                    _naming_row(batch.agents, t):
                g = choose(t, batch, own[batch.agents], C_t, V_t, states[b])
            states[b] = g.states
            handed_back[0] += g.handed_back
            for k, i in enumerate(batch.agents):
                gains[i], Cs[i], Vs[i] = g.K[k], C_t[k], V_t[k]
                used[i][t], lam[i][t] = g.used[k], g.lam[k]
                if K is not None:
                    K[i][t] = g.K[k]
                if K_star is not None:
                    K_star[i][t] = g.K_star[k]
        return (g.K, C_t, V_t) if one_batch else (gains, Cs, Vs)

    # the block formulas sum each block row while it is in cache: the overflow checks
    # then need no pass over the matrix
    folds_update = engine.propagation.folds_update
    row_sums = {"row_sums": np.zeros(N)} if folds_update else {}
    observing = start(lambda: None)
    step = []                           # the agents' prior blocks and their gains' future

    def begin_choice(prior, t, step):
        # once the prior's diagonal blocks are final, the agents' gains need only
        # them (a copy): they are chosen beside the rest of the prediction
        own = prior.reshape(N, n, N, n)[diagonal, :, diagonal, :]          # (N, n, n)
        step.extend((own, start(functools.partial(choose_step, t, own))))

    begin_choice(Sigma, 0, step)
    for t in range(T + 1):
        own, choice = step
        if stacked_prior is not None:
            stacked_prior[t] = Sigma
        trace_prior[:, t] = np.einsum("kaa->k", own)
        if blocks_prior is not None:
            blocks_prior[t] = own
        gains, Cs, Vs = help_until(choice)        # this thread takes agents too
        observing.result()              # the previous step's, before this one starts
        # the eigen-solves of the bound need only the prior blocks: beside the next
        # prediction's diagonal blocks (the gains kept both cores busy)
        observing = start(functools.partial(theorem.observe, t, own))
        step = []
        on_diagonal = functools.partial(begin_choice, t=t + 1, step=step)
        model = (game.A[t], game.B[t], strategy.Gamma[t], game.W[t], game.control_slices) \
            if t < T else None
        if folds_update:
            # the update folded into the next prediction (two products a block, not
            # four); the stacked posterior only if stored, and the agents' own blocks
            # after the prediction (the next gains need only its diagonal blocks)
            factors = covariance.posterior_factors(gains, Cs, Vs, engine.propagation.compiled)
            if stacked_post is not None:
                stacked_post[t] = update(Sigma.copy(), gains, Cs, Vs)
            prior_blocks = own
            if model is not None:
                Sigma = predict(Sigma, *model, posterior=factors, on_diagonal=on_diagonal,
                                **row_sums)
            own = covariance.posterior_blocks(prior_blocks, factors)
        else:
            Sigma = update(Sigma, gains, Cs, Vs)
            covariance.check_overflow(Sigma, t, "posterior", n)
            if stacked_post is not None:
                stacked_post[t] = Sigma
            own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]
            if model is not None:
                Sigma = predict(Sigma, *model, on_diagonal=on_diagonal)
        try:
            if folds_update and not np.isfinite(own).all():
                covariance.check_overflow(own.reshape(N * n, n), t, "posterior", n)
            if model is not None:
                covariance.check_overflow(Sigma, t + 1, "prior", n, **row_sums)
        except NotFiniteError:
            if step:
                step[1].exception()     # the gains end before the error is raised
            raise
        trace_post[:, t] = np.einsum("kaa->k", own)
        with np.errstate(over="ignore"):           # an overflowed norm is redone in _finish
            norm_post[:, t] = np.linalg.norm(own, axis=(1, 2))
        if S_post is not None:
            for i in range(N):
                S_post[i][t] = own[i]
    observing.result()
    if S_prior is not None:
        for i in range(N):
            S_prior[i][:] = blocks_prior[:, i]
    return _finish(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post, used, lam,
                   theorem.bound(), stacked_prior, stacked_post, r_th, method,
                   (engine.name, engine.propagation.formulas, handed_back[0]))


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
            stacked_prior, stacked_post, r_th, method, provenance) -> EstimatorDesign:
    """The design's outputs, read-only, with the theorem's verdict per agent and step;
    ``provenance`` is (engine, propagation formulas, problems handed back)."""
    max_lam = np.array([np.max(np.nan_to_num(x, nan=-np.inf), axis=1, initial=0.0)
                        for x in lam])
    guaranteed = max_lam <= bound            # NaN bounds compare False: never guaranteed
    norm_post = _rescaled_norms(norm_post, S_post)
    for series_list in (K, K_star, S_prior, S_post, used, lam):
        for a in series_list or ():
            a.setflags(write=False)
    return EstimatorDesign(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post,
                           used, lam, bound, guaranteed, stacked_prior, stacked_post,
                           r_th, method, *provenance)


def _warm_history(k: int, n: int, p: int, n_groups: int):
    """Warm starts for the compiled lasso design (a
    :class:`~sparselqg._compiled.WarmHistory`): per agent of a batch, its last
    ``WARM_HISTORY`` problems (M, S and λ, each scaled to unit norm) and the group
    norms of their minimisers, in rings that the compiled step reads and fills.
    The solver starts from the most similar problem: observation models that
    cycle (the formation game's resets repeat every few steps) make the previous
    step a poor guess. A warm start changes the cost of a solve, never its result."""
    from ._compiled import WarmHistory

    return WarmHistory(np.zeros((WARM_HISTORY, k, p * p + n * p + n_groups)),
                       np.zeros((WARM_HISTORY, k, n_groups)), np.zeros(k, dtype=np.int64))


def _solve_handed_back(history, j, M, S, groups, lam):
    """Agent j's problem that the compiled step handed back, solved by the
    globalised solver and remembered in ``history`` (if any); its minimiser's
    group norms."""
    M_units, S_units, lam_units = in_solver_units(M, S, lam)
    eta = solve_globalised(M_units, S_units, groups, lam_units).eta
    if history is not None:
        compiled().record(history.features, history.eta, history.filled, j, M, S, lam, eta)
    return eta


#: Up to this condition number of M, a reset decision round-off can flip is a tie
#: of the data (the block on its threshold), not the conditioning's doing.
WELL_CONDITIONED = 1e4


def _check_decisions(agent, t, lasso_norms, star_norms, r_th, condition,
                     find=uncertain_decision):
    """Refuse a step whose reset decision round-off could flip
    (:func:`sparselqg.gains.uncertain_decision`): M = CΣCᵀ + V too ill
    conditioned for double precision to tell on which side of r_th‖K*[ρ]‖ the
    lasso gain's block lies."""
    rho = find(lasso_norms, star_norms, r_th, condition)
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
    M_units, S_units, lam_units = in_solver_units(M, S, lam)
    return solve_globalised(M_units, S_units, groups, lam_units, norms).eta


@contextlib.contextmanager
def _naming(agent, t):
    """A solver failure (or an overflow in the solver, or an M that is not positive
    definite) names the agent and the step whose gain failed; the design loop's
    and the reference engine's (:mod:`sparselqg.reference`) one wording."""
    try:
        yield
    except (SolverError, NotFiniteError, NotPositiveDefiniteError) as exc:
        raise type(exc)(f"agent {agent} at t={t}: {exc}") from None


@contextlib.contextmanager
def _naming_row(agents, t):
    """An M = CΣCᵀ + V not positive definite in a batch's row
    (:func:`sparselqg.gains.not_definite`) names that row's agent and the step."""
    try:
        yield
    except NotPositiveDefiniteError as exc:
        if getattr(exc, "row", None) is None:
            raise
        raise NotPositiveDefiniteError(f"agent {agents[exc.row]} at t={t}: {exc}") from None


def _lasso_step(engine_name, solve_native, Sigma_prior, C, V, lam, batch, rings):
    """K*, the closed forms and (``solve_native``) the group lasso of a batch at one
    step, by the engine's code: :func:`sparselqg.lasso.solve_step` or its compiled
    twin, on the agents of each of ``rings`` (:class:`_AgentRings`) in a thread of
    its own. Returns the step's arrays and the rows left to the caller."""
    if engine_name == "numpy":
        step = solve_step(Sigma_prior, C, V, lam, batch.groups, solve_lasso=False)
        return step.S, step.M, step.K_star, step.star_norms, step.lasso_norms.copy(), \
            step.condition, np.flatnonzero(step.pending)
    from ._compiled import StepBuffers

    (k, n_groups), n, p = lam.shape, Sigma_prior.shape[1], C.shape[1]
    buffers = StepBuffers(np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p)),
                          np.empty((k, n_groups)), np.empty((k, n_groups)),
                          np.empty(k, dtype=np.int64), np.empty(k))
    lasso_batch = compiled().lasso_batch

    def agents(lo, hi, ring):           # first-axis slices: C-contiguous views, no copies
        return lambda: lasso_batch(Sigma_prior[lo:hi], C[lo:hi], V[lo:hi], lam[lo:hi],
                                   batch.sizes, solve_native, KKT_TOL, MAX_ITER, ring,
                                   StepBuffers(*(b[lo:hi] for b in buffers)),
                                   np.zeros(hi - lo, bool))

    run_shared([agents(lo, hi, ring) for (lo, hi), ring in zip(rings.ranges, rings.rings,
                                                                 strict=True)])
    _, pending = _rows_to_settle(buffers.status)
    return (buffers.S, buffers.M, buffers.K_star, buffers.star_norms, buffers.lasso_norms,
            buffers.condition, pending)


#: From this size of one agent's problem (n·p entries of its gain) a batch's
#: agents are split over threads (:mod:`sparselqg._parallel`); below it a
#: thread's start costs more than the agents' steps.
THREADED_AGENT_SIZE = 1024


#: A batch's agents are split in this many ranges per thread: the threads take
#: them one at a time (:func:`sparselqg._parallel.run_shared`), so one that starts
#: late, or whose agents solve faster, takes more.
RANGES_PER_THREAD = 2


class _AgentRings(NamedTuple):
    """A batch's agents in contiguous ranges, which the threads take one at a time,
    and each range's warm-start rings (:func:`_warm_history`)."""

    ranges: list                  # (start, stop) per range
    rings: list                   # a WarmHistory per range

    @classmethod
    def new(cls, k: int, n: int, p: int, n_groups: int):
        parts = RANGES_PER_THREAD * threads() if n * p >= THREADED_AGENT_SIZE else 1
        ranges = chunks(k, parts)
        return cls(ranges, [_warm_history(hi - lo, n, p, n_groups) for lo, hi in ranges])

    def of(self, j: int):
        """(the rings of agent j's range, j's row in them)."""
        for (lo, hi), ring in zip(self.ranges, self.rings, strict=True):
            if lo <= j < hi:
                return ring, j - lo
        raise IndexError(j)


def _rows_to_settle(status):
    """The one place where the compiled code's statuses become Python's: NOT_PD
    raises, and the rows UNCERTAIN (a decision round-off could flip:
    :func:`_check_decisions` raises) and PENDING (handed back: solved here) are
    returned, in that order."""
    from ._compiled import NOT_PD, PENDING, UNCERTAIN

    if (status == NOT_PD).any():
        raise not_definite(int(np.argmax(status == NOT_PD)))
    return np.flatnonzero(status == UNCERTAIN), np.flatnonzero(status == PENDING)


def lasso_chooser(strategy, observations, regularization, r_th, solver, engine="compiled"):
    """The group-lasso gain with the reset rule, as a chooser for :func:`run_design`.

    The design needs the decisions of eq. reset_rule, which the exact minimiser
    (convention 11: it is unique) determines. Per batch and step,
    :func:`_lasso_step` computes K*, settles the closed forms (K = 0 is optimal
    when every :math:`\\|2(SM)[\\rho]\\|_F \\le \\lambda_\\rho`; with every λ = 0 the
    minimiser is K*) and, compiled with the native solver, solves the rest
    exactly, warm-started from the agent's most similar recent problem. What it
    leaves (handed back, or every other problem with the numpy engine) is
    solved here by the globalised native solver, or, with ``solver="clarabel"``,
    by Clarabel. Then the decision guard and the reset rule (:mod:`sparselqg.gains`).
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    lam_all = _lambda_schedule(regularization, strategy, observations)
    lam_of_batch = {}
    compiled_native = engine == "compiled" and solver == "native"

    def choose(t, batch, Sigma_prior, C, V, previous):
        key = batch.agents.tobytes()
        if key not in lam_of_batch:
            lam_of_batch[key] = np.stack([lam_all[i] for i in batch.agents], axis=1)
        lam = lam_of_batch[key][t]
        (k, n_groups), n, p = lam.shape, Sigma_prior.shape[1], C.shape[1]
        rings = previous
        if rings is None and engine == "compiled":
            rings = _AgentRings.new(k, n, p, n_groups)
        S, M, K_star, star_norms, lasso_norms, condition, left = _lasso_step(
            engine, compiled_native, Sigma_prior, C, V, lam, batch, rings)
        for j in left:
            with _naming(batch.agents[j], t):
                if solver == "native":
                    ring, row = rings.of(j) if rings is not None else (None, 0)
                    lasso_norms[j] = _solve_handed_back(ring, row, M[j], S[j], batch.groups,
                                                        lam[j])
                else:
                    K = group_lasso_gain(Sigma_prior[j], C[j], V[j], batch.groups, lam[j],
                                         solver="clarabel")
                    lasso_norms[j] = _settled_by_native(block_norms(K, batch.starts),
                                                        star_norms[j], r_th, M[j], S[j],
                                                        batch.groups, lam[j])
        find = compiled().uncertain_decision if engine == "compiled" else uncertain_decision
        for j in range(k):
            _check_decisions(batch.agents[j], t, lasso_norms[j], star_norms[j], r_th,
                             condition[j], find)
        used = reset_decisions(lasso_norms, star_norms, r_th)
        K_reset = restore_blocks(K_star, used[:, batch.col_group])
        return BatchGain(K_reset, used, lam, K_star, rings,
                         len(left) if compiled_native else 0)

    return choose


def _compiled_design(game, strategy, observations, P0, batch, lam_all, r_th, store,
                     store_stacked, method) -> EstimatorDesign:
    """:func:`design_estimator` with the native solver through the compiled loop
    (:func:`sparselqg._compiled.design_loop.lasso_design`): the same steps as
    :func:`run_design` with :func:`lasso_chooser`, for agents sharing one layout.
    The problems the compiled solver hands back are solved here."""
    from ._compiled import DesignOutputs, Dynamics, Sensors, Settings, StepBuffers
    from ._compiled.blas import LAPACK_AVAILABLE
    from ._compiled.design_loop import lasso_design, prior_extremes

    T, n, N = game.horizon, game.n_states, game.n_players
    p, n_groups = batch.C[0].shape[1], len(batch.groups)

    def contiguous(x):
        return np.ascontiguousarray(x, dtype=float)

    def agent_axis(series):             # N × (T+1, ...) -> (T+1, N, ...), contiguous
        out = np.empty((series[0].shape[0], len(series), *series[0].shape[1:]))
        for j, x in enumerate(series):  # (np.stack copies a series constant in time,
            out[:, j] = x               # stride 0, twice as slowly)
        return out

    dynamics = Dynamics(*(contiguous(x) for x in (game.A, game.B, strategy.Gamma, game.W)),
                        covariance.control_starts(game.control_slices))
    # C order always: numba compiles the loop again for each layout it is given (a
    # constant λ's stride-0 series stacks in another one)
    lam = contiguous(np.stack(lam_all, axis=1))                   # (T+1, N, P)
    sensors = Sensors(agent_axis(batch.C), agent_axis(batch.V), lam, batch.sizes,
                      batch.identity)
    settings = Settings(float(r_th), KKT_TOL, MAX_ITER)

    theorem = _TheoremBound([batch], T, N, r_th)

    def output(name, *shape, needed=False):   # agent first: each agent's series one block
        kept = name in store or needed
        return np.zeros((N, T + 1, *shape)) if kept else np.zeros((0, 0, *shape))

    out = DesignOutputs(      # the Theorem's eigen-solves read the prior blocks
        output("K", n, p), output("K_star", n, p),
        output("Sigma_prior", n, n, needed=theorem.active), output("Sigma_post", n, n),
        *(np.zeros((T + 1 if store_stacked else 0, n * N, n * N)) for _ in range(2)),
        *(np.zeros((N, T + 1)) for _ in range(3)),
        np.zeros((T + 1, N, n_groups), dtype=bool))
    history = _warm_history(N, n, p, n_groups)
    step = StepBuffers(np.empty((N, n, p)), np.empty((N, p, p)), np.empty((N, n, p)),
                       np.empty((N, n_groups)), np.empty((N, n_groups)),
                       np.empty(N, dtype=np.int64), np.empty(N))
    given = np.zeros(N, dtype=bool)
    Sigma = covariance.initial_stacked_prior(P0, N)
    handed_back = 0

    def run_until(t, t_stop):           # steps t..t_stop-1, settling what is handed back
        nonlocal handed_back
        given[:] = False
        while (t := lasso_design(t, t_stop, Sigma, given, dynamics, sensors, settings,
                                 history, step, out)) < t_stop:
            with _naming_row(batch.agents, t):
                uncertain, pending = _rows_to_settle(step.status)
            for j in uncertain:           # raises: with the compiled test that flagged it
                _check_decisions(batch.agents[j], t, step.lasso_norms[j], step.star_norms[j],
                                 r_th, step.condition[j], compiled().uncertain_decision)
            for j in pending:
                handed_back += 1
                with _naming(batch.agents[j], t):
                    step.lasso_norms[j] = _solve_handed_back(history, j, step.M[j], step.S[j],
                                                             batch.groups, lam[t, j])
            given[:] = True           # every row of step t now has its minimiser's norms

    def extremes(t_lo, t_hi):           # the Theorem's eigen-solves of steps t_lo..t_hi-1
        if LAPACK_AVAILABLE:            # numpy's LAPACK: beside SciPy's at full speed
            return lambda: prior_extremes(out.prior, theorem.identity, t_lo, t_hi,
                                          theorem.Sigma_extremes)
        return lambda: [theorem.observe(t, out.prior[:, t]) for t in range(t_lo, t_hi)]

    # Nothing in the loop reads the eigen-solves: those of each part of the steps
    # run in a thread beside the next part, the last part's after the loop.
    bounds = sorted({0, T + 1, *(min(T, max(1, round((T + 1) * x))) for x in EIGEN_PARTS)})
    parts = list(itertools.pairwise(bounds))
    beside = []
    with single_blas_thread():
        try:
            for index, (lo, hi) in enumerate(parts):
                run_until(lo, hi)
                if theorem.active and index + 1 < len(parts):
                    beside.append(start(extremes(lo, hi)))
                elif theorem.active:
                    extremes(lo, hi)()
        finally:
            for future in beside:           # they end before anything is raised or read
                future.exception()
        for future in beside:
            future.result()

    def per_agent(x):                   # (N, T+1, ...): each agent's series, no copy
        return list(x) if x.shape[0] else None

    def agent_columns(x):               # (T+1, N, ...) -> each agent's (T+1, ...)
        return [np.ascontiguousarray(x[:, i]) for i in range(N)]

    stacked = (out.stacked_prior, out.stacked_post) if store_stacked else (None, None)
    return _finish(per_agent(out.K), per_agent(out.K_star),
                   per_agent(out.prior) if "Sigma_prior" in store else None,
                   per_agent(out.post), out.trace_prior, out.trace_post, out.norm_post,
                   agent_columns(out.used), agent_columns(lam), theorem.bound(), *stacked,
                   r_th, method, ("compiled", "dense", handed_back))


def problem_arguments(game, observations, prior_cov, *, who: str, then: str):
    """``(game, observations, prior_cov)`` of a design called with a
    :class:`~sparselqg.problem.Problem` in place of the game or with the loose
    arguments (:func:`sparselqg.problem.unpack`). Positional arguments never
    shift (decision 46): with a Problem, what follows the strategy is still
    ``observations, prior_cov``, so ``then`` (the next argument, e.g. the
    regularization) given third is refused, and so is a ``then`` given where
    ``prior_cov`` belongs (the loose form with ``prior_cov`` forgotten)."""
    if isinstance(game, Problem) and observations is not None \
            and not isinstance(observations, Observations):
        raise SparseLQGError(
            f"{who}: the {type(game).__name__} in place of the game brings the observations "
            f"and prior_cov, so the third argument is not the {then}: got "
            f"{_short(observations)}; pass {then}= by name")
    if prior_cov is not None and not _array_like(prior_cov):
        raise SparseLQGError(
            f"{who}: prior_cov (the covariance of the initial state, (n, n)) got "
            f"{_short(prior_cov)}: is prior_cov missing? The arguments are (game, strategy, "
            f"observations, prior_cov, {then}, ...), or a Scenario (a Problem) in place of "
            "the game")
    game, observations, prior_cov, _ = unpack(game, observations, prior_cov, who=who)
    return game, observations, prior_cov


def _array_like(value) -> bool:
    """Whether ``value`` could be a matrix (what ``prior_cov`` must be)."""
    return isinstance(value, np.ndarray | list | tuple | numbers.Real) or hasattr(value,
                                                                               "__array__")


def _short(value) -> str:
    """A value as an error shows it: its repr, cut at 80 characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_sensor_costs(sensor_costs, observations: Observations) -> list[np.ndarray]:
    """Per agent, a positive finite weight per sensor, (P_i,) each."""
    N = observations.n_agents
    if isinstance(sensor_costs, str) or not isinstance(sensor_costs, Sequence | np.ndarray) \
            or len(sensor_costs) != N:
        raise DimensionError(f"sensor_costs must hold one list of sensor costs per agent "
                             f"({N} agents), got {_short(sensor_costs)}")
    costs = []
    for i, agent_costs in enumerate(sensor_costs):
        P = observations.n_sensors(i)
        values = as_float_array(f"sensor_costs[{i}]", agent_costs)
        if values.shape != (P,):
            raise DimensionError(f"sensor_costs[{i}] has shape {values.shape}, expected "
                                 f"({P},): one cost per sensor of agent {i}")
        for rho, value in enumerate(values):
            if not np.isfinite(value) or value <= 0:
                raise SparseLQGError(f"sensor_costs[{i}][{rho}] (agent {i}, sensor {rho}) "
                                     f"must be a positive finite number, got {float(value)!r}")
        costs.append(values)
    return costs


class _GivenSchedule:
    """λ computed before the design (on the user's observations, sensor costs
    applied): the regularization that the engines then read."""

    def __init__(self, lam, label):
        self.lam, self._label = lam, label

    def __call__(self, t, agent, strategy):
        return self.lam[agent][t]

    def schedule(self, strategy, observations):
        return self.lam

    def label(self):
        return self._label


def _costed(regularization, strategy, observations, sensor_costs):
    """The regularization with every λ^{iρ}_t multiplied by sensor ρ's cost
    (the same schedule where no costs are given)."""
    if sensor_costs is None:
        return regularization
    costs = check_sensor_costs(sensor_costs, observations)
    lam = _lambda_schedule(regularization, strategy, observations)
    shown = "; ".join(", ".join(f"{c:g}" for c in agent) for agent in costs)
    return _GivenSchedule([lam_i * c for lam_i, c in zip(lam, costs, strict=True)],
                          f"{describe(regularization)}, sensor costs [{shown}]")


def whitened_observations(observations: Observations):
    """The observations in units of each sensor's own noise
    (:func:`sparselqg.gains.whiten`) and each agent's :math:`L^{-1}`, (T+1, p, p) or
    (p, p) where V is constant (then a constant C stays constant too)."""
    C, V, inverses = [], [], []
    constant = all(c.strides[0] == 0 and v.strides[0] == 0
                   for c, v in zip(observations.C, observations.V, strict=True))
    for c, v, groups in zip(observations.C, observations.V, observations.groups, strict=True):
        if constant:
            c, v = c[0], v[0]
        L_inverse = whitening_inverse(np.asarray(v), groups)
        c_white, v_white = whiten(c, v, L_inverse)
        C.append(c_white)
        V.append(v_white)
        inverses.append(L_inverse)
    whitened = Observations(C, V, observations.groups, observations.names,
                            horizon=observations.horizon if constant else None)
    return whitened, inverses


def _in_original_units(design: EstimatorDesign, inverses, method) -> EstimatorDesign:
    """A design on whitened observations with its gains :math:`K = \tilde K L^{-1}`
    (the covariances and decisions are the same in either coordinates)."""
    def mapped(gains):
        if gains is None:
            return None
        out = [K @ L_inverse for K, L_inverse in zip(gains, inverses, strict=True)]
        for K in out:
            K.setflags(write=False)
        return out

    return dataclasses.replace(design, K=mapped(design.K), K_star=mapped(design.K_star),
                               method=method, penalty="whitened")


def design_estimator(game: LQGame | Problem, strategy: NashStrategy,
                     observations: Observations | None = None, prior_cov=None,
                     regularization=None, r_th: float = 0.5, solver: str = "native",
                     propagation: str = "auto", *, engine: str = "auto",
                     store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
                     store_stacked: bool = False, penalty: str = "paper",
                     sensor_costs=None) -> EstimatorDesign:
    """Algorithm 1's estimation part: the sparse gains of every agent, offline.

    Parameters
    ----------
    game, strategy, observations
        The game, its feedback Nash strategy and every agent's observation model.
        ``game`` may be a :class:`~sparselqg.problem.Problem` (every Scenario is
        one), which brings the observations and ``prior_cov``: then pass the
        regularization by name, ``design_estimator(scenario, strategy,
        regularization=reg)`` (decision 46).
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
    propagation : {"auto", "dense", "structured"}
        The stacked covariance's formulas (same mathematics): ``"dense"`` the
        paper's stacked matrices, :math:`O((nN)^3)` per step; ``"structured"`` the
        block formulas, :math:`O(n^3N^2)`; ``"auto"`` dense up to nN = 128, where
        two dense products cost less, structured above.
    engine : {"auto", "compiled", "numpy", "reference"}
        Which code runs (see :mod:`sparselqg.design`): ``"compiled"`` (numba; the
        whole loop compiled where the agents share one sensor layout, the solver
        is native and the propagation dense), ``"numpy"`` (no numba),
        ``"reference"`` (the literal Algorithm 1 of :mod:`sparselqg.reference`,
        dense, slow); ``"auto"`` is ``"compiled"``. The result records it
        (``engine``, ``propagation``, ``handed_back``).
    store : sequence of str
        Which per-step arrays to keep (``"K"``, ``"K_star"``, ``"Sigma_prior"``,
        ``"Sigma_post"``); traces, norms, decisions and bounds are always kept.
    store_stacked : bool
        Also keep the full stacked covariances (memory ``2(T+1)(nN)^2``).
    penalty : {"paper", "whitened"}
        What the group lasso penalises (docs/penalty.md): ``"paper"`` the gain
        blocks :math:`\\|K[\\rho]\\|_F` (eq. lasso_sparse_estimation), which depend on
        the sensors' units; ``"whitened"`` the gain on the measurements in units of
        their own noise, :math:`\\|K[\\rho]L_\\rho\\|_F` with :math:`L_\\rho` the Cholesky
        factor of :math:`V_{\\rho\\rho}`: the design of the whitened model
        (:func:`sparselqg.gains.whiten`), so rescaling a sensor's output changes no
        decision and no covariance. The reset rule then compares the whitened
        blocks, and the Theorem's bound is NaN unless the whitened
        :math:`L^{-1}C` is I (convention 12). ``K`` and ``K_star`` are returned in
        the original units.
    sensor_costs : sequence of N sequences of float, optional
        Per agent, a weight per sensor (> 0) that multiplies its λ (a radar may
        cost more than odometry), in either penalty.

    Returns
    -------
    EstimatorDesign

    Raises
    ------
    SolverError
        Naming the agent and the step, where no group-lasso answer passes the
        optimality check (:func:`sparselqg.lasso.check_residual`), or where
        :math:`C\\Sigma C^\\top + V` is so ill conditioned that round-off could
        flip a reset decision (:func:`sparselqg.gains.uncertain_decision`).
    """
    game, observations, prior_cov = problem_arguments(
        game, observations, prior_cov, who="design_estimator", then="regularization")
    if regularization is None:
        raise SparseLQGError("design_estimator: regularization is missing: pass one, e.g. "
                             "regularization=ConstantRegularization(50.0)")
    if penalty not in PENALTIES:
        raise SparseLQGError(f"penalty must be one of {list(PENALTIES)}, got {penalty!r}")
    r_th = check_r_th(r_th)
    _check_consistent(game, observations, strategy)     # before the schedule reads them
    regularization = _costed(regularization, strategy, observations, sensor_costs)
    if penalty == "paper":
        warn_of_mixed_noise(observations)
        design = _lasso_design(game, strategy, observations, prior_cov, regularization, r_th,
                               solver, propagation, engine, store, store_stacked,
                               f"group lasso, {describe(regularization)}, solver {solver}")
        return _stamped(design, game, strategy, observations, prior_cov)
    # the λ of the user's observations (the adaptive rule reads them), then the
    # same design of the whitened model
    given = _GivenSchedule(_lambda_schedule(regularization, strategy, observations),
                           describe(regularization))
    whitened, inverses = whitened_observations(observations)
    method = f"group lasso (whitened), {describe(regularization)}, solver {solver}"
    design = _lasso_design(game, strategy, whitened, prior_cov, given, r_th, solver,
                           propagation, engine, store, store_stacked, method)
    # the whitened model's design, tied to the user's observations
    return _stamped(_in_original_units(design, inverses, method), game, strategy,
                    observations, prior_cov)


def mixed_noise(observations) -> tuple[int, int, int, int, float] | None:
    """The first agent, step and pair of its sensors (the noisiest, the most precise)
    whose noise variances (each sensor's mean variance, the trace of its block of V
    over its rows) differ by :data:`MIXED_NOISE_RATIO` or more, with their ratio; None
    where no agent's do."""
    for i, (V, slices) in enumerate(zip(observations.V, observations.group_slices,
                                        strict=True)):
        V = V[:1] if V.strides[0] == 0 else V          # a constant: one step is all
        level = np.stack([np.trace(V[:, sl, sl], axis1=1, axis2=2) / (sl.stop - sl.start)
                          for sl in slices], axis=1)                       # (steps, P_i)
        ratio = level.max(axis=1) / level.min(axis=1)
        mixed = ratio >= MIXED_NOISE_RATIO
        if mixed.any():
            t = int(np.argmax(mixed))
            return i, t, int(np.argmax(level[t])), int(np.argmin(level[t])), float(ratio[t])
    return None


def warn_of_mixed_noise(observations) -> None:
    """Warn once (:class:`~sparselqg.errors.ScenarioWarning`) where the paper's
    penalty meets sensors of one agent whose noise differs by 100x or more: it
    penalises the gain blocks ‖K[ρ]‖, small for a noisy sensor and large for a
    precise one, and so tends to keep the noisy sensors (docs/penalty.md)."""
    found = mixed_noise(observations)
    if found is None:
        return
    i, t, noisy, precise, ratio = found
    names = observations.names[i]
    warnings.warn(
        f"penalty='paper': agent {i}'s sensors {names[noisy]!r} and {names[precise]!r} have "
        f"noise variances {ratio:.3g} times apart (at t={t}); the paper's penalty on the "
        "gain blocks tends to keep the noisy sensor and drop the precise one: "
        "penalty='whitened' weighs each sensor in units of its own noise (docs/penalty.md)",
        ScenarioWarning, stacklevel=3)


def _lasso_design(game, strategy, observations, prior_cov, regularization, r_th, solver,
                  propagation, engine, store, store_stacked, method) -> EstimatorDesign:
    """The group-lasso design of these observations by the engine asked for."""
    resolved = resolve_engine(engine, propagation, game, observations, solver)
    if resolved.name == "reference":
        from . import reference

        _check_store(store)
        design = reference.design(game, strategy, observations, prior_cov, regularization,
                                  r_th, solver)
        return dataclasses.replace(design, method=method, penalty="paper")
    if resolved.whole_loop:
        _check_store(store)
        lam_all = _lambda_schedule(regularization, strategy, observations)
        try:
            design = _compiled_design(game, strategy, observations,
                                      _check_prior(prior_cov, game.n_states),
                                      agent_batches(observations)[0], lam_all, r_th, store,
                                      store_stacked, method)
            return dataclasses.replace(design, penalty="paper")
        except np.linalg.LinAlgError:
            pass    # a covariance overflowed: the loop below names the step where it did
    choose = lasso_chooser(strategy, observations, regularization, r_th, solver, resolved.name)
    design = run_design(game, strategy, observations, prior_cov, choose, r_th=r_th,
                        propagation=propagation, engine=resolved.name, store=store,
                        store_stacked=store_stacked, method=method)
    return dataclasses.replace(design, penalty="paper")
