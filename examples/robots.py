"""Deploying a design: N agents run as separate objects, as on separate robots.

Offline (on a workstation): solve the game, design the sparse estimators, save
everything an agent needs into one file. Online (on each robot): load the file,
and at every step read only the scheduled sensors, update, apply the control.
A simulated world stands in for the robots' real sensors and actuators.

Run ``python examples/robots.py`` (a few seconds).
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np

import sparselqg as sl
from sparselqg import saved

# ---------------------------------------------------------------- offline
with warnings.catch_warnings():
    warnings.simplefilter("ignore", sl.errors.ScenarioWarning)   # the paper's displacements
    sc = sl.scenarios.formation_game(horizon=60)
strategy = sl.solve_feedback_nash(sc.game)
design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                             sl.ConstantRegularization(50.0))
folder = Path(tempfile.mkdtemp())
robot_file = saved.save(folder / "formation.npz", design=design, strategy=strategy,
                        game=sc.game, observations=sc.observations)
print(f"saved {robot_file} ({robot_file.stat().st_size / 1024:.0f} KiB)")

# ---------------------------------------------------------------- online
robots = [sl.AgentEstimator.from_file(robot_file, agent, sc.x0_mean) for agent in range(3)]

# the world: the true state, its noise, and each robot's sensors (C, V of the game)
game, obs = sc.game, sc.observations
rng = np.random.default_rng(0)
x = rng.multivariate_normal(sc.x0_mean, sc.prior_cov)
edges = np.cumsum([0, *game.control_dims])          # each player's control entries
controls = [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
reads, errors = 0, []
for t in range(game.horizon + 1):
    u = np.zeros(game.n_controls)
    for i, robot in enumerate(robots):
        rows = np.repeat(robot.used[t], obs.groups[i])       # the scheduled sensors' rows
        noise = rng.multivariate_normal(np.zeros(rows.size), obs.V[i][t])
        y = (obs.C[i][t] @ x + noise)[rows]                 # the robot reads only those
        reads += int(robot.used[t].sum())
        x_hat, u_i = robot.step(t, y)
        if i == 0:
            errors.append(np.linalg.norm(x_hat[:2] - x[:2]))   # robot 0's own position
        if u_i is not None:
            u[controls[i]] = u_i
    if t < game.horizon:
        x = game.A[t] @ x + game.B[t] @ u + rng.multivariate_normal(np.zeros(game.n_states),
                                                                    game.W[t])
total = sum(robot.used.size for robot in robots)
print(f"{reads} sensor reads of {total} possible ({reads / total:.0%}); robot 0 knew its "
      f"own position to {np.sqrt(np.mean(np.square(errors))):.2f} m (root mean square)")
