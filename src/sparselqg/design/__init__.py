"""The offline design of every agent's sparse estimation gains (Algorithm 1).

The gains depend only on covariances, so the whole schedule
:math:`K^i_t` is computed once, before any game is played; Monte Carlo rollouts
then reuse it (:func:`sparselqg.simulate`). Per step t = 0..T:

1. prediction of the stacked error covariance (skipped at t = 0, where it is the
   common prior, convention 2; :mod:`sparselqg.covariance`);
2. for each agent, its own prior block :math:`\\Sigma^{i-}_t`, the optimal gain
   :math:`K^{i\\star}_t` (eq. alternating_kalman), the regularisation
   :math:`\\lambda^{i\\rho}_t`, the group lasso (eq. lasso_sparse_estimation) and the
   reset rule (eq. reset_rule) (:mod:`sparselqg.gains`, :mod:`sparselqg.lasso`);
3. the stacked Joseph-form update with the chosen gains (eq. post_cov_update).

:mod:`sparselqg.reference` writes these steps literally, as the paper does.
Here the loop is :func:`run_design`; what picks each agent's gain is a
function passed to it, so sensor schedules and refitted gains use exactly the
same propagation as the group-lasso design. Which code runs is the
``engine`` (:func:`resolve_engine`):

``"compiled"``
    the agents' steps compiled (:mod:`sparselqg._compiled`); where every agent
    shares one sensor layout, the native solver is used and the propagation is
    dense, the whole loop runs compiled
    (:func:`sparselqg._compiled.design_loop.lasso_design`);
``"numpy"``
    every step in numpy and scipy (no numba): the readable twin;
``"reference"``
    :func:`sparselqg.reference.design`, the literal Algorithm 1 (dense
    matrices, one agent at a time, the public functions);
``"auto"`` (default)
    ``"compiled"``.

All give the same decisions and, to round-off, the same numbers. The same
words (``"auto"``, ``"compiled"``, ``"numpy"``) choose the compiled twin wherever
there is one (the Nash recursion, the covariance steps, the group lasso), read by
one function, :func:`sparselqg._optional.resolve_engine_name`.

The package, one job a module (the names below are re-exported here):

``result``
    :class:`EstimatorDesign`, :class:`BatchGain`, :func:`made_for`,
    :func:`check_made_for`: what a design gives, imported without the loop;
``inputs``
    the checks of a design's inputs, and the one wording of an agent's error;
``batches``
    the agents in batches of one sensor layout (:func:`agent_batches`), the
    Theorem's bound collected along the loop;
``engine``
    :func:`resolve_engine`, the one place that decides which code runs;
``loop``
    :func:`run_design`, the design loop, and :func:`batch_prior`;
``lasso_step``
    the group lassos of a step, the guard on their decisions and the reset rule
    (:func:`~sparselqg.design.lasso_step.lasso_chooser`);
``compiled_loop``
    the driver of the whole loop compiled;
``penalty``
    the paper's and the whitened penalty, sensor costs, the mixed-noise warning;
``estimator``
    :func:`design_estimator`.
"""

from __future__ import annotations

from .batches import AgentBatch, agent_batches
from .engine import ENGINES, Engine, resolve_engine
from .estimator import design_estimator
from .inputs import problem_arguments
from .lasso_step import THREADED_AGENT_SIZE
from .loop import batch_prior, run_design
from .penalty import (
    MIXED_NOISE_RATIO,
    PENALTIES,
    check_sensor_costs,
    mixed_noise,
    warn_of_mixed_noise,
    whitened_observations,
)
from .result import MADE_FOR, STORABLE, BatchGain, EstimatorDesign, check_made_for, made_for

__all__ = [
    "EstimatorDesign",
    "made_for",
    "check_made_for",
    "BatchGain",
    "AgentBatch",
    "Engine",
    "ENGINES",
    "PENALTIES",
    "check_sensor_costs",
    "whitened_observations",
    "agent_batches",
    "resolve_engine",
    "design_estimator",
    "run_design",
    "batch_prior",
    # documented in their own modules, importable from here as before the split
    "MADE_FOR",
    "STORABLE",
    "MIXED_NOISE_RATIO",
    "THREADED_AGENT_SIZE",
    "mixed_noise",
    "warn_of_mixed_noise",
    "problem_arguments",
]
