"""Two vehicles merging on a highway: GPS, odometry and a radar each, a tunnel
where one vehicle's GPS degrades (docs/penalty.md)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import is_integer
from ..errors import ScenarioError
from ..game import LQGame
from ..observation import Observations
from .base import Costs, Scenario, check_parameters

__all__ = ["highway_merge", "VEHICLE_STATE", "SENSOR_NAMES"]

#: A vehicle's state [s, v]: its distance along the road (m) and its speed (m/s).
VEHICLE_STATE = 2
#: Every vehicle's sensors, in order: its own position, its own speed, and the
#: other vehicle's position and speed relative to its own (two rows).
SENSOR_NAMES = ("GPS", "odometry", "radar")
#: The parameters the factory squares (dt in B, the noise levels into variances).
SQUARED_PARAMETERS = ("dt", "gps_noise_std", "odometry_noise_std", "radar_position_noise_std",
                      "radar_velocity_noise_std", "process_velocity_std", "prior_position_std",
                      "prior_velocity_std", "tunnel_noise_factor")


def _checked_tunnel(tunnel: object, horizon: int) -> tuple[int, int] | None:
    """``(start, stop)``: the steps start <= t < stop inside the tunnel, or None."""
    if tunnel is None:
        return None
    if not (isinstance(tunnel, tuple | list) and len(tunnel) == 2
            and all(is_integer(k) for k in tunnel)):
        raise ScenarioError(f"tunnel must be two steps (start, stop), or None, got {tunnel!r}")
    start, stop = (int(k) for k in tunnel)
    if not 0 <= start <= stop <= horizon + 1:
        raise ScenarioError(f"tunnel = ({start}, {stop}) must satisfy 0 <= start <= stop <= "
                            f"T+1 = {horizon + 1}")
    return start, stop


def _merge_costs(horizon: int, merge_step: int, gap: float, gap_weight: float,
                 speed_weight: float, control_weight: float
                 ) -> Costs:
    """Both players pay gap_weight (s₁ − s₀ − gap)² + speed_weight (v₁ − v₀)² from
    the merge step on, and control_weight u_i² always, in the package's
    ½-convention (weights doubled, the constant kept: conventions 6, 17)."""
    n, N = 2 * VEHICLE_STATE, 2
    D_gap = np.array([[-1.0, 0.0, 1.0, 0.0]])
    D_speed = np.array([[0.0, -1.0, 0.0, 1.0]])
    merged = (np.arange(horizon + 1) >= merge_step).astype(float)
    weight = 2 * (gap_weight * D_gap.T @ D_gap + speed_weight * D_speed.T @ D_speed)
    Q = np.broadcast_to(merged[:, None, None] * weight, (N, horizon + 1, n, n)).copy()
    q = np.broadcast_to(merged[:, None] * (-2 * gap_weight * gap * D_gap[0]),
                        (N, horizon + 1, n)).copy()
    c = np.broadcast_to(merged * gap_weight * gap**2, (N, horizon + 1)).copy()
    R = np.zeros((N, N, N))
    for i in range(N):
        R[i, i, i] = 2 * control_weight
    return Q, q, R, c


def _vehicle_sensors(vehicle: int, horizon: int, tunnel: tuple[int, int] | None,
                     tunnel_vehicle: int, tunnel_noise_factor: float, gps_std: float,
                     odometry_std: float, radar_position_std: float, radar_velocity_std: float
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vehicle ``vehicle``'s C (4, 4) and V (T+1, 4, 4): GPS, odometry, radar."""
    own, other = VEHICLE_STATE * vehicle, VEHICLE_STATE * (1 - vehicle)
    C = np.zeros((4, 2 * VEHICLE_STATE))
    C[0, own] = 1.0                                     # GPS: own position
    C[1, own + 1] = 1.0                                 # odometry: own speed
    C[2, [other, own]] = 1.0, -1.0                      # radar: relative position
    C[3, [other + 1, own + 1]] = 1.0, -1.0              # and relative speed
    variances = np.array([gps_std**2, odometry_std**2, radar_position_std**2,
                          radar_velocity_std**2])
    V = np.broadcast_to(np.diag(variances), (horizon + 1, 4, 4)).copy()
    if tunnel is not None and vehicle == tunnel_vehicle:
        V[tunnel[0]:tunnel[1], 0, 0] *= tunnel_noise_factor**2
    return C, V


@np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
def highway_merge(*, horizon: int = 40, dt: float = 0.1, merge_step: int = 30,
                  gap: float = 15.0, gap_weight: float = 1.0, speed_weight: float = 1.0,
                  control_weight: float = 0.5, gps_noise_std: float = 2.0,
                  odometry_noise_std: float = 0.1, radar_position_noise_std: float = 0.5,
                  radar_velocity_noise_std: float = 0.3,
                  tunnel: tuple[int, int] | None = (10, 25),
                  tunnel_vehicle: int = 0, tunnel_noise_factor: float = 30.0,
                  process_velocity_std: float = 0.5, prior_position_std: float = 2.0,
                  prior_velocity_std: float = 1.0,
                  x0_mean: ArrayLike = (-60.0, 20.0, -50.0, 18.0)) -> Scenario:
    """Two vehicles merging: vehicle 0 on the main road, vehicle 1 on the ramp.

    Each vehicle is a 1-D double integrator along the road, state [s, v] (m,
    m/s), control its acceleration; the joint state is [s₀, v₀, s₁, v₁]. Both
    players pay ``gap_weight (s₁ − s₀ − gap)² + speed_weight (v₁ − v₀)²`` from
    ``merge_step`` on (vehicle 1 merges ``gap`` metres ahead, at the same
    speed) and ``control_weight u_i²`` at every step. Each vehicle has three
    sensors: GPS (its position, noise ``gps_noise_std`` m, times
    ``tunnel_noise_factor`` for ``tunnel_vehicle`` in the steps
    ``tunnel[0] <= t < tunnel[1]``), odometry (its speed) and a radar (the other
    vehicle's position and speed relative to its own, two rows).

    Parameters
    ----------
    horizon, dt, merge_step : int, float, int
        T, Δt (s) and the first step of the merge costs (0 <= merge_step <= T).
    gap, gap_weight, speed_weight, control_weight : float
    gps_noise_std, odometry_noise_std : float
        Standard deviations, m and m/s.
    radar_position_noise_std, radar_velocity_noise_std : float
    tunnel : (int, int) or None
        Steps [start, stop) in the tunnel.
    tunnel_vehicle : {0, 1}
    tunnel_noise_factor : float
        How much the GPS noise's standard deviation grows in the tunnel.
    process_velocity_std : float
        Process noise on each speed, m/s per step.
    prior_position_std, prior_velocity_std : float
        The common prior :math:`\\Sigma^-_{x,1}`, diagonal.
    x0_mean : (4,) array_like
        :math:`\\bar x_1 = [s_0, v_0, s_1, v_1]`.

    Examples
    --------
    >>> import sparselqg as sl
    >>> sc = sl.scenarios.highway_merge()
    >>> sc, sc.observations.names[0]
    (Scenario('highway-merge': N=2, T=40, n=4, sensors=[3, 3]), ['GPS', 'odometry', 'radar'])
    """
    check_parameters(
        integers=[("horizon", horizon, 1)],
        positive=[("dt", dt), ("control_weight", control_weight),
                  ("gps_noise_std", gps_noise_std), ("odometry_noise_std", odometry_noise_std),
                  ("radar_position_noise_std", radar_position_noise_std),
                  ("radar_velocity_noise_std", radar_velocity_noise_std),
                  ("tunnel_noise_factor", tunnel_noise_factor)],
        non_negative=[("gap", gap), ("gap_weight", gap_weight),
                      ("speed_weight", speed_weight),
                      ("process_velocity_std", process_velocity_std),
                      ("prior_position_std", prior_position_std),
                      ("prior_velocity_std", prior_velocity_std)],
        squared=SQUARED_PARAMETERS)
    horizon = int(horizon)
    if not is_integer(merge_step) or not 0 <= merge_step <= horizon:
        raise ScenarioError(f"merge_step must be a step from 0 to T = {horizon}, "
                            f"got {merge_step!r}")
    if tunnel_vehicle not in (0, 1) or isinstance(tunnel_vehicle, bool):
        raise ScenarioError(f"tunnel_vehicle must be 0 or 1, got {tunnel_vehicle!r}")
    tunnel = _checked_tunnel(tunnel, horizon)
    mean = np.asarray(x0_mean, dtype=float)
    if mean.shape != (2 * VEHICLE_STATE,) or not np.isfinite(mean).all():
        raise ScenarioError(f"x0_mean must be four finite numbers [s0, v0, s1, v1], "
                            f"got {x0_mean!r}")
    A1 = np.array([[1.0, dt], [0.0, 1.0]])
    B1 = np.array([[0.5 * dt**2], [dt]])
    Q, q, R, c = _merge_costs(horizon, int(merge_step), gap, gap_weight, speed_weight,
                              control_weight)
    game = LQGame(np.kron(np.eye(2), A1), np.kron(np.eye(2), B1), Q, q, R,
                  np.zeros((2, horizon, 2)),
                  W=np.kron(np.eye(2), np.diag([0.0, process_velocity_std**2])),
                  state_dims=[VEHICLE_STATE] * 2, control_dims=[1, 1], c=c, horizon=horizon)
    sensors = [_vehicle_sensors(i, horizon, tunnel, tunnel_vehicle, tunnel_noise_factor,
                                gps_noise_std, odometry_noise_std, radar_position_noise_std,
                                radar_velocity_noise_std) for i in range(2)]
    observations = Observations([s[0] for s in sensors], [s[1] for s in sensors],
                                [[1, 1, 2]] * 2, [list(SENSOR_NAMES)] * 2)
    prior_cov = np.kron(np.eye(2), np.diag([prior_position_std**2, prior_velocity_std**2]))
    params = dict(horizon=horizon, dt=dt, merge_step=int(merge_step), gap=gap,
                  gap_weight=gap_weight, speed_weight=speed_weight,
                  control_weight=control_weight, gps_noise_std=gps_noise_std,
                  odometry_noise_std=odometry_noise_std,
                  radar_position_noise_std=radar_position_noise_std,
                  radar_velocity_noise_std=radar_velocity_noise_std,
                  tunnel=None if tunnel is None else list(tunnel),
                  tunnel_vehicle=int(tunnel_vehicle), tunnel_noise_factor=tunnel_noise_factor,
                  process_velocity_std=process_velocity_std,
                  prior_position_std=prior_position_std, prior_velocity_std=prior_velocity_std,
                  x0_mean=mean.tolist())
    # GPS and odometry read the vehicle itself; the radar is listed under the other
    return Scenario(game, observations, prior_cov, mean, name="highway-merge", params=params,
                    sensor_targets=[[0, 0, 1], [1, 1, 0]])
