"""sparselqg: LQG dynamic games with distributed sparse estimation.

Notation follows the paper (Qiu et al., "Linear-Quadratic Gaussian Games with
Distributed Sparse Estimation"). Time steps in code run t = 0..T (the paper's
t = 1..T+1); players, agents and sensors are counted from 0.

=====================  ===========================================================
code                   paper
=====================  ===========================================================
``A, B, W``            :math:`A_t, B_t, W_t` (joint dynamics and process noise)
``Q, q, R, r``         :math:`Q^i_t, q^i_t, R^i_t, r^i_t` (player i's cost)
``Gamma, alpha``       :math:`\\Gamma_t, \\alpha_t` (feedback Nash, u = -Γx - α)
``C, V``               :math:`C^i_t, V^i_t` (agent i's observation model)
``groups``             the partition of :math:`y^i_t` into :math:`P_i` sensors
``K``, ``K_star``      :math:`K^i_t` (after reset), :math:`K^{i\\star}_t` (eq. alternating_kalman)
``Sigma_prior``        :math:`\\Sigma^{i-}_t` (agent i's prior error covariance)
``Sigma_post``         :math:`\\Sigma^{i}_t` (agent i's posterior error covariance)
``lam``                :math:`\\lambda^{i\\rho}_t` (regularisation per sensor)
``r_th``               :math:`r_{\\mathrm{th}}` (reset ratio threshold)
``prior_cov``          :math:`\\Sigma^-_{x,1}`; ``x0_mean``: :math:`\\bar x_1`
=====================  ===========================================================

Where to look: :mod:`sparselqg.reference` is the paper's Algorithm 1 written
literally; :func:`design_estimator` computes the same design fast (``engine=``
``"compiled"``, ``"numpy"`` or ``"reference"``); ``docs/architecture.md`` maps
the modules in the order of the data flow.

Errors: every error the package raises is a :class:`SparseLQGError` (a
``ValueError``) or one of its kinds, ``DimensionError``, ``NotFiniteError``,
``NotSymmetricError``, ``NotPositiveDefiniteError``, ``ScenarioError`` and
``SolverError``, all importable from here and documented in
:mod:`sparselqg.errors`; the message names the field, the agent and the step.

Nonlinear games (:class:`NonlinearGame`, :func:`solve_ilq_game`, docs/nonlinear.md)
need JAX, an optional extra. Heavy libraries (scipy.linalg, numba, cvxpy,
matplotlib, dask, jax) load only when a function needs them, and the nonlinear
names when one is first used: ``import sparselqg`` loads numpy and the linear
games' modules alone (the package needs numpy and scipy).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import (
    _startup,  # noqa: F401  (first: the command's signal handlers)
    scenarios,
)
from ._version import __version__
from .design import EstimatorDesign, design_estimator
from .errors import (  # noqa: F401  (re-exported, outside __all__: see below it)
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    ScenarioError,
    SolverError,
    SparseLQGError,
)
from .gains import optimal_gain, reset_rule
from .game import LQGame
from .lasso import group_lasso_gain
from .nash import NashStrategy, best_response_residual, solve_feedback_nash
from .observation import Observations
from .online import AgentEstimator
from .regularization import ConstantRegularization, ControlAdaptiveRegularization
from .saved import load_design, load_strategy
from .simulate import Rollouts, expected_cost, simulate
from .theory import reset_guarantee_bound

if TYPE_CHECKING:  # imported on first use (__getattr__), typed as if imported here
    from .nonlinear import (
        Certificate,
        ILQResult,
        NonlinearGame,
        RecedingHorizonResult,
        certify,
        discretize,
        receding_horizon,
        solve_ilq_game,
    )

__all__ = [
    "LQGame",
    "NashStrategy",
    "solve_feedback_nash",
    "best_response_residual",
    "Observations",
    "optimal_gain",
    "group_lasso_gain",
    "reset_rule",
    "ConstantRegularization",
    "ControlAdaptiveRegularization",
    "reset_guarantee_bound",
    "EstimatorDesign",
    "design_estimator",
    "Rollouts",
    "simulate",
    "expected_cost",
    "AgentEstimator",
    "NonlinearGame",
    "discretize",
    "solve_ilq_game",
    "ILQResult",
    "certify",
    "Certificate",
    "receding_horizon",
    "RecedingHorizonResult",
    "load_design",
    "load_strategy",
    "scenarios",
    "__version__",
]
# The exceptions (imported above) are left out of __all__ on purpose: help(sparselqg)
# then lists the family once, in the docstring, not seven times with ValueError's
# inherited methods; they stay importable as sparselqg.SolverError and so on.

#: The public names of :mod:`sparselqg.nonlinear`, imported on first use: its ten
#: modules (and scipy.linalg through its sensors) would otherwise load with every
#: ``import sparselqg``, every command-line process included, most of which never
#: touch a nonlinear game.
_NONLINEAR_NAMES = frozenset({"Certificate", "ILQResult", "NonlinearGame",
                              "RecedingHorizonResult", "certify", "discretize",
                              "receding_horizon", "solve_ilq_game"})

if not TYPE_CHECKING:  # mypy reads the names' types from the imports above instead
    def __getattr__(name: str) -> object:
        """A name of ``_NONLINEAR_NAMES``, imported now (PEP 562) and kept here, so
        that the next use is an ordinary attribute."""
        if name not in _NONLINEAR_NAMES:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        from . import nonlinear

        value = getattr(nonlinear, name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(globals().keys() | _NONLINEAR_NAMES)
