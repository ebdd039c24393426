"""
Sparse estimation in a nonlinear game
=====================================

The paper's design carried to a nonlinear game: solve it by iterative LQ games
(:func:`~sparselqg.solve_ilq_game`), linearise every agent's sensors about the
converged nominal trajectory and design the sparse estimators of that
time-varying LQG game
(:func:`~sparselqg.nonlinear.design_about_nominal`); then play the
*nonlinear* closed loop, every agent on its own estimate
(:func:`~sparselqg.nonlinear.monte_carlo`), and check whether the
design's predicted covariances are honest there
(:func:`~sparselqg.nonlinear.consistency`). The whole method is in
:doc:`/nonlinear_estimation`.

The game: iLQGames.jl's unicycle (:ref:`sphx_glr_gallery_plot_08_nonlinear_game.py`)
with process noise; each player's agent has a GPS (σ = 0.1 m) and an
odometer (σ = 0.05 m/s).
"""

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl
from sparselqg import nonlinear as nl
from sparselqg.nonlinear.scenarios import unicycle_4d

jax.config.update("jax_enable_x64", True)      # the games compute in float64

dt, T = 0.1, 100
game = nl.NonlinearGame(
    nl.discretize(unicycle_4d, dt, method="euler"),       # x = [px, py, θ, v], u = [ω, a]
    stage_costs=[lambda x, u, t: x[0]**2 + x[1]**2 + u[0]**2,         # player 1 steers home
                 lambda x, u, t: (x[3] - 1.0)**2 + u[1]**2],          # player 2 keeps v = 1
    terminal_costs=[lambda x, t: x[0]**2 + x[1]**2, lambda x, t: (x[3] - 1.0)**2],
    state_dims=(2, 2), control_dims=(1, 1), horizon=T,
    W=np.diag([1e-4, 1e-4, 1e-3, 1e-3]))
x0 = np.array([1.0, 1.0, 0.0, 0.5])
result = nl.solve_ilq_game(game, x0)
print(result.converged, result.reason)

# %%
# The sensors and the design
# --------------------------
# One list of sensors per agent; :class:`~sparselqg.nonlinear.NonlinearObservations`
# takes their Jacobians with JAX.
sensing = nl.NonlinearObservations([[nl.gps((0, 1), 0.1), nl.odometry(3, 0.05)],
                                    [nl.gps((0, 1), 0.1), nl.odometry(3, 0.05)]])
prior_cov = np.diag([0.1, 0.1, 0.01, 0.01])


def designed(lam):
    return nl.design_about_nominal(result, sensing, prior_cov, game=game,
                                   regularization=sl.ConstantRegularization(lam))


# %%
# Sensing against cost in the nonlinear closed loop
# -------------------------------------------------
# Each design played 200 times in the nonlinear game (the same random numbers for
# every design), its players' total mean cost against its sensor usage.
lambdas = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)
usage, cost = [], []
for lam in lambdas:
    mc = nl.monte_carlo(designed(lam), 200, seed=0)
    usage.append(float(np.mean(np.concatenate(mc.usage))))
    cost.append(mc.mean_cost.sum())
    print(f"λ = {lam:<7g} usage {usage[-1]:.3f}, mean cost {mc.mean_cost.round(2)}")
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.plot(usage, cost, "o-")
for lam, u, c in zip(lambdas, usage, cost, strict=True):
    ax.annotate(f"λ={lam:g}", (u, c), textcoords="offset points", xytext=(4, 4), fontsize=8)
ax.set_xlabel("sensor usage")
ax.set_ylabel("mean total cost (200 rollouts)")
fig.tight_layout()

# %%
# Is the linearised design honest?
# --------------------------------
# Per agent and step, the Monte Carlo error covariance's trace over the design's
# predicted one (1: the prediction is right), and the average normalised error
# squared against the χ² band of a consistent estimator. Here the prediction holds
# for the first seconds and turns optimistic (the true error larger than
# predicted) towards the end of the horizon: a design about the nominal is only as
# good as the linearisation along the trajectories actually played.
design = designed(1e-3)
check = nl.consistency(design, nl.monte_carlo(design, 200, seed=1))
print(f"steps inside the band: {check.fraction.round(2)} (per agent)")
fig, (ax_ratio, ax_nees) = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
time = np.arange(T + 1) * dt
for agent in range(2):
    ax_ratio.plot(time, check.trace_ratio[agent], label=f"agent {agent + 1}")
    ax_nees.plot(time, check.nees[agent])
ax_ratio.axhline(1.0, color="k", lw=0.8)
ax_ratio.set_ylabel("tr Σ_MC / tr Σ")
ax_ratio.legend()
ax_nees.axhspan(*check.band, color="0.85", label="χ² band")
ax_nees.set_ylabel("average NEES")
ax_nees.set_xlabel("time (s)")
ax_nees.legend()
fig.tight_layout()
