"""K* of eq. alternating_kalman, the closed forms of the group lasso (K* at λ = 0, K = 0 from
its threshold on) and the reset rule of eq. reset_rule, written out here again.

Tests sparselqg.gains.
"""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_step, zero_thresholds
from sparselqg.errors import (
    DimensionError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    SparseLQGError,
)

# --------------------------------------------------------------------------- K* and closed forms


def test_zero_lambda_gives_the_optimal_gain_exactly():
    rng = np.random.default_rng(1)
    Sigma, C, V = random_step(rng, 4, (2, 3))
    K_star = sl.optimal_gain(Sigma, C, V)
    # eq. alternating_kalman: K* (CΣCᵀ + V) = ΣCᵀ.
    np.testing.assert_allclose(K_star @ (C @ Sigma @ C.T + V), Sigma @ C.T, atol=1e-12)
    for solver in ("native", "clarabel"):
        K = sl.group_lasso_gain(Sigma, C, V, [2, 3], 0.0, solver=solver)
        np.testing.assert_array_equal(K, K_star)


def test_lambda_at_the_threshold_zeroes_every_group():
    rng = np.random.default_rng(2)
    Sigma, C, V = random_step(rng, 5, (2, 2, 3))
    thresholds = zero_thresholds(Sigma, C, V, [2, 2, 3])
    for lam in (thresholds.max(), thresholds, 10 * thresholds):
        K = sl.group_lasso_gain(Sigma, C, V, [2, 2, 3], lam)
        assert not K.any()


def test_optimal_gain_refuses_bad_covariances():
    Sigma, C, V = random_step(np.random.default_rng(11), 3, (2, 2))
    asymmetric = V.copy()
    asymmetric[0, 1] += 1.0
    with pytest.raises(NotSymmetricError, match="V_i"):
        sl.optimal_gain(Sigma, C, asymmetric)
    with pytest.raises(NotPositiveDefiniteError, match="Sigma_prior_i"):
        sl.optimal_gain(-Sigma, C, V)


# --------------------------------------------------------------------------- reset rule


def test_reset_rule_hand_built():
    K_star = np.array([[2.0, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 3.0, 0.0]])
    # Blocks of sizes 2, 2, 1: ‖K*[0]‖ = 2, ‖K*[1]‖ = √10, ‖K*[2]‖ = 0.
    K = np.array([[1.0, 0.0, 0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 0.2, 0.0]])
    K_reset, used = sl.reset_rule(K, K_star, [2, 2, 1], 0.5)
    # ‖K[0]‖ = 1 = 0.5·2 exactly: reset (≥). ‖K[1]‖ = √0.05 < 0.5√10: zero-out.
    # K*[2] = 0 and K[2] = 0: 0 ≥ 0, the reset branch, to the zero block.
    expected = np.array([[2.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(K_reset, expected)
    assert used.tolist() == [True, False, True]


def test_reset_rule_threshold_boundaries():
    K_star = np.array([[4.0, 0.0]])
    for scale, r_th, expect in [
        (0.25, 0.25, True),
        (np.nextafter(0.25, 0.0), 0.25, False),
        (1.0, 1.0, True),
        (0.999, 1.0, False),
        (2.0, 1.0, True),
    ]:
        K_reset, used = sl.reset_rule(scale * K_star, K_star, [1, 1], r_th)
        assert used.tolist() == [expect, True]
        np.testing.assert_array_equal(K_reset, K_star if expect else 0 * K_star)


def test_reset_rule_bad_input():
    K = np.ones((2, 3))
    for r_th in (0.0, 1.5, -0.1, "a"):
        with pytest.raises(SparseLQGError, match="r_th"):
            sl.reset_rule(K, K, [1, 2], r_th)
    with pytest.raises(DimensionError, match="K_star"):
        sl.reset_rule(K, np.ones((3, 3)), [1, 2], 0.5)
    with pytest.raises(DimensionError, match="groups_i"):
        sl.reset_rule(K, K, [1, 1], 0.5)
