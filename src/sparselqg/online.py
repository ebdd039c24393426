"""One agent's estimator, online: what runs on a robot.

The offline design (:func:`sparselqg.design_estimator`) gives each agent a
schedule of which sensors to read at each step and the gains to apply. An
:class:`AgentEstimator` plays that schedule one measurement at a time, in the
manner of filterpy's ``KalmanFilter``, with the recursion of Algorithm 1 for
agent i (:func:`sparselqg.reference.rollout` writes it for all agents at once):

* at step t it takes the measurements of the sensors scheduled at t only
  (:meth:`AgentEstimator.sensors`), and updates its prior estimate
  (eq. post_x_update): :math:`\\hat x^i_t = \\hat x^{i-}_t + K^i_t (y^i_t -
  C^i_t \\hat x^{i-}_t)`, the gain restricted to those sensors' columns (the
  others are zero after the reset rule);
* it estimates every player's control from its own estimate, :math:`\\hat u^i_t =
  -\\Gamma_t \\hat x^i_t - \\alpha_t` (eq. estimated_control), and applies its own
  player's part of it (eq. actual_control);
* it predicts :math:`\\hat x^{i-}_{t+1} = A_t \\hat x^i_t + B_t \\hat u^i_t + d_t`
  (eq. prior_x_update; :math:`d_t` the game's drift, zero by default).

At t = 0 the prior estimate is the common-knowledge mean :math:`\\bar x`
(convention 2). Only numpy is needed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._checks import as_float_array, check_finite, offsets
from .errors import DimensionError, SparseLQGError

__all__ = ["AgentEstimator", "AgentStep"]


class AgentStep(NamedTuple):
    """What :meth:`AgentEstimator.step` returns for step t."""

    x_hat: np.ndarray        # (n,) the agent's posterior estimate of the joint state
    u: np.ndarray | None     # (m_i,) its own player's control; None at t = T (no control)


class AgentEstimator:
    """Agent i's estimator, fed one step's measurements at a time.

    Parameters
    ----------
    design : EstimatorDesign
        The offline design (or a loaded one, :func:`sparselqg.load_design`); its
        gains ``K`` must be stored.
    strategy : NashStrategy
    game : LQGame
        For the prediction (A, B and the drift); only its matrices are read.
    observations : Observations
        Agent i's sensors (C, their groups).
    agent : int
    x0_mean : (n,) array_like
        The common-knowledge mean of the initial state.

    Examples
    --------
    >>> est = sl.AgentEstimator(design, strategy, game, observations, agent=0,
    ...                         x0_mean=sc.x0_mean)                  # doctest: +SKIP
    >>> for t in range(game.horizon + 1):                            # doctest: +SKIP
    ...     y = read(est.sensors(t))          # only the scheduled sensors
    ...     x_hat, u = est.step(t, y)
    """

    def __init__(self, design, strategy, game, observations, agent: int, x0_mean):
        N = observations.n_agents
        if not isinstance(agent, (int, np.integer)) or not 0 <= agent < N:
            raise SparseLQGError(f"agent must be one of 0..{N - 1}, got {agent!r}")
        if getattr(design, "K", None) is None:
            raise SparseLQGError("the design holds no gains: design it with store=('K',) "
                                 "(the default) or load a saved design")
        self.agent = int(agent)
        self.K = np.asarray(design.K[agent])
        self.used = np.asarray(design.used[agent])
        self.C = observations.C[agent]
        self.groups = tuple(observations.groups[agent])
        self.A, self.B = game.A, game.B
        self.drift = getattr(game, "drift", None)
        self.Gamma, self.alpha = strategy.Gamma, strategy.alpha
        self.controls = offsets(game.control_dims)[agent]
        self.horizon = game.horizon
        n = game.n_states
        if self.K.shape[:2] != (self.horizon + 1, n) or self.used.shape[0] != self.horizon + 1:
            raise DimensionError(
                f"the design's gains of agent {agent} have shape {self.K.shape}, but the game "
                f"has T = {self.horizon} and n = {n}: was it designed for this game?")
        mean = as_float_array("x0_mean", x0_mean)
        if mean.shape != (n,):
            raise DimensionError(f"x0_mean has shape {mean.shape}, expected ({n},)")
        check_finite("x0_mean", mean)
        self._columns = [np.flatnonzero(np.repeat(self.used[t], self.groups))
                         for t in range(self.horizon + 1)]
        self._prior = mean
        self._next_step = 0

    @classmethod
    def from_file(cls, path, agent: int, x0_mean) -> AgentEstimator:
        """Agent ``agent``'s estimator from a file saved with the design, the strategy,
        the game and the observations (:func:`sparselqg.saved.save`): all a robot needs."""
        from .saved import load_robot

        design, strategy, game, observations = load_robot(path)
        return cls(design, strategy, game, observations, agent, x0_mean)

    def sensors(self, t: int) -> np.ndarray:
        """The sensors (indices into the agent's groups) scheduled at step t."""
        return np.flatnonzero(self.used[t])

    def measurement_size(self, t: int) -> int:
        """How many numbers :meth:`step` takes at t: the rows of the scheduled sensors."""
        return int(self._columns[t].size)

    def step(self, t: int, y, sensors=None) -> AgentStep:
        """Update with step t's measurements of the scheduled sensors (their rows
        stacked in sensor order; an empty array when none is scheduled), return the
        posterior estimate and the agent's control, and predict to t + 1.

        ``sensors``, if given, names the sensors the rows of ``y`` come from; a
        sensor that is not scheduled at t is refused (a robot reads no other)."""
        if t != self._next_step or t > self.horizon:
            expected = ("no further step (the horizon is over)" if self._next_step >
                        self.horizon else f"t={self._next_step}")
            raise SparseLQGError(f"agent {self.agent}: step t={t} out of order, expected "
                                 f"{expected}")
        if sensors is not None:
            scheduled = self.sensors(t).tolist()
            given = [int(s) for s in np.atleast_1d(sensors)]
            extra = [s for s in given if s not in scheduled]
            if extra or sorted(given) != scheduled:
                what = (f"sensor {extra[0]} is not scheduled" if extra
                        else f"sensors {sorted(set(scheduled) - set(given))} are missing")
                raise SparseLQGError(f"agent {self.agent} at t={t}: {what} (scheduled: "
                                     f"{scheduled})")
        cols = self._columns[t]
        y = as_float_array(f"y (agent {self.agent}, t={t})", y).reshape(-1)
        if y.shape != (cols.size,):
            raise DimensionError(
                f"agent {self.agent} at t={t}: y has {y.size} values, but the scheduled "
                f"sensors {self.sensors(t).tolist()} give {cols.size} (only scheduled "
                "sensors are read)")
        check_finite(f"y (agent {self.agent}, t={t})", y)
        prior = self._prior
        x_hat = prior + self.K[t][:, cols] @ (y - self.C[t][cols] @ prior)   # eq. post_x_update
        self._next_step = t + 1
        if t == self.horizon:
            return AgentStep(x_hat, None)
        u_hat = -self.Gamma[t] @ x_hat - self.alpha[t]                  # eq. estimated_control
        self._prior = self.A[t] @ x_hat + self.B[t] @ u_hat             # eq. prior_x_update
        if self.drift is not None:
            self._prior = self._prior + self.drift[t]
        return AgentStep(x_hat, u_hat[self.controls])                   # eq. actual_control
