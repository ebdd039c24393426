"""Scenario files: round trips, custom games, and every error naming its key."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import sparselqg as sl
from sparselqg.errors import ScenarioError, ScenarioWarning, SparseLQGError
from sparselqg.studies.cases import load_run_spec, parse_run_spec

ROOT = Path(__file__).resolve().parents[1]


def test_formation_file_is_the_adaptive_case_of_reproduce():
    spec = load_run_spec(ROOT / "scenarios" / "formation.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        ref = sl.scenarios.formation_game("paper", horizon=150)
    for name in ("A", "B", "Q", "q", "R", "c", "W"):
        np.testing.assert_array_equal(getattr(spec.scenario.game, name), getattr(ref.game, name))
    np.testing.assert_array_equal(spec.scenario.prior_cov, ref.prior_cov)
    assert isinstance(spec.regularization, sl.ControlAdaptiveRegularization)
    assert (spec.regularization.L1, spec.regularization.L2) == (1000.0, 250.0)
    assert (spec.r_th, spec.solver, spec.rollouts, spec.seed) == (0.5, "native", 1000, 0)


def test_custom_file_builds_the_game_it_describes():
    spec = load_run_spec(ROOT / "scenarios" / "two_player_partial.toml")
    g = spec.scenario.game
    assert (g.n_players, g.n_states, g.n_controls, g.horizon) == (2, 4, 2, 40)
    assert spec.scenario.observations.groups == [(1, 1), (1, 1)]
    np.testing.assert_array_equal(spec.scenario.observations.C[0][3],
                                  [[1, 0, 0, 0], [0, 0, 1, 0]])


def test_npz_game_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n, m, N, T = 4, 2, 2, 6
    arrays = dict(A=np.eye(n) + 0.1 * rng.normal(size=(n, n)), B=rng.normal(size=(n, m)),
                  Q=np.stack([np.eye(n)] * N), q=np.zeros((N, n)),
                  R=np.stack([np.eye(m)] * N), r=np.zeros((N, m)), W=0.1 * np.eye(n))
    np.savez(tmp_path / "game.npz", **arrays)
    np.savez(tmp_path / "obs.npz", C_0=np.eye(n), C_1=np.eye(n)[:2], V_0=np.eye(n),
             V_1=0.5 * np.eye(2))
    (tmp_path / "s.toml").write_text(
        '[game]\nfile = "game.npz"\nhorizon = 6\nstate_dims = [2, 2]\ncontrol_dims = [1, 1]\n'
        '[observations]\nfile = "obs.npz"\ngroups = [[2, 2], [1, 1]]\n'
        '[prior]\nmean = [0.0, 1.0, 0.0, 0.0]\ncov = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], '
        '[0, 0, 1.0, 0], [0, 0, 0, 1.0]]\n'
        '[regularization]\nkind = "constant"\nvalue = [0.1, 0.2]\n')
    spec = load_run_spec(tmp_path / "s.toml")
    direct = sl.LQGame(state_dims=[2, 2], control_dims=[1, 1], horizon=T, **arrays)
    np.testing.assert_array_equal(spec.scenario.game.A, direct.A)
    np.testing.assert_array_equal(spec.scenario.game.W, direct.W)
    assert spec.scenario.observations.C[1].shape == (T + 1, 2, n)
    design = sl.design_estimator(spec.scenario.game, sl.solve_feedback_nash(spec.scenario.game),
                                 spec.scenario.observations, spec.scenario.prior_cov,
                                 spec.regularization)
    np.testing.assert_array_equal(design.lam[0][0], [0.1, 0.2])


BASE = {"scenario": {"builtin": "formation", "horizon": 5}}


@pytest.mark.parametrize("doc, words", [
    ({**BASE, "design": {"rth": 0.5}}, ["design.rth"]),
    ({**BASE, "bogus": 1}, ["bogus"]),
    ({"scenario": {"builtin": "formation", "horizn": 5}}, ["scenario.horizn"]),
    ({"scenario": {"builtin": "moon"}}, ["moon"]),
    ({"scenario": {"horizon": 5}}, ["scenario.builtin"]),
    ({**BASE, "design": {"r_th": "half"}}, ["design.r_th", "number"]),
    ({**BASE, "design": {"r_th": 0.0}}, ["r_th"]),
    ({**BASE, "design": {"solver": "gurobi"}}, ["design.solver"]),
    ({**BASE, "simulation": {"rollouts": 2.5}}, ["simulation.rollouts", "integer"]),
    ({**BASE, "simulation": {"rollouts": True}}, ["simulation.rollouts"]),
    ({**BASE, "simulation": {"seed": -3}}, ["simulation.seed"]),
    ({**BASE, "regularization": {"kind": "quadratic"}}, ["regularization.kind"]),
    ({**BASE, "regularization": {"kind": "constant", "value": -1.0}}, ["non-negative"]),
    ({**BASE, "regularization": {"kind": "adaptive", "L1": 1.0}}, ["L2"]),
    ({**BASE, "regularization": {"kind": "constant", "value": 1.0, "L1": 2.0}}, ["L1"]),
    ({"game": {"state_dims": [1]}}, ["[observations]"]),
])
def test_bad_documents_name_the_key(doc, words):
    with pytest.raises(SparseLQGError) as info:
        parse_run_spec(doc)
    for word in words:
        assert word in str(info.value)


def test_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = = 3\n')
    with pytest.raises(ScenarioError, match="line 3"):
        load_run_spec(path)


def test_custom_game_errors_name_field_and_agent(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        '[game]\nhorizon = 3\nstate_dims = [1]\ncontrol_dims = [1]\nA = [[1.0]]\n'
        'B = [[1.0]]\nQ = [[[1.0]]]\nq = [[0.0]]\nR = [[[1.0]]]\nr = [[0.0]]\n'
        '[observations]\nC = [[[1.0]]]\nV = [[[-1.0]]]\ngroups = [[1]]\n'
        '[prior]\nmean = [0.0]\ncov = [[1.0]]\n')
    with pytest.raises(SparseLQGError, match=r"V\[0\] at t=0 is not positive definite"):
        load_run_spec(path)


#: Two players with one state each, each agent sensing player 1 first, then player 0.
SWAPPED = '''\
[game]
horizon = 4
state_dims = [1, 1]
control_dims = [1, 1]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[1.0, 0.0], [0.0, 1.0]]
Q = [[[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]]
q = [[0.0, 0.0], [0.0, 0.0]]
R = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
r = [[0.0, 0.0], [0.0, 0.0]]
{extra_game}
[observations]
C = [[[0.0, 1.0], [1.0, 0.0]], [[0.0, 1.0], [1.0, 0.0]]]
V = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
groups = [[1, 1], [1, 1]]
{extra_obs}
[prior]
mean = [0.0, 0.0]
cov = [[1.0, 0.0], [0.0, 1.0]]
[regularization]
kind = "adaptive"
L1 = 1.0
L2 = 2.0
{extra}
'''


def _swapped_file(tmp_path, extra_game="", extra_obs="", extra=""):
    path = tmp_path / "swapped.toml"
    path.write_text(SWAPPED.format(extra_game=extra_game, extra_obs=extra_obs, extra=extra))
    return load_run_spec(path)


def test_a_custom_adaptive_file_reads_its_sensors_targets_from_c(tmp_path):
    spec = _swapped_file(tmp_path)
    assert spec.regularization.sensor_targets == [[1, 0], [1, 0]]
    given = _swapped_file(tmp_path, extra_obs="sensor_targets = [[1, 0], [1, 0]]")
    assert given.scenario.sensor_targets == [[1, 0], [1, 0]]
    assert given.regularization.sensor_targets == [[1, 0], [1, 0]]


def test_a_file_whose_sensor_targets_contradict_c_is_refused_naming_file_and_key(tmp_path):
    with pytest.raises(SparseLQGError, match=r"swapped.toml: observations.sensor_targets: "
                       r"sensor_targets\[0\]\[0\] \(agent 0, sensor 0\) is 0, but"):
        _swapped_file(tmp_path, extra_obs="sensor_targets = [[0, 1], [1, 0]]")


def test_cross_weights_drift_penalty_and_sensor_costs_from_a_file(tmp_path):
    spec = _swapped_file(
        tmp_path, extra_game="S = [[[0.1, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 0.2]]]\n"
                             "drift = [0.5, -0.5]",
        extra="[design]\npenalty = \"whitened\"\nsensor_costs = [[1.0, 2.0], [3.0, 4.0]]")
    game = spec.scenario.game
    reference = sl.LQGame(game.A[0], game.B[0], [q[0] for q in game.Q], [np.zeros(2)] * 2,
                          [r[0] for r in game.R], [np.zeros(2)] * 2, state_dims=[1, 1],
                          control_dims=[1, 1], horizon=4,
                          S=[np.diag([0.1, 0.0]), np.diag([0.0, 0.2])], drift=[0.5, -0.5])
    for name in ("S", "d"):             # d: the drift
        np.testing.assert_array_equal(getattr(game, name), getattr(reference, name))
    assert spec.penalty == "whitened"
    np.testing.assert_array_equal(spec.sensor_costs, [[1.0, 2.0], [3.0, 4.0]])


def test_the_highway_merge_is_a_built_in_scenario():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        spec = parse_run_spec({"scenario": {"builtin": "highway_merge"}})
    assert spec.scenario.game.n_players == 2


def test_the_pursuit_evasion_is_a_built_in_scenario():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        spec = parse_run_spec({"scenario": {"builtin": "pursuit_evasion"}})
    assert spec.scenario.game.n_players == 2


def test_a_file_run_designs_with_its_penalty_and_sensor_costs(tmp_path):
    """``design.penalty`` and ``design.sensor_costs`` of a file reach the design that
    ``sparselqg run`` makes: its summary records them, and its decisions are those of
    design_estimator called with them."""
    import json

    from sparselqg.studies.cases import run_scenario_file

    text = (Path(__file__).resolve().parents[1] / "scenarios" / "two_player_partial.toml"
            ).read_text()
    text = text.replace('solver = "native"', 'solver = "native"\npenalty = "whitened"\n'
                        "sensor_costs = [[1.0, 2.0], [3.0, 1.0]]")
    spec = parse_run_spec(__import__("tomllib").loads(text), base=tmp_path)
    costs = [np.asarray(c) for c in spec.sensor_costs]
    assert spec.penalty == "whitened"
    path = tmp_path / "w.toml"
    path.write_text(text)
    out = run_scenario_file(path, out=tmp_path / "out", show_progress=False)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["penalty"] == "whitened"
    strategy = sl.solve_feedback_nash(spec.scenario.game)
    expected = sl.design_estimator(spec.scenario, strategy, regularization=spec.regularization,
                                   r_th=spec.r_th, penalty="whitened", sensor_costs=costs)
    usage = summary["cases"]["case"]["sensor_usage"]
    np.testing.assert_allclose(np.concatenate(usage),
                               np.concatenate(expected.sensor_usage()), rtol=0, atol=0)


@pytest.mark.parametrize("reader", [
    "import sparselqg as sl; sl.load_design('d.npz')",
    "import sparselqg as sl; sl.AgentEstimator.from_file('d.npz', 0, [0.0])",
    "from sparselqg.studies.cases import load_run_spec; load_run_spec('d.npz')",
], ids=["load_design", "from_file", "scenario"])
def test_a_named_pipe_as_any_input_file_is_refused_at_once(tmp_path, reader):
    """A FIFO blocks its reader until a writer comes (``show f.npz`` and
    ``sl.load_design`` waited forever): every input file is opened by
    ``_files.open_regular``, which refuses it, naming it. In a subprocess with a
    timeout, so that a hang fails the test instead of stalling the suite."""
    import os
    import subprocess
    import sys

    os.mkfifo(tmp_path / "d.npz")
    proc = subprocess.run([sys.executable, "-c", reader], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].endswith(
        "d.npz is a named pipe (FIFO), not a saved sparselqg file (.npz): only regular files "
        "are read") or "d.npz is a named pipe (FIFO), not a TOML file" in proc.stderr


def test_a_device_given_as_a_design_is_refused(tmp_path):
    with pytest.raises(SparseLQGError, match="/dev/null is a device, not a saved sparselqg"):
        sl.load_design("/dev/null")
