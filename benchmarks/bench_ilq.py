"""The intersection of ilqgames: compilation, the first solve and receding-horizon re-solves.

Run: ``python benchmarks/bench_ilq.py [--horizon 25] [--steps 20] [--runs 3] [--damping MU]``
(ilqgames' example: ``--horizon 100``; without ``--damping`` the solver's automatic
schedule, ``--damping 1`` holds ilqgames' state regularisation). Compilation (the first call of
every compiled function: JAX's kernels and the Nash recursion's numba twin, cached
on disk after the first process) is timed apart; the first solve then starts cold
from zero controls; each re-solve starts from the state one step on, warm-started
from the previous solution shifted (sparselqg.nonlinear.receding).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sparselqg.nonlinear import receding_horizon, solve_ilq_game
from sparselqg.nonlinear.scenarios import intersection


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=25)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--runs", type=int, default=3, help="receding-horizon runs")
    parser.add_argument("--damping", type=float, default=None,
                        help="held proximal damping (default: the automatic schedule)")
    parser.add_argument("--max-iterations", type=int, default=300)
    args = parser.parse_args()
    options = dict(damping=args.damping, max_iterations=args.max_iterations)
    scenario = intersection(horizon=args.horizon)
    game, x0 = scenario.game, scenario.x0
    began = time.perf_counter()
    solve_ilq_game(game, x0, max_iterations=2)
    compile_s = time.perf_counter() - began
    firsts = []
    for _ in range(args.repeats):
        began = time.perf_counter()
        first = solve_ilq_game(game, x0, **options)
        firsts.append(time.perf_counter() - began)
    runs = [receding_horizon(game, x0, args.steps, **options) for _ in range(args.runs)]
    # the machine is shared: each re-solve's median and max over the runs (same games)
    resolves = np.array([run.seconds[1:] for run in runs])
    iterations = runs[0].iterations[1:]
    per_step = np.median(resolves, axis=0)
    print(f"intersection: T = {args.horizon} steps of 0.1 s, n = {game.n_states}, "
          f"m = {game.n_controls}, damping {'automatic' if args.damping is None else args.damping}")
    print(f"compilation: {compile_s:.2f} s")
    print(f"first solve: median {np.median(firsts) * 1e3:.1f} ms, max {max(firsts) * 1e3:.1f} ms "
          f"({args.repeats} runs), {first.iterations} iterations, "
          f"{np.median(firsts) / first.iterations * 1e3:.1f} ms per iteration, "
          f"converged {first.converged}")
    print(f"re-solves ({resolves.shape[1]}, {args.runs} runs): median "
          f"{np.median(resolves) * 1e3:.1f}"
          f" ms, max {resolves.max() * 1e3:.1f} ms, {np.sum(per_step < 0.05)} with a median "
          f"under 50 ms; iterations median {np.median(iterations):.0f} max {iterations.max()}; "
          f"{sum(not s.converged for s in runs[0].solves[1:])} not converged")
    print("re-solve ms (median over the runs):", " ".join(f"{s * 1e3:.0f}" for s in per_step))
    print("re-solve ms (max over the runs):   ",
          " ".join(f"{s * 1e3:.0f}" for s in resolves.max(axis=0)))
    print("re-solve iterations:               ", " ".join(str(i) for i in iterations))

if __name__ == "__main__":
    main()
