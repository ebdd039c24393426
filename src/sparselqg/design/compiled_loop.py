"""The driver of the compiled design loop
(:func:`sparselqg._compiled.design_loop.lasso_design`): the same steps as
:func:`~sparselqg.design.run_design` with
:func:`~sparselqg.design.lasso_step.lasso_chooser`, for agents that share one
sensor layout, with the native solver and the dense propagation.

The compiled loop stops where some agent's problem is handed back (solved here,
:func:`~sparselqg.design.lasso_step.solve_handed_back`) or its reset decision is
uncertain (refused here, :func:`~sparselqg.design.lasso_step.check_decisions`),
and at the ends of the parts of the horizon (:data:`EIGEN_PARTS`): the
Theorem's eigen-solves of each part run in a thread beside the next.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .. import covariance
from .._parallel import start
from ..game import LQGame
from ..lasso import KKT_TOL, MAX_ITER, compiled
from ..nash import NashStrategy
from ..numerics import single_blas_thread
from .batches import AgentBatch, TheoremBound
from .inputs import naming, naming_row
from .lasso_step import check_decisions, rows_to_settle, solve_handed_back, warm_history
from .result import EstimatorDesign, finish

__all__ = ["EIGEN_PARTS", "compiled_design"]

#: Where a compiled design's steps are cut (shares of the horizon): the Theorem's
#: eigen-solves of each part run in a thread beside the next part, the last
#: part's after the loop. They take a fifth of a step's time alone, more beside
#: the loop; so the parts shrink, and the last one, which nothing hides, is short.
EIGEN_PARTS = (0.45, 0.75, 0.92)


def compiled_design(game: LQGame, strategy: NashStrategy, P0: np.ndarray, batch: AgentBatch,
                    lam: list[np.ndarray], r_th: float, store: Sequence[str],
                    store_stacked: bool, method: str) -> EstimatorDesign:
    """:func:`~sparselqg.design_estimator` with the native solver through the compiled
    loop, every agent in ``batch``, λ (T+1, P) per agent. The problems the compiled
    solver hands back are solved here."""
    from .._compiled import Settings
    from .._compiled.design_loop import lasso_design

    T, N = game.horizon, game.n_players
    dynamics, sensors = _kernel_inputs(game, strategy, batch, lam)
    theorem = TheoremBound([batch], T, N, r_th)
    out, history, step = _kernel_outputs(game, batch, bool(theorem.active), store,
                                         store_stacked)
    settings = Settings(float(r_th), KKT_TOL, MAX_ITER)
    given = np.zeros(N, dtype=bool)
    Sigma = covariance.initial_stacked_prior(P0, N)
    handed_back = [0]

    def run_until(t: int, t_stop: int) -> None:   # steps t..t_stop-1
        given[:] = False
        while (t := lasso_design(t, t_stop, Sigma, given, dynamics, sensors, settings,
                                 history, step, out)) < t_stop:
            handed_back[0] += _settle_step(t, step, batch, history, sensors.lam, r_th)
            given[:] = True           # every row of step t now has its minimiser's norms

    _run_in_parts(T, run_until, theorem, out.prior)

    # (N, T+1, ...): each agent's series, no copy
    def per_agent(x: np.ndarray) -> list | None:
        return list(x) if x.shape[0] else None

    # (T+1, N, ...) -> each agent's (T+1, ...)
    def agent_columns(x: np.ndarray) -> list:
        return [np.ascontiguousarray(x[:, i]) for i in range(N)]

    stacked_prior, stacked_post = ((out.stacked_prior, out.stacked_post) if store_stacked
                                   else (None, None))
    return finish(per_agent(out.K), per_agent(out.K_star),
                  per_agent(out.prior) if "Sigma_prior" in store else None,
                  per_agent(out.post), out.trace_prior, out.trace_post, out.norm_post,
                  agent_columns(out.used), agent_columns(sensors.lam), theorem.bound(),
                  stacked_prior, stacked_post, r_th, method,
                  ("compiled", "dense", handed_back[0]))


def _kernel_inputs(game: LQGame, strategy: NashStrategy, batch: AgentBatch,
                   lam: list[np.ndarray]) -> tuple[Any, Any]:
    """The compiled loop's :class:`~sparselqg._compiled.Dynamics` and
    :class:`~sparselqg._compiled.Sensors`, every array C-contiguous."""
    from .._compiled import Dynamics, Sensors

    def contiguous(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=float)

    # N × (T+1, ...) -> (T+1, N, ...), contiguous
    def agent_axis(series: list) -> np.ndarray:
        out = np.empty((series[0].shape[0], len(series), *series[0].shape[1:]))
        for j, x in enumerate(series):  # (np.stack copies a series constant in time,
            out[:, j] = x               # stride 0, twice as slowly)
        return out

    dynamics = Dynamics(contiguous(game.A), contiguous(game.B), contiguous(strategy.Gamma),
                        contiguous(game.W), covariance.control_starts(game.control_slices))
    # C order always: numba compiles the loop again for each layout it is given (a
    # constant λ's stride-0 series stacks in another one)
    stacked_lam = contiguous(np.stack(lam, axis=1))                   # (T+1, N, P)
    return dynamics, Sensors(agent_axis(batch.C), agent_axis(batch.V), stacked_lam,
                             batch.sizes, batch.identity)


def _kernel_outputs(game: LQGame, batch: AgentBatch, bounded: bool, store: Sequence[str],
                    store_stacked: bool) -> tuple[Any, Any, Any]:
    """What the compiled loop fills (:class:`~sparselqg._compiled.DesignOutputs`; the
    prior blocks also where the Theorem's eigen-solves read them, ``bounded``), the
    agents' warm-start rings and one step's buffers."""
    from .._compiled import DesignOutputs, StepBuffers

    T, n, N = game.horizon, game.n_states, game.n_players
    p, n_groups = batch.C[0].shape[1], len(batch.groups)

    # agent first: each agent's series one block
    def output(name: str, *shape: int, needed: bool = False) -> np.ndarray:
        kept = name in store or needed
        return np.zeros((N, T + 1, *shape)) if kept else np.zeros((0, 0, *shape))

    out = DesignOutputs(
        output("K", n, p), output("K_star", n, p),
        output("Sigma_prior", n, n, needed=bounded), output("Sigma_post", n, n),
        np.zeros((T + 1 if store_stacked else 0, n * N, n * N)),
        np.zeros((T + 1 if store_stacked else 0, n * N, n * N)),
        np.zeros((N, T + 1)), np.zeros((N, T + 1)), np.zeros((N, T + 1)),
        np.zeros((T + 1, N, n_groups), dtype=bool))
    step = StepBuffers(np.empty((N, n, p)), np.empty((N, p, p)), np.empty((N, n, p)),
                       np.empty((N, n_groups)), np.empty((N, n_groups)),
                       np.empty(N, dtype=np.int64), np.empty(N))
    return out, warm_history(N, n, p, n_groups), step


def _settle_step(t: int, step: Any, batch: AgentBatch, history: Any, lam: np.ndarray,
                 r_th: float) -> int:
    """Step t's rows that the compiled loop stopped at: an uncertain decision raises
    (with the compiled test that flagged it), a problem handed back is solved here
    and remembered in ``history``. Returns how many were handed back."""
    with naming_row(batch.agents, t):
        uncertain, pending = rows_to_settle(step.status)
    for j in uncertain:
        check_decisions(batch.agents[j], t, step.lasso_norms[j], step.star_norms[j], r_th,
                        step.condition[j], compiled().uncertain_decision)
    for j in pending:
        with naming(batch.agents[j], t):
            step.lasso_norms[j] = solve_handed_back(history, j, step.M[j], step.S[j],
                                                    batch.groups, lam[t, j])
    return len(pending)


def _run_in_parts(T: int, run_until: Callable[[int, int], None], theorem: TheoremBound,
                  prior: np.ndarray) -> None:
    """Steps 0..T in the parts of :data:`EIGEN_PARTS`, on one BLAS thread; nothing in
    the loop reads the eigen-solves: those of each part run in a thread beside the
    next part, the last part's after the loop."""
    from .._compiled.blas import LAPACK_AVAILABLE
    from .._compiled.design_loop import prior_extremes

    # the Theorem's eigen-solves of steps t_lo..t_hi-1
    def extremes(t_lo: int, t_hi: int) -> Callable[[], Any]:
        if LAPACK_AVAILABLE:            # numpy's LAPACK: beside SciPy's at full speed
            return lambda: prior_extremes(prior, theorem.identity, t_lo, t_hi,
                                          theorem.Sigma_extremes)

        def observe() -> None:
            for t in range(t_lo, t_hi):
                theorem.observe(t, prior[:, t])
        return observe

    bounds = sorted({0, T + 1, *(min(T, max(1, round((T + 1) * x))) for x in EIGEN_PARTS)})
    parts = list(itertools.pairwise(bounds))
    beside = []
    with single_blas_thread():
        try:
            for index, (lo, hi) in enumerate(parts):
                run_until(lo, hi)
                if theorem.active and index + 1 < len(parts):
                    beside.append(start(extremes(lo, hi)))
                elif theorem.active:
                    extremes(lo, hi)()
        finally:
            for future in beside:           # they end before anything is raised or read
                future.exception()
        for future in beside:
            future.result()
