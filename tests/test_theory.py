"""The paper's Theorem: below the bound, the reset rule resets every sensor."""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_spd
from sparselqg.errors import DimensionError, SparseLQGError
from sparselqg.theory import reset_guaranteed


def spread_spd(rng, k):
    """A covariance of random scale (1e-2 to 1e2) and condition number (up to 1e3)."""
    return random_spd(rng, k, cond=10 ** rng.uniform(0, 3), scale=10 ** rng.uniform(-2, 2))


def random_case(rng):
    n_groups = int(rng.integers(1, 6))
    groups = [int(g) for g in rng.integers(1, 5, n_groups)]
    n = sum(groups)
    Sigma, V = spread_spd(rng, n), spread_spd(rng, n)
    r_th = float(rng.uniform(0.0, 1.0))
    bound = sl.reset_guarantee_bound(Sigma, V, r_th, n_groups)
    if rng.uniform() < 0.3:
        # At the bound, less one part in 1e9: for a single scalar sensor the
        # Theorem is tight (see test_bound_is_tight_for_one_scalar_sensor), and
        # at exact equality rounding decides the reset comparison.
        lam = np.full(n_groups, bound * (1 - 1e-9))
    else:
        lam = bound * rng.uniform(0.0, 1.0, n_groups)
    return Sigma, V, groups, r_th, lam, bound


def check_every_sensor_reset(Sigma, V, groups, r_th, lam, solver):
    C = np.eye(Sigma.shape[0])
    K = sl.group_lasso_gain(Sigma, C, V, groups, lam, solver=solver)
    K_star = sl.optimal_gain(Sigma, C, V)
    K_reset, used = sl.reset_rule(K, K_star, groups, r_th)
    assert used.all()
    np.testing.assert_array_equal(K_reset, K_star)


def test_theorem_on_random_cases():
    rng = np.random.default_rng(31415)
    for _ in range(1200):
        Sigma, V, groups, r_th, lam, bound = random_case(rng)
        assert bound > 0
        assert reset_guaranteed(lam, bound)
        check_every_sensor_reset(Sigma, V, groups, r_th, lam, "native")


def test_theorem_with_clarabel():
    rng = np.random.default_rng(2718)
    for _ in range(5):
        check_every_sensor_reset(*random_case(rng)[:5], "clarabel")


def test_bound_is_tight_for_one_scalar_sensor():
    """With n = P = 1 every inequality of the proof is an equality: λ = bound gives
    ‖K‖ = r_th ‖K*‖ exactly, so a little more λ zeroes the gain out."""
    Sigma, V, r_th = np.array([[0.7]]), np.array([[1.9]]), 0.4
    bound = sl.reset_guarantee_bound(Sigma, V, r_th, 1)
    for factor, reset in ((1 - 1e-7, True), (1 + 1e-7, False)):
        K = sl.group_lasso_gain(Sigma, np.eye(1), V, [1], factor * bound)
        _, used = sl.reset_rule(K, sl.optimal_gain(Sigma, np.eye(1), V), [1], r_th)
        assert used.tolist() == [reset]


def test_bound_by_hand():
    Sigma = np.diag([2.0, 4.0])
    V = np.diag([1.0, 3.0])
    # 2(1 − 0.5)/√2 · 2 (2 + 1)² / (4 + 3)
    expected = 1.0 / np.sqrt(2.0) * 2.0 * 9.0 / 7.0
    assert sl.reset_guarantee_bound(Sigma, V, 0.5, 2) == pytest.approx(expected, rel=1e-14)
    assert sl.reset_guarantee_bound(Sigma, V, 1.0, 2) == 0.0


def test_bound_grows_with_the_prior_covariance():
    rng = np.random.default_rng(5)
    Sigma, V = spread_spd(rng, 4), spread_spd(rng, 4)
    bounds = [sl.reset_guarantee_bound(c * Sigma, V, 0.5, 2) for c in (0.1, 1.0, 10.0)]
    assert bounds[0] < bounds[1] < bounds[2]


def test_singular_prior_gives_zero():
    V = np.eye(3)
    assert sl.reset_guarantee_bound(np.zeros((3, 3)), V, 0.5, 3) == 0.0
    assert sl.reset_guarantee_bound(np.diag([1.0, 1.0, 0.0]), V, 0.5, 3) == 0.0
    assert sl.reset_guarantee_bound(np.diag([1.0, 1.0, 1e-14]), V, 0.5, 3) == 0.0
    assert reset_guaranteed(0.0, 0.0)
    assert not reset_guaranteed([0.0, 1e-9], 0.0)


def test_bad_input():
    Sigma, V = np.eye(3), np.eye(3)
    for r_th in (0.0, 1.5):
        with pytest.raises(SparseLQGError, match="r_th"):
            sl.reset_guarantee_bound(Sigma, V, r_th, 3)
    with pytest.raises(DimensionError, match="V_i"):
        sl.reset_guarantee_bound(Sigma, np.eye(2), 0.5, 3)
    with pytest.raises(DimensionError, match="Sigma_prior_i"):
        sl.reset_guarantee_bound(np.ones((3, 2)), V, 0.5, 3)
    with pytest.raises(SparseLQGError, match="n_groups"):
        sl.reset_guarantee_bound(Sigma, V, 0.5, 0)
    with pytest.raises(SparseLQGError, match="NaN"):
        sl.reset_guarantee_bound(np.full((3, 3), np.nan), V, 0.5, 3)
