"""The one timing helper of the benchmarks (imported by the scripts beside it)."""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int, warm_up: bool = True, clock=time.perf_counter) -> float:
    """Median time of ``fn()`` over ``repeats`` calls, after one untimed call: wall
    time, or the time of another ``clock`` (``time.process_time``: the CPU time of
    the process's threads, which other work on a shared machine does not inflate)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = clock()
        fn()
        times.append(clock() - start)
    return float(np.median(times))


def median_times(fn, repeats: int, warm_up: bool = True) -> tuple[float, float]:
    """(wall, CPU) medians of the same calls (see :func:`median_time`)."""
    if warm_up:
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu))
