"""single_blas_thread() holds every BLAS the package computes with to one thread,
scipy's own OpenBLAS included, even where scipy.linalg is first imported inside it
(the package imports it on first use): a library loaded after the thread limit was
set would run threaded and sum in another order, changing designs by round-off."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = """
import json, threadpoolctl
from sparselqg import numerics
with numerics.single_blas_thread():
    numerics.lapack()                    # scipy.linalg (and its OpenBLAS) loaded here
    inside = [(lib["filepath"], lib["num_threads"]) for lib in threadpoolctl.threadpool_info()
              if lib["user_api"] == "blas"]
print(json.dumps(inside))
"""


def test_scipys_blas_is_held_to_one_thread_when_loaded_on_first_use():
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env=env, check=True).stdout
    inside = json.loads(out)
    assert any("scipy" in path for path, _ in inside), inside      # scipy's own OpenBLAS
    assert all(threads == 1 for _, threads in inside), inside
