"""Numerical edge cases of the whole pipeline, where the paper's experiment does not go: long
horizons, ill-conditioned noise, extreme regularisation, singular covariances (no one
module's tests: sparselqg.numerics has tests/test_numerics.py)."""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation, run_edited_scenario
from sparselqg.lasso import kkt_residual


def assert_symmetric_psd(name, mats, rtol=1e-9, exact=True):
    """Symmetric (exactly, or to round-off), smallest eigenvalue ≥ -rtol·‖Σ‖ at every step.

    The posterior is symmetrised after every update, so it is exactly symmetric;
    the prediction is not, so the prior is symmetric to round-off only.
    """
    mats = np.asarray(mats)
    assert np.all(np.isfinite(mats)), name
    asym = np.abs(mats - np.swapaxes(mats, -1, -2)).max(axis=(-2, -1))
    if exact:
        assert not asym.any(), f"{name} is not exactly symmetric (up to {asym.max():.3g})"
    else:
        assert np.all(asym <= 1e-13 * np.abs(mats).max(axis=(-2, -1))), name
    smallest = np.linalg.eigvalsh(mats)[..., 0]
    scale = np.linalg.norm(mats, 2, axis=(-2, -1))
    worst = int(np.argmin(smallest + rtol * scale))
    assert np.all(smallest >= -rtol * scale), (
        f"{name} at t={worst}: smallest eigenvalue {smallest[worst]:.3g}, "
        f"norm {scale[worst]:.3g}")


def assert_design_sound(design, stacked=False):
    for i in range(design.n_agents):
        assert_symmetric_psd(f"Sigma_prior[{i}]", design.Sigma_prior[i], exact=False)
        assert_symmetric_psd(f"Sigma_post[{i}]", design.Sigma_post[i])
        np.testing.assert_allclose(np.trace(design.Sigma_post[i], axis1=1, axis2=2),
                                   design.trace_post[i], rtol=1e-12)
    if stacked:
        assert_symmetric_psd("Sigma_stacked_prior", design.Sigma_stacked_prior, exact=False)
        assert_symmetric_psd("Sigma_stacked_post", design.Sigma_stacked_post)


@pytest.fixture(scope="module")
def long_formation():
    sc = formation(2000)
    return sc, sl.solve_feedback_nash(sc.game)


def test_covariances_stay_symmetric_psd_over_2000_steps(long_formation):
    """The formation game with λ = 50 over T = 2000 (13 periods of the reference path)."""
    sc, strategy = long_formation
    assert sc.game.horizon == 2000
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            sl.ConstantRegularization(50.0), store_stacked=True)
    assert_design_sound(d, stacked=True)
    # bounded: the error covariance reaches a periodic regime, it does not drift
    late, early = d.trace_post[:, 1000:].max(), d.trace_post[:, 100:1000].max()
    assert late <= 1.5 * early
    assert 0.0 < np.mean(d.sensor_usage()) < 1.0
    # the strategy itself stays finite and the value functions symmetric
    assert np.all(np.isfinite(strategy.Gamma)) and np.all(np.isfinite(strategy.alpha))
    np.testing.assert_array_equal(strategy.P, np.swapaxes(strategy.P, -1, -2))


@pytest.mark.slow
def test_adaptive_design_over_4000_steps():
    sc = formation(4000)
    strategy = sl.solve_feedback_nash(sc.game)
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            sl.ControlAdaptiveRegularization(1000.0, 250.0,
                                                             sensor_targets=sc.sensor_targets))
    assert_design_sound(d)


# ----------------------------------------------------------------------------- ill-conditioned V


def rotation(n, rng):
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return q


def ill_conditioned_observations(sc, cond, rng):
    """Every agent measures the whole state (C = I) with a V of condition number ``cond``."""
    n, T = sc.game.n_states, sc.game.horizon
    Vs = []
    for _ in range(sc.game.n_players):
        U = rotation(n, rng)
        V = U @ np.diag(np.geomspace(1.0, 1.0 / cond, n)) @ U.T
        Vs.append(0.5 * (V + V.T))
    return sl.Observations([np.eye(n)] * len(Vs), Vs, sc.observations.groups, horizon=T)


def test_an_ill_conditioned_V_works():
    rng = np.random.default_rng(0)
    sc = formation(30)
    strategy = sl.solve_feedback_nash(sc.game)
    obs = ill_conditioned_observations(sc, 1e8, rng)
    assert np.linalg.cond(obs.V[0][0]) == pytest.approx(1e8, rel=1e-3)
    d = sl.design_estimator(sc.game, strategy, obs, sc.prior_cov,
                            sl.ConstantRegularization(0.05), store=("K", "K_star",
                                                                   "Sigma_prior", "Sigma_post"))
    assert_design_sound(d)
    used = np.concatenate([u.ravel() for u in d.used])
    assert used.any() and not used.all()              # the lasso does choose
    # the native solver's answer satisfies the optimality conditions at chosen steps
    for i in range(3):
        for t in (0, 1, 10, 30):
            Sigma, V = d.Sigma_prior[i][t], obs.V[i][t]
            K = sl.group_lasso_gain(Sigma, np.eye(12), V, obs.groups[i], d.lam[i][t])
            assert kkt_residual(K, Sigma, np.eye(12), V, obs.groups[i], d.lam[i][t]) <= 1e-8
            assert np.all(np.isfinite(K))
    # and the posterior never exceeds the prior where the optimal gain is used everywhere
    d0 = sl.design_estimator(sc.game, strategy, obs, sc.prior_cov, sl.ConstantRegularization(0))
    for i in range(3):
        gap = d0.Sigma_prior[i] - d0.Sigma_post[i]
        assert np.linalg.eigvalsh(gap)[:, 0].min() >= -1e-9 * np.abs(d0.Sigma_prior[i]).max()


# ----------------------------------------------------------------------------- extreme λ


@pytest.mark.parametrize("lam", [0.0, 1e-12, 1e12])
def test_extreme_regularisation(short_formation, lam):
    sc, strategy = short_formation
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            sl.ConstantRegularization(lam), store=("K", "K_star",
                                                                   "Sigma_prior", "Sigma_post"))
    assert_design_sound(d)
    for i in range(3):
        if lam <= 1e-12:      # every sensor used, the gain is the optimal one
            assert d.used[i].all()
            np.testing.assert_array_equal(d.K[i], d.K_star[i])
        else:                 # nothing is worth λ = 1e12: no sensor, no update
            assert not d.used[i].any()
            assert not d.K[i].any()
            np.testing.assert_allclose(d.Sigma_post[i], d.Sigma_prior[i], rtol=1e-12,
                                       atol=1e-14 * np.abs(d.Sigma_prior[i]).max())
    assert np.all(np.isfinite(d.bound)) and np.all(d.bound >= 0)
    if lam == 1e-12:
        assert d.guaranteed[:, :-1].all()              # the theorem covers a tiny λ


@pytest.mark.parametrize("lam", [0.0, 1e-12, 1e12, [0.0, 1e12, 1e-12]])
@pytest.mark.parametrize("solver", ["native", "clarabel"])
def test_extreme_regularisation_in_one_solve(lam, solver):
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    Sigma = A @ A.T + np.eye(3)
    V = np.diag([0.5, 1.0, 2.0])
    K_star = sl.optimal_gain(Sigma, np.eye(3), V)
    K = sl.group_lasso_gain(Sigma, np.eye(3), V, [1, 1, 1], lam, solver=solver)
    lam_v = np.broadcast_to(np.asarray(lam, dtype=float), (3,))
    for rho in range(3):
        if lam_v[rho] >= 1e12:
            assert np.allclose(K[:, rho], 0.0, atol=1e-8)
    if np.all(lam_v <= 1e-12):
        tol = 1e-9 if solver == "native" else 1e-4        # an interior-point method
        np.testing.assert_allclose(K, K_star, rtol=tol, atol=tol)


# ----------------------------------------------------------------------------- singular Σ⁻


@pytest.mark.parametrize("Sigma", [np.diag([1.0, 0.0]), np.zeros((2, 2)),
                                   np.array([[1.0, 1.0], [1.0, 1.0]]),
                                   np.diag([1.0, -1e-18])])
def test_a_singular_prior_gives_a_bound_of_zero(Sigma):
    assert sl.reset_guarantee_bound(Sigma, np.eye(2), 0.5, 2) == 0.0


def test_a_singular_prior_through_the_design(short_formation):
    """A prior that knows robot 0 exactly (a zero block): the bound is 0 at t = 0,
    the design runs, and every covariance stays PSD."""
    sc, strategy = short_formation
    for prior in (sc.prior_cov.copy(), np.zeros((12, 12))):
        prior[:4, :4] = 0.0
        prior[:4, 4:] = prior[4:, :4] = 0.0
        d = sl.design_estimator(sc.game, strategy, sc.observations, prior,
                                sl.ConstantRegularization(50.0))
        assert_design_sound(d)
        np.testing.assert_array_equal(d.bound[:, 0], 0.0)
        assert not d.guaranteed[:, 0].any()
        assert np.all(np.isfinite(d.bound)) and np.all(d.bound[:, -1] > 0)
        rollouts = sl.simulate(sc.game, strategy, sc.observations, d, sc.x0_mean, prior,
                               n_rollouts=4, seed=0, keep=("x",))
        np.testing.assert_array_equal(rollouts.x[:, 0, :4], np.broadcast_to(
            sc.x0_mean[:4], (4, 4)))                    # robot 0 starts exactly at the mean


# ------------------------------------------------------------ overflow (issue 28, item 5)


def _one_player_game(c_per_step, horizon=1):
    """One player, one state, one control: a constant cost ``c_per_step`` a step
    beside a unit quadratic one."""
    return sl.LQGame(np.eye(1), np.eye(1), [np.eye(1)], [np.zeros(1)], [np.eye(1)],
                     [np.zeros(1)], W=0.01 * np.eye(1), state_dims=[1], control_dims=[1],
                     c=[np.full(horizon + 1, c_per_step)], horizon=horizon)


def _simulated(game, x0_mean, prior_cov, n_rollouts=1000):
    strategy = sl.solve_feedback_nash(game)
    obs = sl.Observations(C=[np.eye(1)], V=[np.eye(1)], groups=[[1]], horizon=game.horizon)
    design = sl.design_estimator(game, strategy, obs, prior_cov=prior_cov,
                                 regularization=sl.ConstantRegularization(0.0))
    rollouts = sl.simulate(game, strategy, obs, design, x0_mean, prior_cov=prior_cov,
                           n_rollouts=n_rollouts, seed=0)
    expected = sl.expected_cost(game, strategy, obs, design, x0_mean, prior_cov=prior_cov)
    return rollouts, expected


def test_the_moments_of_costs_of_4_8e307_each_are_finite():
    """Every rollout costs 4.8e307 (two steps of 2.4e307): their sum overflows,
    their mean is 4.8e307 and their spread 0, as the exact expected cost says."""
    rollouts, expected = _simulated(_one_player_game(2.4e307), [0.0], 0.1 * np.eye(1))
    assert np.isfinite(rollouts.cost).all()
    np.testing.assert_array_equal(rollouts.mean_cost, rollouts.cost[0])
    assert rollouts.mean_cost[0] == pytest.approx(expected[0], rel=1e-12)
    np.testing.assert_array_equal(rollouts.std_cost, [0.0])
    np.testing.assert_array_equal(rollouts.sem_cost, [0.0])


def test_the_spread_of_costs_near_1e307_is_that_of_the_costs_in_smaller_units():
    """Costs of order 1e307 that vary (a state of 1e153 with a spread of 1e152): their
    squares overflow; the moments are those of the same costs divided by 2**1000,
    multiplied back, and the mean lies within 5 standard errors of the exact cost."""
    game = _one_player_game(0.0, horizon=2)
    rollouts, expected = _simulated(game, [1e153], 1e304 * np.eye(1))
    small = rollouts.cost * 2.0**-1000
    np.testing.assert_array_equal(rollouts.mean_cost, small.mean(axis=0) * 2.0**1000)
    np.testing.assert_array_equal(rollouts.std_cost, small.std(axis=0, ddof=1) * 2.0**1000)
    assert np.isfinite(rollouts.sem_cost).all()
    assert abs(rollouts.mean_cost[0] - expected[0]) <= 5 * rollouts.sem_cost[0]


def test_ordinary_moments_are_numpys_bits():
    """Where nothing overflows the moments are numpy's mean and std, bit for bit
    (summary.json of the paper's experiment is unchanged)."""
    from sparselqg.simulate import Rollouts

    cost = np.random.default_rng(5).lognormal(3.0, 2.0, (1000, 3))
    rollouts = Rollouts(cost=cost)
    np.testing.assert_array_equal(rollouts.mean_cost, cost.mean(axis=0))
    np.testing.assert_array_equal(rollouts.std_cost, cost.std(axis=0, ddof=1))
    np.testing.assert_array_equal(rollouts.sem_cost, cost.std(axis=0, ddof=1) / np.sqrt(1000))


def test_a_run_whose_costs_square_beyond_the_floats_writes_finite_results(tmp_path):
    """The two carts with a prior mean of 1e90: costs of order 1e181, whose squares
    (in the spread) overflow. The run completes and its summary is strict JSON
    holding a finite spread (it exited 1 on "Out of range float values")."""
    import json

    assert run_edited_scenario(tmp_path, "two_player_partial.toml", "mean = [0.0, 0.0, 2.0, 0.0]",
                               "mean = [1e90, 0, 2, 0]") == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(),
                         parse_constant=lambda name: pytest.fail(f"summary.json holds {name}"))
    for case in summary["cases"].values():
        assert all(0 < s < 1e308 for s in case["std_cost"])
        assert all(m > 1e180 for m in case["mean_cost"])
