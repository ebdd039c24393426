"""How far a strategy is from a local feedback Nash equilibrium, found independently.

For each player i, with the other players on their affine feedback strategies
:math:`u^j_t = \\bar u^j_t - \\Gamma^j_t (x_t - \\bar x_t) - \\alpha^j_t`, player i's
problem is a single-player optimal control problem. A single-player iLQR
(written here, sharing nothing with the game solver: its own closed-loop
derivatives, Riccati pass, Levenberg-Marquardt damping and line search on the
true cost) searches it from player i's controls under the strategy; the
certificate is the cost decrease it finds, relative to the player's cost. The
first-order residual is the gradient of player i's cost in its own control
sequence, by reverse-mode differentiation through the closed-loop rollout.
Both are zero at a local feedback Nash equilibrium; a strategy that is not one
shows a decrease for some player.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_float_array, check_finite
from ..errors import DimensionError, NotFiniteError, SparseLQGError
from ._arguments import check_count, check_start
from ._jax import require_jax
from .game import NonlinearGame

__all__ = ["Certificate", "certify"]

#: Relative cost decrease below which the best response stops.
RELATIVE_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Certificate:
    """The best-response certificate of a strategy.

    Attributes
    ----------
    improvement : (N,) ndarray
        Each player's cost decrease by its best response, relative to
        ``max(|J_i|, 1e-12)``, where J_i is its cost under the strategy.
    absolute : (N,) ndarray
        The same decreases, in cost units.
    costs, best_response_costs : (N,) ndarray
        J_i under the strategy, and under player i's best response.
    stationarity : (N,) ndarray
        ``max |∂J_i/∂u^i_t|`` over steps and components, the others on their feedback.
    iterations : (N,) ndarray of int
        The best responses' iLQR iterations.
    """

    improvement: np.ndarray
    absolute: np.ndarray
    costs: np.ndarray
    best_response_costs: np.ndarray
    stationarity: np.ndarray
    iterations: np.ndarray

    @property
    def worst(self) -> float:
        """The largest relative improvement over players."""
        return float(np.max(self.improvement))


_KERNELS: weakref.WeakKeyDictionary[NonlinearGame, Any] = weakref.WeakKeyDictionary()


def _kernels(game: NonlinearGame) -> dict[str, Any]:
    """The closed-loop functions of ``game``, compiled once. ``mask`` (m,) is 1 on the
    responding player's controls, ``weights`` (N,) its one-hot row: one compilation
    serves every player."""
    if game in _KERNELS:
        return _KERNELS[game]
    jax, jnp = require_jax()
    f, stage, terminal = game.dynamics, game.stage_costs, game.terminal_costs

    # traced by JAX: every argument and value is a JAX array (or a tuple of them)
    def joint(x: Any, v: Any, t: Any, policy: Any, mask: Any) -> Any:
        xb, ub, G, a = policy
        return mask * v + (1.0 - mask) * (ub - G @ (x - xb) - a)

    def step(x: Any, v: Any, t: Any, policy: Any, mask: Any) -> Any:
        return f(x, joint(x, v, t, policy, mask), t)

    def running(x: Any, v: Any, t: Any, policy: Any, mask: Any, weights: Any) -> Any:
        u = joint(x, v, t, policy, mask)
        return sum(w * lc(x, u, t) for w, lc in zip(weights, stage, strict=True))

    def final(x: Any, t: Any, weights: Any) -> Any:
        return sum(w * tc(x, t) for w, tc in zip(weights, terminal, strict=True))

    def rollout(x0: Any, xs: Any, vs: Any, k: Any, K: Any, eps: Any, times: Any, policy: Any,
                mask: Any) -> tuple[Any, Any]:
        """Play v_t = vs_t + eps·k_t + K_t(x_t - xs_t) against the others' feedback;
        returns the states and the joint controls."""
        def one(x: Any, inputs: Any) -> tuple[Any, tuple[Any, Any]]:
            xr, vr, kt, Kt, t, *pol = inputs
            v = vr + eps * kt + Kt @ (x - xr)
            # the joint control: v on the responding player's entries, the others' feedback
            return step(x, v, t, pol, mask), (x, joint(x, v, t, pol, mask))
        last, (x_all, v_all) = jax.lax.scan(one, x0, (xs[:-1], vs, k, K, times[:-1], *policy))
        return jnp.vstack([x_all, last[None]]), v_all

    def total(x0: Any, vs: Any, times: Any, policy: Any, mask: Any, weights: Any) -> Any:
        def one(x: Any, inputs: Any) -> tuple[Any, Any]:
            v, t, *pol = inputs
            return step(x, v, t, pol, mask), running(x, v, t, pol, mask, weights)
        last, stage_costs = jax.lax.scan(one, x0, (vs, times[:-1], *policy))
        return jnp.sum(stage_costs) + final(last, times[-1], weights)

    def derivatives(xs: Any, vs: Any, times: Any, policy: Any, mask: Any,
                    weights: Any) -> tuple[Any, ...]:
        """The closed loop's Jacobian and the running cost's gradient and Hessian in
        z = (x, v), one derivative each, split after."""
        n = xs.shape[1]

        def step_z(z: Any, t: Any, pol: Any) -> Any:
            return step(z[:n], z[n:], t, pol, mask)

        def running_z(z: Any, t: Any, pol: Any) -> Any:
            return running(z[:n], z[n:], t, pol, mask, weights)
        zs, ts = jnp.hstack([xs[:-1], vs]), times[:-1]
        F = jax.vmap(jax.jacfwd(step_z))(zs, ts, policy)
        g = jax.vmap(jax.grad(running_z))(zs, ts, policy)
        H = jax.vmap(jax.hessian(running_z))(zs, ts, policy)
        return (F[:, :, :n], F[:, :, n:], g[:, :n], g[:, n:], H[:, :n, :n], H[:, n:, n:],
                H[:, n:, :n], jax.grad(final)(xs[-1], times[-1], weights),
                jax.hessian(final)(xs[-1], times[-1], weights))

    kernels = {"rollout": jax.jit(rollout), "total": jax.jit(total),
               "gradient": jax.jit(jax.grad(total, 1)), "derivatives": jax.jit(derivatives)}
    _KERNELS[game] = kernels
    return kernels


def _backward(derivs: tuple[Any, ...], own: slice, damping: float,
              ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The single-player Riccati pass on player ``own``'s controls: feedforward k and
    gain K (zero outside ``own``) and the predicted decrease; None when a damped
    Hessian of the controls is not positive definite."""
    fx, fv, lx, lv, lxx, lvv, lvx, Vx, Vxx = (np.asarray(a) for a in derivs)
    T, n = fx.shape[0], fx.shape[1]
    m = fv.shape[2]
    k, K = np.zeros((T, m)), np.zeros((T, m, n))
    predicted = 0.0
    for t in range(T - 1, -1, -1):
        Fx, Fv = fx[t], fv[t][:, own]
        Qx = lx[t] + Fx.T @ Vx
        Qv = lv[t][own] + Fv.T @ Vx
        Qxx = lxx[t] + Fx.T @ Vxx @ Fx
        Qvv = lvv[t][own, own] + Fv.T @ Vxx @ Fv
        Qvx = lvx[t][own] + Fv.T @ Vxx @ Fx
        damped = 0.5 * (Qvv + Qvv.T) + damping * np.eye(Qvv.shape[0])
        try:
            L = np.linalg.cholesky(damped)
        except np.linalg.LinAlgError:
            return None
        solve = lambda rhs, L=L: np.linalg.solve(L.T, np.linalg.solve(L, rhs))  # noqa: E731
        kt, Kt = -solve(Qv), -solve(Qvx)
        k[t, own], K[t, own] = kt, Kt
        predicted += float(kt @ Qv)
        Vx = Qx + Kt.T @ Qvv @ kt + Kt.T @ Qv + Qvx.T @ kt
        Vxx = Qxx + Kt.T @ Qvv @ Kt + Kt.T @ Qvx + Qvx.T @ Kt
        Vxx = 0.5 * (Vxx + Vxx.T)
    return k, K, predicted


def _best_response(kern: dict[str, Any], x0: np.ndarray, xs: np.ndarray, vs: np.ndarray,
                   times: np.ndarray, policy: tuple[np.ndarray, ...], mask: np.ndarray,
                   weights: np.ndarray, own: slice, max_iterations: int) -> tuple[float, int]:
    """Player ``own``'s iLQR from (xs, vs): its cost at the end and the iterations."""
    J = float(kern["total"](x0, vs, times, policy, mask, weights))
    damping, iterations = 0.0, 0
    for iterations in range(1, max_iterations + 1):   # noqa: B007 (reported)
        derivs = kern["derivatives"](xs, vs, times, policy, mask, weights)
        pass_ = _backward(derivs, own, damping)
        while pass_ is None:
            damping = max(1e-6, 10.0 * damping)
            pass_ = _backward(derivs, own, damping)
        k, K, predicted = pass_
        if -predicted <= RELATIVE_TOLERANCE * max(abs(J), 1e-12):
            break
        eps, improved = 1.0, False
        for _ in range(30):
            new_x, new_v = (np.asarray(a) for a in kern["rollout"](
                x0, xs, vs, k, K, eps, times, policy, mask))
            new_J = float(kern["total"](x0, new_v, times, policy, mask, weights))
            if np.isfinite(new_J) and new_J < J:
                improved = True
                break
            eps *= 0.5
        if not improved:
            if damping > 1e8:
                break
            damping = max(1e-6, 10.0 * damping)     # a shorter, more cautious step
            continue
        # the line search above runs at least once: its last try is defined
        decrease, J, xs, vs = J - new_J, new_J, new_x, new_v  # type: ignore[possibly-undefined]
        damping *= 0.1 if damping > 1e-6 else 0.0
        if decrease <= RELATIVE_TOLERANCE * max(abs(J), 1e-12):
            break
    return J, iterations


#: The arrays of a strategy that :func:`certify` reads, and their shapes in (T, m, n).
STRATEGY_SHAPES = {"x": lambda T, m, n: (T + 1, n), "u": lambda T, m, n: (T, m),
                   "Gamma": lambda T, m, n: (T, m, n), "alpha": lambda T, m, n: (T, m)}


def _strategy(game: NonlinearGame, result: Any) -> tuple[dict[str, np.ndarray], int]:
    """``result``'s arrays (real, finite, of the game's shapes) and its start, checked."""
    missing = [key for key in (*STRATEGY_SHAPES, "start") if not hasattr(result, key)]
    if missing:
        raise SparseLQGError(f"certify: result must be an ILQResult (or have x, u, Gamma, "
                             f"alpha and start), got {type(result).__name__} without "
                             f"{', '.join(missing)}")
    T, m, n = game.horizon, game.n_controls, game.n_states
    arrays = {}
    for key, shape_of in STRATEGY_SHAPES.items():
        value = as_float_array(f"certify: result.{key}", getattr(result, key))
        if value.shape != shape_of(T, m, n):
            raise DimensionError(f"certify: result.{key} has shape {value.shape}, expected "
                                 f"{shape_of(T, m, n)} (the game's T = {T}, m = {m}, n = {n})")
        check_finite(f"certify: result.{key}", value, time_axis=True)
        arrays[key] = value
    return arrays, check_start("certify", result.start, T)


def _check_certificate(certificate: Certificate) -> Certificate:
    """Refuse a certificate that is not finite, naming the player and the number."""
    for label, values in (("cost under the strategy", certificate.costs),
                          ("best response's cost", certificate.best_response_costs),
                          ("stationarity", certificate.stationarity)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise NotFiniteError(f"certify: player {bad[0]}'s {label} is not finite "
                                 f"({values[bad[0]]}): the strategy or its derivatives leave "
                                 "the floats from x0, so nothing can be certified")
    return certificate


def certify(game: NonlinearGame, x0: ArrayLike, result: Any, *,
            max_iterations: int = 200) -> Certificate:
    """The certificate of ``result``'s strategy (an :class:`ILQResult`, or anything
    with ``x, u, Gamma, alpha`` and ``start``) from ``x0``; see the module docstring.

    The arguments are checked as :func:`~sparselqg.nonlinear.solve_ilq_game` checks
    its own (the game's functions evaluated at x0 included); a certificate that is not
    finite (a strategy whose cost overflows from x0) is refused
    (:class:`~sparselqg.errors.NotFiniteError`), never returned."""
    if not isinstance(game, NonlinearGame):
        raise SparseLQGError(f"certify needs a NonlinearGame, got {type(game).__name__}")
    max_iterations = check_count("certify", "max_iterations", max_iterations)
    arrays, start = _strategy(game, result)
    x0 = game.check_point(x0, arrays["u"][0], start)
    kern = _kernels(game)
    T, m, N = game.horizon, game.n_controls, game.n_players
    times = np.arange(start, start + T + 1)
    policy = (arrays["x"][:-1], arrays["u"], arrays["Gamma"], arrays["alpha"])
    nobody, no_step = np.zeros(m), np.zeros((T, m))
    # the strategy played by everyone: its trajectory and controls
    with np.errstate(over="ignore", invalid="ignore"):   # a non-finite answer is refused
        xs, vs = (np.asarray(a) for a in kern["rollout"](
            x0, arrays["x"], no_step, no_step, np.zeros((T, m, game.n_states)), 0.0,
            times, policy, nobody))
        costs, best, stationarity, iterations = (np.zeros(N) for _ in range(4))
        for i, own in enumerate(game.control_slices):
            mask, weights = np.zeros(m), np.eye(N)[i]
            mask[own] = 1.0
            costs[i] = float(kern["total"](x0, vs, times, policy, mask, weights))
            gradient = np.asarray(kern["gradient"](x0, vs, times, policy, mask, weights))
            stationarity[i] = float(np.max(np.abs(gradient[:, own])))
            best[i], iterations[i] = _best_response(kern, x0, xs, vs, times, policy, mask,
                                                    weights, own, max_iterations)
        absolute = costs - best
        improvement = absolute / np.maximum(np.abs(costs), 1e-12)
    return _check_certificate(Certificate(improvement, absolute, costs, best, stationarity,
                                          iterations.astype(int)))
