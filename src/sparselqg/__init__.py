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

Heavy libraries (cvxpy, matplotlib, dask) load only when a function needs them.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "LQGame": "game",
    "NashStrategy": "nash",
    "solve_feedback_nash": "nash",
    "best_response_residual": "nash",
    "Observations": "observation",
    "optimal_gain": "lasso",
    "group_lasso_gain": "lasso",
    "reset_rule": "lasso",
    "ConstantRegularization": "regularization",
    "ControlAdaptiveRegularization": "regularization",
    "reset_guarantee_bound": "theory",
    "EstimatorDesign": "design",
    "design_estimator": "design",
    "Rollouts": "simulate",
    "simulate": "simulate",
    "expected_cost": "simulate",
    "SparseLQGError": "errors",
    "DimensionError": "errors",
    "NotFiniteError": "errors",
    "NotSymmetricError": "errors",
    "NotPositiveDefiniteError": "errors",
    "ScenarioError": "errors",
    "SolverError": "errors",
}

__all__ = sorted([*_EXPORTS, "scenarios", "__version__"])


def __getattr__(name: str):
    if name == "scenarios":
        return importlib.import_module(".scenarios", __name__)
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sparselqg' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
