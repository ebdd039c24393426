"""General LQ games: indefinite Q, state-control cross weights S, an affine drift d.

Every reference here is written independently of sparselqg's recursion: the
saddle-point Riccati recursion of the discrete-time zero-sum LQ game (Başar &
Olsder, Dynamic Noncooperative Game Theory, Section 6.2 / Theorem 3.7), one
player's LQR on the augmented state [x; 1] with the other players' strategies
fixed, QuantEcon's stationary duopoly (``quantecon.nnash``), and the noise-free
closed loop written out by hand.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_psd
from sparselqg import reference
from sparselqg.errors import NotPositiveDefiniteError, SparseLQGError
from sparselqg.nash import check_strategy

# ------------------------------------------------------------------ random general games


def general_game(seed, state_dims=(2, 1, 2), control_dims=(1, 2, 1), T=8, noise=True):
    """A random game with every term: time-varying S and drift, R^i positive definite
    on the joint control with nonzero cross blocks, q, r, c nonzero. The stage cost
    [[Q, S], [Sᵀ, R]] of each player is positive definite, so every player's
    problem is convex and the second-order conditions hold."""
    rng = np.random.default_rng(seed)
    n, m, N = sum(state_dims), sum(control_dims), len(state_dims)
    A = np.eye(n) + 0.2 * rng.standard_normal((T, n, n))
    B = 0.6 * rng.standard_normal((T, n, m))
    Q, S, R = [], [], []
    for _ in range(N):
        G = rng.standard_normal((T + 1, n + m, n + m))
        H = G @ np.swapaxes(G, 1, 2) / (n + m) + 0.3 * np.eye(n + m)
        Q.append(H[:, :n, :n])
        S.append(H[:T, :n, n:])
        R.append(H[:T, n:, n:])
    game = sl.LQGame(
        A, B, Q, [rng.standard_normal((T + 1, n)) for _ in range(N)], R,
        [rng.standard_normal((T, m)) for _ in range(N)],
        W=random_psd(rng, n, scale=0.3) if noise else None, state_dims=list(state_dims),
        control_dims=list(control_dims), c=[rng.uniform(0, 1, T + 1) for _ in range(N)],
        S=S, drift=rng.standard_normal((T, n)))
    return game, rng


def general_play(seed=0, T=8):
    """:func:`general_game` with partial time-varying observations, its strategy and a
    prior: everything a rollout needs."""
    game, rng = general_game(seed, T=T)
    n = game.n_states
    p = (2, 3, 2)
    C = [rng.standard_normal((T + 1, pi, n)) for pi in p]
    V = [0.2 * random_psd(rng, pi) + 0.05 * np.eye(pi) for pi in p]
    obs = sl.Observations(C=C, V=V, groups=[[1, 1], [1, 2], [2]], horizon=T)
    return SimpleNamespace(game=game, strategy=sl.solve_feedback_nash(game), obs=obs,
                           x0_mean=rng.standard_normal(n),
                           prior_cov=random_psd(rng, n, scale=0.5), n=n, N=game.n_players, T=T)


# ------------------------------------------------ one player's LQR, the others fixed


def best_response_lqr(game, strategy, player):
    """Player ``player``'s optimal feedback [Γ_i, α_i] and value matrix when the others
    play ``strategy``: an LQR on z = [x; 1] with cost ½[z; u_i]ᵀ G [z; u_i], written
    from the game's definition (not from the Nash recursion's formulas)."""
    T, n, m = game.horizon, game.n_states, game.n_controls
    ui = game.control_slices[player]
    E = np.eye(m)[:, ui]                                     # u = E u_i + (others)
    others = np.ones(m, bool)
    others[ui] = False
    P = np.zeros((n + 1, n + 1))
    P[:n, :n] = game.Q[player, T]
    P[:n, n] = P[n, :n] = game.q[player, T]
    P[n, n] = 2 * game.c[player, T]
    gains = [None] * T
    for t in range(T - 1, -1, -1):
        # the others' controls as a map of z: u_{-i} = -[Γ_{-i}, α_{-i}] z
        M = np.zeros((m, n + 1))
        M[others] = -np.column_stack([strategy.Gamma[t], strategy.alpha[t]])[others]
        H = np.zeros((n + 1 + m, n + 1 + m))                 # on (x, 1, u)
        H[:n, :n] = game.Q[player, t]
        H[:n, n] = H[n, :n] = game.q[player, t]
        H[n, n] = 2 * game.c[player, t]
        H[:n, n + 1:] = game.S[player, t]
        H[n + 1:, :n] = game.S[player, t].T
        H[n, n + 1:] = H[n + 1:, n] = game.r[player, t]
        H[n + 1:, n + 1:] = game.R[player, t]
        to_full = np.zeros((n + 1 + m, n + 1 + E.shape[1]))  # (z, u_i) -> (x, 1, u)
        to_full[:n + 1, :n + 1] = np.eye(n + 1)
        to_full[n + 1:, :n + 1] = M
        to_full[n + 1:, n + 1:] = E
        G = to_full.T @ H @ to_full
        Phi = np.zeros((n + 1, n + 1))
        Phi[:n] = np.column_stack([game.A[t], game.d[t]]) + game.B[t] @ M
        Phi[n, n] = 1.0
        Psi = np.vstack([game.B[t] @ E, np.zeros((1, E.shape[1]))])
        Gzz = G[:n + 1, :n + 1] + Phi.T @ P @ Phi
        Gzu = G[:n + 1, n + 1:] + Phi.T @ P @ Psi
        Guu = G[n + 1:, n + 1:] + Psi.T @ P @ Psi
        K = np.linalg.solve(Guu, Gzu.T)
        gains[t] = K
        P = Gzz - Gzu @ K
        P = 0.5 * (P + P.T)
    return np.array(gains), P


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nash_with_S_and_drift_is_a_best_response(seed):
    game, _ = general_game(seed)
    strategy = sl.solve_feedback_nash(game, certify=True)
    assert strategy.certificate < 1e-10
    assert sl.best_response_residual(game, strategy) < 1e-10


@pytest.mark.parametrize("seed", [0, 3])
def test_each_player_against_an_independent_lqr(seed):
    game, _ = general_game(seed, noise=False)
    strategy = sl.solve_feedback_nash(game)
    n = game.n_states
    for i, ui in enumerate(game.control_slices):
        gains, P0 = best_response_lqr(game, strategy, i)
        want = np.concatenate([strategy.Gamma[:, ui], strategy.alpha[:, ui, None]], axis=2)
        np.testing.assert_allclose(gains, want, rtol=1e-9, atol=1e-10)
        # the value ½zᵀPz = ½xᵀPx + pᵀx + κ of the noise-free game
        np.testing.assert_allclose(P0[:n, :n], strategy.P[i, 0], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(P0[:n, n], strategy.p[i, 0], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(0.5 * P0[n, n], strategy.kappa[i, 0], rtol=1e-9,
                                   atol=1e-10)


def test_drift_equals_an_augmented_constant_state():
    """x' = Ax + Bu + d is the game on [x; 1] with d in A's last column."""
    game, _ = general_game(5, noise=False)
    T, n, N = game.horizon, game.n_states, game.n_players
    A = np.zeros((T, n + 1, n + 1))
    A[:, :n, :n], A[:, :n, n], A[:, n, n] = game.A, game.d, 1.0
    B = np.concatenate([game.B, np.zeros((T, 1, game.n_controls))], axis=1)

    def grow(x, steps):
        out = np.zeros((steps, n + 1, n + 1))
        out[:, :n, :n] = x
        return out

    Q = [grow(game.Q[i], T + 1) for i in range(N)]
    q = [np.concatenate([game.q[i], np.zeros((T + 1, 1))], axis=1) for i in range(N)]
    S = [np.concatenate([game.S[i], np.zeros((T, 1, game.n_controls))], axis=1)
         for i in range(N)]
    dims = list(game.state_dims)
    dims[-1] += 1
    augmented = sl.LQGame(A, B, Q, q, list(game.R), list(game.r), S=S, state_dims=dims,
                          control_dims=list(game.control_dims), c=list(game.c))
    got = sl.solve_feedback_nash(game)
    want = sl.solve_feedback_nash(augmented)
    np.testing.assert_allclose(got.Gamma, want.Gamma[:, :, :n], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.alpha, want.alpha + want.Gamma[:, :, n], rtol=1e-9,
                               atol=1e-12)


# -------------------------------------------------------------------------- zero-sum


def saddle_point_recursion(A, B1, B2, Q, QT, R1, R2, T):
    """Başar & Olsder's zero-sum recursion for u (minimiser) and v (maximiser) of
    ½Σ(xᵀQx + uᵀR1u − vᵀR2v) + ½x_TᵀQ_Tx_T, x' = Ax + B1u + B2v:
    Λ = I + (B1 R1⁻¹ B1ᵀ − B2 R2⁻¹ B2ᵀ) M', M = Q + Aᵀ M' Λ⁻¹ A,
    u = −R1⁻¹ B1ᵀ M' Λ⁻¹ A x, v = R2⁻¹ B2ᵀ M' Λ⁻¹ A x, needing R2 − B2ᵀ M' B2 ≻ 0."""
    n = A.shape[0]
    M = QT
    Gu, Gv, Ms = [None] * T, [None] * T, [None] * (T + 1)
    Ms[T] = M
    for t in range(T - 1, -1, -1):
        assert np.linalg.eigvalsh(R2 - B2.T @ M @ B2)[0] > 0
        Lam = np.eye(n) + (B1 @ np.linalg.solve(R1, B1.T) - B2 @ np.linalg.solve(R2, B2.T)) @ M
        LA = np.linalg.solve(Lam, A)
        Gu[t] = np.linalg.solve(R1, B1.T @ M @ LA)           # u = −Gu x
        Gv[t] = -np.linalg.solve(R2, B2.T @ M @ LA)          # v = −Gv x
        M = Q + A.T @ M @ LA
        M = 0.5 * (M + M.T)
        Ms[t] = M
    return np.array(Gu), np.array(Gv), np.array(Ms)


def zero_sum_game(seed, T=12, r2=10.0):
    rng = np.random.default_rng(seed)
    n, m1, m2 = 4, 2, 1
    A = 0.8 * np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B1 = rng.standard_normal((n, m1))
    B2 = 0.3 * rng.standard_normal((n, m2))
    Q = random_psd(rng, n, floor=0.1)
    QT = Q
    R1 = random_psd(rng, m1, floor=0.5)
    R2 = r2 * np.eye(m2)
    Rj = np.zeros((m1 + m2, m1 + m2))
    Rj[:m1, :m1], Rj[m1:, m1:] = R1, -R2
    B = np.hstack([B1, B2])
    Qs = np.concatenate([np.repeat(Q[None], T, 0), QT[None]])
    game = sl.LQGame(A, B, [Qs, -Qs], [np.zeros(n)] * 2, [Rj, -Rj], [np.zeros(m1 + m2)] * 2,
                     state_dims=[2, 2], control_dims=[m1, m2], horizon=T)
    return game, (A, B1, B2, Q, QT, R1, R2, T)


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_zero_sum_against_the_saddle_point_recursion(seed):
    game, args = zero_sum_game(seed)
    Gu, Gv, M = saddle_point_recursion(*args)
    strategy = sl.solve_feedback_nash(game, certify=True)
    m1 = args[1].shape[1]
    np.testing.assert_allclose(strategy.Gamma[:, :m1], Gu, rtol=0, atol=1e-10)
    np.testing.assert_allclose(strategy.Gamma[:, m1:], Gv, rtol=0, atol=1e-10)
    np.testing.assert_allclose(strategy.P[0], M, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(strategy.P[1], -M, rtol=1e-10, atol=1e-10)
    assert strategy.certificate < 1e-10


def test_zero_sum_unbounded_maximiser_names_player_and_step():
    # a cheap control for the maximiser: R2 − B2ᵀ M' B2 fails at some step
    game, args = zero_sum_game(0, T=12, r2=0.05)
    with pytest.raises(NotPositiveDefiniteError) as info:
        sl.solve_feedback_nash(game)
    msg = str(info.value)
    assert msg.startswith("player 1's problem is unbounded below at t=")
    assert "R_ii + B_i^T P_{t+1} B_i is not positive definite" in msg
    # the step is the last t at which the independent condition fails
    A, B1, B2, Q, QT, R1, R2, T = args
    M, first_bad = QT, None
    for t in range(T - 1, -1, -1):
        if np.linalg.eigvalsh(R2 - B2.T @ M @ B2)[0] <= 0:
            first_bad = t
            break
        Lam = np.eye(4) + (B1 @ np.linalg.solve(R1, B1.T) - B2 @ np.linalg.solve(R2, B2.T)) @ M
        M = Q + A.T @ M @ np.linalg.solve(Lam, A)
    assert f"at t={first_bad}:" in msg


def test_indefinite_Q_with_bounded_problems_solves():
    """A negative definite Q for one player is fine while its control weight keeps
    its problem bounded; the strategy is then a best response."""
    game, _ = zero_sum_game(2)
    assert np.linalg.eigvalsh(game.Q[1, 0]).max() < 0
    assert sl.best_response_residual(game, sl.solve_feedback_nash(game)) < 1e-10


# ---------------------------------------------------------------- QuantEcon's duopoly


def duopoly_game(A, B1, B2, R1, R2, Q1, Q2, S1, S2, W1, W2, M1, M2, beta, T):
    """QuantEcon's nnash problem as an LQGame: player i minimises
    Σ βᵗ(xᵀR_i x + 2xᵀW_i u_i + u_iᵀQ_i u_i + u_jᵀS_i u_j + 2u_jᵀM_i u_i). With
    x̃ = β^{t/2}x and ũ = β^{t/2}u the discount goes into √β A, √β B, and the
    gains (u = −Fx) do not change; ½-convention: every weight doubled."""
    k1, k2 = B1.shape[1], B2.shape[1]
    B = np.sqrt(beta) * np.hstack([B1, B2])
    Rj1 = np.block([[Q1, M1.T], [M1, S1]])                  # uᵀRu over u = [u1, u2]
    Rj2 = np.block([[S2, M2], [M2.T, Q2]])
    Sj1 = np.hstack([W1, np.zeros((A.shape[0], k2))])
    Sj2 = np.hstack([np.zeros((A.shape[0], k1)), W2])
    n = A.shape[0]
    return sl.LQGame(np.sqrt(beta) * A, B, [2 * R1, 2 * R2], [np.zeros(n)] * 2,
                     [2 * Rj1, 2 * Rj2], [np.zeros(k1 + k2)] * 2, S=[2 * Sj1, 2 * Sj2],
                     state_dims=[1, n - 1], control_dims=[k1, k2], horizon=T)


def duopoly(a0=10.0, a1=2.0, gamma=12.0):
    """The lecture "Markov Perfect Equilibrium": x = [1, q1, q2], u_i = q_i' − q_i,
    firm i minimises −p q_i + γ u_i² with p = a0 − a1(q1 + q2)."""
    A = np.eye(3)
    B1 = np.array([[0.0], [1.0], [0.0]])
    B2 = np.array([[0.0], [0.0], [1.0]])
    R1 = np.array([[0.0, -a0 / 2, 0.0], [-a0 / 2, a1, a1 / 2], [0.0, a1 / 2, 0.0]])
    R2 = np.array([[0.0, 0.0, -a0 / 2], [0.0, 0.0, a1 / 2], [-a0 / 2, a1 / 2, a1]])
    g = np.array([[gamma]])
    z1, z3 = np.zeros((1, 1)), np.zeros((3, 1))
    return dict(A=A, B1=B1, B2=B2, R1=R1, R2=R2, Q1=g, Q2=g, S1=z1, S2=z1, W1=z3, W2=z3,
                M1=z1, M2=z1)


def with_cross_terms(problem):
    """The duopoly with cross terms: a firm's adjustment cost grows with the other's
    output (W_i), and each firm's move is penalised against the other's (M_i)."""
    out = dict(problem)
    out["W1"] = np.array([[0.0], [0.3], [-0.4]])
    out["W2"] = np.array([[0.5], [0.2], [0.1]])
    out["M1"] = np.array([[0.7]])
    out["M2"] = np.array([[-0.4]])
    out["S1"] = np.array([[0.5]])
    out["S2"] = np.array([[1.5]])
    return out


@pytest.mark.parametrize("cross", [False, True], ids=["lecture", "cross-terms"])
def test_duopoly_against_quantecon(cross):
    qe = pytest.importorskip("quantecon")
    problem = duopoly()
    if cross:
        problem = with_cross_terms(problem)
    beta = 0.96
    F1, F2, _, _ = qe.nnash(**problem, beta=beta, tol=1e-13, max_iter=100_000)
    game = duopoly_game(**problem, beta=beta, T=1500)
    strategy = sl.solve_feedback_nash(game)
    np.testing.assert_allclose(strategy.Gamma[0, :1], F1, rtol=0, atol=1e-6)
    np.testing.assert_allclose(strategy.Gamma[0, 1:], F2, rtol=0, atol=1e-6)
    assert sl.best_response_residual(game, strategy) < 1e-10
    if not cross:     # the lecture prints F1 = [-0.66846615, 0.29512482, 0.07584666]
        np.testing.assert_allclose(strategy.Gamma[0, 0],
                                   [-0.66846615, 0.29512482, 0.07584666], atol=1e-7)


# ------------------------------------------------------------------- pursuit-evasion


@pytest.fixture(scope="module")
def pursuit():
    scenario = sl.scenarios.pursuit_evasion(horizon=40)
    strategy = sl.solve_feedback_nash(scenario.game, certify=True)
    design = sl.design_estimator(scenario, strategy,
                                 regularization=sl.ConstantRegularization(0.5))
    return scenario, strategy, design


def test_pursuit_evasion_is_a_general_game(pursuit):
    scenario, strategy, _ = pursuit
    game = scenario.game
    assert game.n_players == 2 and game.n_states == 8
    assert np.linalg.eigvalsh(game.Q[0, 0]).min() > -1e-12          # the pursuer's ⪰ 0
    assert np.linalg.eigvalsh(game.Q[1, 0]).max() < 1e-12           # the evader's ⪯ 0
    assert np.linalg.eigvalsh(game.Q[1, 0]).min() < -0.5
    assert strategy.certificate < 1e-10
    # the pursuer accelerates towards the evader, the evader away from the pursuer
    x = scenario.x0_mean
    u = -strategy.Gamma[0] @ x - strategy.alpha[0]
    gap = x[4:6] - x[0:2]
    assert u[0:2] @ gap > 0 and u[2:4] @ gap > 0


def test_pursuit_evasion_designs_and_simulates(pursuit):
    scenario, strategy, design = pursuit
    rollouts = sl.simulate(scenario, strategy, design=design, n_rollouts=4000, seed=3,
                           keep=())
    exact = sl.expected_cost(scenario, strategy, design=design)
    assert np.all(np.isfinite(rollouts.cost))
    np.testing.assert_array_less(np.abs(rollouts.mean_cost - exact), 4 * rollouts.sem_cost)


def test_pursuit_evasion_refuses_an_unbounded_evader():
    scenario = sl.scenarios.pursuit_evasion(evasion_weight=50.0, evader_control_weight=0.01)
    with pytest.raises(NotPositiveDefiniteError, match=r"^player 1's problem is unbounded"):
        sl.solve_feedback_nash(scenario.game)


# ------------------------------------------------------- the play with S and drift


@pytest.fixture(scope="module")
def play():
    p = general_play(seed=11)
    design = reference.design(p.game, p.strategy, p.obs, p.prior_cov,
                              sl.ConstantRegularization(0.3))
    return p, design


def test_simulate_mean_is_the_expected_cost_with_S_and_drift(play):
    p, design = play
    ro = sl.simulate(p.game, p.strategy, p.obs, design, p.x0_mean, p.prior_cov,
                     n_rollouts=20000, seed=5, keep=())
    exact = sl.expected_cost(p.game, p.strategy, p.obs, design, p.x0_mean, p.prior_cov)
    np.testing.assert_array_less(np.abs(ro.mean_cost - exact), 4 * ro.sem_cost)


@pytest.mark.slow
def test_reference_rollouts_mean_is_the_expected_cost(play):
    p, design = play
    rng = np.random.default_rng(77)
    costs = []
    for _ in range(2000):
        x0 = rng.multivariate_normal(p.x0_mean, p.prior_cov)
        w = np.array([rng.multivariate_normal(np.zeros(p.n), W) for W in p.game.W])
        v = [np.array([rng.multivariate_normal(np.zeros(V.shape[0]), V) for V in Vi])
             for Vi in p.obs.V]
        costs.append(reference.rollout(p.game, p.strategy, p.obs, design, x0, w, v,
                                       x0_mean=p.x0_mean)[3])
    costs = np.array(costs)
    exact = sl.expected_cost(p.game, p.strategy, p.obs, design, p.x0_mean, p.prior_cov)
    sem = costs.std(axis=0, ddof=1) / np.sqrt(len(costs))
    np.testing.assert_array_less(np.abs(costs.mean(axis=0) - exact), 4 * sem)


def closed_loop_cost(game, strategy, x0):
    """The noise-free closed loop with drift, and each player's cost with the cross
    term, written out from the game's definition."""
    x, cost = np.asarray(x0, float), np.zeros(game.n_players)
    states = [x]
    for t in range(game.horizon):
        u = -strategy.Gamma[t] @ x - strategy.alpha[t]
        for i in range(game.n_players):
            cost[i] += (0.5 * x @ game.Q[i, t] @ x + x @ game.S[i, t] @ u
                        + 0.5 * u @ game.R[i, t] @ u + game.q[i, t] @ x + game.r[i, t] @ u
                        + game.c[i, t])
        x = game.A[t] @ x + game.B[t] @ u + game.d[t]
        states.append(x)
    for i in range(game.n_players):
        cost[i] += 0.5 * x @ game.Q[i, -1] @ x + game.q[i, -1] @ x + game.c[i, -1]
    return np.array(states), cost


def test_noise_free_play_is_the_closed_loop_and_the_value():
    """No process noise, x_0 = x̄ and K = 0 (the measurement noise reaches nothing):
    every agent's estimate is the state; the reference, simulate and expected_cost
    all play the closed loop, whose cost is the Nash value function at x_0."""
    game, rng = general_game(21, noise=False)
    strategy = sl.solve_feedback_nash(game)
    n, T = game.n_states, game.horizon
    obs = sl.Observations(C=[np.eye(n)] * 3, V=[np.eye(n)] * 3, groups=[[n]] * 3, horizon=T)
    x0 = rng.standard_normal(n)
    states, want = closed_loop_cost(game, strategy, x0)
    np.testing.assert_allclose(want, strategy.value(x0), rtol=1e-10)
    blind = SimpleNamespace(K=[np.zeros((T + 1, n, n))] * 3)
    v = [np.zeros((T + 1, n))] * 3
    x, _, _, cost = reference.rollout(game, strategy, obs, blind, x0, np.zeros((T, n)), v,
                                      x0_mean=x0)
    np.testing.assert_allclose(x, states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cost, want, rtol=1e-12)
    ro = sl.simulate(game, strategy, obs, blind, x0, np.zeros((n, n)), 1, 0, keep=("x",))
    np.testing.assert_allclose(ro.x[0], states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ro.cost[0], want, rtol=1e-12)
    exact = sl.expected_cost(game, strategy, obs, blind, x0, np.zeros((n, n)))
    np.testing.assert_allclose(exact, want, rtol=1e-10)


# ------------------------------------------------------------- say it once, messages


def test_a_problem_in_place_of_the_game_is_the_loose_form(play):
    p, design = play
    problem = sl.problem.Problem(p.game, p.obs, p.prior_cov, p.x0_mean)
    loose = sl.simulate(p.game, p.strategy, p.obs, design, p.x0_mean, p.prior_cov, 50, 1,
                        keep=("x_hat",))
    whole = sl.simulate(problem, p.strategy, design=design, n_rollouts=50, seed=1,
                        keep=("x_hat",))
    assert whole.x_hat is not None
    np.testing.assert_array_equal(whole.cost, loose.cost)
    np.testing.assert_array_equal(whole.x_hat, loose.x_hat)
    np.testing.assert_array_equal(
        sl.expected_cost(problem, p.strategy, design=design, per_step=True),
        sl.expected_cost(p.game, p.strategy, p.obs, design, p.x0_mean, p.prior_cov,
                         per_step=True))
    with pytest.raises(SparseLQGError, match=r"^simulate: observations given twice"):
        sl.simulate(problem, p.strategy, p.obs, design, n_rollouts=5, seed=0)
    with pytest.raises(SparseLQGError, match=r"^expected_cost: design is missing"):
        sl.expected_cost(problem, p.strategy)


def test_a_strategy_of_another_game_is_refused(play):
    p, design = play
    other, _ = general_game(12)
    foreign = sl.solve_feedback_nash(other)
    with pytest.raises(SparseLQGError, match="solved for another game"):
        check_strategy(p.game, foreign)
    with pytest.raises(SparseLQGError, match="solved for another game"):
        sl.simulate(p.game, foreign, p.obs, design, p.x0_mean, p.prior_cov, 5, 0)
    with pytest.raises(SparseLQGError, match="solved for another game"):
        sl.expected_cost(p.game, foreign, p.obs, design, p.x0_mean, p.prior_cov)
    # a strategy made by hand (no fingerprint) is accepted, and so is one whose
    # game differs only in W or c (which change its constants alone)
    check_strategy(p.game, foreign._replace(game_fingerprint=None))
    check_strategy(p.game, p.strategy._replace(Gamma=2 * p.strategy.Gamma))


def test_a_design_without_its_gains_says_how_to_keep_them(play):
    p, _ = play
    lean = sl.design_estimator(p.game, p.strategy, p.obs, p.prior_cov,
                               sl.ConstantRegularization(0.3), store=())
    with pytest.raises(SparseLQGError, match=r"store=\('K',\)"):
        sl.simulate(p.game, p.strategy, p.obs, lean, p.x0_mean, p.prior_cov, 5, 0)
