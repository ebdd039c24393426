"""Bad inputs of issue 12 that must be refused, never misread: numbers that are not
real numbers, ragged arrays, sensor names, displacements, files that are not
regular files or not UTF-8, absurd horizons and noise levels, and the messages
that said the wrong thing. The format is that of ``error_cases.py``."""

from __future__ import annotations

import os
from fractions import Fraction
from unittest import mock

import numpy as np

import sparselqg as sl
from error_cases import (
    CUSTOM,
    Case,
    CliCase,
    custom,
    design,
    doc,
    game,
    obs,
    parse,
    simulate,
    strategy,
    sweep,
    toml_file,
    write,
)
from sparselqg.errors import (
    DimensionError,
    NotPositiveDefiniteError,
    ScenarioError,
    SparseLQGError,
)
from sparselqg.scenarios import formation_game, swarm_formation
from sparselqg.studies.cases import load_run_spec
from sparselqg.studies.sweep import load_sweep

BIG_T = 2**63 - 1
DATES = np.array(["2026-01-01", "2026-01-02"], dtype="datetime64[D]")
HERMITIAN = np.array([[1.0, 1j], [-1j, 2.0]])
FORMATION_FILE = '[scenario]\nbuiltin = "formation"\nhorizon = 2\n'


def formation(**kw):
    return lambda tmp: formation_game(horizon=3, **kw)


def fifo(name: str):
    def setup(tmp):
        os.mkfifo(tmp / name)
    return setup


def on_fifo(name: str, loader, setup=None):
    """``loader`` given ``tmp/name`` after making it a named pipe (it must not block)."""
    def call(tmp):
        fifo(name)(tmp)
        if setup is not None:
            setup(tmp)
        return loader(tmp / name)
    return call


def custom_with_npy(tmp):
    np.save(tmp / "g.npy", np.eye(2))
    return custom("[game]\n", '[game]\nfile = "g.npy"\n')(tmp)


def unreadable(tmp):
    """A file that this user may not read (faked: the tests may run as root)."""
    path = tmp / "s.toml"
    path.write_text(FORMATION_FILE)
    with mock.patch("os.open", side_effect=PermissionError(13, "Permission denied")):
        return load_run_spec(path)


def latin1(tmp):
    path = tmp / "s.toml"
    path.write_bytes('[scenario]\nbuiltin = "formation"\nname = "café"\n'.encode("latin-1"))
    return load_run_spec(path)


def constant_lam_none_callable(t, agent, strategy):
    """A custom schedule that forgets to return at t=1."""
    if t != 1:
        return 1.0
    return None


CASES = [
    # ---- numbers that are not real numbers (item 10)
    Case("inputs-string-number", "LQGame", "A holds the string \"1.0\"",
         lambda tmp: game(A=[["1.0", 0.0], [0.0, 1.0]]), DimensionError,
         "A[0][0] must be a real number, got a string '1.0'"),
    Case("inputs-arabic-digit", "scenario file", "prior.mean holds the string \"٣\"",
         custom("mean = [0.0, 0.0]", 'mean = [0.0, "٣"]'), DimensionError,
         "{tmp}/s.toml: 'prior.mean'[1] must be a real number, got a string '٣'"),
    Case("inputs-bool-number", "LQGame", "B holds true among numbers",
         lambda tmp: game(B=[[True, 0.0], [0.0, 1.0]]), DimensionError,
         "B[0][0] must be a real number, got true/false (True)"),
    Case("inputs-bool-toml", "scenario file", "game.A holds true among numbers",
         custom("A = [[1.0, 0.0], [0.0, 1.0]]", "A = [[true, 0.0], [0.0, 1.0]]"),
         DimensionError, "{tmp}/s.toml: game.A: A[0][0] must be a real number, got true/false "
         "(True)"),
    Case("inputs-bool-array", "LQGame", "A is a boolean array",
         lambda tmp: game(A=np.eye(2, dtype=bool)), DimensionError,
         "A must hold real numbers, got an array of true/false values (dtype bool)"),
    Case("inputs-complex-A", "LQGame", "A is complex",
         lambda tmp: game(A=np.eye(2) * (1 + 1j)), DimensionError,
         "A must hold real numbers, got an array of complex numbers (dtype complex128)"),
    Case("inputs-complex-V", "Observations", "agent 0's V is Hermitian, not real",
         lambda tmp: obs(V=[HERMITIAN, np.eye(2)]), DimensionError,
         "V[0] must hold real numbers, got an array of complex numbers (dtype complex128)"),
    Case("inputs-complex-list", "Observations", "agent 1's V, a list holding 1j",
         lambda tmp: obs(V=[np.eye(2), [[1.0, 1j], [-1j, 2.0]]]), DimensionError,
         "V[1][0][1] must be a real number, got a complex number 1j"),
    Case("inputs-complex-prior", "design_estimator", "prior_cov is complex",
         lambda tmp: design(prior_cov=HERMITIAN), DimensionError,
         "prior_cov must hold real numbers, got an array of complex numbers "
         "(dtype complex128)"),
    Case("inputs-datetime", "simulate", "x0_mean is an array of dates",
         lambda tmp: simulate(x0_mean=DATES), DimensionError,
         "x0_mean must hold real numbers, got an array of dates (dtype datetime64[D])"),
    Case("inputs-masked", "LQGame", "W is a masked array",
         lambda tmp: game(W=np.ma.masked_array(np.eye(2), mask=np.eye(2) == 0)),
         DimensionError, "W is a masked array: fill or drop its masked entries (e.g. with "
         ".filled()) before passing it"),
    Case("inputs-object", "LQGame", "A holds Fractions (an object array)",
         lambda tmp: game(A=np.array([[Fraction(1), 0], [0, 1]], dtype=object)),
         DimensionError,
         "A must hold real numbers, got an array of Python objects (dtype object)"),
    Case("inputs-huge-int", "LQGame", "A holds the integer 10**400",
         lambda tmp: game(A=[[10**400, 0], [0, 1]]), DimensionError,
         "A holds an integer beyond the float range (about 1.8e308)"),
    Case("inputs-r_th-string", "design_estimator", "r_th = \"0.5\"",
         lambda tmp: design(r_th="0.5"), sl.SparseLQGError,
         "r_th must be a number in (0, 1], got '0.5'"),
    Case("inputs-r_th-bool", "design_estimator", "r_th = True",
         lambda tmp: design(r_th=True), sl.SparseLQGError,
         "r_th must be a number in (0, 1], got True"),
    Case("inputs-names-string", "Observations", "names = [\"ab\", \"cd\"]",
         lambda tmp: obs(names=["ab", "cd"]), DimensionError,
         "names[0] must be a list of sensor names (one string per sensor), got 'ab'"),
    Case("inputs-names-number", "Observations", "a sensor named 1",
         lambda tmp: obs(names=[["a", "b"], ["c", 1]]), DimensionError,
         "names[1][1] (agent 1, sensor 1) must be a string, got 1"),
    Case("inputs-state-dims-nested", "scenario file", "game.state_dims = [[1], [1]]",
         custom("state_dims = [1, 1]", "state_dims = [[1], [1]]"), DimensionError,
         "{tmp}/s.toml: game.state_dims: state_dims[0] must be a positive integer, got [1]"),
    Case("inputs-disp-123", "scenario file", "displacement key \"123\"",
         parse(doc(scenario={"displacements": {"123": [1.0, 2.0]}})), ScenarioError,
         "'scenario.displacements' key '123' must be two different robot numbers from 1 "
         "to 3, such as \"21\" (d^21)"),
    Case("inputs-disp-00", "scenario file", "displacement key \"00\"",
         parse(doc(scenario={"displacements": {"00": [1.0, 2.0]}})), ScenarioError,
         "'scenario.displacements' key '00' must be two different robot numbers from 1 "
         "to 3, such as \"21\" (d^21)"),
    Case("inputs-disp-11", "scenario file", "displacement key \"11\"",
         parse(doc(scenario={"displacements": {"11": [1.0, 2.0]}})), ScenarioError,
         "'scenario.displacements' key '11' must be two different robot numbers from 1 "
         "to 3, such as \"21\" (d^21)"),
    Case("inputs-disp-99", "scenario file", "displacement key \"99\" (robot 9 of 3)",
         parse(doc(scenario={"displacements": {"99": [1.0, 2.0]}})), ScenarioError,
         "'scenario.displacements' key '99' must be two different robot numbers from 1 "
         "to 3, such as \"21\" (d^21)"),
    Case("inputs-disp-value", "scenario file", "displacement d^21 of three numbers",
         parse(doc(scenario={"displacements": {"21": [1.0, 2.0, 3.0]}})), ScenarioError,
         "scenario: displacement d^21 has shape (3,), expected (2,): (dx, dy)"),
    Case("inputs-disp-list", "scenario file", "displacements = [1, 2]",
         parse(doc(scenario={"displacements": [1, 2]})), ScenarioError,
         "'scenario.displacements' must be a table such as {21 = [-2.0, -2.0]} (d^21), "
         "got [1, 2]"),
    Case("inputs-disp-api-key", "formation_game", "displacements key (0, 3): no robot 3",
         formation(displacements={(0, 3): (1.0, 2.0)}), ScenarioError,
         "displacements key (0, 3) must be two different robots (i, j), counted from 0 to 2"),
    Case("inputs-disp-api-list", "formation_game", "displacements = [1, 2]",
         formation(displacements=[1, 2]), ScenarioError,
         "displacements must map robot pairs (i, j) to d^ij = (dx, dy), got [1, 2]"),
    Case("inputs-targets-bool", "ControlAdaptiveRegularization",
         "sensor_targets = [[True, False]]",
         lambda tmp: sl.ControlAdaptiveRegularization(1.0, 2.0, sensor_targets=[[True, False]]),
         sl.SparseLQGError, "sensor_targets must be one list of agent numbers per agent, got "
         "[[True, False]]"),
    Case("inputs-targets-float", "ControlAdaptiveRegularization", "sensor_targets = [[1.5]]",
         lambda tmp: sl.ControlAdaptiveRegularization(1.0, 2.0, sensor_targets=[[1.5]]),
         sl.SparseLQGError,
         "sensor_targets must be one list of agent numbers per agent, got [[1.5]]"),
    Case("inputs-radius-bool", "swarm_formation", "coupling_radius = True",
         lambda tmp: swarm_formation(4, 3, coupling_radius=True), ScenarioError,
         "coupling_radius must be a positive number, got True"),
    # ---- input mistakes that were internal errors (item 8)
    Case("inputs-ragged-api", "LQGame", "player 0's Q has rows of 2 and 1 numbers",
         lambda tmp: game(Q=[[[1.0, 0.0], [0.0]], np.eye(2)]), DimensionError,
         "Q[0] is ragged: Q[0][1] has 1 entry but Q[0][0] has 2 entries"),
    Case("inputs-ragged-toml", "scenario file", "game.A with rows of 2 and 1 numbers",
         custom("A = [[1.0, 0.0], [0.0, 1.0]]", "A = [[1.0, 0.0], [0.0]]"), DimensionError,
         "{tmp}/s.toml: game.A: A is ragged: A[1] has 1 entry but A[0] has 2 entries"),
    Case("inputs-ragged-obs", "Observations", "agent 1's C, rows of 2 and 3 numbers",
         lambda tmp: obs(C=[np.eye(2), [[1.0, 0.0], [0.0, 1.0, 0.0]]]), DimensionError,
         "C[1] is ragged: C[1][1] has 3 entries but C[1][0] has 2 entries"),
    Case("inputs-npy", "scenario file", "game.file names an .npy file",
         custom_with_npy, ScenarioError,
         "{tmp}/s.toml: 'game.file': {tmp}/g.npy is an .npy file (one array); 'game.file' "
         "needs an .npz "
         "archive of named arrays (numpy.savez)"),
    Case("inputs-npz-text", "scenario file", "game.file names a text file",
         lambda tmp: ((tmp / "g.npz").write_text("A = 1\n"),
                      custom("[game]\n", '[game]\nfile = "g.npz"\n')(tmp)), ScenarioError,
         "{tmp}/s.toml: 'game.file': {tmp}/g.npz is not an .npz archive (numpy.savez writes one)"),
    Case("inputs-npz-truncated", "scenario file", "game.file names a truncated .npz",
         lambda tmp: ((tmp / "g.npz").write_bytes(b"PK\x03\x04 cut short"),
                      custom("[game]\n", '[game]\nfile = "g.npz"\n')(tmp)), ScenarioError,
         "{tmp}/s.toml: 'game.file': cannot read {tmp}/g.npz as .npz (File is not a zip file)"),
    Case("inputs-dt-nan", "scenario file", "scenario.dt = nan",
         parse(doc(scenario={"dt": float("nan")})), ScenarioError,
         "scenario.dt: dt must be a positive number, got nan"),
    Case("inputs-dt-inf", "scenario file", "scenario.dt = inf",
         parse(doc(scenario={"dt": float("inf")})), ScenarioError,
         "scenario.dt: dt must be a positive number, got inf"),
    Case("inputs-dt-1e308", "scenario file", "scenario.dt = 1e308",
         parse(doc(scenario={"dt": 1e308})), ScenarioError,
         "scenario.dt: dt = 1e+308 is too large: its square overflows"),
    Case("inputs-custom-dt-nan", "scenario file", "game.dt = nan in a custom game",
         custom("horizon = 3\n", "horizon = 3\ndt = nan\n"), ScenarioError,
         "{tmp}/s.toml: 'game.dt' must be a positive finite number, got nan"),
    Case("inputs-custom-dt-1e308", "scenario file", "game.dt = 1e308 in a custom game",
         custom("horizon = 3\n", "horizon = 3\ndt = 1e308\n"), ScenarioError,
         "{tmp}/s.toml: 'game.dt' = 1e+308 is too large: the time axis T*dt = 3*1e+308 overflows"),
    Case("inputs-horizon-formation", "scenario file", "scenario.horizon = 2**63 - 1",
         parse(doc(scenario={"horizon": BIG_T})), DimensionError,
         "scenario: the game's cost and noise arrays over 9223372036854775808 steps would "
         "need 5.09e+13 GiB, more than this machine's memory: is the horizon right?"),
    Case("inputs-horizon-game", "LQGame", "horizon = 2**63 - 1",
         lambda tmp: game(horizon=BIG_T), DimensionError,
         "A over 9223372036854775807 steps would need 2.75e+11 GiB, more than this "
         "machine's memory: is the horizon right?"),
    Case("inputs-horizon-obs", "Observations", "horizon = 2**63 - 1",
         lambda tmp: obs(horizon=BIG_T), DimensionError,
         "C[0] over 9223372036854775808 steps would need 2.75e+11 GiB, more than this "
         "machine's memory: is the horizon right?"),
    Case("inputs-zero-rows", "Observations", "agent 1 has no sensor (C with no rows)",
         lambda tmp: obs(C=[np.eye(2), np.zeros((0, 2))], V=[np.eye(2), np.zeros((0, 0))],
                         groups=[[1, 1], []]), DimensionError,
         "C[1] has no rows: agent 1 has no sensor (every agent needs at least one)"),
    Case("inputs-noise-overflow", "scenario file", "scenario.velocity_noise_std = 1e200",
         parse(doc(scenario={"velocity_noise_std": 1e200})), ScenarioError,
         "scenario.velocity_noise_std: velocity_noise_std = 1e+200 is too large: its square "
         "overflows"),
    Case("inputs-disp-overflow", "formation_game", "d^21 = (1e200, 0)",
         formation(displacements={(1, 0): (1e200, 0.0)}), ScenarioError,
         "displacement d^21 is too large: its squared norm overflows"),
    Case("inputs-reference-overflow", "formation_game", "a reference path at 1e160",
         formation(reference=np.full((4, 2), 1e160)), ScenarioError,
         "reference is too large: its squared norm overflows"),
    Case("inputs-spacing-overflow", "swarm_formation", "spacing = 1e200",
         lambda tmp: swarm_formation(4, 3, spacing=1e200), ScenarioError,
         "spacing = 1e+200 is too large: its square overflows"),
    Case("inputs-process-noise-overflow", "swarm_formation", "process_velocity_std = 1e160",
         lambda tmp: swarm_formation(4, 3, process_velocity_std=1e160),
         ScenarioError, "process_velocity_std = 1e+160 is too large: its square overflows"),
    # ---- files: only regular UTF-8 files are read (items 7 and 8)
    Case("inputs-fifo-scenario", "scenario file", "the scenario file is a named pipe",
         on_fifo("s.toml", load_run_spec), ScenarioError,
         "{tmp}/s.toml is a named pipe (FIFO), not a TOML file: only regular files are read"),
    Case("inputs-fifo-sweep", "sweep file", "the sweep file is a named pipe",
         on_fifo("sweep.toml", load_sweep), ScenarioError,
         "{tmp}/sweep.toml is a named pipe (FIFO), not a TOML file: only regular files are "
         "read"),
    Case("inputs-fifo-npz", "scenario file", "game.file names a named pipe",
         lambda tmp: (fifo("g.npz")(tmp),
                      custom("[game]\n", '[game]\nfile = "g.npz"\n')(tmp)),
         ScenarioError, "{tmp}/s.toml: 'game.file': {tmp}/g.npz is a named pipe (FIFO), not an "
         ".npz file: "
         "only regular files are read"),
    Case("inputs-sweep-scenario-folder", "sweep file", "'scenario' names a folder",
         lambda tmp: ((tmp / "fold").mkdir(), sweep('scenario = "fold"\n')(tmp)),
         ScenarioError, "{tmp}/fold is a folder, not a TOML file"),
    Case("inputs-sweep-scenario-fifo", "sweep file", "'scenario' names a named pipe",
         lambda tmp: (fifo("s.toml")(tmp), sweep('scenario = "s.toml"\n')(tmp)),
         ScenarioError,
         "{tmp}/s.toml is a named pipe (FIFO), not a TOML file: only regular files are read"),
    Case("inputs-device", "scenario file", "the scenario file is /dev/null",
         lambda tmp: load_run_spec("/dev/null"), ScenarioError,
         "/dev/null is a device, not a TOML file: only regular files are read"),
    Case("inputs-folder", "scenario file", "the scenario file is a folder",
         lambda tmp: load_run_spec(tmp), ScenarioError, "{tmp} is a folder, not a TOML file"),
    Case("inputs-unreadable", "scenario file", "a scenario file the user may not read",
         unreadable, ScenarioError, "cannot read {tmp}/s.toml: permission denied"),
    Case("inputs-not-utf8", "scenario file", "a scenario file in Latin-1",
         latin1, ScenarioError,
         "{tmp}/s.toml is not UTF-8 text (byte 0xe9 at offset 44): save it as UTF-8, as "
         "TOML requires"),
    # ---- messages that said what had not happened (item 11)
    Case("inputs-noise-range", "scenario file", "scenario.velocity_noise_std = 1e150",
         parse(doc(scenario={"velocity_noise_std": 1e150})), ScenarioError,
         "scenario.position_noise_std: position_noise_std = 0.25 and velocity_noise_std = "
         "1e+150 are too far apart: the "
         "observation noise covariance V would hold the variances 0.0625 and 1e+300, and "
         "the larger must be less than 1e+09 times the smaller to stay positive definite "
         "in double precision"),
    Case("inputs-V-precision", "Observations",
         "agent 0's two sensors correlated to 1 - 1e-12 (V = [[1, 1 - 1e-12], [1 - 1e-12, 1]])",
         lambda tmp: obs(V=[np.array([[1.0, 1.0 - 1e-12], [1.0 - 1e-12, 1.0]]), np.eye(2)]),
         NotPositiveDefiniteError,
         "V[0] at t=0 is not positive definite in double precision: the smallest eigenvalue "
         "{≈1e-12} of its correlation matrix (scaled to a unit diagonal) is below 1e-09"),
    Case("inputs-V-units", "Observations",
         "agent 0's V = diag(1, -1e-10) (a negative variance, however small)",
         lambda tmp: obs(V=[np.diag([1.0, -1e-10]), np.eye(2)]), NotPositiveDefiniteError,
         "V[0] at t=0 is not positive definite (smallest eigenvalue -1e-10)"),
    Case("inputs-lam-none", "design_estimator", "a custom schedule returns None at t=1",
         lambda tmp: design(regularization=constant_lam_none_callable), sl.SparseLQGError,
         "lam[0] at t=1 (agent 0): the schedule returned None; it must return a number or "
         "one number per sensor"),
    Case("inputs-sweep-solver", "sweep file", "solver = \"gurobi\" at the top level",
         sweep('scenario = "formation"\nsolver = "gurobi"\n'), ScenarioError,
         "{tmp}/sweep.toml: 'solver' must be 'native' or 'clarabel', got 'gurobi'"),
    Case("inputs-file-solver", "scenario file", "design.solver = \"gurobi\"",
         toml_file(FORMATION_FILE + '[design]\nsolver = "gurobi"\n'), ScenarioError,
         "{tmp}/s.toml: 'design.solver' must be 'native' or 'clarabel', got 'gurobi'"),
]

CUSTOM_RAGGED = CUSTOM.replace("A = [[1.0, 0.0], [0.0, 1.0]]", "A = [[1.0, 0.0], [0.0]]", 1)

CASES += [
    # ---- options of the API that are not what they name
    Case("inputs-store-none", "design_estimator", "store=None",
         lambda tmp: design(store=None), SparseLQGError,
         "store must be a sequence of names from ('K', 'K_star', 'Sigma_prior', "
         "'Sigma_post') (store=() keeps none), got None"),
    Case("inputs-store-string", "design_estimator", "store=\"Sigma_prior\" (a string, not a "
         "sequence of names)",
         lambda tmp: design(store="Sigma_prior"), SparseLQGError,
         "store must be a sequence of names from ('K', 'K_star', 'Sigma_prior', "
         "'Sigma_post') (store=() keeps none), got 'Sigma_prior'"),
    Case("inputs-warm-start-string", "group_lasso_gain", "warm_start=\"x\"",
         lambda tmp: sl.group_lasso_gain(np.eye(2), np.eye(2), np.eye(2), [1, 1], 1.0,
                                         warm_start="x"),
         DimensionError, "warm must be a numeric array, got a string 'x'"),
    Case("inputs-per-step-string", "expected_cost", "per_step=\"no\" (truthy)",
         lambda tmp: sl.expected_cost(game(), strategy(), obs(), design(), np.zeros(2),
                                      np.eye(2), per_step="no"),
         SparseLQGError, "per_step must be True or False, got 'no'"),
    Case("inputs-expected-cost-propagation", "expected_cost", "propagation=\"sparse\"",
         lambda tmp: sl.expected_cost(game(), strategy(), obs(), design(), np.zeros(2),
                                      np.eye(2), propagation="sparse"),
         SparseLQGError, "propagation must be one of ['auto', 'dense', 'structured'], "
         "got 'sparse'"),
]

EYE = "[[1.0, 0.0], [0.0, 1.0]]"
#: A scenario file for the sweep below, whose design.r_th is out of range.
BAD_R_TH_FILE = '[scenario]\nbuiltin = "formation"\nhorizon = 3\n[design]\nr_th = 50.0\n'

CASES += [
    # ---- scenario files: every error names the file and the key (issue 14, item 6)
    Case("inputs-file-r_th-50", "scenario file", "design.r_th = 50",
         toml_file('[scenario]\nbuiltin = "formation"\nhorizon = 3\n[design]\nr_th = 50.0\n'),
         SparseLQGError, "{tmp}/s.toml: design.r_th: r_th must lie in (0, 1], got 50.0"),
    Case("inputs-file-groups-count", "scenario file", "3 sensor group lists for 2 agents",
         custom("groups = [[1, 1], [1, 1]]", "groups = [[1, 1], [1, 1], [1, 1]]"),
         DimensionError,
         "{tmp}/s.toml: observations.groups: groups has 3 entries, expected 2 (one per agent)"),
    Case("inputs-file-no-horizon", "scenario file", "constant A and B, no game.horizon",
         custom("horizon = 3\n", ""), ScenarioError,
         "{tmp}/s.toml: 'game.horizon' is needed: A and B are constant, so the number of "
         "steps T is not known"),
    Case("inputs-file-V-short", "scenario file", "a time-varying V with T steps, T+1 expected",
         custom("V = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
                f"V = [[{', '.join([EYE] * 3)}], {EYE}]"),
         DimensionError, "{tmp}/s.toml: observations.V: V[0] has 3 time steps, expected 4 "
         "(T+1 for the horizon T=3)"),
    Case("inputs-file-targets-contradict", "scenario file",
         "observations.sensor_targets says agent 0's sensor 1 observes player 0; C says 1",
         custom("groups = [[1, 1], [1, 1]]",
                "groups = [[1, 1], [1, 1]]\nsensor_targets = [[0, 0], [0, 1]]"),
         SparseLQGError, "{tmp}/s.toml: observations.sensor_targets: sensor_targets[0][1] "
         "(agent 0, sensor 1) is 0, but the sensor's rows of C[0] read only player 1's states"),
    Case("inputs-file-targets-type", "scenario file", "observations.sensor_targets = [[0.5]]",
         custom("groups = [[1, 1], [1, 1]]",
                "groups = [[1, 1], [1, 1]]\nsensor_targets = [[0.5, 1], [0, 1]]"),
         SparseLQGError, "{tmp}/s.toml: observations.sensor_targets: sensor_targets must be one "
         "list of agent numbers per agent, got [[0.5, 1], [0, 1]]"),
    Case("inputs-file-penalty", "scenario file", "design.penalty = \"units\"",
         parse(doc(design={"penalty": "units"})), ScenarioError,
         "'design.penalty' must be 'paper' or 'whitened', got 'units'"),
    Case("inputs-file-sensor-costs", "scenario file", "design.sensor_costs with a cost of 0",
         parse(doc(design={"sensor_costs": [[1.0, 0.0, 1.0]] + [[1.0, 1.0, 1.0]] * 2})),
         SparseLQGError, "design.sensor_costs: sensor_costs[0][1] (agent 0, sensor 1) must be "
         "a positive finite number, got 0.0"),
    Case("inputs-sweep-scenario-key", "sweep file",
         "the sweep's scenario file has design.r_th = 50 (the bad key is in the scenario file)",
         lambda tmp: (write("bad.toml", BAD_R_TH_FILE)(tmp),
                      sweep('scenario = "bad.toml"\nrollouts = 2\n')(tmp))[1], ScenarioError,
         "{tmp}/sweep.toml: {tmp}/bad.toml: design.r_th: r_th must lie in (0, 1], got 50.0"),
]

CLI_CASES = [
    CliCase("cli-inputs-fifo", "run a named pipe", ("run", "s.toml"),
            "sparselqg: error: s.toml is a named pipe (FIFO), not a TOML file: only regular "
            "files are read", fifo("s.toml")),
    CliCase("cli-inputs-fifo-sweep", "sweep a named pipe", ("sweep", "sw.toml"),
            "sparselqg: error: sw.toml is a named pipe (FIFO), not a TOML file: only regular "
            "files are read", fifo("sw.toml")),
    CliCase("cli-inputs-fifo-npz", "run a scenario whose game.file is a named pipe",
            ("run", "c.toml"),
            "sparselqg: error: c.toml: 'game.file': {tmp}/g.npz is a named pipe (FIFO), not an "
            ".npz "
            "file: only regular files are read",
            lambda tmp: (fifo("g.npz")(tmp),
                         write("c.toml", CUSTOM.replace("[game]\n",
                                                        '[game]\nfile = "g.npz"\n'))(tmp))),
    CliCase("cli-inputs-folder", "run a folder", ("run", "sub"),
            "sparselqg: error: sub is a folder, not a TOML file",
            lambda tmp: (tmp / "sub").mkdir()),
    CliCase("cli-inputs-device", "run /dev/null", ("run", "/dev/null"),
            "sparselqg: error: /dev/null is a device, not a TOML file: only regular files "
            "are read"),
    CliCase("cli-inputs-not-utf8", "run a Latin-1 file", ("run", "s.toml"),
            "sparselqg: error: s.toml is not UTF-8 text (byte 0xe9 at offset 44): save it "
            "as UTF-8, as TOML requires",
            lambda tmp: (tmp / "s.toml").write_bytes(
                '[scenario]\nbuiltin = "formation"\nname = "café"\n'.encode("latin-1"))),
    CliCase("cli-inputs-ragged", "run a custom game whose A is ragged", ("run", "c.toml"),
            "sparselqg: error: c.toml: game.A: A is ragged: A[1] has 1 entry but A[0] has 2 "
            "entries",
            write("c.toml", CUSTOM_RAGGED)),
    CliCase("cli-inputs-dt", "run with dt = 1e308 (no numpy warning either)",
            ("run", "s.toml"),
            "sparselqg: error: s.toml: scenario.dt: dt = 1e+308 is too large: its square overflows",
            write("s.toml", FORMATION_FILE + "dt = 1e308\n")),
    CliCase("cli-inputs-displacement", "run with displacement key \"123\"", ("run", "s.toml"),
            "sparselqg: error: s.toml: 'scenario.displacements' key '123' must be two "
            "different robot "
            "numbers from 1 to 3, such as \"21\" (d^21)",
            write("s.toml", FORMATION_FILE + "[scenario.displacements]\n123 = [1.0, 2.0]\n")),
    CliCase("cli-inputs-horizon", "run with horizon 2**63 - 1", ("run", "s.toml"),
            "sparselqg: error: s.toml: scenario: the game's cost and noise arrays over "
            "9223372036854775808 steps would need 5.09e+13 GiB, more than this machine's "
            "memory: is the horizon right?",
            write("s.toml", '[scenario]\nbuiltin = "formation"\n'
                  f"horizon = {BIG_T}\n")),
    CliCase("cli-inputs-sweep-solver", "sweep with solver = \"gurobi\" at the top level",
            ("sweep", "sw.toml"),
            "sparselqg: error: sw.toml: 'solver' must be 'native' or 'clarabel', got 'gurobi'",
            write("sw.toml", 'scenario = "formation"\nsolver = "gurobi"\n')),
]
