"""The group lasso of eq. lasso_sparse_estimation and its two solvers (K*, the closed
forms and the reset rule are in test_gains.py).

The objective and the optimality conditions are written out here again, from
the paper, independently of the solver code.

Tests sparselqg.lasso.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sparselqg as sl
from conftest import blocks, random_spd, random_step, zero_thresholds
from sparselqg import gains, lasso
from sparselqg.errors import (
    DimensionError,
    NotPositiveDefiniteError,
    SparseLQGError,
)
from sparselqg.lasso.certify import certify_objective

# Clarabel (an interior-point method) gives K only to about the square root of
# its duality gap: 1e-6 to 1e-5 of ‖K*‖ on these problems. The native solver is
# held to its KKT residual and to never losing to Clarabel on the objective.
CLARABEL_GAIN_RTOL = 1e-4
CLARABEL_ZERO_RTOL = 1e-6
# The package's own check of every answer (sparselqg.lasso.check_residual): its
# KKT residual relative to each group's λ.
CHECK_TOL = 1e-9


def objective(K, Sigma, C, V, groups, lam):
    """The paper's objective, no 1/2 (convention 18)."""
    M = C @ Sigma @ C.T + V
    lam = np.broadcast_to(lam, (len(groups),))
    penalty = sum(lam[r] * np.linalg.norm(K[:, s]) for r, s in enumerate(blocks(groups)))
    return np.linalg.norm(K @ M - Sigma @ C.T) ** 2 + penalty


def kkt_violation(K, Sigma, C, V, groups, lam):
    """Subgradient optimality, from the definition: 0 ∈ 2(KM − S)M + λ ∂‖K[ρ]‖."""
    M = C @ Sigma @ C.T + V
    grad = 2 * (K @ M - Sigma @ C.T) @ M
    lam = np.broadcast_to(lam, (len(groups),))
    worst = 0.0
    for r, s in enumerate(blocks(groups)):
        norm = np.linalg.norm(K[:, s])
        if norm > 0:
            worst = max(worst, np.linalg.norm(grad[:, s] + lam[r] * K[:, s] / norm))
        else:
            worst = max(worst, np.linalg.norm(grad[:, s]) - lam[r])
    return worst / max(1.0, 2 * np.linalg.norm(Sigma @ C.T @ M))


def paper_problem(rng):
    V = np.kron(np.eye(3), np.diag([0.25**2, 0.25**2, 1.2**2, 1.2**2]))
    return random_spd(rng, 12, 30.0), np.eye(12), V, [4, 4, 4]


def is_degenerate(K, Sigma, C, V, groups, lam, K_star):
    """A group on the edge of switching on or off: there an interior-point
    method converges only like the square root of its gap."""
    M = C @ Sigma @ C.T + V
    grad = 2 * (K @ M - Sigma @ C.T) @ M
    scale = np.linalg.norm(K_star)
    for r, s in enumerate(blocks(groups)):
        norm = np.linalg.norm(K[:, s])
        if 0 < norm < 1e-3 * scale:
            return True
        if norm == 0 and lam[r] - np.linalg.norm(grad[:, s]) < 1e-3 * lam[r]:
            return True
    return False


SHAPES = [
    (3, (2, 3)),
    (4, (1, 3, 3)),
    (6, (2, 2)),
    (2, (1, 2, 3)),
    (5, (3, 3, 3)),
    (12, (4, 4, 4)),
]
LAMBDA_FRACTIONS = [0.0, 0.02, 0.2, 0.5, 0.8, 1.0, 1.5]


def comparison_cases():
    rng = np.random.default_rng(20240611)
    for n, groups in SHAPES:
        Sigma, C, V = random_step(rng, n, groups)
        thresholds = zero_thresholds(Sigma, C, V, groups)
        for fraction in LAMBDA_FRACTIONS:
            # Per-group λ around the given fraction of each group's threshold.
            lam = fraction * thresholds * rng.uniform(0.5, 1.3, len(groups))
            yield Sigma, C, V, groups, lam


def test_native_matches_clarabel_on_random_problems():
    compared = 0
    for Sigma, C, V, groups, lam in comparison_cases():
        K_star = sl.optimal_gain(Sigma, C, V)
        K_native = sl.group_lasso_gain(Sigma, C, V, groups, lam)
        if is_degenerate(K_native, Sigma, C, V, groups, lam, K_star):
            continue
        K_clarabel = sl.group_lasso_gain(Sigma, C, V, groups, lam, solver="clarabel")
        f_native = objective(K_native, Sigma, C, V, groups, lam)
        f_clarabel = objective(K_clarabel, Sigma, C, V, groups, lam)
        scale = max(1.0, f_clarabel)
        assert f_native <= f_clarabel + 1e-12 * scale
        # Strong convexity: f(K) − f(K_opt) ≥ ‖(K − K_opt) M‖², so Clarabel's
        # distance from the native gain must be paid for in objective.
        M = C @ Sigma @ C.T + V
        distance = np.linalg.norm((K_clarabel - K_native) @ M) ** 2
        assert distance <= f_clarabel - f_native + 1e-12 * scale
        assert np.linalg.norm(K_native - K_clarabel) <= CLARABEL_GAIN_RTOL * np.linalg.norm(K_star)
        native_zero = [not K_native[:, s].any() for s in blocks(groups)]
        clarabel_zero = [
            np.linalg.norm(K_clarabel[:, s]) <= CLARABEL_ZERO_RTOL * np.linalg.norm(K_star)
            for s in blocks(groups)
        ]
        assert native_zero == clarabel_zero
        assert kkt_violation(K_native, Sigma, C, V, groups, lam) <= 1e-10
        assert lasso.kkt_residual(K_native, Sigma, C, V, groups, lam) <= CHECK_TOL
        compared += 1
    assert compared >= 30


def test_single_group_just_below_its_threshold_stays_active():
    rng = np.random.default_rng(3)
    Sigma, C, V = random_step(rng, 3, (4,))
    (threshold,) = zero_thresholds(Sigma, C, V, [4])
    K = sl.group_lasso_gain(Sigma, C, V, [4], 0.999 * threshold)
    assert np.linalg.norm(K) > 0
    assert kkt_violation(K, Sigma, C, V, [4], 0.999 * threshold) <= 1e-10
    assert not sl.group_lasso_gain(Sigma, C, V, [4], threshold).any()


def test_unpenalised_group_is_kept_and_exact():
    rng = np.random.default_rng(4)
    Sigma, C, V = random_step(rng, 4, (2, 2, 2))
    lam = zero_thresholds(Sigma, C, V, [2, 2, 2]) * np.array([0.0, 2.0, 0.5])
    K = sl.group_lasso_gain(Sigma, C, V, [2, 2, 2], lam)
    assert np.linalg.norm(K[:, 0:2]) > 0
    assert not K[:, 2:4].any()
    assert kkt_violation(K, Sigma, C, V, [2, 2, 2], lam) <= 1e-10


def test_no_perturbation_lowers_the_objective():
    rng = np.random.default_rng(5)
    for n, groups in SHAPES[:4]:
        Sigma, C, V = random_step(rng, n, groups)
        lam = zero_thresholds(Sigma, C, V, groups) * rng.uniform(0.1, 1.2, len(groups))
        K = sl.group_lasso_gain(Sigma, C, V, groups, lam)
        f_opt = objective(K, Sigma, C, V, groups, lam)
        size = np.linalg.norm(sl.optimal_gain(Sigma, C, V))
        for scale in (1e-1, 1e-3, 1e-5):
            for _ in range(50):
                delta = rng.standard_normal(K.shape) * scale * size
                if rng.uniform() < 0.5:  # perturb one group only, e.g. a zero one
                    mask = np.zeros(K.shape[1], dtype=bool)
                    mask[blocks(groups)[rng.integers(len(groups))]] = True
                    delta[:, ~mask] = 0.0
                assert objective(K + delta, Sigma, C, V, groups, lam) >= f_opt - 1e-12 * f_opt


def test_scalar_lambda_broadcasts():
    rng = np.random.default_rng(6)
    Sigma, C, V = random_step(rng, 4, (2, 3))
    np.testing.assert_array_equal(
        sl.group_lasso_gain(Sigma, C, V, [2, 3], 1.5),
        sl.group_lasso_gain(Sigma, C, V, [2, 3], [1.5, 1.5]),
    )


def test_warm_start_reaches_the_same_solution():
    rng = np.random.default_rng(7)
    Sigma, V = random_spd(rng, 12, 30.0), random_spd(rng, 12, 30.0)
    M = Sigma + V
    S = Sigma.copy()
    lam = zero_thresholds(Sigma, np.eye(12), V, [4, 4, 4]) * np.array([0.3, 0.9, 1.1])
    cold = lasso.solve_group_lasso(M, S, [4, 4, 4], lam)
    for warm in (cold, cold.eta, np.zeros(3), np.full(3, 1e3)):
        hot = lasso.solve_group_lasso(M, S, [4, 4, 4], lam * 1.05, warm=warm)
        ref = lasso.solve_group_lasso(M, S, [4, 4, 4], lam * 1.05)
        np.testing.assert_allclose(hot.K, ref.K, atol=1e-10 * np.linalg.norm(ref.K))
        assert hot.kkt_residual <= CHECK_TOL
    assert lasso.solve_group_lasso(M, S, [4, 4, 4], lam, warm=cold).iterations <= 1
    with pytest.raises(DimensionError, match="warm"):
        lasso.solve_group_lasso(M, S, [4, 4, 4], lam, warm=np.ones(2))


def test_result_fields_describe_the_solution():
    rng = np.random.default_rng(8)
    Sigma, C, V, groups = paper_problem(rng)
    M, S = C @ Sigma @ C.T + V, Sigma @ C.T
    lam = zero_thresholds(Sigma, C, V, groups) * np.array([0.2, 1.5, 0.6])
    result = lasso.solve_group_lasso(M, S, groups, lam)
    norms = np.array([np.linalg.norm(result.K[:, s]) for s in blocks(groups)])
    np.testing.assert_allclose(result.eta, norms)
    np.testing.assert_array_equal(result.active, norms > 0)
    assert 0 < result.active.sum() < 3
    assert result.kkt_residual <= CHECK_TOL


def test_swarm_sized_problem():
    """n = p = 200 with 50 sensors of 4 (a 50-robot swarm): exact, no np × np Hessian."""
    rng = np.random.default_rng(9)
    Sigma = random_spd(rng, 200, 50.0)
    V = np.kron(np.eye(50), np.diag([0.0625, 0.0625, 1.44, 1.44]))
    groups = [4] * 50
    C = np.eye(200)
    lam = zero_thresholds(Sigma, C, V, groups) * rng.uniform(0.2, 1.2, 50)
    K = sl.group_lasso_gain(Sigma, C, V, groups, lam)
    assert 0 < sum(K[:, s].any() for s in blocks(groups)) < 50
    assert kkt_violation(K, Sigma, C, V, groups, lam) <= 1e-10


def test_clarabel_problem_is_compiled_once_per_shape():
    rng = np.random.default_rng(10)
    Sigma, C, V = random_step(rng, 3, (1, 2))
    key = (3, 3, (1, 2))
    sl.group_lasso_gain(Sigma, C, V, [1, 2], 0.1, solver="clarabel")
    compiled = lasso.clarabel._CLARABEL_CACHE[key]
    sl.group_lasso_gain(2 * Sigma, C, V, [1, 2], 0.3, solver="clarabel")
    assert lasso.clarabel._CLARABEL_CACHE[key] is compiled


def test_import_does_not_load_cvxpy():
    code = "import sys, sparselqg.lasso, sparselqg.theory; sys.exit('cvxpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# --------------------------------------------------------------------------- bad input


@pytest.fixture
def good():
    rng = np.random.default_rng(11)
    Sigma, C, V = random_step(rng, 3, (2, 2))
    return Sigma, C, V


def test_negative_or_nan_lambda_names_the_sensor(good):
    Sigma, C, V = good
    with pytest.raises(SparseLQGError, match=r"lam_i\[1\] \(sensor 1\)"):
        sl.group_lasso_gain(Sigma, C, V, [2, 2], [1.0, -0.5])
    with pytest.raises(SparseLQGError, match=r"lam_i\[0\]"):
        sl.group_lasso_gain(Sigma, C, V, [2, 2], [np.nan, 1.0])
    with pytest.raises(DimensionError, match="lam_i"):
        sl.group_lasso_gain(Sigma, C, V, [2, 2], [1.0, 1.0, 1.0])


def test_bad_groups_shapes_and_covariances(good):
    Sigma, C, V = good
    with pytest.raises(DimensionError, match="groups_i"):
        sl.group_lasso_gain(Sigma, C, V, [2, 3], 1.0)
    with pytest.raises(DimensionError, match="groups_i"):
        sl.group_lasso_gain(Sigma, C, V, [4, 0], 1.0)
    with pytest.raises(DimensionError, match="C_i"):
        sl.group_lasso_gain(Sigma, C[:, :2], V, [2, 2], 1.0)
    with pytest.raises(DimensionError, match="V_i"):
        sl.group_lasso_gain(Sigma, C, V[:3, :3], [2, 2], 1.0)
    not_pd = V - 2 * np.linalg.eigvalsh(V).max() * np.eye(4)
    with pytest.raises(NotPositiveDefiniteError, match=r"^V_i is not positive definite"):
        sl.group_lasso_gain(Sigma, C, not_pd, [2, 2], 1.0)
    with pytest.raises(SparseLQGError, match="solver"):
        sl.group_lasso_gain(Sigma, C, V, [2, 2], 1.0, solver="scs")


def test_singular_prior_is_allowed(good):
    _, C, V = good
    K = sl.group_lasso_gain(np.zeros((3, 3)), C, V, [2, 2], 1.0)
    assert not K.any()


# --------------------------------------------------------------------------- property


@settings(max_examples=15, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    groups=st.lists(st.integers(1, 3), min_size=1, max_size=3),
    fraction=st.floats(0.0, 1.5),
)
def test_native_never_loses_to_clarabel(seed, n, groups, fraction):
    rng = np.random.default_rng(seed)
    Sigma, C, V = random_step(rng, n, groups)
    lam = fraction * zero_thresholds(Sigma, C, V, groups) * rng.uniform(0.5, 1.5, len(groups))
    K_native = sl.group_lasso_gain(Sigma, C, V, groups, lam)
    K_clarabel = sl.group_lasso_gain(Sigma, C, V, groups, lam, solver="clarabel")
    f_clarabel = objective(K_clarabel, Sigma, C, V, groups, lam)
    assert objective(K_native, Sigma, C, V, groups, lam) <= f_clarabel + 1e-9 * max(1.0, f_clarabel)
    assert kkt_violation(K_native, Sigma, C, V, groups, lam) <= 1e-10


@pytest.mark.parametrize("seed", range(6))
def test_fast_path_agrees_with_the_globalised_solver(seed):
    """Warm starts from a nearby problem (right or wrong support) give the same minimiser."""
    rng = np.random.default_rng(100 + seed)
    groups = [4, 4, 4] if seed % 2 else [3, 5, 4]
    Sigma, C, V = random_spd(rng, 12, cond=30.0), np.eye(12), random_spd(rng, 12, cond=20.0)
    M, S = gains.innovation(Sigma, C, V)
    lam = 0.5 * zero_thresholds(Sigma, C, V, groups) * rng.uniform(0.3, 1.2, 3)
    reference = lasso.solve_globalised(M, S, groups, lam)
    for warm in (None, reference, reference.eta * rng.uniform(0.5, 2.0, 3), np.ones(3)):
        result = lasso.solve_group_lasso(M, S, groups, lam, warm=warm)
        assert result.kkt_residual <= CHECK_TOL
        assert lasso.kkt_residual(result.K, Sigma, C, V, groups, lam) <= CHECK_TOL
        np.testing.assert_array_equal(result.active, reference.active)
        np.testing.assert_allclose(
            result.K, reference.K, rtol=0, atol=1e-8 * np.abs(reference.K).max(initial=1.0)
        )


@pytest.mark.parametrize("solver, blamed", [
    ("clarabel", "Clarabel's interior-point answer is inaccurate here although M = C Sigma "
                 "C^T + V is well conditioned (condition number 2.6e+03); solver='native' "
                 "solves the same problem exactly"),
    ("native", " although M = C Sigma C^T + V is well conditioned (condition number 2.6e+03): "
               "a failure of the native solver, please report it"),
])
def test_an_answer_beaten_where_m_is_well_conditioned_is_not_blamed_on_round_off(solver, blamed):
    """At cond(M) = 2.6e3 a gain that a simple point beats is the solver's error:
    the message says so, and not "too ill conditioned for double precision"."""
    M = np.diag([1.0, 2.6e3])
    S = np.array([[1.0, 50.0], [0.5, 20.0]])
    lam = np.array([0.1, 0.1])
    K = lasso.solve_group_lasso(M, S, [1, 1], lam).K
    with pytest.raises(sl.SolverError) as caught:
        certify_objective(0.5 * K, M, S, S @ np.linalg.inv(M), [1, 1], lam, solver)
    assert blamed in str(caught.value)
    assert "ill conditioned" not in str(caught.value)
