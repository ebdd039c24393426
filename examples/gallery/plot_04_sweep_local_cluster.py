"""
A sweep on a local cluster
==========================

A sweep (:doc:`/sweeps`) runs one design and its rollouts for every point of a
parameter grid and every seed, on Dask's distributed scheduler, and writes
``results.csv`` and the trade-off figure. Here a tiny one: the formation game at
horizon 60, four constant λ and the control-adaptive rule, one seed, on a
``distributed.LocalCluster`` of two workers. The same sweep gives the same
``results.csv``, byte for byte, in-process, on a local cluster or on a remote
one (``scheduler="tcp://HOST:8786"``: :doc:`/sweeps`).
"""

# %%
import csv
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
from distributed import Client, LocalCluster

from sparselqg.studies.sweep import load_sweep, run_sweep

folder = Path(tempfile.mkdtemp())
sweep_file = folder / "sweep.toml"
sweep_file.write_text('''
scenario = "formation"
rollouts = 50
seeds = [0]

[overrides]
horizon = 60
variant = "consistent"

[grid]
regularization = [{kind = "constant", value = 0.0}, {kind = "constant", value = 10.0},
                  {kind = "constant", value = 50.0}, {kind = "constant", value = 250.0},
                  {kind = "adaptive", L1 = 1000.0, L2 = 250.0}]
''')
sweep = load_sweep(sweep_file)          # every grid point is built and checked first
print(len(sweep.tasks), "tasks")

# %%
# The run, on a client of our own (``client=``): a LocalCluster of two
# single-threaded workers. Here they are threads of this process, so that the
# script runs as it is anywhere. ``run_sweep(..., workers=2)`` starts (and closes)
# a LocalCluster of two worker *processes* itself; a script that does so must
# guard its entry point with ``if __name__ == "__main__":``, since Dask starts
# worker processes by spawning interpreters that import the script.
with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                  dashboard_address=None) as cluster, Client(cluster) as client:
    out = run_sweep(sweep_file, folder / "results", client=client, show_progress=False)
print(sorted(path.name for path in out.iterdir()))

# %%
# ``results.csv``: one row per grid point and seed.
with open(out / "results.csv", newline="") as file:
    rows = list(csv.DictReader(file))
for row in rows:
    print(f"{row['regularization']:>24}: usage {float(row['sensor_usage']):.3f}, "
          f"expected cost {float(row['expected_cost']):.1f}")

# %%
# ``tradeoff.png``: sensor usage against the exact expected cost, the Pareto front
# ringed.
fig, ax = plt.subplots(figsize=(7, 5))
ax.imshow(plt.imread(out / "tradeoff.png"))
ax.set_axis_off()
