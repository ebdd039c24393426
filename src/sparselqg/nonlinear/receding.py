"""Receding horizon: re-solve from the current state, warm-started, play the first step."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import SparseLQGError
from ._arguments import check_count, check_start
from .game import NonlinearGame
from .ilq import ILQResult, solve_ilq_game

__all__ = ["RecedingHorizonResult", "receding_horizon", "shifted_controls"]


@dataclass(frozen=True)
class RecedingHorizonResult:
    """The closed loop of :func:`receding_horizon`.

    Attributes
    ----------
    x : (steps+1, n) ndarray
        The states played.
    u : (steps, m) ndarray
        The controls played (each solve's strategy at the state it started from).
    solves : tuple of ILQResult
        Every solve, in order (the first cold, the others warm-started).
    seconds : (steps,) ndarray
        The wall-clock time of each solve.
    """

    x: np.ndarray
    u: np.ndarray
    solves: tuple
    seconds: np.ndarray

    @property
    def iterations(self) -> np.ndarray:
        return np.array([s.iterations for s in self.solves])

    @property
    def converged(self) -> bool:
        """Whether every solve converged."""
        return all(s.converged for s in self.solves)


def shifted_controls(result: ILQResult) -> np.ndarray:
    """The warm start of the next solve: the nominal controls one step on, the last
    one repeated."""
    return np.vstack([result.u[1:], result.u[-1:]])


def receding_horizon(game: NonlinearGame, x0: ArrayLike, steps: int, *, start: int = 0,
                     **solve_options: Any) -> RecedingHorizonResult:
    """Play ``steps`` steps: at step k, solve from the current state (the dynamics
    and costs at step indices ``start + k ...``), warm-started from the previous
    solution shifted by one step, apply the first control, advance by the game's
    own dynamics. ``solve_options`` go to :func:`solve_ilq_game` (not
    ``initial_controls`` after the first solve, nor ``start``)."""
    if not isinstance(game, NonlinearGame):
        raise SparseLQGError(f"receding_horizon needs a NonlinearGame, got {type(game).__name__}")
    steps = check_count("receding_horizon", "steps", steps)
    start = check_start("receding_horizon", start, steps + game.horizon)
    first_controls = solve_options.pop("initial_controls", None)
    x = game.check_point(x0, start=start)
    states, controls, solves, seconds = [x], [], [], []
    warm = first_controls
    for k in range(steps):
        began = time.perf_counter()
        result = solve_ilq_game(game, x, initial_controls=warm, start=start + k, **solve_options)
        seconds.append(time.perf_counter() - began)
        u = result.control(0, x)
        x = np.asarray(game.kernels.step(x, u, start + k))
        states.append(x)
        controls.append(u)
        solves.append(result)
        warm = shifted_controls(result)
    return RecedingHorizonResult(np.array(states), np.array(controls), tuple(solves),
                                 np.array(seconds))
