"""Sensor schedules as estimator designs, and gains refitted to a chosen support.

A *schedule* says which sensors each agent uses at each step. A design built
from a schedule goes through the same loop as the group-lasso design
(:func:`~sparselqg.design.run_design`): the same stacked covariance prediction
(eq. prior_cov_update), the same Joseph-form update (eq. post_cov_update), and
so the same :func:`~sparselqg.simulate`, :func:`~sparselqg.expected_cost`,
metrics and figures. The schedules are

* :func:`dense`: every sensor at every step (the paper's λ = 0);
* :func:`periodic`: every sensor at every k-th step (t = 0, k, 2k, ...);
* :func:`round_robin`: one sensor per agent per step, in turn;
* :func:`random`: each sensor independently with probability p at each step;
* :func:`greedy`: at each step each agent adds, one at a time, the sensor that
  most reduces the trace of its own posterior covariance, up to a budget;
* :func:`from_design`: the support that another design chose (e.g. a
  group-lasso design), so that its gains can be refitted.

Given the support :math:`S` of agent i at step t (the columns of its used
sensors), the gain is one of (``gains=``)

``"paper"``
    the paper's reset rule (eq. reset_rule): the full-sensor optimal gain
    :math:`K^\\star = \\Sigma^- C^\\top (C\\Sigma^- C^\\top + V)^{-1}`
    (eq. alternating_kalman) on the used sensors, zero elsewhere;
``"refit"``
    the optimal gain for the sensors actually used,
    :math:`K_S = \\Sigma^- C_S^\\top (C_S \\Sigma^- C_S^\\top + V_S)^{-1}` on S, zero
    elsewhere.

Why the paper's gain is not optimal once some blocks are zeroed: the posterior
trace of a gain K, :math:`\\operatorname{tr}\\big((I-KC)\\Sigma^-(I-KC)^\\top +
KVK^\\top\\big)`, is a quadratic in K whose cross terms couple the blocks,
:math:`\\operatorname{tr}(K M K^\\top)` with :math:`M = C\\Sigma^- C^\\top + V`. The
blocks of :math:`K^\\star` are *jointly* optimal: each block :math:`K^\\star[\\rho]`
is the best one given that every other block is :math:`K^\\star[\\rho']`, and
compensates for the information those sensors bring (through the off-diagonal
blocks of M: sensors that see correlated parts of the state). Zero some
columns and the remaining blocks of :math:`K^\\star` still compensate for sensors
that are no longer there, so they no longer minimise the trace. The Joseph
form still gives the exact covariance of this suboptimal gain (it holds for any
gain), so the paper's design is evaluated correctly; the refit is the minimiser
of the posterior trace (indeed of the covariance, in the Loewner order) over
all gains supported on S. The two coincide when S is every sensor, or when M is
block diagonal across the used and the zeroed sensors.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._optional import EngineName
from .design import (
    AgentBatch,
    BatchGain,
    EstimatorDesign,
    batch_prior,
    problem_arguments,
    resolve_engine,
    run_design,
)
from .errors import DimensionError, SparseLQGError
from .gains import restore_blocks
from .game import LQGame
from .nash import NashStrategy
from .numerics import right_solve_spd
from .observation import Observations
from .problem import Problem

__all__ = [
    "GAINS",
    "Schedule",
    "dense",
    "periodic",
    "round_robin",
    "random",
    "greedy",
    "from_design",
    "paper_gain",
    "refit_gain",
    "schedule_chooser",
    "schedule_design",
    "refit_design",
]

#: A greedy candidate replaces the best one so far only if it lowers the
#: posterior trace by more than this fraction of what all sensors with the
#: optimal gain remove, :math:`\operatorname{tr}(K^\star S^\top)`, so that ties
#: (identical sensors) go to the lowest sensor index whatever the round-off.
TIE_RTOL = 1e-12


def paper_gain(S: np.ndarray, M: np.ndarray, K_star: np.ndarray,
               columns: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Eq. reset_rule: :math:`K^\\star` on the used columns, zero elsewhere.

    Parameters
    ----------
    S : (n, p) ndarray
        :math:`\\Sigma^- C^\\top`.
    M : (p, p) ndarray
        :math:`C\\Sigma^- C^\\top + V`.
    K_star : (n, p) ndarray
        :math:`K^\\star = S M^{-1}` (eq. alternating_kalman).
    columns : (p,) bool ndarray
        The columns of the used sensors.

    Returns
    -------
    (n, p) ndarray
    """
    return restore_blocks(K_star, columns)


def refit_gain(S: np.ndarray, M: np.ndarray, K_star: np.ndarray,
               columns: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The optimal gain supported on the used columns S, zero elsewhere.

    .. math::

        K_S = \\Sigma^- C_S^\\top (C_S\\Sigma^- C_S^\\top + V_S)^{-1} = S_{:,S}\\, M_{SS}^{-1},

    solved by Cholesky. With every column used it is :math:`K^\\star` itself.

    Parameters
    ----------
    S, M, K_star, columns
        As for :func:`paper_gain`.

    Returns
    -------
    (n, p) ndarray
    """
    if columns.all():
        return K_star
    K = np.zeros_like(K_star)
    cols = np.flatnonzero(columns)
    if cols.size:
        K[:, cols] = right_solve_spd(M[np.ix_(cols, cols)], S[:, cols], "M_SS")
    return K


#: A gain option: ``gain(S, M, K_star, columns) -> K`` (:func:`paper_gain`, :func:`refit_gain`).
Gain: TypeAlias = Callable[[np.ndarray, np.ndarray, np.ndarray, NDArray[np.bool_]],
                           NDArray[np.float64]]

#: The gain options by name.
GAINS: dict[str, Gain] = {"paper": paper_gain, "refit": refit_gain}

#: What a schedule's design loop takes from :func:`schedule_chooser`:
#: ``choose(t, batch, Sigma_prior, C, V, states) -> BatchGain``.
Chooser: TypeAlias = Callable[[int, AgentBatch, np.ndarray, np.ndarray, np.ndarray, list],
                              BatchGain]


def _check_gains(gains: str) -> None:
    if gains not in GAINS:
        raise SparseLQGError(f"gains must be one of {sorted(GAINS)}, got {gains!r}")


#: ``propagation=``: the covariance formulas (:func:`~sparselqg.design_estimator`).
Propagation: TypeAlias = Literal["auto", "dense", "structured"]


def _trace_change(K: np.ndarray, S: np.ndarray, M: np.ndarray) -> float:
    """:math:`\\operatorname{tr}\\Sigma^+ - \\operatorname{tr}\\Sigma^-` for gain K (Joseph form):
    :math:`-2\\operatorname{tr}(KS^\\top) + \\operatorname{tr}(KMK^\\top)` (eq. post_cov_update)."""
    return float(-2.0 * np.einsum("ab,ab->", K, S) + np.einsum("ab,bc,ac->", K, M, K))


class Schedule:
    """Which sensors each agent uses at each step.

    A schedule is immutable. :meth:`select` is called by the design loop for a
    batch of agents at step t; :meth:`check` once, before the loop.

    Attributes
    ----------
    name : str
        The schedule's kind (``"periodic"``, ...).
    parameter : int, float or None
        Its parameter (k, p, the budget), None if it has none.
    """

    name = ""

    @property
    def parameter(self) -> int | float | None:
        """Its parameter (k, p, the budget), None if it has none."""
        return None

    @property
    def label(self) -> str:
        """A readable name, e.g. ``"periodic k=3"``."""
        return self.name

    def check(self, observations: Observations) -> None:
        """Refuse observations that the schedule cannot serve (default: any is fine)."""

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        """The used sensors of a batch of agents at step t.

        Parameters
        ----------
        t : int
        batch : sparselqg.design.AgentBatch
            The agents (``batch.agents``) and their sensor groups.
        S, M, K_star : (k, n, p), (k, p, p), (k, n, p) ndarray
            As for :func:`paper_gain`, per agent of the batch.
        gain : callable
            The gain option (:data:`GAINS`), for schedules that look at the
            posterior they would give.

        Returns
        -------
        (k, P) bool ndarray
        """
        raise NotImplementedError


@dataclass(frozen=True)
class _Dense(Schedule):
    name = "dense"

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        return np.ones((len(batch.agents), len(batch.groups)), dtype=bool)


@dataclass(frozen=True)
class _Periodic(Schedule):
    k: int
    name = "periodic"

    @property
    def parameter(self) -> int | float:
        return self.k

    @property
    def label(self) -> str:
        return f"periodic k={self.k}"

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        return np.full((len(batch.agents), len(batch.groups)), t % self.k == 0)


@dataclass(frozen=True)
class _RoundRobin(Schedule):
    name = "round_robin"

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        used = np.zeros((len(batch.agents), len(batch.groups)), dtype=bool)
        used[:, t % len(batch.groups)] = True
        return used


@dataclass(frozen=True)
class _Random(Schedule):
    p: float
    entropy: int | tuple[int, ...]
    name = "random"

    @property
    def parameter(self) -> int | float:
        return self.p

    @property
    def label(self) -> str:
        return f"random p={self.p:g}"

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        # Agent i's draw at step t comes from its own stream (seed, i, t): it does
        # not depend on the horizon, the other agents or the order of evaluation.
        return np.stack([
            np.random.default_rng(np.random.SeedSequence(self.entropy, spawn_key=(int(i), t)))
            .random(len(batch.groups)) < self.p
            for i in batch.agents])


@dataclass(frozen=True)
class _Greedy(Schedule):
    budget: int
    name = "greedy"

    @property
    def parameter(self) -> int | float:
        return self.budget

    @property
    def label(self) -> str:
        return f"greedy budget={self.budget}"

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        groups = np.asarray(batch.groups)
        P = groups.size
        used = np.zeros((len(batch.agents), P), dtype=bool)
        for j in range(len(batch.agents)):
            scale = TIE_RTOL * abs(_trace_change(K_star[j], S[j], M[j]))
            for _ in range(min(self.budget, P)):
                best, best_value = -1, np.inf
                for rho in np.flatnonzero(~used[j]):
                    trial = used[j].copy()
                    trial[rho] = True
                    value = _trace_change(gain(S[j], M[j], K_star[j], np.repeat(trial, groups)),
                                          S[j], M[j])
                    if value < best_value - scale:
                        best, best_value = int(rho), value
                used[j, best] = True
        return used


@dataclass(frozen=True, eq=False)
class _FromDesign(Schedule):
    design: EstimatorDesign
    name = "from_design"

    @property
    def label(self) -> str:
        return f"support of ({self.design.method})" if self.design.method else self.name

    def check(self, observations: Observations) -> None:
        used = self.design.used
        if len(used) != observations.n_agents:
            raise DimensionError(f"design.used has {len(used)} agents, the observations "
                                 f"{observations.n_agents}")
        horizon = observations.horizon
        for i, u in enumerate(used):
            # constant observations (no horizon of their own) fit any number of steps
            steps = u.shape[0] if horizon is None else horizon + 1
            expected = (steps, observations.n_sensors(i))
            if u.shape != expected:
                raise DimensionError(f"design.used[{i}] has shape {u.shape}, expected "
                                     f"{expected} (T+1, P_{i})")

    def select(self, t: int, batch: AgentBatch, S: np.ndarray, M: np.ndarray,
               K_star: np.ndarray, gain: Gain) -> NDArray[np.bool_]:
        return np.stack([self.design.used[i][t] for i in batch.agents])


def dense() -> Schedule:
    """Every sensor at every step: with either gain option, the paper's λ = 0 design."""
    return _Dense()


def _check_integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        kind = "a positive" if minimum == 1 else "a non-negative"
        raise SparseLQGError(f"{name} must be {kind} integer, got {value!r}")
    return int(value)


def periodic(k: int) -> Schedule:
    """Every sensor at steps t = 0, k, 2k, ..., none in between.

    Parameters
    ----------
    k : int >= 1
        The period; ``periodic(1)`` is :func:`dense`.
    """
    return _Periodic(_check_integer("periodic: k", k, 1))


def round_robin() -> Schedule:
    """One sensor per agent per step, in turn: agent i uses sensor ``t mod P_i`` at step t."""
    return _RoundRobin()


def random(p: float, seed: int | np.random.Generator = 0) -> Schedule:
    """Each sensor of each agent independently with probability p at each step.

    Parameters
    ----------
    p : float in [0, 1]
    seed : int or numpy.random.Generator
        Agent i's draw at step t is ``P_i`` uniforms from
        ``SeedSequence(seed, spawn_key=(i, t))``: the same seed gives the same
        schedule, whatever the horizon, the other agents or the gains. A
        Generator is read once, here, for entropy.
    """
    if isinstance(p, bool) or not isinstance(p, numbers.Real) or not 0.0 <= p <= 1.0:
        raise SparseLQGError(f"random: p must be a probability in [0, 1], got {p!r}")
    if isinstance(seed, np.random.Generator):
        entropy = tuple(int(v) for v in seed.integers(0, 2**63, size=4))
    else:
        entropy = _check_integer("random: seed", seed, 0)
    return _Random(float(p), entropy)


def greedy(budget: int) -> Schedule:
    """Greedy sensor selection by the trace of each agent's own posterior covariance.

    At each step each agent starts from no sensor and adds, one at a time, the
    sensor whose addition gives the smallest trace of its own posterior
    covariance :math:`\\Sigma^i_t` (Joseph form, eq. post_cov_update) from its
    prior block :math:`\\Sigma^{i-}_t`, with the gain option the design uses on
    the sensors chosen so far (so with ``"refit"`` it is the classic greedy of
    sensor scheduling, the optimal posterior
    :math:`\\Sigma^- - \\Sigma^- C_S^\\top M_{SS}^{-1} C_S\\Sigma^-`). It adds
    ``min(budget, P_i)`` sensors, even when an addition does not help; ties go
    to the lowest sensor index (:data:`TIE_RTOL`).

    Parameters
    ----------
    budget : int >= 0
        Sensors per agent per step; ``budget >= P_i`` gives :func:`dense`.
    """
    return _Greedy(_check_integer("greedy: budget", budget, 0))


def from_design(design: EstimatorDesign) -> Schedule:
    """The sensors another design used at each step (``design.used``).

    With ``gains="refit"`` this refits a group-lasso design's gains to the
    support it chose (:func:`refit_design`); with ``gains="paper"`` it
    reproduces the group-lasso design itself.
    """
    if not isinstance(design, EstimatorDesign):
        raise SparseLQGError(f"from_design needs an EstimatorDesign, got {type(design).__name__}")
    return _FromDesign(design)


def schedule_chooser(schedule: Schedule, gains: Literal["paper", "refit"] = "paper",
                     engine: EngineName = "compiled") -> Chooser:
    """A gain chooser for :func:`~sparselqg.design.run_design` from a schedule.

    At each step the agents' :math:`S, M, K^\\star` come from
    :func:`~sparselqg.design.batch_prior` (compiled, or numpy with
    ``engine="numpy"``); the schedule picks the used sensors and the gain option
    (:data:`GAINS`) the gain on them. No λ applies (NaN), and the theorem's
    bound is NaN.
    """
    _check_gains(gains)
    if not isinstance(schedule, Schedule):
        raise SparseLQGError(f"schedule must be a sparselqg.schedules.Schedule, got "
                             f"{type(schedule).__name__}")
    gain = GAINS[gains]

    def choose(t: int, batch: AgentBatch, Sigma_prior: np.ndarray, C: np.ndarray,
               V: np.ndarray, states: list) -> BatchGain:
        S, M, K_star = batch_prior(Sigma_prior, C, V, engine=engine)
        used = schedule.select(t, batch, S, M, K_star, gain)
        columns = np.repeat(used, batch.groups, axis=1)
        K = np.stack([gain(S[j], M[j], K_star[j], columns[j]) for j in range(len(used))])
        return BatchGain(K, used, np.full(used.shape, np.nan), K_star, [None] * len(used))

    return choose


def schedule_design(game: LQGame | Problem, strategy: NashStrategy,
                    observations: Observations | None = None, prior_cov: ArrayLike | None = None,
                    schedule: Schedule | None = None, gains: Literal["paper", "refit"] = "paper",
                    propagation: Propagation = "auto", *, engine: EngineName = "auto",
                    store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
                    store_stacked: bool = False) -> EstimatorDesign:
    """The estimator design of a sensor schedule, through the design loop of Algorithm 1.

    Parameters
    ----------
    game, strategy, observations, prior_cov
        As for :func:`~sparselqg.design_estimator`: a Problem (a Scenario) in
        place of the game brings the observations and ``prior_cov``, and then the
        schedule is passed by name, ``schedule_design(scenario, strategy,
        schedule=periodic(2))`` (decision 46).
    schedule : Schedule
        :func:`dense`, :func:`periodic`, :func:`round_robin`, :func:`random`,
        :func:`greedy` or :func:`from_design`.
    gains : {"paper", "refit"}
        ``"paper"``: :math:`K^\\star[\\rho]` on the used sensors (eq. reset_rule);
        ``"refit"``: the optimal gain for the used sensors,
        :math:`\\Sigma^- C_S^\\top(C_S\\Sigma^- C_S^\\top + V_S)^{-1}` (see the
        module docstring for why they differ).
    propagation, store, store_stacked
        As for :func:`~sparselqg.design_estimator`.
    engine : {"auto", "compiled", "numpy"}
        As for :func:`~sparselqg.design_estimator` (the literal ``"reference"``
        is the group-lasso design's only).

    Returns
    -------
    EstimatorDesign
        ``used`` is the schedule; ``lam`` and ``bound`` are NaN.

    Notes
    -----
    A schedule has no penalty, so neither ``penalty=`` nor ``sensor_costs=`` of
    :func:`~sparselqg.design_estimator` applies: every schedule here is
    already unit-free (a rescaled sensor gives the same covariances), and
    :func:`greedy` counts sensors, not their costs (decision 47).

    Examples
    --------
    Every sensor at every third step, on the formation game (a Scenario brings its
    observations and prior):

    >>> import sparselqg as sl
    >>> from sparselqg import schedules
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=30)
    >>> strategy = sl.solve_feedback_nash(sc.game)
    >>> design = schedules.schedule_design(sc, strategy, schedule=schedules.periodic(3))
    >>> design.used[0][:4].astype(int).tolist()          # robot 0, steps 0-3
    [[1, 1, 1], [0, 0, 0], [0, 0, 0], [1, 1, 1]]
    >>> round(design.overall_usage(), 3)
    0.333
    """
    game, observations, prior_cov = problem_arguments(
        game, observations, prior_cov, who="schedule_design", then="schedule")
    if schedule is None:
        raise SparseLQGError("schedule_design: schedule is missing: pass one, e.g. "
                             "schedule=sparselqg.schedules.periodic(2)")
    resolved = resolve_engine(engine, propagation, game, observations)
    # a schedule's engine resolves to "compiled" or "numpy" ("reference" is refused)
    choose = schedule_chooser(schedule, gains, cast(EngineName, resolved.name))
    schedule.check(observations)
    return run_design(game, strategy, observations, prior_cov, choose,
                      propagation=propagation, engine=engine, store=store,
                      store_stacked=store_stacked,
                      method=f"schedule {schedule.label}, gains {gains}")


def refit_design(game: LQGame | Problem, strategy: NashStrategy,
                 observations: Observations | None = None, prior_cov: ArrayLike | None = None,
                 design: EstimatorDesign | None = None, propagation: Propagation = "auto", *,
                 engine: EngineName = "auto",
                 store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
                 store_stacked: bool = False) -> EstimatorDesign:
    """A design's support (e.g. the group lasso's) with the optimal gains on it.

    ``schedule_design(..., from_design(design), gains="refit")``: at every step
    each agent uses exactly the sensors that ``design`` used, with the gain
    :math:`\\Sigma^- C_S^\\top(C_S\\Sigma^- C_S^\\top + V_S)^{-1}` computed from its
    own (refitted) prior covariance. The sensor usage is the same as
    ``design``'s. A Problem in place of the game works as for :func:`schedule_design`.
    """
    game, observations, prior_cov = problem_arguments(
        game, observations, prior_cov, who="refit_design", then="design")
    if design is None:
        raise SparseLQGError("refit_design: design (the EstimatorDesign whose support is "
                             "refitted) is missing: pass design=")
    return schedule_design(game, strategy, observations, prior_cov, from_design(design),
                           gains="refit", propagation=propagation, engine=engine,
                           store=store, store_stacked=store_stacked)
