"""Built-in scenarios: the numbers of the paper's Section IV-A and the swarm."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation
from sparselqg.errors import ScenarioError, ScenarioWarning


def game_cost(game, x, u):
    """Each player's cost in the package's convention, summed over a trajectory."""
    T = game.horizon
    cost = np.zeros(game.n_players)
    for i in range(game.n_players):
        for t in range(T + 1):
            cost[i] += 0.5 * x[t] @ game.Q[i, t] @ x[t] + game.q[i, t] @ x[t] + game.c[i, t]
            if t < T:
                cost[i] += 0.5 * u[t] @ game.R[i, t] @ u[t] + game.r[i, t] @ u[t]
    return cost


def printed_costs(x, u, dt, d, follower_weight=1.0):
    """J^1, J^2, J^3 exactly as printed in Section IV-A (conventions 5, 7, 17)."""
    T = u.shape[0]
    k = np.arange(1, T + 2)
    ref = np.column_stack([30 * np.cos(k * dt), 30 * np.sin(3 * k * dt)])
    p = [x[:, 4 * j:4 * j + 2] for j in range(3)]
    uu = [u[:, 2 * j:2 * j + 2] for j in range(3)]
    J1 = np.sum((p[0] - ref) ** 2) + np.sum(uu[0] ** 2)
    J = [J1]
    for i in (1, 2):
        total = 0.0
        for j in range(3):
            if j == i:
                continue
            total += np.sum((p[i] - p[j] - d[(i, j)]) ** 2) + follower_weight * np.sum(uu[i] ** 2)
        J.append(total)
    return np.array(J)


def test_paper_numbers():
    sc = formation(150)
    g = sc.game
    assert (g.horizon, g.n_states, g.n_controls, g.n_players) == (150, 12, 6, 3)
    dt = 0.05
    A1 = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]])
    B1 = np.array([[dt**2 / 2, 0], [0, dt**2 / 2], [dt, 0], [0, dt]])
    np.testing.assert_allclose(g.A[7], np.kron(np.eye(3), A1))
    np.testing.assert_allclose(g.B[7], np.kron(np.eye(3), B1))
    robot = np.diag([0.25**2, 0.25**2, 1.2**2, 1.2**2])
    np.testing.assert_allclose(sc.prior_cov, np.kron(np.eye(3), robot))
    np.testing.assert_allclose(g.W[3], np.kron(np.eye(3), np.diag([0, 0, 1.44, 1.44])))
    for i in range(3):
        np.testing.assert_array_equal(sc.observations.C[i][0], np.eye(12))
        np.testing.assert_allclose(sc.observations.V[i][0], np.kron(np.eye(3), robot))
        assert sc.observations.groups[i] == (4, 4, 4)
    np.testing.assert_allclose(sc.x0_mean, [30, 0, 0, 0, 28, -2, 0, 0, 32, -2, 0, 0])


@pytest.mark.parametrize("variant", ["paper", "consistent"])
def test_costs_are_the_printed_J(variant):
    sc = formation(variant=variant, horizon=12)
    rng = np.random.default_rng(3)
    x = rng.normal(scale=5.0, size=(13, 12))
    u = rng.normal(size=(12, 6))
    d = {(1, 0): (-2, -2), (2, 0): (2, -2)}
    d.update({(1, 2): (4, 0), (2, 1): (-4, 0)} if variant == "paper"
             else {(1, 2): (-4, 0), (2, 1): (4, 0)})
    d = {k: np.array(v, dtype=float) for k, v in d.items()}
    np.testing.assert_allclose(game_cost(sc.game, x, u), printed_costs(x, u, 0.05, d),
                               rtol=1e-12)


def test_paper_variant_warns_and_consistent_does_not():
    with pytest.warns(ScenarioWarning, match="inconsistent"):
        sl.scenarios.formation_game()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        sl.scenarios.formation_game("consistent")


def test_overrides_and_errors():
    sc = formation(horizon=30, dt=0.1, follower_control_weight=1.0, velocity_noise_std=2.0)
    assert sc.game.horizon == 30
    np.testing.assert_allclose(sc.game.R[1, 0][2:4, 2:4], 2 * np.eye(2))
    assert sc.observations.V[0][0][2, 2] == 4.0
    with pytest.raises(ScenarioError, match="variant"):
        sl.scenarios.formation_game("nope")
    with pytest.raises(ScenarioError, match="horizon"):
        sl.scenarios.formation_game(horizon=0)
    with pytest.raises(ScenarioError, match="reference"):
        formation(horizon=5, reference=np.zeros((3, 2)))


def test_leader_ignores_followers_in_nash_gains():
    sc = formation(horizon=40)
    st = sl.solve_feedback_nash(sc.game, certify=True)
    assert st.certificate < 1e-9
    for t in (0, 10, 20):
        assert np.linalg.norm(st.Gamma[t, :2, 4:]) <= 1e-9 * np.linalg.norm(st.Gamma[t])
        assert np.linalg.norm(st.Gamma[t, 2:4, :4]) > 0.1


def test_swarm_of_three_is_the_consistent_formation_game():
    a = sl.scenarios.swarm_formation(3)
    b = sl.scenarios.formation_game("consistent")
    for name in ("A", "B", "Q", "q", "R", "r", "c", "W"):
        np.testing.assert_array_equal(getattr(a.game, name), getattr(b.game, name))
    np.testing.assert_array_equal(a.x0_mean, b.x0_mean)


def test_swarm_neighbourhoods():
    sc = sl.scenarios.swarm_formation(10, horizon=5, sensing_radius=3.0, coupling_radius=3.0)
    offsets = sl.scenarios.swarm.triangle_offsets(10)
    for i, targets in enumerate(sc.sensor_targets):
        expect = [j for j in range(10) if np.linalg.norm(offsets[i] - offsets[j]) <= 3.0]
        assert targets == expect
        assert i in targets
        assert sc.observations.C[i].shape[1] == 4 * len(targets)
    # displacements are consistent: the follower costs vanish on the formation itself
    x = np.concatenate([np.concatenate([o, [0.0, 0.0]]) for o in offsets])
    for i in range(1, 10):
        value = 0.5 * x @ sc.game.Q[i, 0] @ x + sc.game.q[i, 0] @ x + sc.game.c[i, 0]
        assert abs(value) < 1e-9
    with pytest.raises(ScenarioError, match="n_robots"):
        sl.scenarios.swarm_formation(1)
