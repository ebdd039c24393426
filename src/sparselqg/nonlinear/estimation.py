"""The paper's sparse estimation design about a nonlinear game's nominal trajectory.

The iterative LQ game solver ends with the LQ game of the deviations
:math:`\\delta x = x - \\bar x`, :math:`\\delta u = u - \\bar u` about the converged
nominal (:attr:`ILQResult.lq_game`: time-varying :math:`A_t, B_t`, the process noise
W of the :class:`NonlinearGame`) and its feedback strategy
:math:`\\delta u_t = -\\Gamma_t \\delta x_t - \\alpha_t` (:attr:`ILQResult.lq_strategy`).
Linearising every sensor about the same nominal (:meth:`NonlinearObservations.linearize`)
gives a time-varying LQG game, and :func:`sparselqg.design_estimator` designs it:
the one design of the package, with its engines, penalties and regularisations.

An estimator of δx and one of x differ by the known :math:`\\bar x_t` alone, so they
have the same error, covariances and gains.

Three designs (``linearization=``; :func:`sparselqg.nonlinear.design_about_nominal`
adds a fourth, its default, the iterated design audited by its own Monte Carlo):

* ``"first_order"``: :math:`C^i_t = \\partial h^i/\\partial x(\\bar x_t)` and the sensors'
  V: the design of the closed loop to first order about the nominal. Its predicted
  covariances are over-confident where a sensor's curvature over the agent's spread
  is not small against the noise (docs/nonlinear_estimation.md).
* ``"statistical"``: every sensor linearised statistically over each
  agent's spread (:meth:`NonlinearObservations.linearize_statistically`: the error's
  prior covariance :math:`\\Sigma^{i-}_t` and the covariance of its estimate about the
  nominal, from the exact moments of the linearised closed loop), which gives the
  regression matrix :math:`C^i_t` and an added noise :math:`\\Omega^i_t`, the covariance
  of the linearisation's residual. The spreads are the design's own, so the design is
  a fixed point: made first to first order, then :data:`STATISTICAL_PASSES` times
  about the spreads of the design before. The group lasso and the stacked covariance
  see each sensor as it behaves, and the closed loop (the gains on the innovation at
  the agent's prior, unchanged) meets the predicted covariances
  (:mod:`sparselqg.nonlinear.closed_loop`'s consistency check) while the estimate
  stays in the spread the gain was designed over. A linear sensor keeps its
  first-order C and V exactly.
* ``"iterated"``: the statistical design's decisions, with the optimal
  gains on the sensors each agent reads (:func:`sparselqg.schedules.refit_design`) and
  an iterated update online wherever a nonlinear sensor is read
  (:mod:`sparselqg.nonlinear.iterated`: Gauss–Newton on the read, from the design's
  gain step, with the design's Σ⁻ and V + Ω). An estimate that one gain step leaves
  far from the posterior, where the prior is wide against a precise read, is brought
  to it; the refitted design's covariances are the ones such a filter meets (the
  iteration's fixed point has the optimal gain of the read sensors). Where no sensor is
  nonlinear over the spread it is the statistical design itself, so a linear game in
  nonlinear form still gives the linear design bit for bit.

Which LQ game the design gets: ``result.lq_game`` itself. The design reads a
game's :math:`A_t, B_t, W_t` (the error covariance's prediction) and the strategy's
Γ (the closed loop of the prediction, and the control-adaptive λ); the optimal gain
:math:`K^\\star = \\Sigma C^\\top (C\\Sigma C^\\top + V)^{-1}` is the Kalman gain and reads
no cost. The Q and R of ``lq_game`` carry the solver's second-order dynamics term and
any damping: they made Γ, and no design number depends on them; the strategy's
fingerprint ties it to exactly this game, so no other game would be accepted with it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import offsets
from ..design import EstimatorDesign, design_estimator
from ..errors import DimensionError, ScenarioWarning, SparseLQGError
from ..game import LQGame
from ..observation import Observations
from ..schedules import refit_design
from ..simulate.moments import joint_moments
from ..simulate.play import validate_play
from .fused import Gate
from .game import NonlinearGame
from .ilq import ILQResult
from .iterated import IteratedUpdate
from .sensors import NonlinearObservations

__all__ = ["NonlinearDesign", "linearized_design", "design_gates", "design_iterations",
           "nonlinear_sensors", "any_nonlinear", "LINEARIZED", "ITERATED", "STATISTICAL_PASSES",
           "GATE_PROBABILITY"]

#: The designs :func:`linearized_design` makes (module docstring).
LINEARIZED = ("iterated", "statistical", "first_order")

#: The designs whose agents iterate their update of a nonlinear read: the iterated one and
#: the audited one (:func:`sparselqg.nonlinear.design_about_nominal`'s default), which is
#: an iterated design on the sensors its audit kept.
ITERATED = ("iterated", "audited")

#: The statistical design's passes after the first-order one, each about the spreads
#: of the design before (the decisions settle within two on the formation).
STATISTICAL_PASSES = 3

#: The gate on a nonlinear sensor's innovation (:func:`design_gates`): the χ²_p quantile
#: of this probability, p the sensor's rows. A read beyond it (on the formation: where
#: the estimate has left the spread the gain was designed over) moves the estimate as
#: one on its boundary would, never further; one Gaussian read in a hundred is shrunk,
#: by little. Chosen on the formation (BENCHMARKS.md, issue 30): 0.99 against 1 - 1e-4
#: and 1 - 1e-6, and against dropping the read instead.
GATE_PROBABILITY = 0.99


@dataclass(frozen=True, eq=False)
class NonlinearDesign:
    """The sparse estimation design about a nominal trajectory.

    Attributes
    ----------
    design : EstimatorDesign
        The gains K^i_t, the decisions ``used``, the predicted covariances.
    result : ILQResult
        The nominal, its strategy and linearised game.
    sensing : NonlinearObservations
    observations : Observations
        The sensors linearised about the nominal (C^i_t time-varying, T+1 steps).
    game : LQGame
        The linearised game the design used (``result.lq_game``).
    prior_cov : (n, n) ndarray
        The covariance of x_0 about ``x0_mean``.
    x0_mean : (n,) ndarray
        Every agent's common prior mean (convention 2): the nominal's x̄_0.
    linearization : str
        ``"audited"``, ``"iterated"``, ``"statistical"`` or ``"first_order"``
        (:data:`sparselqg.nonlinear.design.DESIGNS`).
    nonlinear_game : NonlinearGame or None
        The game whose nominal this is, when given to
        :func:`~sparselqg.nonlinear.design_about_nominal` (the closed loop plays its
        dynamics and costs).
    left_out : tuple of (int, str)
        The (agent, sensor name) pairs the audit left out of the sensors the design was
        asked for, in the order it chose them (:mod:`sparselqg.nonlinear.audit`);
        ``sensing`` holds the sensors kept.
    """

    design: EstimatorDesign
    result: ILQResult
    sensing: NonlinearObservations
    observations: Observations
    game: LQGame
    prior_cov: np.ndarray
    x0_mean: np.ndarray
    nonlinear_game: NonlinearGame | None = None
    linearization: str = "iterated"
    left_out: tuple[tuple[int, str], ...] = ()

    @property
    def horizon(self) -> int:
        return self.game.horizon

    @property
    def n_agents(self) -> int:
        return self.sensing.n_agents

    def used_on(self, names: Sequence[Sequence[str]]) -> list[NDArray[np.bool_]]:
        """Each agent's reads (T+1, len(names[i])) of the sensors named, by name: False
        at every step for a sensor the design does not have (one its audit left out),
        so that designs of one list of sensors line up whatever the audit kept."""
        if len(names) != self.n_agents:
            raise DimensionError(f"used_on: names must list {self.n_agents} agents' sensors, "
                                 f"got {len(names)}")
        used = []
        for i, asked in enumerate(names):
            own = np.asarray(self.design.used[i], dtype=bool)
            column = {name: k for k, name in enumerate(self.sensing.names[i])}
            if missing := set(column) - set(asked):
                raise SparseLQGError(f"used_on: agent {i}'s sensors {sorted(missing)} are "
                                     "not among the names given")
            used.append(np.stack([own[:, column[name]] if name in column
                                  else np.zeros(own.shape[0], dtype=bool) for name in asked],
                                 axis=1))
        return used

    def gates(self, probability: float = GATE_PROBABILITY) -> list[Gate | None]:
        """Each agent's gate on its nonlinear sensors (:func:`design_gates`): the one
        :func:`~sparselqg.nonlinear.closed_loop.monte_carlo` plays with by default, and
        :meth:`sparselqg.AgentEstimator.from_design` deploys."""
        return design_gates(self, probability)

    def iterations(self) -> list[IteratedUpdate | None]:
        """Each agent's iterated update (:func:`design_iterations`): the one
        :func:`~sparselqg.nonlinear.closed_loop.monte_carlo` plays and
        :meth:`sparselqg.AgentEstimator.from_design` deploys."""
        return design_iterations(self)

    def __repr__(self) -> str:
        return (f"NonlinearDesign(N={self.n_agents}, T={self.horizon}, sensor usage "
                f"{self.design.overall_usage():.3f}, {self.design.method}, {self.linearization})")


def linearized_design(result: ILQResult, sensing: NonlinearObservations,
                      prior_cov: ArrayLike, *, regularization: Any = None,
                      game: NonlinearGame | None = None,
                      linearization: Literal["iterated", "statistical",
                                             "first_order"] = "iterated",
                      **design_estimator_kwargs: Any) -> NonlinearDesign:
    """Design every agent's sparse estimator about ``result``'s nominal, with its sensors
    linearised as ``linearization`` says: ``"iterated"``, ``"statistical"`` or
    ``"first_order"`` (module docstring). The parameters are
    :func:`sparselqg.nonlinear.design_about_nominal`'s, the user's entry point, which
    adds the audited design (its default) and checks them here."""
    if not isinstance(result, ILQResult):
        raise SparseLQGError("design_about_nominal needs an ILQResult (from solve_ilq_game), "
                             f"got {type(result).__name__}")
    if not isinstance(sensing, NonlinearObservations):
        raise SparseLQGError("design_about_nominal needs a NonlinearObservations, got "
                             f"{type(sensing).__name__}")
    if sensing.n_agents != result.lq_game.n_players:
        raise DimensionError(f"the game has {result.lq_game.n_players} players but the sensing "
                             f"describes {sensing.n_agents} agents")
    if game is not None:
        check_same_game(game, result)
    if not result.converged:
        warnings.warn(f"design_about_nominal: the nominal did not converge ({result.reason}); "
                      "the design is about a trajectory that is no equilibrium",
                      ScenarioWarning, stacklevel=2)
    if linearization not in LINEARIZED:
        raise SparseLQGError(f"linearization must be one of {list(LINEARIZED)}, got "
                             f"{linearization!r}")

    def design(observations: Observations, last: bool) -> EstimatorDesign:
        if last:
            return design_estimator(result.lq_game, result.lq_strategy, observations,
                                    prior_cov, regularization=regularization,
                                    **design_estimator_kwargs)
        # a pass before the last keeps what the next one's spreads need and warns not:
        # the last pass says what there is to say about the design it returns
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            return design_estimator(result.lq_game, result.lq_strategy, observations,
                                    prior_cov, regularization=regularization,
                                    **{**design_estimator_kwargs,
                                       "store": ("K", "Sigma_prior")})
    observations = sensing.linearize(result.x, start=result.start)
    passes = 0 if linearization == "first_order" else STATISTICAL_PASSES
    made = design(observations, last=not passes)
    for k in range(passes):
        observations = sensing.linearize_statistically(
            result.x, _spreads(result, observations, made, prior_cov), start=result.start)
        made = design(observations, last=k == passes - 1)
    if linearization == "iterated" and any_nonlinear(observations, sensing):
        made = _refitted(result, observations, prior_cov, made, design_estimator_kwargs)
    return NonlinearDesign(made, result, sensing, observations, result.lq_game,
                           np.array(prior_cov, dtype=float), np.array(result.x[0]), game,
                           linearization)


def _spreads(result: ILQResult, observations: Observations, design: EstimatorDesign,
             prior_cov: ArrayLike) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Each agent's (Σ^{i-}_t, D^i_t): its prior error covariance and that of its prior
    estimate about the nominal, :math:`D = \\operatorname{Cov}(\\delta x) - \\Sigma^{i-}`
    (an estimate uncorrelated with its error), the state's deviation δx = x - x̄ from the
    exact moments of the linearised closed loop (:func:`sparselqg.expected_cost`'s)."""
    n = result.lq_game.n_states
    play = validate_play(result.lq_game, result.lq_strategy, observations, design, np.zeros(n),
                         prior_cov, who="design_about_nominal")
    state = np.stack([cov[:n, :n] for _, cov in joint_moments(play)])   # (T+1, n, n)
    assert design.Sigma_prior is not None, "a pass before the last stores it"
    return [(np.asarray(S), state - np.asarray(S)) for S in design.Sigma_prior]


#: The options of :func:`sparselqg.design_estimator` that the refit takes too.
REFIT_KEYS = ("propagation", "engine", "store", "store_stacked")


def _refitted(result: ILQResult, observations: Observations, prior_cov: ArrayLike,
              made: EstimatorDesign, kwargs: dict[str, Any]) -> EstimatorDesign:
    """``made`` with the optimal gains on its support and their covariances
    (:func:`sparselqg.schedules.refit_design`), its decisions, λ and the theorem's bound
    (the group lasso's) kept."""
    refit = refit_design(result.lq_game, result.lq_strategy, observations, prior_cov,
                         design=made, **{key: kwargs[key] for key in REFIT_KEYS if key in kwargs})
    return replace(made, K=refit.K, K_star=refit.K_star, Sigma_prior=refit.Sigma_prior,
                   Sigma_post=refit.Sigma_post, trace_prior=refit.trace_prior,
                   trace_post=refit.trace_post, norm_post=refit.norm_post,
                   Sigma_stacked_prior=refit.Sigma_stacked_prior,
                   Sigma_stacked_post=refit.Sigma_stacked_post,
                   method=f"{made.method}, gains refitted on its support")


def check_same_game(game: object, result: ILQResult) -> None:
    """Refuse a game that cannot be the one ``result`` solved."""
    if not isinstance(game, NonlinearGame):
        raise SparseLQGError(f"game must be the NonlinearGame that result solved, got "
                             f"{type(game).__name__}")
    lq = result.lq_game
    sizes = (game.horizon, game.state_dims, game.control_dims)
    solved = (lq.horizon, lq.state_dims, lq.control_dims)
    if sizes != solved:
        raise DimensionError(f"game has horizon, state_dims, control_dims {sizes}, but the "
                             f"result was solved for {solved}")
    W = np.zeros((game.n_states,) * 2) if game.W is None else game.W
    if not np.array_equal(np.broadcast_to(W, lq.W.shape), lq.W):
        raise SparseLQGError("game's W is not the W of the game the result was solved for")


def design_gates(nl_design: NonlinearDesign, probability: float = GATE_PROBABILITY
                 ) -> list[Gate | None]:
    """Each agent's :class:`~sparselqg.nonlinear.fused.Gate` on the sensors that the
    design found nonlinear over its spread (those with an added noise Ω, a statistical
    design's), or None where it has none: sensor ρ's limit is the χ²_{p_ρ} quantile of
    ``probability``, its innovation covariance the design's own,
    :math:`S_t = C_t \\Sigma^{i-}_t C_t^\\top + V_t + \\Omega_t` (its block ρ). A linear
    sensor is never gated, so a linear game's closed loop is simulate's."""
    from scipy.stats import chi2

    design, observations, sensing = nl_design.design, nl_design.observations, nl_design.sensing
    if design.Sigma_prior is None:
        return [None] * sensing.n_agents
    gates: list[Gate | None] = []
    for i, groups in enumerate(sensing.groups):
        C, V = np.asarray(observations.C[i]), np.asarray(observations.V[i])
        S = C @ np.asarray(design.Sigma_prior[i]) @ np.swapaxes(C, -1, -2) + V
        nonlinear = nonlinear_sensors(observations, sensing, i)
        inverse, member = np.zeros_like(S), np.zeros((S.shape[-1], len(groups)))
        limit = np.full(len(groups), np.inf)
        for k, rows in enumerate(offsets(groups)):
            inverse[:, rows, rows] = np.linalg.inv(S[:, rows, rows])
            member[rows, k] = 1.0
            if nonlinear[k]:
                limit[k] = chi2.ppf(probability, rows.stop - rows.start)
        gates.append(Gate(inverse, member, limit) if np.isfinite(limit).any() else None)
    return gates


def design_iterations(nl_design: NonlinearDesign) -> list[IteratedUpdate | None]:
    """Each agent's :class:`~sparselqg.nonlinear.iterated.IteratedUpdate` in an
    ``"iterated"`` or ``"audited"`` design: its Σ⁻_t and V + Ω_t, and the steps at which it reads a
    sensor the design found nonlinear; None for an agent that never does, and for
    every agent of another design (its filter takes one gain step)."""
    design, observations, sensing = nl_design.design, nl_design.observations, nl_design.sensing
    if nl_design.linearization not in ITERATED or design.Sigma_prior is None:
        return [None] * sensing.n_agents
    updates: list[IteratedUpdate | None] = []
    for i in range(sensing.n_agents):
        steps = np.any(np.asarray(design.used[i]) & nonlinear_sensors(observations, sensing, i),
                       axis=1)
        updates.append(IteratedUpdate(np.asarray(design.Sigma_prior[i]),
                                      np.asarray(observations.V[i]), steps)
                       if steps.any() else None)
    return updates


def any_nonlinear(observations: Observations, sensing: NonlinearObservations) -> bool:
    """Whether any agent has a sensor the design found nonlinear over its spread
    (:func:`nonlinear_sensors`)."""
    return any(nonlinear_sensors(observations, sensing, i).any()
               for i in range(sensing.n_agents))


def nonlinear_sensors(observations: Observations, sensing: NonlinearObservations,
                      i: int) -> NDArray[np.bool_]:
    """(P_i,) which of agent i's sensors the design found nonlinear over its spread:
    those with an added noise Ω (a statistical linearisation's residual)."""
    V, noise = np.asarray(observations.V[i]), sensing.noise(i)
    return np.array([np.any(V[:, rows, rows] != noise[rows, rows])
                     for rows in offsets(sensing.groups[i])])
