"""Tests sparselqg.nonlinear.iterated, the iterated update of a nonlinear read, against
independent references: on a linear read, the Kalman update with the optimal gain of
the rows read (one step from anywhere); on a range–bearing read, the mode of the
posterior found by scipy's minimiser, and the posterior's stationarity condition."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

pytest.importorskip("jax")

from sparselqg.nonlinear import NonlinearObservations, range_bearing, wrap_angle  # noqa: E402
from sparselqg.nonlinear.iterated import gauss_newton  # noqa: E402


def spd(rng, size, scale=1.0):
    M = rng.standard_normal((size, size))
    return scale * (M @ M.T / size + 0.2 * np.eye(size))


def test_on_a_linear_read_one_step_is_the_optimal_gain_of_the_rows_read():
    """From any first iterate, one step gives x⁻ + K_S (y_S - C_S x⁻) with
    K_S = P C_Sᵀ (C_S P C_Sᵀ + N_SS)⁻¹: the unscheduled rows (with anything in y) are
    not read, and the noise's cross terms to them play no part."""
    rng = np.random.default_rng(0)
    n, p, R = 5, 4, 7
    C, P, N = rng.standard_normal((p, n)), spd(rng, n), spd(rng, p, 0.3)
    prior, start = rng.standard_normal((R, n)), rng.standard_normal((R, n))
    y = rng.standard_normal((R, p))
    mask = np.array([True, False, True, True])
    out = gauss_newton(prior, start, y, mask, P, N, lambda y, x: y - x @ C.T,
                       lambda x: np.broadcast_to(C, (x.shape[0], p, n)), 1)
    S = np.flatnonzero(mask)
    K = P @ C[S].T @ np.linalg.inv(C[S] @ P @ C[S].T + N[np.ix_(S, S)])
    np.testing.assert_allclose(out, prior + (y[:, S] - prior @ C[S].T) @ K.T, rtol=1e-12,
                               atol=1e-12)


@pytest.fixture(scope="module")
def bearing_read():
    """A robot at the origin heading along x reads the range and bearing to a point
    whose prior is wide against the read (2 m from it, 0.5 m spread, bearing σ 0.02)."""
    sensing = NonlinearObservations([[range_bearing((0, 1, 2), (3, 4), 0.05, 0.02)]])
    P = np.diag([1e-4, 1e-4, 1e-4, 0.25, 0.25])
    prior = np.array([0.0, 0.0, 0.0, 2.0, 0.0])
    truth = np.array([0.0, 0.0, 0.0, 1.6, 0.9])
    y = sensing.measure(0, truth, 0)
    return sensing, P, prior, y


def test_on_a_nonlinear_read_the_iterations_reach_the_posterior_mode(bearing_read):
    """Gauss–Newton's fixed point is the posterior's mode: scipy's minimiser of
    ½(x - x⁻)ᵀP⁻¹(x - x⁻) + ½ rᵀN⁻¹r, r = y - h(x) (the bearing wrapped), from the
    prior; and the gain step alone is far from it (the reason for iterating)."""
    sensing, P, prior, y = bearing_read
    N = sensing.noise(0)

    def residual(y, x):
        return sensing.innovation(0, y, x, 0)

    def objective(x):
        r = residual(y[None], x[None])[0]
        d = x - prior
        return 0.5 * (d @ np.linalg.solve(P, d) + r @ np.linalg.solve(N, r))
    H = sensing.jacobian(0, prior, 0)
    first = prior + P @ H.T @ np.linalg.solve(H @ P @ H.T + N, residual(y[None], prior[None])[0])
    iterated = gauss_newton(prior[None], first[None], y[None], np.ones(2, dtype=bool), P, N,
                            residual, lambda x: sensing.jacobian(0, x, 0), 20)[0]
    mode = scipy.optimize.minimize(objective, prior, method="BFGS", options={"gtol": 1e-10}).x
    np.testing.assert_allclose(iterated, mode, atol=1e-5)
    assert np.linalg.norm(first - mode) > 100 * np.linalg.norm(iterated - mode)
    # the stationarity of the mode: P⁻¹(x - x⁻) = Hᵀ N⁻¹ (y - h(x))
    Hm = sensing.jacobian(0, iterated, 0)
    r = residual(y[None], iterated[None])[0]
    np.testing.assert_allclose(np.linalg.solve(P, iterated - prior),
                               Hm.T @ np.linalg.solve(N, r), atol=1e-6)
    assert abs(r[1]) < np.pi and r[1] == wrap_angle(r[1])


def test_the_written_out_cholesky_solve_is_lapacks():
    """The fused program's solve (no LAPACK call) against numpy's on a batch of random
    symmetric positive definite systems; on a nearly singular one (condition ~1e7, where
    two solvers' answers differ by cond·ε) it is backward stable, as Cholesky is."""
    from sparselqg.nonlinear.iterated import cholesky_solve

    rng = np.random.default_rng(1)
    S = np.stack([spd(rng, 6) for _ in range(20)])
    S[3] += 1e6 * np.outer(np.ones(6), np.ones(6))
    r = rng.standard_normal((20, 6))
    ours = cholesky_solve(S, r)
    expected = np.linalg.solve(S, r[..., None])[..., 0]
    well = np.arange(20) != 3
    np.testing.assert_allclose(ours[well], expected[well], rtol=1e-12, atol=1e-13)
    backward = np.linalg.norm(np.einsum("rij,rj->ri", S, ours) - r, axis=1) / (
        np.linalg.norm(S, axis=(1, 2)) * np.linalg.norm(ours, axis=1))
    assert backward.max() < 1e-14
