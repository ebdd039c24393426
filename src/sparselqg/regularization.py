"""Regularisation schedules :math:`\\lambda^{i\\rho}_t` for the group lasso.

A schedule is any callable ``(t, agent, strategy) -> λ`` returning a scalar or
one non-negative value per sensor of that agent. Two are provided: a constant
level, and the paper's control-adaptive rule (eq. adaptive_lambda).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_float_array, is_integer, is_real_number, offsets
from .errors import SparseLQGError

if TYPE_CHECKING:                    # for the annotations only: neither imports this module
    from .nash import NashStrategy
    from .observation import Observations

__all__ = [
    "ConstantRegularization",
    "ControlAdaptiveRegularization",
    "Regularization",
    "describe",
    "evaluate",
    "schedule",
    "sensor_targets",
]


#: The adaptive rule's default threshold below which ||Γ^i_t[j]|| counts as zero.
DEFAULT_ZERO_TOL = 1e-9


def number_label(value: float) -> str:
    """A number in a label: every digit that tells two floats apart (``repr``), and
    an integer without its ``.0`` (``1000``, ``1000.0001``, ``1234567``)."""
    return repr(float(value)).removesuffix(".0")


def _non_negative(name: str, value: object, agent: int | None = None) -> np.ndarray:
    """λ as a float array, scalar or one per sensor, every entry finite and ≥ 0.

    With ``agent`` given, a message names it and the offending sensor:
    ``lam[1] at t=3 (agent 1, sensor 0) must be finite and non-negative, got -1.0``.
    """
    who = "" if agent is None else f" (agent {agent})"
    try:
        arr = as_float_array(name, value)       # "1.0" or True is not a level
    except SparseLQGError:
        raise SparseLQGError(f"{name}{who} must be a number or one number per sensor, "
                             f"got {value!r}") from None
    if arr.ndim > 1:
        raise SparseLQGError(f"{name}{who} must be a scalar or one value per sensor, "
                             f"got shape {arr.shape}")
    bad = ~np.isfinite(arr) | (arr < 0)
    if bad.any():
        if arr.ndim == 0:
            who = "" if agent is None else f" (agent {agent}, every sensor)"
            raise SparseLQGError(f"{name}{who} must be finite and non-negative, "
                                 f"got {float(arr)!r}")
        rho = int(np.argmax(bad))
        who = f" (sensor {rho})" if agent is None else f" (agent {agent}, sensor {rho})"
        raise SparseLQGError(f"{name}{who} must be finite and non-negative, "
                             f"got {float(arr[rho])!r}")
    return arr


def _is_list(value: object) -> bool:
    return isinstance(value, Sequence | np.ndarray) and not isinstance(value, str)


def _checked_targets(sensor_targets: Any) -> list[list[int]]:
    """One list of agent numbers per agent, read as given (never rounded)."""
    if not _is_list(sensor_targets) or not all(
            _is_list(s) and all(is_integer(j) for j in s) for s in sensor_targets):
        raise SparseLQGError("sensor_targets must be one list of agent numbers per agent, "
                             f"got {sensor_targets!r}")
    return [[int(j) for j in s] for s in sensor_targets]


class ConstantRegularization:
    """The same λ at every step: a scalar, or one value per sensor.

    Parameters
    ----------
    value : float or (P,) array_like
        λ ≥ 0. A per-sensor array applies to every agent (all must have P sensors).

    Examples
    --------
    >>> import sparselqg as sl
    >>> sl.ConstantRegularization(50.0)
    ConstantRegularization(50.0)
    >>> sl.ConstantRegularization([10.0, 1000.0])(t=0, agent=1, strategy=None)
    array([  10., 1000.])
    """

    def __init__(self, value: ArrayLike) -> None:
        self.value = _non_negative("value", value)

    def __call__(self, t: int, agent: int, strategy: NashStrategy | None) -> np.ndarray:
        return self.value

    def schedule(self, strategy: NashStrategy, observations: Observations) -> list[np.ndarray]:
        """λ for every step and agent at once: a list of (T+1, P_i) arrays."""
        horizon, observations = _over_the_strategy(observations, strategy)
        n_sensors = _sensor_counts(observations)
        for i, P in enumerate(n_sensors):
            if self.value.ndim == 1 and self.value.shape[0] != P:
                raise SparseLQGError(
                    f"value has {self.value.shape[0]} entries (one per sensor), but agent {i} "
                    f"has {P} sensors")
        return [np.broadcast_to(self.value, (horizon + 1, P)).astype(float) for P in n_sensors]

    def __repr__(self) -> str:
        v = self.value
        return f"ConstantRegularization({float(v) if v.ndim == 0 else v.tolist()})"

    def label(self) -> str:
        v = self.value
        return (f"constant {number_label(float(v))}" if v.ndim == 0
                else f"constant [{', '.join(number_label(x) for x in v)}]")


class ControlAdaptiveRegularization:
    """The paper's control-adaptive rule (eq. adaptive_lambda), interagent case.

    .. math::

        \\lambda^{ij}_{t+1} = \\begin{cases} L_1 / \\|\\Gamma^i_t[j]\\|_F &
        \\|\\Gamma^i_t[j]\\|_F \\neq 0 \\\\ L_2 & \\text{otherwise} \\end{cases}

    where :math:`\\Gamma^i_t[j]` is player i's gain block on agent j's state
    (convention 14). Code step t uses :math:`\\Gamma_{t-1}` and step 0 uses
    :math:`\\Gamma_0` (convention 10). A block whose norm is at most
    ``zero_tol · ‖Γ_t‖_F`` counts as zero (convention 15).

    Parameters
    ----------
    L1, L2 : float
        Positive tuning parameters.
    zero_tol : float
        Relative tolerance for "zero" blocks.
    sensor_targets : sequence of sequences of int, optional
        ``sensor_targets[i][ρ]`` is the player whose state agent i's sensor ρ
        observes. Default: read from C and the players' ``state_dims`` (a sensor
        whose rows read one player's states only observes that player; any other
        sensor needs ``sensor_targets``). A given target that C contradicts (the
        sensor reads only another player's states) is refused.

    Examples
    --------
    On the formation game, the leader R1's λ on its measurements of R1, R2 and R3
    at step 1: its control depends on its own state (L1/‖Γ‖) and not on the
    followers' (L2):

    >>> import numpy as np
    >>> import sparselqg as sl
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=30)
    >>> strategy = sl.solve_feedback_nash(sc.game)
    >>> lam = sl.ControlAdaptiveRegularization(L1=1000, L2=250).schedule(strategy,
    ...                                                                 sc.observations)
    >>> lam[0].shape, np.round(lam[0][1])
    ((31, 3), array([614., 250., 250.]))
    """

    def __init__(self, L1: float, L2: float, zero_tol: float = DEFAULT_ZERO_TOL,
                 sensor_targets: Sequence[Sequence[int]] | None = None) -> None:
        for name, v in (("L1", L1), ("L2", L2)):
            if not is_real_number(v) or not np.isfinite(v) or v <= 0:
                raise SparseLQGError(f"{name} must be a positive number, got {v!r}")
        if not is_real_number(zero_tol) or not np.isfinite(zero_tol) or zero_tol < 0:
            raise SparseLQGError(f"zero_tol must be a non-negative number, got {zero_tol!r}")
        self.L1, self.L2, self.zero_tol = float(L1), float(L2), float(zero_tol)
        self.sensor_targets = (None if sensor_targets is None
                               else _checked_targets(sensor_targets))

    def targets(self, observations: Observations,
                state_dims: Sequence[int]) -> list[list[int]]:
        """The player each sensor of each agent observes (:func:`sensor_targets`)."""
        return sensor_targets(observations, state_dims, self.sensor_targets)

    def block_norms(self, t: int, agent: int, strategy: NashStrategy,
                    observations: Observations | None = None) -> np.ndarray:
        """:math:`\\|\\Gamma^i_{t'}[j]\\|_F` for each target j of agent i's sensors, with
        t' = max(t-1, 0) capped at T-1 (convention 10). ``observations`` is needed
        where ``sensor_targets`` is not given (the targets are read from C)."""
        T = strategy.Gamma.shape[0]
        step = min(max(t - 1, 0), T - 1)
        targets = self._targets_without_schedule(strategy, observations)[agent]
        return np.array([np.linalg.norm(strategy.gain_block(step, agent, j)) for j in targets])

    def _targets_without_schedule(self, strategy: NashStrategy,
                                  observations: Observations | None) -> list[list[int]]:
        if observations is not None:
            return self.targets(observations, strategy.state_dims)
        if self.sensor_targets is None:
            raise SparseLQGError("the adaptive rule reads its sensors' targets from C: pass "
                                 "observations, or give sensor_targets")
        return self.sensor_targets

    def _rule(self, norms: np.ndarray, gamma_norm: np.floating | np.ndarray) -> np.ndarray:
        """Eq. adaptive_lambda on block norms, with the zero test of convention 15."""
        zero = norms <= self.zero_tol * gamma_norm
        return np.where(zero, self.L2, self.L1 / np.where(zero, 1.0, norms))

    def __call__(self, t: int, agent: int, strategy: NashStrategy,
                 observations: Observations | None = None) -> np.ndarray:
        T = strategy.Gamma.shape[0]
        step = min(max(t - 1, 0), T - 1)
        return self._rule(self.block_norms(t, agent, strategy, observations),
                          np.linalg.norm(strategy.Gamma[step]))

    def schedule(self, strategy: NashStrategy, observations: Observations) -> list[np.ndarray]:
        """λ for every step and agent at once: a list of (T+1, P_i) arrays."""
        horizon, observations = _over_the_strategy(observations, strategy)
        T = strategy.Gamma.shape[0]
        steps = np.minimum(np.maximum(np.arange(horizon + 1) - 1, 0), T - 1)   # convention 10
        Gamma = strategy.Gamma[steps]                                          # (T+1, m, n)
        cu, xs = offsets(strategy.control_dims), offsets(strategy.state_dims)
        gamma_norm = np.linalg.norm(Gamma, axis=(1, 2))
        out = []
        for i, targets in enumerate(self.targets(observations, strategy.state_dims)):
            rows = Gamma[:, cu[i], :]
            norms = np.stack([np.linalg.norm(rows[:, :, x], axis=(1, 2)) for x in xs], axis=1)
            out.append(self._rule(norms[:, targets], gamma_norm[:, None]))
        return out

    def __repr__(self) -> str:
        return (f"ControlAdaptiveRegularization(L1={number_label(self.L1)}, "
                f"L2={number_label(self.L2)})")

    def label(self) -> str:
        label = f"adaptive L1={number_label(self.L1)} L2={number_label(self.L2)}"
        if self.zero_tol != DEFAULT_ZERO_TOL:          # shown only when changed
            label += f" zero_tol={number_label(self.zero_tol)}"
        return label


#: What ``regularization=`` takes: one of the two schedules, or any callable
#: ``(t, agent, strategy) -> λ`` (a number, or one per sensor of that agent).
Regularization: TypeAlias = (ConstantRegularization | ControlAdaptiveRegularization
                             | Callable[[int, int, "NashStrategy"], ArrayLike])


def sensor_targets(observations: Observations, state_dims: Sequence[int],
                   given: Sequence[Sequence[int]] | None = None) -> list[list[int]]:
    """The player each sensor of each agent observes: ``given`` (one list per agent)
    checked against C, or, where it is None, read from C (:func:`observed_players`): a
    sensor whose rows read one player's states only observes that player."""
    read = observed_players(observations, state_dims)
    if given is None:
        return [[_inferred_target(i, rho, players) for rho, players in enumerate(agent)]
                for i, agent in enumerate(read)]
    given = _checked_targets(given)
    if len(given) != len(read):
        raise SparseLQGError(f"sensor_targets has {len(given)} entries, but there are "
                             f"{len(read)} agents (one list per agent)")
    return [_given_targets(i, targets, agent, len(state_dims))
            for i, (targets, agent) in enumerate(zip(given, read, strict=True))]


def _given_targets(agent: int, targets: list[int], read: list[tuple[int, ...]],
                   n_agents: int) -> list[int]:
    """Agent ``agent``'s given targets: one existing player per sensor, none that C
    contradicts."""
    if len(targets) != len(read):
        raise SparseLQGError(f"sensor_targets[{agent}] has {len(targets)} entries, but "
                             f"agent {agent} has {len(read)} sensors (one target per sensor)")
    for rho, (j, players) in enumerate(zip(targets, read, strict=True)):
        where = f"sensor_targets[{agent}][{rho}] (agent {agent}, sensor {rho})"
        if not 0 <= j < n_agents:
            raise SparseLQGError(f"{where} is {j}, but the agents are 0..{n_agents - 1}")
        if len(players) == 1 and players[0] != j:
            raise SparseLQGError(f"{where} is {j}, but the sensor's rows of C[{agent}] read "
                                 f"only player {players[0]}'s states")
    return targets


def observed_players(observations: Observations,
                     state_dims: Sequence[int]) -> list[list[tuple[int, ...]]]:
    """For each agent and sensor, the players whose states the sensor's rows of C read
    (a nonzero entry at any step), in increasing order."""
    xs = offsets(state_dims)
    out = []
    for C, rows_of in zip(observations.C, observations.group_slices, strict=True):
        reads = np.any(C != 0, axis=0)                                   # (p_i, n)
        out.append([tuple(j for j, x in enumerate(xs) if reads[rows, x].any())
                    for rows in rows_of])
    return out


def _inferred_target(agent: int, rho: int, players: tuple[int, ...]) -> int:
    """The one player a sensor reads; else an error asking for ``sensor_targets``."""
    if len(players) == 1:
        return players[0]
    reads = ("no state (its rows of C are zero)" if not players else
             "the states of players " + ", ".join(map(str, players)))
    raise SparseLQGError(f"the adaptive rule cannot tell which player agent {agent}'s sensor "
                         f"{rho} observes: its rows of C[{agent}] read {reads}; give "
                         "sensor_targets (sensor_targets[i][ρ] is the player that agent i's "
                         "sensor ρ observes)")


def describe(regularization: Regularization) -> str:
    """A short readable label for a schedule (used in tables and sweeps)."""
    label = getattr(regularization, "label", None)
    return label() if callable(label) else repr(regularization)


def _over_the_strategy(observations: Observations,
                       strategy: NashStrategy) -> tuple[int, Observations]:
    """T, the strategy's horizon, and the observations over it (constant ones
    broadcast, others checked: :meth:`Observations.over`)."""
    horizon = strategy.Gamma.shape[0]
    return horizon, observations.over(horizon)


def _sensor_counts(observations: Observations) -> list[int]:
    return [observations.n_sensors(i) for i in range(observations.n_agents)]


def schedule(regularization: Regularization, strategy: NashStrategy,
             observations: Observations) -> list[np.ndarray]:
    """λ for every step t = 0..T and agent: a list of checked (T+1, P_i) arrays.

    Uses the schedule's own vectorised ``schedule(strategy, observations)``
    method where it has one, and otherwise calls it once per step and agent.
    Constant observations are taken over the strategy's horizon.
    """
    horizon, observations = _over_the_strategy(observations, strategy)
    n_sensors = _sensor_counts(observations)
    fast = getattr(regularization, "schedule", None)
    if callable(fast):
        lam = fast(strategy, observations)
        for i, values in enumerate(lam):
            bad = ~np.isfinite(values) | (values < 0)
            if bad.any():
                t = int(np.argmax(bad.any(axis=1)))
                rho = int(np.argmax(bad[t]))
                raise SparseLQGError(f"lam[{i}] at t={t} (agent {i}, sensor {rho}) must be "
                                     f"finite and non-negative, got {float(values[t, rho])!r}")
        return lam
    if not callable(regularization):
        raise SparseLQGError("regularization must be a schedule such as "
                             "ConstantRegularization(50.0), or a callable (t, agent, strategy) "
                             f"-> λ, got {regularization!r}")
    return [np.array([evaluate(regularization, t, i, strategy, P) for t in range(horizon + 1)])
            .reshape(horizon + 1, P) for i, P in enumerate(n_sensors)]


def evaluate(regularization: Regularization, t: int, agent: int, strategy: NashStrategy,
             n_sensors: int) -> np.ndarray:
    """Call a schedule and check its answer: ``n_sensors`` non-negative values."""
    value = regularization(t, agent, strategy)
    if value is None:       # a schedule that forgot to return: not NaN, say so
        raise SparseLQGError(f"lam[{agent}] at t={t} (agent {agent}): the schedule returned "
                             "None; it must return a number or one number per sensor")
    lam = _non_negative(f"lam[{agent}] at t={t}", value, agent)
    if lam.ndim == 0:
        return np.full(n_sensors, float(lam))
    if lam.shape != (n_sensors,):
        raise SparseLQGError(
            f"lam[{agent}] at t={t} has {lam.shape[0]} values, expected {n_sensors} "
            f"(one per sensor of agent {agent})"
        )
    return lam
