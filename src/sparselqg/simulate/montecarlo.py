"""Batched Monte Carlo play of the LQG game with distributed estimation (Algorithm 1):
:func:`simulate`, the recursion of :mod:`sparselqg.simulate`'s docstring on chunks
of rollouts, each chunk from its own random streams (:mod:`.streams`), every step
a few matrix products of the folded maps (:mod:`.step_maps`).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._checks import first_non_finite, physical_memory
from .._parallel import run_in_turn, threads
from ..errors import NotFiniteError, SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy
from ..numerics import SINGLE_THREAD_SIZE, single_blas_thread
from ..observation import Observations
from ..problem import Problem
from .play import Play, check_count, validate_play
from .rollouts import KEEPABLE, Rollouts
from .step_maps import StepMaps, step_maps
from .streams import STREAM_BLOCK, block_streams, draw_normals, noise_steps, root_entropy

__all__ = ["simulate", "DEFAULT_CHUNK_SIZE"]

#: Rollouts simulated at once unless ``chunk_size`` says otherwise. The matrices
#: are tiny, so larger chunks gain nothing, and they make a multithreaded BLAS
#: spread each product over threads, which is several times slower on a busy machine.
DEFAULT_CHUNK_SIZE = STREAM_BLOCK


def _check_keep(keep: Any) -> tuple[str, ...]:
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


def _quadratic_cost(z: np.ndarray, weight: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """Every player's :math:`\\tfrac12 z^\\top H^i z + h^{i\\top} z` for a batch ``z (R, k)``."""
    rows, k = z.shape
    weighted = (z @ weight).reshape(rows, -1, k)          # (R, N, k): H^i z, all players
    return 0.5 * np.einsum("rik,rk->ri", weighted, z) + z @ linear


def _check_step(t: int, first_rollout: int,
                *quantities: tuple[str, np.ndarray, str | None]) -> None:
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


def _simulate_chunk(play: Play, maps: StepMaps, generators: list[np.random.Generator],
                    block_rows: list[int], store: dict[str, Any],
                    watch: int | None = None) -> np.ndarray:
    """Play ``sum(block_rows)`` rollouts; return their (rows, N) costs and write the
    kept trajectories into ``store``, views of the results indexed time first
    (``x (T+1, rows, n)``, ``x_hat (T+1, N, rows, n)``, ``u (T, rows, m)``, ``y``: per
    agent ``(T+1, rows, p_i)``), so that nothing is copied twice.

    Agents are batched on the leading axis of ``(N, rows, n+1)`` estimate arrays
    (the last column is the constant 1 of :class:`~.step_maps.StepMaps`), so each per-agent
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

    x0_noise = draw_normals(generators, block_rows, np.empty((rows, maps.prior_root.shape[0])))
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
    draws = noise_steps(generators, block_rows, (rows, maps.n_v + maps.n_w), T + 1)
    for t, noise in enumerate(draws):
        xi_v, xi_w = noise[:, :maps.n_v], noise[:, maps.n_v:]
        # eqs. prior_x_update and post_x_update (see step_maps), y = C x + v.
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
             observations: Observations | None = None, design: Any = None,
             x0_mean: ArrayLike | None = None, prior_cov: ArrayLike | None = None,
             n_rollouts: int | None = None, seed: int | np.random.Generator | None = None, *,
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
    play = validate_play(game, strategy, observations, design, x0_mean, prior_cov)
    n_rollouts = check_count("n_rollouts", n_rollouts)
    if chunk_size is None:
        chunk_size = DEFAULT_CHUNK_SIZE
    chunk_size = check_count("chunk_size", chunk_size)
    chunk_size = -(-chunk_size // STREAM_BLOCK) * STREAM_BLOCK
    keep = _check_keep(keep)
    root = root_entropy(seed)
    _check_constants(play.c)
    maps = step_maps(play)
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


def _allocate_results(play: Play, n_rollouts: int, keep: tuple[str, ...]
                      ) -> tuple[np.ndarray, dict[str, Any]]:
    """The (R, N) costs and the kept trajectories, or an error saying how much memory
    they need when that cannot be had."""
    T, n, m, N = play.T, play.n, play.m, play.N
    shapes: dict[str, list[tuple[int, ...]]] = {
        "x": [(n_rollouts, T + 1, n)], "x_hat": [(n_rollouts, T + 1, N, n)],
        "u": [(n_rollouts, T, m)], "y": [(n_rollouts, T + 1, C.shape[1]) for C in play.C]}
    wanted: list[tuple[str, list[tuple[int, ...]]]] = [("cost", [(n_rollouts, N)])]
    wanted += [(key, shapes[key]) for key in KEEPABLE if key in keep]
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


def _allocated(wanted: list[tuple[str, list[tuple[int, ...]]]]
               ) -> dict[str, list[np.ndarray]] | None:
    """``{name: [np.empty(shape), ...]}`` for ``wanted``, or None when that cannot be
    had (a MemoryError, or a ValueError for more than an address space holds)."""
    try:
        return {key: [np.empty(shape) for shape in group] for key, group in wanted}
    except (MemoryError, ValueError):
        return None


def _play_chunks(play: Play, maps: StepMaps, root: int | list[int], n_rollouts: int,
                 chunk_size: int, keep: tuple[str, ...], cost: np.ndarray,
                 out: dict[str, Any], in_threads: bool) -> None:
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
    def chunk(start: int) -> None:
        # numpy's error state is per thread: the overflow is raised below
        with np.errstate(over="ignore", invalid="ignore"):
            _play_chunk(play, maps, root, start, min(start + chunk_size, n_rollouts), keep,
                        cost, out)

    run_in_turn([functools.partial(chunk, start) for start in range(0, n_rollouts, chunk_size)],
                threads() if in_threads else 1)


def _play_chunk(play: Play, maps: StepMaps, root: int | list[int], start: int, stop: int,
                keep: tuple[str, ...], cost: np.ndarray, out: dict[str, Any]) -> None:
    """Rollouts ``start`` to ``stop - 1`` (see :func:`_play_chunks`)."""
    blocks = range(start // STREAM_BLOCK, -(-stop // STREAM_BLOCK))
    block_rows = [min(stop, (b + 1) * STREAM_BLOCK) - b * STREAM_BLOCK for b in blocks]
    store = {key: out[key][start:stop].swapaxes(0, 1) for key in keep if key != "y"}
    if "x_hat" in store:                                   # (T+1, N, rows, n)
        store["x_hat"] = out["x_hat"][start:stop].transpose(1, 2, 0, 3)
    if "y" in keep:
        store["y"] = [y[start:stop].swapaxes(0, 1) for y in out["y"]]
    cost[start:stop] = _simulate_chunk(play, maps, block_streams(root, blocks), block_rows,
                                       store)
    kept = [store[key] for key in store if key != "y"] + store.get("y", [])
    if not all(np.isfinite(a).all() for a in (cost[start:stop], *kept)):
        _simulate_chunk(play, maps, block_streams(root, blocks), block_rows, store, watch=start)
        raise NotFiniteError(f"simulate: the results of rollouts {start} to {stop - 1} "
                             "are not finite")

