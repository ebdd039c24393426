"""Iterative LQ games (Fridovich-Keil et al., ICRA 2020) on the package's own Nash solver.

Each iteration linearises the dynamics and quadraticises every player's cost
about the current nominal trajectory (x̄, ū), which gives an LQ game in the
deviations δx = x - x̄, δu = u - ū with cross weights S and a drift (zero on a
rolled-out nominal); the package's one Nash recursion (that of
:func:`sparselqg.solve_feedback_nash`, by its JAX twin inside the loop) solves it,
giving δu_t = -Γ_t δx_t - α_t. The new nominal
plays u_t = ū_t - Γ_t(x_t - x̄_t) - ε α_t from x0, with the step ε halved until
the trajectory is finite and stays within the trust region (ε starts at 1, or
lower after a cycle of steps: :func:`_first_step`). The iteration stops
when the largest feedforward ``|α|`` is at most the tolerance: then (x̄, ū) is a
fixed point, where every player's first-order condition holds with the others
on their feedback strategies (docs/nonlinear.md).

Each player's Hessians carry the dynamics' second-order term
:math:`\\sum_k λ^i_{t+1,k} ∇^2 f_k` (as differential dynamic programming does), with
λ^i the player's costate along the nominal under the feedback that rolled it out
(:attr:`Kernels.second_order`, one compiled call with the quadraticisation; the
first iteration, with no feedback yet, goes without): without it the iteration is a
Gauss-Newton one and converges only linearly where the costates are large
(iLQGames.jl's example: ``max|α|`` falls ~2 % per iteration); with it the last
iterations converge quadratically.

Where a player's quadraticised problem is not convex enough for the Nash
recursion (its second-order condition fails, or its own control Hessian is not
positive definite), the smallest damping μ of :data:`DAMPINGS` that makes it
solvable, searched from one level below the last iteration's, is added to each
player's own control block (Levenberg-Marquardt); if none does, the stage
Hessians are projected onto the positive semidefinite cone and
``regularization``·I is added instead: then every P is positive semidefinite and
every :math:`R^i_{ii} + B_i^\\top P^i B_i \\succ 0`. Each iteration records whether
it was regularised; the result says whether the last one was. The proximal damping
μ adds μ·I to every player's state and own control Hessians (as ilqgames' state and
control regularisation). By default it is chosen per iteration from the step's
success (:func:`_next_damping`, Levenberg-Marquardt style: raised after a failed
step, lowered after a successful one, off near the answer) and the solve converges
only undamped, so that the result's Γ and α are the undamped LQ game's (the
intersection at T = 100 from zero controls needs it). A ``damping`` the user gives
is held in every iteration: its fixed point is the damped LQ games', which moves
a feedback equilibrium (``ILQResult.undamped_residual`` says how far;
docs/nonlinear.md).
Each iteration is one compiled call on raw arrays (:attr:`Kernels.iterate`: the
approximation, the LQ game's strategy by the Nash recursion's JAX twin
:mod:`~sparselqg.nonlinear.nash_jax`, the line search's rollouts at once); the
validated LQ game of the result and its strategy are built once, about the final
nominal (:func:`linearized_game`, ``solve_feedback_nash(..., engine="auto")``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_float_array
from ..errors import NotPositiveDefiniteError, SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy, solve_feedback_nash
from ._arguments import check_flag, check_start
from .game import Approximation, Kernels, NonlinearGame
from .ilq_options import ILQOptions, checked_options

__all__ = ["ILQResult", "ILQOptions", "Iteration", "solve_ilq_game", "linearized_game"]

#: The damping tried on each player's own control Hessian, in order, before projecting.
DAMPINGS = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)

#: The automatic proximal damping (:func:`_next_damping`): its level after a first failed
#: step (ilqgames' state regularisation), its factors up and down, its largest level, the
#: max|α| at a level up to the first below which it is switched off, the growth of max|α|
#: at one level that fails a step (a smaller one is the line search's to answer: at a
#: large μ, max|α| is small and drifts), the level below which it is switched off, and
#: the max|α| above which that level is held instead.
DAMPING_FIRST, DAMPING_UP, DAMPING_DOWN, DAMPING_LARGEST, DAMPING_OFF, DAMPING_RISE = (
    1.0, 2.0, 0.5, 1e4, 1e-2, 1.5)
DAMPING_FLOOR = 0.1
DAMPING_HELD = 1.0

#: The line search's step sizes rolled out at once, in each of two ladders of halvings
#: (:func:`_line_search`; more halvings, rarely needed, one rollout each).
PARALLEL_STEPS = 8



@dataclass(frozen=True)
class Iteration:
    """One iteration: the nominal's costs, the LQ step's largest feedforward, the
    step size taken (0 on the last, converged, iteration, and where a damped fixed
    point hands over to the undamped polish), whether the LQ game was regularised,
    the seconds it took and the proximal damping μ of its LQ game."""

    costs: NDArray[np.float64]
    feedforward: float
    step: float
    regularized: bool
    seconds: float
    damping: float = 0.0


@dataclass(frozen=True)
class ILQResult:
    """The answer of :func:`solve_ilq_game`.

    Attributes
    ----------
    x : (T+1, n) ndarray
        The nominal state trajectory x̄.
    u : (T, m) ndarray
        The nominal controls ū.
    Gamma, alpha : (T, m, n), (T, m) ndarray
        The affine feedback strategy about the nominal,
        ``u_t = ū_t - Γ_t (x_t - x̄_t) - α_t`` (:meth:`control`); at convergence
        ``|α|`` is at most the tolerance.
    lq_game : LQGame
        The linearised LQ game (deviation coordinates) about the final nominal.
    lq_strategy : NashStrategy
        Its feedback Nash strategy (the Γ, α above).
    costs : (N,) ndarray
        Each player's cost of the nominal trajectory.
    history : tuple of Iteration
    converged : bool
    reason : str
        Why it stopped (``"converged"`` or what went wrong).
    regularized : bool
        Whether the final LQ game was regularised (its Hessians changed).
    tolerance : float
    start : int
        The step index of x0 (the costs and dynamics saw ``start + t``).
    certificate : Certificate or None
        :func:`sparselqg.nonlinear.certificate.certify`'s answer, when asked.
    damping : float
        The proximal damping μ of the final LQ game (0 when the automatic schedule
        converged: Γ and α are then the undamped LQ game's).
    undamped_residual : float
        max|α| of the undamped LQ game about the final nominal: at most the tolerance
        where the nominal is an undamped fixed point; larger where a damping the user
        set moved the equilibrium (docs/nonlinear.md).
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    Gamma: NDArray[np.float64]
    alpha: NDArray[np.float64]
    lq_game: LQGame
    lq_strategy: NashStrategy
    costs: NDArray[np.float64]
    history: tuple
    converged: bool
    reason: str
    regularized: bool
    tolerance: float
    start: int = 0
    certificate: object = field(default=None, compare=False)
    damping: float = 0.0
    undamped_residual: float = float("nan")

    @property
    def iterations(self) -> int:
        """The number of LQ games solved."""
        return len(self.history)

    def control(self, t: int, x: ArrayLike) -> NDArray[np.float64]:
        """The strategy's joint control at step t and state x."""
        return self.u[t] - self.Gamma[t] @ (np.asarray(x, dtype=float) - self.x[t]) - self.alpha[t]

    def absolute_strategy(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Γ, α)`` of the same strategy written ``u_t = -Γ_t x_t - α_t``, as
        :class:`~sparselqg.NashStrategy` writes one."""
        offset = self.alpha - self.u - np.einsum("tmn,tn->tm", self.Gamma, self.x[:-1])
        return self.Gamma, offset


def _psd_part(H: np.ndarray) -> np.ndarray:
    """The nearest positive semidefinite matrices (eigenvalues clipped at 0)."""
    w, V = np.linalg.eigh(0.5 * (H + np.swapaxes(H, -1, -2)))
    return (V * np.maximum(w, 0.0)[..., None, :]) @ np.swapaxes(V, -1, -2)


def linearized_game(game: NonlinearGame, approximation: Approximation, *,
                    curvature: ArrayLike | None = None, convexify: bool = False,
                    regularization: float = 0.0, damping: float = 0.0) -> LQGame:
    """The LQ game in deviation coordinates from :attr:`Kernels.approximate`'s output.

    Stage cost :math:`\\ell^i(\\bar x + δx, \\bar u + δu) ≈ \\bar\\ell^i + g_x^\\top δx +
    g_u^\\top δu + \\tfrac12 [δx; δu]^\\top H [δx; δu]` gives Q = H_xx, S = H_xu,
    R = H_uu, q = g_x, r = g_u and c = ℓ̄ in LQGame's convention; the drift is
    f(x̄_t, ū_t) - x̄_{t+1}. ``curvature`` (N, T, n+m, n+m), the dynamics' second-order
    term of :attr:`Kernels.second_order`, is added to each H; ``convexify`` projects each H
    onto the positive semidefinite cone; ``regularization``·I is added to each player's
    own control block; ``damping``·I to each player's state Hessians (every step, the
    terminal one too) and own control block (ilqgames' state and control
    regularisation).
    """
    a = Approximation(*(np.asarray(array, dtype=float) for array in approximation))
    H, g, HT, n = a.H, a.g, a.HT, game.n_states
    if curvature is not None:
        H = H + np.asarray(curvature, dtype=float)
    H = _psd_part(H) if convexify else 0.5 * (H + np.swapaxes(H, -1, -2))
    HT = _psd_part(HT) if convexify else 0.5 * (HT + np.swapaxes(HT, -1, -2))
    R = H[:, :, n:, n:].copy()
    for i, ui in enumerate(game.control_slices):
        R[i][:, ui, ui] += (regularization + damping) * np.eye(ui.stop - ui.start)
    Q = np.concatenate([H[:, :, :n, :n], HT[:, None]], axis=1)
    if damping:
        Q = Q + damping * np.eye(n)
    q = np.concatenate([g[:, :, :n], a.gT[:, None]], axis=1)
    return LQGame(a.A, a.B, Q, q, R, g[:, :, n:], game.W, state_dims=game.state_dims,
                  control_dims=game.control_dims, c=np.concatenate([a.c, a.cT[:, None]], axis=1),
                  S=H[:, :, :n, n:], drift=a.drift)


def _solve_subproblem(game: NonlinearGame, approximation: Approximation,
                      curvature: ArrayLike | None, regularization: float, damping: float,
                      first: int) -> tuple[LQGame, NashStrategy, int]:
    """The LQ game, its Nash strategy and the index in :data:`DAMPINGS` of the damping
    that made it solvable (``len(DAMPINGS)``: projected), trying from index ``first``:
    regularised only where the plain one fails."""
    for level in range(first, len(DAMPINGS)):
        try:
            lq = linearized_game(game, approximation, curvature=curvature,
                                 regularization=DAMPINGS[level], damping=damping)
            return lq, solve_feedback_nash(lq, engine="auto"), level
        except NotPositiveDefiniteError:
            pass
    lq = linearized_game(game, approximation, curvature=curvature, convexify=True,
                         regularization=regularization, damping=damping)
    return lq, solve_feedback_nash(lq, engine="auto"), len(DAMPINGS)


def _solve_iteration(kernels: Kernels, trajectory: tuple, gains: NDArray[np.float64] | None,
                     second: bool, damping: float, regularization: float, first: int,
                     steps: NDArray[np.float64], trust_region: float
                     ) -> tuple[tuple[Any, ...] | Approximation, int]:
    """One compiled iteration (:attr:`Kernels.iterate`) whose LQ game is solvable: with
    the smallest control-block damping of :data:`DAMPINGS` from index ``first`` that
    settles the Nash recursion, else projected onto the PSD cone with
    ``regularization`` (as :func:`_solve_subproblem`). ``((Γ, α, costs, xs, us,
    within, approximation), level)``, the arrays the host reads as NumPy arrays; where
    even the projected game is not settled, ``(approximation, len(DAMPINGS))``, for the
    package's Nash recursion to name what failed."""
    x0, xs, us, times = trajectory
    T, m, n = us.shape[0], us.shape[1], xs.shape[1]
    feedback = np.zeros((T, m, n)) if gains is None else gains
    levels = np.array([*DAMPINGS, regularization])
    outcome = kernels.iterate(x0, xs, us, times, feedback, np.bool_(second),
                              np.float64(damping), levels, np.int64(first), steps,
                              np.float64(trust_region))
    if not outcome.settled:
        return outcome.approximation, len(DAMPINGS)
    host = (np.asarray(array) for array in (outcome.Gamma, outcome.alpha, outcome.costs,
                                            outcome.xs, outcome.us, outcome.within))
    return (*host, outcome.approximation), int(outcome.level)


def _line_search(kernels: Kernels, trajectory: tuple, Gamma: NDArray[np.float64],
                 alpha: NDArray[np.float64], parallel: tuple[NDArray[Any], ...], first: int,
                 max_halvings: int, trust_region: float
                 ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """``(step, xs, us)``: the longest step of the halvings from ``steps[first]`` whose
    rollout stays finite and within the trust region, read off the parallel rollouts,
    then, past them, one rollout a halving (at most ``max_halvings``); step 0 where
    none does."""
    steps, new_xs, new_us, within = parallel
    x0, xs, us, times = trajectory
    ladder_end = PARALLEL_STEPS * (1 + first // PARALLEL_STEPS)
    for k in range(first, min(ladder_end, first + max_halvings + 1)):
        if within[k]:
            return float(steps[k]), new_xs[k], new_us[k]
    step = float(steps[ladder_end - 1])
    for _ in range(max_halvings + 1 - (ladder_end - first)):
        step *= 0.5
        new_x, new_u = (np.asarray(a) for a in kernels.rollout(x0, xs, us, Gamma, alpha,
                                                               step, times))
        if np.isfinite(new_x).all() and np.max(np.abs(new_x - xs)) <= trust_region:
            return step, new_x, new_u
    return 0.0, xs, us


def _first_step(scale: float, feedforwards: list) -> float:
    """The line search's first step: halved where max|α| rises right after a fall (the
    start of a period-two cycle of full steps, where a non-convex cost flips the
    nominal between two sides: the intersection's car passing the pedestrian), grown
    by a quarter, up to 1, after each fall."""
    if len(feedforwards) >= 3 and feedforwards[-3] > feedforwards[-2] < feedforwards[-1]:
        return 0.5 * scale
    if len(feedforwards) >= 2 and feedforwards[-1] < feedforwards[-2]:
        return min(1.0, 1.25 * scale)
    return scale


def _initial_controls(game: NonlinearGame, initial_controls: ArrayLike | None) -> np.ndarray:
    T, m = game.horizon, game.n_controls
    if initial_controls is None:
        return np.zeros((T, m))
    us = as_float_array("solve_ilq_game: initial_controls", initial_controls)
    if us.shape != (T, m):
        raise SparseLQGError(f"initial_controls has shape {us.shape}, expected {(T, m)}")
    if not np.isfinite(us).all():
        raise SparseLQGError("initial_controls holds NaN or infinity")
    return us


def _next_damping(damping: float, success: bool, feedforward: float) -> float:
    """The automatic schedule's next proximal damping μ (Levenberg-Marquardt): after a
    failed step (its LQ game could be solved only projected onto the PSD cone, or,
    damped, max|α| grew by more than :data:`DAMPING_RISE` times at the same μ) raised
    to at least :data:`DAMPING_FIRST`, × :data:`DAMPING_UP`; after a successful one
    lowered × :data:`DAMPING_DOWN`, switched off below :data:`DAMPING_FLOOR` (held there
    while max|α| exceeds :data:`DAMPING_HELD`), or from
    :data:`DAMPING_FIRST` down once max|α| is at most :data:`DAMPING_OFF` (the undamped
    polish, whose last iterations converge quadratically, where μ = 1 converges
    linearly). A shortened line search is no failure: the trust region answers it."""
    if not success:
        return min(max(DAMPING_FIRST, DAMPING_UP * damping), DAMPING_LARGEST)
    if damping <= DAMPING_FIRST and feedforward <= DAMPING_OFF:
        return 0.0
    lowered = DAMPING_DOWN * damping
    if lowered >= DAMPING_FLOOR:
        return lowered
    # far from the answer an undamped iteration can cycle (the intersection counted as
    # ilqgames counts it, 100 states: max|α| 3 → 1.3 → 13 every few iterations), so the
    # floor is held until max|α| is at most DAMPING_HELD
    return DAMPING_FLOOR if damping > 0.0 and feedforward > DAMPING_HELD else 0.0


@dataclass(frozen=True)
class _Solved:
    """A nominal whose LQ game was solved: its costs and what builds its validated LQ
    game for the result (the compiled iteration's approximation, the dynamics'
    second-order term included where it was used)."""

    xs: NDArray[np.float64]
    us: NDArray[np.float64]
    costs: NDArray[np.float64]
    approximation: Approximation
    damping: float
    level: int


def _ladders(scale: float) -> NDArray[np.float64]:
    """The line search's step sizes rolled out at once: :func:`_first_step`'s answer
    once this max|α| is known is on one of two ladders of halvings (a quarter longer
    than the last first step, or as the last, or half of it)."""
    longer = min(1.0, 1.25 * scale)
    return np.concatenate([longer * 0.5 ** np.arange(PARALLEL_STEPS),
                           scale * 0.5 ** np.arange(PARALLEL_STEPS)])


def _step(kernels: Kernels, trajectory: tuple, outcome: tuple, scale: float, feedforwards: list,
          options: ILQOptions) -> tuple[float, float, NDArray, NDArray]:
    """``(scale, step, xs, us)``: the next first step and the line search's step and
    nominal, from the parallel rollouts of ``outcome``."""
    Gamma, alpha, _, new_xs, new_us, within, _ = outcome
    ladders = _ladders(scale)
    longer = ladders[0]
    scale = _first_step(scale, feedforwards)
    ladder = 0 if scale == longer else PARALLEL_STEPS
    first = ladder + (scale != ladders[ladder])       # half the last: one rung down
    step, new_x, new_u = _line_search(kernels, trajectory, Gamma, alpha,
                                      (ladders, new_xs, new_us, within), first,
                                      options.max_halvings, options.trust_region)
    return scale, step, new_x, new_u


def _search(game: NonlinearGame, trajectory: tuple, options: ILQOptions) -> tuple:
    """The iterations of :func:`solve_ilq_game` from the nominal in ``trajectory``:
    ``(history, reason, converged, solved)``, ``solved`` the nominal to return (the
    last, or, stopped short, the best: the smallest max|α|)."""
    kernels, (x0, xs, us, times) = game.kernels, trajectory
    automatic = options.damping is None
    history, reason, converged = [], f"max_iterations = {options.max_iterations} reached", False
    began_solve = time.perf_counter()
    best: tuple[float, _Solved | None] = (np.inf, None)    # the smallest max|α|, its iterate
    gains, level, solved = None, 0, None    # the feedback that rolled out the nominal
    mu = float(options.damping or 0.0)
    scale = 1.0                     # the line search's first step
    feedforwards: list[float] = []  # each iteration's max|α|
    moved = np.inf                  # how far the last step moved the nominal
    for iteration in range(options.max_iterations + 1):
        began = time.perf_counter()
        # no feedback yet: open-loop costates of unstable dynamics are too large to trust
        second = options.second_order and gains is not None
        outcome, level = _solved_iteration(game, (x0, xs, us, times), gains, second, mu,
                                           options, max(level - 1, 0), _ladders(scale))
        if isinstance(outcome, str):
            if solved is None:
                raise SparseLQGError(f"solve_ilq_game: the LQ game about the initial nominal "
                                     f"cannot be solved: {outcome}")
            reason = f"the LQ game about the nominal of iteration {iteration} failed: {outcome}"
            break
        costs, alpha, regularized = outcome[2], outcome[1], level > 0
        solved = _Solved(xs, us, costs, outcome[6], mu, level)
        if options.stop_state_change is not None and moved <= options.stop_state_change:
            # ilqgames' rule: the last step moved the nominal little (this iteration
            # only approximated the new nominal for the result's LQ game)
            converged = True
            reason = f"converged: the step moved the nominal by {moved:.3g} at most"
            break
        feedforward = float(np.max(np.abs(alpha)))
        if feedforward < best[0]:
            best = (feedforward, solved)
        if iteration == options.max_iterations:     # the strategy about the last nominal
            break
        if (options.time_budget is not None
                and time.perf_counter() - began_solve > options.time_budget):
            reason = f"time_budget = {options.time_budget:g} s reached"
            break
        if feedforward <= options.tolerance:
            history.append(Iteration(costs, feedforward, 0.0, regularized,
                                     time.perf_counter() - began, mu))
            if not (automatic and mu > 0):
                converged, reason = True, "converged"
                break
            mu = 0.0        # a damped fixed point: polish it undamped, from the same nominal
            continue
        if history and history[-1].damping != mu:
            feedforwards = []       # max|α| of another μ: no rise or fall to compare with
        feedforwards.append(feedforward)
        scale, step, new_x, new_u = _step(kernels, (x0, xs, us, times), outcome, scale,
                                          feedforwards, options)
        history.append(Iteration(costs, feedforward, step, regularized,
                                 time.perf_counter() - began, mu))
        if step == 0.0:
            reason = (f"line search failed: no step down to {2.0 ** -options.max_halvings:.3g}"
                      f" keeps the trajectory finite and within the trust region "
                      f"{options.trust_region}")
            break
        if automatic:
            mu = _next_damping(mu, _step_succeeded(level, mu, feedforwards), feedforward)
        moved = float(np.max(np.abs(new_x - xs)))
        xs, us, gains = new_x, new_u, outcome[0]
    return history, reason, converged, (solved if converged or best[1] is None else best[1])


def _step_succeeded(level: int, mu: float, feedforwards: list) -> bool:
    """Whether the automatic schedule counts the step a success: undamped, a rise is the
    line search's to answer (:func:`_first_step`: the first undamped steps from a damped
    fixed point may raise max|α| before it falls); control-block damping
    (:data:`DAMPINGS`) alone is no failure (the formation needs it in most iterations and
    converges undamped)."""
    rose = len(feedforwards) >= 2 and feedforwards[-1] > DAMPING_RISE * feedforwards[-2]
    return not (level == len(DAMPINGS) or (mu > 0 and rose))


def _solved_iteration(game: NonlinearGame, trajectory: tuple, gains: NDArray | None,
                      second: bool, mu: float, options: ILQOptions, first: int,
                      ladders: NDArray) -> tuple:
    """:func:`_solve_iteration`'s ``(outcome, level)``. Where the compiled recursion
    settles no level (its conditioning test is ten times stricter than the package's),
    the package's Nash recursion solves the same LQ game (:func:`_handed_over`); where
    that fails too, ``(message, level)``: what it says of the projected game."""
    try:
        outcome, level = _solve_iteration(game.kernels, trajectory, gains, second, mu,
                                          options.regularization, first, ladders,
                                          options.trust_region)
        if isinstance(outcome, Approximation):
            return _handed_over(game, trajectory, outcome, mu, options, first, ladders)
    except SparseLQGError as exc:
        return str(exc), len(DAMPINGS)
    return outcome, level


def _handed_over(game: NonlinearGame, trajectory: tuple, approximation: Approximation,
                 mu: float, options: ILQOptions, first: int, ladders: NDArray) -> tuple:
    """The iteration's outcome with the LQ game about ``approximation`` solved by the
    package's Nash recursion (raising what it says where it fails) and the line
    search's rollouts one by one, as :attr:`Kernels.iterate` gives them."""
    _, strategy, level = _solve_subproblem(game, approximation, None, options.regularization,
                                           mu, first)
    x0, xs, us, times = trajectory
    rollouts = [[np.asarray(a) for a in game.kernels.rollout(
        x0, xs, us, strategy.Gamma, strategy.alpha, step, times)] for step in ladders]
    new_xs, new_us = (np.array(part) for part in zip(*rollouts, strict=True))
    within = (np.isfinite(new_xs).all(axis=(1, 2))
              & (np.abs(new_xs - xs).max(axis=(1, 2)) <= options.trust_region))
    costs = np.asarray(approximation.c).sum(axis=1) + np.asarray(approximation.cT)
    return (strategy.Gamma, strategy.alpha, costs, new_xs, new_us, within,
            approximation), level


def _initial_trajectory(game: NonlinearGame, x0: ArrayLike, initial_controls: ArrayLike | None,
                        start: int) -> tuple:
    """``(x0, xs, us, times)``: the checked x0 and the nominal the initial controls roll
    out from it."""
    us = _initial_controls(game, initial_controls)
    x0 = game.check_point(x0, us[0], start)
    T, m, n = game.horizon, game.n_controls, game.n_states
    times = np.arange(start, start + T + 1)
    xs, us = (np.asarray(a) for a in game.kernels.rollout(
        x0, np.zeros((T + 1, n)), us, np.zeros((T, m, n)), np.zeros((T, m)), 0.0, times))
    if not np.isfinite(xs).all():
        raise SparseLQGError("solve_ilq_game: the initial controls drive the state to NaN or "
                             "infinity")
    return x0, xs, us, times


def solve_ilq_game(game: NonlinearGame, x0: ArrayLike, *, initial_controls: ArrayLike | None = None,
                   start: int = 0, certify: bool = False, options: ILQOptions | None = None,
                   **keywords: Any) -> ILQResult:
    """A local feedback Nash equilibrium of ``game`` from ``x0`` by iterative LQ games.

    Parameters
    ----------
    game : NonlinearGame
    x0 : (n,) array_like
    initial_controls : (T, m) array_like, optional
        The first nominal controls (zero if omitted; a receding-horizon solve passes
        the previous solution shifted).
    start : int
        The step index of x0 seen by the dynamics and costs.
    certify : bool
        Also compute :func:`~sparselqg.nonlinear.certificate.certify` (``.certificate``).
    options : ILQOptions, optional
        The solver's options (:class:`ILQOptions`: iterations, tolerance, trust region,
        damping, budgets, stopping rules).
    **keywords
        Any field of :class:`ILQOptions`, over ``options`` (``max_iterations=300``).

    Never raises for non-convergence: ``converged`` is False, ``reason`` says why, and
    the nominal and strategy returned are the best iterate's (the smallest max|α|).
    """
    if not isinstance(game, NonlinearGame):
        raise SparseLQGError(f"solve_ilq_game needs a NonlinearGame, got {type(game).__name__}")
    options = checked_options(options, keywords)
    start = check_start("solve_ilq_game", start, game.horizon)
    certify = check_flag("solve_ilq_game", "certify", certify)
    trajectory = _initial_trajectory(game, x0, initial_controls, start)
    history, reason, converged, solved = _search(game, trajectory, options)
    result = _result(game, trajectory, solved, options,
                     dict(history=tuple(history), converged=converged, reason=reason,
                          start=start))
    if certify:
        from .certificate import certify as certify_result
        result = replace(result, certificate=certify_result(game, trajectory[0], result))
    return result


def _result(game: NonlinearGame, trajectory: tuple, solved: _Solved, options: ILQOptions,
            fields: dict) -> ILQResult:
    """The result about ``solved``: its validated LQ game and strategy, once, by the
    package's Nash recursion, from the last compiled iteration's approximation, and how
    far a damped answer is from an undamped one."""
    approximation = solved.approximation
    lq, strategy, level = _solve_subproblem(game, approximation, None,
                                            options.regularization, solved.damping,
                                            solved.level)
    residual = float(np.max(np.abs(strategy.alpha)))
    if solved.damping > 0:      # how far the damped answer is from an undamped fixed point
        residual = float(np.max(np.abs(_solve_subproblem(
            game, approximation, None, options.regularization, 0.0, 0)[1].alpha)))
    return ILQResult(solved.xs, solved.us, strategy.Gamma, strategy.alpha, lq, strategy,
                     solved.costs, regularized=level > 0, tolerance=options.tolerance,
                     damping=solved.damping, undamped_residual=residual, **fields)
