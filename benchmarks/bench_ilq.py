"""The intersection of ilqgames: compilation, the first solve and receding-horizon re-solves.

Run: ``python benchmarks/bench_ilq.py [--horizon 25] [--steps 20]``. Compilation
(the first call of every compiled function) is timed apart; the first solve then
starts cold from zero controls; each re-solve starts from the state one step on,
warm-started from the previous solution shifted (sparselqg.nonlinear.receding).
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
    args = parser.parse_args()
    scenario = intersection(horizon=args.horizon)
    game, x0 = scenario.game, scenario.x0
    began = time.perf_counter()
    solve_ilq_game(game, x0, max_iterations=1)
    compile_s = time.perf_counter() - began
    firsts = []
    for _ in range(args.repeats):
        began = time.perf_counter()
        first = solve_ilq_game(game, x0)
        firsts.append(time.perf_counter() - began)
    run = receding_horizon(game, x0, args.steps)
    resolves, iterations = run.seconds[1:], run.iterations[1:]
    print(f"intersection: T = {args.horizon} steps of 0.1 s, n = {game.n_states}, "
          f"m = {game.n_controls}")
    print(f"compilation: {compile_s:.2f} s")
    print(f"first solve: {np.median(firsts) * 1e3:.1f} ms (median of {args.repeats}), "
          f"{first.iterations} iterations, {np.median(firsts) / first.iterations * 1e3:.1f} ms "
          f"per iteration, converged {first.converged}")
    print(f"re-solves ({len(resolves)}): median {np.median(resolves) * 1e3:.1f} ms, max "
          f"{resolves.max() * 1e3:.1f} ms, iterations median {np.median(iterations):.0f} max "
          f"{iterations.max()}, all converged {run.converged}")


if __name__ == "__main__":
    main()
