"""The whole offline design of the formation game, native lasso against Clarabel.

Run as ``python benchmarks/bench_design.py [--native-runs 5] [--clarabel-runs 1]``.
For the adaptive regularisation of the paper (ControlAdaptiveRegularization(1000,
250)) and the constant λ = 50 and λ = 1000, it times
``sl.design_estimator(..., solver="native")`` (median of several runs) and
``solver="clarabel"`` (median of one or two), with BLAS limited to one thread and
with the default threads, checks that the sensor decisions ``design.used`` are
identical, and prints the ratio and the number of agent-steps that the compiled step
left to the globalised native solver. Each time is measured twice, as wall time and
as the CPU time of the process (all its threads): on a shared machine other work
inflates the first, not the second; the ratio is printed for both.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

import sparselqg as sl
from sparselqg import lasso
from timing import median_times


def count_solves(run):
    """Agent-steps of one design that the compiled step hands to the globalised solver."""
    calls = [0]
    original = lasso.solve_globalised

    def counting(*args, **kwargs):
        calls[0] += 1
        return original(*args, **kwargs)

    from sparselqg.design import lasso_step

    lasso_step.solve_globalised = counting
    try:
        run("native")
    finally:
        lasso_step.solve_globalised = original
    return calls[0]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--native-runs", type=int, default=7)
    parser.add_argument("--clarabel-runs", type=int, default=1)
    args = parser.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = sl.scenarios.formation_game()
    strategy = sl.solve_feedback_nash(sc.game)
    cases = [
        ("adaptive(1000, 250)", sl.ControlAdaptiveRegularization(1000, 250)),
        ("constant 50", sl.ConstantRegularization(50)),
        ("constant 1000", sl.ConstantRegularization(1000)),
    ]
    print(
        f"{'case':<20} {'threads':>7} {'global':>6} {'native s':>9} {'clarabel s':>10} "
        f"{'ratio':>7} {'cpu: native':>11} {'clarabel':>8} {'ratio':>7} {'same used':>9}"
    )
    worst, worst_cpu = np.inf, np.inf
    for label, reg in cases:

        def run(solver, reg=reg):
            return sl.design_estimator(
                sc.game, strategy, sc.observations, sc.prior_cov, reg, solver=solver
            )

        solves = count_solves(run)
        for threads in (1, None):
            with threadpool_limits(threads):
                native = run("native")  # warm-up (layouts, caches)
                clarabel = run("clarabel")  # warm-up (compiles the SOCP)
                t_native, c_native = median_times(lambda: run("native"), args.native_runs,
                                                  warm_up=False)
                t_clarabel, c_clarabel = median_times(lambda: run("clarabel"),
                                                      args.clarabel_runs, warm_up=False)
            same = all(
                np.array_equal(a, b) for a, b in zip(native.used, clarabel.used, strict=True)
            )
            ratio, ratio_cpu = t_clarabel / t_native, c_clarabel / c_native
            worst, worst_cpu = min(worst, ratio), min(worst_cpu, ratio_cpu)
            name = "1" if threads == 1 else "default"
            print(
                f"{label:<20} {name:>7} {solves:>6} {t_native:9.4f} {t_clarabel:10.3f} "
                f"{ratio:6.1f}x {c_native:11.4f} {c_clarabel:8.3f} {ratio_cpu:6.1f}x "
                f"{str(same):>9}"
            )
            assert same, f"{label}: native and Clarabel sensor decisions differ"
    print(f"smallest ratio: {worst:.1f}x (wall time), {worst_cpu:.1f}x (CPU time)")


if __name__ == "__main__":
    main()
