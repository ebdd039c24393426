"""The group lasso's penalty (docs/penalty.md): the whitened form does not depend
on the sensors' units, the paper's does; per-sensor costs scale λ."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from scipy.linalg import block_diag

import sparselqg as sl
from conftest import random_problem, run_edited_scenario
from sparselqg import schedules
from sparselqg.problem import Problem
from sparselqg.scenarios import highway_merge

ENGINES = ("compiled", "numpy", "reference")


def one_step_problem():
    """The issue's example: Σ = 1, two sensors of one state, V = diag(0.01, 100)."""
    game = sl.LQGame(np.eye(1), np.eye(1), [np.eye(1)], [np.zeros(1)], [np.eye(1)],
                     [np.zeros(1)], W=np.eye(1), state_dims=[1], control_dims=[1], horizon=1)
    obs = sl.Observations([np.ones((2, 1))], [np.diag([0.01, 100.0])], [[1, 1]], horizon=1)
    return game, sl.solve_feedback_nash(game), obs, np.eye(1)


def clarabel_step(Sigma, C, V, groups, lam, whitened, r_th=0.5):
    """The group lasso of one step written in the original K, by cvxpy and Clarabel,
    then eq. reset_rule by hand: the paper's ‖KM − S‖² + Σλ‖K[ρ]‖, or the
    whitened ‖(KM − S)L⁻ᵀ‖² + Σλ‖K[ρ]L_ρ‖; returns (used, posterior)."""
    M, S = C @ Sigma @ C.T + V, Sigma @ C.T
    edges = np.cumsum([0, *groups])
    blocks = [slice(edges[g], edges[g + 1]) for g in range(len(groups))]
    L = block_diag(*[np.linalg.cholesky(V[b, b]) for b in blocks])
    K = cp.Variable(S.shape)
    weight = np.linalg.inv(L).T if whitened else np.eye(len(M))
    penalty = sum(lam[g] * cp.norm(K[:, b] @ (L[b, b] if whitened else np.eye(b.stop - b.start)),
                                   "fro") for g, b in enumerate(blocks))
    cp.Problem(cp.Minimize(cp.sum_squares((K @ M - S) @ weight) + penalty)).solve(
        solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    K_star = S @ np.linalg.inv(M)
    scale = L if whitened else np.eye(len(M))
    used = np.array([np.linalg.norm(K.value[:, b] @ scale[b, b])
                     >= r_th * np.linalg.norm(K_star[:, b] @ scale[b, b]) for b in blocks])
    gain = K_star * np.repeat(used, groups)[None, :]
    I_KC = np.eye(len(Sigma)) - gain @ C
    return used, I_KC @ Sigma @ I_KC.T + gain @ V @ gain.T


@pytest.mark.parametrize("engine", ENGINES)
def test_one_step_example_paper_drops_the_precise_sensor_whitened_keeps_it(engine):
    game, strategy, obs, prior = one_step_problem()
    lam = sl.ConstantRegularization(2.0)
    expected = {"paper": 0.9998, "whitened": 0.0099}
    for penalty, variance in expected.items():
        design = sl.design_estimator(game, strategy, obs, prior, lam, engine=engine,
                                     penalty=penalty)
        used, post = clarabel_step(np.eye(1), obs.C[0][0], obs.V[0][0], [1, 1], [2.0, 2.0],
                                   penalty == "whitened")
        np.testing.assert_array_equal(design.used[0][0], used)
        np.testing.assert_allclose(design.Sigma_post[0][0], post, rtol=1e-9)
        assert design.Sigma_post[0][0, 0, 0] == pytest.approx(variance, abs=1e-4)
        assert design.penalty == penalty
    assert list(design.used[0][0]) == [True, False]        # whitened: the precise one


def rescaled(obs: sl.Observations, factors) -> sl.Observations:
    """Every sensor's output times its matrix D_ρ: C_ρ → D_ρC_ρ, V → DVDᵀ."""
    C, V = [], []
    for i, D_blocks in enumerate(factors):
        D = block_diag(*D_blocks)
        C.append(D @ obs.C[i])
        V.append(D @ obs.V[i] @ D.T)
    return sl.Observations(C, V, obs.groups, obs.names)


def random_factors(rng, obs, general):
    """Per agent and sensor, D_ρ: diagonal factors near 1e-2 or 1e3 (some negative;
    one size per agent, as V beyond a 1e9 spread is refused), or (``general``) a
    random invertible matrix on groups of two rows or more."""
    out = []
    for i, groups in enumerate(obs.groups):
        agent, size_of_agent = [], (1e-2, 1e3)[i % 2]
        for size in groups:
            if general and size >= 2:
                agent.append(size_of_agent * (rng.normal(size=(size, size)) + 2 * np.eye(size)))
            else:
                agent.append(np.diag(size_of_agent * rng.choice([1.0, -1.0, 3.0], size=size)))
        out.append(agent)
    return out


def assert_same_design(a, b, a_obs, b_obs, factors, problem, strategy):
    for i in range(a.n_agents):
        np.testing.assert_array_equal(a.used[i], b.used[i])
        np.testing.assert_allclose(b.Sigma_post[i], a.Sigma_post[i], rtol=1e-9, atol=1e-12)
        D = block_diag(*factors[i])
        np.testing.assert_allclose(b.K[i] @ D, a.K[i], rtol=1e-9, atol=1e-10 * np.abs(
            a.K[i]).max())                                  # K changes as D⁻¹ on its columns
        np.testing.assert_allclose(b.K[i] @ b_obs.C[i], a.K[i] @ a_obs.C[i], rtol=1e-9,
                                   atol=1e-10)               # KC does not
    game, prior, mean = problem
    cost_a = sl.expected_cost(game, strategy, a_obs, a, mean, prior)
    cost_b = sl.expected_cost(game, strategy, b_obs, b, mean, prior)
    np.testing.assert_allclose(cost_b, cost_a, rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("general", [False, True])
def test_whitened_design_does_not_see_units_on_random_games(seed, general):
    game, strategy, obs, prior = random_problem(seed, T=6)
    factors = random_factors(np.random.default_rng(seed), obs, general)
    other = rescaled(obs, factors)
    lam = sl.ConstantRegularization(5.0)
    a = sl.design_estimator(game, strategy, obs, prior, lam, penalty="whitened")
    b = sl.design_estimator(game, strategy, other, prior, lam, penalty="whitened")
    assert 0 < np.mean([u.mean() for u in a.used]) < 1       # some sensors dropped
    assert_same_design(a, b, obs, other, factors, (game, prior, np.zeros(game.n_states)),
                       strategy)


@pytest.mark.parametrize("engine", ENGINES)
def test_whitened_design_does_not_see_units_on_the_merge(engine):
    merge = highway_merge(horizon=20, merge_step=12, tunnel=(4, 10))
    strategy = sl.solve_feedback_nash(merge.game)
    rng = np.random.default_rng(5)
    radar = rng.normal(size=(2, 2)) + 2 * np.eye(2)            # a general D on the radar
    factors = [[np.diag([1e-3]), np.diag([1e2]), radar],
               [np.diag([1e3]), np.diag([-1e3]), np.diag([1e2, 1e3])]]
    other = rescaled(merge.observations, factors)
    lam = sl.ConstantRegularization(3.0)
    a = sl.design_estimator(merge, strategy, regularization=lam, penalty="whitened",
                            engine=engine)
    b = sl.design_estimator(merge.game, strategy, other, merge.prior_cov, lam,
                            penalty="whitened", engine=engine)
    assert 0 < np.mean([u.mean() for u in a.used]) < 1
    assert_same_design(a, b, merge.observations, other, factors,
                       (merge.game, merge.prior_cov, merge.x0_mean), strategy)


def test_the_paper_penalty_depends_on_units():
    """The same GPS in kilometres instead of metres: the paper's form drops it at
    every step where it used it at every step."""
    merge = highway_merge()
    strategy = sl.solve_feedback_nash(merge.game)
    factors = [[np.diag([1e-3]), np.eye(1), np.eye(2)]] * 2
    other = rescaled(merge.observations, factors)
    lam = sl.ConstantRegularization(0.3)
    a = sl.design_estimator(merge, strategy, regularization=lam)
    b = sl.design_estimator(merge.game, strategy, other, merge.prior_cov, lam)
    assert a.penalty == b.penalty == "paper"
    assert a.sensor_usage()[0][0] == 1.0 and b.sensor_usage()[0][0] == 0.0
    assert sl.expected_cost(merge.game, strategy, other, b, merge.x0_mean, merge.prior_cov)[0] \
        != pytest.approx(sl.expected_cost(merge.game, strategy, merge.observations, a,
                                          merge.x0_mean, merge.prior_cov)[0], rel=1e-6)


@pytest.mark.parametrize("penalty", ["paper", "whitened"])
@pytest.mark.parametrize("engine", ENGINES)
def test_sensor_costs_scale_lambda(penalty, engine):
    game, strategy, obs, prior = random_problem(4, N=2, T=5)
    costs = [[1.0, 4.0], [0.5, 2.0]]
    base = 0.4
    a = sl.design_estimator(game, strategy, obs, prior, sl.ConstantRegularization(base),
                            penalty=penalty, sensor_costs=costs, engine=engine)
    for i in range(2):                          # one agent's λ per sensor at a time
        per_sensor = sl.ConstantRegularization(base * np.array(costs[i]))
        b = sl.design_estimator(game, strategy, obs, prior, per_sensor, penalty=penalty,
                                engine=engine)
        np.testing.assert_array_equal(a.used[i], b.used[i])
        np.testing.assert_allclose(a.lam[i], b.lam[i], rtol=0)
    assert "sensor costs" in a.method


def test_a_problem_in_place_of_the_game_gives_the_same_design():
    game, strategy, obs, prior = random_problem(3, T=4)
    problem = Problem(game, obs, prior, np.zeros(game.n_states))
    lam = sl.ConstantRegularization(0.3)
    a = sl.design_estimator(problem, strategy, regularization=lam)
    b = sl.design_estimator(game, strategy, obs, prior, lam)
    for i in range(game.n_players):
        np.testing.assert_array_equal(a.K[i], b.K[i])
    s = schedules.schedule_design(problem, strategy, schedule=schedules.periodic(2))
    r = schedules.refit_design(problem, strategy, design=a)
    np.testing.assert_array_equal(s.trace_post, schedules.schedule_design(
        game, strategy, obs, prior, schedules.periodic(2)).trace_post)
    np.testing.assert_array_equal(r.used[0], a.used[0])


def test_the_bound_is_nan_in_whitened_coordinates_unless_they_are_the_identity():
    game, strategy, _, prior = random_problem(0, N=2, T=3)
    n = game.n_states
    obs = sl.Observations([np.eye(n)] * 2, [4.0 * np.eye(n)] * 2, [[n]] * 2, horizon=3)
    lam = sl.ConstantRegularization(0.1)
    assert np.isfinite(sl.design_estimator(game, strategy, obs, prior, lam).bound).all()
    assert np.isnan(sl.design_estimator(game, strategy, obs, prior, lam,
                                        penalty="whitened").bound).all()


# ------------------------------------------------------- mixed sensors and units (issue 28, 13)


def test_the_paper_penalty_on_sensors_100_times_apart_warns_once_pointing_to_whitened():
    """The merge's GPS (2 m) and odometry (0.1 m/s) are 400x apart in variance: the
    paper's penalty says so once; the whitened one, and the formation's sensors
    (all alike), do not."""
    import warnings

    from sparselqg.errors import ScenarioWarning

    sc = highway_merge()
    strategy = sl.solve_feedback_nash(sc.game)
    args = (sc.game, strategy, sc.observations, sc.prior_cov, sl.ConstantRegularization(1.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sl.design_estimator(*args)
    said = [w for w in caught if issubclass(w.category, ScenarioWarning)]
    assert len(said) == 1
    assert "agent 0's sensors 'GPS' and 'odometry' have noise variances 400 times apart " \
           "(at t=0)" in str(said[0].message)
    assert "penalty='whitened'" in str(said[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        sl.design_estimator(*args, penalty="whitened")
        formation = sl.scenarios.formation_game("consistent", horizon=5)
        sl.design_estimator(formation.game, sl.solve_feedback_nash(formation.game),
                            formation.observations, formation.prior_cov,
                            sl.ConstantRegularization(50.0))


def test_the_command_line_says_it_in_one_line(tmp_path, capsys):
    assert run_edited_scenario(tmp_path, "two_player_partial.toml", "[[0.01, 0.0], [0.0, 0.09]]",
                               "[[0.01, 0.0], [0.0, 4.0]]") == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warned == [
        "sparselqg: warning: penalty='paper': agent 0's sensors 'cart2' and 'cart1' have noise "
        "variances 400 times apart (at t=0); the paper's penalty on the gain blocks tends to "
        "keep the noisy sensor and drop the precise one: penalty='whitened' weighs each "
        "sensor in units of its own noise (docs/penalty.md)"]


def carts_in_units(u: float, horizon: int = 20):
    """Two carts (state [p1, v1, p2, v2]) with every length, positions and speeds
    alike, in units u times smaller (u = 100: metres to centimetres): x -> u x,
    so B -> u B, Q -> Q/u², W -> u² W, prior -> u² prior and, the sensors reading
    lengths too, C unchanged and V -> u² V. The controls (forces) keep their units."""
    dt = 0.1
    A1, B1 = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[dt * dt / 2], [dt]])
    A, B = block_diag(A1, A1), u * block_diag(B1, B1)
    D = np.array([[1.0, 0.0, -1.0, 0.0]])
    Q = [(2.0 * D.T @ D + 0.1 * np.diag([1.0, 0.5, 0.0, 0.0] if i == 0 else
                                        [0.0, 0.0, 1.0, 0.5])) / u**2 for i in range(2)]
    R = [np.diag([0.2, 0.0]), np.diag([0.0, 0.2])]
    game = sl.LQGame(A, B, Q, [np.zeros(4)] * 2, R, [np.zeros(2)] * 2,
                     W=u**2 * np.diag([0.0, 0.04, 0.0, 0.04]), state_dims=[2, 2],
                     control_dims=[1, 1], horizon=horizon)
    # each agent: its own position (0.2 m), the other's (2 m), its own speed (0.05 m/s)
    C = [np.eye(4)[[0, 2, 1]], np.eye(4)[[2, 0, 3]]]
    V = [u**2 * np.diag([0.04, 4.0, 0.0025])] * 2
    obs = sl.Observations(C=C, V=V, groups=[[1, 1, 1]] * 2, horizon=horizon)
    return game, obs, u**2 * np.diag([1.0, 0.1, 1.0, 0.1])


@pytest.mark.parametrize("penalty, power", [("paper", 4), ("whitened", 1)])
def test_lambda_scales_with_the_length_unit_as_docs_penalty_md_says(penalty, power):
    """In units u = 10 times smaller, λ·u⁴ (paper) or λ·u (whitened) gives the
    decisions of λ in the original units, at every λ of a range that moves them;
    λ itself does not."""
    import warnings

    def used(u, lam):
        game, obs, prior = carts_in_units(u)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")           # the paper's penalty on mixed sensors
            design = sl.design_estimator(game, sl.solve_feedback_nash(game), obs, prior,
                                         sl.ConstantRegularization(lam), penalty=penalty)
        return np.concatenate(design.used)

    u = 10.0
    lams = [0.01, 0.1, 1.0, 10.0] if penalty == "paper" else [0.1, 1.0, 3.0, 10.0]
    moved = False
    for lam in lams:
        original = used(1.0, lam)
        np.testing.assert_array_equal(used(u, lam * u**power), original)
        moved |= not np.array_equal(used(u, lam), original)
    assert moved
    assert len({used(1.0, lam).sum() for lam in lams}) > 1      # the range moves decisions


def test_a_sweep_says_it_once_and_its_workers_say_nothing(tmp_path, capfd):
    """Two tasks on two worker processes: one line, in the project's words (the
    workers printed it with their source lines, once each)."""
    from pathlib import Path

    from sparselqg.cli import main

    source = Path(__file__).resolve().parent.parent / "scenarios" / "two_player_partial.toml"
    text = source.read_text().replace("[[0.01, 0.0], [0.0, 0.09]]", "[[0.01, 0.0], [0.0, 4.0]]")
    (tmp_path / "s.toml").write_text(text)
    (tmp_path / "sweep.toml").write_text(
        'scenario = "s.toml"\nrollouts = 5\nseeds = [0]\n\n[grid]\nr_th = [0.5, 0.7]\n')
    assert main(["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "out"),
                 "--quiet"]) == 0
    err = capfd.readouterr().err
    assert err.count("ScenarioWarning") == 0 and err.count("noise variances") == 1, err
