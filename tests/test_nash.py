"""Mathematical checks of the feedback Nash solver (paper, Section II).

Nothing here compares sparselqg with its own output. The references are written
from scratch in this file:

* ``best_response``: player i's dynamic programme when the others play fixed
  affine feedback policies, solved by a backward Riccati recursion on the
  homogeneous state ``z = [x; 1]`` (so linear terms, offsets and constants are all
  one quadratic form), a different formulation from the solver's stacked system;
* ``lqr``: the textbook finite-horizon Riccati recursion;
* exact mean/covariance propagation of the closed loop for expected costs;
* ``scipy.linalg.solve_discrete_are`` for the infinite-horizon gain.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import game_from_data, random_game_data
from sparselqg import LQGame, best_response_residual, solve_feedback_nash
from sparselqg.errors import SolverError, SparseLQGError

RTOL = 1e-9


def assert_close(actual, expected, rtol=RTOL):
    """Relative to the size of ``expected`` (entries near 0 are judged on its scale)."""
    expected = np.asarray(expected, dtype=float)
    scale = max(1.0, float(np.max(np.abs(expected)))) if expected.size else 1.0
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=rtol * scale)


def slices(dims):
    edges = np.concatenate([[0], np.cumsum(dims)])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------


def best_response(d, i, Gamma, alpha):
    """Player i's optimal policy when every other player j plays u_j = -Γ_j x - α_j.

    Homogeneous state z = [x; 1], decision v = u_i. With the others substituted,
    u = L_t z + E_i v where L_t = -(I - E_i E_iᵀ)[Γ_t  α_t], and
    z' = [[A + B L_x, B L_1], [0, 1]] z + [[B E_i], [0]] v (+ noise on x).
    The stage cost ½ x'Qx + q'x + ½ u'Ru + r'u + c is ½ wᵀ H_stage w in w = [z; v],
    the value is ½ zᵀ S_t z, and the standard Riccati step gives v = -K_t z.
    The noise adds ½ tr(S_xx W) to the constant, i.e. tr(S_xx W) to S[n, n].

    Returns K (T, m_i, n+1) = [Γ_i^BR  α_i^BR], S (T+1, n+1, n+1), and the
    smallest eigenvalue of the v-Hessians seen (must be > 0: well posed).
    """
    A, B, W = d["A"], d["B"], d["W"]
    Q, q, R, r, c = d["Q"][i], d["q"][i], d["R"][i], d["r"][i], d["c"][i]
    T, n, m = B.shape
    ui = slices(d["control_dims"])[i]
    E = np.eye(m)[:, ui]
    mi = E.shape[1]
    others = np.eye(m) - E @ E.T
    nz = n + 1

    def cost_form(Qt, qt, ct):
        out = np.zeros((nz, nz))
        out[:n, :n], out[:n, n], out[n, :n], out[n, n] = Qt, qt, qt, 2.0 * ct
        return out

    S = np.empty((T + 1, nz, nz))
    K = np.empty((T, mi, nz))
    S[T] = cost_form(Q[T], q[T], c[T])
    min_eig = np.inf
    for t in range(T - 1, -1, -1):
        L = -others @ np.column_stack([Gamma[t], alpha[t]])            # (m, n+1)
        Az = np.zeros((nz, nz))
        Az[:n] = np.column_stack([A[t], np.zeros(n)]) + B[t] @ L
        Az[n, n] = 1.0
        Bz = np.vstack([B[t] @ E, np.zeros((1, mi))])
        Mu = np.hstack([L, E])                                          # u = Mu w
        e1 = np.zeros(nz + mi)
        e1[n] = 1.0                                                     # w[n] == 1
        H = np.zeros((nz + mi, nz + mi))
        H[:nz, :nz] = cost_form(Q[t], q[t], c[t])
        H += Mu.T @ R[t] @ Mu + np.outer(e1, r[t] @ Mu) + np.outer(Mu.T @ r[t], e1)
        G = np.hstack([Az, Bz])
        H += G.T @ S[t + 1] @ G
        H[n, n] += np.trace(S[t + 1][:n, :n] @ W[t])
        Hzz, Hzv, Hvv = H[:nz, :nz], H[:nz, nz:], H[nz:, nz:]
        min_eig = min(min_eig, float(np.linalg.eigvalsh(Hvv)[0]))
        K[t] = np.linalg.solve(Hvv, Hzv.T)
        St = Hzz - Hzv @ K[t]
        S[t] = 0.5 * (St + St.T)
    return K, S, min_eig


def lqr(A, B, Q, R, QT):
    """Textbook finite-horizon LQR: u_t = -K_t x_t, cost ½Σ x'Qx + u'Ru + ½x_T'Q_T x_T."""
    T = A.shape[0]
    P = QT
    Ks, Ps = [None] * T, [None] * (T + 1)
    Ps[T] = P
    for t in range(T - 1, -1, -1):
        K = np.linalg.solve(R[t] + B[t].T @ P @ B[t], B[t].T @ P @ A[t])
        P = Q[t] + A[t].T @ P @ A[t] - A[t].T @ P @ B[t] @ K
        P = 0.5 * (P + P.T)
        Ks[t], Ps[t] = K, P
    return np.array(Ks), np.array(Ps)


def stage_costs(d, i, x, u, t):
    Q, q, R, r, c = d["Q"][i], d["q"][i], d["R"][i], d["r"][i], d["c"][i]
    cost = 0.5 * x @ Q[t] @ x + q[t] @ x + c[t]
    if u is not None:
        cost += 0.5 * u @ R[t] @ u + r[t] @ u
    return cost


def check_nash(d, strategy):
    """Each player's gains and value function equal its independent best response."""
    N = len(d["state_dims"])
    n = d["A"].shape[1]
    for i in range(N):
        ui = slices(d["control_dims"])[i]
        K, S, min_eig = best_response(d, i, strategy.Gamma, strategy.alpha)
        assert min_eig > 0, "test game is not well posed"
        assert_close(strategy.Gamma[:, ui, :], K[:, :, :n])
        assert_close(strategy.alpha[:, ui], K[:, :, n])
        assert_close(strategy.P[i], S[:, :n, :n])
        assert_close(strategy.p[i], S[:, :n, n])
        assert_close(strategy.kappa[i], 0.5 * S[:, n, n])


# ---------------------------------------------------------------------------
# 1. the Nash property
# ---------------------------------------------------------------------------


@settings(derandomize=True, max_examples=30, deadline=None, database=None)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(1, 4), T=st.integers(1, 6),
       constant=st.booleans())
def test_every_player_plays_its_best_response(seed, N, T, constant):
    d = random_game_data(np.random.default_rng(seed), N, T, constant=constant)
    strategy = solve_feedback_nash(game_from_data(d, constant=constant))
    m, n = d["B"].shape[2], d["A"].shape[1]
    assert strategy.Gamma.shape == (T, m, n)
    assert strategy.alpha.shape == (T, m)
    assert strategy.P.shape == (N, T + 1, n, n)
    assert strategy.p.shape == (N, T + 1, n)
    assert strategy.kappa.shape == (N, T + 1)
    check_nash(d, strategy)


@pytest.mark.parametrize("seed", range(10))
def test_nash_property_seeded_larger_games(seed):
    rng = np.random.default_rng(1000 + seed)
    d = random_game_data(rng, N=int(rng.integers(2, 5)), T=int(rng.integers(8, 15)))
    check_nash(d, solve_feedback_nash(game_from_data(d)))


@pytest.mark.parametrize("engine", ["numpy", "auto", "compiled"])
def test_the_nash_solver_takes_an_engine(engine):
    """``engine=`` as everywhere a compiled twin can be chosen (issue 31, item 3):
    "numpy" is the default's recursion bit for bit, "auto" and "compiled" its
    compiled twin (numba is installed here), the same equilibrium to round-off
    and still a Nash equilibrium."""
    rng = np.random.default_rng(31)
    d = random_game_data(rng, N=3, T=6)
    game = game_from_data(d)
    default = solve_feedback_nash(game)
    strategy = solve_feedback_nash(game, engine=engine)
    for a, b in zip(default[:5], strategy[:5], strict=True):
        if engine == "numpy":
            assert a.tobytes() == b.tobytes()
        else:
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.abs(a).max())
    check_nash(d, strategy)


def test_the_nash_solver_refuses_an_unknown_engine():
    game = game_from_data(random_game_data(np.random.default_rng(32), N=2, T=3))
    with pytest.raises(SparseLQGError, match=r"engine must be one of \['auto', 'compiled', "
                                             r"'numpy'\], got 'jit'"):
        solve_feedback_nash(game, engine="jit")


def test_cross_costs_matter():
    """The cross blocks R^i_ij really enter the equilibrium (guards against a solver
    that ignored them and a test that could not tell)."""
    d = random_game_data(np.random.default_rng(7), N=3, T=4)
    s_full = solve_feedback_nash(game_from_data(d))
    d2 = dict(d)
    R2 = d["R"].copy()
    cu = slices(d["control_dims"])
    for i in range(3):
        own = R2[i][:, cu[i], cu[i]].copy()
        R2[i] = 0.0
        R2[i][:, cu[i], cu[i]] = own
    d2["R"] = R2
    s_own = solve_feedback_nash(game_from_data(d2))
    check_nash(d2, s_own)
    assert np.max(np.abs(s_full.Gamma - s_own.Gamma)) > 1e-3


# ---------------------------------------------------------------------------
# 2. one player is LQR
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_single_player_is_finite_horizon_lqr(seed):
    rng = np.random.default_rng(seed)
    d = random_game_data(rng, N=1, T=7, noise=False)
    n, m = d["A"].shape[1], d["B"].shape[2]
    d["q"][:] = 0.0
    d["r"][:] = 0.0
    d["c"][:] = 0.0
    s = solve_feedback_nash(game_from_data(d))
    K, P = lqr(d["A"], d["B"], d["Q"][0], d["R"][0], d["Q"][0, -1])
    assert_close(s.Gamma, K)
    assert_close(s.P[0], P)
    np.testing.assert_array_equal(s.alpha, np.zeros((7, m)))
    np.testing.assert_array_equal(s.p, np.zeros((1, 8, n)))
    np.testing.assert_array_equal(s.kappa, np.zeros((1, 8)))


def test_single_player_long_horizon_reaches_the_dare_gain():
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt**2], [dt]])
    Q = np.diag([1.0, 0.5])
    R = np.array([[0.2]])
    T = 400
    s = solve_feedback_nash(LQGame(A, B, [Q], [np.zeros(2)], [R], [np.zeros(1)],
                                   state_dims=[2], control_dims=[1], horizon=T))
    X = sla.solve_discrete_are(A, B, Q, R)
    K_inf = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    assert_close(s.Gamma[0], K_inf)
    # the ½ of the cost is in the value function too, so P solves the same DARE
    assert_close(s.P[0, 0], X)
    # scaling the whole cost does not change the gains
    s10 = solve_feedback_nash(LQGame(A, B, [10 * Q], [np.zeros(2)], [10 * R], [np.zeros(1)],
                                     state_dims=[2], control_dims=[1], horizon=T))
    assert_close(s10.Gamma, s.Gamma)


# ---------------------------------------------------------------------------
# 3. decoupled players are independent LQRs
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_decoupled_players_are_independent_lqrs(seed):
    rng = np.random.default_rng(50 + seed)
    N, T = 3, 6
    parts = [random_game_data(rng, 1, T, noise=False) for _ in range(N)]
    ns = [p["A"].shape[1] for p in parts]
    ms = [p["B"].shape[2] for p in parts]
    n, m = sum(ns), sum(ms)
    xs, us = slices(ns), slices(ms)
    A = np.zeros((T, n, n))
    B = np.zeros((T, n, m))
    Q = np.zeros((N, T + 1, n, n))
    q = np.zeros((N, T + 1, n))
    R = np.zeros((N, T, m, m))
    r = np.zeros((N, T, m))
    for i, p in enumerate(parts):
        A[:, xs[i], xs[i]] = p["A"]
        B[:, xs[i], us[i]] = p["B"]
        Q[i][:, xs[i], xs[i]] = p["Q"][0]
        q[i][:, xs[i]] = p["q"][0]
        R[i][:, us[i], us[i]] = p["R"][0]
        r[i][:, us[i]] = p["r"][0]
    s = solve_feedback_nash(LQGame(A, B, list(Q), list(q), list(R), list(r),
                                   state_dims=ns, control_dims=ms))
    for i, p in enumerate(parts):
        p["c"][:] = 0.0
        K, S, _ = best_response(p, 0, np.zeros((T, ms[i], ns[i])), np.zeros((T, ms[i])))
        assert_close(s.Gamma[:, us[i], xs[i]], K[:, :, : ns[i]])
        assert_close(s.alpha[:, us[i]], K[:, :, ns[i]])
        assert_close(s.P[i][:, xs[i], xs[i]], S[:, : ns[i], : ns[i]])
        assert_close(s.p[i][:, xs[i]], S[:, : ns[i], ns[i]])
        # nobody reacts to the others' states, nobody's value depends on them
        rest = np.setdiff1d(np.arange(n), np.arange(n)[xs[i]])
        assert np.max(np.abs(s.Gamma[:, us[i]][:, :, rest]), initial=0.0) < 1e-12
        assert np.max(np.abs(s.P[i][:, rest]), initial=0.0) < 1e-12
        # without linear terms the same block is plain LQR
        Kl, Pl = lqr(p["A"], p["B"], p["Q"][0], p["R"][0], p["Q"][0, -1])
        s0 = solve_feedback_nash(LQGame(A, B, list(Q), [np.zeros(n)] * N, list(R),
                                        [np.zeros(m)] * N, state_dims=ns, control_dims=ms))
        assert_close(s0.Gamma[:, us[i], xs[i]], Kl)
        assert_close(s0.P[i][:, xs[i], xs[i]], Pl)


# ---------------------------------------------------------------------------
# 4. the value function is the expected cost
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_value_equals_deterministic_rollout_cost(seed):
    rng = np.random.default_rng(200 + seed)
    N = int(rng.integers(1, 5))
    d = random_game_data(rng, N, T=int(rng.integers(1, 10)), noise=False)
    s = solve_feedback_nash(game_from_data(d))
    T, n = d["A"].shape[0], d["A"].shape[1]
    x0 = rng.standard_normal(n)
    total = np.zeros(N)
    x = x0
    for t in range(T):
        u = -s.Gamma[t] @ x - s.alpha[t]
        total += [stage_costs(d, i, x, u, t) for i in range(N)]
        x = d["A"][t] @ x + d["B"][t] @ u
    total += [stage_costs(d, i, x, None, T) for i in range(N)]
    assert_close(s.value(x0), total)


@pytest.mark.parametrize("seed", range(8))
def test_value_equals_exact_expected_cost_with_noise(seed):
    rng = np.random.default_rng(300 + seed)
    N = int(rng.integers(1, 5))
    d = random_game_data(rng, N, T=int(rng.integers(1, 10)), noise=True)
    s = solve_feedback_nash(game_from_data(d))
    T, n = d["A"].shape[0], d["A"].shape[1]
    x0 = rng.standard_normal(n)
    mu, Sig = x0, np.zeros((n, n))
    total = np.zeros(N)
    for t in range(T):
        G = s.Gamma[t]
        ubar = -G @ mu - s.alpha[t]
        Su = G @ Sig @ G.T
        for i in range(N):
            Qt, Rt = d["Q"][i, t], d["R"][i, t]
            total[i] += (0.5 * (np.trace(Qt @ Sig) + mu @ Qt @ mu) + d["q"][i, t] @ mu
                         + 0.5 * (np.trace(Rt @ Su) + ubar @ Rt @ ubar) + d["r"][i, t] @ ubar
                         + d["c"][i, t])
        F = d["A"][t] - d["B"][t] @ G
        mu = F @ mu - d["B"][t] @ s.alpha[t]
        Sig = F @ Sig @ F.T + d["W"][t]
    for i in range(N):
        QT = d["Q"][i, T]
        total[i] += (0.5 * (np.trace(QT @ Sig) + mu @ QT @ mu) + d["q"][i, T] @ mu
                     + d["c"][i, T])
    assert_close(s.value(x0), total)
    # and the noise really contributes (the test would catch a missing ½tr(PW))
    d0 = dict(d, W=np.zeros_like(d["W"]))
    assert np.all(np.abs(solve_feedback_nash(game_from_data(d0)).value(x0) - total) > 1e-6)


def test_noise_does_not_change_gains():
    d = random_game_data(np.random.default_rng(11), N=3, T=5, noise=True)
    s = solve_feedback_nash(game_from_data(d))
    s0 = solve_feedback_nash(game_from_data(dict(d, W=np.zeros_like(d["W"]))))
    assert_close(s.Gamma, s0.Gamma)
    assert_close(s.alpha, s0.alpha)


# ---------------------------------------------------------------------------
# 5. best_response_residual
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_residual_vanishes_at_nash_and_not_elsewhere(seed):
    rng = np.random.default_rng(400 + seed)
    d = random_game_data(rng, N=int(rng.integers(2, 5)), T=6)
    game = game_from_data(d)
    s = solve_feedback_nash(game, certify=True)
    assert best_response_residual(game, s) < 1e-9
    assert s.certificate is not None and s.certificate < 1e-9
    assert solve_feedback_nash(game).certificate is None
    G = s.Gamma.copy()
    G[int(rng.integers(0, 6))] += 1e-3 * rng.standard_normal(G.shape[1:])
    assert best_response_residual(game, s._replace(Gamma=G)) > 1e-6
    a = s.alpha.copy()
    a[0] += 1e-3
    assert best_response_residual(game, s._replace(alpha=a)) > 1e-6


# ---------------------------------------------------------------------------
# 6. singular stacked system
# ---------------------------------------------------------------------------


def test_singular_stacked_system_raises_solver_error_naming_t():
    """Two scalar players with B = [1 1]: since Q = 0 every P vanishes and the
    stacked matrix S_t is player 0's row of R^0 over player 1's row of R^1. Each
    own block is 1 (positive definite), but with R^0 = R^1 = [[1, 1], [1, 1]] at
    t = 1 both rows are [1, 1]: S_1 is exactly singular (no unique Nash step)."""
    T = 3
    R0 = np.array([np.eye(2), [[1.0, 1.0], [1.0, 1.0]], np.eye(2)])
    game = LQGame(np.eye(2), np.array([[1.0, 1.0], [0.0, 0.0]]), [np.zeros((2, 2))] * 2,
                  [np.ones(2)] * 2, [R0, R0.copy()], [np.zeros(2)] * 2,
                  state_dims=[1, 1], control_dims=[1, 1], horizon=T)
    S1 = np.array([R0[1][0], R0[1][1]])
    assert np.linalg.matrix_rank(S1) == 1
    with pytest.raises(SolverError, match=r"t=1") as info:
        solve_feedback_nash(game)
    assert isinstance(info.value, SparseLQGError) and isinstance(info.value, ValueError)
    assert "singular" in str(info.value)


def test_nearly_singular_stacked_system_raises():
    T = 2
    eps = 1e-15
    bad = np.array([[1.0, 1.0], [1.0, 1.0 + eps]])
    R = np.array([np.eye(2), bad])
    game = LQGame(np.eye(2), np.array([[1.0, 1.0], [0.0, 0.0]]), [np.zeros((2, 2))] * 2,
                  [np.ones(2)] * 2, [R, R.copy()], [np.zeros(2)] * 2,
                  state_dims=[1, 1], control_dims=[1, 1], horizon=T)
    with pytest.raises(SolverError, match=r"t=1"):
        solve_feedback_nash(game)


# ------------------------------------------------ indefinite Q: second-order conditions


def scalar_game(Q0, QT, R, T=4, A=1.0, B=1.0):
    """One player, one state: x' = A x + B u, cost ½Σ(Q0 x² + R u²) + ½ QT x_T²."""
    Q = np.array([Q0] * T + [QT], dtype=float).reshape(T + 1, 1, 1)
    return LQGame([[A]], [[B]], [Q], [np.zeros(1)], [[[R]]], [np.zeros(1)],
                  state_dims=[1], control_dims=[1], horizon=T)


def test_negative_Q_with_a_bounded_problem_is_the_scalar_riccati():
    """Q < 0 is fine while R + B² P' > 0 at every step: the textbook scalar Riccati
    recursion P = Q + A²P' − (ABP')²/(R + B²P')."""
    A, B, R, Q0, QT, T = 0.8, 0.7, 2.0, -0.2, -0.5, 6
    strategy = solve_feedback_nash(scalar_game(Q0, QT, R, T, A, B))
    P = QT
    for t in range(T - 1, -1, -1):
        assert R + B * B * P > 0
        gain = A * B * P / (R + B * B * P)
        assert_close(strategy.Gamma[t, 0, 0], gain)
        P = Q0 + A * A * P - A * B * P * gain
        assert_close(strategy.P[0, t, 0, 0], P)


def test_second_order_condition_failure_names_player_and_t():
    """R + B²P' = 1 − 2 < 0 at the last step: player 0's problem is unbounded below."""
    with pytest.raises(SparseLQGError) as info:
        solve_feedback_nash(scalar_game(0.0, -2.0, 1.0, T=4))
    assert str(info.value).startswith(
        "player 0's problem is unbounded below at t=3: R_ii + B_i^T P_{t+1} B_i is not "
        "positive definite (smallest eigenvalue -1)")


def test_second_order_condition_of_the_second_player_at_an_earlier_step():
    """Player 1's P grows negative backwards: P_T = −0.4, R = 1, x' = 2x + u
    (player 0 controls nothing that matters); R + P' first fails where the
    scalar recursion P = Q + 4P' − (2P')²/(1 + P') says."""
    T = 6
    game = LQGame(np.diag([0.5, 2.0]), np.eye(2), [np.eye(2), np.diag([0.0, -0.4])],
                  [np.zeros(2)] * 2, [np.eye(2)] * 2, [np.zeros(2)] * 2,
                  state_dims=[1, 1], control_dims=[1, 1], horizon=T)
    P, bad = -0.4, None
    for t in range(T - 1, -1, -1):
        if 1 + P <= 0:
            bad = t
            break
        P = -0.4 + 4 * P - (2 * P) ** 2 / (1 + P)
    assert bad is not None and bad < T - 1
    with pytest.raises(SparseLQGError, match=rf"^player 1's problem is unbounded below at "
                                             rf"t={bad}:"):
        solve_feedback_nash(game)


def test_strategy_carries_its_games_fingerprint():
    from sparselqg.nash import check_strategy

    game = scalar_game(1.0, 1.0, 1.0)
    strategy = solve_feedback_nash(game, certify=True)
    assert strategy.game_fingerprint == game.fingerprint
    check_strategy(game, strategy)
    other = scalar_game(1.0, 2.0, 1.0)
    with pytest.raises(SparseLQGError, match="solved for another game"):
        check_strategy(other, strategy)


def test_a_short_repr_and_a_table_of_the_sizes():
    """One line of sizes (and the certificate), not the arrays' tens of thousands
    of characters."""
    game = game_from_data(random_game_data(np.random.default_rng(3), N=3, T=40))
    strategy = solve_feedback_nash(game)
    sizes = f"N=3, T=40, n={game.n_states}, m={game.n_controls}"
    assert repr(strategy) == f"NashStrategy({sizes})"
    certified = solve_feedback_nash(game, certify=True)
    assert repr(certified) == f"NashStrategy({sizes}, certificate {certified.certificate:.3g})"
    html = certified._repr_html_()
    for row in ("<tr><td>players N</td><td>3</td></tr>", "<tr><td>horizon T</td><td>40</td>",
                f"<tr><td>states n</td><td>{game.n_states}</td>", "<td>certificate</td>"):
        assert row in html
