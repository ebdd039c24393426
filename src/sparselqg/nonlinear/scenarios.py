"""Nonlinear scenarios: the intersection of ilqgames, iLQGames.jl's unicycle, and the
paper's formation with 4-D unicycle robots.

Costs follow the ½-convention of ilqgames (½·w·residual²) except where a scenario
says otherwise; each factory returns a :class:`NonlinearScenario` (the game, x0,
the parameters, and what a figure draws). Parameters are documented in
docs/nonlinear.md.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ScenarioError
from ._jax import require_jax
from .game import NonlinearGame, concatenated, discretize

#: Continuous dynamics ``dxdt(x, u, time)`` on JAX arrays (what :func:`discretize` takes).
ContinuousDynamics: TypeAlias = Callable[[Any, Any, Any], Any]

__all__ = ["NonlinearScenario", "intersection", "intersection_steps", "unicycle_example",
           "unicycle_formation", "car_5d", "unicycle_4d", "polyline_signed_distance"]


@dataclass(frozen=True)
class NonlinearScenario:
    """A nonlinear game with its initial state.

    Attributes
    ----------
    game : NonlinearGame
    x0 : (n,) ndarray
    name : str
    params : dict
        The parameters that built it (written to summaries).
    positions : tuple of (int, int)
        The state indices of each agent's (x, y), for figures.
    paths : dict
        Named (k, 2) polylines a figure draws (lanes, a reference).
    """

    game: NonlinearGame
    x0: np.ndarray
    name: str
    params: dict[str, Any] = field(default_factory=dict)
    positions: tuple[tuple[int, int], ...] = ()
    paths: dict[str, np.ndarray] = field(default_factory=dict)


def car_5d(inter_axle: float) -> ContinuousDynamics:
    """Bicycle car [px, py, θ, φ, v] with controls [ω (steering rate), a]."""
    _, jnp = require_jax()

    def dxdt(x: Any, u: Any, time: Any) -> Any:
        return jnp.stack([x[4] * jnp.cos(x[2]), x[4] * jnp.sin(x[2]),
                          x[4] * jnp.tan(x[3]) / inter_axle, u[0], u[1]])
    return dxdt


def unicycle_4d(x: Any, u: Any, time: Any) -> Any:
    """Unicycle [px, py, θ, v] with controls [ω, a]."""
    _, jnp = require_jax()
    return jnp.stack([x[3] * jnp.cos(x[2]), x[3] * jnp.sin(x[2]), u[0], u[1]])


def polyline_signed_distance(points: np.ndarray) -> Callable[[Any], Any]:
    """``d(p)``: the distance from p to the polyline through ``points``, positive to
    the left of its direction (the closest segment decides)."""
    _, jnp = require_jax()
    a, b = np.asarray(points[:-1], float), np.asarray(points[1:], float)
    direction = jnp.asarray(b - a)
    length2 = jnp.sum(direction**2, axis=1)
    a = jnp.asarray(a)

    def distance(p: Any) -> Any:
        s = jnp.clip(jnp.sum((p - a) * direction, axis=1) / length2, 0.0, 1.0)
        offset = p - (a + s[:, None] * direction)
        dist2 = jnp.sum(offset**2, axis=1)
        k = jnp.argmin(dist2)
        side = jnp.sign(direction[k, 0] * offset[k, 1] - direction[k, 1] * offset[k, 0])
        return side * jnp.sqrt(dist2[k] + 1e-12)
    return distance


def _positive(name: str, value: object) -> None:
    if not (isinstance(value, int | float) and not isinstance(value, bool)
            and np.isfinite(value) and value > 0):
        raise ScenarioError(f"{name} must be a positive number, got {value!r}")


def _steps(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ScenarioError(f"{name} must be a positive integer, got {value!r}")


#: The intersection's numbers: ilqgames' three-player intersection example as its
#: authors tuned it for the published timings (the 14-state version with 5-D cars,
#: src/three_player_intersection_example.cpp at commit f079a38, 2019-11-24).
INTERSECTION: dict[str, Any] = dict(
    inter_axle=4.0, lane_weight=25.0, lane_boundary_weight=100.0, lane_half_width=2.5,
    proximity_weights=(50.0, 50.0, 10.0), min_proximity=6.0, speed_limit_weight=10.0,
    nominal_speed_weight=10.0, max_speeds=(12.0, 12.0, 2.0), min_speed=1.0,
    nominal_speeds=(8.0, 5.0, 1.5), control_weight=0.1, goal_weight=0.1,
    goals=((-6.0, 600.0), (500.0, 12.0), (100.0, 16.0)), goal_window=0.5,
    integration_substeps=2,
    x0=(-2.0, -30.0, np.pi / 2, 0.0, 5.0, -10.0, 45.0, -np.pi / 2, 0.0, 5.0,
        -11.0, 16.0, 0.0, 1.25))


def _intersection_lanes(x0: np.ndarray) -> dict[str, np.ndarray]:
    """Car 1 drives north, car 2 south then turns east, the pedestrian walks east."""
    x1, x2, y3 = x0[0], x0[5], x0[11]
    return {"lane 1": np.array([[x1, -1000.0], [x1, 1000.0]]),
            "lane 2": np.array([[x2, 1000.0], [x2, 18.0], [x2 + 0.5, 15.0], [x2 + 1.0, 14.0],
                                [x2 + 3.0, 12.5], [x2 + 6.0, 12.0], [1000.0, 12.0]]),
            "lane 3": np.array([[-1000.0, y3], [1000.0, y3]])}


#: The weight of the cars' steering-angle penalty beyond ``steering_limit`` (as the lane
#: boundary's: ½·100·(``|φ|`` - limit)²).
STEERING_LIMIT_WEIGHT = 100.0


#: The two ways of counting the intersection's horizon (:func:`intersection`).
CONVENTIONS = ("sparselqg", "ilqgames")


def intersection_steps(horizon: int, dt: float, convention: str = "sparselqg"
                       ) -> tuple[int, int]:
    """``(T, goal_from)``: the game's number of control steps and the first step of the
    goal window for ``horizon`` in ``convention``. Ours: ``horizon`` control steps
    (T + 1 states, the terminal cost at T), the goal from T - 0.5 s/dt on, T included.
    ilqgames': ``horizon`` states (its ``time::kNumTimeSteps``), so T = horizon - 1
    control steps, and the goal window on its last 0.5 s/dt stages (ilqgames' last stage,
    t = horizon - 1, is our terminal one: its control there moves nothing)."""
    if convention not in CONVENTIONS:
        raise ScenarioError(f"convention must be one of {list(CONVENTIONS)}, got "
                            f"{convention!r}")
    window = round(INTERSECTION["goal_window"] / dt)
    if convention == "sparselqg":
        return horizon, horizon - window
    if horizon < 2:
        raise ScenarioError(f"horizon must be at least 2 states in ilqgames' convention, got "
                            f"{horizon!r}")
    return horizon - 1, horizon - window


def intersection(horizon: int = 100, dt: float = 0.1, x0: ArrayLike | None = None, *,
                 steering_limit: float | None = 1.0,
                 convention: Literal["sparselqg", "ilqgames"] = "sparselqg"
                 ) -> NonlinearScenario:
    """Two cars (5-D bicycles) and a pedestrian (4-D unicycle), 14 states, 6 controls.

    Each player pays ½·w·d² for its distance d to its lane's centre, ½·w·(``|d|`` -
    half width)² beyond the lane, ½·w·(v - v_nom)² and ½·w·(v beyond [v_min,
    v_max])² on its speed, ½·0.1·‖u_i‖² on its own controls, ½·w_i·(6 m -
    ‖p_i - p_j‖)² when another agent is nearer than 6 m (non-convex), and, in the
    horizon's last 0.5 s (steps t ≥ T - 0.5 s/dt, absolute step indices as
    ilqgames' absolute times), ½·0.1·‖p_i - goal_i‖². The terminal cost is the
    state part at T. Two RK4 steps per dt, as ilqgames integrates; the numbers of
    ilqgames' example (:data:`INTERSECTION`, docs/nonlinear.md); T = 100 is its
    10 s horizon. Each car also pays ½·100·(``|φ|`` - ``steering_limit``)² beyond its
    steering limit (rad; not in ilqgames, where nothing bounds φ and equilibria with
    ``|φ|`` of radians exist, artifacts of tan φ; None: ilqgames' costs exactly).
    ``convention="ilqgames"`` counts ``horizon`` as ilqgames does, in states: T =
    horizon - 1 control steps and the goal on the last 0.5 s/dt stages
    (:func:`intersection_steps`), so that costs and trajectories compare with its
    output (docs/nonlinear.md).
    """
    _steps("horizon", horizon)
    _positive("dt", dt)
    if steering_limit is not None:
        _positive("steering_limit", steering_limit)
    _, jnp = require_jax()
    c = INTERSECTION
    x0 = np.array(c["x0"] if x0 is None else x0, dtype=float)
    if x0.shape != (14,):
        raise ScenarioError(f"x0 has shape {x0.shape}, expected (14,)")
    state_dims, control_dims = (5, 5, 4), (2, 2, 2)
    # each player moves its own subsystem (ilqgames' ConcatenatedDynamicalSystem)
    dynamics = [discretize(system, dt, substeps=c["integration_substeps"])
                for system in (car_5d(c["inter_axle"]), car_5d(c["inter_axle"]), unicycle_4d)]
    lanes = _intersection_lanes(x0)
    lane_distance = [polyline_signed_distance(p) for p in lanes.values()]
    pos = ((0, 1), (5, 6), (10, 11))
    speed = (4, 9, 13)
    steering = (3, 8)
    # ilqgames' FinalTimeCost: active from the time T·dt - window on
    steps, goal_from = intersection_steps(horizon, dt, convention)
    goals = jnp.asarray(c["goals"])

    def hinge(z: Any) -> Any:
        return jnp.maximum(z, 0.0)

    def state_cost(i: int, x: Any, t: Any) -> Any:
        p = jnp.stack([x[pos[i][0]], x[pos[i][1]]])
        d = lane_distance[i](p)
        v = x[speed[i]]
        cost = 0.5 * c["lane_weight"] * d**2
        cost += 0.5 * c["lane_boundary_weight"] * (hinge(d - c["lane_half_width"])**2
                                                   + hinge(-d - c["lane_half_width"])**2)
        cost += 0.5 * c["nominal_speed_weight"] * (v - c["nominal_speeds"][i])**2
        cost += 0.5 * c["speed_limit_weight"] * (hinge(v - c["max_speeds"][i])**2
                                                 + hinge(c["min_speed"] - v)**2)
        if steering_limit is not None and i < len(steering):
            phi = x[steering[i]]
            cost += 0.5 * STEERING_LIMIT_WEIGHT * (hinge(phi - steering_limit)**2
                                                   + hinge(-phi - steering_limit)**2)
        cost += jnp.where(t >= goal_from,
                          0.5 * c["goal_weight"] * jnp.sum((p - goals[i])**2), 0.0)
        for j in range(3):
            if j != i:
                q = jnp.stack([x[pos[j][0]], x[pos[j][1]]])
                gap = jnp.sqrt(jnp.sum((p - q)**2) + 1e-12)
                cost += 0.5 * c["proximity_weights"][i] * hinge(c["min_proximity"] - gap)**2
        return cost

    def stage(i: int) -> Callable[[Any, Any, Any], Any]:
        own = slice(2 * i, 2 * i + 2)
        return lambda x, u, t: (state_cost(i, x, t)
                                + 0.5 * c["control_weight"] * jnp.sum(u[own]**2))

    game = NonlinearGame(dynamics, [stage(i) for i in range(3)],
                         [lambda x, t, i=i: state_cost(i, x, t) for i in range(3)],
                         state_dims=state_dims, control_dims=control_dims, horizon=steps)
    params = dict(horizon=horizon, dt=dt, steering_limit=steering_limit, convention=convention)
    return NonlinearScenario(game, x0, "intersection", params, pos,
                             {name: np.clip(p, -60, 60) for name, p in lanes.items()})


def unicycle_example(horizon: int = 200, dt: float = 0.1,
                     x0: ArrayLike = (1.0, 1.0, 0.0, 0.5)) -> NonlinearScenario:
    """iLQGames.jl's README game: two players share one unicycle [px, py, θ, v];
    player 1 steers (ω) and pays px² + py² + ω², player 2 accelerates (a) and pays
    (v - 1)² + a² (no ½, as written there). Euler at dt, as iLQGames.jl
    discretises; the terminal cost is the state part at T. The players split the
    state (px, py) / (θ, v) only to name their strategy blocks."""
    _steps("horizon", horizon)
    _positive("dt", dt)
    x0 = np.array(x0, dtype=float)
    if x0.shape != (4,):
        raise ScenarioError(f"x0 has shape {x0.shape}, expected (4,)")
    dynamics = discretize(unicycle_4d, dt, method="euler")
    stage = [lambda x, u, t: x[0]**2 + x[1]**2 + u[0]**2,
             lambda x, u, t: (x[3] - 1.0)**2 + u[1]**2]
    terminal = [lambda x, t: x[0]**2 + x[1]**2, lambda x, t: (x[3] - 1.0)**2]
    game = NonlinearGame(dynamics, stage, terminal, state_dims=(2, 2), control_dims=(1, 1),
                         horizon=horizon)
    return NonlinearScenario(game, x0, "unicycle", dict(horizon=horizon, dt=dt), ((0, 1),))


def unicycle_formation(reference: ArrayLike, displacements: Mapping[tuple[int, int], ArrayLike],
                       *, horizon: int = 150, dt: float = 0.05,
                       leader_control_weight: float = 1.0, follower_control_weight: float = 2.0,
                       x0: ArrayLike | None = None) -> NonlinearScenario:
    """The paper's three-robot formation with 4-D unicycle robots [px, py, θ, v] (RK4).

    Costs as the paper prints them (convention 17, no ½): the leader pays
    ‖p¹_t - p_ref,t‖² + w₁‖u¹_t‖², follower i pays Σ_j ‖pⁱ_t - pʲ_t - dⁱʲ‖² + wᵢ‖uⁱ_t‖²,
    with the terminal terms at T. ``reference`` is the leader's path at step
    indices 0, 1, ... (at least T+1 rows; a receding-horizon run needs as many
    as it reaches: the last row is held beyond), ``displacements`` maps (i, j),
    robots counted from 0, to dⁱʲ. ``x0`` defaults to convention 8 with every
    robot moving along the reference's first step, at its speed (a unicycle at rest
    cannot turn its path: its linearisation loses the heading).
    """
    _steps("horizon", horizon)
    _positive("dt", dt)
    _, jnp = require_jax()
    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != 2 or ref.shape[0] < horizon + 1:
        raise ScenarioError(f"reference has shape {ref.shape}, expected (K, 2) with K >= "
                            f"T+1 = {horizon + 1}")
    disp = {key: np.asarray(d, dtype=float) for key, d in displacements.items()}
    if x0 is None:
        step = ref[1] - ref[0]
        heading, speed = float(np.arctan2(step[1], step[0])), float(np.hypot(*step)) / dt
        starts = [ref[0], ref[0] + disp.get((1, 0), 0.0), ref[0] + disp.get((2, 0), 0.0)]
        x0 = np.concatenate([[*p, heading, speed] for p in starts])
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (12,):
        raise ScenarioError(f"x0 has shape {x0.shape}, expected (12,)")
    dims = (4, 4, 4)
    dynamics = discretize(concatenated([unicycle_4d] * 3, dims, (2, 2, 2)), dt)
    ref_j = jnp.asarray(ref)
    weights = (leader_control_weight, follower_control_weight, follower_control_weight)

    def position(x: Any, i: int) -> Any:
        return x[4 * i:4 * i + 2]

    def state_cost(i: int, x: Any, t: Any) -> Any:
        if i == 0:
            return jnp.sum((position(x, 0) - ref_j[jnp.minimum(t, len(ref) - 1)])**2)
        return sum(jnp.sum((position(x, i) - position(x, j) - d)**2)
                   for (a, j), d in disp.items() if a == i)

    stage = [lambda x, u, t, i=i: state_cost(i, x, t) + weights[i] * jnp.sum(
        u[2 * i:2 * i + 2]**2) for i in range(3)]
    terminal = [lambda x, t, i=i: state_cost(i, x, t) for i in range(3)]
    game = NonlinearGame(dynamics, stage, terminal, state_dims=dims, control_dims=(2, 2, 2),
                         horizon=horizon)
    params = dict(horizon=horizon, dt=dt, leader_control_weight=leader_control_weight,
                  follower_control_weight=follower_control_weight)
    return NonlinearScenario(game, x0, "unicycle-formation", params, ((0, 1), (4, 5), (8, 9)),
                             {"reference": ref})
