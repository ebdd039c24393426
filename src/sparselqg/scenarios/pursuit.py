"""A pursuit-evasion game: two planar double-integrator robots, one chasing the other.

Robot 0, the pursuer, pays for its squared distance to robot 1, the evader; the
evader is paid for the same distance (its state weight is negative
semidefinite), and both pay for their accelerations. The game is not zero-sum
unless the weights make it so; it is a general LQ game with an indefinite Q,
solvable wherever each player's second-order condition holds (docs/games.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_finite
from ..errors import ScenarioError
from ..observation import Observations
from .base import (
    ROBOT_CONTROL,
    ROBOT_STATE,
    Costs,
    Scenario,
    build_robot_game,
    check_parameters,
    check_robot_horizon,
    robot_block,
)

__all__ = ["pursuit_evasion"]

PURSUER, EVADER = 0, 1

#: The pursuer at the origin, the evader 10 m east and 5 m north, both at rest.
DEFAULT_X0_MEAN = (0.0, 0.0, 0.0, 0.0, 10.0, 5.0, 0.0, 0.0)


def _position(robot: int) -> np.ndarray:
    """The (2, 8) rows that read a robot's position from the joint state."""
    rows = np.zeros((2, 2 * ROBOT_STATE))
    rows[:, ROBOT_STATE * robot:ROBOT_STATE * robot + 2] = np.eye(2)
    return rows


def pursuit_costs(horizon: int, capture_weight: float, evasion_weight: float,
                  pursuer_control_weight: float, evader_control_weight: float
                  ) -> Costs:
    """``Q (2, n, n), q (2, T+1, n), R (2, m, m), c (2, T+1)`` in the package's ½
    convention: the pursuer pays :math:`w_c\\|p^0 - p^1\\|^2 + r_0\\|u^0\\|^2`, the
    evader :math:`-w_e\\|p^0 - p^1\\|^2 + r_1\\|u^1\\|^2`, at every step (the
    distance also at the end)."""
    n, m = 2 * ROBOT_STATE, 2 * ROBOT_CONTROL
    D = _position(PURSUER) - _position(EVADER)
    Q = np.stack([2 * capture_weight * D.T @ D, -2 * evasion_weight * D.T @ D])
    R = np.zeros((2, m, m))
    for robot, weight in ((PURSUER, pursuer_control_weight), (EVADER, evader_control_weight)):
        cu = slice(ROBOT_CONTROL * robot, ROBOT_CONTROL * (robot + 1))
        R[robot, cu, cu] = 2 * weight * np.eye(ROBOT_CONTROL)
    return Q, np.zeros((2, horizon + 1, n)), R, np.zeros((2, horizon + 1))


def pursuit_observations(horizon: int, gps_std: float, relative_std: float) -> Observations:
    """Each robot's two sensors: a GPS-like fix of its own position and a range-free
    relative position of the other robot (the other's position minus its own)."""
    C, V, names = [], [], []
    for robot, other in ((PURSUER, EVADER), (EVADER, PURSUER)):
        own = _position(robot)
        C.append(np.vstack([own, _position(other) - own]))
        V.append(np.diag([gps_std**2] * 2 + [relative_std**2] * 2))
        names.append(["gps", "relative"])
    return Observations(C, V, [[2, 2]] * 2, names, horizon=horizon)


@np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
def pursuit_evasion(*, horizon: int = 60, dt: float = 0.1, capture_weight: float = 1.0,
                    evasion_weight: float = 0.5, pursuer_control_weight: float = 1.0,
                    evader_control_weight: float = 2.0, gps_std: float = 1.0,
                    relative_std: float = 0.3, process_velocity_std: float = 0.2,
                    prior_position_std: float = 1.0, prior_velocity_std: float = 0.5,
                    x0_mean: ArrayLike | None = None) -> Scenario:
    """Robot 0 pursues robot 1, which evades; both are double integrators.

    Parameters
    ----------
    horizon, dt : int, float
    capture_weight : float
        The pursuer's weight on the squared distance.
    evasion_weight : float
        The evader's reward on the squared distance (a negative state weight).
    pursuer_control_weight, evader_control_weight : float
        Weights on each robot's squared acceleration. The evader's must be large
        enough beside ``evasion_weight`` for its problem to be bounded: if not,
        :func:`~sparselqg.solve_feedback_nash` names the step where its
        second-order condition fails.
    gps_std, relative_std : float
        Noise of the own-position (GPS-like) and relative-position sensors.
    process_velocity_std : float
        Velocity process noise, :math:`W = I_2\\otimes\\mathrm{blockdiag}(0_2, \\sigma^2 I_2)`.
    prior_position_std, prior_velocity_std : float
        The initial state's covariance, per robot.
    x0_mean : (8,) array_like, optional
        ``[p^0, v^0, p^1, v^1]``; default :data:`DEFAULT_X0_MEAN`.

    Examples
    --------
    >>> import sparselqg as sl
    >>> sl.scenarios.pursuit_evasion()
    Scenario('pursuit-evasion': N=2, T=60, n=8, sensors=[2, 2])
    """
    check_parameters(
        integers=[("horizon", horizon, 1)],
        positive=[("dt", dt), ("capture_weight", capture_weight),
                  ("pursuer_control_weight", pursuer_control_weight),
                  ("evader_control_weight", evader_control_weight),
                  ("gps_std", gps_std), ("relative_std", relative_std)],
        non_negative=[("evasion_weight", evasion_weight),
                      ("process_velocity_std", process_velocity_std),
                      ("prior_position_std", prior_position_std),
                      ("prior_velocity_std", prior_velocity_std)],
        squared=("dt", "gps_std", "relative_std", "process_velocity_std",
                 "prior_position_std", "prior_velocity_std"))
    horizon = int(horizon)
    check_robot_horizon(2, horizon)
    x0 = np.array(DEFAULT_X0_MEAN if x0_mean is None else as_float_array("x0_mean", x0_mean))
    if x0.shape != (2 * ROBOT_STATE,):
        raise ScenarioError(f"x0_mean has shape {x0.shape}, expected ({2 * ROBOT_STATE},)")
    check_finite("x0_mean", x0)
    Q, q, R, c = pursuit_costs(horizon, capture_weight, evasion_weight,
                               pursuer_control_weight, evader_control_weight)
    game = build_robot_game(2, horizon, dt, Q, q, R, c, process_velocity_std)
    observations = pursuit_observations(horizon, gps_std, relative_std)
    prior_cov = np.kron(np.eye(2), robot_block(prior_position_std**2, prior_velocity_std**2))
    params = dict(horizon=horizon, dt=dt, capture_weight=capture_weight,
                  evasion_weight=evasion_weight,
                  pursuer_control_weight=pursuer_control_weight,
                  evader_control_weight=evader_control_weight, gps_std=gps_std,
                  relative_std=relative_std, process_velocity_std=process_velocity_std,
                  prior_position_std=prior_position_std, prior_velocity_std=prior_velocity_std)
    # the relative sensor's target is the other robot (the adaptive rule's λ)
    return Scenario(game, observations, prior_cov, x0, name="pursuit-evasion", params=params,
                    sensor_targets=[[PURSUER, EVADER], [EVADER, PURSUER]])
