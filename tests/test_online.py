"""Tests sparselqg.online: N separately built agent estimators, fed one step's
scheduled measurements at a time, replay a simulate rollout; one agent re-linearising
online is the offline design (the nonlinear cases: tests/test_nonlinear_closed_loop.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem, random_problem
from sparselqg import online
from sparselqg._checks import offsets
from sparselqg.errors import DimensionError, SparseLQGError
from sparselqg.online import AgentEstimator, LinearModel, register_model


def replay(game, strategy, observations, design, x0_mean, rollouts, k):
    """The largest difference between N online estimators, fed rollout k's
    measurements of the scheduled sensors only, and simulate's estimates and controls."""
    agents = [AgentEstimator(design, strategy, game, observations, i, x0_mean)
              for i in range(game.n_players)]
    controls = offsets(game.control_dims)
    worst = 0.0
    for t in range(game.horizon + 1):
        for i, agent in enumerate(agents):
            rows = np.repeat(design.used[i][t], observations.groups[i])
            step = agent.step(t, rollouts.y[i][k, t][rows], sensors=agent.sensors(t))
            scale = 1.0 + np.abs(rollouts.x_hat[k, t, i]).max()
            worst = max(worst, np.abs(step.x_hat - rollouts.x_hat[k, t, i]).max() / scale)
            if t < game.horizon:
                worst = max(worst, np.abs(step.u - rollouts.u[k, t, controls[i]]).max()
                            / (1.0 + np.abs(rollouts.u[k, t]).max()))
            else:
                assert step.u is None
    return worst


@pytest.mark.parametrize("lam", [50.0, 1000.0])
def test_online_agents_replay_a_formation_rollout(lam):
    sc, strategy = formation_problem(30)
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(lam))
    rollouts = sl.simulate(sc.game, strategy, sc.observations, design, sc.x0_mean,
                           sc.prior_cov, n_rollouts=3, seed=4, keep=("x_hat", "u", "y"))
    for k in range(3):
        assert replay(sc.game, strategy, sc.observations, design, sc.x0_mean, rollouts,
                      k) <= 1e-12


@pytest.mark.parametrize("seed", range(3))
def test_online_agents_replay_random_games(seed):
    game, strategy, obs, prior = random_problem(seed)
    design = sl.design_estimator(game, strategy, obs, prior, sl.ConstantRegularization(0.7))
    mean = np.linspace(-1.0, 1.0, game.n_states)
    rollouts = sl.simulate(game, strategy, obs, design, mean, prior, n_rollouts=2, seed=seed,
                           keep=("x_hat", "u", "y"))
    assert replay(game, strategy, obs, design, mean, rollouts, 1) <= 1e-12


@pytest.fixture(scope="module")
def agent_zero():
    sc, strategy = formation_problem(10)
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0))
    return sc, strategy, design


def fresh(agent_zero):
    sc, strategy, design = agent_zero
    return AgentEstimator(design, strategy, sc.game, sc.observations, 0, sc.x0_mean)


def test_a_measurement_of_the_wrong_size_is_refused(agent_zero):
    agent = fresh(agent_zero)
    size = agent.measurement_size(0)
    with pytest.raises(DimensionError, match=rf"agent 0 at t=0: y has {size + 1} values"):
        agent.step(0, np.zeros(size + 1))


def test_an_unscheduled_sensor_is_refused(agent_zero):
    sc, strategy, design = agent_zero
    t = next(t for t in range(11) if not design.used[0][t].all())
    agent = fresh(agent_zero)
    for s in range(t):
        agent.step(s, np.zeros(agent.measurement_size(s)))
    unscheduled = int(np.flatnonzero(~design.used[0][t])[0])
    with pytest.raises(SparseLQGError, match=rf"sensor {unscheduled} is not scheduled"):
        agent.step(t, np.zeros(agent.measurement_size(t)),
                   sensors=[*agent.sensors(t), unscheduled])


def test_steps_out_of_order_are_refused(agent_zero):
    agent = fresh(agent_zero)
    with pytest.raises(SparseLQGError, match="step t=1 out of order, expected t=0"):
        agent.step(1, np.zeros(agent.measurement_size(1)))
    for t in range(11):
        agent.step(t, np.zeros(agent.measurement_size(t)))
    with pytest.raises(SparseLQGError, match="the horizon is over"):
        agent.step(11, [])


def test_a_design_without_gains_is_refused(agent_zero):
    sc, strategy, _ = agent_zero
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0), store=())
    with pytest.raises(SparseLQGError, match="holds no gains"):
        AgentEstimator(design, strategy, sc.game, sc.observations, 0, sc.x0_mean)


def test_agents_from_saved_files_replay_a_rollout(tmp_path):
    """Each agent built from the saved file alone (design, strategy, the game's
    prediction model, its sensors), as on a robot."""
    from sparselqg import saved

    sc, strategy = formation_problem(25)
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0))
    path = saved.save(tmp_path / "robots.npz", design=design, strategy=strategy,
                      game=sc.game, observations=sc.observations)
    rollouts = sl.simulate(sc.game, strategy, sc.observations, design, sc.x0_mean,
                           sc.prior_cov, n_rollouts=1, seed=9, keep=("x_hat", "u", "y"))
    agents = [AgentEstimator.from_file(path, i, sc.x0_mean) for i in range(3)]
    for t in range(26):
        for i, agent in enumerate(agents):
            rows = np.repeat(agent.used[t], sc.observations.groups[i])
            step = agent.step(t, rollouts.y[i][0, t][rows])
            np.testing.assert_allclose(step.x_hat, rollouts.x_hat[0, t, i], rtol=1e-12,
                                       atol=1e-12)
    with pytest.raises(SparseLQGError, match="cannot run an agent on its own"):
        AgentEstimator.from_file(saved.save(tmp_path / "d.npz", design=design), 0,
                                 sc.x0_mean)


def test_a_design_with_constant_observations_saves_loads_and_runs(tmp_path):
    """Observations with no horizon (constant C and V) are saved with the game's
    horizon broadcast for the robot, and load back against the same constant ones."""
    from sparselqg import saved

    sc, strategy = formation_problem(6)
    constant = sl.Observations([C[0] for C in sc.observations.C],
                               [V[0] for V in sc.observations.V], sc.observations.groups)
    assert constant.horizon is None
    design = sl.design_estimator(sc.game, strategy, constant, sc.prior_cov,
                                 sl.ConstantRegularization(50.0))
    path = saved.save(tmp_path / "robots.npz", design=design, strategy=strategy,
                      game=sc.game, observations=constant)
    loaded = saved.load(path, game=sc.game, observations=constant)
    np.testing.assert_array_equal(loaded["design"].used[1], design.used[1])
    rollouts = sl.simulate(sc.game, strategy, constant, design, sc.x0_mean, sc.prior_cov,
                           n_rollouts=1, seed=3, keep=("x_hat", "y"))
    agent = AgentEstimator.from_file(path, 1, sc.x0_mean)
    for t in range(7):
        rows = np.repeat(agent.used[t], constant.groups[1])
        step = agent.step(t, rollouts.y[1][0, t][rows])
        np.testing.assert_allclose(step.x_hat, rollouts.x_hat[0, t, 1], rtol=1e-12,
                                   atol=1e-12)

def test_one_linear_agent_relinearizing_online_is_the_offline_design():
    """With one agent the stacked covariance is its own, so the online group lasso
    (its own covariance, solve_step, the reset rule) must make the design's decisions,
    gains and covariances, at a λ that skips sensors and with the adaptive rule."""
    rng = np.random.default_rng(8)
    n, T = 3, 25
    A = np.eye(n) + 0.2 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, 1))
    W = 0.1 * np.eye(n)
    game = sl.LQGame(A, B, [np.eye(n)], [np.zeros(n)], [np.eye(1)], [np.zeros(1)], W=W,
                     horizon=T, state_dims=[n], control_dims=[1])
    obs = sl.Observations([rng.standard_normal((4, n))], [np.diag([0.2, 0.3, 0.1, 0.5])],
                          [(1, 2, 1)])
    strategy = sl.solve_feedback_nash(game)
    P0 = np.eye(n)
    for reg in (sl.ConstantRegularization(0.6),
                sl.ControlAdaptiveRegularization(L1=0.4, L2=1.0, sensor_targets=[[0, 0, 0]])):
        design = sl.design_estimator(game, strategy, obs, P0, regularization=reg)
        assert 0.1 < design.overall_usage() < 0.9
        agent = AgentEstimator(design, strategy, game, obs, 0, np.zeros(n), relinearize=True,
                               prior_cov=P0, regularization=reg)
        for t in range(T + 1):
            agent.step(t, rng.standard_normal(agent.measurement_size(t)))
        np.testing.assert_array_equal(agent.used, design.used[0])
        np.testing.assert_allclose(agent.K, design.K[0], atol=1e-12)
        np.testing.assert_allclose(agent.Sigma_post, design.Sigma_post[0], atol=1e-12)
        np.testing.assert_allclose(agent.Sigma_prior, design.Sigma_prior[0], atol=1e-12)

def test_relinearize_refuses_a_robot_file_and_a_missing_prior(agent_zero, tmp_path):
    """A saved robot file holds neither W nor V; the online covariance starts from prior_cov."""
    from sparselqg import saved

    sc, strategy, design = agent_zero
    with pytest.raises(SparseLQGError, match="relinearize=True needs prior_cov"):
        AgentEstimator(design, strategy, sc.game, sc.observations, 0, sc.x0_mean,
                       relinearize=True)
    path = saved.save(tmp_path / "r.npz", design=design, strategy=strategy, game=sc.game,
                      observations=sc.observations)
    design, strategy, game, observations = saved.load_robot(path)
    with pytest.raises(SparseLQGError, match="needs the game's W and the sensors' V"):
        AgentEstimator(design, strategy, game, observations, 0, sc.x0_mean, relinearize=True,
                       prior_cov=sc.prior_cov)


def test_a_robot_needs_numpy_and_scipy_only(tmp_path):
    """Loading a saved design and running an agent's estimator with cvxpy, Clarabel,
    Dask, matplotlib, numba, tqdm and threadpoolctl impossible to import."""
    import subprocess
    import sys

    from sparselqg import saved

    sc, strategy = formation_problem(8)
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0))
    path = saved.save(tmp_path / "robot.npz", design=design, strategy=strategy, game=sc.game,
                      observations=sc.observations)
    code = f"""
import importlib.abc, sys
BLOCKED = {{"cvxpy", "clarabel", "dask", "distributed", "matplotlib", "numba", "tqdm",
           "threadpoolctl"}}
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(name + " is not installed on this robot")
sys.meta_path.insert(0, Blocked())
import numpy as np
import sparselqg as sl
agent = sl.AgentEstimator.from_file({str(path)!r}, 1, {sc.x0_mean.tolist()!r})
for t in range(9):
    x_hat, u = agent.step(t, np.zeros(agent.measurement_size(t)))
print("ran", sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ran []"


def test_the_deployment_example_runs():
    """examples/robots.py: three agents from one saved file, in a loop."""
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "robots.py"
    out = subprocess.run([sys.executable, str(example)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "sensor reads of 549 possible" in out.stdout


def test_a_game_with_drift_is_predicted_with_it_in_memory_and_from_a_file(tmp_path):
    """The drift d_t of eq. prior_x_update (LQGame.d): the agents replay simulate's
    estimates with it, built from the objects and from a saved robot file (which
    ignored it before: the prediction was A x + B u alone)."""
    from sparselqg import saved

    rng = np.random.default_rng(5)
    sc, _ = formation_problem(12)
    g = sc.game
    game = sl.LQGame(g.A, g.B, g.Q, g.q, g.R, g.r, W=g.W, state_dims=g.state_dims,
                     control_dims=g.control_dims, drift=rng.normal(size=(12, g.n_states)))
    strategy = sl.solve_feedback_nash(game)
    design = sl.design_estimator(game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0))
    rollouts = sl.simulate(game, strategy, sc.observations, design, sc.x0_mean, sc.prior_cov,
                           n_rollouts=2, seed=1, keep=("x_hat", "u", "y"))
    assert replay(game, strategy, sc.observations, design, sc.x0_mean, rollouts, 1) <= 1e-12
    path = saved.save(tmp_path / "drift.npz", design=design, strategy=strategy, game=game,
                      observations=sc.observations)
    agent = AgentEstimator.from_file(path, 2, sc.x0_mean)
    for t in range(13):
        rows = np.repeat(agent.used[t], sc.observations.groups[2])
        step = agent.step(t, rollouts.y[2][0, t][rows])
        np.testing.assert_allclose(step.x_hat, rollouts.x_hat[0, t, 2], rtol=1e-12, atol=1e-12)


def test_steps_and_sensors_may_be_numpy_integers(agent_zero):
    """What sensors() returns (numpy integers) is what step(sensors=) takes; a step
    counter held as a numpy integer is a step."""
    agent = fresh(agent_zero)
    for t in np.arange(3):
        agent.step(t, np.zeros(agent.measurement_size(t)), sensors=agent.sensors(t))


@pytest.mark.parametrize("call, words", [
    (lambda a: a.step(0.0, np.zeros(a.measurement_size(0))), "t must be an integer"),
    (lambda a: a.step(False, np.zeros(a.measurement_size(0))), "got False"),
    (lambda a: a.sensors(99), "step t=99 is not one of the steps 0..10"),
    (lambda a: a.sensors(-1), "step t=-1 is not one of"),
    (lambda a: a.measurement_size(-1), "step t=-1 is not one of"),
    (lambda a: a.step(0, np.zeros(a.measurement_size(0)), sensors=["a"]),
     "sensors must be integers"),
    (lambda a: a.step(0, np.zeros(a.measurement_size(0)), sensors=[0, 0]),
     "sensor 0 is given twice"),
], ids=["float-t", "bool-t", "t-beyond", "t-negative", "size-negative", "string-sensor",
        "twice"])
def test_bad_steps_and_sensors_are_refused_naming_the_agent(agent_zero, call, words):
    """Each was an IndexError, a matmul error, or step T's schedule read silently."""
    sc, strategy, design = agent_zero
    agent = AgentEstimator(design, strategy, sc.game, sc.observations, 2, sc.x0_mean)
    with pytest.raises(SparseLQGError, match=rf"^agent 2\b.*{words}"):
        call(agent)


def test_agent_true_is_not_agent_one(agent_zero):
    sc, strategy, design = agent_zero
    with pytest.raises(SparseLQGError, match="agent must be an integer, one of 0..2, got True"):
        AgentEstimator(design, strategy, sc.game, sc.observations, True, sc.x0_mean)


def test_an_agent_refuses_a_strategy_or_game_its_design_was_not_made_for(agent_zero):
    """A design for T = 10 with the strategy of T = 12 (its first ten steps would do),
    or with a game of other noise: refused, naming which object differs."""
    sc, strategy, design = agent_zero
    _, longer_strategy = formation_problem(12)
    with pytest.raises(SparseLQGError, match="^AgentEstimator: the strategy given differs"):
        AgentEstimator(design, longer_strategy, sc.game, sc.observations, 0, sc.x0_mean)
    other = sl.Observations([2.0 * C for C in sc.observations.C], sc.observations.V,
                            sc.observations.groups)
    with pytest.raises(SparseLQGError, match="observations given differ from those"):
        AgentEstimator(design, strategy, sc.game, other, 0, sc.x0_mean)


# --------------------------------------------------------- the kinds of game, registered


def test_online_imports_nothing_of_the_nonlinear_package():
    """The nonlinear closed loop imports online (filter_step), so online imports
    no module of sparselqg.nonlinear, not even lazily inside a function: the
    nonlinear package registers its agents' model instead."""
    source = Path(online.__file__).read_text(encoding="utf-8")
    imported = [node.module or "" for node in ast.walk(ast.parse(source))
                if isinstance(node, ast.ImportFrom)]
    imported += [alias.name for node in ast.walk(ast.parse(source))
                 if isinstance(node, ast.Import) for alias in node.names]
    assert not [name for name in imported if "nonlinear" in name], imported


def test_the_nonlinear_game_is_registered_with_its_agents_model():
    from sparselqg.nonlinear.closed_loop import NonlinearModel
    from sparselqg.nonlinear.game import NonlinearGame

    assert online._MODELS[NonlinearGame] is NonlinearModel


def test_a_registered_kind_of_game_brings_its_agents_model(agent_zero, monkeypatch):
    """An estimator for a game of a registered class (or a subclass) is stepped with
    the model its maker returns, called as make(strategy, game, observations, agent)."""
    sc, strategy, design = agent_zero
    monkeypatch.setattr(online, "_MODELS", {})
    made = []

    def make(strategy_, game, observations, agent):
        made.append((strategy_, game, observations, agent))
        return LinearModel(game, strategy_, observations, agent)

    register_model(sl.LQGame, make)
    agent = AgentEstimator(design, strategy, sc.game, sc.observations, 1, sc.x0_mean)
    assert made == [(strategy, sc.game, sc.observations, 1)]
    assert isinstance(agent.model, LinearModel)
    assert agent.step(0, np.zeros(agent.measurement_size(0))).x_hat.shape == (sc.game.n_states,)
