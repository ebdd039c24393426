"""
Baselines at an equal sensing budget
====================================

Is the group lasso worth it? For the same amount of sensing, does it play better
than simple sensor schedules (dense, periodic, round robin, random) or a greedy
sensor selection, and would the sensors it picks do better with gains refitted
to them? ``sparselqg compare`` answers both (:doc:`/compare`); from Python it is
:mod:`sparselqg.studies.compare`. Every design is scored by its exact expected
cost (:func:`~sparselqg.expected_cost`), so a few rollouts suffice for the
sanity column.

Here the formation game at horizon 60, six λ of the grid sized to the problem
(:func:`~sparselqg.studies.compare.lambda_grid`) and every schedule.
"""

# %%
import warnings

import sparselqg as sl
from sparselqg.studies import compare, plots
from sparselqg.studies.cases import builtin_scenario

with warnings.catch_warnings():
    warnings.simplefilter("ignore", sl.errors.ScenarioWarning)   # the paper's displacements
    sc = builtin_scenario("formation", {"horizon": 60})
grid = compare.lambda_grid(sc, n=8)            # 0 and 8 values up to zero_lambda(sc)
tasks = compare.comparison_tasks(3, lambdas=grid, periods=(2, 4, 8),
                                 probabilities=(0.1, 0.5))
print(len(tasks), "tasks:", ", ".join(task.label for task in tasks))

# %%
# Each task is one design with both gain options: the paper's gains (K* kept on
# the sensors used) and gains refitted to the sensors actually used.
rows = compare.run_comparison(sc, tasks=tasks, n_rollouts=20, workers=0)
for row in rows[:4]:
    print({key: row[key] for key in ("method", "parameter", "gains", "sensor_usage",
                                     "expected_cost")})

# %%
# Cost against usage, each method's Pareto front drawn (the figure that
# ``sparselqg compare`` writes as ``comparison.png``).
fig = plots.plot_comparison([row["sensor_usage"] for row in rows],
                            [row["expected_cost"] for row in rows],
                            [row["method"] for row in rows],
                            [row["gains"] for row in rows])
