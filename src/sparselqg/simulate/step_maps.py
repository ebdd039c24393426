"""The play's per-step matrices for batches of rollouts: the agents' filter folded
into one affine map each, the controls, the dynamics and the costs.

Every agent's step is the rule of :func:`sparselqg.online.filter_step` (the
update of eq. post_x_update, the estimated control of eq. estimated_control and
the prediction of eq. prior_x_update), here folded into matrices once, so that a
step of a chunk of rollouts is a handful of matrix products; it is that rule's
tested twin (tests/test_simulate.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .play import Play
from .streams import psd_root

__all__ = ["StepMaps", "step_maps"]


@dataclass(frozen=True)
class StepMaps:
    """Per-step matrices, transposed for row-vector batches ``(R, k) @ (k, l)``.

    Every agent's posterior estimate is carried as the row :math:`[\\hat x^{i\\top}_t, 1]`,
    so that the offsets :math:`\\alpha_t` and :math:`B_t\\alpha_t` ride in the
    matrices. Precomputed once for all chunks, so that a step of a chunk is a
    handful of matrix products and no factorisation.
    """

    estimate: np.ndarray         # (T+1, N, n+1, n+1)  [x̂_{t-1}, 1] -> part of [x̂_t, 1]
    measure_gain: np.ndarray     # (T+1, N, n, n+1)  [(K^i C^i)^T, 0]
    noise_gain: list[np.ndarray]  # N x (T+1, p_i, n+1)  [(K^i L_V^i)^T, 0], v^i = L_V^i xi
    measure: np.ndarray          # (T+1, n, p)  [C^{1T} ... C^{NT}]
    measure_noise: np.ndarray    # (T+1, p, p)  blockdiag(L_V^{iT}): y = x C^T + xi L_V^T
    control: np.ndarray          # (T, n+1, m)  [-Gamma^T; -alpha^T]
    dynamics: np.ndarray         # (T, n+m, n)  [A^T; B^T]
    drift: np.ndarray            # (T, n)  d_t
    process_noise: np.ndarray    # (T, r_w, n)  L_W^T, w = L_W xi
    prior_root: np.ndarray       # (r_0, n)  L_0^T, x_0 = xbar + L_0 xi
    stage_weight: np.ndarray     # (T, n+m, N(n+m))  [[Q, S], [S^T, R]]^i_t, players side by side
    stage_linear: np.ndarray     # (T, n+m, N)  [q^i_t; r^i_t]
    terminal_weight: np.ndarray  # (n, N n)  Q^i_T side by side
    terminal_linear: np.ndarray  # (n, N)
    constant: np.ndarray         # (N,)  sum_t c^i_t
    v_slices: list[slice]        # agent i's columns of the stacked measurement noise
    n_v: int                     # p = sum_i p_i
    n_w: int                     # r_w


def step_maps(play: Play) -> StepMaps:
    """Fold eqs. prior_x_update and post_x_update into one affine map per agent.

    With :math:`F^i_t = I - K^i_t C^i_t` and the prediction
    :math:`\\hat x^{i-}_t = (A_{t-1} - B_{t-1}\\Gamma_{t-1})\\hat x^i_{t-1} - B_{t-1}\\alpha_{t-1}
    + d_{t-1}` (eq. prior_x_update with :math:`\\hat u^i = -\\Gamma\\hat x^i - \\alpha`, and
    the drift every agent knows),

    .. math::

        \\hat x^i_t = F^i_t\\big((A - B\\Gamma)_{t-1}\\hat x^i_{t-1} - (B\\alpha)_{t-1}
        + d_{t-1}\\big) + K^i_t C^i_t x_t + K^i_t v^i_t,

    and at t = 0 the prediction is replaced by the common prior mean (convention 2).
    """
    T, n, m, N = play.T, play.n, play.m, play.N
    eye = np.eye(n)
    KC = np.stack([play.K[i] @ play.C[i] for i in range(N)], axis=1)        # (T+1, N, n, n)
    F_T = np.swapaxes(eye - KC, -1, -2)                                     # (T+1, N, n, n)
    closed_loop_T = np.swapaxes(play.A - play.B @ play.Gamma, -1, -2)       # (T, n, n)
    offset = -np.einsum("tab,tb->ta", play.B, play.alpha) + play.d          # (T, n)
    estimate = np.zeros((T + 1, N, n + 1, n + 1))
    estimate[:, :, n, n] = 1.0
    estimate[0, :, :n, :n] = F_T[0]
    estimate[1:, :, :n, :n] = closed_loop_T[:, None] @ F_T[1:]
    estimate[1:, :, n, :n] = np.einsum("ta,tiab->tib", offset, F_T[1:])
    measure_gain = np.zeros((T + 1, N, n, n + 1))
    measure_gain[..., :n] = np.swapaxes(KC, -1, -2)
    V_root = [np.linalg.cholesky(V) for V in play.V]                       # V^i > 0
    noise_gain = []
    for i in range(N):
        gain = np.zeros((T + 1, play.C[i].shape[1], n + 1))
        gain[..., :n] = np.swapaxes(play.K[i] @ V_root[i], -1, -2)
        noise_gain.append(gain)
    control = -np.concatenate([np.swapaxes(play.Gamma, -1, -2), play.alpha[:, None, :]], axis=1)
    k = n + m
    stage = np.zeros((T, k, N, k))
    stage[:, :n, :, :n] = np.moveaxis(play.Q[:, :T], 0, 2)
    stage[:, n:, :, n:] = np.moveaxis(play.R, 0, 2)
    stage[:, :n, :, n:] = np.moveaxis(play.S, 0, 2)          # ½·2 x^T S u, split over
    stage[:, n:, :, :n] = np.moveaxis(np.swapaxes(play.S, -1, -2), 0, 2)   # both corners
    p_edges = np.cumsum([0] + [C.shape[1] for C in play.C])
    measure_noise = np.zeros((T + 1, p_edges[-1], p_edges[-1]))
    for i, L in enumerate(V_root):
        vs = slice(p_edges[i], p_edges[i + 1])
        measure_noise[:, vs, vs] = np.swapaxes(L, -1, -2)
    W_root = psd_root(play.W)
    return StepMaps(
        estimate=estimate,
        measure_gain=measure_gain,
        noise_gain=noise_gain,
        measure=np.concatenate([np.swapaxes(C, -1, -2) for C in play.C], axis=2),
        measure_noise=measure_noise,
        control=control,
        dynamics=np.concatenate([np.swapaxes(play.A, -1, -2), np.swapaxes(play.B, -1, -2)],
                                axis=1),
        drift=play.d,
        process_noise=np.swapaxes(W_root, -1, -2).copy(),
        prior_root=psd_root(play.prior_cov[None])[0].T.copy(),
        stage_weight=stage.reshape(T, k, N * k),
        stage_linear=np.concatenate([np.moveaxis(play.q[:, :T], 0, 2),
                                     np.moveaxis(play.r, 0, 2)], axis=1),
        terminal_weight=np.moveaxis(play.Q[:, T], 0, 1).reshape(n, N * n),
        terminal_linear=play.q[:, T].T.copy(),
        constant=play.c.sum(axis=1),
        v_slices=[slice(int(a), int(b)) for a, b in zip(p_edges[:-1], p_edges[1:], strict=True)],
        n_v=int(p_edges[-1]),
        n_w=W_root.shape[2],
    )


#: Steps whose standard normals are drawn at once, one group ahead of the step
#: being played, and the most bytes a group may take: fewer, longer draws overlap
#: the products better (each draw releases the GIL; the products, small, do not).
STEPS_PER_DRAW, DRAW_BYTES = 8, 2**22
