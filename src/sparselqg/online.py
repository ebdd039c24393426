"""One agent's estimator, online: what runs on a robot, for linear and nonlinear games.

The offline design (:func:`sparselqg.design_estimator`, or
:func:`sparselqg.nonlinear.estimation.design_about_nominal` about a nominal
trajectory) gives each agent a schedule of which sensors to read at each step and
the gains to apply. An :class:`AgentEstimator` plays that schedule one measurement
at a time, in the manner of filterpy's ``KalmanFilter``, with the recursion of
Algorithm 1 for agent i (:func:`sparselqg.reference.rollout` writes it for all
agents at once), one step rule (:func:`filter_step`) for both kinds of game:

* at step t it takes the measurements of the sensors scheduled at t only
  (:meth:`AgentEstimator.sensors`), and updates its prior estimate
  (eq. post_x_update): :math:`\\hat x^i_t = \\hat x^{i-}_t + K^i_t\\,\\nu^i_t`, the
  gain restricted to those sensors' columns (the others are zero after the reset
  rule), with the innovation :math:`\\nu^i_t = y^i_t - C^i_t \\hat x^{i-}_t` of a
  linear game, or :math:`y^i_t - h^i(\\hat x^{i-}_t, t)` of nonlinear sensors
  (bearings wrapped to (-π, π]);
* it estimates every player's control from its own estimate, :math:`\\hat u^i_t =
  -\\Gamma_t \\hat x^i_t - \\alpha_t` (eq. estimated_control; for a nonlinear game the
  feedback about the nominal, :meth:`~sparselqg.nonlinear.ILQResult.control`, in its
  absolute form), and applies its own player's part of it (eq. actual_control);
* it predicts :math:`\\hat x^{i-}_{t+1} = A_t \\hat x^i_t + B_t \\hat u^i_t + d_t`
  (eq. prior_x_update; :math:`d_t` the game's drift, zero by default), or
  :math:`f(\\hat x^i_t, \\hat u^i_t, t)` with the nonlinear dynamics.

At t = 0 the prior estimate is the common-knowledge mean :math:`\\bar x`
(convention 2). Only numpy is needed for a linear game (and scipy with
``relinearize=True``); a nonlinear game needs JAX.

A game of another kind than :class:`~sparselqg.game.LQGame` brings its agents' model
itself, registered with :func:`register_model` by the package that defines the game
(:mod:`sparselqg.nonlinear` registers
:class:`~sparselqg.nonlinear.closed_loop.NonlinearModel` for its
:class:`~sparselqg.nonlinear.NonlinearGame`), so that this module, which the
nonlinear closed loop imports for :func:`filter_step`, imports nothing of it.

**Re-linearisation online** (``relinearize=True``). The agent then carries its own
n × n error covariance along its own estimate instead of playing the offline
gains: at step t it linearises its sensors at its prior,
:math:`C_t = \\partial h^i/\\partial x(\\hat x^{i-}_t)`, solves its group lasso at
that step's λ (:func:`sparselqg.lasso.solve_step`, the native solver; the reset
rule of :mod:`sparselqg.gains`), updates its covariance in Joseph form
(:func:`sparselqg.covariance.update_dense`) and predicts it with
:math:`\\Sigma^-_{t+1} = F_t \\Sigma_t F_t^\\top + W_t`,
:math:`F_t = \\partial f/\\partial x(\\hat x^i_t, \\hat u^i_t)`. With one agent and
λ = 0 this is the extended Kalman filter. With N > 1 agents the covariance is the
agent's *own model* of its error: the error it would have if every player applied
the control it estimates for them. The true error also moves with the other
agents' disagreement, :math:`B_t\\sum_j E^j\\Gamma_t(e^j_t - e^i_t)`, which only the
stacked covariance of the offline design holds and no single agent can know
online (it needs the other agents' gains and their errors' correlation with its
own). The online covariance thus differs from the design's own block by that
term's variance and its covariance with the agent's own error, in either
direction (on the linear formation game at λ = 50 it is 1.6 % larger at the
median step, with the same decisions).
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import as_float_array, check_finite, offsets
from .errors import DimensionError, SparseLQGError

__all__ = ["AgentEstimator", "AgentStep", "LinearModel", "filter_step", "register_model"]


class AgentStep(NamedTuple):
    """What :meth:`AgentEstimator.step` returns for step t."""

    x_hat: np.ndarray        # (n,) the agent's posterior estimate of the joint state
    u: np.ndarray | None     # (m_i,) its own player's control; None at t = T (no control)


class FeedbackModel:
    """The control every agent estimates from its estimate, :math:`\\hat u = -\\Gamma_t
    \\hat x - \\alpha_t` (eq. estimated_control), on a batch ``x (..., n)``."""

    def __init__(self, Gamma: np.ndarray, alpha: np.ndarray) -> None:
        self.Gamma, self.alpha = Gamma, alpha

    def control(self, t: int, x: np.ndarray) -> np.ndarray:
        return -x @ self.Gamma[t].T - self.alpha[t]

    def refine(self, t: int, y: np.ndarray, prior: np.ndarray, x_hat: np.ndarray,
               columns: np.ndarray) -> np.ndarray:
        """The posterior from the gain step's ``x_hat``: itself (a nonlinear agent's
        model iterates its update, :mod:`sparselqg.nonlinear.iterated`)."""
        return x_hat


class LinearModel(FeedbackModel):
    """Agent i's model of a linear game: A, B, the drift, the strategy, its sensors C
    (and V, W where the game and the observations hold them: for ``relinearize``).
    Every method takes a batch (leading axes)."""

    def __init__(self, game: Any, strategy: Any, observations: Any, agent: int) -> None:
        super().__init__(strategy.Gamma, strategy.alpha)
        self.A, self.B = game.A, game.B
        self.drift = getattr(game, "d", getattr(game, "drift", None))   # LQGame's is d
        if hasattr(observations, "over"):           # constant C and V, broadcast to T+1 steps
            observations = observations.over(game.horizon)
        self.C = observations.C[agent]
        V = getattr(observations, "V", None)
        self.V: NDArray[np.float64] | None = None if V is None else V[agent]
        self.W: NDArray[np.float64] | None = getattr(game, "W", None)

    def predict(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Eq. prior_x_update."""
        prior = x @ self.A[t].T + u @ self.B[t].T
        return prior if self.drift is None else prior + self.drift[t]

    def innovation(self, t: int, y: np.ndarray, prior: np.ndarray) -> np.ndarray:
        return y - prior @ self.C[t].T

    def dynamics_jacobian(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.A[t]

    def sensor_jacobian(self, t: int, x: np.ndarray) -> np.ndarray:
        return self.C[t]

    def sensor_noise(self, t: int) -> np.ndarray:
        assert self.V is not None, "relinearize=True refuses a model without V first"
        return self.V[t]

    def process_noise(self, t: int) -> np.ndarray:
        assert self.W is not None, "relinearize=True refuses a model without W first"
        return self.W[t]


class AgentModel(Protocol):
    """What an agent's model does (:class:`LinearModel`, or a registered kind's,
    :func:`register_model`): the feedback, the prediction, the innovation and, for
    ``relinearize``, the Jacobians and noises."""

    def control(self, t: int, x: np.ndarray) -> np.ndarray: ...

    def predict(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def innovation(self, t: int, y: np.ndarray, prior: np.ndarray) -> np.ndarray: ...

    def refine(self, t: int, y: np.ndarray, prior: np.ndarray, x_hat: np.ndarray,
               columns: np.ndarray) -> np.ndarray: ...

    def dynamics_jacobian(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def sensor_jacobian(self, t: int, x: np.ndarray) -> np.ndarray: ...

    def sensor_noise(self, t: int) -> np.ndarray: ...

    def process_noise(self, t: int) -> np.ndarray: ...


def filter_step(model: AgentModel, t: int, prior: np.ndarray, y: np.ndarray, gain: np.ndarray,
                columns: np.ndarray, horizon: int) -> tuple[np.ndarray, Any, Any]:
    """One step of agent i's filter (Algorithm 1) on a batch of priors ``(..., n)``:

    .. math::

        \\hat x^i_t &= \\hat x^{i-}_t + K^i_t[:, S]\\,\\nu^i_t[S]
        \\quad\\text{(eq. post_x_update)},\\\\
        \\hat u^i_t &= -\\Gamma_t \\hat x^i_t - \\alpha_t
        \\quad\\text{(eq. estimated_control)},\\\\
        \\hat x^{i-}_{t+1} &= A_t \\hat x^i_t + B_t \\hat u^i_t + d_t
        \\quad\\text{(eq. prior_x_update)},

    with S the scheduled sensors' rows ``columns`` (``y`` holds all of the agent's
    rows, ``(..., p_i)``; the others are not read), and the model's innovation
    :math:`\\nu^i_t = y^i_t - C^i_t \\hat x^{i-}_t` (or :math:`y^i_t - h^i(\\hat x^{i-}_t)`),
    control and prediction (or :math:`f(\\hat x^i_t, \\hat u^i_t)`); a nonlinear agent's
    model may iterate the update from there (``model.refine``). Returns
    ``(x_hat, u_hat, next_prior)``, the last two None at ``t == horizon``.

    The one rule of an agent's step: :class:`AgentEstimator`, the literal rollout
    (:func:`sparselqg.reference.rollout`) and the nonlinear Monte Carlo
    (:func:`sparselqg.nonlinear.closed_loop.monte_carlo`) step with it; simulate's
    folded maps (:mod:`sparselqg.simulate.step_maps`) are its tested twin."""
    innovation = model.innovation(t, y, prior)[..., columns]
    x_hat = model.refine(t, y, prior, prior + innovation @ gain[:, columns].T, columns)
    if t == horizon:
        return x_hat, None, None
    u_hat = model.control(t, x_hat)
    return x_hat, u_hat, model.predict(t, x_hat, u_hat)


#: A model of an agent: ``make(strategy, game, observations, agent[, gate=, iterated=])``.
ModelMaker = Callable[..., AgentModel]

#: The agents' models of the kinds of game registered (:func:`register_model`), by
#: the game's class.
_MODELS: dict[type, ModelMaker] = {}


def register_model(game_type: type, make: ModelMaker) -> None:
    """Have :class:`AgentEstimator` model an agent of a ``game_type`` game (a
    subclass's too) with ``make(strategy, game, observations, agent)``: a
    :class:`FeedbackModel` with the methods of :class:`LinearModel`. Such a game's
    design is not checked against it (it is about the game's nominal, whose LQ game
    and strategy it records)."""
    _MODELS[game_type] = make


def _registered_model(game: Any) -> ModelMaker | None:
    """The model registered for ``game``'s class or the nearest of its bases, if any."""
    return next((_MODELS[kind] for kind in type(game).__mro__ if kind in _MODELS), None)


def _is_integer(value: object) -> bool:
    """An int or numpy integer, not a bool (True is not agent 1) nor a float."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def _check_made_for(design: Any, strategy: Any, game: Any, observations: Any) -> None:
    """A linear game's design used with the game, strategy and observations it was
    made from (:func:`sparselqg.design.check_made_for`). A robot file's model
    (neither an LQGame nor Observations) was checked when it was saved; the design
    of a registered kind of game (:func:`register_model`) is about its nominal."""
    if _registered_model(game) is not None:
        return
    from .design.result import check_made_for
    from .game import LQGame
    from .observation import Observations

    check_made_for(design, "AgentEstimator", strategy=strategy,
                   game=game if isinstance(game, LQGame) else None,
                   observations=observations if isinstance(observations, Observations)
                   else None)


class AgentEstimator:
    """Agent i's estimator, fed one step's measurements at a time.

    Parameters
    ----------
    design : EstimatorDesign
        The offline design (or a loaded one, :func:`sparselqg.load_design`); its
        gains ``K`` must be stored (unless ``relinearize``).
    strategy : NashStrategy or ILQResult
        The feedback strategy: a linear game's Nash strategy, or a nonlinear game's
        iterative LQ solution (its feedback about the nominal).
    game : LQGame or NonlinearGame
        For the prediction (A, B and the drift; or the dynamics f); only these are read.
    observations : Observations or NonlinearObservations
        Agent i's sensors (C, their groups; or h and its noise).
    agent : int
    x0_mean : (n,) array_like
        The common-knowledge mean of the initial state.
    relinearize : bool
        Carry the agent's own covariance and solve its group lasso online (module
        docstring) instead of playing the design's gains. Needs ``prior_cov``, the
        game's W and the sensors' V.
    prior_cov : (n, n) array_like, optional
        The covariance of the initial state (``relinearize`` only).
    regularization : schedule, optional
        The online group lasso's λ (``relinearize`` only), e.g.
        :class:`~sparselqg.ConstantRegularization` or the adaptive rule; by default
        the design's λ at each step (``design.lam``).
    gate : optional
        A nonlinear game's agent only: the gate on its nonlinear sensors' innovations
        (``nl_design.gates()[agent]``, :func:`sparselqg.nonlinear.estimation.design_gates`),
        the one the Monte Carlo plays with by default; :meth:`from_design` passes it
        unless told ``gate=None`` (or ``relinearize``, whose covariance is its own).
    iterated : optional
        A nonlinear game's agent only: its iterated update (``nl_design.iterations()[agent]``,
        :func:`sparselqg.nonlinear.estimation.design_iterations`), the one the Monte Carlo
        plays; :meth:`from_design` passes it unless told ``iterated=None`` (or
        ``relinearize``).

    After each step, ``K[t]`` and ``used[t]`` hold the gain and the sensors of step
    t (with ``relinearize``, decided online), and ``Sigma_prior[t]``,
    ``Sigma_post[t]`` the agent's covariances (``relinearize`` only).

    Examples
    --------
    The three robots of the formation game, each running its own estimator and
    reading only its scheduled sensors from a simulated world:

    >>> import numpy as np
    >>> import sparselqg as sl
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=20)
    >>> game, obs = sc.game, sc.observations
    >>> strategy = sl.solve_feedback_nash(game)
    >>> design = sl.design_estimator(game, strategy, obs, sc.prior_cov,
    ...                              sl.ConstantRegularization(50.0))
    >>> robots = [sl.AgentEstimator(design, strategy, game, obs, agent=i,
    ...                             x0_mean=sc.x0_mean) for i in range(obs.n_agents)]
    >>> rng = np.random.default_rng(0)
    >>> x = rng.multivariate_normal(sc.x0_mean, sc.prior_cov)
    >>> for t in range(game.horizon + 1):
    ...     u = np.zeros(game.n_controls)
    ...     for i, robot in enumerate(robots):
    ...         rows = np.repeat(robot.used[t], obs.groups[i])    # the scheduled sensors
    ...         noise = rng.multivariate_normal(np.zeros(rows.size), obs.V[i][t])
    ...         x_hat, u_i = robot.step(t, (obs.C[i][t] @ x + noise)[rows])
    ...         if u_i is not None:                                # no control at t = T
    ...             u[game.control_slices[i]] = u_i
    ...     if t < game.horizon:
    ...         x = game.A[t] @ x + game.B[t] @ u
    >>> x_hat.shape, u_i is None
    ((12,), True)
    """

    def __init__(self, design: Any, strategy: Any, game: Any, observations: Any, agent: int,
                 x0_mean: ArrayLike, *, relinearize: bool = False,
                 prior_cov: ArrayLike | None = None, regularization: Any = None,
                 gate: Any = None, iterated: Any = None) -> None:
        N = observations.n_agents
        if not _is_integer(agent) or not 0 <= agent < N:
            raise SparseLQGError(f"agent must be an integer, one of 0..{N - 1}, got {agent!r}")
        if not isinstance(relinearize, bool):
            raise SparseLQGError(f"relinearize must be True or False, got {relinearize!r}")
        _check_made_for(design, strategy, game, observations)
        if getattr(design, "K", None) is None and not relinearize:
            raise SparseLQGError("the design holds no gains: design it with store=('K',) "
                                 "(the default) or load a saved design")
        self.agent = int(agent)
        self.relinearize = relinearize
        self.used = np.array(design.used[agent])
        self.groups = tuple(observations.groups[agent])
        self.controls = offsets(game.control_dims)[agent]
        self.horizon = game.horizon
        n = game.n_states
        make = _registered_model(game)
        if make is None and gate is not None:
            raise SparseLQGError("gate: only an agent of a nonlinear game's design has a gate "
                                 "(a linear game's innovations are never gated)")
        if make is None and iterated is not None:
            raise SparseLQGError("iterated: only an agent of a nonlinear game's design "
                                 "iterates its update (a linear game's is exact in one step)")
        reads = {key: value for key, value in (("gate", gate), ("iterated", iterated))
                 if value is not None}
        self.model: AgentModel = (
            LinearModel(game, strategy, observations, self.agent) if make is None
            else make(strategy, game, observations, self.agent, **reads))
        p = int(sum(self.groups))
        self.K = (np.zeros((self.horizon + 1, n, p)) if relinearize
                  else np.asarray(design.K[agent]))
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
        if relinearize:
            self._online = _OnlineLasso(self, design, strategy, observations, prior_cov,
                                        regularization)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], agent: int,
                  x0_mean: ArrayLike) -> AgentEstimator:
        """Agent ``agent``'s estimator from a file saved with the design, the strategy,
        the game and the observations (:func:`sparselqg.saved.save`): all a robot needs."""
        from .saved import load_robot

        design, strategy, game, observations = load_robot(path)
        return cls(design, strategy, game, observations, agent, x0_mean)

    @classmethod
    def from_design(cls, nl_design: Any, agent: int, *, game: Any = None,
                    **options: Any) -> AgentEstimator:
        """Agent ``agent``'s extended filter for a design about a nonlinear game's nominal
        (:func:`sparselqg.nonlinear.estimation.design_about_nominal`), from its mean
        x0 and (for ``relinearize``) its prior covariance; ``game`` (default
        ``nl_design.nonlinear_game``) the game whose dynamics it predicts with;
        ``options`` as for the class (``gate`` by default the design's, as
        :func:`~sparselqg.nonlinear.closed_loop.monte_carlo` plays it)."""
        options.setdefault("prior_cov", nl_design.prior_cov)
        if not options.get("relinearize", False):
            # the closed loop the Monte Carlo checked gates and iterates its nonlinear reads
            options.setdefault("gate", nl_design.gates()[agent])
            options.setdefault("iterated", nl_design.iterations()[agent])
        game = nl_design.nonlinear_game if game is None else game
        if game is None:
            raise SparseLQGError("AgentEstimator.from_design needs the NonlinearGame: design "
                                 "with design_about_nominal(..., game=game) or pass game=")
        return cls(nl_design.design, nl_design.result, game, nl_design.sensing, agent,
                   nl_design.x0_mean, **options)

    @property
    def Sigma_prior(self) -> np.ndarray:
        """(T+1, n, n) the online prior covariances so far (``relinearize`` only)."""
        return self._online.Sigma_prior

    @property
    def Sigma_post(self) -> np.ndarray:
        """(T+1, n, n) the online posterior covariances so far (``relinearize`` only)."""
        return self._online.Sigma_post

    def _check_step(self, t: int) -> int:
        """``t`` as a step 0..T, or an error naming the agent (t=-1 is no step: an
        index from the end would read step T's schedule)."""
        if not _is_integer(t):
            raise SparseLQGError(f"agent {self.agent}: the step t must be an integer, one of "
                                 f"0..{self.horizon}, got {t!r}")
        if not 0 <= t <= self.horizon:
            raise SparseLQGError(f"agent {self.agent}: step t={t} is not one of the steps "
                                 f"0..{self.horizon} (horizon T = {self.horizon})")
        return int(t)

    def _check_sensors(self, t: int, sensors: ArrayLike, scheduled: list[int]) -> None:
        """The sensors a step's rows come from: integers, each once, exactly the
        scheduled ones."""
        where = f"agent {self.agent} at t={t}"
        given = list(np.atleast_1d(np.asarray(sensors, dtype=object)).ravel())
        for s in given:
            if not _is_integer(s):
                raise SparseLQGError(f"{where}: sensors must be integers (indices into the "
                                     f"agent's {len(self.groups)} sensors), got {s!r}")
            if not 0 <= s < len(self.groups):
                raise SparseLQGError(f"{where}: sensor {s} is not one of the agent's sensors "
                                     f"0..{len(self.groups) - 1}")
        given = [int(s) for s in given]
        twice = next((s for k, s in enumerate(given) if s in given[:k]), None)
        if twice is not None:
            raise SparseLQGError(f"{where}: sensor {twice} is given twice (scheduled: "
                                 f"{scheduled})")
        extra = [s for s in given if s not in scheduled]
        if extra or sorted(given) != scheduled:
            what = (f"sensor {extra[0]} is not scheduled" if extra
                    else f"sensors {sorted(set(scheduled) - set(given))} are missing")
            raise SparseLQGError(f"{where}: {what} (scheduled: {scheduled})")

    def sensors(self, t: int) -> np.ndarray:
        """The sensors (indices into the agent's groups) scheduled at step t (with
        ``relinearize``, decided when the agent reaches t)."""
        t = self._check_step(t)
        if self.relinearize:
            self._online.decide(t, self._prior)
        return np.flatnonzero(self.used[t])

    def measurement_size(self, t: int) -> int:
        """How many numbers :meth:`step` takes at t: the rows of the scheduled sensors."""
        t = self._check_step(t)
        if self.relinearize:
            self._online.decide(t, self._prior)
        return int(self._columns[t].size)

    def step(self, t: int, y: ArrayLike, sensors: ArrayLike | None = None) -> AgentStep:
        """Update with step t's measurements of the scheduled sensors (their rows
        stacked in sensor order; an empty array when none is scheduled), return the
        posterior estimate and the agent's control, and predict to t + 1.

        ``sensors``, if given, names the sensors the rows of ``y`` come from; a
        sensor that is not scheduled at t is refused (a robot reads no other)."""
        if self._next_step <= self.horizon:
            t = self._check_step(t)
        if t != self._next_step or t > self.horizon:
            expected = ("no further step (the horizon is over)" if self._next_step >
                        self.horizon else f"t={self._next_step}")
            raise SparseLQGError(f"agent {self.agent}: step t={t} out of order, expected "
                                 f"{expected}")
        scheduled = self.sensors(t).tolist()
        if sensors is not None:
            self._check_sensors(t, sensors, scheduled)
        cols = self._columns[t]
        y = as_float_array(f"y (agent {self.agent}, t={t})", y).reshape(-1)
        if y.shape != (cols.size,):
            raise DimensionError(
                f"agent {self.agent} at t={t}: y has {y.size} values, but the scheduled "
                f"sensors {scheduled} give {cols.size} (only scheduled sensors are read)")
        check_finite(f"y (agent {self.agent}, t={t})", y)
        rows = np.zeros(self.K.shape[2])          # the unscheduled rows are not read
        rows[cols] = y
        x_hat, u_hat, prior = filter_step(self.model, t, self._prior, rows, self.K[t], cols,
                                          self.horizon)
        if self.relinearize:
            self._online.propagate(t, x_hat, u_hat)
        self._next_step = t + 1
        if t == self.horizon:
            return AgentStep(x_hat, None)
        self._prior = prior
        return AgentStep(x_hat, u_hat[self.controls])                   # eq. actual_control


class _OnlineLasso:
    """An agent's own covariance and group lasso, step by step (``relinearize=True``):
    the design's step (:func:`sparselqg.lasso.solve_step`, the reset rule of
    :mod:`sparselqg.gains`, :func:`sparselqg.covariance.update_dense`) on the agent's
    own n × n covariance, its sensors linearised at its prior."""

    def __init__(self, estimator: AgentEstimator, design: Any, strategy: Any,
                 observations: Any, prior_cov: ArrayLike | None, regularization: Any) -> None:
        from .regularization import schedule

        self.estimator = estimator
        model = estimator.model
        if prior_cov is None:
            raise SparseLQGError("relinearize=True needs prior_cov, the covariance of the "
                                 "initial state")
        if isinstance(model, LinearModel) and (model.W is None or model.V is None):
            raise SparseLQGError("relinearize=True needs the game's W and the sensors' V: "
                                 "build the estimator from the game and observations "
                                 "(a saved robot file holds neither)")
        n, T = estimator.K.shape[1], estimator.horizon
        prior = as_float_array("prior_cov", prior_cov)
        if prior.shape != (n, n):
            raise DimensionError(f"prior_cov has shape {prior.shape}, expected ({n}, {n})")
        check_finite("prior_cov", prior)
        self.Sigma_prior = np.full((T + 1, n, n), np.nan)
        self.Sigma_post = np.full((T + 1, n, n), np.nan)
        self.Sigma_prior[0] = prior
        if regularization is None:
            self.lam = np.asarray(design.lam[estimator.agent], dtype=float)
        else:
            lq_strategy = getattr(strategy, "lq_strategy", strategy)
            linear = (observations.linearize(strategy.x, start=strategy.start)
                      if hasattr(observations, "linearize") else observations)
            self.lam = schedule(regularization, lq_strategy, linear)[estimator.agent]
        self.r_th = float(design.r_th)
        self.C: NDArray[np.float64] | None = None       # step t's linearised sensors
        self.V: NDArray[np.float64] | None = None
        self.decided: int | None = None

    def decide(self, t: int, prior: np.ndarray) -> None:
        """Step t's gain and sensors from the prior covariance and the prior estimate
        (once; only at the agent's current step, whose prior it knows)."""
        from .gains import group_layout, reset_decisions, restore_blocks
        from .lasso import solve_step

        est = self.estimator
        if self.decided == t:
            return
        if t != est._next_step or t > est.horizon:
            raise SparseLQGError(f"agent {est.agent}: with relinearize=True the sensors of "
                                 f"t={t} are decided at t={t}; the agent is at "
                                 f"t={est._next_step} (horizon T = {est.horizon})")
        model, groups = est.model, est.groups
        self.C = np.asarray(model.sensor_jacobian(t, prior), dtype=float)
        V = np.asarray(model.sensor_noise(t), dtype=float)
        step = solve_step(self.Sigma_prior[t][None], self.C[None], V[None], self.lam[t][None],
                          groups)
        used = reset_decisions(step.lasso_norms, step.star_norms, self.r_th)[0]
        est.used[t] = used
        est.K[t] = restore_blocks(step.K_star[0], used[group_layout(groups)[1]])
        est._columns[t] = np.flatnonzero(np.repeat(used, groups))
        self.V, self.decided = V, t

    def propagate(self, t: int, x_hat: np.ndarray, u_hat: np.ndarray | None) -> None:
        """The Joseph update of step t and, before the horizon, the prediction to t + 1
        along the agent's estimate and its estimated controls."""
        from .covariance import update_dense
        from .numerics import symmetric_part

        est = self.estimator
        self.Sigma_post[t] = update_dense(self.Sigma_prior[t], [est.K[t]], [self.C], [self.V])
        if u_hat is None:
            return
        F = np.asarray(est.model.dynamics_jacobian(t, x_hat, u_hat), dtype=float)
        self.Sigma_prior[t + 1] = symmetric_part(F @ self.Sigma_post[t] @ F.T
                                                 + est.model.process_noise(t))
