"""Building blocks shared by the built-in scenarios: a scenario container,
double-integrator robots and formation costs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import (
    SYMMETRY_RTOL,
    check_fits_in_memory,
    is_positive_integer,
    is_real_number,
)
from ..errors import ScenarioError
from ..game import LQGame, game_bytes_per_step
from ..observation import Observations
from ..problem import Problem

__all__ = [
    "Scenario",
    "check_parameters",
    "check_robot_horizon",
    "check_squares",
    "double_integrator",
    "formation_costs",
    "robot_block",
    "build_robot_game",
    "interagent_observations",
]

#: A game's costs as the factories build them: ``(Q, q, R, c)``.
Costs: TypeAlias = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                         NDArray[np.float64]]

#: Components of a robot's state [p_x, p_y, v_x, v_y].
ROBOT_STATE, ROBOT_CONTROL = 4, 2


@dataclass(frozen=True, repr=False)
class Scenario(Problem):
    """A complete problem (a :class:`~sparselqg.problem.Problem`: the game, every
    agent's observations and the prior) with its name and what built it.

    Attributes
    ----------
    game : LQGame
    observations : Observations
    prior_cov : (n, n) ndarray
        :math:`\\Sigma^-_{x,1}`.
    x0_mean : (n,) ndarray
        :math:`\\bar x_1`, the common-knowledge prior mean.
    name : str
    params : dict
        The parameters that built it (written to summaries).
    reference : (T+1, 2) ndarray or None
        The leader's reference path, for figures.
    sensor_targets : list of list of int or None
        For interagent sensing: the agent each sensor of each agent measures.
    warnings : tuple of str
    """

    name: str = "custom"
    params: dict[str, Any] = field(default_factory=dict)
    reference: NDArray[np.float64] | None = None
    sensor_targets: list[list[int]] | None = None
    warnings: tuple[str, ...] = ()

    def __repr__(self) -> str:
        return f"Scenario({self.name!r}: {self._sizes()})"


def check_parameters(*, integers: Sequence[tuple[str, Any, int]] = (),
                     positive: Sequence[tuple[str, Any]] = (),
                     non_negative: Sequence[tuple[str, Any]] = (),
                     squared: Sequence[str] = ()) -> None:
    """A scenario factory's scalar parameters, given as ``(name, value)`` pairs:
    positive integers, positive numbers and non-negative numbers (never bools or
    strings). ``squared`` names the numbers the factory squares (a time step in
    the dynamics, a noise level into a variance): their squares must be finite."""
    for name, value, minimum in integers:
        if not is_positive_integer(value) or int(value) < minimum:
            what = "a positive integer" if minimum == 1 else f"an integer of at least {minimum}"
            raise ScenarioError(f"{name} must be {what}, got {value!r}")
    for pairs, strict in ((positive, True), (non_negative, False)):
        for name, value in pairs:
            if not is_real_number(value) or not np.isfinite(value) or (
                    value <= 0 if strict else value < 0):
                what = "a positive number" if strict else "a non-negative number"
                raise ScenarioError(f"{name} must be {what}, got {value!r}")
            if name in squared and not np.isfinite(_square(value)):
                raise ScenarioError(f"{name} = {value!r} is too large: its square overflows")


def _square(value: float) -> float:
    """value² in floating point: inf where it overflows (Python floats would raise)."""
    with np.errstate(over="ignore"):
        return float(np.square(np.float64(value)))


def check_squares(name: str, vectors: np.ndarray) -> None:
    """The costs hold squared norms of these vectors (rows): they must be finite."""
    with np.errstate(over="ignore"):
        squares = np.sum(np.square(vectors), axis=-1)
    if not np.isfinite(squares).all():
        raise ScenarioError(f"{name} is too large: its squared norm overflows")


def check_robot_horizon(n_robots: int, horizon: int) -> None:
    """The robot game's arrays must fit in memory: checked before the first of them
    (the costs of :func:`formation_costs`) is allocated."""
    check_fits_in_memory("the game's cost and noise arrays", horizon + 1, game_bytes_per_step(
        n_robots, ROBOT_STATE * n_robots, ROBOT_CONTROL * n_robots))


def double_integrator(dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One robot's discretised double integrator (paper, Section IV-A)."""
    I2 = np.eye(2)
    A = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
    B = np.vstack([0.5 * dt**2 * I2, dt * I2])
    return A, B


def _position_selector(robot: int, n_robots: int) -> np.ndarray:
    S = np.zeros((2, ROBOT_STATE * n_robots))
    S[:, ROBOT_STATE * robot:ROBOT_STATE * robot + 2] = np.eye(2)
    return S


def formation_costs(n_robots: int, horizon: int, leader: int, reference: np.ndarray,
                    displacements: Mapping[tuple[int, int], np.ndarray],
                    control_weights: np.ndarray) -> Costs:
    """Costs of a leader-follower formation game, in the package's convention.

    The leader pays :math:`\\|p^\\ell_t - p_{\\mathrm{ref},t}\\|^2 + w_\\ell\\|u^\\ell_t\\|^2`; a
    follower i pays :math:`\\sum_{j:(i,j)\\in D}\\|p^i_t - p^j_t - d^{ij}\\|^2 + w_i\\|u^i_t\\|^2`.
    With the package's ½-convention, a squared norm :math:`\\|Dx - d\\|^2` is
    :math:`\\tfrac12(x^\\top (2D^\\top D) x + 2(-2D^\\top d)^\\top x) + \\|d\\|^2`, so the
    weights are doubled and the constants kept: the realised cost is the paper's
    :math:`J^i` exactly (conventions 6, 17).

    Returns ``Q (N, n, n), q (N, T+1, n), R (N, m, m), c (N, T+1)``.
    """
    n = ROBOT_STATE * n_robots
    m = ROBOT_CONTROL * n_robots
    T = horizon
    Q = np.zeros((n_robots, n, n))              # constant over time: only q and c vary
    q = np.zeros((n_robots, T + 1, n))
    c = np.zeros((n_robots, T + 1))
    R = np.zeros((n_robots, m, m))
    S_lead = _position_selector(leader, n_robots)
    Q[leader] += 2 * S_lead.T @ S_lead
    q[leader] -= 2 * reference @ S_lead
    c[leader] += np.sum(reference**2, axis=1)
    for (i, j), d in displacements.items():
        D = _position_selector(i, n_robots) - _position_selector(j, n_robots)
        d = np.asarray(d, dtype=float)
        Q[i] += 2 * D.T @ D
        q[i] -= 2 * D.T @ d
        c[i] += d @ d
    for i in range(n_robots):
        cu = slice(ROBOT_CONTROL * i, ROBOT_CONTROL * (i + 1))
        R[i, cu, cu] = 2 * control_weights[i] * np.eye(ROBOT_CONTROL)
    return Q, q, R, c


def robot_block(position_var: float, velocity_var: float) -> np.ndarray:
    """blockdiag(σ_p² I₂, σ_v² I₂), one robot's covariance."""
    return np.diag([position_var, position_var, velocity_var, velocity_var])


def build_robot_game(n_robots: int, horizon: int, dt: float, Q: ArrayLike, q: ArrayLike,
                     R: ArrayLike, c: ArrayLike, process_velocity_std: float) -> LQGame:
    """The joint double-integrator game with velocity process noise."""
    A1, B1 = double_integrator(dt)
    I = np.eye(n_robots)
    W = np.kron(I, robot_block(0.0, process_velocity_std**2))
    return LQGame(np.kron(I, A1), np.kron(I, B1), Q, q, R, np.zeros((n_robots, horizon,
                  ROBOT_CONTROL * n_robots)), W=W, state_dims=[ROBOT_STATE] * n_robots,
                  control_dims=[ROBOT_CONTROL] * n_robots, c=c, horizon=horizon)


def interagent_observations(n_robots: int, horizon: int, targets: Sequence[Sequence[int]],
                            position_std: float, velocity_std: float) -> Observations:
    """Robot i measures the full state of each robot in ``targets[i]``, one sensor each."""
    low, high = sorted((position_std**2, velocity_std**2))
    if low <= SYMMETRY_RTOL * high:
        # V's smallest eigenvalue would be lost beside its largest in double precision
        raise ScenarioError(
            f"position_noise_std = {position_std!r} and velocity_noise_std = {velocity_std!r} "
            f"are too far apart: the observation noise covariance V would hold the variances "
            f"{position_std**2:.3g} and {velocity_std**2:.3g}, and the larger must be less than "
            f"{1 / SYMMETRY_RTOL:.0e} times the smaller to stay positive definite in double "
            "precision")
    n = ROBOT_STATE * n_robots
    C, V, groups, names = [], [], [], []
    for tgt in targets:
        rows = np.zeros((ROBOT_STATE * len(tgt), n))
        for k, j in enumerate(tgt):
            rows[ROBOT_STATE * k:ROBOT_STATE * (k + 1), ROBOT_STATE * j:ROBOT_STATE * (j + 1)] = \
                np.eye(ROBOT_STATE)
        C.append(rows)
        V.append(np.kron(np.eye(len(tgt)), robot_block(position_std**2, velocity_std**2)))
        groups.append([ROBOT_STATE] * len(tgt))
        names.append([f"R{j + 1}" for j in tgt])
    return Observations(C, V, groups, names, horizon=horizon)
