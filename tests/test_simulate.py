"""Tests of the Monte Carlo game play and the exact expected cost.

The reference values are computed here, independently of the module: the
stacked error covariance literally from the paper's equations (prior_cov_update
with (1 1ᵀ)⊗W, convention 1, and the common initial prior, convention 2), each agent's
estimate from its own measurements alone, and the expected cost of perfect
sensors from the Nash value functions.
"""

from __future__ import annotations

import importlib
import time
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import random_play
from sparselqg.errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    SparseLQGError,
)
from sparselqg.game import LQGame
from sparselqg.nash import solve_feedback_nash
from sparselqg.observation import Observations
from sparselqg.online import LinearModel, filter_step
from sparselqg.simulate import KEEPABLE, STREAM_BLOCK, Rollouts, expected_cost, simulate, streams
from sparselqg.simulate.moments import joint_moments
from sparselqg.simulate.play import validate_play
from sparselqg.simulate.step_maps import step_maps

# ------------------------------------------------------------------------------ helpers


def closed_loop_blocks(game, strategy, t):
    """The paper's 𝒜_t + ℬ_t (eq. augmented_system_matrices)."""
    n, N = game.n_states, game.n_players
    A, B, G = game.A[t], game.B[t], strategy.Gamma[t]
    M = np.zeros((N * n, N * n))
    for i in range(N):
        M[i * n:(i + 1) * n, i * n:(i + 1) * n] = A - B @ G
        for j, cj in enumerate(game.control_slices):
            M[i * n:(i + 1) * n, j * n:(j + 1) * n] += B[:, cj] @ G[cj]
    return M


def stacked_covariances(prob, K=None, wrong_noise=False):
    """Stacked posterior covariances (T+1, nN, nN) by the paper's recursion.

    With ``K=None`` each agent takes the gain minimising its own posterior
    covariance, :math:`K = Σ^{i-} C^T (C Σ^{i-} C^T + V)^{-1}`, which makes a
    design. ``wrong_noise`` uses blockdiag(W) instead of (1 1ᵀ)⊗W.
    """
    game, obs, n, N, T = prob.game, prob.obs, prob.n, prob.N, prob.T
    ones = np.ones((N, N))
    S = np.kron(ones, prob.prior_cov)                                  # convention 2
    gains = [np.empty((T + 1, n, obs.C[i].shape[1])) for i in range(N)] if K is None else K
    posts = np.empty((T + 1, N * n, N * n))
    for t in range(T + 1):
        if t > 0:
            M = closed_loop_blocks(game, prob.strategy, t - 1)
            noise = (np.kron(np.eye(N), game.W[t - 1]) if wrong_noise
                     else np.kron(ones, game.W[t - 1]))                # convention 1
            S = M @ S @ M.T + noise                                     # prior_cov_update
        if K is None:
            for i in range(N):
                Si = S[i * n:(i + 1) * n, i * n:(i + 1) * n]
                C, V = obs.C[i][t], obs.V[i][t]
                gains[i][t] = np.linalg.solve(C @ Si @ C.T + V, C @ Si).T
        I_KC = np.zeros((N * n, N * n))
        KVK = np.zeros((N * n, N * n))
        for i in range(N):
            zi = slice(i * n, (i + 1) * n)
            I_KC[zi, zi] = np.eye(n) - gains[i][t] @ obs.C[i][t]
            KVK[zi, zi] = gains[i][t] @ obs.V[i][t] @ gains[i][t].T
        S = I_KC @ S @ I_KC.T + KVK                                     # post_cov_update
        posts[t] = S
    return posts, SimpleNamespace(K=gains)


def play_args(prob, design):
    return (prob.game, prob.strategy, prob.obs, design, prob.x0_mean, prob.prior_cov)


@pytest.fixture(scope="module")
def prob():
    return random_play()


@pytest.fixture(scope="module")
def design(prob):
    return stacked_covariances(prob)[1]


# ------------------------------------------------------------------- statistics of play


@pytest.mark.parametrize("kwargs", [{}, {"W_rank": 2, "state_dims": (3, 2), "control_dims": (2, 1),
                                        "p": (2, 3)}])
def test_mean_cost_matches_expected_cost(kwargs):
    prob = random_play(seed=1, **kwargs)
    design = stacked_covariances(prob)[1]
    exact = expected_cost(*play_args(prob, design))
    ro = simulate(*play_args(prob, design), n_rollouts=20000, seed=3, keep=())
    assert ro.x is None and ro.cost.shape == (20000, prob.N)
    np.testing.assert_array_less(np.abs(ro.mean_cost - exact), 4 * ro.sem_cost)
    per_step = expected_cost(*play_args(prob, design), per_step=True)
    assert per_step.shape == (prob.N, prob.T + 1)
    np.testing.assert_allclose(per_step.sum(axis=1), exact, rtol=1e-12)


@pytest.mark.parametrize("kwargs", [{}, {"W_rank": 2, "state_dims": (3, 2), "control_dims": (2, 1),
                                        "p": (2, 3)}])
def test_structured_expected_cost_is_the_dense_one(kwargs):
    """The block formulas of a swarm's exact cost against the dense moments, per step
    and player, and "auto" dense at these sizes (the paper's numbers unchanged)."""
    prob = random_play(seed=2, **kwargs)
    design = stacked_covariances(prob)[1]
    dense = expected_cost(*play_args(prob, design), per_step=True, propagation="dense")
    structured = expected_cost(*play_args(prob, design), per_step=True,
                               propagation="structured")
    np.testing.assert_allclose(structured, dense, rtol=1e-10, atol=1e-10 * np.abs(dense).max())
    np.testing.assert_array_equal(expected_cost(*play_args(prob, design), per_step=True), dense)
    with pytest.raises(SparseLQGError, match="propagation must be one of"):
        expected_cost(*play_args(prob, design), propagation="sparse")


def _violations(emp, ref, n_rollouts):
    """Entries where |Ŝ - S| exceeds 5 standard deviations of a zero-mean sample
    covariance of Gaussians, sqrt((S_aa S_bb + S_ab²) / R)."""
    d = np.diag(ref)
    sd = np.sqrt((np.outer(d, d) + ref**2) / n_rollouts)
    return np.abs(emp - ref) > 5 * sd + 1e-12


def test_error_covariance_matches_paper_recursion(prob, design):
    R = 40000
    ro = simulate(*play_args(prob, design), n_rollouts=R, seed=7, keep=("x", "x_hat"))
    right, _ = stacked_covariances(prob, K=design.K)
    wrong, _ = stacked_covariances(prob, K=design.K, wrong_noise=True)
    errors = (ro.x[:, :, None, :] - ro.x_hat).reshape(R, prob.T + 1, prob.N * prob.n)
    np.testing.assert_allclose(errors.mean(axis=0), 0.0,
                               atol=5 * np.sqrt(np.max(np.diagonal(right, axis1=1, axis2=2))
                                                / R))
    wrong_violations = 0
    for t in (0, 1, 2, 5, prob.T):
        emp = errors[:, t].T @ errors[:, t] / R        # the errors' mean is zero
        assert not _violations(emp, right[t], R).any(), f"t={t}"
        wrong_violations += _violations(emp, wrong[t], R).sum()
    assert wrong_violations > 0, "blockdiag(W) stacking is not detectably wrong"


def test_joint_moments_error_block_is_paper_recursion(prob, design):
    right, _ = stacked_covariances(prob, K=design.K)
    play = validate_play(*play_args(prob, design))
    n = prob.n
    for t, (_, cov) in enumerate(joint_moments(play)):
        np.testing.assert_allclose(cov[n:, n:], right[t], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("eps", [1e-2, 1e-6])
def test_expected_cost_with_perfect_sensors_is_exact(eps):
    """C = K = I, V = εI: the errors are e^i_t = -v^i_t, independent of x_t, so the
    certainty-equivalence expansion of the Nash value is exact:
    J^i = V^i_0(x̄) + ½tr(P^i_0 Σ_0) + Σ_t ½ ε tr((R^i_t + BᵀP^i_{t+1}B) Σ_j E^jΓΓᵀE^j)."""
    prob = random_play(seed=2)
    n, N, T, game, strategy = prob.n, prob.N, prob.T, prob.game, prob.strategy
    obs = Observations(C=[np.eye(n)] * N, V=[eps * np.eye(n)] * N, groups=[[n]] * N,
                       horizon=T)
    design = SimpleNamespace(K=[np.broadcast_to(np.eye(n), (T + 1, n, n))] * N)
    want = strategy.value(prob.x0_mean) + 0.5 * np.einsum("iab,ba->i", strategy.P[:, 0],
                                                          prob.prior_cov)
    for t in range(T):
        G, B = strategy.Gamma[t], game.B[t]
        cov_du = np.zeros((prob.m, prob.m))          # Cov(Σ_j E^jΓ e^j), e^j independent
        for cj in game.control_slices:
            cov_du[cj, cj] = eps * G[cj] @ G[cj].T
        H = game.R[:, t] + np.einsum("ab,ibc,cd->iad", B.T, strategy.P[:, t + 1], B)
        want += 0.5 * np.einsum("iab,ba->i", H, cov_du)
    got = expected_cost(game, strategy, obs, design, prob.x0_mean, prob.prior_cov)
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)
    full_information = strategy.value(prob.x0_mean) + 0.5 * np.einsum(
        "iab,ba->i", strategy.P[:, 0], prob.prior_cov)
    assert np.all(np.abs(got - full_information) <= 1e3 * eps * (1 + np.abs(full_information)))


# ------------------------------------------------------------------ information pattern


def test_estimates_depend_on_own_measurements_only(prob, design):
    """Agent i's estimate, rebuilt from y^i alone by eqs. post_x_update and
    prior_x_update, equals what the simulator returns."""
    ro = simulate(*play_args(prob, design), n_rollouts=50, seed=11, keep=KEEPABLE)
    game, st = prob.game, prob.strategy
    for i in range(prob.N):
        C, K, y = prob.obs.C[i], design.K[i], ro.y[i]
        prior = np.broadcast_to(prob.x0_mean, (50, prob.n))
        for t in range(prob.T + 1):
            post = prior + (y[:, t] - prior @ C[t].T) @ K[t].T
            np.testing.assert_allclose(ro.x_hat[:, t, i], post, rtol=1e-10, atol=1e-10)
            if t < prob.T:
                u_hat = -post @ st.Gamma[t].T - st.alpha[t]
                prior = post @ game.A[t].T + u_hat @ game.B[t].T


def test_trajectories_follow_the_game(prob, design):
    """Player j applies its own block of û^j (eq. actual_control); the state
    residual x_{t+1} - A x - B u is the common w with covariance W; y^i - C^i x has
    covariance V^i."""
    R = 20000
    ro = simulate(*play_args(prob, design), n_rollouts=R, seed=5, keep=KEEPABLE)
    game, st = prob.game, prob.strategy
    for t in range(prob.T):
        for j, cj in enumerate(game.control_slices):
            u_j = -ro.x_hat[:, t, j] @ st.Gamma[t][cj].T - st.alpha[t][cj]
            np.testing.assert_allclose(ro.u[:, t, cj], u_j, rtol=1e-10, atol=1e-10)
    t = 3
    w = ro.x[:, t + 1] - ro.x[:, t] @ game.A[t].T - ro.u[:, t] @ game.B[t].T
    assert not _violations(w.T @ w / R, game.W[t], R).any()
    for i in range(prob.N):
        v = ro.y[i][:, t] - ro.x[:, t] @ prob.obs.C[i][t].T
        assert not _violations(v.T @ v / R, prob.obs.V[i][t], R).any()
    x0 = ro.x[:, 0] - prob.x0_mean
    assert not _violations(x0.T @ x0 / R, prob.prior_cov, R).any()


# ---------------------------------------------------------------------- reproducibility


def test_same_seed_same_numbers_different_seed_different(prob, design):
    a = simulate(*play_args(prob, design), n_rollouts=30, seed=4, keep=KEEPABLE)
    b = simulate(*play_args(prob, design), n_rollouts=30, seed=4, keep=KEEPABLE)
    c = simulate(*play_args(prob, design), n_rollouts=30, seed=5)
    for field in ("x", "x_hat", "u", "cost"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.allclose(a.cost, c.cost)
    g1 = simulate(*play_args(prob, design), n_rollouts=30, seed=np.random.default_rng(9),
                  keep=("x",))
    g2 = simulate(*play_args(prob, design), n_rollouts=30, seed=np.random.default_rng(9),
                  keep=("x",))
    np.testing.assert_array_equal(g1.x, g2.x)


def test_chunking_and_keep_do_not_change_the_numbers(prob, design):
    n_rollouts = 2 * STREAM_BLOCK + 100
    whole = simulate(*play_args(prob, design), n_rollouts=n_rollouts, seed=8, keep=KEEPABLE)
    chunked = simulate(*play_args(prob, design), n_rollouts=n_rollouts, seed=8,
                       chunk_size=STREAM_BLOCK, keep=KEEPABLE)
    lean = simulate(*play_args(prob, design), n_rollouts=n_rollouts, seed=8, chunk_size=1)
    for field in ("x", "x_hat", "u"):
        np.testing.assert_allclose(getattr(chunked, field), getattr(whole, field),
                                   rtol=1e-13, atol=1e-13)
    for i in range(prob.N):
        np.testing.assert_allclose(chunked.y[i], whole.y[i], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(chunked.cost, whole.cost, rtol=1e-13)
    np.testing.assert_allclose(lean.cost, whole.cost, rtol=1e-13)
    assert lean.x is None and lean.x_hat is None and lean.u is None and lean.y is None
    assert lean.kept() == () and whole.kept() == KEEPABLE       # the default keeps costs only
    # A full stream block does not depend on how many rollouts follow it.
    first = simulate(*play_args(prob, design), n_rollouts=STREAM_BLOCK, seed=8, keep=("x",))
    np.testing.assert_array_equal(first.x, whole.x[:STREAM_BLOCK])
    assert isinstance(whole, Rollouts)
    assert whole.x.shape == (n_rollouts, prob.T + 1, prob.n)
    assert whole.x_hat.shape == (n_rollouts, prob.T + 1, prob.N, prob.n)
    assert whole.u.shape == (n_rollouts, prob.T, prob.m)
    assert [y.shape for y in whole.y] == [(n_rollouts, prob.T + 1, C.shape[1])
                                          for C in prob.obs.C]


def test_chunks_in_threads_are_the_numbers_of_one_thread(prob, design, monkeypatch):
    """The chunks played in two threads give the bits of playing them one after
    another, every kept trajectory included."""
    n_rollouts = 3 * STREAM_BLOCK + 5
    results = []
    for count in ("1", "2"):
        monkeypatch.setenv("SPARSELQG_NUM_THREADS", count)
        results.append(simulate(*play_args(prob, design), n_rollouts=n_rollouts, seed=3,
                                chunk_size=STREAM_BLOCK, keep=KEEPABLE))
    one, two = results
    for field in ("cost", "x", "x_hat", "u"):
        assert getattr(one, field).tobytes() == getattr(two, field).tobytes(), field
    for i in range(prob.N):
        assert one.y[i].tobytes() == two.y[i].tobytes()


@pytest.mark.parametrize("steps, size", [(1, 2**22), (3, 2**22), (8, 1)])
def test_draws_in_groups_of_steps_are_the_numbers_of_one_step_at_a_time(
        prob, design, monkeypatch, steps, size):
    """The normals drawn a group of steps at a time (the last group short, or one
    step where a group would be too large) are those drawn step by step: the
    same bits, over chunks of one stream and of two."""
    streams_module = importlib.import_module("sparselqg.simulate.streams")
    results = []
    for group in ((1, 2**22), (steps, size)):
        monkeypatch.setattr(streams_module, "STEPS_PER_DRAW", group[0])
        monkeypatch.setattr(streams_module, "DRAW_BYTES", group[1])
        results.append([simulate(*play_args(prob, design), n_rollouts=STREAM_BLOCK + 7,
                                 seed=5, chunk_size=chunk, keep=("x",))
                        for chunk in (STREAM_BLOCK, 2 * STREAM_BLOCK)])
    for one, grouped in zip(*results, strict=True):
        assert grouped.x.tobytes() == one.x.tobytes()
        assert grouped.cost.tobytes() == one.cost.tobytes()


def test_chunks_in_threads_raise_the_first_failing_chunks_error(prob, design, monkeypatch):
    """Where several chunks fail, the error is that of the first, as when they are
    played in order, even where a later one fails first; no chunk after a failed
    one is begun."""
    montecarlo = importlib.import_module("sparselqg.simulate.montecarlo")
    monkeypatch.setenv("SPARSELQG_NUM_THREADS", "2")
    played = []

    def failing(play_, maps, root, start, stop, *rest):
        played.append(start)
        if start == 0:
            time.sleep(0.3)                       # the second chunk fails first
        raise NotFiniteError(f"chunk from {start}")

    monkeypatch.setattr(montecarlo, "_play_chunk", failing)
    with pytest.raises(NotFiniteError, match="^chunk from 0$"):
        simulate(*play_args(prob, design), n_rollouts=5 * STREAM_BLOCK, seed=3,
                 chunk_size=STREAM_BLOCK)
    assert sorted(played) == [0, STREAM_BLOCK]


def test_summary_statistics(prob, design):
    ro = simulate(*play_args(prob, design), n_rollouts=40, seed=1, keep=())
    np.testing.assert_allclose(ro.mean_cost, ro.cost.mean(axis=0))
    np.testing.assert_allclose(ro.std_cost, ro.cost.std(axis=0, ddof=1))
    np.testing.assert_allclose(ro.sem_cost, ro.std_cost / np.sqrt(40))
    one = simulate(*play_args(prob, design), n_rollouts=1, seed=1, keep=())
    # one rollout has no spread to estimate: undefined, not 0
    assert np.isnan(one.std_cost).all() and np.isnan(one.sem_cost).all()


def test_deterministic_play_without_noise(prob, design):
    """With no process noise, a known x_0 and K = 0, every agent's estimate stays
    equal to the true state (all start at x̄, eq. prior_x_update copies eq. x_update),
    so every rollout costs the noise-free Nash value."""
    K0 = SimpleNamespace(K=[np.zeros_like(K) for K in design.K])
    game = prob.game
    quiet = LQGame(game.A, game.B, list(game.Q), list(game.q), list(game.R), list(game.r),
                   W=np.zeros_like(game.W), state_dims=list(game.state_dims),
                   control_dims=list(game.control_dims), c=list(game.c))
    strategy = solve_feedback_nash(quiet)
    ro = simulate(quiet, strategy, prob.obs, K0, prob.x0_mean, np.zeros((prob.n,) * 2),
                  n_rollouts=5, seed=0)
    np.testing.assert_allclose(ro.cost, np.broadcast_to(ro.cost[0], ro.cost.shape), rtol=1e-12)
    np.testing.assert_allclose(ro.cost[0], strategy.value(prob.x0_mean), rtol=1e-10)
    np.testing.assert_allclose(
        expected_cost(quiet, strategy, prob.obs, K0, prob.x0_mean, np.zeros((prob.n,) * 2)),
        ro.cost[0], rtol=1e-10)


# ----------------------------------------------------------------------------- validation


def _bad_inputs(prob, design):
    n, T = prob.n, prob.T
    K = list(design.K)
    K_short = K.copy()
    K_short[1] = K[1][:, :, :-1]
    K_nan = [k.copy() for k in K]
    K_nan[2][4, 0, 0] = np.nan
    indefinite = np.diag([1.0] * (n - 1) + [-0.5])
    return [
        ({"design": SimpleNamespace(K=K_short)}, DimensionError, r"design\.K\[1\].*agent 1"),
        ({"design": SimpleNamespace(K=K_nan)}, NotFiniteError, r"design\.K\[2\].*t=4"),
        ({"design": SimpleNamespace(K=K[:2])}, DimensionError, r"design\.K"),
        ({"design": object()}, SparseLQGError, r"attribute K"),
        ({"design": SimpleNamespace(K=None)}, SparseLQGError,
         r"made without its gains K.*store=\('K',\)"),
        ({"design": None}, SparseLQGError, r"design is missing"),
        ({"observations": None}, SparseLQGError, r"observations .* is missing"),
        ({"strategy": solve_feedback_nash(random_play(seed=9).game)}, SparseLQGError,
         r"solved for another game"),
        ({"x0_mean": np.zeros(n + 1)}, DimensionError, r"x0_mean"),
        ({"prior_cov": np.eye(n - 1)}, DimensionError, r"prior_cov"),
        ({"prior_cov": indefinite}, NotPositiveDefiniteError, r"prior_cov"),
        ({"n_rollouts": 0}, SparseLQGError, r"n_rollouts"),
        ({"n_rollouts": 2.5}, SparseLQGError, r"n_rollouts"),
        ({"seed": -1}, SparseLQGError, r"seed"),
        ({"seed": "abc"}, SparseLQGError, r"seed"),
        ({"chunk_size": 0}, SparseLQGError, r"chunk_size"),
        ({"keep": ("x", "z")}, SparseLQGError, r"keep"),
        ({"observations": Observations(C=[np.eye(n)] * 3, V=[np.eye(n)] * 3,
                                       groups=[[n]] * 3, horizon=T + 1)},
         DimensionError, r"observations"),
    ]


def test_validation_errors(prob, design):
    base = dict(game=prob.game, strategy=prob.strategy, observations=prob.obs, design=design,
                x0_mean=prob.x0_mean, prior_cov=prob.prior_cov, n_rollouts=3, seed=0)
    for change, error, message in _bad_inputs(prob, design):
        with pytest.raises(error, match=message):
            simulate(**{**base, **change})
        if not {"n_rollouts", "seed", "chunk_size", "keep"} & set(change):
            with pytest.raises(error, match=message):
                expected_cost(**{k: v for k, v in {**base, **change}.items()
                                 if k not in ("n_rollouts", "seed")})


def test_a_problem_in_place_of_the_game(prob, design):
    """simulate(problem, strategy, design=..., n_rollouts=..., seed=...) is the loose
    form, to the bit; the loose form's arguments by position keep working."""
    from sparselqg.problem import Problem

    problem = Problem(prob.game, prob.obs, prob.prior_cov, prob.x0_mean)
    loose = simulate(*play_args(prob, design), 40, 2, keep=KEEPABLE)
    whole = simulate(problem, prob.strategy, design=design, n_rollouts=40, seed=2,
                     keep=KEEPABLE)
    for got, want in zip(whole, loose, strict=True):
        if isinstance(want, list):
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
        else:
            np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(expected_cost(problem, prob.strategy, design=design),
                                  expected_cost(*play_args(prob, design)))
    with pytest.raises(SparseLQGError, match=r"^simulate: prior_cov, x0_mean given twice"):
        simulate(problem, prob.strategy, design=design, x0_mean=prob.x0_mean,
                 prior_cov=prob.prior_cov, n_rollouts=4, seed=0)


# --------------------------------------------- the agents' filter step and the streams


def drifting_play(prob):
    """``prob``'s game with cross weights S^i and a drift d_t, its strategy, and gains."""
    game, rng = prob.game, np.random.default_rng(31)
    general = LQGame(game.A, game.B, list(game.Q), list(game.q), list(game.R), list(game.r),
                     W=game.W, state_dims=list(game.state_dims),
                     control_dims=list(game.control_dims), c=list(game.c),
                     S=[0.2 * rng.standard_normal((prob.T, prob.n, prob.m))
                        for _ in range(prob.N)],
                     drift=rng.standard_normal((prob.T, prob.n)))
    strategy = solve_feedback_nash(general)
    gains = SimpleNamespace(K=[0.3 * rng.standard_normal((prob.T + 1, prob.n, C.shape[1]))
                               for C in prob.obs.C])
    return general, strategy, gains


def test_step_maps_are_the_twin_of_the_agents_filter_step(prob):
    """simulate's folded matrices of a step (step_maps) are the online estimator's
    one rule (online.filter_step, eqs. post_x_update, estimated_control and
    prior_x_update) for a batch: from the same previous posteriors, state and
    measurement noise, every agent's posterior and control agree to 1e-12
    relative, at t = 0 (the common prior mean, convention 2) and after, with a drift."""
    game, strategy, gains = drifting_play(prob)
    play = validate_play(game, strategy, prob.obs, gains, prob.x0_mean, prob.prior_cov)
    maps = step_maps(play)
    agents = [LinearModel(game, strategy, prob.obs, i) for i in range(play.N)]
    rng, rows, n = np.random.default_rng(12), 6, play.n
    for t in range(play.T + 1):
        previous = rng.standard_normal((play.N, rows, n))
        if t == 0:
            previous[:] = play.x0_mean
        x, xi_v = rng.standard_normal((rows, n)), rng.standard_normal((rows, maps.n_v))
        folded = np.concatenate([previous, np.ones((play.N, rows, 1))], axis=2)
        folded = folded @ maps.estimate[t] + x @ maps.measure_gain[t]
        for i, (agent, vs) in enumerate(zip(agents, maps.v_slices, strict=True)):
            folded[i] += xi_v[:, vs] @ maps.noise_gain[i][t]
            prior = (previous[i] if t == 0 else
                     agent.predict(t - 1, previous[i], agent.control(t - 1, previous[i])))
            y = x @ prob.obs.C[i][t].T + xi_v[:, vs] @ np.linalg.cholesky(prob.obs.V[i][t]).T
            x_hat, u_hat, _ = filter_step(agent, t, prior, y, gains.K[i][t],
                                          np.arange(y.shape[1]), play.T)
            scale = np.abs(x_hat).max()
            np.testing.assert_allclose(folded[i, :, :n], x_hat, rtol=1e-12, atol=1e-12 * scale)
            if t < play.T:
                np.testing.assert_allclose(folded[i] @ maps.control[t], u_hat, rtol=1e-12,
                                           atol=1e-12 * np.abs(u_hat).max())


def test_the_nonlinear_closed_loop_draws_from_the_public_streams():
    """The nonlinear Monte Carlo draws simulate's numbers through the streams
    module's public names (the same objects), and takes no private name from
    the simulate package."""
    import ast
    from pathlib import Path

    closed_loop = importlib.import_module("sparselqg.nonlinear.closed_loop")
    for name in ("STREAM_BLOCK", "block_streams", "draw_normals", "noise_steps",
                 "psd_root", "root_entropy"):
        assert getattr(closed_loop, name) is getattr(streams, name)
    tree = ast.parse(Path(closed_loop.__file__).read_text(encoding="utf-8"))
    taken = [(node.module, alias.name) for node in ast.walk(tree)
             if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("simulate")
             for alias in node.names]
    assert taken and not [name for _, name in taken if name.startswith("_")], taken


def test_a_stream_block_draws_what_its_seed_sequence_child_draws():
    """Rollouts of block b draw from the b-th child of SeedSequence(seed): a draw
    split over two streams' row blocks is each child's own numbers."""
    generators = streams.block_streams(7, range(2, 4))
    out = streams.draw_normals(generators, [3, 2], np.empty((5, 4)))
    for b, rows in ((2, slice(0, 3)), (3, slice(3, 5))):
        child = np.random.Generator(np.random.PCG64(np.random.SeedSequence(7, spawn_key=(b,))))
        assert out[rows].tobytes() == child.standard_normal((rows.stop - rows.start, 4)).tobytes()


# ----------------------------------------------------------------- the package's design

def _design_importable() -> bool:
    try:
        import sparselqg.design  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _design_importable(), reason="sparselqg.design is not importable yet")
@pytest.mark.slow
def test_against_design_estimator():
    from sparselqg.design import design_estimator
    from sparselqg.regularization import ConstantRegularization

    prob = random_play(seed=4, groups=([1, 2], [2, 2], [1, 1]))
    design = design_estimator(prob.game, prob.strategy, prob.obs, prob.prior_cov,
                              ConstantRegularization(0.5), r_th=0.5, solver="native",
                              store_stacked=True)
    right, _ = stacked_covariances(prob, K=design.K)
    np.testing.assert_allclose(design.Sigma_stacked_post, right, rtol=1e-8, atol=1e-10)
    n = prob.n
    for i in range(prob.N):
        np.testing.assert_allclose(design.Sigma_post[i], right[:, i * n:(i + 1) * n,
                                                               i * n:(i + 1) * n],
                                   rtol=1e-8, atol=1e-10)
    R = 20000
    ro = simulate(*play_args(prob, design), n_rollouts=R, seed=13, keep=("x", "x_hat"))
    exact = expected_cost(*play_args(prob, design))
    np.testing.assert_array_less(np.abs(ro.mean_cost - exact), 4 * ro.sem_cost)
    for i in range(prob.N):
        e = ro.x[:, -1] - ro.x_hat[:, -1, i]
        assert not _violations(e.T @ e / R, design.Sigma_post[i][-1], R).any()


# ----------------------------------------------------------------------------- display


def test_a_short_repr_and_a_table_of_the_costs(prob, design):
    """R, N, what is kept and each player's mean cost ± its standard error, in one
    line however many rollouts; the notebook's table has mean, std and sem."""
    ro = simulate(*play_args(prob, design), n_rollouts=3000, seed=2, keep=("x", "u"))
    text = repr(ro)
    assert "\n" not in text and len(text) < 200
    assert text.startswith(f"Rollouts(R=3000, N={prob.N}, kept: x, u; mean cost ± sem [")
    for mean, sem in zip(ro.mean_cost, ro.sem_cost, strict=True):
        assert f"{mean:.6g} ± {sem:.3g}" in text
    html = ro._repr_html_()
    assert "<th>mean cost</th><th>std</th><th>sem</th>" in html
    for i in range(prob.N):
        assert (f"<tr><td>{i}</td><td>{ro.mean_cost[i]:.6g}</td><td>{ro.std_cost[i]:.4g}"
                f"</td><td>{ro.sem_cost[i]:.4g}</td></tr>") in html
    lean = simulate(*play_args(prob, design), n_rollouts=1, seed=2)
    assert "kept: costs only" in repr(lean) and "±" not in repr(lean)


def test_the_repr_of_many_players_stays_short():
    cost = np.arange(40.0).reshape(2, 20)
    text = repr(Rollouts(cost=cost))
    assert len(text) < 200 and text.endswith("… (14 more)])")
    assert "10 ± 10" in text and "15 ± 10" in text and "16 ±" not in text
