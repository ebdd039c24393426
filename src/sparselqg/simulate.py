"""Batched Monte Carlo play of the LQG game with distributed estimation (Algorithm 1).

Code time runs t = 0..T (the paper's t = 1..T+1). At every step t = 0..T-1
(convention 16) each agent i

1. measures :math:`y^i_t = C^i_t x_t + v^i_t`, :math:`v^i_t \\sim \\mathcal N(0, V^i_t)`,
   independent across agents (eq. ind_obs, convention 3);
2. updates its estimate with its gain (eq. post_x_update),
   :math:`\\hat x^i_t = \\hat x^{i-}_t + K^i_t (y^i_t - C^i_t \\hat x^{i-}_t)`;
3. estimates the joint control :math:`\\hat u^i_t = -\\Gamma_t \\hat x^i_t - \\alpha_t`
   (eq. estimated_control) and applies its own block,
   :math:`u_t = \\sum_j E^j \\hat u^j_t` (eq. actual_control);
4. predicts :math:`\\hat x^{i-}_{t+1} = A_t \\hat x^i_t + B_t \\hat u^i_t + d_t` with its
   *own* estimate of the joint control (eq. prior_x_update, with the game's drift
   :math:`d_t`, zero unless given),

while the state moves by :math:`x_{t+1} = A_t x_t + B_t u_t + d_t + w_t`, with the same
:math:`w_t \\sim \\mathcal N(0, W_t)` for everyone (eq. lqgg_dyn, convention 1). At t = T
the agents measure and update once more, with no control. Initially
:math:`x_0 \\sim \\mathcal N(\\bar x, \\Sigma^-_{x})` and every agent's prior estimate is
:math:`\\bar x` (convention 2). No agent reads another's observations or estimates.

:func:`simulate` plays many rollouts at once; :func:`expected_cost` gives the
exact expected cost of the same play from the propagated first two moments.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import covariance
from ._checks import (
    as_float_array,
    check_finite,
    check_matrix_covariance,
    check_shape,
    first_non_finite,
    physical_memory,
)
from ._parallel import run_in_turn, threads
from .design import check_made_for
from .errors import DimensionError, NotFiniteError, SparseLQGError
from .game import LQGame
from .nash import NashStrategy, check_strategy
from .numerics import SINGLE_THREAD_SIZE, single_blas_thread, symmetric_part
from .observation import Observations
from .problem import Problem, unpack

__all__ = ["Rollouts", "simulate", "expected_cost", "STREAM_BLOCK", "DEFAULT_CHUNK_SIZE"]

#: Rollouts sharing one random stream. Rollouts ``[b*STREAM_BLOCK, (b+1)*STREAM_BLOCK)``
#: draw from the b-th child of ``SeedSequence(seed)``, so the numbers do not depend
#: on how the rollouts are cut into chunks.
STREAM_BLOCK = 1024

#: Rollouts simulated at once unless ``chunk_size`` says otherwise. The matrices
#: are tiny, so larger chunks gain nothing, and they make a multithreaded BLAS
#: spread each product over threads, which is several times slower on a busy machine.
DEFAULT_CHUNK_SIZE = STREAM_BLOCK

#: The trajectories :func:`simulate` can keep.
KEEPABLE = ("x", "x_hat", "u", "y")

#: Players whose mean cost ``repr(Rollouts)`` shows (the rest are counted).
REPR_PLAYERS = 6

#: Eigenvalues of a PSD matrix below this fraction of the largest count as zero
#: when taking its square root (a singular W draws fewer normals).
RANK_RTOL = 1e-12


def cost_mean(cost: np.ndarray) -> np.ndarray:
    """(N,) the sample mean of each player's cost over the rollouts, ``cost`` (R, N),
    finite wherever the costs are (:func:`_without_overflow`)."""
    return _without_overflow("mean_cost", cost, lambda c: c.mean(axis=0))


def cost_std(cost: np.ndarray) -> np.ndarray:
    """(N,) the sample standard deviation (ddof=1) of each player's cost over the
    rollouts, ``cost`` (R, N); NaN, undefined, for a single rollout. Finite wherever
    the costs are and it is a float (:func:`_without_overflow`)."""
    if cost.shape[0] < 2:
        return np.full(cost.shape[1], np.nan)
    return _without_overflow("std_cost", cost, lambda c: c.std(axis=0, ddof=1))


def _without_overflow(name: str, cost: np.ndarray, statistic) -> np.ndarray:
    """``statistic(cost)`` (a mean or a spread over axis 0, of the units of ``cost``),
    computed as numpy does (the same bits) where that is finite; where its sums or
    squares overflow (costs of 4.8e307 each: their sum, or squares of 1e160), on
    each player's costs divided by a power of two near their largest, which is
    exact, then multiplied back.

    Raises :class:`NotFiniteError`, naming ``name`` and the player, where a
    player's costs are not finite or the statistic itself exceeds the floats.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        values = statistic(cost)
        redo = ~np.isfinite(values)
        if redo.any():
            _, exponent = np.frexp(np.max(np.abs(cost), axis=0))
            rescaled = np.ldexp(statistic(np.ldexp(cost, -exponent)), exponent)
            values = np.where(redo, rescaled, values)
    bad = first_non_finite(values)
    if bad is not None:
        i = bad[0]
        if not np.isfinite(cost[:, i]).all():
            raise NotFiniteError(f"{name}: player {i}'s realised costs hold NaN or inf")
        raise NotFiniteError(f"{name} of player {i} exceeds the largest float (about "
                             "1.8e308): its realised costs spread too far for double precision")
    return values


class Rollouts(NamedTuple):
    """Monte Carlo rollouts of the game (batch first).

    Attributes
    ----------
    cost : (R, N) ndarray
        Player i's realised cost in rollout r, in the game's convention (see
        :class:`~sparselqg.game.LQGame`; with a scenario's constants this is the
        paper's printed :math:`J^i`, convention 17).
    x : (R, T+1, n) ndarray or None
        The true joint state.
    x_hat : (R, T+1, N, n) ndarray or None
        Every agent's posterior estimate :math:`\\hat x^i_t` (after the measurement
        update at t).
    u : (R, T, m) ndarray or None
        The applied joint control :math:`u_t` (eq. actual_control).
    y : list of N (R, T+1, p_i) ndarrays, or None
        Every agent's measurements.

    A trajectory not named in ``keep`` is ``None``.
    """

    cost: np.ndarray
    x: np.ndarray | None = None
    x_hat: np.ndarray | None = None
    u: np.ndarray | None = None
    y: list[np.ndarray] | None = None

    @property
    def n_rollouts(self) -> int:
        return self.cost.shape[0]

    @property
    def mean_cost(self) -> np.ndarray:
        """(N,) sample mean of each player's realised cost (never an overflow of
        finite costs: :func:`cost_mean`)."""
        return cost_mean(self.cost)

    @property
    def std_cost(self) -> np.ndarray:
        """(N,) sample standard deviation (ddof=1); NaN, undefined, for a single rollout."""
        return cost_std(self.cost)

    @property
    def sem_cost(self) -> np.ndarray:
        """(N,) standard error of ``mean_cost``, ``std_cost / sqrt(R)`` (NaN for one rollout)."""
        return self.std_cost / np.sqrt(self.n_rollouts)

    def kept(self) -> tuple[str, ...]:
        """The trajectories kept (``simulate``'s ``keep``), in :data:`KEEPABLE`'s order."""
        return tuple(key for key in KEEPABLE if getattr(self, key) is not None)

    def to_dict(self) -> dict:
        """``{"cost": (R, N), and each kept trajectory by name}``: the arrays
        themselves (``y`` a list of N arrays), for ``numpy.savez`` or another
        language's reader."""
        return {"cost": self.cost, **{key: getattr(self, key) for key in self.kept()}}

    def to_pandas(self, what: str = "cost"):
        """A pandas DataFrame (pandas is needed, not a dependency of sparselqg).

        Parameters
        ----------
        what : {"cost", "trajectories"}
            ``"cost"``: one row per rollout (index ``rollout``), one column per
            player. ``"trajectories"``: one row per rollout and step (index
            ``(rollout, t)``, t = 0..T), the kept trajectories' entries as columns
            ``x[k]``, ``u[k]`` (NaN at t = T, where no control is applied),
            ``y[i][k]`` (agent i's measurement k) and ``x_hat[i][k]`` (agent i's
            estimate of entry k), as python-control's ``TimeResponseData.to_pandas``
            names its signals.

        Raises
        ------
        MissingDependencyError
            pandas is not installed.
        SparseLQGError
            ``what`` is neither, or no trajectory was kept.
        """
        from ._frames import signal_columns, table

        if what == "cost":
            frame = table("Rollouts.to_pandas", {"rollout": self.n_rollouts},
                          {i: self.cost[:, i] for i in range(self.cost.shape[1])})
            frame.columns.name = "player"
            return frame
        if what != "trajectories":
            raise SparseLQGError(f"what must be 'cost' or 'trajectories', got {what!r}")
        if not self.kept():
            raise SparseLQGError("these rollouts kept no trajectory: simulate with keep=('x', "
                                 "'x_hat', 'u', 'y') or some of them to tabulate them")
        u = self.u
        if u is not None:
            u = np.concatenate([u, np.full((self.n_rollouts, 1, u.shape[2]), np.nan)], axis=1)
        columns = {}
        for name, values in (("x", self.x), ("u", u)):
            if values is not None:
                columns.update(signal_columns(name, values))
        for i, y in enumerate(self.y or []):
            columns.update(signal_columns(f"y[{i}]", y))
        for i in range(0 if self.x_hat is None else self.x_hat.shape[2]):
            columns.update(signal_columns(f"x_hat[{i}]", self.x_hat[:, :, i]))
        steps = len(next(iter(columns.values()))) // self.n_rollouts
        return table("Rollouts.to_pandas", {"rollout": self.n_rollouts, "t": steps}, columns)

    def __repr__(self) -> str:
        # the trajectories' repr would run to millions of characters
        N = self.cost.shape[1]
        shown = [f"{mean:.6g}" + (f" ± {sem:.3g}" if self.n_rollouts > 1 else "")
                 for mean, sem in zip(self.mean_cost[:REPR_PLAYERS],
                                      self.sem_cost[:REPR_PLAYERS], strict=True)]
        more = f", … ({N - REPR_PLAYERS} more)" if N > REPR_PLAYERS else ""
        kept = ", ".join(self.kept()) or "costs only"
        error = " ± sem" if self.n_rollouts > 1 else ""
        return (f"Rollouts(R={self.n_rollouts}, N={N}, kept: {kept}; mean cost{error} "
                f"[{', '.join(shown)}{more}])")

    def _repr_html_(self) -> str:
        """A notebook's table: each player's mean cost, its standard deviation and
        the standard error of the mean."""
        rows = "".join(f"<tr><td>{i}</td><td>{mean:.6g}</td><td>{std:.4g}</td>"
                       f"<td>{sem:.4g}</td></tr>"
                       for i, (mean, std, sem) in enumerate(zip(
                           self.mean_cost, self.std_cost, self.sem_cost, strict=True)))
        return (f"<p><b>Rollouts</b>: R = {self.n_rollouts}, N = {self.cost.shape[1]}, "
                f"kept: {', '.join(self.kept()) or 'costs only'}</p><table><tr>"
                f"<th>player</th><th>mean cost</th><th>std</th><th>sem</th></tr>{rows}"
                "</table>")


# ----------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class _Play:
    """Validated inputs, time-first, shared by :func:`simulate` and :func:`expected_cost`."""

    A: np.ndarray            # (T, n, n)
    B: np.ndarray            # (T, n, m)
    d: np.ndarray            # (T, n)
    W: np.ndarray            # (T, n, n)
    Q: np.ndarray            # (N, T+1, n, n)
    q: np.ndarray            # (N, T+1, n)
    R: np.ndarray            # (N, T, m, m)
    S: np.ndarray            # (N, T, n, m)
    r: np.ndarray            # (N, T, m)
    c: np.ndarray            # (N, T+1)
    Gamma: np.ndarray        # (T, m, n)
    alpha: np.ndarray        # (T, m)
    C: list                  # N x (T+1, p_i, n)
    V: list                  # N x (T+1, p_i, p_i)
    K: list                  # N x (T+1, n, p_i)
    x0_mean: np.ndarray      # (n,)
    prior_cov: np.ndarray    # (n, n)
    control_slices: list

    @property
    def T(self) -> int:
        return self.A.shape[0]

    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def m(self) -> int:
        return self.B.shape[2]

    @property
    def N(self) -> int:
        return len(self.C)


def _validate(game: LQGame, strategy: NashStrategy, observations: Observations, design,
              x0_mean, prior_cov, *, who: str = "simulate") -> _Play:
    """The play's inputs, from a Problem in place of the game or the loose arguments
    (:func:`sparselqg.problem.unpack`), checked."""
    game, observations, prior_cov, x0_mean = unpack(game, observations, prior_cov, x0_mean,
                                                    who=who, needs_mean=True)
    for name, value, kind in (("game", game, LQGame), ("observations", observations,
                                                      Observations)):
        if not isinstance(value, kind):
            raise SparseLQGError(f"{name} must be {kind.__name__}, got {type(value).__name__}")
    if getattr(strategy, "Gamma", None) is None or getattr(strategy, "alpha", None) is None:
        raise SparseLQGError("strategy must be a NashStrategy (from solve_feedback_nash), "
                             f"got {type(strategy).__name__}")
    T, n, m, N = game.horizon, game.n_states, game.n_controls, game.n_players
    if observations.n_agents != N:
        raise DimensionError(
            f"observations has {observations.n_agents} agents, the game {N} players"
        )
    if observations.horizon != T:
        raise DimensionError(
            f"observations covers T={observations.horizon} steps, the game T={T}"
        )
    if observations.n_states != n:
        raise DimensionError(
            f"observations measures a state of dimension {observations.n_states}, "
            f"the game's is n={n}"
        )
    Gamma = as_float_array("strategy.Gamma", strategy.Gamma)
    alpha = as_float_array("strategy.alpha", strategy.alpha)
    check_shape("strategy.Gamma", Gamma, (T, m, n))
    check_shape("strategy.alpha", alpha, (T, m))
    check_finite("strategy.Gamma", Gamma, time_axis=True)
    check_finite("strategy.alpha", alpha, time_axis=True)
    check_strategy(game, strategy)
    # each input valid on its own first: a bad prior is named as such, not as
    # another prior than the design's
    x0_mean = as_float_array("x0_mean", x0_mean)
    check_shape("x0_mean", x0_mean, (n,))
    check_finite("x0_mean", x0_mean)
    prior_cov = as_float_array("prior_cov", prior_cov)
    check_shape("prior_cov", prior_cov, (n, n))
    check_matrix_covariance("prior_cov", prior_cov, strict=False)
    gains = _design_gains(design, who)
    check_made_for(design, who, game=game, strategy=strategy, observations=observations,
                   prior_cov=prior_cov)
    if isinstance(gains, np.ndarray) or not isinstance(gains, Sequence) or len(gains) != N:
        raise DimensionError(f"design.K must be a list of {N} arrays, one per agent")
    K = []
    for i in range(N):
        Ki = as_float_array(f"design.K[{i}]", gains[i])
        check_shape(f"design.K[{i}] (agent {i})", Ki, (T + 1, n, observations.C[i].shape[1]))
        check_finite(f"design.K[{i}] (agent {i})", Ki, time_axis=True)
        K.append(Ki)
    return _Play(game.A, game.B, game.d, game.W, game.Q, game.q, game.R, game.S, game.r, game.c,
                 Gamma, alpha, list(observations.C), list(observations.V), K,
                 x0_mean, prior_cov, list(game.control_slices))


def _design_gains(design, who: str):
    """The design's gains K, or an error that says how to have them."""
    if design is None:
        raise SparseLQGError(f"{who}: design is missing: pass design=, the estimator design "
                             "(from design_estimator or a schedule design)")
    gains = getattr(design, "K", None)
    if gains is not None:
        return gains
    if hasattr(design, "K"):
        raise SparseLQGError(f"{who}: the design was made without its gains K (a store "
                             "without 'K'): design it again with store=('K',), or with the "
                             "default store")
    raise SparseLQGError(
        "design must have an attribute K: a list of N gain arrays (T+1, n, p_i)")


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise SparseLQGError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _check_keep(keep) -> tuple[str, ...]:
    if isinstance(keep, str):
        keep = (keep,)
    if not isinstance(keep, Sequence | set | frozenset):
        raise SparseLQGError(f"keep must be a sequence of trajectory names from {KEEPABLE} "
                             f"(keep=() keeps none), got {keep!r}")
    keep = tuple(keep)
    unknown = [k for k in keep if k not in KEEPABLE]
    if unknown:
        raise SparseLQGError(f"keep names unknown trajectories {unknown}; choose from {KEEPABLE}")
    return keep


def _root_entropy(seed) -> int | list[int]:
    """Entropy for ``SeedSequence``: the int itself, or numbers drawn from a Generator."""
    if isinstance(seed, np.random.Generator):
        # Advances the caller's generator, as any draw from it would.
        return [int(v) for v in seed.integers(0, 2**63, size=4)]
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise SparseLQGError(
            f"seed must be a non-negative int or a numpy.random.Generator, got {seed!r}"
        )
    return int(seed)


# ------------------------------------------------------------------------ linear algebra


def _psd_root(mats: np.ndarray) -> np.ndarray:
    """Square roots :math:`L_t L_t^\\top = S_t` of PSD matrices, ``(L, k, k) -> (L, k, r)``.

    Eigen-based, so a singular S (a W acting on some states only) is fine; r is
    the largest numerical rank over t, so no normals are drawn for directions
    that carry no noise at any step.
    """
    eigval, eigvec = np.linalg.eigh(symmetric_part(mats))
    eigval, eigvec = eigval[:, ::-1], eigvec[:, :, ::-1]      # descending
    scale = np.maximum(eigval[:, :1], 0.0)
    rank = int(np.max(np.sum(eigval > RANK_RTOL * scale, axis=1), initial=0))
    root = eigvec[:, :, :rank] * np.sqrt(np.clip(eigval[:, None, :rank], 0.0, None))
    return root


# ------------------------------------------------------------------------------ rollouts


@dataclass(frozen=True)
class _StepMaps:
    """Per-step matrices, transposed for row-vector batches ``(R, k) @ (k, l)``.

    Every agent's posterior estimate is carried as the row :math:`[\\hat x^{i\\top}_t, 1]`,
    so that the offsets :math:`\\alpha_t` and :math:`B_t\\alpha_t` ride in the
    matrices. Precomputed once for all chunks, so that a step of a chunk is a
    handful of matrix products and no factorisation.
    """

    estimate: np.ndarray         # (T+1, N, n+1, n+1)  [x̂_{t-1}, 1] -> part of [x̂_t, 1]
    measure_gain: np.ndarray     # (T+1, N, n, n+1)  [(K^i C^i)^T, 0]
    noise_gain: list             # N x (T+1, p_i, n+1)  [(K^i L_V^i)^T, 0], v^i = L_V^i xi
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
    v_slices: list               # agent i's columns of the stacked measurement noise
    n_v: int                     # p = sum_i p_i
    n_w: int                     # r_w


def _step_maps(play: _Play) -> _StepMaps:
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
    W_root = _psd_root(play.W)
    return _StepMaps(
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
        prior_root=_psd_root(play.prior_cov[None])[0].T.copy(),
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


def _noise_steps(streams: list, block_rows: list[int], shape: tuple[int, int], steps: int):
    """Each step's standard normals, drawn ``STEPS_PER_DRAW`` steps at a time (fewer
    where they would take more than ``DRAW_BYTES``), one group ahead, by a
    background thread.

    Each stream's numbers for consecutive steps are consecutive in it, so a group's
    draw is the numbers of drawing step by step; one thread draws them all, in
    order, so they are also those of drawing inline. Two buffers alternate: the
    next group is drawn while this one's steps are played.
    """
    rows, width = shape
    per_group = max(1, min(STEPS_PER_DRAW, DRAW_BYTES // (8 * rows * max(width, 1))))
    buffers = (np.empty((per_group, rows, width)), np.empty((per_group, rows, width)))
    groups = [(t, min(t + per_group, steps)) for t in range(0, steps, per_group)]
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pending = pool.submit(_draw_steps, streams, block_rows, buffers[0], groups[0])
        for g, (first, stop) in enumerate(groups):
            current = pending.result()
            if g + 1 < len(groups):
                pending = pool.submit(_draw_steps, streams, block_rows, buffers[(g + 1) % 2],
                                      groups[g + 1])
            yield from current[:stop - first]


def _draw_steps(streams: list, block_rows: list[int], out: np.ndarray, group) -> np.ndarray:
    """Fill ``out[:stop - first]`` (steps, rows, k) with the group's standard normals:
    each stream's row block, step after step (one draw per stream where it is the
    chunk's only one)."""
    first, stop = group
    if len(streams) == 1:
        streams[0].standard_normal(out=out[:stop - first])
        return out
    for s in range(stop - first):
        _draw(streams, block_rows, out[s])
    return out


def _draw(streams: list, block_rows: list[int], out: np.ndarray) -> np.ndarray:
    """Fill ``out`` (rows, k) with standard normals, each stream its own row block.

    Row slices of a C-ordered array are contiguous, so every stream writes in place.
    """
    start = 0
    for stream, rows in zip(streams, block_rows, strict=True):
        stream.standard_normal(out=out[start:start + rows])
        start += rows
    return out


def _quadratic_cost(z: np.ndarray, weight: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """Every player's :math:`\\tfrac12 z^\\top H^i z + h^{i\\top} z` for a batch ``z (R, k)``."""
    rows, k = z.shape
    weighted = (z @ weight).reshape(rows, -1, k)          # (R, N, k): H^i z, all players
    return 0.5 * np.einsum("rik,rk->ri", weighted, z) + z @ linear


def _check_step(t: int, first_rollout: int, *quantities) -> None:
    """Raise :class:`NotFiniteError` naming the first of ``quantities`` that holds NaN
    or inf at step t: ``(name, values, per)`` with ``values`` of shape ``(rows, ...)``,
    or ``(K, rows, ...)`` with one entry per ``per`` (``"agent"``, ``"player"``)."""
    for name, values, per in quantities:
        first = first_non_finite(values, axes=1 if per is None else 2)
        if first is None:
            continue
        row, who = (first[0], "") if per is None else (first[1], f" of {per} {first[0]}")
        raise NotFiniteError(
            f"simulate: {name}{who} overflows at t={t} (rollout {first_rollout + row}): "
            "the play's numbers exceed the largest float; the game is unbounded over "
            "this horizon or its scales (x0_mean, prior_cov, W, V, costs) are too large")


def _simulate_chunk(play: _Play, maps: _StepMaps, streams: list, block_rows: list[int],
                    store: dict, watch: int | None = None) -> np.ndarray:
    """Play ``sum(block_rows)`` rollouts; return their (rows, N) costs and write the
    kept trajectories into ``store``, views of the results indexed time first
    (``x (T+1, rows, n)``, ``x_hat (T+1, N, rows, n)``, ``u (T, rows, m)``, ``y``: per
    agent ``(T+1, rows, p_i)``), so that nothing is copied twice.

    Agents are batched on the leading axis of ``(N, rows, n+1)`` estimate arrays
    (the last column is the constant 1 of :class:`_StepMaps`), so each per-agent
    product is one batched matrix product over agents.

    ``watch``, the index of the chunk's first rollout, checks every step's numbers
    and raises at the first that is not finite (:func:`_check_step`): the replay of
    a chunk whose results were not all finite, so the checks cost nothing otherwise.
    """
    T, n, m, N = play.T, play.n, play.m, play.N
    rows = sum(block_rows)
    state_control = np.empty((rows, n + m))     # [x_t, u_t]: one product moves the state
    x, u = state_control[:, :n], state_control[:, n:]
    x_next = np.empty((rows, n))
    measured = np.empty((N, rows, n + 1))

    x0_noise = _draw(streams, block_rows, np.empty((rows, maps.prior_root.shape[0])))
    np.matmul(x0_noise, maps.prior_root, out=x)
    x += play.x0_mean
    # Every agent's prior is the common mean (convention 2); estimate[0] applies only
    # its measurement update.
    x_previous = np.empty((N, rows, n + 1))
    x_previous[..., :n] = play.x0_mean
    x_previous[..., n] = 1.0
    x_post = np.empty((N, rows, n + 1))
    cost = np.broadcast_to(maps.constant, (rows, N)).copy()

    # One draw per step for every agent's v and the common w; at t = T the w
    # columns go unused, which keeps every step's draw the same size.
    draws = _noise_steps(streams, block_rows, (rows, maps.n_v + maps.n_w), T + 1)
    for t, noise in enumerate(draws):
        xi_v, xi_w = noise[:, :maps.n_v], noise[:, maps.n_v:]
        # eqs. prior_x_update and post_x_update (see _step_maps), y = C x + v.
        np.matmul(x_previous, maps.estimate[t], out=x_post)
        x_post += np.matmul(x, maps.measure_gain[t], out=measured)
        for i, vs in enumerate(maps.v_slices):
            x_post[i] += xi_v[:, vs] @ maps.noise_gain[i][t]
        if "y" in store:
            y = x @ maps.measure[t]
            y += xi_v @ maps.measure_noise[t]
            for i, vs in enumerate(maps.v_slices):
                store["y"][i][t] = y[:, vs]
            if watch is not None:
                _check_step(t, watch, ("the measurement y", y, None))
        if watch is not None:
            _check_step(t, watch, ("the estimate x̂", x_post[..., :n], "agent"))
        if "x" in store:
            store["x"][t] = x
        if "x_hat" in store:
            store["x_hat"][t] = x_post[..., :n]
        if t == T:
            break
        # eq. actual_control: player j applies its own block of û^j = -Γ x̂^j - α.
        for j, cj in enumerate(play.control_slices):
            np.matmul(x_post[j], maps.control[t][:, cj], out=u[:, cj])
        if "u" in store:
            store["u"][t] = u
        cost += _quadratic_cost(state_control, maps.stage_weight[t], maps.stage_linear[t])
        # eq. lqgg_dyn: x_{t+1} = A x + B u + d + w, the same w for every agent
        # (convention 1).
        np.matmul(state_control, maps.dynamics[t], out=x_next)
        x_next += xi_w @ maps.process_noise[t]
        x_next += maps.drift[t]
        if watch is not None:
            _check_step(t, watch, ("the control u", u, None),
                        ("the realised cost", cost.T, "player"))
            _check_step(t + 1, watch, ("the state x", x_next, None))
        x[...] = x_next
        x_previous, x_post = x_post, x_previous
    cost += _quadratic_cost(x, maps.terminal_weight, maps.terminal_linear)
    if watch is not None:
        _check_step(T, watch, ("the realised cost (with the terminal cost)", cost.T, "player"))
    return cost


def simulate(game: LQGame | Problem, strategy: NashStrategy,
             observations: Observations | None = None, design=None, x0_mean=None,
             prior_cov=None, n_rollouts: int | None = None, seed=None, *,
             chunk_size: int | None = None, keep: Sequence[str] = ()) -> Rollouts:
    """Play the game ``n_rollouts`` times with distributed estimation (Algorithm 1).

    Every rollout follows the recursion of the module docstring: for t = 0..T-1

    .. math::

        \\hat x^i_t &= \\hat x^{i-}_t + K^i_t (y^i_t - C^i_t \\hat x^{i-}_t),
        \\qquad y^i_t = C^i_t x_t + v^i_t,\\\\
        u_t &= \\textstyle\\sum_j E^j(-\\Gamma_t \\hat x^j_t - \\alpha_t),\\qquad
        x_{t+1} = A_t x_t + B_t u_t + d_t + w_t,\\\\
        \\hat x^{i-}_{t+1} &= A_t \\hat x^i_t + B_t(-\\Gamma_t \\hat x^i_t - \\alpha_t) + d_t,

    (eqs. ind_obs, post_x_update, estimated_control, actual_control, lqgg_dyn,
    prior_x_update), with a last measurement update at t = T.

    Parameters
    ----------
    game : LQGame or Problem
        The game; or a :class:`~sparselqg.problem.Problem` (a ``Scenario``), which
        gives ``observations``, ``x0_mean`` and ``prior_cov`` too: then pass the
        rest by name, ``simulate(scenario, strategy, design=..., n_rollouts=...,
        seed=...)`` (decision 55).
    strategy : NashStrategy
        ``Gamma (T, m, n)``, ``alpha (T, m)``, solved for this game
        (:func:`~sparselqg.nash.check_strategy`).
    observations : Observations
        ``C[i] (T+1, p_i, n)``, ``V[i] (T+1, p_i, p_i)``.
    design : object with attribute ``K``
        ``K[i] (T+1, n, p_i)``, agent i's gains (e.g. an ``EstimatorDesign``).
    x0_mean : (n,) array_like
        :math:`\\bar x`, the mean of :math:`x_0` and every agent's prior estimate.
    prior_cov : (n, n) array_like
        :math:`\\Sigma^-_{x}`, positive semidefinite.
    n_rollouts : int
    seed : int or numpy.random.Generator
        Rollouts ``[b*STREAM_BLOCK, (b+1)*STREAM_BLOCK)`` draw from the b-th child
        of ``numpy.random.SeedSequence(seed)`` (for a Generator, from entropy
        drawn from it). The numbers therefore depend on the seed and on
        ``n_rollouts`` only, not on ``chunk_size``.
    chunk_size : int, optional
        Rollouts played at once (default ``DEFAULT_CHUNK_SIZE``), rounded up to a
        multiple of ``STREAM_BLOCK``; small games play a chunk in each of the
        process's threads (``SPARSELQG_NUM_THREADS``). It bounds the working
        memory, a chunk's per thread.
    keep : sequence of {"x", "x_hat", "u", "y"}, optional
        The trajectories to return, on request. By default (``keep=()``) only the
        costs are stored, ``8 N`` bytes per rollout, which is all that
        :attr:`Rollouts.mean_cost` and its spread need. Each kept trajectory
        costs, per rollout: ``x`` :math:`8(T+1)n` bytes, ``x_hat``
        :math:`8(T+1)Nn`, ``u`` :math:`8Tm`, ``y`` :math:`8(T+1)\\sum_i p_i`
        (the formation game with T = 150, n = 12, N = 3, m = 6, p = 36 keeps all
        four in about 109 kB a rollout, 109 MB for 1000). Results beyond the
        machine's memory are refused before any rollout is played.

    Returns
    -------
    Rollouts

    Raises
    ------
    NotFiniteError
        When a cost, the state, an estimate, a control or a kept measurement
        overflows, naming it and the step (and player or agent) where it first does.
    SparseLQGError
        When the costs and the kept trajectories do not fit in memory, saying how
        much they need.

    Notes
    -----
    Per step a rollout draws :math:`p + r_W` standard normals (:math:`p = \\sum_i
    p_i`, :math:`r_W` the largest rank of :math:`W_t`), mapped through Cholesky
    factors of :math:`V^i_t` and an eigen-based square root of :math:`W_t`; the
    factors are computed once. A rank-deficient ``prior_cov`` or ``W`` is fine.
    """
    play = _validate(game, strategy, observations, design, x0_mean, prior_cov)
    n_rollouts = _check_count("n_rollouts", n_rollouts)
    if chunk_size is None:
        chunk_size = DEFAULT_CHUNK_SIZE
    chunk_size = _check_count("chunk_size", chunk_size)
    chunk_size = -(-chunk_size // STREAM_BLOCK) * STREAM_BLOCK
    keep = _check_keep(keep)
    root = _root_entropy(seed)
    _check_constants(play.c)
    maps = _step_maps(play)
    n, N = play.n, play.N
    cost, out = _allocate_results(play, n_rollouts, keep)

    # the per-step products are (rollouts × n) by (n × n): for small games BLAS
    # threads cost more than they give (as in the design, decision 10)
    small = n * N <= SINGLE_THREAD_SIZE
    with single_blas_thread() if small else contextlib.nullcontext():
        try:
            # one BLAS thread each: the chunks in the process's threads
            _play_chunks(play, maps, root, n_rollouts, chunk_size, keep, cost, out, small)
        except MemoryError:
            rows = min(chunk_size, n_rollouts)
            raise SparseLQGError(
                f"simulate ran out of memory playing {rows} rollouts at once: pass a "
                f"smaller chunk_size (now {chunk_size})") from None
    return Rollouts(cost=cost, **out)


def _check_constants(c: np.ndarray) -> None:
    """Every player's cost constants must sum (over the steps) to a finite number."""
    with np.errstate(over="ignore"):              # an overflow is raised below
        running = np.cumsum(c, axis=1)
    first = first_non_finite(running, axes=2)
    if first is not None:
        i, t = first
        raise NotFiniteError(f"simulate: the cost constants c of player {i} summed up to "
                             f"t={t} overflow (exceed the largest float)")


def _byte_size(count: float) -> str:
    """A number of bytes for people: ``"1.2 TB"``."""
    for unit in ("bytes", "kB", "MB", "GB", "TB", "PB"):
        if count < 1000 or unit == "PB":
            return f"{count:.0f} {unit}" if unit == "bytes" else f"{count:.1f} {unit}"
        count /= 1000
    raise AssertionError("unreachable")


def _allocate_results(play: _Play, n_rollouts: int, keep: tuple[str, ...]):
    """The (R, N) costs and the kept trajectories, or an error saying how much memory
    they need when that cannot be had."""
    T, n, m, N = play.T, play.n, play.m, play.N
    shapes = {"x": [(n_rollouts, T + 1, n)], "x_hat": [(n_rollouts, T + 1, N, n)],
              "u": [(n_rollouts, T, m)],
              "y": [(n_rollouts, T + 1, C.shape[1]) for C in play.C]}
    wanted = [("cost", [(n_rollouts, N)])] + [(key, shapes[key]) for key in KEEPABLE
                                              if key in keep]
    needed = 8 * sum(float(np.prod(shape, dtype=float)) for _, group in wanted
                     for shape in group)
    # more than the machine's memory may still be allocated (lazily), and fail when filled
    arrays = _allocated(wanted) if needed <= physical_memory() else None
    if arrays is None:
        kept = ", ".join(key for key, _ in wanted[1:]) or "no trajectories"
        raise SparseLQGError(
            f"simulate needs {_byte_size(needed)} of memory for the costs and the kept "
            f"trajectories ({kept}) of {n_rollouts} rollouts over {T + 1} steps, more "
            "than can be allocated: keep fewer trajectories (keep=()) or play fewer "
            "rollouts")
    cost = arrays.pop("cost")[0]
    out = {key: group if key == "y" else group[0] for key, group in arrays.items()}
    return cost, out


def _allocated(wanted: list) -> dict | None:
    """``{name: [np.empty(shape), ...]}`` for ``wanted``, or None when that cannot be
    had (a MemoryError, or a ValueError for more than an address space holds)."""
    try:
        return {key: [np.empty(shape) for shape in group] for key, group in wanted}
    except (MemoryError, ValueError):
        return None


def _streams(root, blocks: range) -> list:
    """The random streams of the given blocks of rollouts (see :data:`STREAM_BLOCK`)."""
    return [np.random.Generator(np.random.PCG64(np.random.SeedSequence(root, spawn_key=(b,))))
            for b in blocks]


def _play_chunks(play, maps, root, n_rollouts, chunk_size, keep, cost, out, in_threads):
    """Every chunk of rollouts, each from its own streams, into ``cost`` and ``out``;
    with ``in_threads``, a chunk in each of the process's threads
    (:func:`sparselqg._parallel.run_in_turn`), each taking the next chunk left.
    The numbers are those of playing them in order (each chunk's draws are its own
    streams'), and so is the error: that of the first failing chunk, no chunk after
    it begun.

    A chunk whose costs or kept trajectories are not all finite is played again
    from the same streams with every step checked, which names the quantity and
    the step where the overflow first appears.
    """
    def chunk(start):
        # numpy's error state is per thread: the overflow is raised below
        with np.errstate(over="ignore", invalid="ignore"):
            _play_chunk(play, maps, root, start, min(start + chunk_size, n_rollouts), keep,
                        cost, out)

    run_in_turn([functools.partial(chunk, start) for start in range(0, n_rollouts, chunk_size)],
                threads() if in_threads else 1)


def _play_chunk(play, maps, root, start, stop, keep, cost, out):
    """Rollouts ``start`` to ``stop - 1`` (see :func:`_play_chunks`)."""
    blocks = range(start // STREAM_BLOCK, -(-stop // STREAM_BLOCK))
    block_rows = [min(stop, (b + 1) * STREAM_BLOCK) - b * STREAM_BLOCK for b in blocks]
    store = {key: out[key][start:stop].swapaxes(0, 1) for key in keep if key != "y"}
    if "x_hat" in store:                                   # (T+1, N, rows, n)
        store["x_hat"] = out["x_hat"][start:stop].transpose(1, 2, 0, 3)
    if "y" in keep:
        store["y"] = [y[start:stop].swapaxes(0, 1) for y in out["y"]]
    cost[start:stop] = _simulate_chunk(play, maps, _streams(root, blocks), block_rows,
                                       store)
    kept = [store[key] for key in store if key != "y"] + store.get("y", [])
    if not all(np.isfinite(a).all() for a in (cost[start:stop], *kept)):
        _simulate_chunk(play, maps, _streams(root, blocks), block_rows, store, watch=start)
        raise NotFiniteError(f"simulate: the results of rollouts {start} to {stop - 1} "
                             "are not finite")


# ------------------------------------------------------------------------- exact moments


def _joint_moments(play: _Play):
    """Yield, for t = 0..T, the mean of :math:`x_t` and the covariance of
    :math:`z_t = (x_t, e^1_t, \\dots, e^N_t)` after the measurement update at t.

    The errors :math:`e^i = x - \\hat x^i` have mean zero. With
    :math:`F_t = A_t - B_t\\Gamma_t` and :math:`G^j_t = B_t E^j \\Gamma_t`,

    .. math::

        x_{t+1} &= F_t x_t + \\textstyle\\sum_j G^j_t e^j_t - B_t\\alpha_t + d_t + w_t
        \\quad\\text{(eq. x_update)},\\\\
        e^{i-}_{t+1} &= F_t e^i_t + \\textstyle\\sum_j G^j_t e^j_t + w_t
        \\quad\\text{(eq. ind_err_prior_update)},\\\\
        e^i_{t+1} &= (I - K^i_{t+1} C^i_{t+1}) e^{i-}_{t+1} - K^i_{t+1} v^i_{t+1}
        \\quad\\text{(eq. ind_err_post_update)},

    the same :math:`w_t` entering every row (convention 1), and initially
    :math:`x_0 - \\bar x = e^{i-}_0` for every i, so the prior covariance of
    :math:`z_0` is :math:`(1 1^\\top) \\otimes \\Sigma^-_x` (convention 2).
    """
    T, n, N = play.T, play.n, play.N
    blocks = N + 1
    ones = np.ones((blocks, blocks))
    mean = play.x0_mean.copy()
    cov = np.kron(ones, play.prior_cov)
    update = np.zeros((T + 1, blocks * n, blocks * n))
    update[:, :n, :n] = np.eye(n)
    noise_cov = np.zeros((T + 1, blocks * n, blocks * n))
    for i in range(N):
        zi = slice((i + 1) * n, (i + 2) * n)
        update[:, zi, zi] = np.eye(n) - play.K[i] @ play.C[i]
        noise_cov[:, zi, zi] = play.K[i] @ play.V[i] @ np.swapaxes(play.K[i], -1, -2)
    for t in range(T + 1):
        cov = update[t] @ cov @ update[t].T + noise_cov[t]    # Joseph form, blockwise
        cov = symmetric_part(cov)
        yield mean, cov
        if t == T:
            return
        F = play.A[t] - play.B[t] @ play.Gamma[t]
        transition = np.zeros((blocks * n, blocks * n))
        for j, cj in enumerate(play.control_slices):
            coupling = play.B[t][:, cj] @ play.Gamma[t][cj]            # B E^j Γ
            transition[:, (j + 1) * n:(j + 2) * n] = np.tile(coupling, (blocks, 1))
        for b in range(blocks):
            transition[b * n:(b + 1) * n, b * n:(b + 1) * n] += F
        cov = transition @ cov @ transition.T + np.kron(ones, play.W[t])
        # the drift is deterministic and known to every agent: it moves the mean
        # only, and the estimation errors not at all
        mean = F @ mean - play.B[t] @ play.alpha[t] + play.d[t]


def _joint_moments_structured(play: _Play):
    """:func:`_joint_moments` through the block formulas of
    :mod:`sparselqg.covariance`, :math:`O(T n^3 (N+1)^2)` instead of
    :math:`O(T n^3 (N+1)^3)`: z's transition is :math:`I_{N+1}\\otimes F_t +
    1_{N+1}\\otimes[0, G^1_t, \\dots, G^N_t]`, the stacked prediction's form with a
    first block (the state) that no player's control reads, and its update is
    the Joseph update of N + 1 agents of which the first measures nothing. The
    same moments as the dense recursion, to round-off."""
    T, n = play.T, play.n
    # block 0 is x: no control columns of its own (G^0 = 0) and no sensors (K = 0)
    slices = [slice(0, 0)] + list(play.control_slices)
    nothing = (np.zeros((n, 1)), np.zeros((1, n)), np.eye(1))
    mean = play.x0_mean.copy()
    cov = covariance.initial_stacked_prior(play.prior_cov, len(slices))
    for t in range(T + 1):
        cov = covariance.update_structured(
            cov, [nothing[0]] + [K[t] for K in play.K], [nothing[1]] + [C[t] for C in play.C],
            [nothing[2]] + [V[t] for V in play.V])
        yield mean, cov
        if t == T:
            return
        cov = covariance.predict_structured(cov, play.A[t], play.B[t], play.Gamma[t],
                                            play.W[t], slices)
        mean = (play.A[t] - play.B[t] @ play.Gamma[t]) @ mean - play.B[t] @ play.alpha[t] \
            + play.d[t]


def _control_moments_structured(play: _Play, t: int, cov: np.ndarray):
    """(Cov(u_t), Cov(x_t, u_t)) from z's covariance, with the control map of
    :func:`_control_map` applied block by block (each player's rows read its own
    error block only): :math:`O(m n^2 (N+1)^2)` instead of the dense map's products
    over all of z."""
    n, Gamma = play.n, play.Gamma[t]
    z_u = -cov[:, :n] @ Gamma.T                            # Cov(z, u) = Σ_z Lᵀ
    for j, cj in enumerate(play.control_slices):
        z_u[:, cj] += cov[:, (j + 1) * n:(j + 2) * n] @ Gamma[cj].T
    cov_u = -Gamma @ z_u[:n]
    for j, cj in enumerate(play.control_slices):
        cov_u[cj] += Gamma[cj] @ z_u[(j + 1) * n:(j + 2) * n]
    return cov_u, z_u[:n]


def _control_map(play: _Play, t: int) -> np.ndarray:
    """:math:`L` with :math:`u_t = L z_t - \\alpha_t`, i.e.
    :math:`[-\\Gamma_t, E^1\\Gamma_t, \\dots, E^N\\Gamma_t]` (eq. actual_control)."""
    n, m, N = play.n, play.m, play.N
    L = np.zeros((m, (N + 1) * n))
    L[:, :n] = -play.Gamma[t]
    for j, cj in enumerate(play.control_slices):
        L[cj, (j + 1) * n:(j + 2) * n] = play.Gamma[t][cj]
    return L


def expected_cost(game: LQGame | Problem, strategy: NashStrategy,
                  observations: Observations | None = None, design=None, x0_mean=None,
                  prior_cov=None, *, per_step: bool = False,
                  propagation: str = "auto") -> np.ndarray:
    """Each player's exact expected cost of the play that :func:`simulate` samples.

    From the mean :math:`\\mu_t` of :math:`x_t` and the covariance of
    :math:`z_t = (x_t, e^1_t, \\dots, e^N_t)` (see the propagation below), with
    :math:`u_t = -\\Gamma_t x_t - \\alpha_t + \\sum_j E^j\\Gamma_t e^j_t`
    (eq. actual_control), so :math:`\\mathbb E u_t = -\\Gamma_t\\mu_t - \\alpha_t`,

    .. math::

        \\mathbb E[x^\\top Q x] = \\operatorname{tr}(Q\\,\\Sigma_{xx}) + \\mu^\\top Q \\mu,
        \\qquad
        \\mathbb E[u^\\top R u] = \\operatorname{tr}(R\\, L \\Sigma_z L^\\top)
        + \\bar u^\\top R \\bar u,
        \\qquad
        \\mathbb E[x^\\top S u] = \\operatorname{tr}(S^\\top \\Sigma_{xz} L^\\top)
        + \\mu^\\top S \\bar u,

    summed over t in the game's cost convention. No sampling: exact up to round-off.

    Parameters
    ----------
    game, strategy, observations, design, x0_mean, prior_cov
        As for :func:`simulate` (a Problem in place of the game gives
        ``observations``, ``x0_mean`` and ``prior_cov``).
    per_step : bool
        Return the ``(N, T+1)`` expected cost of every step (stage costs with
        their constants, the terminal cost last) instead of the ``(N,)`` total.
    propagation : {"auto", "dense", "structured"}
        The formulas of the moments' covariance, as for
        :func:`~sparselqg.design.design_estimator`: ``"dense"`` the stacked
        matrices, ``"structured"`` the block formulas, ``"auto"`` dense up to
        (N+1)n = 128 (``covariance.DENSE_SIZE``), structured above. The same
        numbers to round-off.

    Returns
    -------
    (N,) or (N, T+1) ndarray

    Raises
    ------
    NotFiniteError
        When a moment or a cost overflows, naming it, the player and the step.

    Notes
    -----
    The covariance has :math:`(N+1)n` rows: the dense formulas cost
    :math:`O(T (N+1)^3 n^3)`, instant for a few players; the structured ones
    :math:`O(T (N+1)^2 n^3)`, the cost of the swarm's design.
    """
    if not isinstance(per_step, bool | np.bool_):
        raise SparseLQGError(f"per_step must be True or False, got {per_step!r}")
    if propagation not in covariance.FORMULAS:
        raise SparseLQGError(
            f"propagation must be one of {sorted(covariance.FORMULAS)}, got {propagation!r}")
    play = _validate(game, strategy, observations, design, x0_mean, prior_cov,
                     who="expected_cost")
    if propagation == "auto":
        propagation = ("dense" if (play.N + 1) * play.n <= covariance.DENSE_SIZE
                       else "structured")
    # every step is checked (_check_moments), so an overflow is an error, not a warning
    with np.errstate(over="ignore", invalid="ignore"):
        costs = _expected_step_costs(play, propagation == "structured")
    total = costs.sum(axis=1)
    _check_moments("the sum over the steps of the expected cost", None, total, "player")
    return costs if per_step else total


def _check_moments(name: str, t: int | None, values: np.ndarray,
                   per: str | None = None) -> None:
    """Raise :class:`NotFiniteError` if ``values`` (one per ``per`` on axis 0) of step
    t (None: of no one step) overflowed."""
    first = first_non_finite(values)
    if first is not None:
        who = f" of {per} {first[0]}" if per else ""
        when = "" if t is None else f" at t={t}"
        raise NotFiniteError(
            f"expected_cost: {name}{who} overflows{when}: the play's numbers exceed the "
            "largest float; the game is unbounded over this horizon or its scales "
            "(x0_mean, prior_cov, W, V, costs) are too large")


def _expected_step_costs(play: _Play, structured: bool) -> np.ndarray:
    """The (N, T+1) expected cost of every step (see :func:`expected_cost`), checked."""
    T, n, N = play.T, play.n, play.N
    costs = np.empty((N, T + 1))
    moments = _joint_moments_structured(play) if structured else _joint_moments(play)
    for t, (mean, cov) in enumerate(moments):
        _check_moments("the mean of the state", t, mean)
        _check_moments("the covariance of the state and the estimation errors", t, cov)
        cov_x = cov[:n, :n]
        costs[:, t] = (0.5 * (np.einsum("iab,ba->i", play.Q[:, t], cov_x)
                              + np.einsum("a,iab,b->i", mean, play.Q[:, t], mean))
                       + play.q[:, t] @ mean + play.c[:, t])
        if t == T:
            break
        if structured:
            cov_u, cov_xu = _control_moments_structured(play, t, cov)
        else:
            L = _control_map(play, t)
            cov_u = L @ cov @ L.T
            cov_xu = cov[:n] @ L.T
        mean_u = -play.Gamma[t] @ mean - play.alpha[t]
        costs[:, t] += (0.5 * (np.einsum("iab,ba->i", play.R[:, t], cov_u)
                               + np.einsum("a,iab,b->i", mean_u, play.R[:, t], mean_u))
                        + play.r[:, t] @ mean_u
                        + np.einsum("iab,ab->i", play.S[:, t], cov_xu)         # E[x^T S u]
                        + np.einsum("a,iab,b->i", mean, play.S[:, t], mean_u))
        _check_moments("the expected cost", t, costs[:, t], "player")
    _check_moments("the expected cost (with the terminal cost)", T, costs[:, T], "player")
    return costs
