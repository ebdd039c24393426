"""The public design, :func:`design_estimator`: Algorithm 1's estimation part.

It checks its inputs once, computes λ once (sensor costs applied:
:func:`~sparselqg.design.penalty.costed_lambda`), resolves the engine once
(:func:`~sparselqg.design.resolve_engine`) and hands λ as arrays and the
:class:`~sparselqg.design.Engine` to the engine's code: the literal
:func:`sparselqg.reference.design`, the compiled loop
(:func:`~sparselqg.design.compiled_loop.compiled_design`) or the design loop with
the lasso chooser (:func:`~sparselqg.design.loop.design_loop`,
:func:`~sparselqg.design.lasso_step.lasso_chooser`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from .. import reference
from .._checks import check_r_th
from ..errors import SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy
from ..observation import Observations
from ..problem import Problem
from .batches import agent_batches
from .compiled_loop import compiled_design
from .engine import resolve_engine
from .inputs import check_consistent, check_prior, problem_arguments
from .lasso_step import lasso_chooser
from .loop import design_loop
from .penalty import (
    PENALTIES,
    costed_lambda,
    in_original_units,
    warn_of_mixed_noise,
    whitened_observations,
)
from .result import EstimatorDesign, check_store, stamped

__all__ = ["design_estimator"]


def design_estimator(game: LQGame | Problem, strategy: NashStrategy,
                     observations: Observations | None = None,
                     prior_cov: ArrayLike | None = None,
                     regularization: Any = None, r_th: float = 0.5,
                     solver: Literal["native", "clarabel"] = "native",
                     propagation: Literal["auto", "dense", "structured"] = "auto", *,
                     engine: Literal["auto", "compiled", "numpy", "reference"] = "auto",
                     store: Sequence[str] = ("K", "Sigma_prior", "Sigma_post"),
                     store_stacked: bool = False,
                     penalty: Literal["paper", "whitened"] = "paper",
                     sensor_costs: Sequence[ArrayLike] | None = None) -> EstimatorDesign:
    """Algorithm 1's estimation part: the sparse gains of every agent, offline.

    Parameters
    ----------
    game, strategy, observations
        The game, its feedback Nash strategy and every agent's observation model.
        ``game`` may be a :class:`~sparselqg.problem.Problem` (every Scenario is
        one), which brings the observations and ``prior_cov``: then pass the
        regularization by name, ``design_estimator(scenario, strategy,
        regularization=reg)`` (decision 46).
    prior_cov : (n, n) array_like
        :math:`\\Sigma^-_{x,1}`, the covariance of the initial state.
    regularization : callable ``(t, agent, strategy) -> λ``
        E.g. :class:`~sparselqg.ConstantRegularization` or
        :class:`~sparselqg.ControlAdaptiveRegularization`.
    r_th : float in (0, 1]
        The reset threshold of eq. reset_rule.
    solver : {"native", "clarabel"}
        The group-lasso solver (the paper uses Clarabel; both give one minimiser,
        convention 11).
    propagation : {"auto", "dense", "structured"}
        The stacked covariance's formulas (same mathematics): ``"dense"`` the
        paper's stacked matrices, :math:`O((nN)^3)` per step; ``"structured"`` the
        block formulas, :math:`O(n^3N^2)`; ``"auto"`` dense up to nN = 128, where
        two dense products cost less, structured above.
    engine : {"auto", "compiled", "numpy", "reference"}
        Which code runs (see :mod:`sparselqg.design`): ``"compiled"`` (numba; the
        whole loop compiled where the agents share one sensor layout, the solver
        is native and the propagation dense), ``"numpy"`` (no numba),
        ``"reference"`` (the literal Algorithm 1 of :mod:`sparselqg.reference`,
        dense, slow); ``"auto"`` is ``"compiled"``. The result records it
        (``engine``, ``propagation``, ``handed_back``).
    store : sequence of str
        Which per-step arrays to keep (``"K"``, ``"K_star"``, ``"Sigma_prior"``,
        ``"Sigma_post"``); traces, norms, decisions and bounds are always kept.
    store_stacked : bool
        Also keep the full stacked covariances (memory ``2(T+1)(nN)^2``).
    penalty : {"paper", "whitened"}
        What the group lasso penalises (docs/penalty.md): ``"paper"`` the gain
        blocks :math:`\\|K[\\rho]\\|_F` (eq. lasso_sparse_estimation), which depend on
        the sensors' units; ``"whitened"`` the gain on the measurements in units of
        their own noise, :math:`\\|K[\\rho]L_\\rho\\|_F` with :math:`L_\\rho` the Cholesky
        factor of :math:`V_{\\rho\\rho}`: the design of the whitened model
        (:func:`sparselqg.gains.whiten`), so rescaling a sensor's output changes no
        decision and no covariance. The reset rule then compares the whitened
        blocks, and the Theorem's bound is NaN unless the whitened
        :math:`L^{-1}C` is I (convention 12). ``K`` and ``K_star`` are returned in
        the original units.
    sensor_costs : sequence of N sequences of float, optional
        Per agent, a weight per sensor (> 0) that multiplies its λ (a radar may
        cost more than odometry), in either penalty.

    Returns
    -------
    EstimatorDesign

    Raises
    ------
    SolverError
        Naming the agent and the step, where no group-lasso answer passes the
        optimality check (:func:`sparselqg.lasso.check_residual`), or where
        :math:`C\\Sigma C^\\top + V` is so ill conditioned that round-off could
        flip a reset decision (:func:`sparselqg.gains.uncertain_decision`).
    """
    game, observations, prior_cov = problem_arguments(
        game, observations, prior_cov, who="design_estimator", then="regularization")
    if regularization is None:
        raise SparseLQGError("design_estimator: regularization is missing: pass one, e.g. "
                             "regularization=ConstantRegularization(50.0)")
    if penalty not in PENALTIES:
        raise SparseLQGError(f"penalty must be one of {list(PENALTIES)}, got {penalty!r}")
    r_th = check_r_th(r_th)
    check_consistent(game, observations, strategy)     # before the schedule reads them
    # λ once, of the user's observations (the adaptive rule reads them), costs applied
    lam, label = costed_lambda(regularization, strategy, observations, sensor_costs)
    if penalty == "paper":
        warn_of_mixed_noise(observations)
        design = _lasso_design(game, strategy, observations, prior_cov, lam, r_th, solver,
                               propagation, engine, store, store_stacked,
                               f"group lasso, {label}, solver {solver}")
        return stamped(design, game, strategy, observations, prior_cov)
    # the same design of the whitened model, tied to the user's observations
    whitened, inverses = whitened_observations(observations)
    method = f"group lasso (whitened), {label}, solver {solver}"
    design = _lasso_design(game, strategy, whitened, prior_cov, lam, r_th, solver,
                           propagation, engine, store, store_stacked, method)
    return stamped(in_original_units(design, inverses, method), game, strategy,
                   observations, prior_cov)


def _lasso_design(game: LQGame, strategy: NashStrategy, observations: Observations,
                  prior_cov: ArrayLike, lam: list[np.ndarray], r_th: float, solver: str,
                  propagation: str, engine: str, store: Sequence[str], store_stacked: bool,
                  method: str) -> EstimatorDesign:
    """The group-lasso design of these observations with the λ given, by the engine
    asked for (resolved once: :func:`~sparselqg.design.resolve_engine`)."""
    resolved = resolve_engine(engine, propagation, game, observations, solver)
    check_store(store)
    if resolved.name == "reference":
        design = reference.design(game, strategy, observations, prior_cov, lam, r_th, solver)
        return dataclasses.replace(design, method=method, penalty="paper")
    P0 = check_prior(prior_cov, game.n_states)
    batches = agent_batches(observations)
    if resolved.whole_loop:
        try:
            design = compiled_design(game, strategy, P0, batches[0], lam, r_th, store,
                                     store_stacked, method)
            return dataclasses.replace(design, penalty="paper")
        except np.linalg.LinAlgError:
            pass    # a covariance overflowed: the loop below names the step where it did
    choose = lasso_chooser(lam, r_th, solver, resolved)
    design = design_loop(game, strategy, observations, P0, choose, resolved, batches,
                         r_th=r_th, store=store, store_stacked=store_stacked, method=method)
    return dataclasses.replace(design, penalty="paper")
