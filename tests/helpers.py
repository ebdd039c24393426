"""Helpers shared by several test files (imported as a plain module)."""

from __future__ import annotations

import numpy as np

import sparselqg as sl


def random_game(rng, N=3, T=8):
    """A random N-player game: 1-2 states and one control per player, coupled A and B,
    PSD costs on the joint state, unit control costs, correlated process noise."""
    dims = rng.integers(1, 3, size=N).tolist()
    n, m = sum(dims), N
    A = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    Q = []
    for _ in range(N):
        X = rng.normal(size=(n, n))
        Q.append(X @ X.T / n)
    Wh = rng.normal(size=(n, n))
    return sl.LQGame(A, B, Q, np.zeros((N, n)), [np.eye(m)] * N, np.zeros((N, m)),
                     W=0.1 * Wh @ Wh.T, state_dims=dims, control_dims=[1] * N, horizon=T)


def rank_deficient_step(lam, seed=3):
    """Σ = 1e8 I (3 states), V = 1e-2 I, five sensors in groups (1, 2, 2) and C of rank
    3 with singular values 1 to 1e-5: cond(CΣCᵀ + V) = 1e10, M² numerically
    singular, where a gain can meet the KKT check and miss the minimum."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    W, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    C = U[:, :3] @ np.diag(np.logspace(0, -5, 3)) @ W.T
    return 1e8 * np.eye(3), C, 1e-2 * np.eye(5), [1, 2, 2], lam
