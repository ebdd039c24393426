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
have the same error, covariances and gains: the design is that of the nonlinear
closed loop to first order about the nominal (its honest check is the closed loop's
consistency test, :mod:`sparselqg.nonlinear.closed_loop`).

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
from dataclasses import dataclass

import numpy as np

from ..design import EstimatorDesign, design_estimator
from ..errors import DimensionError, ScenarioWarning, SparseLQGError
from ..game import LQGame
from ..observation import Observations
from .ilq import ILQResult
from .sensors import NonlinearObservations

__all__ = ["NonlinearDesign", "design_about_nominal"]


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
    """

    design: EstimatorDesign
    result: ILQResult
    sensing: NonlinearObservations
    observations: Observations
    game: LQGame
    prior_cov: np.ndarray
    x0_mean: np.ndarray

    @property
    def horizon(self) -> int:
        return self.game.horizon

    @property
    def n_agents(self) -> int:
        return self.sensing.n_agents

    def __repr__(self) -> str:
        return (f"NonlinearDesign(N={self.n_agents}, T={self.horizon}, sensor usage "
                f"{self.design.overall_usage():.3f}, {self.design.method})")


def design_about_nominal(result: ILQResult, sensing: NonlinearObservations, prior_cov, *,
                         regularization=None, **design_estimator_kwargs) -> NonlinearDesign:
    """Design every agent's sparse estimator about ``result``'s nominal.

    Parameters
    ----------
    result : ILQResult
        :func:`~sparselqg.nonlinear.solve_ilq_game`'s answer (a warning where it did
        not converge: its nominal is then no equilibrium).
    sensing : NonlinearObservations
        One list of sensors per player.
    prior_cov : (n, n) array_like
        The covariance of x_0 about the nominal's x̄_0.
    regularization, **design_estimator_kwargs
        Passed to :func:`sparselqg.design_estimator` (``r_th``, ``solver``,
        ``engine``, ``penalty``, ``propagation``, ``store``, ``sensor_costs``, ...).
    """
    if not isinstance(result, ILQResult):
        raise SparseLQGError("design_about_nominal needs an ILQResult (from solve_ilq_game), "
                             f"got {type(result).__name__}")
    if not isinstance(sensing, NonlinearObservations):
        raise SparseLQGError("design_about_nominal needs a NonlinearObservations, got "
                             f"{type(sensing).__name__}")
    game = result.lq_game
    if sensing.n_agents != game.n_players:
        raise DimensionError(f"the game has {game.n_players} players but the sensing describes "
                             f"{sensing.n_agents} agents")
    if not result.converged:
        warnings.warn(f"design_about_nominal: the nominal did not converge ({result.reason}); "
                      "the design is about a trajectory that is no equilibrium",
                      ScenarioWarning, stacklevel=2)
    observations = sensing.linearize(result.x, start=result.start)
    design = design_estimator(game, result.lq_strategy, observations, prior_cov,
                              regularization=regularization, **design_estimator_kwargs)
    return NonlinearDesign(design, result, sensing, observations, game,
                           np.array(prior_cov, dtype=float), np.array(result.x[0]))
