"""A leader-follower swarm: the formation game for many robots."""

from __future__ import annotations

import numpy as np

from ..errors import ScenarioError
from .base import (
    Scenario,
    build_robot_game,
    check_parameters,
    check_robot_horizon,
    formation_costs,
    interagent_observations,
    robot_block,
)
from .formation import SQUARED_PARAMETERS, paper_reference

__all__ = ["swarm_formation", "triangle_offsets"]


def triangle_offsets(n_robots: int, spacing: float = 2.0) -> np.ndarray:
    """Formation positions relative to the leader, shape (n_robots, 2).

    Row r behind the leader holds r+1 robots at y = -spacing·r, x from -spacing·r
    to spacing·r in steps of 2·spacing; the first row is the paper's (-2, -2) and
    (2, -2). All displacements d^{ij} = o_i - o_j come from these offsets, so they
    are consistent by construction.
    """
    offsets = [(0.0, 0.0)]
    row = 1
    while len(offsets) < n_robots:
        for k in range(row + 1):
            if len(offsets) == n_robots:
                break
            offsets.append((spacing * (2 * k - row), -spacing * row))
        row += 1
    return np.array(offsets)


@np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
def swarm_formation(n_robots: int = 20, horizon: int = 150, *, dt: float = 0.05,
                    spacing: float = 2.0, coupling_radius: float | None = None,
                    sensing_radius: float | None = None,
                    leader_control_weight: float = 1.0,
                    follower_control_weight: float | None = None,
                    position_noise_std: float = 0.25, velocity_noise_std: float = 1.2,
                    process_velocity_std: float = 1.2, prior_position_std: float = 0.25,
                    prior_velocity_std: float = 1.2) -> Scenario:
    """The formation game for ``n_robots``: robot 0 leads, the others hold formation.

    Parameters
    ----------
    n_robots : int
        N ≥ 2.
    horizon, dt : int, float
    spacing : float
        Distance unit of the triangle formation (:func:`triangle_offsets`).
    coupling_radius : float, optional
        A follower pays for its displacement to every robot within this distance
        in the formation (default: to every other robot, as in the paper's game).
    sensing_radius : float, optional
        Each robot observes only the robots within this distance in the formation
        (itself included); default: every robot observes every robot (C^i = I).
    follower_control_weight : float, optional
        Default: the number of robots a follower is coupled to, as the printed J^i
        puts ‖u^i‖² inside the sum over the others (convention 5).

    Examples
    --------
    >>> import sparselqg as sl
    >>> sl.scenarios.swarm_formation(n_robots=5, horizon=20)
    Scenario('swarm-5': N=5, T=20, n=20, sensors=[5, 5, 5, 5, 5])
    """
    optional = [(name, value) for name, value in (
        ("follower_control_weight", follower_control_weight),
        ("coupling_radius", coupling_radius), ("sensing_radius", sensing_radius))
        if value is not None]
    check_parameters(
        integers=[("n_robots", n_robots, 2), ("horizon", horizon, 1)],
        positive=[("dt", dt), ("spacing", spacing),
                  ("leader_control_weight", leader_control_weight), *optional,
                  ("position_noise_std", position_noise_std),
                  ("velocity_noise_std", velocity_noise_std)],
        non_negative=[("process_velocity_std", process_velocity_std),
                      ("prior_position_std", prior_position_std),
                      ("prior_velocity_std", prior_velocity_std)],
        # the costs hold squared displacements, multiples of the spacing
        squared=(*SQUARED_PARAMETERS, "spacing"))
    n_robots, horizon = int(n_robots), int(horizon)
    check_robot_horizon(n_robots, horizon)
    offsets = triangle_offsets(n_robots, spacing)
    distance = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    displacements = {}
    neighbours = []
    for i in range(1, n_robots):
        coupled = [j for j in range(n_robots) if j != i
                   and (coupling_radius is None or distance[i, j] <= coupling_radius)]
        if not coupled:
            raise ScenarioError(f"robot {i} has no robot within coupling_radius {coupling_radius}")
        neighbours.append(coupled)
        for j in coupled:
            displacements[(i, j)] = offsets[i] - offsets[j]
    weights = np.array([leader_control_weight]
                       + [len(c) if follower_control_weight is None else follower_control_weight
                          for c in neighbours], dtype=float)
    ref = paper_reference(horizon, dt)
    Q, q, R, c = formation_costs(n_robots, horizon, 0, ref, displacements, weights)
    game = build_robot_game(n_robots, horizon, dt, Q, q, R, c, process_velocity_std)
    targets = [[j for j in range(n_robots)
                if sensing_radius is None or distance[i, j] <= sensing_radius]
               for i in range(n_robots)]
    observations = interagent_observations(n_robots, horizon, targets, position_noise_std,
                                           velocity_noise_std)
    start = np.array([30.0, 0.0])
    x0_mean = np.concatenate([np.concatenate([start + o, np.zeros(2)]) for o in offsets])
    prior_cov = np.kron(np.eye(n_robots), robot_block(prior_position_std**2,
                                                      prior_velocity_std**2))
    params = dict(n_robots=n_robots, horizon=horizon, dt=dt, spacing=spacing,
                  coupling_radius=coupling_radius, sensing_radius=sensing_radius,
                  leader_control_weight=leader_control_weight,
                  follower_control_weight=follower_control_weight,
                  position_noise_std=position_noise_std, velocity_noise_std=velocity_noise_std,
                  process_velocity_std=process_velocity_std,
                  prior_position_std=prior_position_std, prior_velocity_std=prior_velocity_std)
    return Scenario(game, observations, prior_cov, x0_mean, name=f"swarm-{n_robots}",
                    params=params, reference=ref, sensor_targets=targets)
