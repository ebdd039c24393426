"""Throughput of :func:`sparselqg.simulate` against a straightforward simulator.

The reference below is what one writes first: batched over rollouts, but with
Python loops over time *and* agents, ``Generator.multivariate_normal`` for every
noise draw of every step, and ``einsum`` quadratic forms for the costs. Both are
run on the same random 3-player game (n = 12, m = 6, T = 150, every agent
measuring the full state) and must agree on the mean costs within a few standard
errors; then their throughputs (rollouts per second) and the ratio are printed.

The same comparison runs on the paper's formation game (its λ = 50 design), costs
only, and the time numpy's generator takes to draw the rollouts' standard
normals alone (the same count, the same PCG64 streams) is printed beside it:
the limit of any simulator that draws them.

Run ``python benchmarks/bench_simulate.py [--large R] [--small R] [--formation R]
[--repeat K]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sparselqg as sl
from sparselqg.game import LQGame
from sparselqg.nash import solve_feedback_nash
from sparselqg.observation import Observations
from sparselqg.simulate import STREAM_BLOCK, expected_cost, simulate
from sparselqg.simulate.play import validate_play
from sparselqg.simulate.step_maps import step_maps


def benchmark_problem(seed=0, T=150, dt=0.1):
    """Three planar double integrators (state p, v; control a) with random coupled costs."""
    rng = np.random.default_rng(seed)
    N, n_i, m_i = 3, 4, 2
    n, m = N * n_i, N * m_i
    robot_A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    robot_B = np.vstack([0.5 * dt**2 * np.eye(2), dt * np.eye(2)])
    A = np.kron(np.eye(N), robot_A)
    B = np.kron(np.eye(N), robot_B)
    Q, q, R, r = [], [], [], []
    for _ in range(N):
        F = rng.standard_normal((n, n))
        Q.append(0.1 * F @ F.T / n)
        q.append(0.1 * rng.standard_normal(n))
        R.append(np.eye(m))
        r.append(np.zeros(m))
    F = rng.standard_normal((n, n))
    W = 0.01 * dt * (F @ F.T / n + np.eye(n))
    game = LQGame(A, B, Q, q, R, r, W=W, state_dims=[n_i] * N, control_dims=[m_i] * N,
                  horizon=T)
    strategy = solve_feedback_nash(game)
    V = []
    for _ in range(N):
        F = rng.standard_normal((n, n))
        V.append(0.05 * (F @ F.T / n + np.eye(n)))
    obs = Observations(C=[np.eye(n)] * N, V=V, groups=[[n_i] * N] * N, horizon=T)
    x0_mean = rng.standard_normal(n)
    prior_cov = 0.1 * np.eye(n)
    return game, strategy, obs, x0_mean, prior_cov


def kalman_like_design(game, strategy, obs, prior_cov):
    """Gains minimising each agent's own posterior covariance along the stacked
    propagation (eqs. prior_cov_update, post_cov_update with (1 1ᵀ)⊗W)."""
    T, n, N = game.horizon, game.n_states, game.n_players
    ones = np.ones((N, N))
    S = np.kron(ones, prior_cov)
    K = [np.empty((T + 1, n, obs.C[i].shape[1])) for i in range(N)]
    for t in range(T + 1):
        if t > 0:
            A, B, G = game.A[t - 1], game.B[t - 1], strategy.Gamma[t - 1]
            M = np.kron(np.eye(N), A - B @ G)
            for j, cj in enumerate(game.control_slices):
                M[:, j * n:(j + 1) * n] += np.tile(B[:, cj] @ G[cj], (N, 1))
            S = M @ S @ M.T + np.kron(ones, game.W[t - 1])
        update = np.zeros_like(S)
        noise = np.zeros_like(S)
        for i in range(N):
            zi = slice(i * n, (i + 1) * n)
            C, V = obs.C[i][t], obs.V[i][t]
            Si = S[zi, zi]
            K[i][t] = np.linalg.solve(C @ Si @ C.T + V, C @ Si).T
            update[zi, zi] = np.eye(n) - K[i][t] @ C
            noise[zi, zi] = K[i][t] @ V @ K[i][t].T
        S = update @ S @ update.T + noise
    return K


def reference_simulate(game, strategy, obs, K, x0_mean, prior_cov, n_rollouts, seed,
                       keep=True):
    """The straightforward simulator: loops over time and agents, multivariate_normal."""
    rng = np.random.default_rng(seed)
    T, n, m, N = game.horizon, game.n_states, game.n_controls, game.n_players
    R = n_rollouts
    x = rng.multivariate_normal(x0_mean, prior_cov, size=R)
    x_prior = [np.tile(x0_mean, (R, 1)) for _ in range(N)]
    cost = np.zeros((R, N))
    if keep:
        xs, x_hats, us = np.empty((R, T + 1, n)), np.empty((R, T + 1, N, n)), np.empty((R, T, m))
        ys = [np.empty((R, T + 1, C.shape[1])) for C in obs.C]
    for t in range(T + 1):
        x_post = []
        for i in range(N):
            C = obs.C[i][t]
            v = rng.multivariate_normal(np.zeros(C.shape[0]), obs.V[i][t], size=R)
            y = x @ C.T + v
            x_post.append(x_prior[i] + (y - x_prior[i] @ C.T) @ K[i][t].T)
            if keep:
                ys[i][:, t] = y
                x_hats[:, t, i] = x_post[i]
        for i in range(N):
            cost[:, i] += (0.5 * np.einsum("ra,ab,rb->r", x, game.Q[i, t], x)
                           + x @ game.q[i, t] + game.c[i, t])
        if keep:
            xs[:, t] = x
        if t == T:
            break
        u = np.empty((R, m))
        u_hat = []
        for i, ci in enumerate(game.control_slices):
            u_hat.append(-x_post[i] @ strategy.Gamma[t].T - strategy.alpha[t])
            u[:, ci] = u_hat[i][:, ci]
        for i in range(N):
            cost[:, i] += 0.5 * np.einsum("ra,ab,rb->r", u, game.R[i, t], u) + u @ game.r[i, t]
        if keep:
            us[:, t] = u
        w = rng.multivariate_normal(np.zeros(n), game.W[t], size=R)
        x = x @ game.A[t].T + u @ game.B[t].T + w
        for i in range(N):
            x_prior[i] = x_post[i] @ game.A[t].T + u_hat[i] @ game.B[t].T
    return cost


def normals_alone(args, n_rollouts, seed):
    """Draw the standard normals ``simulate`` draws for these rollouts, nothing else,
    chunk by chunk as it does: per rollout the prior's and, per step, every agent's
    v and the common w (their counts from simulate's own maps). Returns the count
    a rollout draws."""
    play = validate_play(*args)
    maps = step_maps(play)
    rng = np.random.default_rng(seed)
    steps = np.empty((STREAM_BLOCK, maps.n_v + maps.n_w))
    prior = np.empty((STREAM_BLOCK, maps.prior_root.shape[0]))
    for start in range(0, n_rollouts, STREAM_BLOCK):
        rows = min(STREAM_BLOCK, n_rollouts - start)
        rng.standard_normal(out=prior[:rows])
        for _ in range(play.T + 1):
            rng.standard_normal(out=steps[:rows])
    return steps.shape[1] * (play.T + 1) + prior.shape[1]


def _best_time(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=1000, help="rollouts, all trajectories kept")
    parser.add_argument("--large", type=int, default=100_000, help="rollouts, costs only")
    parser.add_argument("--formation", type=int, default=5_000,
                        help="rollouts of the formation game, costs only")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many (small case)")
    args = parser.parse_args()

    game, strategy, obs, x0_mean, prior_cov = benchmark_problem()
    K = kalman_like_design(game, strategy, obs, prior_cov)
    design = type("Design", (), {"K": K})()
    exact = expected_cost(game, strategy, obs, design, x0_mean, prior_cov)
    print(f"game: N={game.n_players} n={game.n_states} m={game.n_controls} T={game.horizon}")
    print(f"exact expected cost: {np.round(exact, 4)}")

    cases = [("small, keep all", args.small, True, args.repeat),
             ("large, keep=()", args.large, False, 1)]
    for label, R, keep_all, repeat in cases:
        keep = ("x", "x_hat", "u", "y") if keep_all else ()
        t_ref, ref_cost = _best_time(lambda R=R, k=keep_all: reference_simulate(
            game, strategy, obs, K, x0_mean, prior_cov, R, seed=1, keep=k), repeat)
        t_new, ro = _best_time(lambda R=R, keep=keep: simulate(
            game, strategy, obs, design, x0_mean, prior_cov, R, seed=1, keep=keep), repeat)
        sem = np.hypot(ro.sem_cost, ref_cost.std(axis=0, ddof=1) / np.sqrt(R))
        z = np.max(np.abs(ro.mean_cost - ref_cost.mean(axis=0)) / sem)
        z_exact = np.max(np.abs(ro.mean_cost - exact) / ro.sem_cost)
        print(f"\n[{label}] R={R}")
        print(f"  reference : {t_ref:8.3f} s  {R / t_ref:12,.0f} rollouts/s")
        print(f"  simulate  : {t_new:8.3f} s  {R / t_new:12,.0f} rollouts/s")
        print(f"  ratio     : {t_ref / t_new:8.2f}x")
        print(f"  mean costs agree: max |z| = {z:.2f} (vs each other), {z_exact:.2f} (vs exact)")
    formation(args.formation, args.repeat)


def formation(R, repeat):
    """The paper's formation game (λ = 50 design), costs only, against the reference
    and against drawing its normals alone."""
    sc = sl.scenarios.formation_game()
    strategy = sl.solve_feedback_nash(sc.game)
    design = sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(50))
    args = (sc.game, strategy, sc.observations, design, sc.x0_mean, sc.prior_cov)
    exact = expected_cost(*args)
    t_ref, ref_cost = _best_time(lambda: reference_simulate(
        sc.game, strategy, sc.observations, design.K, sc.x0_mean, sc.prior_cov, R, seed=1,
        keep=False), 1)
    t_new, ro = _best_time(lambda: simulate(*args, n_rollouts=R, seed=1), repeat)
    t_draw, count = _best_time(lambda: normals_alone(args, R, 1), repeat)
    sem = np.hypot(ro.sem_cost, ref_cost.std(axis=0, ddof=1) / np.sqrt(R))
    z = np.max(np.abs(ro.mean_cost - ref_cost.mean(axis=0)) / sem)
    z_exact = np.max(np.abs(ro.mean_cost - exact) / ro.sem_cost)
    print(f"\n[formation game, keep=()] R={R}, {count} normals a rollout")
    print(f"  reference : {t_ref:8.3f} s  {R / t_ref:12,.0f} rollouts/s")
    print(f"  simulate  : {t_new:8.3f} s  {R / t_new:12,.0f} rollouts/s")
    print(f"  ratio     : {t_ref / t_new:8.2f}x")
    print(f"  normals alone (standard_normal, same count): {t_draw:8.3f} s "
          f"({t_draw / (R * count) * 1e9:.1f} ns a number) = {t_draw / t_new:.0%} of simulate")
    print(f"  mean costs agree: max |z| = {z:.2f} (vs each other), {z_exact:.2f} (vs exact)")


if __name__ == "__main__":
    main()
