"""
A scenario file
===============

A whole run in one TOML file (:doc:`/scenarios`): the game, the observations,
the regularisation, the reset threshold and the rollouts. ``sparselqg run
FILE.toml`` runs it from the command line; from Python it is
:func:`~sparselqg.studies.cases.run_scenario_file`. The folder it writes holds
``summary.json``, the figures and the design (``designs/case.npz``), ready for
the robots (:ref:`sphx_glr_gallery_plot_07_deploy.py`).

Here: the formation game with its displacements made consistent, a shorter
horizon and the control-adaptive rule. The repository's ``scenarios/`` folder
holds more, a custom game given by its matrices among them
(``two_player_partial.toml``).
"""

# %%
import json
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from sparselqg.studies.cases import load_run_spec, run_scenario_file

folder = Path(tempfile.mkdtemp())
scenario_file = folder / "formation.toml"
scenario_file.write_text('''
name = "formation-adaptive-short"

[scenario]
builtin = "formation"
variant = "consistent"
horizon = 100

[regularization]
kind = "adaptive"
L1 = 1000.0
L2 = 250.0

[design]
r_th = 0.5

[simulation]
rollouts = 100
seed = 0
''')

# %%
# Every key is checked when the file is read (an unknown key or a value out of
# range names the file and the key); :func:`~sparselqg.studies.cases.load_run_spec`
# reads it without running anything.
spec = load_run_spec(scenario_file)
print(spec.scenario)

# %%
# The run
# -------
out = run_scenario_file(scenario_file, folder / "results", show_progress=False)
print(sorted(path.name for path in out.iterdir()))

# %%
# ``summary.json`` holds every number of the run: sensor usage per agent and
# sensor, each player's mean cost, the covariance traces, the guarantees.
summary = json.loads((out / "summary.json").read_text())
case = summary["cases"]["case"]
for key in ("regularization", "sensor_usage", "overall_sensor_usage", "mean_cost"):
    print(f"{key}: {case[key]}")

# %%
# The figure it wrote: which sensors each robot reads, and its covariance.
image = plt.imread(out / "fig2_sensor_usage.png")
fig, ax = plt.subplots(figsize=(8, 6))
ax.imshow(image)
ax.set_axis_off()
