"""Sensor schedules and refitted gains, against the λ = 0 design and independent formulas.

The independent pieces written here: the posterior of a gain by the full Joseph
form with an explicit inverse, the refit gain Σ C_Sᵀ(C_S Σ C_Sᵀ + V_S)⁻¹ by
``numpy.linalg.inv``, and a greedy selection that tries every candidate sensor
with those formulas.
"""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation, random_game
from sparselqg import schedules
from sparselqg.errors import DimensionError, SparseLQGError


@pytest.fixture(scope="module")
def formation_args(short_formation):
    """The formation game at T = 20 as a design's first four arguments."""
    sc, strategy = short_formation
    return sc.game, strategy, sc.observations, sc.prior_cov


def random_problem(seed, N=3, T=8):
    """Agents with 3-4 sensors each, general C and correlated V (so refit ≠ paper)."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, N, T)
    n = game.n_states
    C, V, groups = [], [], []
    for _ in range(N):
        sizes = rng.integers(1, 3, size=int(rng.integers(3, 5))).tolist()
        p = sum(sizes)
        C.append(rng.normal(size=(p, n)))
        Vh = rng.normal(size=(p, p))
        V.append(Vh @ Vh.T + 0.3 * np.eye(p))
        groups.append(sizes)
    obs = sl.Observations(C, V, groups, horizon=T)
    return game, sl.solve_feedback_nash(game), obs, 2.0 * np.eye(n)


def single_agent_problem(prior, C, V, groups, T=3):
    """One player who owns the whole state: its error obeys e⁻ = A e + w (a Kalman filter)."""
    n = prior.shape[0]
    game = sl.LQGame(np.eye(n), np.ones((n, 1)), [np.eye(n)], np.zeros((1, n)), [np.eye(1)],
                     np.zeros((1, 1)), W=0.1 * np.eye(n), state_dims=[n], control_dims=[1],
                     horizon=T)
    obs = sl.Observations([C], [V], [groups], horizon=T)
    return game, sl.solve_feedback_nash(game), obs, prior


def joseph_trace(Sigma, K, C, V):
    L = np.eye(Sigma.shape[0]) - K @ C
    return np.trace(L @ Sigma @ L.T + K @ V @ K.T)


def columns_of(used, groups):
    return np.repeat(np.asarray(used, dtype=bool), groups)


def independent_gain(Sigma, C, V, cols, gains):
    """K*[ρ] on the used columns, or the optimal gain on them, with an explicit inverse."""
    K = np.zeros((Sigma.shape[0], C.shape[0]))
    idx = np.flatnonzero(cols)
    if idx.size == 0:
        return K
    if gains == "paper":
        K_star = Sigma @ C.T @ np.linalg.inv(C @ Sigma @ C.T + V)
        K[:, idx] = K_star[:, idx]
    else:
        Cs = C[idx]
        K[:, idx] = Sigma @ Cs.T @ np.linalg.inv(Cs @ Sigma @ Cs.T + V[np.ix_(idx, idx)])
    return K


def independent_greedy(Sigma, C, V, groups, budget, gains):
    """Add, one at a time, the sensor whose addition gives the smallest posterior trace."""
    P = len(groups)
    used = np.zeros(P, dtype=bool)
    for _ in range(min(budget, P)):
        values = []
        for rho in range(P):
            if used[rho]:
                values.append(np.inf)
                continue
            trial = used.copy()
            trial[rho] = True
            K = independent_gain(Sigma, C, V, columns_of(trial, groups), gains)
            values.append(joseph_trace(Sigma, K, C, V))
        used[int(np.argmin(values))] = True
    return used


def assert_same_covariances(a, b, tol=1e-12):
    for i in range(a.n_agents):
        scale = max(1.0, np.abs(a.Sigma_post[i]).max())
        assert np.abs(a.Sigma_post[i] - b.Sigma_post[i]).max() <= tol * scale
        assert np.abs(a.Sigma_prior[i] - b.Sigma_prior[i]).max() <= tol * scale


# ----------------------------------------------------------------------------- dense cases


@pytest.mark.parametrize("gains", ["paper", "refit"])
@pytest.mark.parametrize("problem", ["formation", 0, 1])
def test_all_sensors_equal_the_lambda_zero_design(formation_args, problem, gains):
    args = formation_args if problem == "formation" else random_problem(problem)
    reference = sl.design_estimator(*args, sl.ConstantRegularization(0.0))
    for schedule in (schedules.dense(), schedules.periodic(1), schedules.greedy(4),
                     schedules.greedy(100)):
        design = schedules.schedule_design(*args, schedule, gains)
        assert_same_covariances(design, reference)
        for i in range(design.n_agents):
            assert design.used[i].all()
            np.testing.assert_allclose(design.K[i], reference.K[i], rtol=0, atol=1e-12)
        assert np.isnan(design.lam[0]).all() and np.isnan(design.bound).all()


def test_from_design_with_paper_gains_reproduces_the_lasso_design(formation_args):
    lasso = sl.design_estimator(*formation_args, sl.ConstantRegularization(50.0))
    again = schedules.schedule_design(*formation_args, schedules.from_design(lasso), "paper")
    assert_same_covariances(again, lasso)
    refit = schedules.refit_design(*formation_args, lasso)
    for i in range(3):
        np.testing.assert_array_equal(refit.used[i], lasso.used[i])


# ----------------------------------------------------------------------------- refit


@pytest.mark.parametrize("seed", range(5))
def test_refit_gain_is_the_optimal_gain_on_the_support(seed):
    rng = np.random.default_rng(seed)
    n, groups = 4, [2, 1, 2, 1]
    p = sum(groups)
    X = rng.normal(size=(n, n))
    Sigma = X @ X.T + 0.1 * np.eye(n)
    C = rng.normal(size=(p, n))
    Vh = rng.normal(size=(p, p))
    V = Vh @ Vh.T + 0.2 * np.eye(p)
    for used in ([True, False, True, False], [False, True, True, True], [True] * 4,
                 [False] * 4):
        cols = columns_of(used, groups)
        S = Sigma @ C.T
        M = C @ S + V
        K_star = S @ np.linalg.inv(M)
        refit = schedules.refit_gain(S, M, K_star, cols)
        paper = schedules.paper_gain(S, M, K_star, cols)
        np.testing.assert_allclose(refit, independent_gain(Sigma, C, V, cols, "refit"),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(paper[:, ~cols], 0.0)
        np.testing.assert_array_equal(refit[:, ~cols], 0.0)
        best = joseph_trace(Sigma, refit, C, V)
        assert best <= joseph_trace(Sigma, paper, C, V) + 1e-12 * abs(best)
        for _ in range(20):          # any other gain on the support is worse
            D = rng.normal(size=refit.shape) * cols
            assert joseph_trace(Sigma, refit + 1e-3 * D, C, V) >= best


@pytest.mark.parametrize("seed", range(4))
def test_refit_is_never_worse_step_by_step_from_the_same_prior(seed):
    """Along a whole design, every step's update from that step's prior Σ⁻."""
    args = random_problem(seed)
    game, strategy, obs, prior = args
    schedule = schedules.random(0.5, seed)
    for design in (schedules.schedule_design(*args, schedule, "paper"),
                   sl.design_estimator(*args, sl.ConstantRegularization(0.5))):
        for i in range(obs.n_agents):
            for t in range(game.horizon + 1):
                Sp, C, V = design.Sigma_prior[i][t], obs.C[i][t], obs.V[i][t]
                cols = columns_of(design.used[i][t], obs.groups[i])
                paper = joseph_trace(Sp, independent_gain(Sp, C, V, cols, "paper"), C, V)
                refit = joseph_trace(Sp, independent_gain(Sp, C, V, cols, "refit"), C, V)
                assert refit <= paper + 1e-10 * paper
                # and the design's own posterior is the paper gain's
                if design.method.startswith("schedule"):
                    assert design.trace_post[i, t] == pytest.approx(paper, rel=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_refit_is_never_worse_over_a_whole_trajectory_for_one_agent(seed):
    """With one agent the error covariance follows a Riccati map, monotone in Σ⁻, so
    the refit's posterior trace is at most the paper's at every step. (With several
    agents it need not be: the prior of each agent also depends on the
    cross-covariances of the agents' errors.)"""
    rng = np.random.default_rng(seed)
    n, groups = 3, [1, 2, 1]
    p = sum(groups)
    C = rng.normal(size=(p, n))
    Vh = rng.normal(size=(p, p))
    args = single_agent_problem(np.eye(n), C, Vh @ Vh.T + 0.2 * np.eye(p), groups, T=12)
    for schedule in (schedules.random(0.5, seed), schedules.round_robin()):
        paper = schedules.schedule_design(*args, schedule, "paper")
        refit = schedules.schedule_design(*args, schedule, "refit")
        np.testing.assert_array_equal(paper.used[0], refit.used[0])
        assert (refit.trace_post <= paper.trace_post * (1 + 1e-10)).all()
        assert (refit.trace_prior <= paper.trace_prior * (1 + 1e-10)).all()


# ----------------------------------------------------------------------------- greedy


def test_greedy_on_a_hand_made_case():
    """Σ⁻ = diag(4, 1, 1/4), one sensor per coordinate with unit noise: a sensor of
    variance s removes s²/(s + 1) from the trace, 3.2, 0.5 and 0.05, so the greedy
    order is 0, 1, 2 with either gain option (the sensors are independent)."""
    args = single_agent_problem(np.diag([4.0, 1.0, 0.25]), np.eye(3), np.eye(3), [1, 1, 1])
    for gains in ("paper", "refit"):
        for budget, expected in ((0, [0, 0, 0]), (1, [1, 0, 0]), (2, [1, 1, 0]),
                                 (3, [1, 1, 1])):
            design = schedules.schedule_design(*args, schedules.greedy(budget), gains)
            np.testing.assert_array_equal(design.used[0][0], np.array(expected, dtype=bool))
            assert design.trace_post[0, 0] == pytest.approx(
                5.25 - [0.0, 3.2, 3.7, 3.75][budget], rel=1e-12)


def test_greedy_with_correlated_sensors_prefers_the_complementary_one():
    """Sensors 0 and 1 both read x₀ (1 slightly better); sensor 2 reads x₁, worse alone.
    Budget 1 picks 1; budget 2 then picks 2, not the nearly redundant 0."""
    C = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    V = np.diag([1.1, 1.0, 1.0])
    args = single_agent_problem(np.diag([2.0, 1.5]), C, V, [1, 1, 1])
    for gains in ("paper", "refit"):
        one = schedules.schedule_design(*args, schedules.greedy(1), gains)
        two = schedules.schedule_design(*args, schedules.greedy(2), gains)
        np.testing.assert_array_equal(one.used[0][0], [False, True, False])
        np.testing.assert_array_equal(two.used[0][0], [False, True, True])


@pytest.mark.parametrize("gains", ["paper", "refit"])
@pytest.mark.parametrize("seed", range(4))
def test_greedy_matches_an_independent_greedy(seed, gains):
    args = random_problem(seed)
    game, strategy, obs, prior = args
    for budget in (1, 2):
        design = schedules.schedule_design(*args, schedules.greedy(budget), gains)
        for i in range(obs.n_agents):
            for t in range(game.horizon + 1):
                Sp, C, V = design.Sigma_prior[i][t], obs.C[i][t], obs.V[i][t]
                expected = independent_greedy(Sp, C, V, obs.groups[i], budget, gains)
                np.testing.assert_array_equal(design.used[i][t], expected)
                K = independent_gain(Sp, C, V, columns_of(expected, obs.groups[i]), gains)
                np.testing.assert_allclose(design.K[i][t], K, rtol=1e-9, atol=1e-12)
                assert design.used[i][t].sum() == min(budget, obs.n_sensors(i))


# ----------------------------------------------------------------------------- schedules


def test_round_robin_uses_one_sensor_per_agent_per_step(formation_args):
    design = schedules.schedule_design(*formation_args, schedules.round_robin())
    for i in range(3):
        assert (design.used[i].sum(axis=1) == 1).all()
        np.testing.assert_array_equal(np.argmax(design.used[i], axis=1), np.arange(21) % 3)


def test_periodic_uses_every_kth_step(formation_args):
    design = schedules.schedule_design(*formation_args, schedules.periodic(4), "refit")
    for i in range(3):
        np.testing.assert_array_equal(design.used[i].all(axis=1), np.arange(21) % 4 == 0)
        np.testing.assert_array_equal(design.used[i].any(axis=1), np.arange(21) % 4 == 0)


def test_random_schedules_are_reproducible_by_seed(formation_args):
    game, strategy, obs, prior = formation_args
    first = schedules.schedule_design(*formation_args, schedules.random(0.3, 7))
    again = schedules.schedule_design(*formation_args, schedules.random(0.3, 7), "refit")
    other = schedules.schedule_design(*formation_args, schedules.random(0.3, 8))
    sc = formation(10)
    shorter = schedules.schedule_design(sc.game, sl.solve_feedback_nash(sc.game),
                                        sc.observations, sc.prior_cov,
                                        schedules.random(0.3, 7))
    for i in range(3):
        np.testing.assert_array_equal(first.used[i], again.used[i])     # not the gains
        np.testing.assert_array_equal(first.used[i][:11], shorter.used[i])  # not the horizon
    assert any((first.used[i] != other.used[i]).any() for i in range(3))
    # the fraction used is p: 189 Bernoulli(0.3) draws, 5 standard deviations
    fraction = np.mean([u.mean() for u in first.used])
    assert abs(fraction - 0.3) <= 5 * np.sqrt(0.3 * 0.7 / 189)
    none = schedules.schedule_design(*formation_args, schedules.random(0.0, 1))
    every = schedules.schedule_design(*formation_args, schedules.random(1.0, 1))
    assert not any(u.any() for u in none.used) and all(u.all() for u in every.used)
    from_generator = [schedules.random(0.3, np.random.default_rng(3)) for _ in range(2)]
    assert from_generator[0] == from_generator[1]


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize("make, match", [
    (lambda: schedules.periodic(0), "periodic: k"),
    (lambda: schedules.periodic(1.5), "periodic: k"),
    (lambda: schedules.greedy(-1), "greedy: budget"),
    (lambda: schedules.greedy(True), "greedy: budget"),
    (lambda: schedules.random(1.5, 0), "random: p"),
    (lambda: schedules.random(0.5, -1), "random: seed"),
    (lambda: schedules.from_design("lasso"), "from_design"),
])
def test_bad_schedule_arguments(make, match):
    with pytest.raises(SparseLQGError, match=match):
        make()


def test_bad_design_arguments(formation_args):
    with pytest.raises(SparseLQGError, match="gains must be one of"):
        schedules.schedule_design(*formation_args, schedules.dense(), gains="optimal")
    with pytest.raises(SparseLQGError, match="schedule must be"):
        schedules.schedule_design(*formation_args, "dense")
    with pytest.raises(SparseLQGError, match="propagation"):
        schedules.schedule_design(*formation_args, schedules.dense(), propagation="fast")
    other = random_problem(0)
    with pytest.raises(DimensionError, match=r"design.used\[0\] has shape"):
        schedules.refit_design(*formation_args, sl.design_estimator(
            *other, sl.ConstantRegularization(1.0)))
