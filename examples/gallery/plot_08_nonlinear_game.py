"""
A nonlinear game
================

iLQGames.jl's example: two players share one unicycle ``[px, py, θ, v]``;
player 1 steers and wants the unicycle at the origin, player 2 accelerates and
wants a speed of 1. :func:`~sparselqg.solve_ilq_game` (Fridovich-Keil et al.,
ICRA 2020) linearises the dynamics and quadraticises each cost about the current
nominal trajectory, which is an :class:`~sparselqg.LQGame`, solves its feedback
Nash equilibrium and iterates, with the dynamics' second-order terms and a
damping where a player's problem is not convex (:doc:`/nonlinear`). JAX
takes the derivatives (``pip install "sparselqg[nonlinear]"``).
"""

# %%
# The iterations compute in float64: say so to JAX first (otherwise the first
# nonlinear game switches it on for the whole process, with a warning).
import jax
import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl
from sparselqg.nonlinear.scenarios import unicycle_example

jax.config.update("jax_enable_x64", True)

sc = unicycle_example(horizon=200, dt=0.1)
result = sl.solve_ilq_game(sc.game, sc.x0, tolerance=1e-6, certify=True)
print(result.converged, result.reason, len(result.history), "iterations")

# %%
# The certificate (:func:`~sparselqg.certify`): with the other player on its
# feedback, an independent single-player solver finds no better response, and the
# cost's gradient in the own controls vanishes.
print(result.certificate)

# %%
# Left, the unicycle's path from (1, 1) to the origin; right, the convergence:
# the largest feedforward term max|α| of each iteration (the iteration stops when
# it is at most the tolerance).
alpha = [step.feedforward for step in result.history]
fig, (ax_path, ax_conv) = plt.subplots(1, 2, figsize=(9, 3.8))
ax_path.plot(result.x[:, 0], result.x[:, 1])
ax_path.plot(*sc.x0[:2], "o", label="start")
ax_path.plot(0.0, 0.0, "k+", markersize=12, label="player 1's goal")
ax_path.set_aspect("equal")
ax_path.set_xlabel("px")
ax_path.set_ylabel("py")
ax_path.legend()
ax_conv.semilogy(np.arange(1, len(alpha) + 1), alpha, "o-", markersize=3)
ax_conv.set_xlabel("iteration")
ax_conv.set_ylabel("max |α|")
fig.tight_layout()
