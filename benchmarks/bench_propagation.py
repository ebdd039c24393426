"""Structured against dense propagation of the stacked error covariance.

One update + predict step, from a prior to the next, on the swarm game
(``swarm_formation(N)``, n = 4N, stacked size nN = 4N²) with gains that use a
realistic fraction of the sensors, both implementations from the same Σ in the
same run, each as a design runs it (the dense update then the dense prediction;
the structured update folded into the prediction, the posterior's own blocks
apart) and on the BLAS threads a design gives it (the structured steps on one,
the dense ones from nN > 512 on all): the time per step, the ratio, the largest
relative disagreement of the next priors, and the fitted exponent of each in N.

Then the whole design of ``swarm_formation(12)`` (λ = 50, T = 150) with each,
median of ``--design-runs``, its decisions compared.

Run ``python benchmarks/bench_propagation.py [--robots 4 8 12 16 20] [--usage 0.3]
[--design 12] [--design-runs 3]``.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

import sparselqg as sl
from sparselqg import covariance
from sparselqg.numerics import single_blas_thread
from timing import median_time


def step_inputs(n_robots: int, usage: float, seed: int = 0):
    sc = sl.scenarios.swarm_formation(n_robots, horizon=2)
    strategy = sl.solve_feedback_nash(sc.game)
    g = sc.game
    n = g.n_states
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n * n_robots, n * n_robots))
    Sigma = X @ X.T / n
    K = []
    for _ in range(n_robots):
        gain = 0.1 * rng.standard_normal((n, n))
        gain[:, ~np.repeat(rng.random(n_robots) < usage, 4)] = 0.0   # unused sensors
        K.append(gain)
    C = [np.eye(n)] * n_robots
    V = [np.diag(1.0 + rng.random(n))] * n_robots
    return (Sigma, g.A[0], g.B[0], strategy.Gamma[0], g.W[0], g.control_slices), K, C, V


def time_step(method: str, args, K, C, V, repeat: int):
    # the paper's matrices in numpy against the block formulas as designs run them:
    # the update folded into the prediction, the posterior's own blocks apart (their
    # work on a block row compiled, on the BLAS threads a design gives them); the
    # structured steps write over their input
    steps = covariance.propagation(method, "compiled" if method == "structured" else "numpy",
                                   args[0].shape[0])
    predict, update = steps.predict, steps.update
    Sigma, rest = args[0], args[1:]
    N, n = len(K), Sigma.shape[0] // len(K)
    diagonal = np.arange(N)

    def folded(given):
        factors = covariance.posterior_factors(K, C, V, steps.engine)
        own = given.reshape(N, n, N, n)[diagonal, :, diagonal, :]
        prior = predict(given, *rest, posterior=factors)
        covariance.posterior_blocks(own, factors)
        return prior

    def step(given):
        return folded(given) if steps.folds_update else predict(update(given, K, C, V), *rest)

    times, out = [], None
    one_thread = steps.one_blas_thread(Sigma.shape[0])
    with single_blas_thread() if one_thread else contextlib.nullcontext():
        for _ in range(repeat):
            given = Sigma.copy()
            start = time.perf_counter()
            out = step(given)
            times.append(time.perf_counter() - start)
    return float(np.median(times)), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[4, 8, 12, 16, 20])
    parser.add_argument("--usage", type=float, default=0.3,
                        help="fraction of sensors each agent uses")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--design", type=int, default=12, help="robots of the whole design")
    parser.add_argument("--design-runs", type=int, default=3)
    args = parser.parse_args()
    print(f"stacked covariance, one update+predict step, sensor usage {args.usage:.0%}")
    print(f"{'N':>4} {'nN':>6} {'dense [s]':>10} {'structured [s]':>15} {'ratio':>7} "
          f"{'max rel diff':>13}")
    rows = []
    for N in args.robots:
        inputs, K, C, V = step_inputs(N, args.usage)
        # steps of a few milliseconds need more runs for a median that a moment's
        # load on a shared machine does not move
        repeat = 5 * args.repeat if N <= 12 else args.repeat if N <= 16 else \
            max(2, args.repeat // 2)
        t_dense, dense = time_step("dense", inputs, K, C, V, repeat)
        t_struct, struct = time_step("structured", inputs, K, C, V, repeat)
        diff = float(np.abs(dense - struct).max() / np.abs(dense).max())
        rows.append((N, t_dense, t_struct))
        print(f"{N:>4} {4 * N * N:>6} {t_dense:>10.4f} {t_struct:>15.4f} "
              f"{t_dense / t_struct:>7.1f} {diff:>13.1e}")
    Ns, dense_t, struct_t = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    big = Ns >= 8
    fit = lambda t: np.polyfit(np.log(Ns[big]), np.log(t[big]), 1)[0]  # noqa: E731
    print(f"fitted exponent in N (N >= 8): dense {fit(dense_t):.2f} (theory 6), "
          f"structured {fit(struct_t):.2f} (theory 5 = n³N² with n = 4N)")
    whole_design(args.design, args.design_runs)


def whole_design(n_robots: int, runs: int) -> None:
    """The whole design of the swarm with dense and with structured propagation."""
    sc = sl.scenarios.swarm_formation(n_robots)
    strategy = sl.solve_feedback_nash(sc.game)

    def design(propagation):
        return sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(50),
                                   propagation=propagation, store=())

    dense, structured = design("dense"), design("structured")       # warm-up, decisions
    same = all(np.array_equal(a, b) for a, b in zip(dense.used, structured.used, strict=True))
    t_dense = median_time(lambda: design("dense"), runs, warm_up=False)
    t_struct = median_time(lambda: design("structured"), runs, warm_up=False)
    print(f"whole design, N = {n_robots} (nN = {sc.game.n_states * n_robots}), T = "
          f"{sc.game.horizon}: dense {t_dense:.2f} s, structured {t_struct:.2f} s, ratio "
          f"{t_dense / t_struct:.1f}x, same decisions {same}")


if __name__ == "__main__":
    main()
