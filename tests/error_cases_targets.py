"""The adaptive rule's targets read from C (issue 14, item 3), and constant
observations taken over a horizon (item 5): a sensor whose player C does not
tell, given targets that C contradicts, a time series one step short. The format
is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import CUSTOM, Case, CliCase, T, design, obs, strategy, varying, write
from sparselqg.errors import DimensionError, SparseLQGError

#: Agent 0's one sensor reads both players' states (their difference).
RELATIVE = np.array([[1.0, -1.0]])

AMBIGUOUS = ("the adaptive rule cannot tell which player agent 0's sensor 0 observes: its rows "
             "of C[0] read the states of players 0, 1; give sensor_targets (sensor_targets[i][ρ] "
             "is the player that agent i's sensor ρ observes)")

RELATIVE_FILE = CUSTOM.replace(
    "C = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
    "C = [[[1.0, -1.0]], [[1.0, 0.0], [0.0, 1.0]]]").replace(
    "V = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
    "V = [[[1.0]], [[1.0, 0.0], [0.0, 1.0]]]").replace(
    "groups = [[1, 1], [1, 1]]", "groups = [[1], [1, 1]]") + '''\
[regularization]
kind = "adaptive"
L1 = 1.0
L2 = 1.0
'''


def relative_obs() -> sl.Observations:
    return sl.Observations(C=[RELATIVE, np.eye(2)], V=[np.eye(1), np.eye(2)],
                           groups=[[1], [1, 1]], horizon=T)


CASES = [
    Case("targets-ambiguous", "design_estimator",
         "adaptive rule, no sensor_targets, a sensor reads the states of players 0 and 1",
         lambda tmp: design(observations=relative_obs(),
                            regularization=sl.ControlAdaptiveRegularization(1.0, 1.0)),
         SparseLQGError, AMBIGUOUS),
    Case("targets-reads-nothing", "design_estimator",
         "adaptive rule, no sensor_targets, a sensor whose rows of C are zero",
         lambda tmp: design(observations=obs(C=[np.array([[1.0, 0.0], [0.0, 0.0]]),
                                                np.eye(2)]),
                            regularization=sl.ControlAdaptiveRegularization(1.0, 1.0)),
         SparseLQGError,
         "the adaptive rule cannot tell which player agent 0's sensor 1 observes: its rows "
         "of C[0] read no state (its rows of C are zero); give sensor_targets "
         "(sensor_targets[i][ρ] is the player that agent i's sensor ρ observes)"),
    Case("targets-contradict-c", "design_estimator",
         "sensor_targets says agent 0's sensor 1 observes player 0; C says player 1",
         lambda tmp: design(regularization=sl.ControlAdaptiveRegularization(
             1.0, 1.0, sensor_targets=[[0, 0], [0, 1]])), SparseLQGError,
         "sensor_targets[0][1] (agent 0, sensor 1) is 0, but the sensor's rows of C[0] read "
         "only player 1's states"),
    Case("targets-count", "design_estimator", "sensor_targets: 1 target for 2 sensors",
         lambda tmp: design(regularization=sl.ControlAdaptiveRegularization(
             1.0, 1.0, sensor_targets=[[0], [0, 1]])), SparseLQGError,
         "sensor_targets[0] has 1 entries, but agent 0 has 2 sensors (one target per sensor)"),
    Case("targets-agents", "design_estimator", "sensor_targets for 3 agents of 2",
         lambda tmp: design(regularization=sl.ControlAdaptiveRegularization(
             1.0, 1.0, sensor_targets=[[0, 1]] * 3)), SparseLQGError,
         "sensor_targets has 3 entries, but there are 2 agents (one list per agent)"),
    Case("targets-block-norms", "ControlAdaptiveRegularization.block_norms",
         "no observations and no sensor_targets",
         lambda tmp: sl.ControlAdaptiveRegularization(1.0, 1.0).block_norms(0, 0, strategy()),
         SparseLQGError, "the adaptive rule reads its sensors' targets from C: pass "
         "observations, or give sensor_targets"),
    Case("obs-over-short", "Observations.over",
         "V with T = 3 steps for the horizon T = 3 (T+1 = 4 expected)",
         lambda tmp: sl.Observations(C=[np.eye(2)] * 2, V=[varying(np.eye(2), T)] * 2,
                                     groups=[[1, 1]] * 2).over(T), DimensionError,
         "V[0] has 3 time steps, expected 4 (T+1 for the horizon T=3)"),
]

CLI_CASES = [
    CliCase("cli-targets-ambiguous",
            "run a custom adaptive scenario whose sensor reads two players, no sensor_targets",
            ("run", "relative.toml", "--out", "out", "--quiet"),
            "sparselqg: error: relative.toml: observations.sensor_targets: " + AMBIGUOUS,
            write("relative.toml", RELATIVE_FILE)),
]
