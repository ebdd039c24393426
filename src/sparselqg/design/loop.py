"""The design loop of Algorithm 1 over t = 0..T, with the gains picked by a chooser.

Per step: the agents' own prior blocks :math:`\\Sigma^{i-}_t` of the stacked
covariance, their gains from the chooser (a batch of agents of one sensor
layout at a time: :func:`sparselqg.design.lasso_step.lasso_chooser`, or a
sensor schedule's), the Joseph update (eq. post_cov_update) and the next
prediction (eq. prior_cov_update) by the engine's propagation
(:mod:`sparselqg.covariance`). Sensor schedules and refitted gains go through the
same loop as the group-lasso design (:func:`run_design`).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .. import covariance
from .._optional import EngineName, resolve_engine_name
from .._parallel import help_until, start
from ..errors import NotFiniteError, SparseLQGError
from ..gains import not_definite, prior_solve
from ..game import LQGame
from ..lasso import compiled
from ..nash import NashStrategy
from ..numerics import single_blas_thread
from ..observation import Observations
from .batches import AgentBatch, TheoremBound, agent_batches
from .engine import Engine, resolve_engine
from .inputs import check_consistent, check_prior, naming_row
from .result import BatchGain, EstimatorDesign, check_store, finish, stamped

__all__ = ["batch_prior", "run_design", "design_loop"]


def batch_prior(Sigma_prior: np.ndarray, C: np.ndarray, V: np.ndarray,
                engine: EngineName = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S, M and K* (eq. alternating_kalman) of a batch of agents,
    (k, n, n), (k, p, n), (k, p, p) -> (k, n, p), (k, p, p), (k, n, p), by
    :func:`sparselqg.gains.prior_solve` (``engine="numpy"``) or its compiled twin
    (``engine`` read by :func:`sparselqg._optional.resolve_engine_name`).

    Raises :func:`sparselqg.gains.not_definite` of the first row whose M is not
    positive definite in double precision.
    """
    if resolve_engine_name(engine) == "numpy":
        return prior_solve(Sigma_prior, C, V)[:3]
    k, n, p = Sigma_prior.shape[0], Sigma_prior.shape[1], C.shape[1]
    S, M, K_star = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p))
    definite = compiled().prior_batch(*(np.ascontiguousarray(x) for x in (Sigma_prior, C, V)),
                                      S, M, K_star, np.empty(k))
    if not definite.all():
        raise not_definite(int(np.argmin(definite)))
    return S, M, K_star


def run_design(game: LQGame, strategy: NashStrategy, observations: Observations,
               prior_cov: ArrayLike, choose: Callable[..., BatchGain], *,
               r_th: float = float("nan"), propagation: str = "auto", engine: str = "auto",
               store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
               store_stacked: bool = False, method: str = "") -> EstimatorDesign:
    """Propagate the stacked covariance with gains picked by ``choose``.

    ``choose(t, batch, Sigma_prior, C, V, states)`` gets a batch of agents that
    share their observation layout (:class:`~sparselqg.design.AgentBatch`), their
    prior blocks (k, n, n), observation matrices (k, p, n) and noise covariances
    (k, p, p) at step t, and what it returned as ``states`` for the same agents at
    the previous step (``None`` at t = 0), which lets a solver warm-start. It
    returns a :class:`~sparselqg.design.BatchGain`. ``propagation`` and ``engine``
    choose the covariance steps (:func:`~sparselqg.design.resolve_engine`;
    ``"reference"`` is refused here: the literal Algorithm 1 is
    :mod:`sparselqg.reference`).
    """
    check_consistent(game, observations, strategy)
    resolved = resolve_engine(engine, propagation, game, observations)
    if resolved.name == "reference":
        raise SparseLQGError("engine='reference' is the literal Algorithm 1 of the "
                             "group-lasso design (design_estimator); this design runs "
                             "'compiled' or 'numpy'")
    check_store(store)
    P0 = check_prior(prior_cov, game.n_states)
    design = design_loop(game, strategy, observations, P0, choose, resolved,
                         agent_batches(observations), r_th=r_th, store=store,
                         store_stacked=store_stacked, method=method)
    return stamped(design, game, strategy, observations, P0)


def design_loop(game: LQGame, strategy: NashStrategy, observations: Observations,
                P0: np.ndarray, choose: Callable[..., BatchGain], engine: Engine,
                batches: list[AgentBatch], *, r_th: float, store: Sequence[str],
                store_stacked: bool, method: str) -> EstimatorDesign:
    """The loop of :func:`run_design` with its inputs checked and the engine
    resolved (what :func:`~sparselqg.design_estimator` runs): on one BLAS thread
    where the propagation asks for it (:meth:`~sparselqg.covariance.Propagation.one_blas_thread`),
    else a batch's choice on one."""
    whole_single = engine.propagation.one_blas_thread(game.n_states * game.n_players)
    with single_blas_thread() if whole_single else contextlib.nullcontext():
        return _loop(game, strategy, observations, P0, choose, engine, batches, store,
                     store_stacked, r_th, method, whole_single)


@dataclass
class _Series:
    """What the loop fills: per agent (T+1, ...) series (None where not stored), the
    traces and norms (N, T+1), the stacked covariances where stored."""

    K: list | None
    K_star: list | None
    S_prior: list | None
    S_post: list | None
    used: list
    lam: list
    trace_prior: np.ndarray
    trace_post: np.ndarray
    norm_post: np.ndarray
    stacked_prior: np.ndarray | None
    stacked_post: np.ndarray | None
    blocks_prior: np.ndarray | None       # (T+1, N, n, n): the prior blocks, where stored
    handed_back: int = 0

    @classmethod
    def new(cls, T: int, n: int, p: list[int], P: list[int], store: Sequence[str],
            store_stacked: bool) -> _Series:
        N = len(p)

        def series(name: str, shape_of: Callable[[int], tuple]) -> list | None:
            return [np.zeros((T + 1, *shape_of(i))) for i in range(N)] if name in store \
                else None

        stacked = (lambda: np.zeros((T + 1, n * N, n * N))) if store_stacked else (lambda: None)
        return cls(series("K", lambda i: (n, p[i])), series("K_star", lambda i: (n, p[i])),
                   series("Sigma_prior", lambda i: (n, n)),
                   series("Sigma_post", lambda i: (n, n)),
                   [np.zeros((T + 1, P[i]), dtype=bool) for i in range(N)],
                   [np.zeros((T + 1, P[i])) for i in range(N)],
                   np.zeros((N, T + 1)), np.zeros((N, T + 1)), np.zeros((N, T + 1)),
                   stacked(), stacked(),
                   np.empty((T + 1, N, n, n)) if "Sigma_prior" in store else None)

    def record_gains(self, t: int, agents: np.ndarray, g: BatchGain) -> None:
        """Step t's decisions, λ and gains of a batch's agents."""
        for k, i in enumerate(agents):
            self.used[i][t], self.lam[i][t] = g.used[k], g.lam[k]
            if self.K is not None:
                self.K[i][t] = g.K[k]
            if self.K_star is not None:
                self.K_star[i][t] = g.K_star[k]
        self.handed_back += g.handed_back

    def record_prior(self, t: int, Sigma: np.ndarray, own: np.ndarray) -> None:
        """Step t's prior: the stacked one where stored, the agents' own blocks."""
        if self.stacked_prior is not None:
            self.stacked_prior[t] = Sigma
        self.trace_prior[:, t] = np.einsum("kaa->k", own)
        if self.blocks_prior is not None:
            self.blocks_prior[t] = own

    def record_posterior(self, t: int, own: np.ndarray) -> None:
        """Step t's posterior: the agents' own blocks, their traces and norms."""
        self.trace_post[:, t] = np.einsum("kaa->k", own)
        with np.errstate(over="ignore"):           # an overflowed norm is redone in finish
            self.norm_post[:, t] = np.linalg.norm(own, axis=(1, 2))
        if self.S_post is not None:
            for i in range(len(self.S_post)):
                self.S_post[i][t] = own[i]

    def finished(self, bound: np.ndarray, r_th: float, method: str,
                 engine: Engine) -> EstimatorDesign:
        """The design of the series filled (:func:`~sparselqg.design.result.finish`)."""
        blocks = self.blocks_prior          # kept where Sigma_prior is stored
        if self.S_prior is not None and blocks is not None:
            for i in range(len(self.S_prior)):
                self.S_prior[i][:] = blocks[:, i]
        return finish(self.K, self.K_star, self.S_prior, self.S_post, self.trace_prior,
                      self.trace_post, self.norm_post, self.used, self.lam, bound,
                      self.stacked_prior, self.stacked_post, r_th, method,
                      (engine.name, engine.propagation.formulas, self.handed_back))


def _step_chooser(choose: Callable[..., BatchGain], batches: list[AgentBatch],
                  series: _Series, N: int, whole_single: bool) -> Callable[..., Any]:
    """``choose_step(t, own)``: the gains of step t from the agents' prior blocks
    ``own`` (N, n, n), with their K, C and V (per agent, or stacked where one batch
    holds every agent in order); the step's rows of the stored series written."""
    states: list[object] = [None] * len(batches)
    one_batch = len(batches) == 1 and np.array_equal(batches[0].agents, np.arange(N))

    def choose_step(t: int, own: np.ndarray) -> tuple:
        gains, Cs, Vs = [None] * N, [None] * N, [None] * N
        last: tuple = ()                # the one batch's stacked K, C and V
        for b, batch in enumerate(batches):
            C_t, V_t = batch.at(t)
            with contextlib.nullcontext() if whole_single else single_blas_thread(), \
                    naming_row(batch.agents, t):
                g = choose(t, batch, own[batch.agents], C_t, V_t, states[b])
            states[b] = g.states
            series.record_gains(t, batch.agents, g)
            for k, i in enumerate(batch.agents):
                gains[i], Cs[i], Vs[i] = g.K[k], C_t[k], V_t[k]
            last = (g.K, C_t, V_t)
        return last if one_batch else (gains, Cs, Vs)

    return choose_step


def _loop(game: LQGame, strategy: NashStrategy, observations: Observations, P0: np.ndarray,
          choose: Callable[..., BatchGain], engine: Engine, batches: list[AgentBatch],
          store: Sequence[str], store_stacked: bool, r_th: float, method: str,
          whole_single: bool) -> EstimatorDesign:
    """The loop over t = 0..T: each step's gains are chosen beside the rest of the
    prediction as soon as its diagonal blocks (the agents' own) are final, and the
    Theorem's eigen-solves of a step beside the next prediction's diagonal blocks."""
    T, n, N = game.horizon, game.n_states, game.n_players
    series = _Series.new(T, n, [observations.C[i].shape[1] for i in range(N)],
                         [observations.n_sensors(i) for i in range(N)], store, store_stacked)
    theorem = TheoremBound(batches, T, N, r_th)
    choose_step = _step_chooser(choose, batches, series, N, whole_single)
    diagonal = np.arange(N)
    Sigma = covariance.initial_stacked_prior(P0, N)
    # the block formulas sum each block row while it is in cache: the overflow checks
    # then need no pass over the matrix
    row_sums = {"row_sums": np.zeros(N)} if engine.propagation.folds_update else {}
    observing = start(lambda: None)
    step: list[Any] = []                # the agents' prior blocks and their gains' future

    def begin_choice(prior: np.ndarray, t: int, step: list) -> None:
        # once the prior's diagonal blocks are final, the agents' gains need only
        # them (a copy): they are chosen beside the rest of the prediction
        own = prior.reshape(N, n, N, n)[diagonal, :, diagonal, :]          # (N, n, n)
        step.extend((own, start(functools.partial(choose_step, t, own))))

    begin_choice(Sigma, 0, step)
    for t in range(T + 1):
        own, choice = step
        series.record_prior(t, Sigma, own)
        gains, Cs, Vs = help_until(choice)        # this thread takes agents too
        observing.result()              # the previous step's, before this one starts
        # the eigen-solves of the bound need only the prior blocks: beside the next
        # prediction's diagonal blocks (the gains kept both cores busy)
        observing = start(functools.partial(theorem.observe, t, own))
        step = []
        model = (game.A[t], game.B[t], strategy.Gamma[t], game.W[t], game.control_slices) \
            if t < T else None
        Sigma, own = _posterior_and_prior(
            t, Sigma, own, (gains, Cs, Vs), model, engine.propagation, series,
            functools.partial(begin_choice, t=t + 1, step=step), row_sums)
        try:
            _check_step(t, Sigma, own, model is not None, engine.propagation.folds_update,
                        row_sums)
        except NotFiniteError:
            if step:
                step[1].exception()     # the gains end before the error is raised
            raise
        series.record_posterior(t, own)
    observing.result()
    return series.finished(theorem.bound(), r_th, method, engine)


def _posterior_and_prior(t: int, Sigma: np.ndarray, own: np.ndarray, chosen: tuple,
                         model: tuple | None, steps: covariance.Propagation, series: _Series,
                         on_diagonal: Callable, row_sums: dict
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Step t's update with the gains ``chosen`` (K, C, V) and the next step's
    prediction (none after the last step, ``model`` None): (the next prior, the
    agents' posterior blocks)."""
    gains, Cs, Vs = chosen
    n, N = own.shape[1], own.shape[0]
    if steps.folds_update:
        # the update folded into the next prediction (two products a block, not
        # four); the stacked posterior only if stored, and the agents' own blocks
        # after the prediction (the next gains need only its diagonal blocks)
        factors = covariance.posterior_factors(gains, Cs, Vs, steps.engine)
        if series.stacked_post is not None:
            series.stacked_post[t] = steps.update(Sigma.copy(), gains, Cs, Vs)
        prior_blocks = own
        if model is not None:
            Sigma = steps.predict(Sigma, *model, posterior=factors, on_diagonal=on_diagonal,
                                  **row_sums)
        return Sigma, covariance.posterior_blocks(prior_blocks, factors)
    Sigma = steps.update(Sigma, gains, Cs, Vs)
    covariance.check_overflow(Sigma, t, "posterior", n)
    if series.stacked_post is not None:
        series.stacked_post[t] = Sigma
    own = Sigma.reshape(N, n, N, n)[np.arange(N), :, np.arange(N), :]
    if model is not None:
        Sigma = steps.predict(Sigma, *model, on_diagonal=on_diagonal)
    return Sigma, own


def _check_step(t: int, Sigma: np.ndarray, own: np.ndarray, predicted: bool, folded: bool,
                row_sums: dict) -> None:
    """Raise :class:`~sparselqg.errors.NotFiniteError` where step t's posterior blocks
    (folded: not checked with the update) or the next prior overflowed."""
    N, n = own.shape[0], own.shape[1]
    if folded and not np.isfinite(own).all():
        covariance.check_overflow(own.reshape(N * n, n), t, "posterior", n)
    if predicted:
        covariance.check_overflow(Sigma, t + 1, "prior", n, **row_sums)
