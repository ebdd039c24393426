"""Badly scaled and ill-conditioned group lassos against their exact answers (issue 12).

The exact answers come from tests/exact_lasso.py: the problem solved in 192-bit
arithmetic by support enumeration and Newton's method on K, nothing from the
package. Every solver answer must either match it (objective and the sensor
decisions of eq. reset_rule) or be refused with a SolverError; none may be
quietly wrong. The cases are the ones the adversarial probe found: Clarabel on
Σ = 1e8 I, and steps where cond(CΣCᵀ + V) is 1e8 to 1e16 and λ is far below
‖2SM‖, on which both solvers used to return gains off by up to 60 % in the
objective, with wrong decisions.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

import sparselqg as sl
from conftest import rank_deficient_step
from error_cases import T, game, strategy
from exact_lasso import exact_objective, solve_exact
from sparselqg import gains, lasso
from sparselqg.errors import SolverError
from sparselqg.lasso.certify import exact_residual_norm

R_TH = 0.5
#: The package's check of every answer: KKT residual relative to each group's λ.
CHECK_TOL = 1e-9
SOLVERS = ("native", "clarabel")
#: How far above the exact minimum an answer's objective may be (measured: at
#: most 3e-10 for either solver, where the old answers were up to 59 % (native)
#: and 1700 times (Clarabel) above it).
OBJECTIVE_RTOL = 1e-8


def excess(K, problem, exact):
    """f(K)/f(K_exact) − 1, with f evaluated exactly on the float64 data."""
    return float(exact_objective(K, *problem) / exact.objective - 1)


def decisions(K, problem):
    Sigma, C, V, groups, _ = problem
    _, used = gains.reset_rule(K, gains.optimal_gain(Sigma, C, V), groups, R_TH)
    return used


def support(K, groups):
    starts = np.concatenate([[0], np.cumsum(groups)[:-1]])
    return gains.block_norms(K, starts) > 0


def badly_scaled(C):
    """The probe's first case: Σ = 1e8 I, six scalar sensors, V = 1e-2 I, λ = 1000."""
    return 1e8 * np.eye(C.shape[1]), C, 1e-2 * np.eye(6), [1] * 6, 1000.0


def ill_conditioned(seed, fraction):
    """A 5-state step with cond(CΣCᵀ + V) between 3e8 and 1e10 (Σ's eigenvalues
    spread over eight decades, V about 1e-4) and λ a tiny fraction of the
    smallest ‖2(SM)[ρ]‖, the threshold above which every group is zero."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    Sigma = (Q * 10 ** np.linspace(0, 8, 5)) @ Q.T
    Sigma = 0.5 * (Sigma + Sigma.T)
    C = rng.standard_normal((5, 5))
    Vh = rng.standard_normal((5, 5))
    V = 1e-4 * (Vh @ Vh.T / 5 + 0.1 * np.eye(5))
    groups = [2, 2, 1]
    M = C @ Sigma @ C.T + V
    G = Sigma @ C.T @ M
    threshold = min(2 * np.linalg.norm(G[:, a:b]) for a, b in ((0, 2), (2, 4), (4, 5)))
    return Sigma, C, V, groups, fraction * threshold


BADLY_SCALED = {
    "identity C": badly_scaled(np.eye(6)),
    "random C": badly_scaled(np.random.default_rng(7).standard_normal((6, 6))),
}
# Seeds on which the solvers before issue 12 failed: wrong decisions (1, 5), the
# native objective 59 % too high (4), Clarabel's 0.6 % to 150 times too high (all).
ILL_CONDITIONED = {f"seed {s}, lam {f:g}": ill_conditioned(s, f)
                   for s, f in ((1, 1e-10), (4, 1e-10), (5, 1e-10), (4, 1e-8), (7, 1e-6))}


@pytest.fixture(scope="module")
def exact_answers():
    cache = {}

    def get(name, problem, hint):
        if name not in cache:
            cache[name] = solve_exact(*problem, hints=[hint])
        return cache[name]

    return get


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", list(BADLY_SCALED) + list(ILL_CONDITIONED))
def test_answer_matches_the_exact_minimiser(name, solver, exact_answers):
    problem = {**BADLY_SCALED, **ILL_CONDITIONED}[name]
    K = lasso.group_lasso_gain(*problem, solver=solver)
    exact = exact_answers(name, problem, support(K, problem[3]))
    assert 0 <= excess(K, problem, exact) <= OBJECTIVE_RTOL
    np.testing.assert_array_equal(decisions(K, problem), exact.used(R_TH))
    assert lasso.kkt_residual(K, *problem) <= (CHECK_TOL if solver == "native"
                                               else lasso.CLARABEL_CHECK_TOL)


@pytest.mark.parametrize("solver", SOLVERS)
def test_badly_scaled_objective_is_exact(solver, exact_answers):
    """Σ = 1e8 I: the gains are O(1) and the loss is O(1e16) per unit of gain
    error; Clarabel's objective used to be 30 % above the minimum."""
    problem = BADLY_SCALED["identity C"]
    K = lasso.group_lasso_gain(*problem, solver=solver)
    exact = exact_answers("identity C", problem, support(K, problem[3]))
    assert excess(K, problem, exact) <= 1e-12


@pytest.mark.parametrize("solver", SOLVERS)
def test_two_calls_give_identical_answers(solver, monkeypatch):
    """The same input gives the same bits: the first call (which compiles
    Clarabel's problem for the shape) and later ones, also after another problem
    of the same shape went through it in between."""
    monkeypatch.setattr(lasso.clarabel, "_CLARABEL_CACHE", {})
    for name, other in (("random C", "identity C"), ("seed 4, lam 1e-08", "seed 7, lam 1e-06")):
        problem = {**BADLY_SCALED, **ILL_CONDITIONED}[name]
        first = lasso.group_lasso_gain(*problem, solver=solver)
        second = lasso.group_lasso_gain(*problem, solver=solver)
        lasso.group_lasso_gain(*{**BADLY_SCALED, **ILL_CONDITIONED}[other], solver=solver)
        again = lasso.group_lasso_gain(*problem, solver=solver)
        np.testing.assert_array_equal(first, second)
        np.testing.assert_array_equal(first, again)


def test_compiled_answer_failing_the_check_goes_to_the_globalised_solver(monkeypatch):
    """The compiled iteration's own stopping rule (relative to ‖2SM‖) is met on this
    step by a gain 59 % off in the objective; the check refuses it and the
    globalised solver refines it."""
    Sigma, C, V, groups, lam = ILL_CONDITIONED["seed 4, lam 1e-10"]
    M, S = gains.innovation(Sigma, C, V)
    handed_back = []
    original = lasso.solve_globalised
    monkeypatch.setattr(lasso.native, "solve_globalised",
                        lambda *a, **k: handed_back.append(1) or original(*a, **k))
    result = lasso.solve_group_lasso(M, S, groups, np.full(3, lam))
    assert handed_back
    assert result.kkt_residual <= CHECK_TOL
    assert lasso.check_residual(result.K, M, S, groups, np.full(3, lam)) == result.kkt_residual


def test_loose_tolerance_is_refined_to_the_check():
    problem = ILL_CONDITIONED["seed 1, lam 1e-10"]
    Sigma, C, V, groups, lam = problem
    M, S = gains.innovation(Sigma, C, V)
    result = lasso.solve_globalised(M, S, groups, np.full(3, lam), tol=1e-3)
    assert result.kkt_residual <= CHECK_TOL
    exact = solve_exact(*problem, hints=[result.active])
    np.testing.assert_array_equal(decisions(result.K, problem), exact.used(R_TH))


def test_an_answer_that_cannot_pass_the_check_raises(monkeypatch):
    """What the solver cannot bring through the check is an error naming the
    residual, never a result (here: the solver made to return K*)."""
    Sigma, C, V, groups, lam = ILL_CONDITIONED["seed 5, lam 1e-10"]
    M, S = gains.innovation(Sigma, C, V)
    K_star = gains.optimal_gain(Sigma, C, V)
    monkeypatch.setattr(lasso.native, "_descend", lambda *a: lasso.LassoResult(
        K_star, np.ones(3), np.ones(3, bool), 0, 0.0))
    with pytest.raises(SolverError, match=r"fails the optimality check: KKT residual \S+ "
                                          r"relative to the problem's scale, above 1e-09"):
        lasso.solve_globalised(M, S, groups, np.full(3, lam))


def near_singular_observations():
    """Agent 0 has two identical sensors of state 0, V = 1e-7 I, under a prior of
    1e8 I: cond(CΣCᵀ + V) ≈ 2e15, where the gains' round-off exceeds the margins
    of the reset decisions (the probe's case gave gains of 6e11 and all sensors
    used where the exact design uses one)."""
    C = np.array([[1.0, 0.0], [1.0, 0.0]])
    return sl.Observations(C=[C, np.eye(2)], V=[1e-7 * np.eye(2), np.eye(2)],
                           groups=[[1, 1]] * 2, horizon=T)


@pytest.mark.parametrize("propagation", ["structured", "dense"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_design_refuses_a_step_round_off_decides(solver, propagation):
    # Clarabel's answer may already fail the objective test of group_lasso_gain
    with pytest.raises(SolverError, match=r"^agent 0 at t=0: (M = C Sigma C\^T \+ V has a "
                                          r"condition number up to \S+, so round-off decides "
                                          r"whether sensor 0's|the group-lasso answer is not "
                                          r"the minimiser)"):
        sl.design_estimator(game(), strategy(), near_singular_observations(),
                            1e8 * np.eye(2), sl.ConstantRegularization(1.0), solver=solver,
                            propagation=propagation)


def test_design_on_a_well_conditioned_step_still_runs():
    """The same layout with V = 1e-2 I: cond ≈ 2e10 leaves every decision a margin."""
    C = np.array([[1.0, 0.0], [1.0, 0.0]])
    obs = sl.Observations(C=[C, np.eye(2)], V=[1e-2 * np.eye(2), np.eye(2)],
                          groups=[[1, 1]] * 2, horizon=T)
    d = sl.design_estimator(game(), strategy(), obs, 1e8 * np.eye(2),
                            sl.ConstantRegularization(1.0))
    assert d.used[0].shape == (T + 1, 2)


@pytest.mark.parametrize("r_th", [0.5, 1.0])
def test_a_decision_round_off_cannot_flip_is_not_refused(r_th):
    """With λ = 0 every gain block is K*[ρ] itself, used whatever the round-off in
    K*: the same near-singular step is designed, not refused, even at r_th = 1."""
    d = sl.design_estimator(game(), strategy(), near_singular_observations(),
                            1e8 * np.eye(2), sl.ConstantRegularization(0.0), r_th=r_th)
    assert all(u.all() for u in d.used)


@pytest.mark.parametrize("solver", SOLVERS)
def test_an_answer_meeting_kkt_far_from_the_minimiser_is_refused(solver):
    """The probe's case: a gain whose KKT residual passes the check (round-off hides
    errors along M's small eigenvectors) with an objective 1e4 times the exact
    minimum. It is refused, and the exact answer shows the refusal was due."""
    problem = rank_deficient_step(1e-5)
    Sigma, C, V, groups, lam = problem
    M, S = C @ Sigma @ C.T + V, Sigma @ C.T
    unchecked = lasso.solve_group_lasso(M, S, groups, np.full(3, lam)).K
    exact = solve_exact(*problem, hints=[support(unchecked, groups)])
    assert excess(unchecked, problem, exact) > 1.0
    with pytest.raises(SolverError, match=r"^the group-lasso answer is not the minimiser "
                                          r"\(objective \S+, another point reaches \S+\): M = "
                                          r"C Sigma C\^T \+ V has condition number 1\.0e\+10"):
        lasso.group_lasso_gain(*problem, solver=solver)


def test_residual_with_entries_rounded_once_is_exact():
    """The objective test's fallback residual against 300-bit arithmetic, on
    residuals that cancel 1e-12 of KM (float64 keeps no correct digit of them)."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        K = rng.standard_normal((3, 4)) * 10 ** rng.uniform(-5, 9)
        M = rng.standard_normal((4, 4)) * 1e8
        S = K @ M + rng.standard_normal((3, 4)) * 1e-3
        with mp.workprec(300):
            exact = mp.sqrt(mp.fsum(
                (mp.fsum(mp.mpf(K[a, c]) * mp.mpf(M[c, b]) for c in range(4))
                 - mp.mpf(S[a, b])) ** 2 for a in range(3) for b in range(4)))
        assert abs(exact_residual_norm(K, M, S) / float(exact) - 1) < 1e-15
