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
