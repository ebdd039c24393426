"""The N-player finite-horizon LQ game with process noise (paper, Section II-A).

Player i minimises

.. math::

    \\sum_{t=0}^{T-1} \\tfrac12\\,\\mathbb E\\big[x_t^\\top Q^i_t x_t + 2 q^{i\\top}_t x_t
    + u_t^\\top R^i_t u_t + 2 r^{i\\top}_t u_t\\big] + c^i_t
    + \\tfrac12\\,\\mathbb E\\big[x_T^\\top Q^i_T x_T + 2 q^{i\\top}_T x_T\\big] + c^i_T

subject to :math:`x_{t+1} = A_t x_t + B_t u_t + w_t`, :math:`w_t \\sim \\mathcal N(0, W_t)`.
The optional constants :math:`c^i_t` do not change any strategy; they let a
scenario report costs exactly as a paper prints them (conventions 6, 17).

The paper assumes block-diagonal :math:`A_t, B_t` over players; nothing in the
Nash solver or in the error propagation needs it, so sparselqg accepts coupled
dynamics too (docs/decisions.md).
"""

from __future__ import annotations

import numpy as np

from ._checks import (
    as_float_array,
    check_covariance,
    check_definite,
    check_dims,
    check_fits_in_memory,
    check_horizon,
    check_per_agent,
    check_shape,
    check_symmetric,
    offsets,
    time_series,
)
from .errors import DimensionError

__all__ = ["LQGame", "game_bytes_per_step"]


def _infer_horizon(A: np.ndarray, B: np.ndarray, horizon):
    candidates = {}
    for name, arr in (("A", A), ("B", B)):
        if arr.ndim == 3:
            candidates[name] = arr.shape[0]
    if horizon is not None:
        candidates["horizon"] = check_horizon("horizon", horizon)
    values = set(candidates.values())
    if len(values) > 1:
        raise DimensionError(f"the horizons disagree: {candidates}")
    if not values:
        raise DimensionError("A and B are constant: pass horizon= to fix the number of steps")
    T = values.pop()
    if T < 1:
        raise DimensionError("the horizon is empty: A or B has 0 time steps")
    return T


def game_bytes_per_step(n_players: int, n: int, m: int) -> int:
    """The memory one step of a game's stored arrays takes: each player's Q, q,
    R, r and c, and W (A and B, when constant, are one matrix seen T times)."""
    return 8 * (n_players * (n * n + n + 1 + m * m + m) + n * n)


def _per_step(name, value, length, inner_shape):
    """``time_series`` followed by the exact shape check."""
    arr = time_series(name, value, length, len(inner_shape))
    check_shape(name, arr, (length, *inner_shape))
    return arr


class LQGame:
    """An N-player LQ game; validated and broadcast over time once, at construction.

    Parameters
    ----------
    A : (n, n) or (T, n, n) array_like
    B : (n, m) or (T, n, m) array_like
    Q : sequence of N arrays, each (n, n) or (T+1, n, n)
        Player i's state weight, the last step being the terminal weight.
    q : sequence of N arrays, each (n,) or (T+1, n)
    R : sequence of N arrays, each (m, m) or (T, m, m)
        Player i's weight on the *joint* control; cross blocks allowed, the own
        block :math:`R^i_{ii}` must be positive definite.
    r : sequence of N arrays, each (m,) or (T, m)
    W : (n, n) or (T, n, n) array_like, optional
        Process-noise covariance (zero if omitted).
    state_dims, control_dims : sequence of int
        Sizes of each player's slice of the joint state and control.
    c : sequence of N arrays, each scalar or (T+1,), optional
        Constant cost per step (does not affect strategies).
    horizon : int, optional
        Needed only when A and B are both constant.

    Attributes
    ----------
    A (T, n, n), B (T, n, m), W (T, n, n), Q (N, T+1, n, n), q (N, T+1, n),
    R (N, T, m, m), r (N, T, m), c (N, T+1), state_slices, control_slices.
    """

    @np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
    def __init__(self, A, B, Q, q, R, r, W=None, *, state_dims, control_dims, c=None,
                 horizon=None):
        A, B = as_float_array("A", A), as_float_array("B", B)
        T = _infer_horizon(A, B, horizon)
        A = time_series("A", A, T, 2)
        B = time_series("B", B, T, 2)
        n = A.shape[1]
        check_shape("A", A, (T, n, n))
        if B.shape[1] != n:
            raise DimensionError(f"B has shape {B.shape[1:]} per step, expected ({n}, m)")
        m = B.shape[2]
        state_dims = check_dims("state_dims", state_dims, n, "the state dimension n")
        control_dims = check_dims("control_dims", control_dims, m, "the control dimension m")
        N = len(state_dims)
        if len(control_dims) != N:
            raise DimensionError(
                f"state_dims names {N} players but control_dims names {len(control_dims)}"
            )
        check_fits_in_memory("the game's cost and noise arrays", T + 1,
                             game_bytes_per_step(N, n, m))
        Qs = check_per_agent("Q", Q, N, "player")
        qs = check_per_agent("q", q, N, "player")
        Rs = check_per_agent("R", R, N, "player")
        rs = check_per_agent("r", r, N, "player")
        # each player's shape is checked before stacking, so that a wrong size is
        # reported by name, not as numpy's "all input arrays must have the same shape"
        # (checked before stacking, while a constant is still one matrix seen T+1 times)
        Q = [_per_step(f"Q[{i}]", Qs[i], T + 1, (n, n)) for i in range(N)]
        q = np.stack([_per_step(f"q[{i}]", qs[i], T + 1, (n,)) for i in range(N)])
        R = [_per_step(f"R[{i}]", Rs[i], T, (m, m)) for i in range(N)]
        r = np.stack([_per_step(f"r[{i}]", rs[i], T, (m,)) for i in range(N)])
        cu = offsets(control_dims)
        for i in range(N):
            check_covariance(f"Q[{i}]", Q[i], strict=False)
            check_symmetric(f"R[{i}]", R[i])
            own = R[i][:, cu[i], cu[i]]
            check_definite(f"R[{i}] own block (player {i}'s control cost)", own, strict=True)
        Q, R = np.stack(Q), np.stack(R)
        if W is None:
            W = np.zeros((T, n, n))
        else:
            W = time_series("W", W, T, 2)
            check_shape("W", W, (T, n, n))
            check_covariance("W", W, strict=False)
        if c is None:
            c = np.zeros((N, T + 1))
        else:
            cs = check_per_agent("c", c, N, "player")
            c = np.stack([time_series(f"c[{i}]", cs[i], T + 1, 0) for i in range(N)])
        self.A, self.B, self.W = A, B, W
        self.Q, self.q, self.R, self.r, self.c = Q, q, R, r, c
        self.state_dims, self.control_dims = state_dims, control_dims
        self.state_slices = offsets(state_dims)
        self.control_slices = cu
        for arr in (A, B, W, Q, q, R, r, c):
            arr.setflags(write=False)

    @property
    def horizon(self) -> int:
        """T, the number of control steps."""
        return self.A.shape[0]

    @property
    def n_players(self) -> int:
        return len(self.state_dims)

    @property
    def n_states(self) -> int:
        return self.A.shape[1]

    @property
    def n_controls(self) -> int:
        return self.B.shape[2]

    def __repr__(self) -> str:
        return (f"LQGame(N={self.n_players}, T={self.horizon}, n={self.n_states}, "
                f"m={self.n_controls})")
