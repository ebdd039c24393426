"""LQGame: broadcasting over time and every validation error.

Each error test checks the exception class (from sparselqg.errors) and that the
message names the field, the player and the time step where they apply.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from sparselqg import LQGame
from sparselqg.errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    SparseLQGError,
)

T = 4
NS, MS = [2, 1], [1, 2]   # two players, n = 3, m = 3
n, m = sum(NS), sum(MS)


def base(**over):
    """A valid two-player game's arguments (time-varying A, constant B)."""
    rng = np.random.default_rng(0)
    kw = dict(
        A=np.repeat(np.eye(n)[None], T, axis=0) + 0.1 * rng.standard_normal((T, n, n)),
        B=rng.standard_normal((n, m)),
        Q=[np.eye(n), np.repeat(np.diag([1.0, 0.0, 2.0])[None], T + 1, axis=0)],
        q=[np.zeros(n), np.ones((T + 1, n))],
        R=[np.eye(m), np.repeat((np.eye(m) + 0.2 * np.ones((m, m)))[None], T, axis=0)],
        r=[np.zeros(m), np.ones((T, m))],
        W=0.1 * np.eye(n),
        state_dims=NS,
        control_dims=MS,
    )
    kw.update(over)
    return kw


def build(**over):
    kw = base(**over)
    return LQGame(kw.pop("A"), kw.pop("B"), kw.pop("Q"), kw.pop("q"), kw.pop("R"),
                  kw.pop("r"), **kw)


def raises(exc, *words, **over):
    """Building with ``over`` raises ``exc`` whose message holds every word."""
    with pytest.raises(exc) as info:
        build(**over)
    msg = str(info.value)
    for w in words:
        assert re.search(w, msg), f"{w!r} not in {msg!r}"
    assert isinstance(info.value, SparseLQGError) and isinstance(info.value, ValueError)
    return msg


def tv(x, steps):
    return np.repeat(np.asarray(x, dtype=float)[None], steps, axis=0)


# ---------------------------------------------------------------------------
# valid games
# ---------------------------------------------------------------------------


def test_valid_game_broadcasts_and_freezes():
    g = build(c=[1.0, np.arange(T + 1.0)])
    assert (g.horizon, g.n_players, g.n_states, g.n_controls) == (T, 2, n, m)
    assert g.A.shape == (T, n, n) and g.B.shape == (T, n, m) and g.W.shape == (T, n, n)
    assert g.Q.shape == (2, T + 1, n, n) and g.q.shape == (2, T + 1, n)
    assert g.R.shape == (2, T, m, m) and g.r.shape == (2, T, m) and g.c.shape == (2, T + 1)
    kw = base()
    for t in range(T):
        np.testing.assert_array_equal(g.B[t], kw["B"])
        np.testing.assert_array_equal(g.W[t], kw["W"])
        np.testing.assert_array_equal(g.R[0, t], np.eye(m))
    np.testing.assert_array_equal(g.Q[0, T], np.eye(n))
    np.testing.assert_array_equal(g.c[0], np.ones(T + 1))
    np.testing.assert_array_equal(g.c[1], np.arange(T + 1.0))
    assert g.state_slices == [slice(0, 2), slice(2, 3)]
    assert g.control_slices == [slice(0, 1), slice(1, 3)]
    for arr in (g.A, g.B, g.W, g.Q, g.q, g.R, g.r, g.c):
        assert not arr.flags.writeable
    assert "N=2" in repr(g) and f"T={T}" in repr(g)


def test_defaults_no_noise_no_constants():
    kw = base()
    del kw["W"]
    g = LQGame(kw.pop("A"), kw.pop("B"), kw.pop("Q"), kw.pop("q"), kw.pop("R"),
               kw.pop("r"), **kw)
    np.testing.assert_array_equal(g.W, np.zeros((T, n, n)))
    np.testing.assert_array_equal(g.c, np.zeros((2, T + 1)))


def test_inputs_are_copied():
    kw = base()
    A = kw["A"]
    g = build(A=A)
    A[0, 0, 0] = 123.0
    assert g.A[0, 0, 0] != 123.0


def test_constant_dynamics_with_horizon():
    g = build(A=np.eye(n), horizon=3, Q=[np.eye(n)] * 2, q=[np.zeros(n)] * 2,
              R=[np.eye(m)] * 2, r=[np.zeros(m)] * 2)
    assert g.horizon == 3 and g.A.shape == (3, n, n)


def test_psd_singular_q_and_cross_terms_accepted():
    R1 = np.eye(m) + 5.0 * (np.ones((m, m)) - np.eye(m))   # indefinite, own blocks PD
    assert np.linalg.eigvalsh(R1)[0] < 0
    R1[1:, 1:] = [[2.0, 0.5], [0.5, 2.0]]
    g = build(R=[np.eye(m), R1], Q=[np.zeros((n, n)), np.zeros((n, n))])
    assert g.R.shape == (2, T, m, m)


# ---------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------


def test_A_not_square():
    raises(DimensionError, r"\bA\b", r"shape", A=np.ones((T, n, n + 1)))


def test_A_too_many_dimensions():
    raises(DimensionError, r"\bA\b", r"dimensions", A=np.ones((1, T, n, n)), horizon=T)


def test_B_wrong_rows():
    raises(DimensionError, r"\bB\b", B=np.ones((n + 1, m)))


def test_Q_wrong_shape_names_player():
    raises(DimensionError, r"Q\[1\]", r"shape", Q=[np.eye(n), np.eye(n + 1)])


def test_q_wrong_shape_names_player():
    raises(DimensionError, r"q\[0\]", q=[np.zeros(n + 1), np.zeros(n)])


def test_R_wrong_shape_names_player():
    raises(DimensionError, r"R\[1\]", R=[np.eye(m), np.eye(m - 1)])


def test_r_wrong_dimensions_names_player():
    raises(DimensionError, r"r\[1\]", r"dimensions", r=[np.zeros(m), np.zeros((1, T, m))])


def test_W_wrong_shape():
    raises(DimensionError, r"\bW\b", W=np.eye(n + 1))


def test_time_varying_Q_wrong_length():
    # Q has T+1 steps (the terminal one included): T steps is an error
    raises(DimensionError, r"Q\[0\]", rf"{T} time steps", rf"expected {T + 1}",
           Q=[tv(np.eye(n), T), np.eye(n)])


def test_time_varying_R_wrong_length():
    raises(DimensionError, r"R\[0\]", rf"expected {T}", R=[tv(np.eye(m), T + 1), np.eye(m)])


def test_c_wrong_length_and_count():
    raises(DimensionError, r"c\[1\]", c=[0.0, np.zeros(T)])
    raises(DimensionError, r"\bc\b", r"expected 2", c=[0.0, 0.0, 0.0])


def test_non_numeric():
    raises(DimensionError, r"\bA\b", r"numeric", A="not a matrix", horizon=T)


# ---------------------------------------------------------------------------
# horizon
# ---------------------------------------------------------------------------


def test_constant_dynamics_without_horizon():
    raises(DimensionError, r"horizon=", A=np.eye(n))


def test_empty_horizon():
    raises(DimensionError, r"empty", A=np.zeros((0, n, n)))


def test_empty_horizon_both():
    raises(DimensionError, r"empty", A=np.zeros((0, n, n)), B=np.zeros((0, n, m)))


def test_horizons_disagree():
    raises(DimensionError, r"disagree", B=np.ones((T + 1, n, m)))
    raises(DimensionError, r"disagree", horizon=T + 2)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_bad_horizon_value(bad):
    raises(DimensionError, r"horizon", A=np.eye(n), horizon=bad)


# ---------------------------------------------------------------------------
# players and dimensions
# ---------------------------------------------------------------------------


def test_state_dims_do_not_sum():
    raises(DimensionError, r"state_dims", rf"\b{n}\b", state_dims=[1, 1])


def test_control_dims_do_not_sum():
    raises(DimensionError, r"control_dims", rf"\b{m}\b", control_dims=[2, 2])


@pytest.mark.parametrize("dims", [[3, 0], [4, -1], [1.5, 1.5], "21", [], 3])
def test_bad_state_dims(dims):
    raises(DimensionError, r"state_dims", state_dims=dims)


def test_dims_lengths_mismatch():
    raises(DimensionError, r"state_dims", r"control_dims", r"\b2\b", r"\b3\b",
           control_dims=[1, 1, 1])


def test_player_count_mismatch_Q():
    raises(DimensionError, r"\bQ\b", r"3 entries", r"expected 2", Q=[np.eye(n)] * 3)


def test_player_count_mismatch_R_and_r_and_q():
    raises(DimensionError, r"\bR\b", r"1 entries", R=[np.eye(m)])
    raises(DimensionError, r"\br\b", r"3 entries", r=[np.zeros(m)] * 3)
    raises(DimensionError, r"\bq\b", q=np.zeros(n))


def test_single_array_per_player_accepted():
    """An (N, T+1, n, n) array is one entry per player."""
    g = build(Q=np.stack([tv(np.eye(n), T + 1)] * 2))
    assert g.Q.shape == (2, T + 1, n, n)


# ---------------------------------------------------------------------------
# NaN / inf
# ---------------------------------------------------------------------------


def test_nan_in_A_names_t():
    A = base()["A"].copy()
    A[2, 1, 0] = np.nan
    raises(NotFiniteError, r"\bA\b", r"t=2", r"NaN", A=A)


def test_inf_in_B_names_t():
    B = tv(base()["B"], T)
    B[3, 0, 0] = np.inf
    raises(NotFiniteError, r"\bB\b", r"t=3", B=B)


def test_nan_in_Q_names_player_and_t():
    Q1 = tv(np.eye(n), T + 1)
    Q1[4, 0, 0] = np.nan
    raises(NotFiniteError, r"Q\[1\]", r"t=4", Q=[np.eye(n), Q1])


def test_nan_in_constant_r_is_t0():
    r1 = np.zeros(m)
    r1[1] = np.nan
    raises(NotFiniteError, r"r\[1\]", r"t=0", r=[np.zeros(m), r1])


def test_inf_in_W_and_q_and_R_and_c():
    W = tv(np.eye(n), T)
    W[1, 2, 2] = -np.inf
    raises(NotFiniteError, r"\bW\b", r"t=1", W=W)
    q0 = np.zeros((T + 1, n))
    q0[T] = np.inf
    raises(NotFiniteError, r"q\[0\]", rf"t={T}", q=[q0, np.zeros(n)])
    R0 = tv(np.eye(m), T)
    R0[2, 0, 1] = R0[2, 1, 0] = np.nan
    raises(NotFiniteError, r"R\[0\]", r"t=2", R=[R0, np.eye(m)])
    raises(NotFiniteError, r"c\[0\]", r"t=1", c=[np.array([0, np.nan, 0, 0, 0]), 0.0])


# ---------------------------------------------------------------------------
# symmetry and definiteness
# ---------------------------------------------------------------------------


def test_asymmetric_Q_names_player_and_t():
    Q0 = tv(np.eye(n), T + 1)
    Q0[3, 0, 1] = 0.5
    raises(NotSymmetricError, r"Q\[0\]", r"t=3", r"symmetric", Q=[Q0, np.eye(n)])


def test_asymmetric_R_names_player_and_t():
    R1 = tv(np.eye(m), T)
    R1[1, 2, 0] = 0.3
    raises(NotSymmetricError, r"R\[1\]", r"t=1", R=[np.eye(m), R1])


def test_asymmetric_W():
    W = 0.1 * np.eye(n)
    W[0, 2] = 0.05
    raises(NotSymmetricError, r"\bW\b", r"t=0", W=W)


def test_indefinite_Q_accepted_and_stored():
    # an indefinite (even negative definite) Q is a valid game: the second-order
    # conditions are the Nash recursion's (test_nash)
    Q1 = tv(np.eye(n), T + 1)
    Q1[2] = np.diag([1.0, -0.2, 1.0])
    Q0 = tv(-np.eye(n), T + 1)
    g = build(Q=[Q0, Q1])
    assert np.array_equal(g.Q[1, 2], np.diag([1.0, -0.2, 1.0]))
    assert np.array_equal(g.Q[0, T], -np.eye(n))


def test_asymmetric_terminal_Q_still_refused():
    Q0 = tv(np.eye(n), T + 1)
    Q0[T] = [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    raises(NotSymmetricError, r"Q\[0\]", rf"t={T}", Q=[Q0, np.eye(n)])


# ---------------------------------------------------------------------------
# cross weights S and drift d
# ---------------------------------------------------------------------------


def test_S_and_drift_default_to_zero():
    g = build()
    assert g.S.shape == (2, T, n, m) and not g.S.any()
    assert g.d.shape == (T, n) and not g.d.any()


def test_S_and_drift_constant_or_time_varying():
    S0 = np.arange(n * m, dtype=float).reshape(n, m)
    S1 = np.ones((T, n, m))
    d = np.arange(T * n, dtype=float).reshape(T, n)
    g = build(S=[S0, S1], drift=d)
    assert np.array_equal(g.S[0, 3], S0) and np.array_equal(g.S[1], S1)
    assert np.array_equal(g.d, d)
    assert not g.S.flags.writeable and not g.d.flags.writeable
    g = build(drift=np.ones(n))
    assert np.array_equal(g.d, np.ones((T, n)))


def test_S_wrong_shape_count_and_nan():
    raises(DimensionError, r"S\[1\]", r"shape", S=[np.zeros((n, m)), np.zeros((n, m + 1))])
    raises(DimensionError, r"\bS\b", r"expected 2", S=[np.zeros((n, m))])
    S1 = np.zeros((T, n, m))
    S1[2, 0, 0] = np.nan
    raises(NotFiniteError, r"S\[1\]", r"t=2", S=[np.zeros((n, m)), S1])
    raises(DimensionError, r"S\[0\]", rf"{T + 1} time steps", rf"expected {T}",
           S=[np.zeros((T + 1, n, m)), np.zeros((n, m))])


def test_drift_wrong_shape_and_nan():
    raises(DimensionError, r"drift", r"shape", drift=np.zeros(n + 1))
    raises(DimensionError, r"drift", rf"{T - 1} time steps", rf"expected {T}",
           drift=np.zeros((T - 1, n)))
    d = np.zeros((T, n))
    d[1, 2] = np.inf
    raises(NotFiniteError, r"drift", r"t=1", drift=d)


def test_fingerprint_follows_the_strategy_deciding_arrays():
    g = build()
    assert g.fingerprint == build().fingerprint
    # an omitted S is the same game as S given as zeros
    assert g.fingerprint == build(S=[np.zeros((n, m))] * 2, drift=np.zeros(n)).fingerprint
    # W and c change only the constants of the value functions
    assert g.fingerprint == build(W=0.2 * np.eye(n), c=[1.0, 2.0]).fingerprint
    for over in ({"drift": np.ones(n)}, {"S": [np.ones((n, m)), np.zeros((n, m))]},
                 {"q": [np.ones(n), np.ones((T + 1, n))]}):
        assert build(**over).fingerprint != g.fingerprint


# ---------------------------------------------------------------------------
# a time series of the wrong length is never read as another horizon
# ---------------------------------------------------------------------------


def test_series_one_step_long_with_inferred_horizon_names_the_source():
    # A with T+1 steps and no horizon= would make a game of horizon T+1; a Q of
    # T+1 steps (right for T) then says where the horizon came from
    A = tv(np.eye(n), T + 1)
    msg = raises(DimensionError, r"Q\[0\]", rf"{T + 1} time steps", rf"expected {T + 2}",
                 rf"T={T + 1}", r"A's number of steps", r"horizon=",
                 A=A, Q=[tv(np.eye(n), T + 1), np.eye(n)])
    assert "T+1" in msg
    raises(DimensionError, r"disagree", r"'A': 5", r"'horizon': 4", A=A, horizon=T)


def test_R_own_block_not_pd_names_player_and_t():
    # player 1 owns controls 1:3; its own block is singular at t=2
    R1 = tv(np.eye(m), T)
    R1[2, 1:, 1:] = [[1.0, 1.0], [1.0, 1.0]]
    msg = raises(NotPositiveDefiniteError, r"R\[1\]", r"player 1", r"t=2",
                 r"positive definite", R=[np.eye(m), R1])
    assert "semidefinite" not in msg


def test_R_own_block_negative_player0():
    R0 = np.eye(m)
    R0[0, 0] = -1.0
    raises(NotPositiveDefiniteError, r"R\[0\]", r"player 0", r"t=0", R=[R0, np.eye(m)])


def test_R_other_players_block_may_be_zero():
    """Only the own block must be PD: player 0 need not weigh player 1's control."""
    R0 = np.zeros((m, m))
    R0[0, 0] = 1.0
    g = build(R=[R0, np.eye(m)])
    assert g.R[0, 0, 1, 1] == 0.0


def test_W_not_psd_names_t():
    W = tv(0.1 * np.eye(n), T)
    W[3, 1, 1] = -0.01
    raises(NotPositiveDefiniteError, r"\bW\b", r"t=3", W=W)


def test_W_psd_singular_ok():
    W = np.zeros((n, n))
    W[0, 0] = 1.0
    assert build(W=W).W[0, 0, 0] == 1.0
