"""Time ``solve_feedback_nash`` against the number of players N and the horizon T.

Each player is a planar double integrator (4 states: position and velocity in x
and y; 2 controls: acceleration), and every player's cost couples it to all the
others: player i pays for its distance to every other player and to a goal, and
for its own control. Per step the solver does one (2N x 2N) LU and N products
of (4N x 4N) matrices, so the expected cost is O(T N^4) for large N.

Run ``python benchmarks/bench_nash.py`` (about 30 s). Prints the median of a few
repeats per case and the exponent p of the fit time ~ N^p.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sparselqg import LQGame, solve_feedback_nash


def swarm_game(N: int, T: int, dt: float = 0.1) -> LQGame:
    a = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[0.5 * dt**2], [dt]])
    Ai = np.kron(a, np.eye(2))[[0, 2, 1, 3]][:, [0, 2, 1, 3]]   # (px, py, vx, vy)
    Bi = np.kron(b, np.eye(2))[[0, 2, 1, 3]]
    n, m = 4 * N, 2 * N
    A = np.kron(np.eye(N), Ai)
    B = np.kron(np.eye(N), Bi)
    pos = [np.arange(4 * i, 4 * i + 2) for i in range(N)]
    rng = np.random.default_rng(0)
    goals = rng.uniform(-10, 10, size=(N, 2))
    Q, q, R, r = [], [], [], []
    for i in range(N):
        Qi = np.zeros((n, n))
        qi = np.zeros(n)
        for j in range(N):
            if j == i:
                continue
            D = np.zeros((2, n))           # p_i - p_j
            D[:, pos[i]] = np.eye(2)
            D[:, pos[j]] = -np.eye(2)
            Qi += D.T @ D / (N - 1)
        Qi[pos[i], pos[i]] += 1.0          # goal tracking
        qi[pos[i]] = -goals[i]
        Qi[4 * i + 2:4 * i + 4, 4 * i + 2:4 * i + 4] += 0.1 * np.eye(2)
        Ri = 0.01 * np.eye(m)              # small cross weights on the others' controls
        Ri[2 * i:2 * i + 2, 2 * i:2 * i + 2] = np.eye(2)
        Q.append(Qi)
        q.append(qi)
        R.append(Ri)
        r.append(np.zeros(m))
    return LQGame(A, B, Q, q, R, r, W=1e-3 * np.eye(n), state_dims=[4] * N,
                  control_dims=[2] * N, horizon=T)


def median_time(game: LQGame, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solve_feedback_nash(game)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--players", type=int, nargs="+", default=[2, 4, 8, 16, 32])
    parser.add_argument("--horizons", type=int, nargs="+", default=[50, 100, 200, 500, 1000])
    parser.add_argument("--T-for-N", type=int, default=50, dest="T_for_N")
    parser.add_argument("--N-for-T", type=int, default=4, dest="N_for_T")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    start = time.perf_counter()

    print(f"solve_feedback_nash, T = {args.T_for_N}, median of up to {args.repeats}")
    print(f"{'N':>4} {'n':>5} {'m':>4} {'time [s]':>10} {'per step [ms]':>14}")
    Ns, tN = [], []
    for N in args.players:
        game = swarm_game(N, args.T_for_N)
        reps = args.repeats if N <= 16 else max(1, args.repeats // 2)
        t = median_time(game, reps)
        Ns.append(N)
        tN.append(t)
        print(f"{N:>4} {4 * N:>5} {2 * N:>4} {t:>10.4f} {1e3 * t / args.T_for_N:>14.3f}")
    big = [k for k, N in enumerate(Ns) if N >= 8] or list(range(len(Ns)))
    if len(big) >= 2:
        p = np.polyfit(np.log([Ns[k] for k in big]), np.log([tN[k] for k in big]), 1)[0]
        print(f"fitted exponent in N (N >= 8): time ~ N^{p:.2f}")
    if len(Ns) >= 2:
        p_all = np.polyfit(np.log(Ns), np.log(tN), 1)[0]
        print(f"fitted exponent in N (all N):  time ~ N^{p_all:.2f}")

    print(f"\nsolve_feedback_nash, N = {args.N_for_T}, median of {args.repeats}")
    print(f"{'T':>5} {'time [s]':>10} {'per step [ms]':>14}")
    Ts, tT = [], []
    for T in args.horizons:
        t = median_time(swarm_game(args.N_for_T, T), args.repeats)
        Ts.append(T)
        tT.append(t)
        print(f"{T:>5} {t:>10.4f} {1e3 * t / T:>14.3f}")
    if len(Ts) >= 2:
        p = np.polyfit(np.log(Ts), np.log(tT), 1)[0]
        print(f"fitted exponent in T: time ~ T^{p:.2f}")
    print(f"\ntotal benchmark time {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
