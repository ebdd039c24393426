"""Every compiled twin (sparselqg._compiled) against its Python twin, on seeded
random problems: the numpy code is the readable statement of each rule, the
compiled code must compute the same thing."""

from __future__ import annotations

import contextlib

import numba
import numpy as np
import pytest

from sparselqg import covariance, gains, lasso, numerics
from sparselqg._compiled import NOT_PD, PENDING, SOLVED, StepBuffers, WarmHistory
from sparselqg._compiled import covariance as compiled_covariance
from sparselqg._compiled import lasso as compiled_lasso
from sparselqg._compiled import linalg as compiled_linalg


def spd(rng, k, cond=20.0):
    """A random k × k SPD matrix with eigenvalues from 1 to ``cond``."""
    Q, _ = np.linalg.qr(rng.normal(size=(k, k)))
    return (Q * np.logspace(0, np.log10(cond), k)) @ Q.T


def agent_problems(seed, k=3, n=4, groups=(1, 2, 2)):
    """k agents' prior blocks, general C (p = sum(groups)) and V."""
    rng = np.random.default_rng(seed)
    p = sum(groups)
    Sigma = np.stack([spd(rng, n) for _ in range(k)])
    C = rng.normal(size=(k, p, n))
    V = np.stack([spd(rng, p, cond=5.0) for _ in range(k)])
    return Sigma, C, V, np.array(groups, dtype=np.int64)


def test_small_linear_algebra_against_numpy():
    """The hand-written small-matrix routines, and the LAPACK branch above their size."""
    rng = np.random.default_rng(21)
    for p in (1, 3, 12, compiled_linalg.SMALL + 8):
        A = spd(rng, p) + 0.1 * np.eye(p)
        ok, inverse = compiled_linalg.spd_inverse(A)
        assert ok
        np.testing.assert_allclose(inverse @ A, np.eye(p), rtol=0, atol=1e-9)
        L = np.linalg.cholesky(A)
        np.testing.assert_allclose(compiled_linalg.lower_inverse(L, np.full((p, p), np.nan)),
                                   np.linalg.inv(L), rtol=1e-10, atol=1e-12)
        Z, rhs = rng.normal(size=(p, p)), rng.normal(size=p)
        ok, x = compiled_linalg.solve(Z, rhs)
        assert ok
        np.testing.assert_allclose(x, np.linalg.solve(Z, rhs), rtol=1e-9, atol=1e-12)
    assert not compiled_linalg.spd_inverse(-np.eye(3))[0]
    assert not compiled_linalg.solve(np.zeros((2, 2)), np.ones(2))[0]


@numba.njit
def numba_cholesky(A):
    return np.linalg.cholesky(A)


@numba.njit
def factor_by_name(A):
    L = A.copy()
    return compiled_linalg._dpotrf_upper(L), L


def test_cholesky_by_name_is_numbas_cholesky():
    """LAPACK's dpotrf called by name gives numba's np.linalg.cholesky bit for bit
    (K* = SM⁻¹ is an output of the design), and reports what it cannot factorise
    where numba's raises. A NaN on the diagonal passes LAPACK's test (ajj ≤ 0) in
    both: a NaN factor."""
    rng = np.random.default_rng(8)
    for p in range(1, 41):
        for cond in (2.0, 1e8):
            A = spd(rng, p, cond)
            info, L = factor_by_name(A)
            assert info == 0
            np.testing.assert_array_equal(np.tril(L), numba_cholesky(A))
            assert compiled_linalg.spd_inverse(A)[0]
    for A in (-np.eye(4), np.diag([1.0, 2.0, -1e-300, 3.0]), np.ones((5, 5))):
        info, _ = factor_by_name(A)
        assert info > 0
        assert not compiled_linalg.spd_inverse(A)[0]
        with pytest.raises(np.linalg.LinAlgError):
            numba_cholesky(A)
    nan = np.full((3, 3), np.nan)
    info, L = factor_by_name(nan)
    assert info == 0
    np.testing.assert_array_equal(np.tril(L), numba_cholesky(nan))


@numba.njit
def numba_inverse(A):
    return np.linalg.inv(A)


def test_large_inverse_from_the_factor():
    """Above SMALL the Newton iteration's inverse comes from the Cholesky factor
    (dpotri): A⁻¹ to round-off, exactly symmetric; what is not positive definite
    fails. Without the flag it is numba's np.linalg.inv (the structured designs' K*)."""
    rng = np.random.default_rng(12)
    for p in (compiled_linalg.SMALL + 1, 48):
        A = spd(rng, p, 1e3)
        work = [np.empty((p, p)) for _ in range(3)]
        assert compiled_linalg.spd_inverse_into(A, *work, True)
        np.testing.assert_allclose(work[0] @ A, np.eye(p), rtol=0, atol=1e-10)
        np.testing.assert_array_equal(work[0], work[0].T)
        assert compiled_linalg.spd_inverse_into(A, *work)
        np.testing.assert_array_equal(work[0], numba_inverse(A))
        assert not compiled_linalg.spd_inverse_into(-A, *work, True)


def test_max_abs_is_numpys():
    rng = np.random.default_rng(13)
    cases = [rng.normal(size=(4, 7)), np.zeros((2, 2)), np.full((3, 3), -0.0),
             np.array([[1.0, -np.inf], [2.0, 3.0]]), np.array([[1.0, np.nan], [np.inf, 3.0]])]
    for X in cases:
        expected = np.max(np.abs(X))
        assert np.array_equal(compiled_linalg.max_abs(X), expected, equal_nan=True)
        assert np.signbit(compiled_linalg.max_abs(X)) == np.signbit(expected)


def test_lower_inverse_is_the_column_by_column_substitution():
    """Row by row, each entry's sum in the order of the textbook column-by-column
    forward substitution: the same bits."""
    rng = np.random.default_rng(9)
    for p in (1, 2, 5, 12):
        L = np.linalg.cholesky(spd(rng, p, 1e4))
        expected = np.zeros((p, p))
        for j in range(p):
            expected[j, j] = 1.0 / L[j, j]
            for i in range(j + 1, p):
                acc = 0.0
                for k in range(j, i):
                    acc += L[i, k] * expected[k, j]
                expected[i, j] = -acc / L[i, i]
        np.testing.assert_array_equal(compiled_linalg.lower_inverse(L, np.full((p, p), np.nan)),
                                      expected)


@pytest.mark.parametrize("scale", [1.0, 1e-150, 1e150])
def test_extreme_eigenvalues_are_eigvalsh_s(scale):
    """LAPACK's tridiagonal steps called directly give eigvalsh's extremes bit for bit
    (the design's bound must not move), and eigvalsh itself is used where dsyevd
    would scale or reduce by blocks."""
    rng = np.random.default_rng(4)

    @numba.njit
    def eigvalsh_extremes(A):
        ev = np.linalg.eigvalsh(A)
        return ev[0], ev[-1]

    for n in (1, 2, 12, compiled_linalg.SMALL, compiled_linalg.SMALL + 3):
        work = compiled_linalg.eigen_work(n)
        for _ in range(5):
            X = rng.normal(size=(n, n))
            A = scale * (X @ X.T)
            assert compiled_linalg.extreme_eigenvalues(A, work) == eigvalsh_extremes(A)
    with pytest.raises(np.linalg.LinAlgError):
        compiled_linalg.extreme_eigenvalues(np.full((3, 3), np.nan),
                                            compiled_linalg.eigen_work(3))


@pytest.mark.parametrize("size", [1, 7, 128, 300])
def test_mirror_upper_twins(size):
    rng = np.random.default_rng(size)
    X = rng.normal(size=(size, size))
    expected = np.triu(X) + np.triu(X, 1).T
    np.testing.assert_array_equal(numerics.mirror_upper(X.copy()), expected)
    np.testing.assert_array_equal(compiled_linalg.mirror_upper(X.copy()), expected)


@pytest.mark.parametrize("seed,identity", [(seed, False) for seed in range(5)] + [(0, True)])
def test_prior_batch_twins_prior_solve(seed, identity):
    """S, M, K* and the condition bound: compiled (an inverse through Cholesky)
    against numpy (Cholesky solves), and both against the textbook formula; also
    where C = I (no products)."""
    Sigma, C, V, _ = agent_problems(seed, groups=(2, 2) if identity else (1, 2, 2))
    if identity:
        C[:] = np.eye(C.shape[1])
    k, n, p = Sigma.shape[0], Sigma.shape[1], C.shape[1]
    S, M, K_star = np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p))
    condition = np.empty(k)
    assert compiled_lasso.prior_batch(Sigma, C, V, S, M, K_star, condition).all()
    S_py, M_py, K_py, condition_py = gains.prior_solve(Sigma, C, V)
    assert S.tobytes() == S_py.tobytes() and M.tobytes() == M_py.tobytes()
    np.testing.assert_allclose(K_star, K_py, rtol=1e-12, atol=0)
    np.testing.assert_allclose(condition, condition_py, rtol=1e-10)
    for j in range(k):
        textbook = Sigma[j] @ C[j].T @ np.linalg.inv(C[j] @ Sigma[j] @ C[j].T + V[j])
        np.testing.assert_allclose(K_py[j], textbook, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(condition_py[j],
                                   np.linalg.norm(M_py[j]) * np.linalg.norm(np.linalg.inv(M_py[j])),
                                   rtol=1e-10)


@numba.njit
def blas_products(Sigma, C):
    S = Sigma @ C.T
    return S, C @ S


def test_identity_observations_skip_the_products_with_their_bits():
    """C = I: S = ΣCᵀ and CS are Σ + 0, as BLAS's products give them bit for bit
    (zeros' signs included); an inf in Σ (inf·0 = NaN in the products) or a C that
    is not I keeps the products."""
    rng = np.random.default_rng(11)
    for n in (1, 4, 12, 48):
        Sigma = rng.normal(size=(n, n))
        Sigma[rng.random((n, n)) < 0.3] = -0.0
        S = np.full((n, n), np.nan)
        assert compiled_lasso._identity_products(np.eye(n), Sigma, S)
        S_blas, CS_blas = blas_products(Sigma, np.eye(n))
        assert S.tobytes() == S_blas.tobytes() == CS_blas.tobytes()
    untouched = np.full((3, 3), 7.0)
    for C, Sigma in ((np.eye(3), np.diag([1.0, np.inf, 1.0])), (2.0 * np.eye(3), np.eye(3)),
                     (np.eye(3)[:2], np.eye(3))):
        assert not compiled_lasso._identity_products(C, Sigma, untouched)
    np.testing.assert_array_equal(untouched, 7.0)


@numba.njit
def blas_identity_times(X):
    return np.eye(X.shape[0]) @ X


def test_an_agent_without_gain_skips_the_update_products_with_their_bits():
    """K_i = 0: L_i = I, and I @ X is X + 0 as BLAS's product gives it bit for bit
    (zeros' signs included) at the update's shapes; an inf refuses (inf·0 = NaN)."""
    rng = np.random.default_rng(12)
    for n, columns in ((1, 3), (4, 12), (12, 36), (48, 576)):
        X = rng.normal(size=(n, columns))
        X[rng.random(X.shape) < 0.3] = -0.0
        out = np.full(X.shape, np.nan)
        assert compiled_covariance.identity_times(X, out)
        assert out.tobytes() == blas_identity_times(X).tobytes()
        transposed = np.full((columns, n), np.nan)          # written through a view
        assert compiled_covariance.identity_times(X, transposed.T)
        assert transposed.T.tobytes() == out.tobytes()
    X = np.ones((2, 3))
    X[1, 2] = np.inf
    untouched = np.full((2, 3), 7.0)
    assert not compiled_covariance.identity_times(X, untouched)
    np.testing.assert_array_equal(untouched, 7.0)


def assert_dense_update_twins(Sigma, K, C, V):
    """The compiled Joseph update against its numpy twin, exactly symmetric."""
    expected = covariance.update_dense(Sigma, K, C, V)
    compiled = compiled_covariance.update_dense(Sigma, np.stack(K), np.stack(C), np.stack(V))
    np.testing.assert_allclose(compiled, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_array_equal(compiled, compiled.T)


@pytest.mark.parametrize("seed", range(3))
def test_the_dense_update_of_agents_without_gain(seed):
    """Agents with K_i = 0 among others: the compiled Joseph update against its numpy
    twin, exactly symmetric; every agent without gain: the prior, exactly."""
    Sigma, A, B, Gamma, W, slices = random_closed_loop(seed)
    rng = np.random.default_rng(seed)
    N, n = len(slices), A.shape[0]
    K = [rng.normal(size=(n, 3)) if i == 1 else np.zeros((n, 3)) for i in range(N)]
    C = [rng.normal(size=(3, n)) for _ in range(N)]
    V = [spd(rng, 3) for _ in range(N)]
    assert_dense_update_twins(Sigma, K, C, V)
    Sigma = numerics.mirror_upper(Sigma.copy())
    unchanged = compiled_covariance.update_dense(Sigma, np.zeros((N, n, 3)), np.stack(C),
                                                 np.stack(V))
    np.testing.assert_array_equal(unchanged, Sigma)


def test_prior_batch_reports_an_indefinite_M():
    Sigma, C, V, _ = agent_problems(0, k=2)
    V[1] = -np.eye(V.shape[1])
    C[1] = 0.0
    k, n, p = Sigma.shape[0], Sigma.shape[1], C.shape[1]
    definite = compiled_lasso.prior_batch(Sigma, C, V, np.empty((k, n, p)), np.empty((k, p, p)),
                                          np.empty((k, n, p)), np.empty(k))
    assert definite.tolist() == [True, False]
    with pytest.raises(Exception, match="not positive definite"):
        gains.prior_solve(Sigma, C, V)


@pytest.mark.parametrize("seed", range(8))
def test_kkt_residual_and_zero_test_twins(seed):
    """The KKT check and the closed form K = 0, compiled and numpy, at the
    minimiser, at K = 0, at K* and at a random point."""
    Sigma, C, V, sizes = agent_problems(seed, k=1)
    M, S = gains.innovation(Sigma[0], C[0], V[0])
    starts, group_of_col = gains.group_layout(sizes)
    rng = np.random.default_rng(seed)
    lam = rng.uniform(0.1, 2.0, size=sizes.size) * np.linalg.norm(S @ M)
    K_min = lasso.solve_globalised(M, S, sizes, lam).K
    K_star = gains.kalman_gain(M, S)
    for K in (K_min, np.zeros_like(S), K_star, rng.normal(size=S.shape)):
        numpy_value = lasso.check_residual(K, M, S, sizes, lam)
        compiled_value = compiled_lasso.check_residual(K, M, S, group_of_col, lam,
                                                       lasso.ROUNDOFF_SHARE)
        assert numpy_value == pytest.approx(compiled_value, rel=1e-9, abs=1e-14)
    assert lasso.check_residual(K_min, M, S, sizes, lam) <= lasso.CHECK_TOL
    for scale in (0.5, 1.0 - 1e-15, 1.0, 2.0):     # λ around the threshold ‖2G[ρ]‖
        lam_zero = scale * gains.block_norms(2.0 * S @ M, starts)
        assert gains.zero_is_optimal(S @ M, starts, lam_zero) == \
            compiled_lasso.zero_is_optimal(S @ M, group_of_col, lam_zero)
    lam_at = gains.block_norms(2.0 * S @ M, starts)
    assert gains.zero_is_optimal(S @ M, starts, lam_at)            # at the threshold: K = 0


def test_the_kkt_check_fails_an_overflowed_gain_in_both_twins():
    """A NaN in one group's terms must fail the check whatever the other groups say."""
    Sigma, C, V, sizes = agent_problems(3, k=1)
    M, S = gains.innovation(Sigma[0], C[0], V[0])
    _, group_of_col = gains.group_layout(sizes)
    K = gains.kalman_gain(M, S)
    K[:, 0] = np.nan
    lam = np.ones(sizes.size)
    assert lasso.check_residual(K, M, S, sizes, lam) == np.inf
    assert compiled_lasso.check_residual(K, M, S, group_of_col, lam,
                                         lasso.ROUNDOFF_SHARE) == np.inf


def test_group_lasso_twins_the_globalised_solver():
    """The compiled secular Newton iteration and the globalised numpy solver (two
    algorithms for the one minimiser) agree on the support and the gain wherever
    the compiled one answers; it may hand a problem back (``ok`` False), but not
    most of them."""
    answered = 0
    for seed in range(20):
        Sigma, C, V, sizes = agent_problems(seed, k=1, groups=(2, 3, 1, 2))
        M, S = gains.innovation(Sigma[0], C[0], V[0])
        rng = np.random.default_rng(seed)
        lam = rng.uniform(0.2, 1.5, size=sizes.size) * np.linalg.norm(S @ M) / 2
        ok, K, eta, _, residual = compiled_lasso.group_lasso(
            M, S, sizes, lam, np.zeros(sizes.size), lasso.KKT_TOL, lasso.MAX_ITER)
        reference = lasso.solve_globalised(M, S, sizes, lam)
        if not ok:
            continue
        answered += 1
        assert residual <= lasso.CHECK_TOL
        np.testing.assert_array_equal(eta > 0, reference.active)
        np.testing.assert_allclose(K, reference.K, rtol=0,
                                   atol=1e-8 * np.abs(reference.K).max())
    assert answered >= 10


@pytest.mark.parametrize("seed", range(6))
def test_lasso_batch_twins_solve_step(seed):
    """One design step for a batch: the compiled step (closed forms, exact solves,
    hand-backs) against its numpy twin, row by row."""
    Sigma, C, V, sizes = agent_problems(seed, k=4)
    k, n, p, P = Sigma.shape[0], Sigma.shape[1], C.shape[1], sizes.size
    rng = np.random.default_rng(seed)
    lam = rng.uniform(0.0, 3.0, size=(k, P))
    lam[0] = 0.0                                    # closed form K*
    lam[1] = 1e9                                    # closed form K = 0
    history = WarmHistory(np.zeros((4, k, p * p + n * p + P)), np.zeros((4, k, P)),
                          np.zeros(k, dtype=np.int64))
    step = StepBuffers(np.empty((k, n, p)), np.empty((k, p, p)), np.empty((k, n, p)),
                       np.empty((k, P)), np.empty((k, P)), np.empty(k, dtype=np.int64),
                       np.empty(k))
    compiled_lasso.lasso_batch(Sigma, C, V, lam, sizes, True, lasso.KKT_TOL, lasso.MAX_ITER,
                               history, step, np.zeros(k, bool))
    python = lasso.solve_step(Sigma, C, V, lam, sizes)
    assert set(step.status) <= {SOLVED, PENDING} and NOT_PD not in step.status
    solved = step.status == SOLVED
    assert solved[:2].all()
    np.testing.assert_allclose(step.star_norms, python.star_norms, rtol=1e-12)
    np.testing.assert_allclose(step.lasso_norms[solved], python.lasso_norms[solved], rtol=1e-7,
                               atol=1e-9 * python.star_norms.max())
    np.testing.assert_array_equal(step.lasso_norms[1], 0.0)
    np.testing.assert_array_equal(step.lasso_norms[0], step.star_norms[0])
    assert not python.pending.any()


def test_nearest_warm_start_is_the_first_nearest_slot():
    """The warm start's distances, summed four slots at a time, choose what one
    slot after another would: the nearest slot, the first of equals, each
    distance summed in the features' order; zeros where nothing is stored."""
    rng = np.random.default_rng(10)
    slots, k, size, P = 8, 2, 29, 3
    for filled in range(0, 12):
        features = rng.normal(size=(slots, k, size))
        eta = rng.normal(size=(slots, k, P))
        if filled >= 3:
            features[2, 1] = features[1, 1]                 # a tie: the first wins
        query = features[min(filled, slots) // 2, 1] + 1e-3 * rng.normal(size=size)
        count = min(filled, slots)
        distances = [sum((features[s, 1, c] - query[c]) ** 2 for c in range(size))
                     for s in range(count)]
        expected = eta[int(np.argmin(distances)), 1] if count else np.zeros(P)
        nearest = compiled_lasso._nearest(query, features, eta,
                                          np.array([0, filled], dtype=np.int64), 1)
        np.testing.assert_array_equal(nearest, expected)


@pytest.mark.parametrize("seed", range(4))
def test_uncertain_decision_twins(seed):
    rng = np.random.default_rng(seed)
    star = rng.uniform(0.5, 2.0, size=5)
    r_th = 0.5
    for condition in (1.0, 1e8, 1e14):
        for offset in (0.0, 1e-12, 1e-6, 0.3):
            lasso_norms = r_th * star + offset
            lasso_norms[-1] = star[-1]                      # a block that is K* itself
            assert gains.uncertain_decision(lasso_norms, star, r_th, condition) == \
                compiled_lasso.uncertain_decision(lasso_norms, star, r_th, condition)


def random_closed_loop(seed, N=3, n=2, m=1):
    rng = np.random.default_rng(seed)
    A = np.eye(N * n) + 0.1 * rng.normal(size=(N * n, N * n))
    B = rng.normal(size=(N * n, N * m))
    Gamma = 0.3 * rng.normal(size=(N * m, N * n))
    X = rng.normal(size=(N * n, N * n))
    W = X @ X.T / (N * n)
    size = N * n * N
    Y = rng.normal(size=(size, size))
    Sigma = Y @ Y.T / size
    slices = [slice(j * m, (j + 1) * m) for j in range(N)]
    return Sigma, A, B, Gamma, W, slices


@pytest.mark.parametrize("seed", range(4))
def test_compiled_covariance_twins(seed):
    """The compiled dense prediction and Joseph update, and the compiled pass of the
    structured prediction, against their numpy twins."""
    Sigma, A, B, Gamma, W, slices = random_closed_loop(seed)
    starts = covariance.control_starts(slices)
    expected = covariance.predict_dense(Sigma, A, B, Gamma, W, slices)
    compiled = compiled_covariance.predict_dense(Sigma, A, B, Gamma, W, starts)
    np.testing.assert_allclose(compiled, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    structured = covariance.predict_structured(Sigma, A, B, Gamma, W, slices,
                                               engine="compiled")
    np.testing.assert_array_equal(structured, covariance.predict_structured(Sigma, A, B, Gamma,
                                                                            W, slices))
    rng = np.random.default_rng(seed)
    N, n = len(slices), A.shape[0]
    K = [rng.normal(size=(n, 3)) * (rng.random(3) < 0.6) for _ in range(N)]
    C = [rng.normal(size=(3, n)) for _ in range(N)]
    V = [spd(rng, 3) for _ in range(N)]
    assert_dense_update_twins(Sigma, K, C, V)


@pytest.mark.parametrize("m, k, n", [(48, 48, 48), (48, 12, 48), (5, 1, 7), (200, 37, 200),
                                     (3, 2, 2)])
def test_compiled_matmul_is_numpys_product(m, k, n):
    """blas.matmul on views (rows of any stride) and on a transposed right factor: numpy's
    own cblas_dgemm with matmul's arguments, or, for an inner dimension of one,
    numpy's loop: the same bits as ``a @ b``, on one BLAS thread and on several."""
    from sparselqg._compiled import blas

    if not blas.AVAILABLE:
        pytest.skip("numpy's BLAS has no 64-bit CBLAS here: the structured steps run in numpy")
    rng = np.random.default_rng(m + k + n)
    a = rng.normal(size=(m, 2 * k + 3))[:, 1:k + 1]
    b = rng.normal(size=(k, n + 4))[:, 2:n + 2]
    b_rows = rng.normal(size=(n, k))
    out = np.zeros((m, 2 * n))[:, n:]
    for limit in (1, None):
        with numerics.single_blas_thread() if limit else contextlib.nullcontext():
            assert blas.matmul(a, b, out).tobytes() == (a @ b).tobytes()
            assert blas.matmul(a, b_rows, out, True).tobytes() == (a @ b_rows.T).tobytes()


def test_compiled_matmul_refuses_what_numpy_gives_to_gemv():
    """A product with a row or a column of one (numpy calls gemv or dot there) is refused."""
    from sparselqg._compiled import blas

    with pytest.raises(ValueError, match="does not give to cblas_dgemm"):
        blas.matmul(np.ones((1, 3)), np.ones((3, 4)), np.empty((1, 4)))
