"""The paper's three-robot formation game (Section IV-A)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_finite, is_integer
from ..errors import ScenarioError, ScenarioWarning
from .base import (
    ROBOT_STATE,
    Scenario,
    build_robot_game,
    check_parameters,
    check_robot_horizon,
    check_squares,
    formation_costs,
    interagent_observations,
    robot_block,
)

__all__ = ["formation_game", "paper_reference", "displacement_inconsistencies",
           "checked_displacements", "N_ROBOTS"]

#: The displacements d^{ij} (p^i - p^j) as printed; robots 0, 1, 2 are R1, R2, R3.
PAPER_DISPLACEMENTS = {(1, 0): (-2.0, -2.0), (2, 0): (2.0, -2.0),
                       (1, 2): (4.0, 0.0), (2, 1): (-4.0, 0.0)}
#: The formation's robots: R1 leads, R2 and R3 follow.
N_ROBOTS = 3
#: The parameters the factory squares (dt in B, the noise levels into variances).
SQUARED_PARAMETERS = ("dt", "position_noise_std", "velocity_noise_std",
                      "process_velocity_std", "prior_position_std", "prior_velocity_std")
#: convention 4: d^{23} = [-4, 0] makes the three displacements agree.
CONSISTENT_DISPLACEMENTS = {(1, 0): (-2.0, -2.0), (2, 0): (2.0, -2.0),
                            (1, 2): (-4.0, 0.0), (2, 1): (4.0, 0.0)}


def paper_reference(horizon: int, dt: float, radius_x: float = 30.0, radius_y: float = 30.0,
                    frequency_y: float = 3.0) -> np.ndarray:
    """R1's reference at code steps t = 0..T, i.e. k = t+1 (convention 7), shape (T+1, 2)."""
    k = np.arange(1, horizon + 2)
    return np.column_stack([radius_x * np.cos(k * dt), radius_y * np.sin(frequency_y * k * dt)])


def displacement_inconsistencies(displacements: Mapping[tuple[int, int], ArrayLike]
                                 ) -> list[str]:
    """Every pair or triple of displacements that cannot hold at once."""
    problems = []
    d = {key: np.asarray(v, dtype=float) for key, v in displacements.items()}
    for (i, j), dij in d.items():
        if (j, i) in d and i < j and not np.allclose(dij, -d[(j, i)]):
            problems.append(f"d^{i + 1}{j + 1} != -d^{j + 1}{i + 1}")
        for (a, k), djk in d.items():
            if a == j and k != i and (i, k) in d and not np.allclose(dij + djk, d[(i, k)]):
                problems.append(f"d^{i + 1}{j + 1} + d^{j + 1}{k + 1} != d^{i + 1}{k + 1}")
    return problems


def checked_displacements(displacements: Mapping[tuple[int, int], ArrayLike],
                          n_robots: int) -> dict[tuple[int, int], np.ndarray]:
    """``{(i, j): d^{ij}}`` with i != j robots counted from 0 and each d two finite numbers."""
    if not isinstance(displacements, Mapping):
        raise ScenarioError("displacements must map robot pairs (i, j) to d^ij = (dx, dy), "
                            f"got {displacements!r}")
    out = {}
    for key, d in displacements.items():
        robots = key if isinstance(key, tuple) and len(key) == 2 else ()
        if len(robots) != 2 or robots[0] == robots[1] or not all(
                is_integer(k) and 0 <= k < n_robots for k in robots):
            raise ScenarioError(f"displacements key {key!r} must be two different robots "
                                f"(i, j), counted from 0 to {n_robots - 1}")
        i, j = int(robots[0]), int(robots[1])
        name = f"displacement d^{i + 1}{j + 1}"
        vector = as_float_array(name, d)
        if vector.shape != (2,):
            raise ScenarioError(f"{name} has shape {vector.shape}, expected (2,): (dx, dy)")
        check_finite(name, vector)
        check_squares(name, vector)
        out[(i, j)] = vector
    return out


@np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
def formation_game(variant: Literal["paper", "consistent"] = "paper", *, horizon: int = 150,
                   dt: float = 0.05, leader_control_weight: float = 1.0,
                   follower_control_weight: float = 2.0,
                   displacements: Mapping[tuple[int, int], ArrayLike] | None = None,
                   reference: ArrayLike | None = None, x0_mean: ArrayLike | None = None,
                   position_noise_std: float = 0.25, velocity_noise_std: float = 1.2,
                   process_velocity_std: float = 1.2, prior_position_std: float = 0.25,
                   prior_velocity_std: float = 1.2) -> Scenario:
    """The three-robot formation game of the paper, every number overridable.

    Parameters
    ----------
    variant : {"paper", "consistent"}
        ``"paper"`` uses the displacements as printed (inconsistent, convention 4; a
        :class:`~sparselqg.errors.ScenarioWarning` says so); ``"consistent"`` uses
        :math:`d^{23} = [-4, 0]`.
    horizon, dt : int, float
        T = 150 and Δt = 0.05 s.
    leader_control_weight, follower_control_weight : float
        Weights on ‖u^i‖²: 1 for R1; 2 for the followers, since the printed J^i puts
        ‖u^i‖² inside the sum over the two other robots (convention 5).
    displacements : dict {(i, j): (dx, dy)}, optional
        d^{ij} with robots counted from 0; overrides the variant's.
    reference : (T+1, 2) array_like, optional
        R1's reference path at t = 0..T (default: convention 7).
    x0_mean : (12,) array_like, optional
        Default (convention 8): R1 at the reference at k = 0, i.e. (30, 0), R2 and R3 at
        R1's position plus d^{21} and d^{31}, all velocities zero.
    position_noise_std, velocity_noise_std : float
        Observation noise, :math:`V^i = I_3\\otimes\\mathrm{blockdiag}(0.25^2I_2, 1.2^2I_2)`.
    process_velocity_std : float
        :math:`W^i = \\mathrm{blockdiag}(0_{2}, 1.2^2 I_2)`.
    prior_position_std, prior_velocity_std : float
        :math:`\\Sigma^-_{x,1} = I_3\\otimes\\mathrm{blockdiag}(0.25^2I_2, 1.2^2I_2)`.

    Examples
    --------
    >>> import sparselqg as sl
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=150)
    >>> sc
    Scenario('formation-consistent': N=3, T=150, n=12, sensors=[3, 3, 3])
    >>> sc.game, sc.observations.names[0], sc.params["dt"]
    (LQGame(N=3, T=150, n=12, m=6), ['R1', 'R2', 'R3'], 0.05)
    """
    if variant not in ("paper", "consistent"):
        raise ScenarioError(f"variant must be 'paper' or 'consistent', got {variant!r}")
    check_parameters(
        integers=[("horizon", horizon, 1)],
        positive=[("dt", dt), ("leader_control_weight", leader_control_weight),
                  ("follower_control_weight", follower_control_weight),
                  ("position_noise_std", position_noise_std),
                  ("velocity_noise_std", velocity_noise_std)],
        non_negative=[("process_velocity_std", process_velocity_std),
                      ("prior_position_std", prior_position_std),
                      ("prior_velocity_std", prior_velocity_std)],
        squared=SQUARED_PARAMETERS)
    horizon = int(horizon)
    n_robots = N_ROBOTS
    check_robot_horizon(n_robots, horizon)
    if displacements is None:
        displacements = PAPER_DISPLACEMENTS if variant == "paper" else CONSISTENT_DISPLACEMENTS
    displacements = checked_displacements(displacements, n_robots)
    ref = (paper_reference(horizon, dt) if reference is None
           else as_float_array("reference", reference))
    check_finite("reference", ref)
    check_squares("reference", ref)
    if ref.shape != (horizon + 1, 2):
        raise ScenarioError(f"reference has shape {ref.shape}, expected {(horizon + 1, 2)}")
    problems = tuple(displacement_inconsistencies(displacements))
    if problems:
        warnings.warn("formation displacements are inconsistent (docs/conventions.md, 4): "
                      + "; ".join(problems), ScenarioWarning,
                      stacklevel=3)   # past the np.errstate wrapper, to the caller
    weights = np.array([leader_control_weight] + [follower_control_weight] * 2, dtype=float)
    Q, q, R, c = formation_costs(n_robots, horizon, 0, ref, displacements, weights)
    game = build_robot_game(n_robots, horizon, dt, Q, q, R, c, process_velocity_std)
    observations = interagent_observations(n_robots, horizon, [list(range(n_robots))] * 3,
                                           position_noise_std, velocity_noise_std)
    if x0_mean is None:
        start = np.array([30.0, 0.0])
        positions = [start, start + displacements.get((1, 0), 0.0),
                     start + displacements.get((2, 0), 0.0)]
        x0_mean = np.concatenate([np.concatenate([p, np.zeros(2)]) for p in positions])
    x0_mean = as_float_array("x0_mean", x0_mean)
    if x0_mean.shape != (ROBOT_STATE * n_robots,):
        raise ScenarioError(f"x0_mean has shape {x0_mean.shape}, expected (12,)")
    check_finite("x0_mean", x0_mean)
    prior_cov = np.kron(np.eye(n_robots), robot_block(prior_position_std**2,
                                                      prior_velocity_std**2))
    params = dict(variant=variant, horizon=horizon, dt=dt,
                  leader_control_weight=leader_control_weight,
                  follower_control_weight=follower_control_weight,
                  displacements={f"{i + 1}{j + 1}": d.tolist()
                                 for (i, j), d in sorted(displacements.items())},
                  position_noise_std=position_noise_std, velocity_noise_std=velocity_noise_std,
                  process_velocity_std=process_velocity_std,
                  prior_position_std=prior_position_std, prior_velocity_std=prior_velocity_std)
    return Scenario(game, observations, prior_cov, x0_mean, name=f"formation-{variant}",
                    params=params, reference=ref, sensor_targets=[[0, 1, 2]] * 3,
                    warnings=problems)
