"""Start-up: the time of ``import sparselqg`` and what it loads.

``import sparselqg`` must not import cvxpy, matplotlib or dask (nor numba); they
load when a function needs them. Each measurement is a fresh interpreter. Also
timed: the first formation design of a fresh interpreter, which loads numba and
the compiled kernels from their on-disk cache (the very first design on a
machine compiles them instead: see BENCHMARKS.md).

Run ``python benchmarks/bench_import.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

PROBE = """
import json, sys, time
t = time.perf_counter()
import sparselqg
elapsed = time.perf_counter() - t
sparselqg.design_estimator, sparselqg.simulate, sparselqg.scenarios.formation_game
core = time.perf_counter() - t
heavy = sorted(m for m in ("cvxpy", "matplotlib", "dask", "distributed", "clarabel", "numba")
               if m in sys.modules)
print(json.dumps({"seconds": elapsed, "core": core, "heavy": heavy}))
"""
FIRST_DESIGN = """
import json, time, warnings
import sparselqg as sl
warnings.simplefilter("ignore")
sc = sl.scenarios.formation_game()
strategy = sl.solve_feedback_nash(sc.game)
reg = sl.ControlAdaptiveRegularization(1000, 250)
t = time.perf_counter()
sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg)
first = time.perf_counter() - t
t = time.perf_counter()
sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg)
print(json.dumps({"first": first, "second": time.perf_counter() - t}))
"""
BASELINE = "import json, time; t = time.perf_counter(); import numpy, scipy.linalg; " \
           "print(json.dumps({'seconds': time.perf_counter() - t}))"


def run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


def main() -> None:
    probes = [run(PROBE) for _ in range(5)]
    base = [run(BASELINE)["seconds"] for _ in range(5)]
    seconds = np.median([p["seconds"] for p in probes])
    core = np.median([p["core"] for p in probes])
    print(f"import sparselqg: {seconds * 1e3:.1f} ms (core API included: "
          f"{core * 1e3:.1f} ms); numpy + scipy.linalg alone: {np.median(base) * 1e3:.1f} ms "
          "(median of 5 fresh interpreters each)")
    heavy = probes[0]["heavy"]
    print("heavy modules loaded by import and core API: "
          + (", ".join(heavy) if heavy else "none (no cvxpy, matplotlib, dask, numba)"))
    run(FIRST_DESIGN)                      # compiles the kernels if no cache exists yet
    designs = [run(FIRST_DESIGN) for _ in range(3)]
    print(f"first formation design in a fresh interpreter (numba and the cached kernels "
          f"loaded): {np.median([d['first'] for d in designs]):.2f} s, the next one "
          f"{np.median([d['second'] for d in designs]) * 1e3:.0f} ms")
    if heavy:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
