"""The fused Monte Carlo of the nonlinear closed loop: a chunk of rollouts as one compiled
program, the twin of :mod:`sparselqg.nonlinear.closed_loop`'s step-by-step engine
(tests/test_nonlinear_closed_loop.py holds them to the same numbers).

Step t of the program is :func:`sparselqg.online.filter_step` for every agent on the
whole chunk (the update with the scheduled rows, eq. post_x_update; the estimated
control, eq. estimated_control; the prediction, eq. prior_x_update), then the true
control (each player's slice of its own agent's estimate, eq. actual_control), the
stage cost and the true state's step. What makes it fast on a CPU, where a step's
arrays are small and XLA's cost is per operation: the dynamics of the true state and
of every agent's prediction are one call on the stacked batch; the trajectories are
returned only when kept; the chunk's normals are drawn in one call per stream. The
chunk loop (:func:`play_fused`) draws the next chunk's normals while a chunk plays and
sends the chunks round JAX's devices. On one core the engine removes the step-by-step
engine's per-step Python and dispatch only, not the compiled dynamics, sensors and
normals that both play (on the formation at most 2.1× for the statistical design:
BENCHMARKS.md, issue 30, fused engine, fourth pass).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache, partial
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..simulate.streams import STREAM_BLOCK, block_streams
from ._jax import require_jax
from .iterated import traced_refinement

if TYPE_CHECKING:
    from .game import NonlinearGame
    from .sensors import NonlinearObservations

__all__ = ["BatchedGame", "batched_game", "Gate", "ChunkPlay", "Tallies", "fused_program",
           "draw_chunk", "chunk_blocks", "chunk_inputs", "play_fused"]


class BatchedGame:
    """A game's compiled functions (:attr:`NonlinearGame.kernels`, compiled once per
    game) over a batch of rollouts: ``f``, ``stage_fn``, ``terminal_fn`` traceable for
    a larger program, ``step``, ``stage``, ``terminal`` compiled alone, and
    ``state_jacobian`` of one state."""

    def __init__(self, game: NonlinearGame) -> None:
        jax, jnp = require_jax()
        kernels = game.kernels

        # ``Any`` in the traced functions of this module: JAX tracers (JAX ships no
        # types this package's checks can read)
        def stage(x: Any, u: Any, t: Any) -> Any:
            return jnp.stack([cost(x, u, t) for cost in kernels.stage_costs])

        def terminal(x: Any, t: Any) -> Any:
            return jnp.stack([cost(x, t) for cost in kernels.terminal_costs])
        self.f = jax.vmap(kernels.step, in_axes=(0, 0, None))
        self.stage_fn = jax.vmap(stage, in_axes=(0, 0, None))
        self.terminal_fn = jax.vmap(terminal, in_axes=(0, None))
        self.step = jax.jit(self.f)
        self.stage = jax.jit(self.stage_fn)
        self.terminal = jax.jit(self.terminal_fn)
        self.state_jacobian = jax.jit(jax.jacfwd(kernels.step, argnums=0))


@lru_cache(maxsize=16)
def batched_game(game: NonlinearGame) -> BatchedGame:
    """The game's :class:`BatchedGame`, built once per game."""
    return BatchedGame(game)


@dataclass(frozen=True)
class Gate:
    """An agent's gate on its nonlinear sensors' innovations
    (:func:`sparselqg.nonlinear.estimation.design_gates`): sensor ρ's normalised
    innovation at step t, :math:`d_\\rho = \\nu_\\rho^\\top S_{\\rho,t}^{-1} \\nu_\\rho`,
    beyond its limit γ_ρ shrinks its innovation onto the gate's boundary,
    :math:`\\nu_\\rho \\leftarrow \\nu_\\rho \\min(1, \\sqrt{\\gamma_\\rho / d_\\rho})`."""

    inverse: NDArray        # (T+1, p, p) the blocks S_ρ,t⁻¹ on the diagonal
    member: NDArray         # (p, P) row r belongs to sensor ρ
    limit: NDArray          # (P,) γ_ρ, infinite for a sensor that is not gated

    def apply(self, t: int, innovation: NDArray, xp: ModuleType = np) -> NDArray:
        """The gated innovation ``(..., p)`` at step t (``xp``: numpy or jax.numpy)."""
        statistic = (innovation * (innovation @ self.inverse[t])) @ self.member
        factor = xp.sqrt(xp.minimum(1.0, self.limit / xp.maximum(statistic, TINY)))
        return innovation * (factor @ self.member.T)


#: Where a normalised innovation is zero, the gate's factor is one (no 0/0).
TINY = 1e-300


@dataclass(frozen=True)
class ChunkPlay:
    """What every chunk of rollouts reads: the agents' models and gains, the noise
    factors (:func:`sparselqg.nonlinear.closed_loop.monte_carlo` builds it)."""

    models: list                     # N NonlinearModel
    gains: list                      # N x (T+1, n, p_i)
    columns: list                    # N x (T+1) scheduled rows
    information: NDArray | None      # (N, T+1, n, n) the inverses of design.Sigma_post
    sensing: NonlinearObservations
    compiled: BatchedGame
    start: int
    T: int
    x0_mean: NDArray
    prior_root: NDArray              # (r_0, n)
    V_root: list                     # N x (p_i, p_i) transposed Cholesky factors of V^i
    v_slices: list
    W_root: NDArray                  # (T, r_w, n)
    control_slices: list
    gates: list                      # N x Gate or None (no sensor gated)

    @property
    def noise_width(self) -> int:
        """The standard normals a rollout draws at a step: every agent's sensors, then W."""
        return self.v_slices[-1].stop + self.W_root.shape[1]


def draw_chunk(streams: list[np.random.Generator], block_rows: list[int], play: ChunkPlay
               ) -> tuple[NDArray, NDArray]:
    """The chunk's standard normals, ``x_0``'s ``(rows, r_0)`` and every step's
    ``(T+1, rows, k)``, each stream filling its block of rows in one call: a stream's
    numbers for x_0 and then for consecutive steps are consecutive in it, so these are
    the numbers of :func:`sparselqg.simulate.streams.noise_steps` (simulate's order)."""
    rows = sum(block_rows)
    x0 = np.empty((rows, play.prior_root.shape[0]))
    noise = np.empty((play.T + 1, rows, play.noise_width))
    begin = 0
    for stream, count in zip(streams, block_rows, strict=True):
        stream.standard_normal(out=x0[begin:begin + count])
        if len(streams) == 1:
            stream.standard_normal(out=noise)
        else:
            noise[:, begin:begin + count] = stream.standard_normal(
                (play.T + 1, count, play.noise_width))
        begin += count
    return x0, noise


def chunk_blocks(begin: int, stop: int) -> tuple[range, list[int]]:
    """The stream blocks (:data:`~sparselqg.simulate.streams.STREAM_BLOCK`) that
    rollouts ``begin`` to ``stop - 1`` draw from, and each block's rows among them."""
    blocks = range(begin // STREAM_BLOCK, -(-stop // STREAM_BLOCK))
    return blocks, [min(stop, (b + 1) * STREAM_BLOCK) - max(begin, b * STREAM_BLOCK)
                    for b in blocks]


@dataclass(frozen=True)
class Tallies:
    """Where a Monte Carlo's chunks write: each rollout's ``cost`` (R, N) and ``nees``
    (R, N, T+1) or None, the kept trajectories (``kept``, rollouts first), and the error
    ``sums`` (N, T+1, n) and ``squares`` (N, T+1, n, n) that every chunk adds to."""

    cost: NDArray
    nees: NDArray | None
    kept: dict[str, NDArray]
    sums: NDArray
    squares: NDArray


def play_fused(program: Callable[..., Any], play: ChunkPlay, root: int | list[int], chunk: int,
               tallies: Tallies) -> None:
    """Every chunk of ``chunk`` rollouts through ``program`` (:func:`fused_program`'s), into
    ``tallies``. JAX returns from a call before the program has run, so the next chunk's
    normals are drawn while chunks play (their draw releases the GIL), and the chunks go
    round JAX's devices (:func:`jax.local_devices`), one in flight on each: a device plays
    its programs one after the other, so with ``JAX_NUM_CPU_DEVICES=k`` (or
    ``jax.config.update("jax_num_cpu_devices", k)`` before JAX first runs) a Monte Carlo
    plays on k cores. The numbers do not depend on the device (the same compiled
    program)."""
    jax, _ = require_jax()
    devices = jax.local_devices()
    rollouts = tallies.cost.shape[0]
    size = min(chunk, rollouts)
    pending: deque[tuple[int, int, tuple]] = deque()
    for index, begin in enumerate(range(0, rollouts, chunk)):
        stop = min(begin + chunk, rollouts)
        inputs = chunk_inputs(play, root, begin, stop, size)      # while the devices play
        if len(pending) == len(devices):
            _collect(*pending.popleft(), tallies)
        device = devices[index % len(devices)]
        pending.append((begin, stop, program(*(jax.device_put(a, device) for a in inputs))))
    while pending:
        _collect(*pending.popleft(), tallies)


def chunk_inputs(play: ChunkPlay, root: int | list[int], begin: int, stop: int, size: int
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """The program's inputs for rollouts ``begin`` to ``stop - 1``: x_0 (size, n), the
    normals (T+1, size, k) and which rows are rollouts (size,), a short chunk padded with
    zeros to ``size`` rows (one compiled shape; the padding is out of the moments)."""
    blocks, block_rows = chunk_blocks(begin, stop)
    x0, noise = draw_chunk(block_streams(root, blocks), block_rows, play)
    rows = stop - begin
    if rows < size:
        x0 = np.concatenate([x0, np.zeros((size - rows, x0.shape[1]))])
        noise = np.concatenate([noise, np.zeros((noise.shape[0], size - rows,
                                                 noise.shape[2]))], axis=1)
    return x0 @ play.prior_root + play.x0_mean, noise, np.arange(size) < rows


def _collect(begin: int, stop: int, answer: tuple, tallies: Tallies) -> None:
    """Write one chunk's answer (:func:`fused_program`'s, its first ``stop - begin`` rows
    real) into ``tallies``, waiting for it."""
    cost, error_sum, error_square, chunk_nees, out = answer
    rows = stop - begin
    tallies.sums[:] += np.asarray(error_sum)
    tallies.squares[:] += np.asarray(error_square)
    if tallies.nees is not None:
        tallies.nees[begin:stop] = np.moveaxis(np.asarray(chunk_nees)[:, :rows], 0, -1)
    for key, value in out.items():
        tallies.kept[key][begin:stop] = np.moveaxis(np.asarray(value)[:, :rows], 0, 1)
    tallies.cost[begin:stop] = np.asarray(cost)[:rows]


def fused_program(play: ChunkPlay, keep: tuple[str, ...]) -> Callable[..., Any]:
    """The compiled program of a chunk: ``(x_0 (R, n), normals (T+1, R, k), valid (R,))
    -> (costs (R, N), error sums (N, T+1, n), their squares (N, T+1, n, n), NEES
    (T+1, R, N), kept)``, the sums over the ``valid`` rows only, ``kept`` the trajectories
    named in ``keep``: ``x`` (T+1, R, n), ``x_hat`` (T+1, R, N, n), ``u`` (T, R, m)."""
    jax, jnp = require_jax()
    T, N, start = play.T, len(play.models), play.start
    n_v = play.v_slices[-1].stop
    masks = [jnp.asarray(np.stack([np.isin(np.arange(g.shape[2]), play.columns[i][t])
                                   for t in range(T + 1)])) for i, g in enumerate(play.gains)]
    gains = [jnp.asarray(np.swapaxes(g, -1, -2)) for g in play.gains]     # (T+1, p_i, n)
    Gamma = jnp.asarray(np.swapaxes(play.models[0].Gamma, -1, -2))       # (T, n, m)
    alpha = jnp.asarray(play.models[0].alpha)
    information = None if play.information is None else jnp.asarray(play.information)
    V_root = [jnp.asarray(v) for v in play.V_root]
    W_root = jnp.asarray(play.W_root)
    kernels = play.sensing.kernels
    measure = [jax.vmap(h, in_axes=(0, None)) for h in kernels.h]
    residual = [jax.vmap(r, in_axes=(0, 0, None)) for r in kernels.residual]
    game = play.compiled
    gates = [None if g is None else Gate(*(jnp.asarray(a) for a in (g.inverse, g.member, g.limit)))
             for g in play.gates]
    refine = [None if model.iterated is None else traced_refinement(
        model.iterated, kernels.h[i], kernels.residual[i], masks[i], start)
        for i, model in enumerate(play.models)]

    def update(x: Any, priors: Any, noise: Any, t: Any) -> tuple[Any, Any, Any]:
        """Every agent's posterior (N, R, n), its errors and NEES (R, N) at step t."""
        estimates = []
        for i, (gate, refinement) in enumerate(zip(gates, refine, strict=True)):
            y = measure[i](x, start + t) + noise[:, play.v_slices[i]] @ V_root[i]
            nu = residual[i](y, priors[i], start + t)
            if gate is not None:
                nu = gate.apply(t, nu, jnp)
            read = jnp.where(masks[i][t], nu, 0.0)
            estimate = priors[i] + read @ gains[i][t]
            if refinement is not None:                # the iterated update of the read
                estimate = refinement(t, y, priors[i], estimate)
            estimates.append(estimate)
        estimates = jnp.stack(estimates)
        errors = x - estimates
        nees = (jnp.zeros(errors.shape[:2]) if information is None else
                jnp.einsum("ira,iab,irb->ir", errors, information[:, t], errors))
        return estimates, errors, nees.T

    def moments(errors: Any, valid: Any) -> tuple[Any, Any]:
        errors = jnp.where(valid[:, None], errors, 0.0)          # the padding adds nothing
        return errors.sum(axis=1), jnp.einsum("ira,irb->iab", errors, errors)

    def step(carry: tuple[Any, Any, Any], inputs: tuple[Any, Any], valid: Any
             ) -> tuple[tuple[Any, Any, Any], dict[str, Any]]:
        x, priors, cost = carry
        noise, t = inputs
        estimates, errors, nees = update(x, priors, noise, t)
        controls = -estimates @ Gamma[t] - alpha[t]                       # (N, R, m)
        u = jnp.concatenate([controls[i, :, part] for i, part in
                             enumerate(play.control_slices)], axis=1)
        rows = x.shape[0]
        moved = game.f(jnp.concatenate([x[None], estimates]).reshape(-1, x.shape[1]),
                       jnp.concatenate([u[None], controls]).reshape(-1, u.shape[1]),
                       start + t).reshape(N + 1, rows, -1)
        out = {"moments": moments(errors, valid), "nees": nees, "x": x,
               "x_hat": jnp.swapaxes(estimates, 0, 1), "u": u}
        kept = {key: out[key] for key in ("moments", "nees", *keep)}
        return (moved[0] + noise[:, n_v:] @ W_root[t], moved[1:],
                cost + game.stage_fn(x, u, start + t)), kept

    @jax.jit
    def run(x0: Any, noise: Any, valid: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        priors = jnp.broadcast_to(jnp.asarray(play.x0_mean), (N, *x0.shape))
        (x, priors, cost), out = jax.lax.scan(
            partial(step, valid=valid), (x0, priors, jnp.zeros((x0.shape[0], N))),
            (noise[:T], jnp.arange(T)))
        estimates, errors, nees = update(x, priors, noise[T], T)
        last = {"x": x, "x_hat": jnp.swapaxes(estimates, 0, 1)}
        sums, squares = (jnp.concatenate([a, b[None]]) for a, b in zip(
            out["moments"], moments(errors, valid), strict=True))
        kept = {key: (out[key] if key == "u" else jnp.concatenate([out[key], last[key][None]]))
                for key in keep}
        return (cost + game.terminal_fn(x, start + T), jnp.moveaxis(sums, 0, 1),
                jnp.moveaxis(squares, 0, 1), jnp.concatenate([out["nees"], nees[None]]), kept)
    return run

