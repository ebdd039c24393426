"""The regularisation schedules: labels, and the adaptive rule's targets read from C.

Tests sparselqg.regularization.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sparselqg as sl
from sparselqg import regularization
from sparselqg.errors import ScenarioWarning


@pytest.mark.parametrize(("first", "second"), [
    (sl.ControlAdaptiveRegularization(1000.0001, 250.0),
     sl.ControlAdaptiveRegularization(1000.0004, 250.0)),
    (sl.ControlAdaptiveRegularization(1234567, 1.0),
     sl.ControlAdaptiveRegularization(1234568, 1.0)),
    (sl.ControlAdaptiveRegularization(1.0, 1.0), sl.ControlAdaptiveRegularization(1.0, 1.0, 1e-6)),
    (sl.ConstantRegularization(1000.0001), sl.ConstantRegularization(1000.0004)),
])
def test_distinct_schedules_from_the_api_have_distinct_labels(first, second):
    assert first.label() != second.label()


# ---------------------------------------------------------------- the adaptive rule's targets

def _two_robot_game(seed: int, T: int = 6) -> sl.LQGame:
    """Two players with two states each (a position and a velocity), one control each."""
    rng = np.random.default_rng(seed)
    A = np.eye(4) + 0.1 * rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 2))
    Q = [np.diag(rng.uniform(0.5, 2.0, 4)) for _ in range(2)]
    R = [np.diag(rng.uniform(0.5, 2.0, 2)) for _ in range(2)]
    return sl.LQGame(A, B, Q, [np.zeros(4)] * 2, R, [np.zeros(2)] * 2, W=0.1 * np.eye(4),
                     state_dims=[2, 2], control_dims=[1, 1], horizon=T)


#: Agent 0's sensors read player 1's states first, then its own; agent 1's are ordered
#: like the players. Each sensor reads both states of its player.
OTHER_FIRST = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0]], float)
PLAYERS_ORDER = np.eye(4)


def _swapped_observations() -> sl.Observations:
    return sl.Observations([OTHER_FIRST, PLAYERS_ORDER], [np.eye(4)] * 2, [[2, 2]] * 2)


def _lambda_from_blocks(strategy, L1, L2, targets, zero_tol=1e-9):
    """Eq. adaptive_lambda written out from Γ's blocks (conventions 10, 14, 15)."""
    T = strategy.Gamma.shape[0]
    rows = [slice(0, 1), slice(1, 2)]
    cols = [slice(0, 2), slice(2, 4)]
    out = []
    for i, agent_targets in enumerate(targets):
        lam = np.empty((T + 1, len(agent_targets)))
        for t in range(T + 1):
            Gamma = strategy.Gamma[min(max(t - 1, 0), T - 1)]
            for rho, j in enumerate(agent_targets):
                norm = np.sqrt(np.sum(Gamma[rows[i], cols[j]] ** 2))
                lam[t, rho] = L2 if norm <= zero_tol * np.sqrt(np.sum(Gamma**2)) else L1 / norm
        out.append(lam)
    return out


def test_the_adaptive_rule_reads_its_targets_from_c_when_sensors_are_ordered_unlike_players():
    game = _two_robot_game(seed=11)
    strategy = sl.solve_feedback_nash(game)
    rule = sl.ControlAdaptiveRegularization(1.0, 5.0)
    lam = regularization.schedule(rule, strategy, _swapped_observations())
    expected = _lambda_from_blocks(strategy, 1.0, 5.0, [[1, 0], [0, 1]])
    for got, want in zip(lam, expected, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12)
    # the former default (sensor ρ observes player ρ) gives agent 0 the swapped λ
    assert not np.allclose(lam[0], _lambda_from_blocks(strategy, 1.0, 5.0, [[0, 1]] * 2)[0])


def test_given_targets_that_agree_with_c_give_the_inferred_schedule():
    game = _two_robot_game(seed=12)
    strategy = sl.solve_feedback_nash(game)
    observations = _swapped_observations()
    inferred = regularization.schedule(sl.ControlAdaptiveRegularization(1.0, 5.0), strategy,
                                       observations)
    given = regularization.schedule(
        sl.ControlAdaptiveRegularization(1.0, 5.0, sensor_targets=[[1, 0], [0, 1]]),
        strategy, observations)
    for a, b in zip(inferred, given, strict=True):
        np.testing.assert_array_equal(a, b)


def test_given_targets_that_c_contradicts_are_refused():
    strategy = sl.solve_feedback_nash(_two_robot_game(seed=13))
    rule = sl.ControlAdaptiveRegularization(1.0, 5.0, sensor_targets=[[0, 1], [0, 1]])
    with pytest.raises(sl.SparseLQGError, match=r"sensor_targets\[0\]\[0\] \(agent 0, sensor "
                       r"0\) is 0, but the sensor's rows of C\[0\] read only player 1's"):
        regularization.schedule(rule, strategy, _swapped_observations())


def test_a_sensor_reading_two_players_needs_given_targets():
    strategy = sl.solve_feedback_nash(_two_robot_game(seed=14))
    relative = np.array([[1, 0, -1, 0], [0, 1, 0, -1]], float)     # p^0 - p^1: both players
    observations = sl.Observations([relative, np.eye(4)], [np.eye(2), np.eye(4)],
                                   [[2], [2, 2]])
    with pytest.raises(sl.SparseLQGError, match=r"agent 0's sensor 0 observes: its rows of "
                       r"C\[0\] read the states of players 0, 1; give sensor_targets"):
        regularization.schedule(sl.ControlAdaptiveRegularization(1.0, 5.0), strategy,
                                observations)
    given = sl.ControlAdaptiveRegularization(1.0, 5.0, sensor_targets=[[1], [0, 1]])
    lam = regularization.schedule(given, strategy, observations)
    np.testing.assert_allclose(lam[0], _lambda_from_blocks(strategy, 1.0, 5.0, [[1]])[0],
                               rtol=1e-12)


@pytest.mark.parametrize(("factory", "kw"), [
    ("formation_game", {"variant": "paper"}),
    ("formation_game", {"variant": "consistent"}),
    ("swarm_formation", {"n_robots": 5, "sensing_radius": 3.0}),
])
def test_the_built_in_scenarios_targets_are_the_inferred_ones(factory, kw):
    """Where "sensor ρ observes agent ρ" held, reading C gives the same targets."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        sc = getattr(sl.scenarios, factory)(horizon=5, **kw)
    rule = sl.ControlAdaptiveRegularization(1.0, 1.0)
    assert rule.targets(sc.observations, sc.game.state_dims) == sc.sensor_targets


def test_block_norms_without_observations_needs_given_targets():
    strategy = sl.solve_feedback_nash(_two_robot_game(seed=15))
    with pytest.raises(sl.SparseLQGError, match="pass observations, or give sensor_targets"):
        sl.ControlAdaptiveRegularization(1.0, 1.0).block_norms(0, 0, strategy)
    norms = sl.ControlAdaptiveRegularization(1.0, 1.0).block_norms(
        2, 0, strategy, _swapped_observations())
    np.testing.assert_allclose(norms, 1.0 / _lambda_from_blocks(strategy, 1.0, 1.0,
                                                                [[1, 0]])[0][2], rtol=1e-12)
