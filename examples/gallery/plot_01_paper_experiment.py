"""
The paper's experiment
======================

Three robots in formation (Section IV of Qiu et al.): the leader R1 tracks a
reference path, the followers keep their displacements from the others. Every
robot runs its own Kalman filter and a group lasso decides, at every step, which
of its three measurements (one of each robot) it reads. Four regularisations: λ = 0
(every sensor), λ = 50, λ = 1000 and the control-adaptive rule
λ = L1/‖Γ^i_t[j]‖ (:class:`~sparselqg.ControlAdaptiveRegularization`).

``sparselqg reproduce`` runs exactly this with 1000 rollouts and writes the
figures and ``report.md``; here 200 rollouts keep it to a few seconds.
"""

# %%
# The game and its feedback Nash equilibrium
# ------------------------------------------
# :func:`~sparselqg.scenarios.formation_game` builds the game, every robot's
# observations and the prior; :func:`~sparselqg.solve_feedback_nash` gives the
# strategy u_t = -Γ_t x_t - α_t that every robot plays on its own estimate.
import warnings

import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl
from sparselqg.studies import plots

with warnings.catch_warnings():
    # the paper's displacements are not mutually consistent: the scenario says so
    # in a ScenarioWarning, and we keep them, as the paper does
    warnings.simplefilter("ignore", sl.errors.ScenarioWarning)
    sc = sl.scenarios.formation_game(variant="paper", horizon=150)
strategy = sl.solve_feedback_nash(sc.game)
print(strategy)

# %%
# Four designs
# ------------
# :func:`~sparselqg.design_estimator` runs Algorithm 1 (:doc:`/method`): for
# every step and agent, the optimal gain K*, the group lasso and the reset rule.
cases = {
    "λ = 0": sl.ConstantRegularization(0.0),
    "λ = 50": sl.ConstantRegularization(50.0),
    "λ = 1000": sl.ConstantRegularization(1000.0),
    "adaptive": sl.ControlAdaptiveRegularization(L1=1000.0, L2=250.0),
}
designs = {label: sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                      regularization, r_th=0.5)
           for label, regularization in cases.items()}
for label, design in designs.items():
    print(f"{label:>9}: sensor usage {design.overall_usage():.3f}")

# %%
# Which sensors each robot reads (the paper's Fig. 2)
# ---------------------------------------------------
# Marks: the steps at which a robot reads a measurement; line: the Frobenius norm
# of its own posterior covariance, which grows while it skips measurements.
fig = plots.plot_sensor_usage({label: designs[label] for label in ("λ = 50", "λ = 1000",
                                                                   "adaptive")},
                              sc.observations.names, ["R1", "R2", "R3"],
                              dt=sc.params["dt"])

# %%
# The price of skipping measurements
# ----------------------------------
# :func:`~sparselqg.simulate` plays the game with every robot on its own
# estimate (Monte Carlo); :func:`~sparselqg.expected_cost` gives the same
# expectation exactly, from the moments.
labels, usage, mean_cost, exact = [], [], [], []
for label, design in designs.items():
    rollouts = sl.simulate(sc.game, strategy, sc.observations, design, sc.x0_mean,
                           prior_cov=sc.prior_cov, n_rollouts=200, seed=0)
    labels.append(label)
    usage.append(design.overall_usage())
    mean_cost.append(rollouts.mean_cost.sum())
    exact.append(np.sum(sl.expected_cost(sc.game, strategy, sc.observations, design,
                                         sc.x0_mean, sc.prior_cov)))
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.plot(usage, exact, "o-", label="exact expected cost")
ax.plot(usage, mean_cost, "x", label="mean of 200 rollouts")
for label, u, c in zip(labels, usage, exact, strict=True):
    ax.annotate(label, (u, c), textcoords="offset points", xytext=(5, 5))
ax.set_xlabel("sensor usage (fraction of the slots read)")
ax.set_ylabel("total cost of the three robots")
ax.legend()
fig.tight_layout()
