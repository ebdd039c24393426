"""Every bad input whose message docs/errors.md documents, with the exact message.

One list, used twice: ``tests/test_errors.py`` checks each case against reality
(the exception's class and its exact text), and ``tests/make_errors_table.py``
writes docs/errors.md from it, so the table and the code cannot disagree.

A case's ``call`` gets a scratch folder (for files); ``{tmp}`` in its message
stands for that folder. A ``CliCase`` runs ``python -m sparselqg ARGV`` in the
scratch folder and expects exit status 2 and exactly ``message`` as the one line
on stderr.
"""

from __future__ import annotations

import contextlib
import re
import threading
import types
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import numpy as np

import sparselqg as sl
from sparselqg.errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    ScenarioError,
    SolverError,
    SparseLQGError,
)
from sparselqg.studies.cases import load_run_spec, parse_run_spec
from sparselqg.studies.outputs import write_marker
from sparselqg.studies.sweep import load_sweep

# A number that round-off decides (an objective or a condition number of an
# ill-conditioned problem, which differ between BLAS kernels) is written
# ``{≈6.2e+03}`` in a message: docs/errors.md shows it as illustrative, and the
# tests match it to within a factor of ILLUSTRATIVE_FACTOR (its order of
# magnitude); every other character of a message is matched exactly.
ILLUSTRATIVE = re.compile(r"\{≈([^{}]+)\}")
ILLUSTRATIVE_FACTOR = 10.0
_NUMBER = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"


def illustrative(value: str) -> str:
    """``{≈x}`` marks a round-off-dependent number x in a message."""
    return "{≈" + value + "}"


def shown(message: str) -> str:
    """The message as docs/errors.md shows it: an illustrative number as ≈x."""
    return ILLUSTRATIVE.sub(lambda m: "≈" + m.group(1), message)


def matches(message: str, actual: str) -> bool:
    """Whether ``actual`` is ``message``: exactly, but for each illustrative number,
    which must be a number within ILLUSTRATIVE_FACTOR of the one written."""
    parts = ILLUSTRATIVE.split(message)
    pattern = "".join(re.escape(part) if k % 2 == 0 else _NUMBER for k, part in enumerate(parts))
    found = re.fullmatch(pattern, actual)
    if found is None:
        return False
    for written, got in zip(parts[1::2], found.groups(), strict=True):
        written, got = float(written), float(got)
        low, high = abs(written) / ILLUSTRATIVE_FACTOR, abs(written) * ILLUSTRATIVE_FACTOR
        if (written > 0) != (got > 0) or not low <= abs(got) <= high:
            return False
    return True


@dataclass(frozen=True)
class Case:
    id: str
    where: str                       # the function or file the user gives the input to
    bad_input: str                   # what is wrong, in words
    call: Callable[[Path], object]
    error: type
    message: str
    # where round-off decides which of two checks refuses the input first (a
    # problem too ill conditioned for double precision), the other check's
    # message, which another BLAS kernel gives
    or_message: str | None = None

    @property
    def messages(self) -> tuple[str, ...]:
        return (self.message,) if self.or_message is None else (self.message, self.or_message)


@dataclass(frozen=True)
class CliCase:
    id: str
    bad_input: str
    argv: tuple                      # may hold "{tmp}"
    message: str                     # the one stderr line, may hold "{tmp}"
    setup: Callable[[Path], None] | None = None


# --------------------------------------------------------------------------- builders

T = 3


def game(**kw) -> sl.LQGame:
    """Two players, one state and one control each, T = 3."""
    args = dict(A=np.eye(2), B=np.eye(2), Q=[np.eye(2)] * 2, q=[np.zeros(2)] * 2,
                R=[np.eye(2)] * 2, r=[np.zeros(2)] * 2, W=0.1 * np.eye(2),
                state_dims=[1, 1], control_dims=[1, 1], horizon=T)
    args.update(kw)
    return sl.LQGame(**args)


def obs(**kw) -> sl.Observations:
    """Each agent measures both states, one sensor per state."""
    args = dict(C=[np.eye(2)] * 2, V=[np.eye(2)] * 2, groups=[[1, 1]] * 2, horizon=T)
    args.update(kw)
    return sl.Observations(**args)


def varying(matrix, steps, t=None, value=None) -> np.ndarray:
    """``matrix`` repeated over ``steps`` steps, with ``value`` at step ``t``."""
    out = np.repeat(np.asarray(matrix, dtype=float)[None], steps, axis=0)
    if t is not None:
        out[t] = value
    return out


_STRATEGY: list = []


def strategy():
    if not _STRATEGY:
        _STRATEGY.append(sl.solve_feedback_nash(game()))
    return _STRATEGY[0]


def design(**kw):
    args = dict(game=game(), strategy=strategy(), observations=obs(), prior_cov=np.eye(2),
                regularization=sl.ConstantRegularization(1.0))
    args.update(kw)
    return sl.design_estimator(**args)


def simulate(**kw):
    args = dict(game=game(), strategy=strategy(), observations=obs(),
                design=design(), x0_mean=np.zeros(2), prior_cov=np.eye(2), n_rollouts=5,
                seed=0)
    args.update(kw)
    return sl.simulate(**args)


def singular_nash_game() -> sl.LQGame:
    """Each player's own control cost is fine, but R^0 = R^1 = [[1, 1], [1, 1]] and
    Q_T = 0 make the stacked system of the last step [[1, 1], [1, 1]]: singular."""
    ones = np.ones((2, 2))
    Q = varying(np.eye(2), T + 1, T, np.zeros((2, 2)))
    return game(Q=[Q, Q], R=[ones, ones])


@contextlib.contextmanager
def clarabel_reports(status: str):
    """Make every Clarabel solve of a 2x2 problem with two groups report ``status``."""
    from sparselqg.lasso import clarabel

    fake = types.SimpleNamespace(status=status, solve=lambda **kw: None)
    problem = clarabel._ClarabelProblem.__new__(clarabel._ClarabelProblem)
    problem.problem = fake
    problem.lock = threading.Lock()
    problem.solver = "CLARABEL"
    problem.K = types.SimpleNamespace(value=None)
    problem.M, problem.S, problem.lam = (types.SimpleNamespace(value=None) for _ in range(3))
    with mock.patch.dict(clarabel._CLARABEL_CACHE, {(2, 2, (1, 1)): problem}):
        yield


def with_clarabel(status, fn):
    def call(tmp):
        with clarabel_reports(status):
            return fn()
    return call


def doc(**tables) -> dict:
    """A built-in formation scenario document (T = 3) with extra tables."""
    out = {"scenario": {"builtin": "formation", "horizon": 3}}
    for key, value in tables.items():
        if key == "scenario":
            out["scenario"] = {**out["scenario"], **value}
        else:
            out[key] = value
    return out


def parse(document):
    def call(tmp):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return parse_run_spec(document)
    return call


CUSTOM = '''\
[game]
horizon = 3
state_dims = [1, 1]
control_dims = [1, 1]
A = [[1.0, 0.0], [0.0, 1.0]]
B = [[1.0, 0.0], [0.0, 1.0]]
Q = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
q = [[0.0, 0.0], [0.0, 0.0]]
R = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
r = [[0.0, 0.0], [0.0, 0.0]]
[observations]
C = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
V = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]
groups = [[1, 1], [1, 1]]
[prior]
mean = [0.0, 0.0]
cov = [[1.0, 0.0], [0.0, 1.0]]
'''


def toml_file(text: str, name: str = "s.toml", loader=load_run_spec):
    def call(tmp):
        path = tmp / name
        path.write_text(text)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return loader(path)
    return call


def custom(old: str, new: str):
    assert old in CUSTOM, old
    return toml_file(CUSTOM.replace(old, new, 1))


def sweep(text: str):
    return toml_file(text, "sweep.toml", load_sweep)


def holding_results(folder: str):
    """A results folder as sparselqg writes it: its marker and a summary."""
    def setup(tmp):
        (tmp / folder).mkdir()
        (tmp / folder / "summary.json").write_text("{}\n")
        write_marker(tmp / folder, "run")
    return setup


def write(name: str, text: str):
    def setup(tmp):
        (tmp / name).write_text(text)
    return setup


NEG = np.diag([1.0, -0.2])
ASYM = np.array([[1.0, 0.5], [0.0, 1.0]])

# --------------------------------------------------------------------------- the cases

CASES = [
    # ---- LQGame
    Case("game-A-not-square", "LQGame", "A is 2x3",
         lambda tmp: game(A=np.ones((2, 3))), DimensionError,
         "A has shape (3, 2, 3), expected (3, 2, 2)"),
    Case("game-B-rows", "LQGame", "B has 3 rows for a 2-state game",
         lambda tmp: game(B=np.ones((3, 2))), DimensionError,
         "B has shape (3, 2) per step, expected (2, m)"),
    Case("game-A-4d", "LQGame", "A has 4 dimensions",
         lambda tmp: game(A=np.ones((1, 3, 2, 2))), DimensionError,
         "A must have 2 dimensions (constant) or 3 (time first), got shape (1, 3, 2, 2)"),
    Case("game-Q-player-shape", "LQGame", "player 1's Q is 3x3",
         lambda tmp: game(Q=[np.eye(2), np.eye(3)]), DimensionError,
         "Q[1] has shape (4, 3, 3), expected (4, 2, 2)"),
    Case("game-R-count", "LQGame", "R for one player of two",
         lambda tmp: game(R=[np.eye(2)]), DimensionError,
         "R has 1 entries, expected 2 (one per player)"),
    Case("game-q-steps", "LQGame", "player 0's q has T steps instead of T+1",
         lambda tmp: game(q=[np.zeros((T, 2)), np.zeros(2)]), DimensionError,
         "q[0] has 3 time steps, expected 4"),
    Case("game-A-nan", "LQGame", "NaN in A at t=1",
         lambda tmp: game(A=varying(np.eye(2), T, 1, [[1, np.nan], [0, 1]])), NotFiniteError,
         "A at t=1 holds NaN or inf"),
    Case("game-Q-inf", "LQGame", "inf in player 1's Q at t=2",
         lambda tmp: game(Q=[np.eye(2), varying(np.eye(2), T + 1, 2, np.inf)]),
         NotFiniteError, "Q[1] at t=2 holds NaN or inf"),
    Case("game-non-numeric", "LQGame", "B is a string",
         lambda tmp: game(B="x"), DimensionError,
         "B must be a numeric array, got a string 'x'"),
    Case("game-W-asymmetric", "LQGame", "W asymmetric at t=2",
         lambda tmp: game(W=varying(np.eye(2), T, 2, ASYM)), NotSymmetricError,
         "W at t=2 is not symmetric (largest asymmetry 0.5)"),
    Case("game-W-indefinite", "LQGame", "W with eigenvalue -0.2",
         lambda tmp: game(W=NEG), NotPositiveDefiniteError,
         "W at t=0 is not positive semidefinite (smallest eigenvalue -0.2)"),
    Case("game-R-asymmetric", "LQGame", "player 0's R asymmetric",
         lambda tmp: game(R=[ASYM, np.eye(2)]), NotSymmetricError,
         "R[0] at t=0 is not symmetric (largest asymmetry 0.5)"),
    Case("game-no-control-cost", "LQGame", "player 1 pays nothing for its control",
         lambda tmp: game(R=[np.eye(2), np.diag([1.0, 0.0])]), NotPositiveDefiniteError,
         "R[1] own block (player 1's control cost) at t=0 is not positive definite "
         "(smallest eigenvalue 0)"),
    Case("game-empty-horizon", "LQGame", "A and B with 0 time steps",
         lambda tmp: game(A=np.zeros((0, 2, 2)), B=np.zeros((0, 2, 2)), horizon=None),
         DimensionError, "the horizon is empty: A or B has 0 time steps"),
    Case("game-horizon-zero", "LQGame", "horizon=0",
         lambda tmp: game(horizon=0), DimensionError,
         "horizon must be a positive integer, got 0"),
    Case("game-horizon-string", "LQGame", "horizon='abc'",
         lambda tmp: game(horizon="abc"), DimensionError,
         "horizon must be a positive integer, got 'abc'"),
    Case("game-horizons-disagree", "LQGame", "A has 3 steps, horizon=4",
         lambda tmp: game(A=varying(np.eye(2), 3), horizon=4), DimensionError,
         "the horizons disagree: {'A': 3, 'horizon': 4}"),
    Case("game-constant-no-horizon", "LQGame", "constant A and B, no horizon",
         lambda tmp: game(horizon=None), DimensionError,
         "A and B are constant: pass horizon= to fix the number of steps"),
    Case("game-state-dims-sum", "LQGame", "state_dims add up to 3, n = 2",
         lambda tmp: game(state_dims=[1, 2]), DimensionError,
         "state_dims sum to 3, but the state dimension n is 2"),
    Case("game-control-dims-type", "LQGame", "control_dims holds a string",
         lambda tmp: game(control_dims=[1, "a"]), DimensionError,
         "control_dims[1] must be a positive integer, got 'a'"),
    Case("game-players-disagree", "LQGame", "2 state slices, 1 control slice",
         lambda tmp: game(control_dims=[2]), DimensionError,
         "state_dims names 2 players but control_dims names 1"),
    Case("nash-singular", "solve_feedback_nash", "the stacked Nash system is singular",
         lambda tmp: sl.solve_feedback_nash(singular_nash_game()), SolverError,
         "the stacked Nash system at t=2 is singular or badly conditioned (reciprocal "
         "condition number 0): no unique feedback Nash equilibrium at this step"),
    # ---- Observations
    Case("obs-V-indefinite", "Observations", "agent 1's V has eigenvalue -0.2 at t=0",
         lambda tmp: obs(V=[np.eye(2), varying(np.eye(2), T + 1, 0, NEG)]),
         NotPositiveDefiniteError,
         "V[1] at t=0 is not positive definite (smallest eigenvalue -0.2)"),
    Case("obs-V-singular", "Observations", "agent 0's V is singular (PSD only)",
         lambda tmp: obs(V=[np.diag([1.0, 0.0]), np.eye(2)]), NotPositiveDefiniteError,
         "V[0] at t=0 is not positive definite (smallest eigenvalue 0)"),
    Case("obs-V-asymmetric", "Observations", "agent 1's V asymmetric at t=3",
         lambda tmp: obs(V=[np.eye(2), varying(np.eye(2), T + 1, 3, ASYM)]),
         NotSymmetricError, "V[1] at t=3 is not symmetric (largest asymmetry 0.5)"),
    Case("obs-V-nan", "Observations", "NaN in agent 0's V at t=2",
         lambda tmp: obs(V=[varying(np.eye(2), T + 1, 2, np.nan), np.eye(2)]),
         NotFiniteError, "V[0] at t=2 holds NaN or inf"),
    Case("obs-C-inf", "Observations", "inf in agent 1's C at t=3",
         lambda tmp: obs(C=[np.eye(2), varying(np.eye(2), T + 1, 3, np.inf)]),
         NotFiniteError, "C[1] at t=3 holds NaN or inf"),
    Case("obs-groups-cover", "Observations", "agent 1's sensor groups cover 1 of 2 rows",
         lambda tmp: obs(groups=[[1, 1], [1]]), DimensionError,
         "groups[1] sum to 1, but the number of rows p_1 of C[1] is 2"),
    Case("obs-groups-zero", "Observations", "a sensor group of size 0",
         lambda tmp: obs(groups=[[0, 2], [1, 1]]), DimensionError,
         "groups[0][0] must be a positive integer, got 0"),
    Case("obs-groups-string", "Observations", "a sensor group size 'a'",
         lambda tmp: obs(groups=[[1, 1], [1, "a"]]), DimensionError,
         "groups[1][1] must be a positive integer, got 'a'"),
    Case("obs-C-columns", "Observations", "agent 1's C has 3 columns, agent 0's 2",
         lambda tmp: obs(C=[np.eye(2), np.ones((2, 3))]), DimensionError,
         "C[1] has shape (4, 2, 3), expected (4, 2, 2)"),
    Case("obs-V-shape", "Observations", "agent 0's V is 3x3 for 2 rows",
         lambda tmp: obs(V=[np.eye(3), np.eye(2)]), DimensionError,
         "V[0] has shape (4, 3, 3), expected (4, 2, 2)"),
    Case("obs-C-steps", "Observations", "agent 0's C has 5 steps, T+1 = 4",
         lambda tmp: obs(C=[varying(np.eye(2), 5), np.eye(2)]), DimensionError,
         "C[0] has 5 time steps, expected 4 (T+1 for the horizon T=3)"),
    Case("obs-V-count", "Observations", "V for one agent of two",
         lambda tmp: obs(V=[np.eye(2)]), DimensionError,
         "V has 1 entries, expected 2 (one per agent)"),
    Case("obs-names", "Observations", "one name for two sensors",
         lambda tmp: obs(names=[["a"], ["a", "b"]]), DimensionError,
         "names[0] has 1 names for 2 sensors"),
    Case("obs-empty", "Observations", "no agents at all",
         lambda tmp: obs(C=[], V=[], groups=[]), DimensionError, "C is empty"),
    # ---- design_estimator
    Case("design-agents", "design_estimator", "2 players, 3 observing agents",
         lambda tmp: design(observations=obs(C=[np.eye(2)] * 3, V=[np.eye(2)] * 3,
                                             groups=[[1, 1]] * 3)), DimensionError,
         "the game has 2 players but the observations describe 3 agents"),
    Case("design-horizons", "design_estimator", "observations for T=4, game T=3",
         lambda tmp: design(observations=obs(horizon=4)), DimensionError,
         "the observations cover T=4 steps, the game T=3"),
    Case("design-states", "design_estimator", "observations of a 3-state system",
         lambda tmp: design(observations=obs(C=[np.eye(3)] * 2, V=[np.eye(3)] * 2,
                                             groups=[[1, 2]] * 2)), DimensionError,
         "C[0] has 3 columns, but the game's state has 2"),
    Case("design-strategy", "design_estimator", "a strategy solved for another horizon",
         lambda tmp: design(strategy=sl.solve_feedback_nash(game(horizon=5))),
         DimensionError, "strategy.Gamma has shape (5, 2, 2), expected (3, 2, 2): was it "
         "solved for this game?"),
    Case("design-strategy-type", "design_estimator", "strategy=None",
         lambda tmp: design(strategy=None), SparseLQGError,
         "strategy must be a NashStrategy (from solve_feedback_nash), got NoneType"),
    Case("design-prior-shape", "design_estimator", "prior_cov 3x3 for n = 2",
         lambda tmp: design(prior_cov=np.eye(3)), DimensionError,
         "prior_cov has shape (3, 3), expected (2, 2)"),
    Case("design-prior-nan", "design_estimator", "NaN in prior_cov",
         lambda tmp: design(prior_cov=[[np.nan, 0], [0, 1]]), NotFiniteError,
         "prior_cov holds NaN or inf"),
    Case("design-prior-asymmetric", "design_estimator", "prior_cov asymmetric",
         lambda tmp: design(prior_cov=ASYM), NotSymmetricError,
         "prior_cov is not symmetric (largest asymmetry 0.5)"),
    Case("design-prior-indefinite", "design_estimator", "prior_cov with eigenvalue -0.2",
         lambda tmp: design(prior_cov=NEG), NotPositiveDefiniteError,
         "prior_cov is not positive semidefinite (smallest eigenvalue -0.2)"),
    Case("design-r_th-zero", "design_estimator", "r_th = 0",
         lambda tmp: design(r_th=0), SparseLQGError, "r_th must lie in (0, 1], got 0.0"),
    Case("design-r_th-big", "design_estimator", "r_th = 1.5",
         lambda tmp: design(r_th=1.5), SparseLQGError, "r_th must lie in (0, 1], got 1.5"),
    Case("design-r_th-nan", "design_estimator", "r_th = NaN",
         lambda tmp: design(r_th=float("nan")), SparseLQGError,
         "r_th must lie in (0, 1], got nan"),
    Case("design-r_th-string", "design_estimator", "r_th = 'half'",
         lambda tmp: design(r_th="half"), SparseLQGError,
         "r_th must be a number in (0, 1], got 'half'"),
    Case("lam-constant-negative", "ConstantRegularization", "λ = -1",
         lambda tmp: sl.ConstantRegularization(-1.0), SparseLQGError,
         "value must be finite and non-negative, got -1.0"),
    Case("lam-constant-sensor", "ConstantRegularization", "λ = [1, -2]: sensor 1 negative",
         lambda tmp: sl.ConstantRegularization([1.0, -2.0]), SparseLQGError,
         "value (sensor 1) must be finite and non-negative, got -2.0"),
    Case("lam-constant-string", "ConstantRegularization", "λ = 'big'",
         lambda tmp: sl.ConstantRegularization("big"), SparseLQGError,
         "value must be a number or one number per sensor, got 'big'"),
    Case("lam-constant-length", "design_estimator", "3 values of λ for 2 sensors",
         lambda tmp: design(regularization=sl.ConstantRegularization([1.0, 2.0, 3.0])),
         SparseLQGError, "value has 3 entries (one per sensor), but agent 0 has 2 sensors"),
    Case("lam-callable-negative", "design_estimator",
         "a custom schedule gives agent 1's sensor 1 λ = -1 at t=2",
         lambda tmp: design(regularization=lambda t, i, s:
                            [1.0, -1.0] if (t, i) == (2, 1) else 1.0), SparseLQGError,
         "lam[1] at t=2 (agent 1, sensor 1) must be finite and non-negative, got -1.0"),
    Case("lam-callable-nan", "design_estimator", "a custom schedule gives NaN at t=1",
         lambda tmp: design(regularization=lambda t, i, s: np.nan if t == 1 else 1.0),
         SparseLQGError,
         "lam[0] at t=1 (agent 0, every sensor) must be finite and non-negative, got nan"),
    Case("lam-callable-length", "design_estimator",
         "a custom schedule returns 3 values for 2 sensors",
         lambda tmp: design(regularization=lambda t, i, s: [1.0, 2.0, 3.0]), SparseLQGError,
         "lam[0] at t=0 has 3 values, expected 2 (one per sensor of agent 0)"),
    Case("lam-callable-string", "design_estimator", "a custom schedule returns 'big'",
         lambda tmp: design(regularization=lambda t, i, s: "big"), SparseLQGError,
         "lam[0] at t=0 (agent 0) must be a number or one number per sensor, got 'big'"),
    Case("lam-callable-matrix", "design_estimator", "a custom schedule returns a 2x2 array",
         lambda tmp: design(regularization=lambda t, i, s: np.ones((2, 2))), SparseLQGError,
         "lam[0] at t=0 (agent 0) must be a scalar or one value per sensor, got shape (2, 2)"),
    Case("lam-none", "design_estimator", "regularization=None",
         lambda tmp: design(regularization=None), SparseLQGError,
         "design_estimator: regularization is missing: pass one, e.g. "
         "regularization=ConstantRegularization(50.0)"),
    Case("adaptive-L1", "ControlAdaptiveRegularization", "L1 = -1",
         lambda tmp: sl.ControlAdaptiveRegularization(-1.0, 250.0), SparseLQGError,
         "L1 must be a positive number, got -1.0"),
    Case("adaptive-L2-string", "ControlAdaptiveRegularization", "L2 = '250'",
         lambda tmp: sl.ControlAdaptiveRegularization(1000.0, "250"), SparseLQGError,
         "L2 must be a positive number, got '250'"),
    Case("adaptive-targets", "design_estimator", "a sensor measures agent 5 of 0..1",
         lambda tmp: design(regularization=sl.ControlAdaptiveRegularization(
             1.0, 1.0, sensor_targets=[[0, 5], [0, 1]])), SparseLQGError,
         "sensor_targets[0][1] (agent 0, sensor 1) is 5, but the agents are 0..1"),
    Case("design-solver", "design_estimator", "solver='gurobi'",
         lambda tmp: design(solver="gurobi"), SparseLQGError,
         "solver must be 'native' or 'clarabel', got 'gurobi'"),
    Case("design-propagation", "design_estimator", "propagation='sparse'",
         lambda tmp: design(propagation="sparse"), SparseLQGError,
         "propagation must be one of ['auto', 'dense', 'structured'], got 'sparse'"),
    Case("design-engine", "design_estimator", "engine='fast'",
         lambda tmp: design(engine="fast"), SparseLQGError,
         "engine must be one of ['auto', 'compiled', 'numpy', 'reference'], got 'fast'"),
    Case("design-reference-structured", "design_estimator",
         "engine='reference', propagation='structured'",
         lambda tmp: design(engine="reference", propagation="structured"), SparseLQGError,
         "engine='reference' is the literal Algorithm 1, with the paper's dense matrices: "
         "propagation='structured' is not it"),
    Case("design-store", "design_estimator", "store=('K', 'gains')",
         lambda tmp: design(store=("K", "gains")), SparseLQGError,
         "store may name ('K', 'K_star', 'Sigma_prior', 'Sigma_post'), got ['gains']"),
    Case("clarabel-status", "group_lasso_gain", "Clarabel stops at optimal_inaccurate",
         with_clarabel("optimal_inaccurate", lambda: sl.group_lasso_gain(
             np.eye(2), np.eye(2), np.eye(2), [1, 1], 0.1, solver="clarabel")),
         SolverError, "Clarabel returned status 'optimal_inaccurate', not 'optimal', at each "
         "of its tolerances 1e-10, 1e-09, 1e-08; solver='native' solves the same problem "
         "exactly"),
    Case("clarabel-status-design", "design_estimator",
         "Clarabel reports infeasible inside the design",
         with_clarabel("infeasible", lambda: design(solver="clarabel")),
         SolverError, "agent 0 at t=0: Clarabel returned status 'infeasible', not 'optimal', "
         "at each of its tolerances 1e-10, 1e-09, 1e-08; solver='native' solves the same "
         "problem exactly"),
    # ---- lasso and theory
    Case("lasso-V-indefinite", "optimal_gain", "V_i with eigenvalue -0.2",
         lambda tmp: sl.optimal_gain(np.eye(2), np.eye(2), NEG), NotPositiveDefiniteError,
         "V_i is not positive definite (smallest eigenvalue -0.2)"),
    Case("lasso-lam-negative", "group_lasso_gain", "λ of sensor 1 is -1",
         lambda tmp: sl.group_lasso_gain(np.eye(2), np.eye(2), np.eye(2), [1, 1],
                                         [1.0, -1.0]), SparseLQGError,
         "lam_i[1] (sensor 1) must be a finite number >= 0, got -1.0"),
    Case("reset-r_th", "reset_rule", "r_th = 0",
         lambda tmp: sl.reset_rule(np.eye(2), np.eye(2), [1, 1], 0.0), SparseLQGError,
         "r_th must lie in (0, 1], got 0.0"),
    Case("bound-n_groups", "reset_guarantee_bound", "n_groups = 'a'",
         lambda tmp: sl.reset_guarantee_bound(np.eye(2), np.eye(2), 0.5, "a"), SparseLQGError,
         "n_groups must be a positive integer, got 'a'"),
    Case("bound-sigma", "reset_guarantee_bound", "Σ⁻ with eigenvalue -0.2",
         lambda tmp: sl.reset_guarantee_bound(NEG, np.eye(2), 0.5, 2), SparseLQGError,
         "Sigma_prior_i is not positive semidefinite (smallest eigenvalue -0.2)"),
    # ---- simulate
    Case("sim-rollouts-zero", "simulate", "n_rollouts = 0",
         lambda tmp: simulate(n_rollouts=0), SparseLQGError,
         "n_rollouts must be a positive integer, got 0"),
    Case("sim-rollouts-float", "simulate", "n_rollouts = 2.5",
         lambda tmp: simulate(n_rollouts=2.5), SparseLQGError,
         "n_rollouts must be a positive integer, got 2.5"),
    Case("sim-rollouts-string", "simulate", "n_rollouts = '10'",
         lambda tmp: simulate(n_rollouts="10"), SparseLQGError,
         "n_rollouts must be a positive integer, got '10'"),
    Case("sim-seed-negative", "simulate", "seed = -1",
         lambda tmp: simulate(seed=-1), SparseLQGError,
         "seed must be a non-negative int or a numpy.random.Generator, got -1"),
    Case("sim-seed-float", "simulate", "seed = 1.5",
         lambda tmp: simulate(seed=1.5), SparseLQGError,
         "seed must be a non-negative int or a numpy.random.Generator, got 1.5"),
    Case("sim-x0-shape", "simulate", "x0_mean of length 3 for n = 2",
         lambda tmp: simulate(x0_mean=np.zeros(3)), DimensionError,
         "x0_mean has shape (3,), expected (2,)"),
    Case("sim-x0-nan", "simulate", "NaN in x0_mean",
         lambda tmp: simulate(x0_mean=[np.nan, 0.0]), NotFiniteError,
         "x0_mean holds NaN or inf"),
    Case("sim-x0-string", "simulate", "x0_mean = ['a', 0]",
         lambda tmp: simulate(x0_mean=["a", 0]), DimensionError,
         "x0_mean[0] must be a real number, got a string 'a'"),
    Case("sim-prior-indefinite", "simulate", "prior_cov with eigenvalue -0.2",
         lambda tmp: simulate(prior_cov=NEG), NotPositiveDefiniteError,
         "prior_cov is not positive semidefinite (smallest eigenvalue -0.2)"),
    Case("sim-design-K", "simulate", "a design stored without its gains",
         lambda tmp: simulate(design=design(store=())), SparseLQGError,
         "simulate: the design was made without its gains K (a store without 'K'): design it "
         "again with store=('K',), or with the default store"),
    Case("sim-keep", "simulate", "keep=('x', 'cost')",
         lambda tmp: simulate(keep=("x", "cost")), SparseLQGError,
         "keep names unknown trajectories ['cost']; choose from ('x', 'x_hat', 'u', 'y')"),
    # ---- scenario files
    Case("file-syntax", "scenario file", "a TOML syntax error on line 3",
         toml_file('[scenario]\nbuiltin = "formation"\nhorizon = = 3\n'), ScenarioError,
         "{tmp}/s.toml: TOML syntax error: Invalid value (at line 3, column 11)"),
    Case("file-missing", "scenario file", "no such file",
         lambda tmp: load_run_spec(tmp / "nowhere.toml"), ScenarioError,
         "no such file: {tmp}/nowhere.toml"),
    Case("file-unknown-table", "scenario file", "an unknown table [simulaton]",
         parse(doc(simulaton={"rollouts": 5})), ScenarioError,
         "unknown key '(top level).simulaton' (allowed: name, scenario, game, observations, "
         "prior, regularization, design, simulation)"),
    Case("file-unknown-override", "scenario file", "scenario.n_robots for the formation",
         parse(doc(scenario={"n_robots": 5})), ScenarioError,
         "unknown key 'scenario.n_robots' for the formation scenario (allowed: variant, "
         "horizon, dt, leader_control_weight, follower_control_weight, displacements, "
         "reference, x0_mean, position_noise_std, velocity_noise_std, process_velocity_std, "
         "prior_position_std, prior_velocity_std)"),
    Case("file-horizon-type", "scenario file", "scenario.horizon = \"long\"",
         parse(doc(scenario={"horizon": "long"})), ScenarioError,
         "'scenario.horizon' must be an integer, got 'long'"),
    Case("file-dt-type", "scenario file", "scenario.dt = \"fast\"",
         parse(doc(scenario={"dt": "fast"})), ScenarioError,
         "'scenario.dt' must be a number, got 'fast'"),
    Case("file-variant-type", "scenario file", "scenario.variant = 3",
         parse(doc(scenario={"variant": 3})), ScenarioError,
         "'scenario.variant' must be a string, got 3"),
    Case("file-noise-zero", "scenario file", "scenario.position_noise_std = 0",
         parse(doc(scenario={"position_noise_std": 0.0})), ScenarioError,
         "scenario.position_noise_std: position_noise_std must be a positive number, got 0.0"),
    Case("file-reference", "scenario file", "scenario.reference holds strings",
         parse(doc(scenario={"reference": "circle"})), DimensionError,
         "scenario.reference: reference must be a numeric array, got a string 'circle'"),
    Case("file-swarm-robots", "scenario file", "swarm with n_robots = \"many\"",
         parse({"scenario": {"builtin": "swarm", "n_robots": "many"}}), ScenarioError,
         "'scenario.n_robots' must be an integer, got 'many'"),
    Case("file-rollouts-type", "scenario file", "simulation.rollouts = \"10\"",
         parse(doc(simulation={"rollouts": "10"})), ScenarioError,
         "'simulation.rollouts' must be an integer, got '10'"),
    Case("file-r_th", "scenario file", "design.r_th = 1.5",
         parse(doc(design={"r_th": 1.5})), SparseLQGError, "design.r_th: r_th must lie in (0, "
         "1], got 1.5"),
    Case("file-lam-length", "scenario file", "regularization.value with 2 of 3 sensors",
         parse(doc(regularization={"kind": "constant", "value": [1.0, 2.0]})), ScenarioError,
         "'regularization.value' has 2 values (one per sensor), but agent 0 has 3 sensors"),
    Case("file-lam-negative", "scenario file", "regularization.value = [1, -1, 1]",
         parse(doc(regularization={"kind": "constant", "value": [1.0, -1.0, 1.0]})),
         ScenarioError,
         "'regularization.value': value (sensor 1) must be finite and non-negative, got -1.0"),
    Case("file-lam-string", "scenario file", "regularization.value = [\"a\"]",
         parse(doc(regularization={"kind": "constant", "value": ["a"]})), ScenarioError,
         "'regularization.value': value must be a number or one number per sensor, got ['a']"),
    Case("file-adaptive-L1", "scenario file", "regularization.L1 = -1",
         parse(doc(regularization={"kind": "adaptive", "L1": -1, "L2": 250})), ScenarioError,
         "'regularization': L1 must be a positive number, got -1"),
    Case("file-both", "scenario file", "both [scenario] and [game]",
         parse({**doc(), "game": {}}), ScenarioError,
         "give either [scenario] (built-in) or [game] and [observations] (custom), not both"),
    Case("file-custom-groups", "scenario file", "observations.groups do not cover C[1]",
         custom("groups = [[1, 1], [1, 1]]", "groups = [[1, 1], [1]]"), DimensionError,
         "{tmp}/s.toml: observations.groups: groups[1] sum to 1, but the number of rows p_1 of "
         "C[1] is 2"),
    Case("file-custom-dims", "scenario file", "game.state_dims = [\"one\", 1]",
         custom("state_dims = [1, 1]", 'state_dims = ["one", 1]'), DimensionError,
         "{tmp}/s.toml: game.state_dims: state_dims[0] must be a positive integer, got 'one'"),
    Case("file-custom-mean", "scenario file", "prior.mean = [\"a\", 0.0]",
         custom("mean = [0.0, 0.0]", 'mean = ["a", 0.0]'), DimensionError,
         "{tmp}/s.toml: 'prior.mean'[0] must be a real number, got a string 'a'"),
    Case("file-custom-cov", "scenario file", "prior.cov with eigenvalue -1",
         custom("cov = [[1.0, 0.0], [0.0, 1.0]]", "cov = [[1.0, 0.0], [0.0, -1.0]]"),
         NotPositiveDefiniteError,
         "{tmp}/s.toml: 'prior.cov' is not positive semidefinite (smallest eigenvalue -1)"),
    Case("file-custom-R", "scenario file", "player 1 without control cost",
         custom("R = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]]",
                "R = [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]]]"),
         NotPositiveDefiniteError,
         "{tmp}/s.toml: game.R: R[1] own block (player 1's control cost) at t=0 is not "
         "positive definite "
         "(smallest eigenvalue 0)"),
    Case("file-custom-npz", "scenario file", "game.file names a missing .npz",
         custom("[game]\n", '[game]\nfile = "g.npz"\n'), ScenarioError,
         "{tmp}/s.toml: 'game.file': no such file: {tmp}/g.npz"),
    # ---- sweep files
    Case("sweep-unknown-key", "sweep file", "seed instead of seeds",
         sweep('scenario = "formation"\nseed = [0]\n'), ScenarioError,
         "{tmp}/sweep.toml: unknown key 'seed' (allowed: scenario, rollouts, seeds, solver, "
         "penalty, r_th, regularization, linearization, noise_scale, overrides, grid)"),
    Case("sweep-r_th-type", "sweep file", "r_th = \"high\"",
         sweep('scenario = "formation"\nr_th = "high"\n'), ScenarioError,
         "{tmp}/sweep.toml: 'r_th' must be a number, got 'high'"),
    Case("sweep-seeds-empty", "sweep file", "seeds = []",
         sweep('scenario = "formation"\nseeds = []\n'), ScenarioError,
         "{tmp}/sweep.toml: 'seeds' must not be empty"),
    Case("sweep-grid-type", "sweep file", "grid.horizon = [\"long\"]",
         sweep('scenario = "formation"\n[grid]\nhorizon = ["long"]\n'), ScenarioError,
         "{tmp}/sweep.toml: 'grid.horizon' = 'long': 'scenario.horizon' must be an integer, "
         "got 'long'"),
    Case("sweep-override-unknown", "sweep file", "overrides.horizn",
         sweep('scenario = "formation"\n[overrides]\nhorizn = 10\n'), ScenarioError,
         "{tmp}/sweep.toml: unknown key 'scenario.horizn' for the formation scenario "
         "(allowed: variant, horizon, dt, leader_control_weight, follower_control_weight, "
         "displacements, reference, x0_mean, position_noise_std, velocity_noise_std, "
         "process_velocity_std, prior_position_std, prior_velocity_std)"),
    Case("sweep-syntax", "sweep file", "a TOML syntax error on line 2",
         sweep('scenario = "formation"\nrollouts = \n'), ScenarioError,
         "{tmp}/sweep.toml: TOML syntax error: Invalid value (at line 2, column 12)"),
]

CLI_CASES = [
    CliCase("cli-no-command", "no subcommand", (),
            "sparselqg: error: the following arguments are required: command"),
    CliCase("cli-rollouts", "reproduce --rollouts abc", ("reproduce", "--rollouts", "abc"),
            "sparselqg: error: argument --rollouts: expected a positive integer, got 'abc'"),
    CliCase("cli-horizon", "reproduce --horizon 0", ("reproduce", "--horizon", "0"),
            "sparselqg: error: argument --horizon: expected a positive integer, got 0"),
    CliCase("cli-r_th", "reproduce --r-th nan", ("reproduce", "--r-th", "nan"),
            "sparselqg: error: argument --r-th: expected a number in (0, 1], got nan"),
    CliCase("cli-unknown-option", "reproduce --seeds 3", ("reproduce", "--seeds", "3"),
            "sparselqg: error: unrecognized arguments: --seeds 3"),
    CliCase("cli-reproduce-holds", "reproduce into a folder that holds results",
            ("reproduce", "--out", "old", "--rollouts", "2", "--horizon", "2", "--quiet"),
            "sparselqg: error: --out old already holds results: pass --force to replace them",
            holding_results("old")),
    CliCase("cli-reproduce-file", "reproduce --out names a file",
            ("reproduce", "--out", "f.txt", "--quiet"),
            "sparselqg: error: --out f.txt exists and is not a folder", write("f.txt", "x")),
    CliCase("cli-run-missing", "run without a file", ("run",),
            "sparselqg: error: the following arguments are required: SCENARIO"),
    CliCase("cli-run-syntax", "run a file with a TOML syntax error", ("run", "bad.toml"),
            "sparselqg: error: bad.toml: TOML syntax error: Expected '=' after a key in a "
            "key/value pair (at line 2, column 8)", write("bad.toml", "[scenario]\nbuiltin\n")),
    CliCase("cli-run-key", "run a file with an unknown key", ("run", "k.toml"),
            "sparselqg: error: k.toml: unknown key 'scenario.horizn' for the formation scenario "
            "(allowed: variant, horizon, dt, leader_control_weight, follower_control_weight, "
            "displacements, reference, x0_mean, position_noise_std, velocity_noise_std, "
            "process_velocity_std, prior_position_std, prior_velocity_std)",
            write("k.toml", '[scenario]\nbuiltin = "formation"\nhorizn = 3\n')),
    CliCase("cli-run-holds", "run into a folder that holds results",
            ("run", "ok.toml", "--out", "old", "--quiet"),
            "sparselqg: error: --out old already holds results: pass --force to replace them",
            lambda tmp: (holding_results("old")(tmp), write(
                "ok.toml", '[scenario]\nbuiltin = "formation"\nhorizon = 2\n')(tmp))),
    CliCase("cli-compare-rollouts", "compare --rollouts 0", ("compare", "--rollouts", "0"),
            "sparselqg: error: argument --rollouts: expected a positive integer, got 0"),
    CliCase("cli-compare-holds", "compare into a folder that holds results",
            ("compare", "--out", "old", "--horizon", "3", "--rollouts", "2", "--quiet"),
            "sparselqg: error: --out old already holds results: pass --force to replace them",
            holding_results("old")),
    CliCase("cli-compare-scenario", "compare a scenario that does not exist",
            ("compare", "nowhere.toml", "--quiet"),
            "sparselqg: error: SCENARIO 'nowhere.toml' is neither a built-in scenario "
            "(formation, swarm, highway_merge, pursuit_evasion) nor a file"),
    CliCase("cli-sweep-key", "sweep a file with an unknown key", ("sweep", "sw.toml"),
            "sparselqg: error: sw.toml: unknown key 'rollout' (allowed: scenario, rollouts, "
            "seeds, solver, penalty, r_th, regularization, linearization, noise_scale, "
            "overrides, grid)",
            write("sw.toml", 'scenario = "formation"\nrollout = 5\n')),
    CliCase("cli-sweep-workers", "sweep --workers 0", ("sweep", "sw.toml", "--workers", "0"),
            "sparselqg: error: argument --workers: expected a positive integer, got 0"),
    CliCase("cli-sweep-both", "sweep --resume --force",
            ("sweep", "sw.toml", "--resume", "--force"),
            "sparselqg: error: --resume and --force exclude each other: --resume continues "
            "the sweep in --out, --force replaces it",
            write("sw.toml", 'scenario = "formation"\n')),
    CliCase("cli-sweep-holds", "sweep into a folder that holds other results",
            ("sweep", "sw.toml", "--out", "old", "--scheduler", "in-process", "--quiet"),
            "sparselqg: error: --out old already holds results: pass --resume to continue "
            "that sweep or --force to replace it",
            lambda tmp: (holding_results("old")(tmp), write(
                "sw.toml", 'scenario = "formation"\n[overrides]\nhorizon = 2\n')(tmp))),
]

# Each probe topic keeps its cases in its own module (tests/error_cases_<topic>.py),
# listed here in catalogue order; each module defines CASES and CLI_CASES.
PROBE_TOPICS = ("folders", "sweeps", "numerics", "outputs", "inputs", "targets", "games",
                "penalty", "tools", "deploy", "round3_files", "round3_saved", "round3_numerics",
                "round3_nonlinear", "round3_figures", "ecosystem",
                "round3_nonlinear_design", "interop", "engine",
                "nonlinear_sweep", "nonlinear_api")


def _probe_cases():
    import importlib

    for topic in PROBE_TOPICS:
        try:
            module = importlib.import_module(f"error_cases_{topic}")
        except ModuleNotFoundError as exc:
            if exc.name != f"error_cases_{topic}":
                raise
            continue
        CASES.extend(module.CASES)
        CLI_CASES.extend(module.CLI_CASES)


_probe_cases()
