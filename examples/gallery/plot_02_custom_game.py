"""
Your own LQ game
================

Two carts on a line, each a unit mass with state ``[position, velocity]``; both
want cart 1 one metre ahead of cart 2 and pay for their own force. Each cart's
agent has two position sensors, one on each cart, of different precision. We
build the game and the observations from their matrices, solve the feedback Nash
equilibrium, design the sparse estimators and look at which sensors each agent
reads.

Shapes follow :doc:`/conventions`: time first, a constant matrix is broadcast
over the horizon, player i's weights ``Q[i]``, ``R[i]`` are on the *joint* state
and control, and every quadratic cost carries a ½ (the stage cost is
½ xᵀQx + qᵀx + ½ uᵀRu + rᵀu).
"""

# %%
# The game
# --------
import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl

dt, T = 0.1, 40
cart_A = np.array([[1.0, dt], [0.0, 1.0]])
cart_B = np.array([[dt**2 / 2], [dt]])
A = np.kron(np.eye(2), cart_A)                      # x = [p1, v1, p2, v2]
B = np.kron(np.eye(2), cart_B)                      # u = [u1, u2]
W = np.diag([0.0, 0.04, 0.0, 0.04])                 # force noise on the velocities

D = np.array([[1.0, 0.0, -1.0, 0.0]])               # p1 - p2
gap = np.array([1.0])                               # ... should be 1 m
Q = [2 * D.T @ D] * 2                               # ½·2·(p1 - p2 - 1)² for both
q = [-2 * D.T @ gap] * 2
R = [np.diag([0.2, 0.0]), np.diag([0.0, 0.2])]      # each pays for its own force
r = [np.zeros(2)] * 2
game = sl.LQGame(A, B, Q, q, R, r, W=W, state_dims=[2, 2], control_dims=[1, 1],
                 horizon=T)
strategy = sl.solve_feedback_nash(game)
print(strategy)

# %%
# The feedback Nash strategy is certified: no player gains by deviating at any
# step (:func:`~sparselqg.best_response_residual` is zero to rounding).
print(sl.best_response_residual(game, strategy))

# %%
# The sensors
# -----------
# Agent i reads ``y^i = C^i x + v^i``; its rows are grouped into sensors (here one
# row each), and the group lasso decides per sensor and step. Cart 1's own
# position sensor is precise (σ = 0.1 m), its view of cart 2 is coarse
# (σ = 0.3 m), and the other way round for cart 2.
C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
observations = sl.Observations(C=[C, C],
                               V=[np.diag([0.01, 0.09]), np.diag([0.09, 0.01])],
                               groups=[[1, 1], [1, 1]],
                               names=[["cart 1", "cart 2"], ["cart 1", "cart 2"]])
x0_mean = np.array([0.0, 0.0, 2.0, 0.0])
prior_cov = 0.1 * np.eye(4)

# %%
# The sparse design
# -----------------
# A constant λ penalises every sensor's gain block at every step
# (:class:`~sparselqg.ConstantRegularization`); any callable
# ``(t, agent, strategy) -> λ`` works as well.
design = sl.design_estimator(game, strategy, observations, prior_cov,
                             sl.ConstantRegularization(0.01), r_th=0.5)
print(design)

# %%
# Each agent reads its coarse view of the other cart more often than its precise
# own sensor: the paper's penalty is on the size of a gain block, and a precise
# sensor has a large gain. The whitened penalty (``penalty="whitened"``, see
# :ref:`sphx_glr_gallery_plot_06_penalty.py`) removes that dependence on units
# and noise.
fig, axes = plt.subplots(2, 1, figsize=(6, 3.5), sharex=True)
for agent, ax in enumerate(axes):
    used = design.used[agent]                        # (T+1, sensors) bool
    for sensor, name in enumerate(observations.names[agent]):
        steps = np.flatnonzero(used[:, sensor])
        ax.plot(steps * dt, np.full(steps.size, sensor), "|", markersize=12, label=name)
    ax.set_yticks([0, 1], observations.names[agent])
    ax.set_ylim(-0.5, 1.5)
    ax.set_title(f"agent {agent + 1} reads", fontsize=9)
axes[-1].set_xlabel("time (s)")
fig.tight_layout()

# %%
# Its cost against the dense design
# ---------------------------------
# The exact expected cost of each player (from the moments), with every sensor
# read (λ = 0) and with the sparse design.
dense = sl.design_estimator(game, strategy, observations, prior_cov,
                            sl.ConstantRegularization(0.0))
for label, d in (("dense", dense), ("sparse", design)):
    cost = sl.expected_cost(game, strategy, observations, d, x0_mean, prior_cov)
    print(f"{label:>6}: usage {d.overall_usage():.2f}, expected cost {np.round(cost, 3)}")
