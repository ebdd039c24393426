"""Start-up: the time of ``import sparselqg`` and what it loads.

``import sparselqg`` must not import cvxpy, matplotlib or dask; they load when a
function needs them. Each measurement is a fresh interpreter.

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
heavy = sorted(m for m in ("cvxpy", "matplotlib", "dask", "distributed", "clarabel")
               if m in sys.modules)
print(json.dumps({"seconds": elapsed, "core": core, "heavy": heavy}))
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
          + (", ".join(heavy) if heavy else "none (no cvxpy, matplotlib, dask)"))
    if heavy:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
