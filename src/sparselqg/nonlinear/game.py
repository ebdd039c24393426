"""A nonlinear N-player game: discrete dynamics and each player's costs, as JAX functions.

Player i minimises :math:`\\sum_{t=0}^{T-1} \\ell^i(x_t, u_t, t) + \\phi^i(x_T, T)` subject
to :math:`x_{t+1} = f(x_t, u_t, t)`, where :math:`u_t` is the joint control (player
i's slice ``control_slices[i]``). The functions are JAX-traceable; their
derivatives (Jacobians of f, gradients and Hessians of the costs, cross terms
included) are taken by JAX and compiled once per game, on first use
(:attr:`NonlinearGame.kernels`). ``t`` is the step index (an integer array under
tracing): a time-varying cost reads it, a receding-horizon solve shifts it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cached_property, partial
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_dims, check_horizon, offsets
from ..errors import DimensionError, NotFiniteError, SparseLQGError
from ._arguments import check_number, check_start, checked_call
from ._compile_cache import enable_compilation_cache, function_fingerprint, saved_program
from ._jax import require_jax

__all__ = ["NonlinearGame", "discretize", "concatenated", "Kernels", "Approximation",
           "IterationOutcome", "closed_loop_costates"]


def discretize(dxdt: Callable, dt: float, method: str = "rk4", substeps: int = 1) -> Callable:
    """Discrete dynamics ``f(x, u, t)`` from continuous ``dxdt(x, u, time)`` at step dt.

    ``method`` is ``"rk4"`` (the classical Runge-Kutta step, the control held over
    the step) or ``"euler"`` (x + dt·dxdt), taken ``substeps`` times at dt/substeps
    (ilqgames integrates each step with two RK4 steps). ``time`` is ``t·dt``.
    """
    check_number("discretize", "dt", dt)
    if method not in ("rk4", "euler"):
        raise SparseLQGError(f"discretize: method must be 'rk4' or 'euler', got {method!r}")
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise SparseLQGError(f"discretize: substeps must be a positive integer, got "
                             f"{substeps!r}")
    h = dt / substeps

    def euler(x: Any, u: Any, s: Any) -> Any:
        return x + h * dxdt(x, u, s)

    def rk4(x: Any, u: Any, s: Any) -> Any:
        k1 = dxdt(x, u, s)
        k2 = dxdt(x + 0.5 * h * k1, u, s + 0.5 * h)
        k3 = dxdt(x + 0.5 * h * k2, u, s + 0.5 * h)
        k4 = dxdt(x + h * k3, u, s + h)
        return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    one_step = rk4 if method == "rk4" else euler

    def discrete(x: Any, u: Any, t: Any) -> Any:
        for k in range(substeps):
            x = one_step(x, u, t * dt + k * h)
        return x
    return discrete


def _callables(name: str, functions: object, N: int) -> tuple[Callable[..., Any], ...]:
    """One callable per player."""
    if callable(functions) or not isinstance(functions, Sequence):
        raise DimensionError(f"{name} must be a list of {N} functions (one per player), "
                             f"got {functions!r}")
    if len(functions) != N:
        raise DimensionError(f"{name} has {len(functions)} functions, expected {N} "
                             "(one per player)")
    for i, fn in enumerate(functions):
        if not callable(fn):
            raise SparseLQGError(f"{name}[{i}] must be a function, got {fn!r}")
    return tuple(functions)


def _all_well(point: Callable, arguments: tuple, n: int) -> bool:
    """Whether :attr:`Kernels.point` at ``arguments`` gives a finite float64 state of
    shape (n,) and finite float64 scalar costs (False on any failure: the caller then
    evaluates each function alone, to name the one to blame)."""
    try:
        state, stage, terminal = point(*arguments)
        values = [(state, (n,)), *((cost, ()) for cost in (*stage, *terminal))]
        return all(value.dtype == np.float64 and value.shape == shape
                   and bool(np.isfinite(np.asarray(value)).all()) for value, shape in values)
    except Exception:  # noqa: BLE001 - a user function may raise anything: named after
        return False


def concatenated(subsystems: Sequence[Callable[..., Any]], state_dims: Sequence[int],
                 control_dims: Sequence[int]) -> Callable[..., Any]:
    """The joint dynamics ``f(x, u, t)`` of independent subsystems, subsystem k's
    ``f_k(x_k, u_k, t)`` on the k-th slices of sizes ``state_dims`` and
    ``control_dims`` (discrete or continuous alike: :func:`discretize` takes either)."""
    _, jnp = require_jax()
    pairs = list(zip(subsystems, offsets(state_dims), offsets(control_dims), strict=True))

    def dynamics(x: Any, u: Any, t: Any) -> Any:
        return jnp.concatenate([f_k(x[sx], u[su], t) for f_k, sx, su in pairs])
    return dynamics


class NonlinearGame:
    """An N-player nonlinear game over a finite horizon.

    Parameters
    ----------
    dynamics : callable ``f(x, u, t) -> x_next``, or a sequence of N of them
        The joint discrete dynamics (see :func:`discretize` for a continuous one); or,
        where each player moves its own subsystem (cars, robots, a pedestrian: the
        ilqgames ``ConcatenatedDynamicalSystem``), one ``f_i(x_i, u_i, t) -> x_i_next``
        per player on its own slices of the state and control
        (:attr:`subsystems`): the joint f is their concatenation, and the solver
        differentiates each subsystem alone (its Jacobians and the dynamics'
        second-order term are block diagonal), several times cheaper an iteration.
    stage_costs : sequence of N callables ``l_i(x, u, t) -> scalar``
    terminal_costs : sequence of N callables ``phi_i(x, t) -> scalar``
        t is the final step index (``start + T`` in a receding-horizon solve).
    state_dims, control_dims : sequence of int
        Each player's slice of the joint state and control (players sharing one
        state split it as they like: only the strategy's blocks are named by it).
    horizon : int
        T, the number of control steps.
    W : (n, n) array_like, optional
        Process-noise covariance carried into the linearised LQ game (zero if omitted).
    """

    def __init__(self, dynamics: Callable[..., Any] | Sequence[Callable[..., Any]],
                 stage_costs: Sequence[Callable[..., Any]],
                 terminal_costs: Sequence[Callable[..., Any]], *, state_dims: Sequence[int],
                 control_dims: Sequence[int], horizon: int, W: ArrayLike | None = None) -> None:
        require_jax()
        enable_compilation_cache()
        self.state_dims = check_dims("state_dims", state_dims, None, "")
        self.control_dims = check_dims("control_dims", control_dims, None, "")
        N = len(self.state_dims)
        if len(self.control_dims) != N:
            raise DimensionError(f"state_dims names {N} players but control_dims names "
                                 f"{len(self.control_dims)}")
        if callable(dynamics):
            self.subsystems: tuple[Callable[..., Any], ...] | None = None
            self.dynamics = dynamics
        elif isinstance(dynamics, Sequence) and not isinstance(dynamics, str):
            self.subsystems = _callables("dynamics", dynamics, N)
            self.dynamics = concatenated(self.subsystems, self.state_dims, self.control_dims)
        else:
            raise SparseLQGError(f"dynamics must be a function f(x, u, t) or a list of "
                                 f"{N} (one per player's subsystem), got {dynamics!r}")
        self.stage_costs = _callables("stage_costs", stage_costs, N)
        self.terminal_costs = _callables("terminal_costs", terminal_costs, N)
        self.horizon = check_horizon("horizon", horizon)
        self.n_states, self.n_controls = sum(self.state_dims), sum(self.control_dims)
        self.state_slices, self.control_slices = offsets(self.state_dims), offsets(
            self.control_dims)
        self.W = None if W is None else as_float_array("W", W)
        if self.W is not None and self.W.shape != (self.n_states, self.n_states):
            raise DimensionError(f"W has shape {self.W.shape}, expected "
                                 f"{(self.n_states, self.n_states)}")

    @property
    def n_players(self) -> int:
        return len(self.state_dims)

    def __repr__(self) -> str:
        return (f"NonlinearGame(N={self.n_players}, T={self.horizon}, n={self.n_states}, "
                f"m={self.n_controls})")

    def check_point(self, x0: ArrayLike, u: ArrayLike | None = None,
                    start: int = 0) -> np.ndarray:
        """x0 as a float array, after evaluating f and every cost once at (x0, u, start)
        (u zero if omitted; the terminal costs at start + T): a failure (tracing
        included), a value that is not a real float64 array, a wrong shape or a
        non-finite value is refused naming the function
        (:func:`~sparselqg.nonlinear._arguments.checked_call`). Each function
        is evaluated compiled, all in one program (:attr:`Kernels.point`: compiled on
        the first check, a few microseconds after), so that a receding-horizon re-solve
        re-checks its new x0 at no cost; where anything is amiss, each function alone
        (:attr:`Kernels.step`, :attr:`Kernels.stage_costs`,
        :attr:`Kernels.terminal_costs`) to name it."""
        n, m = self.n_states, self.n_controls
        x0 = as_float_array("x0", x0)
        if x0.shape != (n,):
            raise DimensionError(f"x0 has shape {x0.shape}, expected ({n},)")
        if not np.isfinite(x0).all():
            raise NotFiniteError("x0 holds NaN or infinity")
        u = np.zeros(m) if u is None else as_float_array("u", u)
        if u.shape != (m,):
            raise DimensionError(f"u has shape {u.shape}, expected ({m},)")
        kernels = self.kernels
        t = np.int64(check_start("check_point", start, self.horizon))
        T = t + np.int64(self.horizon)
        if _all_well(kernels.point, (x0, u, t, T), n):
            return x0
        try:
            checked_call(f"dynamics f(x0, u, {t})", partial(kernels.step, x0, u, t), (n,))
        except SparseLQGError:
            self._check_subsystems(x0, u, t)    # name the subsystem where one is to blame
            raise
        calls: list[tuple[str, Callable[[], object], tuple[int, ...]]] = [
            (f"player {i}'s stage cost stage_costs[{i}](x0, u, {t})",
             partial(fn, x0, u, t), ()) for i, fn in enumerate(kernels.stage_costs)]
        calls += [(f"player {i}'s terminal cost terminal_costs[{i}](x0, T)",
                   partial(fn, x0, T), ()) for i, fn in enumerate(kernels.terminal_costs)]
        for role, call, shape in calls:
            checked_call(role, call, shape)
        return x0

    def _check_subsystems(self, x0: np.ndarray, u: np.ndarray, t: np.int64) -> None:
        """Each subsystem evaluated once, uncompiled, at its slices of (x0, u)."""
        for i, (f_i, sx, su) in enumerate(zip(self.subsystems or (), self.state_slices,
                                              self.control_slices, strict=False)):
            checked_call(f"player {i}'s subsystem dynamics[{i}](x0[{sx.start}:{sx.stop}], "
                         f"u[{su.start}:{su.stop}], {t})", partial(f_i, x0[sx], u[su], t),
                         (sx.stop - sx.start,))

    @cached_property
    def kernels(self) -> Kernels:
        """The game's compiled functions (built on first use, compiled on first call)."""
        return Kernels(self)


class Approximation(NamedTuple):
    """The iterative LQ game's approximation about a nominal (x̄, ū)
    (:attr:`Kernels.approximate`): the dynamics linearised, every player's costs
    quadraticised in z = (x, u), ``δx_{t+1} ≈ A_t δx_t + B_t δu_t + drift_t`` and
    :math:`\\ell^i ≈ c^i_t + g^{i\\top}_t δz + \\tfrac12 δz^\\top H^i_t δz`.

    Attributes
    ----------
    A, B : (T, n, n), (T, n, m)
    drift : (T, n)
        f(x̄_t, ū_t) - x̄_{t+1} (zero on a rolled-out nominal).
    H, g, c : (N, T, n+m, n+m), (N, T, n+m), (N, T)
        Each player's stage Hessian, gradient and value.
    HT, gT, cT : (N, n, n), (N, n), (N,)
        Each player's terminal Hessian, gradient and value.
    """

    A: Any
    B: Any
    drift: Any
    H: Any
    g: Any
    c: Any
    HT: Any
    gT: Any
    cT: Any


class IterationOutcome(NamedTuple):
    """One compiled iteration's answer (:attr:`Kernels.iterate`).

    Attributes
    ----------
    Gamma, alpha : (T, m, n), (T, m)
        The LQ game's feedback Nash strategy, ``δu_t = -Γ_t δx_t - α_t``.
    level : int
        The index of the control-block regularisation used (the last: projected).
    settled : bool
        Whether the Nash recursion was settled at that level.
    costs : (N,)
        Each player's cost of the nominal.
    xs, us : (S, T+1, n), (S, T, m)
        The rollouts at each of the S step sizes.
    within : (S,) bool
        Whether each rollout stays finite and within the trust region.
    approximation : Approximation
        The approximation about the nominal, the dynamics' second-order term included
        in ``H`` where it was asked for: what the result's validated LQ game is built
        from (:func:`sparselqg.nonlinear.ilq.linearized_game`), so that no second
        program approximates the final nominal again.
    """

    Gamma: Any
    alpha: Any
    level: Any
    settled: Any
    costs: Any
    xs: Any
    us: Any
    within: Any
    approximation: Approximation


def _rollout_kernel(f: Callable) -> Callable:
    jax, jnp = require_jax()

    def rollout(x0: Any, xbar: Any, ubar: Any, gamma: Any, alpha: Any, step: Any,
                times: Any) -> tuple[Any, Any]:
        """Play u_t = ū_t - Γ_t(x_t - x̄_t) - step·α_t from x0."""
        def one(x: Any, inputs: tuple[Any, ...]) -> tuple[Any, tuple[Any, Any]]:
            xb, ub, G, a, t = inputs
            u = ub - G @ (x - xb) - step * a
            return f(x, u, t), (x, u)
        last, (xs, us) = jax.lax.scan(one, x0, (xbar[:-1], ubar, gamma, alpha, times[:-1]))
        return jnp.vstack([xs, last[None]]), us
    return rollout


def _costs_kernel(stage: tuple, terminal: tuple) -> Callable:
    jax, jnp = require_jax()

    def costs(xs: Any, us: Any, times: Any) -> Any:
        """Each player's total cost of the trajectory, (N,)."""
        return jnp.stack([
            jnp.sum(jax.vmap(lc)(xs[:-1], us, times[:-1])) + tc(xs[-1], times[-1])
            for lc, tc in zip(stage, terminal, strict=True)])
    return costs


def _with_derivatives(fn: Callable) -> Callable:
    """``fn(z, t)``'s Hessian, value and gradient in z, ``(H, (value, g))``, from one
    trace of fn (forward over reverse, as :func:`jax.hessian`): tracing, not running,
    is most of a game's first call in a process whose compilation cache is warm."""
    jax, _ = require_jax()

    def gradient(z: Any, t: Any) -> tuple[Any, tuple[Any, Any]]:
        value, g = jax.value_and_grad(fn)(z, t)
        return g, (value, g)
    return jax.jacfwd(gradient, has_aux=True)


def _linearize_kernel(game: NonlinearGame) -> Callable:
    """``linearize(xs, us, ts) -> (A, B, f(xs, us, ts))`` over steps, (T, n, n),
    (T, n, m), (T, n): the dynamics' Jacobians with their values, from one trace of f,
    or of each subsystem alone (:attr:`NonlinearGame.subsystems`: A and B are then
    block diagonal, each block the subsystem's own)."""
    jax, jnp = require_jax()
    n, m = game.n_states, game.n_controls

    def with_value(f: Callable, split: int) -> Callable:
        def twice(z: Any, t: Any) -> tuple[Any, Any]:
            value = f(z[:split], z[split:], t)
            return value, value
        return jax.vmap(jax.jacfwd(twice, has_aux=True))

    if game.subsystems is None:
        joint = with_value(game.dynamics, n)

        def linearize(xs: Any, us: Any, ts: Any) -> tuple[Any, Any, Any]:
            AB, values = joint(jnp.hstack([xs, us]), ts)
            return AB[:, :, :n], AB[:, :, n:], values
        return linearize
    parts = [(with_value(f_i, sx.stop - sx.start), sx, su)
             for f_i, sx, su in zip(game.subsystems, game.state_slices, game.control_slices,
                                    strict=True)]

    def linearize_blocks(xs: Any, us: Any, ts: Any) -> tuple[Any, Any, Any]:
        A, B, values = [], [], []
        for derivatives, sx, su in parts:
            AB_i, values_i = derivatives(jnp.hstack([xs[:, sx], us[:, su]]), ts)
            split = sx.stop - sx.start
            A.append(jnp.pad(AB_i[:, :, :split], ((0, 0), (0, 0), (sx.start, n - sx.stop))))
            B.append(jnp.pad(AB_i[:, :, split:], ((0, 0), (0, 0), (su.start, m - su.stop))))
            values.append(values_i)
        return (jnp.concatenate(A, axis=1), jnp.concatenate(B, axis=1),
                jnp.concatenate(values, axis=1))
    return linearize_blocks


def _approximate_kernel(game: NonlinearGame) -> Callable:
    jax, jnp = require_jax()
    stage, terminal, n = game.stage_costs, game.terminal_costs, game.n_states
    linearize = _linearize_kernel(game)

    def approximate(xs: Any, us: Any, times: Any) -> Approximation:
        """Linearised dynamics and quadraticised costs about (xs, us)."""
        ts = times[:-1]
        zs = jnp.hstack([xs[:-1], us])
        A, B, next_xs = linearize(xs[:-1], us, ts)
        H, g, c = [], [], []
        for lc in stage:
            def of_z(z: Any, t: Any, lc: Callable[..., Any] = lc) -> Any:
                return lc(z[:n], z[n:], t)
            H_, (c_, g_) = jax.vmap(_with_derivatives(of_z))(zs, ts)
            H.append(H_)
            g.append(g_)
            c.append(c_)
        xT, tT = xs[-1], times[-1]
        ends = [_with_derivatives(tc)(xT, tT) for tc in terminal]
        return Approximation(A, B, next_xs - xs[1:], jnp.stack(H),
                             jnp.stack(g), jnp.stack(c), jnp.stack([HT for HT, _ in ends]),
                             jnp.stack([gT for _, (_, gT) in ends]),
                             jnp.stack([cT for _, (cT, _) in ends]))
    return approximate


def closed_loop_costates(approximation: Approximation, gains: Any) -> Any:
    """Each player's costate λ_{t+1}, t < T, (N, T, n): the gradient of its
    cost-to-go along the nominal when every player plays u = ū - Γ(x - x̄),
    ``gains`` Γ (T, m, n): :math:`λ_T = ∇φ^i`, :math:`λ_t = g_x - Γ_t^\\top g_u
    + (A_t - B_tΓ_t)^\\top λ_{t+1}`. Traceable."""
    jax, jnp = require_jax()
    A, B, g, gT = approximation.A, approximation.B, approximation.g, approximation.gT
    n = A.shape[1]
    closed = A - B @ gains
    pulled = g[:, 1:, :n] - jnp.einsum("itm,tmn->itn", g[:, 1:, n:], gains[1:])

    def back(lam: Any, inputs: tuple[Any, Any]) -> tuple[Any, Any]:
        gt, Ct = inputs
        lam = gt + lam @ Ct
        return lam, lam
    _, earlier = jax.lax.scan(back, gT, (jnp.swapaxes(pulled, 0, 1), closed[1:]),
                              reverse=True)
    return jnp.concatenate([jnp.swapaxes(earlier, 0, 1), gT[:, None]], axis=1)


def _curvature_kernel(game: NonlinearGame) -> Callable:
    """``curvature(xs, us, times, costates)``: each player's :math:`\\sum_k λ^i_{t+1,k}
    ∇^2 f_k(\\bar x_t, \\bar u_t)`, the dynamics' second-order term of its cost-to-go
    (DDP), (N, T, n+m, n+m), from ``costates`` (N, T, n), each player's λ_{t+1}: one
    Hessian of the scalar λᵀf a player and step, never f's third-order tensor; with
    :attr:`NonlinearGame.subsystems`, one of each subsystem's λ_iᵀf_i on its own
    (x_i, u_i), the term being block diagonal."""
    jax, jnp = require_jax()
    n = game.n_states

    def weighted_hessians(f: Callable, split: int) -> Callable:
        def weighted(z: Any, t: Any, lam: Any) -> Any:
            return lam @ f(z[:split], z[split:], t)
        per_step = jax.vmap(jax.hessian(weighted), in_axes=(0, 0, 0))
        return jax.vmap(per_step, in_axes=(None, None, 0))

    if game.subsystems is None:
        joint = weighted_hessians(game.dynamics, n)

        def curvature(xs: Any, us: Any, times: Any, costates: Any) -> Any:
            return joint(jnp.hstack([xs[:-1], us]), times[:-1], costates)
        return curvature
    parts = [(weighted_hessians(f_i, sx.stop - sx.start), sx, su)
             for f_i, sx, su in zip(game.subsystems, game.state_slices, game.control_slices,
                                    strict=True)]
    m = game.n_controls

    def curvature_blocks(xs: Any, us: Any, times: Any, costates: Any) -> Any:
        H = jnp.zeros((costates.shape[0], us.shape[0], n + m, n + m))
        for hessians, sx, su in parts:
            H_i = hessians(jnp.hstack([xs[:-1, sx], us[:, su]]), times[:-1],
                           costates[:, :, sx])
            k = sx.stop - sx.start
            x_i, u_i = sx, slice(n + su.start, n + su.stop)
            H = (H.at[:, :, x_i, x_i].set(H_i[..., :k, :k]).at[:, :, x_i, u_i].set(H_i[..., :k, k:])
                 .at[:, :, u_i, x_i].set(H_i[..., k:, :k]).at[:, :, u_i, u_i].set(H_i[..., k:, k:]))
        return H
    return curvature_blocks


def _psd_part(M: Any) -> Any:
    """The nearest positive semidefinite matrices (eigenvalues clipped at 0). Traceable."""
    _, jnp = require_jax()
    w, V = jnp.linalg.eigh(0.5 * (M + jnp.swapaxes(M, -1, -2)))
    return (V * jnp.maximum(w, 0.0)[..., None, :]) @ jnp.swapaxes(V, -1, -2)


def _own_blocks(game: NonlinearGame) -> np.ndarray:
    """(N, 1, m, m): the identity on each player's own control block, zero elsewhere."""
    m = game.n_controls
    own = np.zeros((game.n_players, 1, m, m))
    for i, ui in enumerate(game.control_slices):
        own[i, 0, ui, ui] = np.eye(ui.stop - ui.start)
    return own


def _nash_kernel(game: NonlinearGame) -> Callable:
    """``strategy(approximation, damping, levels, first)``: the LQ game of
    ilq.linearized_game (damping·I on the state and own control Hessians) with the
    first control-block regularisation of ``levels`` from index ``first`` whose
    feedback Nash strategy (nash_jax) is settled, the last level projected onto the PSD
    cone: ``(level, Γ, α, settled)``."""
    jax, jnp = require_jax()
    from .nash_jax import nash_recursion
    n, T = game.n_states, game.horizon
    bounds = tuple(int(b) for b in np.concatenate([[0], np.cumsum(game.control_dims)]))
    own = _own_blocks(game)
    no_noise = np.zeros((T, n, n))  # the noise enters κ only, never Γ or α

    def symmetric(M: Any) -> Any:
        return 0.5 * (M + jnp.swapaxes(M, -1, -2))

    def strategy(approximation: Approximation, damping: Any, levels: Any, first: Any
                 ) -> tuple[Any, Any, Any, Any]:
        A, B, H, g = approximation.A, approximation.B, approximation.H, approximation.g
        HT, last = approximation.HT, levels.shape[0] - 1
        q = jnp.concatenate([g[:, :, :n], approximation.gT[:, None]], axis=1)
        cost = jnp.concatenate([approximation.c, approximation.cT[:, None]], axis=1)

        def attempt(level: Any) -> tuple[Any, Any, Any, Any]:
            H_, HT_ = jax.lax.cond(level == last, lambda: (_psd_part(H), _psd_part(HT)),
                                   lambda: (symmetric(H), symmetric(HT)))
            R = H_[:, :, n:, n:] + (levels[level] + damping) * own
            Q = jnp.concatenate([H_[:, :, :n, :n], HT_[:, None]], axis=1) + damping * jnp.eye(n)
            Gamma, alpha, _, _, _, settled = nash_recursion(
                A, B, Q, q, R, g[:, :, n:], H_[:, :, :n, n:], approximation.drift, no_noise,
                cost, bounds)
            return level, Gamma, alpha, settled

        # the loop's body is the only trace of the recursion (a first attempt outside it
        # would trace it twice: a second's compile in every fresh process)
        T, m = A.shape[0], B.shape[2]
        unsettled = (first - 1, jnp.zeros((T, m, n)), jnp.zeros((T, m)), jnp.array(False))
        return jax.lax.while_loop(lambda state: ~state[3] & (state[0] < last),
                                  lambda state: attempt(state[0] + 1), unsettled)
    return strategy


def _fingerprint(game: NonlinearGame) -> bytes | None:
    """A digest of the game's functions (each traced at its shapes) and dimensions, the
    key of its saved programs (:func:`~sparselqg.nonlinear._compile_cache.saved_program`);
    None where one of them does not print in full."""
    jax, _ = require_jax()

    def shaped(*shapes: tuple) -> list:
        return [jax.ShapeDtypeStruct(shape, np.float64) for shape in shapes]
    t = jax.ShapeDtypeStruct((), np.int64)
    n, m = game.n_states, game.n_controls
    dynamics = ([(f_i, *shaped((sx.stop - sx.start,), (su.stop - su.start,)), t)
                 for f_i, sx, su in zip(game.subsystems, game.state_slices, game.control_slices,
                                        strict=True)]
                if game.subsystems is not None else [(game.dynamics, *shaped((n,), (m,)), t)])
    parts = [function_fingerprint(*call) for call in
             [*dynamics, *((lc, *shaped((n,), (m,)), t) for lc in game.stage_costs),
              *((tc, *shaped((n,)), t) for tc in game.terminal_costs)]]
    digests = [part for part in parts if part is not None]
    if len(digests) < len(parts):
        return None
    shape = repr((game.state_dims, game.control_dims, game.horizon, game.subsystems is None))
    return b"".join([*digests, shape.encode()])     # every digest is 32 bytes long


class Kernels:
    """The compiled functions of one game, each over a whole trajectory.

    ``times`` is the (T+1,) array of step indices ``start + arange(T+1)``; a
    trajectory is ``xs`` (T+1, n), ``us`` (T, m).
    """

    def __init__(self, game: NonlinearGame) -> None:
        jax, jnp = require_jax()
        f, stage, terminal = game.dynamics, game.stage_costs, game.terminal_costs
        rollout = _rollout_kernel(f)
        approximate = _approximate_kernel(game)
        curvature = _curvature_kernel(game)
        strategy = _nash_kernel(game)

        def second_order(xs: Any, us: Any, times: Any, gains: Any) -> tuple[Approximation, Any]:
            """:func:`approximate`'s output and the curvature term under the feedback
            ``gains`` that rolled out (xs, us): one compiled call an iteration."""
            approximation = approximate(xs, us, times)
            return approximation, curvature(xs, us, times,
                                            closed_loop_costates(approximation, gains))

        def iterate(x0: Any, xs: Any, us: Any, times: Any, gains: Any, second: Any,
                    damping: Any, levels: Any, first: Any, steps: Any,
                    trust_region: Any) -> IterationOutcome:
            """One iteration of the iterative LQ games on raw arrays (ilq.solve_ilq_game):
            the approximation about (xs, us), with the dynamics' second-order term under
            ``gains`` where ``second``; the LQ game's strategy (:func:`_nash_kernel`); the
            rollouts of the line search at every step size of ``steps`` at once, with
            whether each stays finite and within the trust region."""
            approximation = approximate(xs, us, times)
            H = approximation.H + jax.lax.cond(second, lambda: curvature(
                xs, us, times, closed_loop_costates(approximation, gains)),
                lambda: jnp.zeros_like(approximation.H))
            approximation = approximation._replace(H=H)
            level, Gamma, alpha, settled = strategy(approximation, damping, levels, first)
            new_xs, new_us = jax.vmap(lambda step: rollout(x0, xs, us, Gamma, alpha, step,
                                                           times))(steps)
            within = (jnp.all(jnp.isfinite(new_xs), axis=(1, 2))
                      & (jnp.max(jnp.abs(new_xs - xs), axis=(1, 2)) <= trust_region))
            costs = approximation.c.sum(axis=1) + approximation.cT
            return IterationOutcome(Gamma, alpha, level, settled, costs, new_xs, new_us,
                                    within, approximation)

        self.iterate = saved_program("iterate", jax.jit(iterate), partial(_fingerprint, game),
                                     (IterationOutcome, Approximation))
        self.rollout = jax.jit(rollout)
        self.second_order = jax.jit(second_order)
        self.costs = jax.jit(_costs_kernel(stage, terminal))
        self.approximate = jax.jit(approximate)
        self.step = jax.jit(f)
        self.point = jax.jit(lambda x, u, t, T: (f(x, u, t), tuple(lc(x, u, t) for lc in stage),
                                                 tuple(tc(x, T) for tc in terminal)))
        self.stage_costs = tuple(jax.jit(lc) for lc in stage)
        self.terminal_costs = tuple(jax.jit(tc) for tc in terminal)
