"""Inputs are read as given or refused (issue 12): the converter's contract, the
memory layout made C order once, files read only when regular, a UTF-8 byte
order mark skipped, and no numpy warning printed before a refusal. The refusals
themselves, with their messages, are in error_cases_inputs.py."""

from __future__ import annotations

import hashlib
import os
import threading
import warnings

import numpy as np
import pytest

import sparselqg as sl
from error_cases import CUSTOM
from sparselqg._checks import as_float_array, check_matrix_covariance
from sparselqg.errors import NotPositiveDefiniteError, ScenarioError, SparseLQGError
from sparselqg.scenarios import formation_game
from sparselqg.studies.cases import load_run_spec, parse_run_spec


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


HORIZON = 25


def seeded_run(layout):
    """Design and simulate a perturbed formation game (T = 25), every array given in
    ``layout`` ("C" or "F"): the gains and the mean costs."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sl.errors.ScenarioWarning)
        sc = formation_game(horizon=HORIZON)
    g, o = sc.game, sc.observations
    rng = np.random.default_rng(1)

    def arrange(a):
        return np.array(a, order=layout)

    M = rng.standard_normal((12, 12))
    prior = arrange(M @ M.T / 12 + np.eye(12))
    game = sl.LQGame(arrange(g.A + 0.01 * rng.standard_normal(g.A.shape)), arrange(g.B),
                     [arrange(x) for x in g.Q], [arrange(x) for x in g.q],
                     [arrange(x) for x in g.R], [arrange(x) for x in g.r], W=arrange(g.W),
                     state_dims=g.state_dims, control_dims=g.control_dims, c=g.c)
    C = [arrange(c + 0.1 * rng.standard_normal(c.shape)) for c in o.C]
    obs = sl.Observations(C, [arrange(v) for v in o.V], o.groups, o.names, horizon=HORIZON)
    strategy = sl.solve_feedback_nash(game)
    reg = sl.ControlAdaptiveRegularization(1000.0, 250.0, sensor_targets=sc.sensor_targets)
    design = sl.design_estimator(game, strategy, obs, prior, reg)
    result = sl.simulate(game, strategy, obs, design, arrange(sc.x0_mean), prior,
                         n_rollouts=40, seed=3)
    return digest(strategy.Gamma, *design.K, result.mean_cost)


def test_fortran_ordered_inputs_give_the_bits_of_c_ordered_ones():
    assert seeded_run("F") == seeded_run("C")


def test_the_converter_copies_into_c_order_and_keeps_real_numbers():
    user = np.asfortranarray(np.arange(6, dtype=np.int32).reshape(2, 3))
    arr = as_float_array("A", user)
    assert arr.dtype == np.float64 and arr.flags.c_contiguous
    assert np.array_equal(arr, [[0, 1, 2], [3, 4, 5]])
    arr[0, 0] = 9.0                               # a copy: the user's array is untouched
    assert user[0, 0] == 0
    mixed = as_float_array("B", [[np.float32(0.5), np.int64(2)], [3, 4.25]])
    assert mixed.tolist() == [[0.5, 2.0], [3.0, 4.25]]
    assert as_float_array("c", 2).shape == ()      # a scalar stays a scalar


def test_a_game_keeps_no_view_of_the_users_arrays():
    A = np.asfortranarray(np.eye(2))
    game = sl.LQGame(A, np.eye(2), [np.eye(2)] * 2, [np.zeros(2)] * 2, [np.eye(2)] * 2,
                     [np.zeros(2)] * 2, state_dims=[1, 1], control_dims=[1, 1], horizon=2)
    assert A.flags.writeable and game.A[0].flags.c_contiguous   # one step, broadcast


def test_a_utf8_byte_order_mark_is_skipped(tmp_path):
    plain, marked = tmp_path / "plain.toml", tmp_path / "marked.toml"
    plain.write_text(CUSTOM, encoding="utf-8")
    marked.write_bytes(b"\xef\xbb\xbf" + CUSTOM.encode("utf-8"))
    a, b = load_run_spec(plain).scenario, load_run_spec(marked).scenario
    assert digest(a.game.A, a.game.Q, a.prior_cov) == digest(b.game.A, b.game.Q, b.prior_cov)


def test_a_link_to_a_regular_file_is_read(tmp_path):
    (tmp_path / "real.toml").write_text(CUSTOM)
    os.symlink(tmp_path / "real.toml", tmp_path / "link.toml")
    assert load_run_spec(tmp_path / "link.toml").scenario.game.n_players == 2


def test_a_named_pipe_is_refused_without_waiting_for_a_writer(tmp_path):
    """Opened for reading, a FIFO blocks until someone writes: the check must come
    first. Run in a thread so that a regression fails here instead of hanging."""
    os.mkfifo(tmp_path / "s.toml")
    outcome = []

    def load():
        try:
            load_run_spec(tmp_path / "s.toml")
        except ScenarioError as exc:
            outcome.append(str(exc))

    reader = threading.Thread(target=load, daemon=True)
    reader.start()
    reader.join(timeout=20)
    if reader.is_alive():                           # release the blocked reader
        with open(tmp_path / "s.toml", "w"):
            pass
        pytest.fail("load_run_spec blocked on a named pipe")
    assert outcome and "named pipe" in outcome[0]


def test_displacements_read_from_a_file_are_the_pairs_written():
    """Key "ij" is d^ij with robots numbered from 1: the paper's "21" is (1, 0)."""
    table = {"21": [-2.0, -2.0], "31": [2.0, -2.0], "23": [-4.0, 0.0], "32": [4.0, 0.0]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sl.errors.ScenarioWarning)
        spec = parse_run_spec({"scenario": {"builtin": "formation", "horizon": 3,
                                            "displacements": table}})
        consistent = formation_game("consistent", horizon=3)
    assert spec.scenario.params["displacements"] == consistent.params["displacements"]
    assert digest(spec.scenario.game.q) == digest(consistent.game.q)
    assert spec.scenario.warnings == ()


def test_displacement_keys_may_be_numpy_integers():
    d = {(np.int64(1), np.int64(0)): (-2.0, -2.0), (2, 0): (2.0, -2.0)}
    sc = formation_game(horizon=3, displacements=d)
    assert sc.params["displacements"] == {"21": [-2.0, -2.0], "31": [2.0, -2.0]}


OVERFLOWING = [
    ("dt", {"dt": 1e308}),
    ("velocity noise", {"velocity_noise_std": 1e200}),
    ("noise range", {"velocity_noise_std": 1e150}),
    ("horizon", {"horizon": 2**63 - 1}),
]


@pytest.mark.parametrize("overrides", [o for _, o in OVERFLOWING],
                         ids=[name for name, _ in OVERFLOWING])
def test_a_refused_input_prints_no_numpy_warning(overrides):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(SparseLQGError):
            parse_run_spec({"scenario": {"builtin": "formation", "horizon": 3, **overrides}})
    assert [str(w.message) for w in caught] == []


def test_a_game_with_entries_near_the_float_limit_is_checked_without_warnings():
    """M + M^T would overflow at 1e308: the definiteness check halves first."""
    W = np.array([[1e308, 0.0], [0.0, 1e308]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        game = sl.LQGame(np.eye(2), np.eye(2), [np.eye(2)] * 2, [np.zeros(2)] * 2,
                         [np.eye(2)] * 2, [np.zeros(2)] * 2, W=W, state_dims=[1, 1],
                         control_dims=[1, 1], horizon=2)
    assert caught == [] and game.W[0, 0, 0] == 1e308


@pytest.mark.parametrize("make", ["fifo", "folder"])
def test_what_is_not_a_regular_file_is_never_opened(tmp_path, monkeypatch, make):
    target = tmp_path / "s.toml"
    os.mkfifo(target) if make == "fifo" else target.mkdir()

    def no_open(*args, **kwargs):
        raise AssertionError(f"opened {args[0]}")

    monkeypatch.setattr(os, "open", no_open)
    with pytest.raises(ScenarioError, match="named pipe|folder"):
        load_run_spec(target)


def test_a_game_too_big_for_memory_is_refused_before_its_arrays_are_made(monkeypatch):
    """A (one 4x4 matrix seen T times) fits; the players' stacked costs do not."""
    import sparselqg._checks as checks

    T, N, n = 1000, 4, 4
    per_step = 8 * (N * (n * n + n + 1 + n * n + n) + n * n)   # Q, q, c, R, r; W
    monkeypatch.setattr(checks, "physical_memory", lambda: (T + 1) * per_step - 1)
    with pytest.raises(SparseLQGError, match="the game's cost and noise arrays over 1001 steps"):
        sl.LQGame(np.eye(n), np.eye(n), [np.eye(n)] * N, [np.zeros(n)] * N, [np.eye(n)] * N,
                  [np.zeros(n)] * N, state_dims=[1] * N, control_dims=[1] * N, horizon=T)
    monkeypatch.setattr(checks, "physical_memory", lambda: (T + 1) * per_step)
    game = sl.LQGame(np.eye(n), np.eye(n), [np.eye(n)] * N, [np.zeros(n)] * N,
                     [np.eye(n)] * N, [np.zeros(n)] * N, state_dims=[1] * N,
                     control_dims=[1] * N, horizon=T)
    # the estimate is what the game stores (R, r and W have T steps, not T + 1)
    stored = sum(a.nbytes for a in (game.Q, game.q, game.c, game.R, game.r, game.W))
    assert T * per_step <= stored <= (T + 1) * per_step


# ---------------------------------------------------------------- units (issue 28, item 11)


def _accepts(check, matrix) -> bool:
    try:
        check(matrix)
    except NotPositiveDefiniteError:
        return False
    return True


def _two_by_two_game(R=None, W=None):
    """One player (two states, two controls): R and W as given."""
    return sl.LQGame(np.eye(2), np.eye(2), [np.eye(2)], [np.zeros(2)],
                     [np.eye(2) if R is None else R], [np.zeros(2)],
                     W=W, state_dims=[2], control_dims=[2], horizon=2)


#: Every input whose definiteness is checked, by how it is given: V (definite),
#: W, the prior (semidefinite), R's own block (definite), V_i of the lasso.
DEFINITENESS_CHECKS = {
    "V": lambda M: sl.Observations(C=[np.eye(2)], V=[M], groups=[[1, 1]], horizon=2),
    "W": lambda M: _two_by_two_game(W=M),
    "R": lambda M: _two_by_two_game(R=M),
    "prior_cov": lambda M: check_matrix_covariance("prior_cov", M, strict=False),
    "V_i": lambda M: sl.optimal_gain(np.eye(2), np.eye(2), M),
}


def _test_matrices(rng):
    """A definite, a singular semidefinite, an indefinite and a numerically singular
    2 x 2 matrix (its correlation matrix's smallest eigenvalue 1e-12), each rotated
    at random: acceptance is far from any tolerance for each."""
    Q, _ = np.linalg.qr(rng.standard_normal((2, 2)))
    near = np.array([[1.0, 1.0 - 1e-12], [1.0 - 1e-12, 1.0]])
    return [symmetric((Q * w) @ Q.T) for w in ([1.0, 30.0], [0.0, 3.0], [-0.2, 1.0])] + [near]


def symmetric(M):
    return (M + M.T) / 2


@pytest.mark.parametrize("field", sorted(DEFINITENESS_CHECKS))
def test_a_change_of_units_never_changes_acceptance(field):
    """D M D with D diagonal (a change of every sensor's or state's unit by 1e-4
    to 1e4) is accepted exactly when M is (a congruence keeps definiteness)."""
    check = DEFINITENESS_CHECKS[field]
    rng = np.random.default_rng(28)
    for _ in range(25):
        for M in _test_matrices(rng):
            D = np.diag(10.0 ** rng.uniform(-4.0, 4.0, 2))
            assert _accepts(check, symmetric(D @ M @ D)) == _accepts(check, M), (field, M, D)


def test_sensors_whose_units_differ_by_1e4_are_accepted_and_designed():
    """V with variances 6e-6 and 1.4e4 (a position in km beside one in cm) is
    perfectly conditioned once each sensor's unit is divided out: accepted, and the
    design's decisions are those of the same sensors in common units."""
    units = np.diag([1e-4, 1e4])
    game = _two_by_two_game(W=0.1 * np.eye(2))
    strategy = sl.solve_feedback_nash(game)
    V = np.diag([0.6, 1.4])
    designs = []
    for scale in (np.eye(2), units):
        obs = sl.Observations(C=[scale @ np.eye(2)], V=[scale @ V @ scale], groups=[[1, 1]],
                              horizon=2)
        # the paper's penalty scales with the units: whitened decisions do not
        designs.append(sl.design_estimator(game, strategy, obs, prior_cov=np.eye(2),
                                           regularization=sl.ConstantRegularization(0.5),
                                           penalty="whitened"))
    np.testing.assert_array_equal(designs[0].used[0], designs[1].used[0])
    assert np.diag(units @ V @ units).tolist() == pytest.approx([6e-9, 1.4e8])


@pytest.mark.parametrize("M", [np.array([[0.0, 1e-12], [1e-12, 1.0]]), np.diag([1.0, -1e-30])])
def test_a_zero_or_negative_variance_beside_anything_else_is_refused_in_any_units(M):
    """A zero variance with a non-zero covariance in its row, or a negative variance,
    has a negative eigenvalue however small: no unit makes it semidefinite."""
    with pytest.raises(NotPositiveDefiniteError, match="not positive semidefinite"):
        _two_by_two_game(W=M)
