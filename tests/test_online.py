"""Tests sparselqg.online: N separately built agent estimators, fed one step's
scheduled measurements at a time, replay a simulate rollout."""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem, random_problem
from sparselqg._checks import offsets
from sparselqg.errors import DimensionError, SparseLQGError
from sparselqg.online import AgentEstimator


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
