"""The play's inputs, validated once: what :func:`~sparselqg.simulate` and
:func:`~sparselqg.expected_cost` (and the nonlinear design's exact moments) read.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_finite, check_matrix_covariance, check_shape
from ..design.result import check_made_for
from ..errors import DimensionError, SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy, check_strategy
from ..observation import Observations
from ..problem import Problem, unpack

__all__ = ["Play", "validate_play", "check_count"]


@dataclass(frozen=True)
class Play:
    """Validated inputs, time-first, shared by :func:`~sparselqg.simulate` and
    :func:`~sparselqg.expected_cost`."""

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
    C: list[np.ndarray]      # N x (T+1, p_i, n)
    V: list[np.ndarray]      # N x (T+1, p_i, p_i)
    K: list[np.ndarray]      # N x (T+1, n, p_i)
    x0_mean: np.ndarray      # (n,)
    prior_cov: np.ndarray    # (n, n)
    control_slices: list[slice]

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


def validate_play(game: LQGame | Problem, strategy: NashStrategy,
                  observations: Observations | None, design: Any, x0_mean: ArrayLike | None,
                  prior_cov: ArrayLike | None, *, who: str = "simulate") -> Play:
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
    return Play(game.A, game.B, game.d, game.W, game.Q, game.q, game.R, game.S, game.r, game.c,
                Gamma, alpha, list(observations.C), list(observations.V), K,
                x0_mean, prior_cov, list(game.control_slices))


def _design_gains(design: Any, who: str) -> Any:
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


def check_count(name: str, value: Any) -> int:
    """``value`` as a positive int, or an error naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise SparseLQGError(f"{name} must be a positive integer, got {value!r}")
    return int(value)

