"""The lasso step of the design: each batch's group lassos (eq.
lasso_sparse_estimation), the guard on their reset decisions and the reset rule
(eq. reset_rule), as the chooser :func:`lasso_chooser` of the design loop.

The compiled engine runs a batch's K*, closed forms and group lassos in one
compiled call per range of agents (:func:`sparselqg._compiled.lasso.lasso_batch`,
warm-started from each agent's recent problems: :func:`warm_history`); what it
cannot certify it hands back (:func:`rows_to_settle`) and the globalised numpy
solver settles here (:func:`solve_handed_back`). The numpy engine runs
:func:`sparselqg.lasso.solve_step`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from .._parallel import chunks, run_shared, threads
from ..errors import SolverError, SparseLQGError
from ..gains import (
    block_norms,
    in_solver_units,
    not_definite,
    reset_decisions,
    restore_blocks,
    uncertain_decision,
)
from ..lasso import (
    CLARABEL_ZERO,
    KKT_TOL,
    MAX_ITER,
    compiled,
    group_lasso_gain,
    solve_globalised,
    solve_step,
)
from .batches import AgentBatch
from .engine import Engine
from .inputs import naming
from .result import BatchGain

__all__ = ["WARM_HISTORY", "WELL_CONDITIONED", "THREADED_AGENT_SIZE", "RANGES_PER_THREAD",
           "lasso_chooser", "check_decisions", "rows_to_settle", "solve_handed_back",
           "warm_history", "AgentRings"]

#: How many solved problems per agent the lasso design remembers for warm starts.
WARM_HISTORY = 8


def warm_history(k: int, n: int, p: int, n_groups: int) -> Any:
    """Warm starts for the compiled lasso design (a
    :class:`~sparselqg._compiled.WarmHistory`): per agent of a batch, its last
    ``WARM_HISTORY`` problems (M, S and λ, each scaled to unit norm) and the group
    norms of their minimisers, in rings that the compiled step reads and fills.
    The solver starts from the most similar problem: observation models that
    cycle (the formation game's resets repeat every few steps) make the previous
    step a poor guess. A warm start changes the cost of a solve, never its result."""
    from .._compiled import WarmHistory

    return WarmHistory(np.zeros((WARM_HISTORY, k, p * p + n * p + n_groups)),
                       np.zeros((WARM_HISTORY, k, n_groups)), np.zeros(k, dtype=np.int64))


def solve_handed_back(history: Any, j: int, M: np.ndarray, S: np.ndarray,
                      groups: tuple, lam: np.ndarray) -> np.ndarray:
    """Agent j's problem that the compiled step handed back, solved by the
    globalised solver and remembered in ``history`` (if any); its minimiser's
    group norms."""
    M_units, S_units, lam_units = in_solver_units(M, S, lam)
    eta = solve_globalised(M_units, S_units, groups, lam_units).eta
    if history is not None:
        compiled().record(history.features, history.eta, history.filled, j, M, S, lam, eta)
    return eta


#: Up to this condition number of M, a reset decision round-off can flip is a tie
#: of the data (the block on its threshold), not the conditioning's doing.
WELL_CONDITIONED = 1e4


def check_decisions(agent: int, t: int, lasso_norms: np.ndarray, star_norms: np.ndarray,
                    r_th: float, condition: float,
                    find: Callable[..., int] = uncertain_decision) -> None:
    """Refuse a step whose reset decision round-off could flip
    (:func:`sparselqg.gains.uncertain_decision`): M = CΣCᵀ + V too ill
    conditioned for double precision to tell on which side of r_th‖K*[ρ]‖ the
    lasso gain's block lies."""
    rho = find(lasso_norms, star_norms, r_th, condition)
    if rho >= 0 and condition <= WELL_CONDITIONED:
        raise SolverError(
            f"agent {agent} at t={t}: sensor {rho}'s gain block lies on its reset threshold "
            f"r_th |K*[rho]| (eq. reset_rule) to within round-off (M = C Sigma C^T + V has a "
            f"condition number of only {condition:.1e}), so round-off decides whether the "
            f"sensor is used; a slightly different r_th or lambda decides it")
    if rho >= 0:
        raise SolverError(
            f"agent {agent} at t={t}: M = C Sigma C^T + V has a condition number up to "
            f"{condition:.1e}, so round-off decides whether sensor {rho}'s gain block "
            f"reaches r_th |K*[rho]| (eq. reset_rule); the design cannot be computed "
            f"reliably in double precision (a larger V or a smaller prior_cov helps)"
        )


def _settled_by_native(norms: np.ndarray, star_norms: np.ndarray, r_th: float,
                       M: np.ndarray, S: np.ndarray, groups: tuple,
                       lam: np.ndarray) -> np.ndarray:
    """Clarabel's group norms, or the native solver's (from them) where one lies
    within Clarabel's accuracy (``CLARABEL_ZERO`` of ‖K*‖_F) of its reset
    threshold: there the interior-point answer cannot say on which side it falls,
    and the exact answer then meets the round-off check like any native one."""
    margin = CLARABEL_ZERO * float(np.sqrt(np.sum(star_norms**2)))
    if np.all(np.abs(norms - r_th * star_norms) > margin):
        return norms
    M_units, S_units, lam_units = in_solver_units(M, S, lam)
    return solve_globalised(M_units, S_units, groups, lam_units, norms).eta


def _lasso_step(engine: Engine, solve_native: bool, Sigma_prior: np.ndarray, C: np.ndarray,
                V: np.ndarray, lam: np.ndarray, batch: AgentBatch,
                rings: AgentRings | None) -> tuple:
    """K*, the closed forms and (``solve_native``) the group lasso of a batch at one
    step, by the engine's code: :func:`sparselqg.lasso.solve_step` or its compiled
    twin, on the agents of each of ``rings`` (:class:`AgentRings`) in a thread of
    its own. Returns the step's arrays and the rows left to the caller."""
    if engine.name == "numpy":
        step = solve_step(Sigma_prior, C, V, lam, batch.groups, solve_lasso=False)
        return step.S, step.M, step.K_star, step.star_norms, step.lasso_norms.copy(), \
            step.condition, np.flatnonzero(step.pending)
    from .._compiled import StepBuffers

    assert rings is not None, "the compiled step has its rings (lasso_chooser makes them)"
    (k, n_groups), n, p = lam.shape, Sigma_prior.shape[1], C.shape[1]
    buffers = StepBuffers(np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p)),
                          np.empty((k, n_groups)), np.empty((k, n_groups)),
                          np.empty(k, dtype=np.int64), np.empty(k))
    lasso_batch = compiled().lasso_batch

    def agents(lo: int, hi: int, ring: Any) -> Callable[[], Any]:
        # first-axis slices: C-contiguous views, no copies
        return lambda: lasso_batch(Sigma_prior[lo:hi], C[lo:hi], V[lo:hi], lam[lo:hi],
                                   batch.sizes, solve_native, KKT_TOL, MAX_ITER, ring,
                                   StepBuffers(*(b[lo:hi] for b in buffers)),
                                   np.zeros(hi - lo, bool))

    run_shared([agents(lo, hi, ring) for (lo, hi), ring in zip(rings.ranges, rings.rings,
                                                                 strict=True)])
    _, pending = rows_to_settle(buffers.status)
    return (buffers.S, buffers.M, buffers.K_star, buffers.star_norms, buffers.lasso_norms,
            buffers.condition, pending)


#: From this size of one agent's problem (n·p entries of its gain) a batch's
#: agents are split over threads (:mod:`sparselqg._parallel`); below it a
#: thread's start costs more than the agents' steps.
THREADED_AGENT_SIZE = 1024


#: A batch's agents are split in this many ranges per thread: the threads take
#: them one at a time (:func:`sparselqg._parallel.run_shared`), so one that starts
#: late, or whose agents solve faster, takes more.
RANGES_PER_THREAD = 2


class AgentRings(NamedTuple):
    """A batch's agents in contiguous ranges, which the threads take one at a time,
    and each range's warm-start rings (:func:`warm_history`)."""

    ranges: list                  # (start, stop) per range
    rings: list                   # a WarmHistory per range

    @classmethod
    def new(cls, k: int, n: int, p: int, n_groups: int) -> AgentRings:
        parts = RANGES_PER_THREAD * threads() if n * p >= THREADED_AGENT_SIZE else 1
        ranges = chunks(k, parts)
        return cls(ranges, [warm_history(hi - lo, n, p, n_groups) for lo, hi in ranges])

    def of(self, j: int) -> tuple[Any, int]:
        """(the rings of agent j's range, j's row in them)."""
        for (lo, hi), ring in zip(self.ranges, self.rings, strict=True):
            if lo <= j < hi:
                return ring, j - lo
        raise IndexError(j)


def rows_to_settle(status: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one place where the compiled code's statuses become Python's: NOT_PD
    raises, and the rows UNCERTAIN (a decision round-off could flip:
    :func:`check_decisions` raises) and PENDING (handed back: solved here) are
    returned, in that order."""
    from .._compiled import NOT_PD, PENDING, UNCERTAIN

    if (status == NOT_PD).any():
        raise not_definite(int(np.argmax(status == NOT_PD)))
    return np.flatnonzero(status == UNCERTAIN), np.flatnonzero(status == PENDING)


def lasso_chooser(lam: list[np.ndarray], r_th: float, solver: str,
                  engine: Engine) -> Callable[..., BatchGain]:
    """The group-lasso gain with the reset rule, as a chooser for
    :func:`~sparselqg.design.run_design`, with every agent's λ (T+1, P_i), sensor
    costs applied (:func:`sparselqg.design.penalty.costed_lambda`).

    The design needs the decisions of eq. reset_rule, which the exact minimiser
    (convention 11: it is unique) determines. Per batch and step,
    :func:`_lasso_step` computes K*, settles the closed forms (K = 0 is optimal
    when every :math:`\\|2(SM)[\\rho]\\|_F \\le \\lambda_\\rho`; with every λ = 0 the
    minimiser is K*) and, compiled with the native solver, solves the rest
    exactly, warm-started from the agent's most similar recent problem. What it
    leaves (handed back, or every other problem with the numpy engine) is
    solved here by the globalised native solver, or, with ``solver="clarabel"``,
    by Clarabel. Then the decision guard and the reset rule (:mod:`sparselqg.gains`).
    """
    if solver not in ("native", "clarabel"):
        raise SparseLQGError(f"solver must be 'native' or 'clarabel', got {solver!r}")
    lam_of_batch = {}
    compiled_native = engine.name == "compiled" and solver == "native"
    find = compiled().uncertain_decision if engine.name == "compiled" else uncertain_decision

    def choose(t: int, batch: AgentBatch, Sigma_prior: np.ndarray, C: np.ndarray,
               V: np.ndarray, previous: AgentRings | None) -> BatchGain:
        key = batch.agents.tobytes()
        if key not in lam_of_batch:
            lam_of_batch[key] = np.stack([lam[i] for i in batch.agents], axis=1)
        lam_t = lam_of_batch[key][t]
        (k, n_groups), n, p = lam_t.shape, Sigma_prior.shape[1], C.shape[1]
        rings = previous
        if rings is None and engine.name == "compiled":
            rings = AgentRings.new(k, n, p, n_groups)
        S, M, K_star, star_norms, lasso_norms, condition, left = _lasso_step(
            engine, compiled_native, Sigma_prior, C, V, lam_t, batch, rings)
        for j in left:
            with naming(batch.agents[j], t):
                lasso_norms[j] = _settle(solver, rings, j, Sigma_prior[j], C[j], V[j], M[j],
                                         S[j], batch, lam_t[j], star_norms[j], r_th)
        for j in range(k):
            check_decisions(batch.agents[j], t, lasso_norms[j], star_norms[j], r_th,
                            condition[j], find)
        used = reset_decisions(lasso_norms, star_norms, r_th)
        K_reset = restore_blocks(K_star, used[:, batch.col_group])
        return BatchGain(K_reset, used, lam_t, K_star, rings,
                         len(left) if compiled_native else 0)

    return choose


def _settle(solver: str, rings: AgentRings | None, j: int, Sigma_prior: np.ndarray,
            C: np.ndarray, V: np.ndarray, M: np.ndarray, S: np.ndarray, batch: AgentBatch,
            lam: np.ndarray, star_norms: np.ndarray, r_th: float) -> np.ndarray:
    """The group norms of the minimiser of a batch's problem j that the step left:
    the globalised native solver's, or Clarabel's (settled by the native solver
    where they lie on a reset threshold)."""
    if solver == "native":
        ring, row = rings.of(j) if rings is not None else (None, 0)
        return solve_handed_back(ring, row, M, S, batch.groups, lam)
    K = group_lasso_gain(Sigma_prior, C, V, batch.groups, lam, solver="clarabel")
    return _settled_by_native(block_norms(K, batch.starts), star_norms, r_th, M, S,
                              batch.groups, lam)
