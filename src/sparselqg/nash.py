"""Feedback Nash equilibrium of the noise-free LQ game (paper, Section II-C).

Backward in time, with player i's value function
:math:`V^i_t(x) = \\tfrac12 x^\\top P^i_t x + p^{i\\top}_t x + \\kappa^i_t`, every
player's first-order condition for :math:`u_t = -\\Gamma_t x - \\alpha_t` is

.. math::

    (R^i_{t,i:} + B_{t,i}^\\top P^i_{t+1} B_t)\\,\\Gamma_t
    = B_{t,i}^\\top P^i_{t+1} A_t + S^{i\\top}_{t,:i},
    \\qquad
    (R^i_{t,i:} + B_{t,i}^\\top P^i_{t+1} B_t)\\,\\alpha_t
    = B_{t,i}^\\top (p^i_{t+1} + P^i_{t+1} d_t) + r^i_{t,i},

where :math:`R^i_{t,i:}` are player i's rows of its joint-control weight,
:math:`S^i_{t,:i}` its columns of its cross weight, :math:`B_{t,i}` its columns
of B and :math:`d_t` the drift. The condition gives player i's minimum only where
its second-order condition holds, :math:`R^i_{t,ii} + B_{t,i}^\\top P^i_{t+1}
B_{t,i} \\succ 0`; it is checked at every step, since Q may be indefinite
(zero-sum and pursuit-evasion games). Stacking the N row blocks gives one square
system :math:`S_t [\\Gamma_t\\;\\alpha_t] = Y_t` per step (Başar & Olsder, Cor. 6.1,
with linear terms), solved by one LU factorisation. Process noise leaves the
gains unchanged (certainty equivalence of the full-information game) and adds
:math:`\\tfrac12\\operatorname{tr}(P^i_{t+1} W_t)` to each constant.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import weakref
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ._checks import first_non_finite, offsets
from ._optional import EngineName, resolve_engine_name
from .errors import NotFiniteError, NotPositiveDefiniteError, SolverError, SparseLQGError
from .game import LQGame
from .numerics import (
    SINGLE_THREAD_SIZE,
    cholesky_upper,
    hash_array,
    lapack,
    single_blas_thread,
    symmetric_part,
)

__all__ = ["NashStrategy", "solve_feedback_nash", "best_response_residual", "check_strategy"]

#: Reciprocal condition number below which a step's system counts as singular.
RCOND_MIN = 1e-13


class NashStrategy(NamedTuple):
    """Feedback Nash strategy :math:`u_t = -\\Gamma_t x_t - \\alpha_t` and value functions.

    Attributes
    ----------
    Gamma : (T, m, n) ndarray
    alpha : (T, m) ndarray
    P : (N, T+1, n, n) ndarray
        Quadratic part of each player's value function.
    p : (N, T+1, n) ndarray
        Linear part.
    kappa : (N, T+1) ndarray
        Constant part, including the process-noise term and the cost constants.
    certificate : float or None
        Largest relative best-response residual over players and steps, when asked.
    state_dims, control_dims : tuple of int
        The players' slices of the joint state and control, so that blocks such as
        :math:`\\Gamma^i_t[j]` (convention 14) can be read off the strategy alone.
    game_fingerprint : str or None
        :attr:`LQGame.fingerprint` of the game it was solved for, which
        :func:`check_strategy` compares (None: a strategy made by hand, accepted).
    """

    Gamma: np.ndarray
    alpha: np.ndarray
    P: np.ndarray
    p: np.ndarray
    kappa: np.ndarray
    certificate: float | None = None
    state_dims: tuple[int, ...] = ()
    control_dims: tuple[int, ...] = ()
    game_fingerprint: str | None = None

    def gain_block(self, t: int, player: int, agent: int) -> np.ndarray:
        r""":math:`\Gamma^i_t[j]`: player i's rows, agent j's state columns (convention 14)."""
        cu = offsets(self.control_dims)[player]
        xs = offsets(self.state_dims)[agent]
        return self.Gamma[t, cu, xs]

    def value(self, x0: ArrayLike) -> np.ndarray:
        """Each player's noise-free-policy expected cost from a known x_0, shape (N,)."""
        x0 = np.asarray(x0, dtype=float)
        return (0.5 * np.einsum("a,iab,b->i", x0, self.P[:, 0], x0)
                + self.p[:, 0] @ x0 + self.kappa[:, 0])

    def _sizes(self) -> dict:
        """Players N, horizon T, states n, controls m (read off the arrays)."""
        T, m, n = self.Gamma.shape
        return {"N": self.P.shape[0], "T": T, "n": n, "m": m}

    def __repr__(self) -> str:
        # the arrays' repr would run to tens of thousands of characters
        sizes = ", ".join(f"{k}={v}" for k, v in self._sizes().items())
        certificate = ("" if self.certificate is None
                       else f", certificate {self.certificate:.3g}")
        return f"NashStrategy({sizes}{certificate})"

    def _repr_html_(self) -> str:
        """A notebook's table of the sizes (and the certificate, when computed)."""
        names = {"N": "players N", "T": "horizon T", "n": "states n", "m": "controls m"}
        rows = [(names[k], v) for k, v in self._sizes().items()]
        if self.certificate is not None:
            rows.append(("certificate", f"{self.certificate:.3g}"))
        cells = "".join(f"<tr><td>{name}</td><td>{value}</td></tr>" for name, value in rows)
        return f"<p><b>NashStrategy</b></p><table>{cells}</table>"


def solve_feedback_nash(game: LQGame, certify: bool = False, *,
                        engine: EngineName = "numpy") -> NashStrategy:
    """Solve the coupled Riccati recursion of the feedback Nash equilibrium.

    Parameters
    ----------
    game : LQGame
    certify : bool
        Also compute :func:`best_response_residual` (stored in ``.certificate``).
    engine : {"numpy", "auto", "compiled"}
        ``"numpy"`` (default) the Python recursion, which the paper's results use;
        ``"compiled"`` its compiled twin (numba,
        :func:`sparselqg._compiled.nash.recursion`: the same equations to round-off,
        ~20 times faster on small games; the iterative LQ games use it), ``"auto"``
        the twin where numba is installed (:func:`sparselqg._optional.resolve_engine_name`).
        Whatever the twin cannot settle (a failed second-order condition, a badly
        conditioned step, an overflow) it hands back to the Python recursion, which
        raises the error below.

    Raises
    ------
    NotPositiveDefiniteError
        When a player's second-order condition fails at some step (its problem is
        unbounded below there), naming the player and the step.
    SolverError
        When the stacked system of some step is singular or badly conditioned.
    NotFiniteError
        When the recursion overflows (an unbounded game over a long horizon, or
        numbers too large), naming the quantity, the player and the step.
    """
    compiled = resolve_engine_name(engine) == "compiled"
    # overflow is checked step by step (_check_step) and raised, not warned about;
    # a small game's solves on one BLAS thread, as the design's
    small = game.n_states <= SINGLE_THREAD_SIZE
    with (single_blas_thread() if small else contextlib.nullcontext(),
          np.errstate(over="ignore", invalid="ignore")):
        strategy = (compiled and _compiled_recursion(game)) or _nash_recursion(game)
    if certify:
        strategy = strategy._replace(certificate=best_response_residual(game, strategy))
    return strategy


def _finite_sum(*arrays: np.ndarray) -> bool:
    """Whether the arrays' entries add up to a finite number: True when they are all
    finite, unless their sum alone overflows (then :func:`_check_step` finds nothing)."""
    return math.isfinite(sum(float(a.sum()) for a in arrays))


def _check_step(t: int, *quantities: tuple[str, np.ndarray, bool]) -> None:
    """Raise :class:`NotFiniteError` naming the first of ``quantities``, ``(name, values,
    per_player)``, that holds NaN or inf at step t (player i's entries on axis 0)."""
    for name, values, per_player in quantities:
        first = first_non_finite(values)
        if first is not None:
            who = f" of player {first[0]}" if per_player else ""
            raise NotFiniteError(
                f"the Nash recursion overflows at t={t}: {name}{who} exceeds the largest "
                "float (the game is unbounded over this horizon, or its numbers are too "
                "large)")


def _check_second_order(t: int, player: int, H: np.ndarray) -> None:
    """Player i's second-order condition at step t: its own block of the stacked
    matrix, :math:`H = R^i_{ii} + B_i^\\top P^i_{t+1} B_i`, is positive definite."""
    if cholesky_upper(H) is None:
        smallest = np.linalg.eigvalsh(symmetric_part(H))[0] if np.isfinite(H).all() else np.nan
        raise NotPositiveDefiniteError(
            f"player {player}'s problem is unbounded below at t={t}: R_ii + B_i^T P_{{t+1}} "
            f"B_i is not positive definite (smallest eigenvalue {smallest:.3g}): its control "
            "is too cheap beside what its state weight rewards; raise its own control "
            "weight R_ii, weaken the negative part of its Q or shorten the horizon"
        ) from None


def _nash_recursion(game: LQGame) -> NashStrategy:
    """The backward recursion of :func:`solve_feedback_nash`, checked at every step."""
    T, n, m, N = game.horizon, game.n_states, game.n_controls, game.n_players
    Gamma = np.empty((T, m, n))
    alpha = np.empty((T, m))
    P = np.empty((N, T + 1, n, n))
    p = np.empty((N, T + 1, n))
    kappa = np.empty((N, T + 1))
    P[:, T] = game.Q[:, T]
    p[:, T] = game.q[:, T]
    kappa[:, T] = game.c[:, T]
    for t in range(T - 1, -1, -1):
        A, B, W, d = game.A[t], game.B[t], game.W[t], game.d[t]
        H = np.empty((m, m))
        Y = np.empty((m, n + 1))
        for i, ui in enumerate(game.control_slices):
            Bi_P = B[:, ui].T @ P[i, t + 1]
            H[ui] = game.R[i, t, ui, :] + Bi_P @ B
            # + 0 where S or d are omitted: the same bits as without them
            Y[ui, :n] = Bi_P @ A + game.S[i, t][:, ui].T
            Y[ui, n] = B[:, ui].T @ (p[i, t + 1] + P[i, t + 1] @ d) + game.r[i, t, ui]
        if not _finite_sum(H, Y):
            _check_step(t, ("the stacked system's matrix", H, False),
                        ("the stacked system's right-hand side", Y, False))
        for i, ui in enumerate(game.control_slices):
            _check_second_order(t, i, H[ui, ui])
        # raw LAPACK (the scipy.linalg wrappers cost more than the small solves): the
        # 1-norm as np.linalg.norm(H, 1) computes it, lu_solve's getrs
        lu, piv, info = lapack().dgetrf(H)
        norm_1 = np.abs(H).sum(axis=0).max()
        rcond = lapack().dgecon(lu, norm_1, norm="1")[0] if info == 0 else 0.0
        if info != 0 or rcond < RCOND_MIN:
            raise SolverError(
                f"the stacked Nash system at t={t} is singular or badly conditioned "
                f"(reciprocal condition number {rcond:.3g}): no unique feedback Nash "
                "equilibrium at this step"
            )
        sol = lapack().dgetrs(lu, piv, Y)[0]
        Gamma[t], alpha[t] = sol[:, :n], sol[:, n]
        F = A - B @ Gamma[t]          # closed loop
        beta = -B @ alpha[t] + d      # closed-loop offset
        W_column = W.reshape(-1, 1)   # tr(P W) as np.tensordot(P, W) computes it
        for i in range(N):
            Ri, ri, Pn, pn = game.R[i, t], game.r[i, t], P[i, t + 1], p[i, t + 1]
            SG = game.S[i, t] @ Gamma[t]          # u = -Γx - α in x^T S u
            Pt = game.Q[i, t] - SG - SG.T + Gamma[t].T @ Ri @ Gamma[t] + F.T @ Pn @ F
            P[i, t] = symmetric_part(Pt)
            p[i, t] = (game.q[i, t] - game.S[i, t] @ alpha[t]
                       + Gamma[t].T @ (Ri @ alpha[t] - ri) + F.T @ (pn + Pn @ beta))
            kappa[i, t] = (kappa[i, t + 1] + game.c[i, t]
                           + 0.5 * alpha[t] @ Ri @ alpha[t] - ri @ alpha[t]
                           + 0.5 * beta @ Pn @ beta + pn @ beta
                           + 0.5 * np.dot(Pn.reshape(1, -1), W_column)[0, 0])
        if not _finite_sum(P[:, t], p[:, t], kappa[:, t]):     # Γ and α enter P and κ
            _check_step(t, ("the gain Γ", Gamma[t], False), ("the offset α", alpha[t], False),
                        ("the value function's quadratic part P", P[:, t], True),
                        ("the value function's linear part p", p[:, t], True),
                        ("the value function's constant κ", kappa[:, t], True))
    return NashStrategy(Gamma, alpha, P, p, kappa, None, game.state_dims, game.control_dims,
                        game.fingerprint)


def _compiled_recursion(game: LQGame) -> NashStrategy | None:
    """The recursion of :func:`_nash_recursion` by its compiled twin
    (:func:`sparselqg._compiled.nash.recursion`), or None where the twin hands the
    game back: a second-order condition fails, a step's exact reciprocal 1-norm condition number
    is below 10·:data:`RCOND_MIN` (LAPACK's estimate, which the Python recursion
    tests, is never below the exact one), or a quantity is not finite."""
    from ._compiled.nash import recursion  # numba loads on first use

    bounds = np.array([0, *np.cumsum(game.control_dims)], dtype=np.int64)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (
        game.A, game.B, game.Q, game.q, game.R, game.r, game.S, game.d, game.W, game.c)]
    try:
        Gamma, alpha, P, p, kappa, settled = recursion(*arrays, bounds, 10.0 * RCOND_MIN)
    except np.linalg.LinAlgError:       # a singular step: the Python recursion says so
        return None
    if not settled:
        return None
    return NashStrategy(Gamma, alpha, P, p, kappa, None, game.state_dims, game.control_dims,
                        game.fingerprint)


def check_strategy(game: LQGame, strategy: NashStrategy) -> None:
    """Refuse a strategy that :func:`solve_feedback_nash` solved for another game
    (one whose dynamics or costs differ, even with the same shapes); a strategy
    without a fingerprint (made by hand) is accepted."""
    solved_for = getattr(strategy, "game_fingerprint", None)
    if solved_for is not None and solved_for != game.fingerprint:
        raise SparseLQGError(
            "the strategy was solved for another game (its dynamics or costs differ from "
            "this game's): solve this game's with solve_feedback_nash(game)")


#: id(Gamma) -> (a weak reference to Gamma, one to alpha, their fingerprint): a
#: strategy is a tuple, which holds no cache of its own.
_FINGERPRINTS: dict = {}


def strategy_fingerprint(strategy: NashStrategy) -> str:
    """A hash of a strategy's Γ and α, what a design and a rollout read of it, so
    that a design can be checked against the strategy it is used with. Computed
    once for read-only arrays (those of :func:`solve_feedback_nash` and of a loaded
    file), at each call for writable ones (they may change)."""
    Gamma, alpha = np.asarray(strategy.Gamma), np.asarray(strategy.alpha)
    known = _FINGERPRINTS.get(id(Gamma))
    if known is not None and known[0]() is Gamma and known[1]() is alpha:
        return known[2]
    digest = hashlib.blake2b(digest_size=16)
    hash_array(digest, Gamma)
    hash_array(digest, alpha)
    fingerprint = digest.hexdigest()
    if not (Gamma.flags.writeable or alpha.flags.writeable):
        _FINGERPRINTS[id(Gamma)] = (weakref.ref(Gamma), weakref.ref(alpha), fingerprint)
        weakref.finalize(Gamma, _FINGERPRINTS.pop, id(Gamma), None)
    return fingerprint


def best_response_residual(game: LQGame, strategy: NashStrategy) -> float:
    """Largest relative distance between a player's gains and its best response.

    For each player i and step t, with the others' gains fixed and player i's
    own next-step value function, the best response is

    .. math::

        \\Gamma^{i,\\mathrm{BR}}_t = (R^i_{ii} + B_i^\\top P' B_i)^{-1}
        \\big(B_i^\\top P' A + S^{i\\top}_{:i} - (R^i_{i,-i} + B_i^\\top P' B_{-i})
        \\Gamma_{-i}\\big),

    and similarly for :math:`\\alpha` (with :math:`B_i^\\top(p' + P'd) + r^i_i`).
    Returns the largest
    ``|[Γ_i α_i] - [Γ_i α_i]_BR|_F / max(|[Γ_i α_i]|_F, 1e-300)``.
    """
    worst = 0.0
    m = game.n_controls
    for t in range(game.horizon):
        A, B, d = game.A[t], game.B[t], game.d[t]
        G = np.column_stack([strategy.Gamma[t], strategy.alpha[t]])
        for i, ui in enumerate(game.control_slices):
            others = np.setdiff1d(np.arange(m), np.arange(m)[ui])
            Pn, pn = strategy.P[i, t + 1], strategy.p[i, t + 1]
            Bi = B[:, ui]
            H = game.R[i, t][ui, ui] + Bi.T @ Pn @ Bi
            cross = game.R[i, t][ui][:, others] + Bi.T @ Pn @ B[:, others]
            rhs_gain = Bi.T @ Pn @ A + game.S[i, t][:, ui].T - cross @ strategy.Gamma[t][others]
            rhs_off = (Bi.T @ (pn + Pn @ d) + game.r[i, t, ui]
                       - cross @ strategy.alpha[t][others])
            br = np.linalg.solve(H, np.column_stack([rhs_gain, rhs_off]))
            worst = max(worst, float(np.linalg.norm(G[ui] - br))
                        / max(float(np.linalg.norm(G[ui])), 1e-300))
    return worst
