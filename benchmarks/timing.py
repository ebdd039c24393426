"""The one timing helper of the benchmarks (imported by the scripts beside it)."""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int, warm_up: bool = True) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one untimed call."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))
