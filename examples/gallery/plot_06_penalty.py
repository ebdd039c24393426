"""
The unit-invariant penalty
==========================

The paper's group lasso penalises the size of each sensor's gain block,
λ‖K[ρ]‖_F. A gain's size depends on the sensor's units and noise: a precise
sensor has a large gain, so the paper's form drops precise sensors first, and the
same sensor reported in kilometres instead of metres is treated differently.
``penalty="whitened"`` penalises the gain on the measurements in units of their
own noise, λ‖K[ρ]L_ρ‖ with L_ρ the Cholesky factor of the sensor's noise
covariance: rescaling a sensor changes nothing (:doc:`/penalty`).

The game: two vehicles merging on a highway
(:func:`~sparselqg.scenarios.highway_merge`), each with GPS, odometry and a
radar.
"""

# %%
import matplotlib.pyplot as plt
import numpy as np

import sparselqg as sl
from sparselqg.observation import Observations
from sparselqg.problem import Problem

sc = sl.scenarios.highway_merge()
strategy = sl.solve_feedback_nash(sc.game)
print(sc.observations.names)


def score(problem, penalty, lam):
    """(sensor usage, player 0's exact expected cost, GPS usage) of one design."""
    design = sl.design_estimator(problem.game, strategy, problem.observations,
                                 problem.prior_cov, sl.ConstantRegularization(lam),
                                 penalty=penalty)
    cost = sl.expected_cost(problem.game, strategy, problem.observations, design,
                            problem.x0_mean, problem.prior_cov)
    gps = np.mean([usage[0] for usage in design.sensor_usage()])
    return design.overall_usage(), float(cost[0]), float(gps)


# %%
# Both forms over a λ grid
# ------------------------
lambdas = (0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
fig, ax = plt.subplots(figsize=(5.5, 3.8))
for penalty in ("paper", "whitened"):
    points = np.array([score(sc, penalty, lam)[:2] for lam in lambdas])
    ax.plot(points[:, 0], points[:, 1], "o-", label=f'penalty="{penalty}"')
ax.set_xlabel("sensor usage")
ax.set_ylabel("expected cost of player 0")
ax.set_yscale("log")
ax.legend()
fig.tight_layout()

# %%
# The same GPS in kilometres
# --------------------------
# Row 0 of each agent's C (its GPS) divided by 1000, its noise variance by 1000².
# The paper's form changes its decisions; the whitened form does not notice.
D = np.diag([1e-3, 1.0, 1.0, 1.0])
obs = sc.observations
in_km = Problem(sc.game, Observations([D @ C for C in obs.C], [D @ V @ D for V in obs.V],
                                      obs.groups, obs.names),
                sc.prior_cov, sc.x0_mean)
for penalty in ("paper", "whitened"):
    for units, problem in (("m", sc), ("km", in_km)):
        usage, cost, gps = score(problem, penalty, 0.3)
        print(f"{penalty:>8}, GPS in {units:>2}: GPS usage {gps:.3f}, "
              f"usage {usage:.3f}, expected cost {cost:.4f}")
