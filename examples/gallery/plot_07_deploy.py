"""
Deploying a design with online estimators
=========================================

The design is computed offline: for every agent, which sensors to read at each
step and the gain to apply. On the robots, each agent runs its own
:class:`~sparselqg.AgentEstimator`, one step at a time, from one file; a robot
needs numpy and scipy only (:doc:`/deploy`).

Here three agents of the formation game run from a saved design, each reading
only its scheduled sensors from a simulated world.
"""

# %%
# Offline: design and save
# ------------------------
# :meth:`~sparselqg.EstimatorDesign.save` writes a checksummed ``.npz`` (no
# pickle) holding the design, the strategy and what an agent needs of the game
# and the observations.
import tempfile
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl

with warnings.catch_warnings():
    warnings.simplefilter("ignore", sl.errors.ScenarioWarning)   # the paper's displacements
    sc = sl.scenarios.formation_game(horizon=100)
strategy = sl.solve_feedback_nash(sc.game)
design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                             sl.ConstantRegularization(50.0))
robot_file = Path(tempfile.mkdtemp()) / "formation.npz"
design.save(robot_file, strategy=strategy, game=sc.game, observations=sc.observations)
print(f"{robot_file.name}: {robot_file.stat().st_size / 1024:.0f} KiB")

# %%
# The file reads back bit for bit (:func:`~sparselqg.load_design`), and refuses a
# file that was cut short or altered.
loaded = sl.load_design(robot_file)
print(all(np.array_equal(a, b) for a, b in zip(loaded.used, design.used, strict=True)))

# %%
# Online: one agent, one step at a time
# -------------------------------------
# Each robot loads its own estimator. At step t it asks which sensors are
# scheduled, reads only those, updates its estimate, and applies its own part of
# the control it estimates; the world (here a simulation with the game's noise)
# moves on.
game, obs = sc.game, sc.observations
robots = [sl.AgentEstimator.from_file(robot_file, agent=i, x0_mean=sc.x0_mean)
          for i in range(obs.n_agents)]
edges = np.cumsum([0, *game.control_dims])
controls = [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]

rng = np.random.default_rng(0)
x = rng.multivariate_normal(sc.x0_mean, sc.prior_cov)
errors = np.zeros((obs.n_agents, game.horizon + 1))     # each robot's own-position error
for t in range(game.horizon + 1):
    u = np.zeros(game.n_controls)
    for i, robot in enumerate(robots):
        sensors = robot.sensors(t)                          # the sensors scheduled at t
        rows = np.repeat(robot.used[t], obs.groups[i])      # ... and their rows of y
        noise = rng.multivariate_normal(np.zeros(rows.size), obs.V[i][t])
        y = (obs.C[i][t] @ x + noise)[rows]                 # the robot reads only those
        x_hat, u_i = robot.step(t, y, sensors=sensors)
        own = game.state_slices[i]
        errors[i, t] = np.linalg.norm(x_hat[own][:2] - x[own][:2])
        if u_i is not None:
            u[controls[i]] = u_i
    if t < game.horizon:
        x = game.A[t] @ x + game.B[t] @ u + rng.multivariate_normal(np.zeros(game.n_states),
                                                                    game.W[t])

# %%
# Each robot's error on its own position, with the steps at which it read a
# sensor marked: the error grows while it skips measurements.
fig, axes = plt.subplots(obs.n_agents, 1, figsize=(6, 5), sharex=True)
time = np.arange(game.horizon + 1) * sc.params["dt"]
for i, ax in enumerate(axes):
    ax.plot(time, errors[i], lw=1)
    reads = np.flatnonzero(robots[i].used.any(axis=1))
    ax.plot(time[reads], errors[i, reads], "k|", markersize=8)
    ax.set_ylabel(f"R{i + 1} (m)")
axes[0].set_title("own-position error; | marks a step with a reading", fontsize=9)
axes[-1].set_xlabel("time (s)")
fig.tight_layout()
