"""The first run on a machine compiles each kernel it needs once (issue 32, item 8):
``reproduce``'s four cases (constant λ and the control-adaptive rule) hand the
compiled design loop arrays of one layout, so that numba compiles (or loads from
its cache) one version of each kernel, not one per layout."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("numba")

PROGRAM = """
import warnings
warnings.simplefilter("ignore")
from sparselqg._compiled import covariance, design_loop, lasso, linalg
from sparselqg.scenarios import formation_game
from sparselqg.studies.experiment import paper_cases, run_cases

scenario = formation_game("paper", horizon=5)
run_cases(scenario, paper_cases(scenario.sensor_targets), r_th=0.5, solver="native",
          n_rollouts=2, seed=0, progress=None)
for module in (covariance, design_loop, lasso, linalg):
    for name in dir(module):
        signatures = getattr(getattr(module, name), "signatures", [])
        if signatures:
            print(module.__name__.rpartition(".")[2], name, len(signatures))
"""


def test_the_paper_cases_compile_each_kernel_once():
    out = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    counts = dict(((line.split()[0], line.split()[1]), int(line.split()[2]))
                  for line in out.stdout.splitlines())
    assert ("design_loop", "lasso_design") in counts
    assert {kernel: n for kernel, n in counts.items() if n > 1} == {}
