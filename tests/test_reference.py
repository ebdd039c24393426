"""The fast paths against the literal Algorithm 1 of :mod:`sparselqg.reference`.

The design: every decision of eq. reset_rule identical, gains, covariances,
traces and bounds equal to round-off, on the formation game (one sensor layout:
the compiled design loop) and on random games with general C and several
layouts (the Python loop). The play: the mean cost of seeded reference rollouts
against the exact expected cost of :func:`sparselqg.simulate`'s play, and the
noiseless play against an independent closed loop and against ``simulate``.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem, random_play, random_problem
from sparselqg import reference
from sparselqg.online import filter_step

R_TH = 0.5
#: The two designs differ by round-off only (measured: 1e-15 relative for gains
#: and covariances, 1e-13 for the bound's eigenvalues).
RTOL = 1e-8
STORE = ("K", "K_star", "Sigma_prior", "Sigma_post")


def assert_close(actual, expected):
    """Within RTOL, entries near zero judged on the scale of ``expected``."""
    expected = np.asarray(expected)
    scale = float(np.abs(expected).max(initial=0.0))
    np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=1e-2 * RTOL * scale)


def assert_same_design(ref, fast):
    for i in range(ref.n_agents):
        np.testing.assert_array_equal(ref.used[i], fast.used[i])
        np.testing.assert_array_equal(ref.lam[i], fast.lam[i])
        for name in STORE:
            assert_close(getattr(ref, name)[i], getattr(fast, name)[i])
    for name in ("trace_prior", "trace_post", "norm_post", "Sigma_stacked_prior",
                 "Sigma_stacked_post"):
        assert_close(getattr(ref, name), getattr(fast, name))
    finite = np.isfinite(fast.bound)
    np.testing.assert_array_equal(np.isfinite(ref.bound), finite)
    assert_close(ref.bound[finite], fast.bound[finite])
    np.testing.assert_array_equal(ref.guaranteed, fast.guaranteed)
    assert (ref.r_th, ref.method) == (fast.r_th, fast.method)
    assert ref.engine == "reference" != fast.engine


def both_designs(game, strategy, obs, prior, reg, engine):
    ref = reference.design(game, strategy, obs, prior, reg, r_th=R_TH)
    fast = sl.design_estimator(game, strategy, obs, prior, reg, r_th=R_TH, engine=engine,
                               store=STORE, store_stacked=True)
    return ref, fast


#: The fast paths: numba-compiled steps (the whole loop where the agents share one
#: layout, as in the formation game) and plain numpy.
ENGINES = ("compiled", "numpy")


def decisions(design):
    """Every reset decision of the T control steps."""
    return np.concatenate([u[:-1].ravel() for u in design.used])


# ----------------------------------------------------------------------------- design


@pytest.fixture(scope="module")
def formation():
    return formation_problem(12)


@pytest.mark.parametrize("reg", [sl.ConstantRegularization(50.0),
                                 sl.ControlAdaptiveRegularization(1000.0, 250.0)],
                         ids=["constant", "adaptive"])
@pytest.mark.parametrize("engine", ENGINES)
def test_formation_design_is_the_literal_algorithm(formation, reg, engine):
    sc, strategy = formation
    ref, fast = both_designs(sc.game, strategy, sc.observations, sc.prior_cov, reg, engine)
    assert_same_design(ref, fast)
    assert np.isfinite(ref.bound[:, :-1]).all()          # C^i = I: the theorem applies


#: Each agent's two sensors read its own state and the next agent's.
TARGETS = [[0, 1], [1, 2], [2, 0]]


@pytest.mark.parametrize("reg", [sl.ConstantRegularization(50.0),
                                 sl.ConstantRegularization(2.0),
                                 sl.ControlAdaptiveRegularization(2.0, 10.0,
                                                                  sensor_targets=TARGETS)],
                         ids=["constant 50", "constant 2", "adaptive"])
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("engine", ENGINES)
def test_random_design_is_the_literal_algorithm(seed, reg, engine):
    game, strategy, obs, prior = random_problem(seed)
    ref, fast = both_designs(game, strategy, obs, prior, reg, engine)
    assert_same_design(ref, fast)
    assert np.isnan(ref.bound).all() and not ref.guaranteed.any()   # general C


def test_the_reference_engine_is_the_reference(formation):
    sc, strategy = formation
    args = (sc.game, strategy, sc.observations, sc.prior_cov, sl.ConstantRegularization(50.0))
    routed = sl.design_estimator(*args, r_th=R_TH, engine="reference", propagation="dense")
    direct = reference.design(*args, r_th=R_TH)
    for i in range(direct.n_agents):
        np.testing.assert_array_equal(routed.K[i], direct.K[i])
    np.testing.assert_array_equal(routed.Sigma_stacked_post, direct.Sigma_stacked_post)


def test_the_random_designs_decide_both_ways():
    """The comparison above is of real decisions: across the cases some sensors are
    used and some zeroed out."""
    used = [decisions(reference.design(*random_problem(seed), sl.ConstantRegularization(2.0),
                                       r_th=R_TH)) for seed in range(4)]
    assert all(u.any() for u in used) and not all(u.all() for u in used)


# ----------------------------------------------------------------------------- play


def draw_noise(play, rng, count):
    """x_0, w and every agent's v of ``count`` rollouts, drawn with numpy from the
    prior, the game's W and the observations' V: one tuple per rollout."""
    game, obs = play.game, play.obs

    def normal(cov):
        return rng.multivariate_normal(np.zeros(cov.shape[0]), cov, size=count)

    x0 = play.x0_mean + normal(play.prior_cov)
    w = np.stack([normal(W) for W in game.W], axis=1)                    # (count, T, n)
    v = [np.stack([normal(V) for V in obs.V[i]], axis=1) for i in range(play.N)]
    return [(x0[k], w[k], [vi[k] for vi in v]) for k in range(count)]


def play_args(play, design):
    return play.game, play.strategy, play.obs, design


@pytest.fixture(scope="module")
def play():
    """A small game with sparse designed gains: agents with two sensors each."""
    p = random_play(seed=4, groups=([1, 2], [2, 2], [1, 1]))
    design = reference.design(p.game, p.strategy, p.obs, p.prior_cov,
                              sl.ConstantRegularization(0.5), r_th=R_TH)
    assert decisions(design).any() and not decisions(design).all()
    return p, design


def test_mean_cost_of_reference_rollouts_is_the_expected_cost(play):
    p, design = play
    rng = np.random.default_rng(2024)
    costs = np.array([reference.rollout(*play_args(p, design), *noise, x0_mean=p.x0_mean)[3]
                      for noise in draw_noise(p, rng, 3000)])
    exact = sl.expected_cost(*play_args(p, design), p.x0_mean, p.prior_cov)
    sem = costs.std(axis=0, ddof=1) / np.sqrt(costs.shape[0])
    np.testing.assert_array_less(np.abs(costs.mean(axis=0) - exact), 4 * sem)


def closed_loop(game, strategy, x0):
    """The noiseless closed loop x_{t+1} = A x − B(Γx + α)."""
    x = [np.asarray(x0, dtype=float)]
    for t in range(game.horizon):
        x.append(game.A[t] @ x[t] - game.B[t] @ (strategy.Gamma[t] @ x[t] + strategy.alpha[t]))
    return np.array(x)


def test_noiseless_rollout_is_the_closed_loop(play):
    """No noise and x_0 = x̄: every estimate is the state, whatever the gains."""
    p, design = play
    w = np.zeros((p.T, p.n))
    v = [np.zeros((p.T + 1, C.shape[1])) for C in p.obs.C]
    x, x_hat, u, _ = reference.rollout(*play_args(p, design), p.x0_mean, w, v,
                                       x0_mean=p.x0_mean)
    want = closed_loop(p.game, p.strategy, p.x0_mean)
    np.testing.assert_allclose(x, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(x_hat, np.repeat(want[:, None], p.N, axis=1), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(u, -np.einsum("tab,tb->ta", p.strategy.Gamma, want[:-1])
                               - p.strategy.alpha, rtol=1e-12, atol=1e-12)


def test_rollout_without_noise_is_what_simulate_plays(play):
    """No process noise, a known x_0 and K = 0 (the measurement noise then reaches
    nothing): ``simulate`` is deterministic, and the reference plays the same game."""
    p, _ = play
    game = p.game
    quiet = sl.LQGame(game.A, game.B, list(game.Q), list(game.q), list(game.R), list(game.r),
                      W=np.zeros_like(game.W), state_dims=list(game.state_dims),
                      control_dims=list(game.control_dims), c=list(game.c))
    strategy = sl.solve_feedback_nash(quiet)
    blind = SimpleNamespace(K=[np.zeros((p.T + 1, p.n, C.shape[1])) for C in p.obs.C])
    ro = sl.simulate(quiet, strategy, p.obs, blind, p.x0_mean, np.zeros((p.n, p.n)),
                     n_rollouts=1, seed=0, keep=("x", "x_hat", "u"))
    v = [np.random.default_rng(1).standard_normal((p.T + 1, C.shape[1])) for C in p.obs.C]
    x, x_hat, u, cost = reference.rollout(quiet, strategy, p.obs, blind, p.x0_mean,
                                          np.zeros((p.T, p.n)), v, x0_mean=p.x0_mean)
    for got, want in ((x, ro.x[0]), (x_hat, ro.x_hat[0]), (u, ro.u[0]), (cost, ro.cost[0])):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cost, strategy.value(p.x0_mean), rtol=1e-10)


def test_rollout_with_cross_weights_and_drift_is_what_simulate_plays(play):
    """The same game with S^i and a drift d_t: both rollouts move the state by
    A x + B u + d, every agent predicts A x̂ + B û + d, and the realised cost has
    the cross term x^T S u; with no noise and K = 0 it is the Nash value."""
    p, _ = play
    game, rng = p.game, np.random.default_rng(8)
    general = sl.LQGame(game.A, game.B, list(game.Q), list(game.q), list(game.R),
                        list(game.r), state_dims=list(game.state_dims),
                        control_dims=list(game.control_dims), c=list(game.c),
                        S=[0.2 * rng.standard_normal((p.T, p.n, p.m)) for _ in range(p.N)],
                        drift=rng.standard_normal((p.T, p.n)))
    strategy = sl.solve_feedback_nash(general)
    blind = SimpleNamespace(K=[np.zeros((p.T + 1, p.n, C.shape[1])) for C in p.obs.C])
    ro = sl.simulate(general, strategy, p.obs, blind, p.x0_mean, np.zeros((p.n, p.n)),
                     n_rollouts=1, seed=0, keep=("x", "x_hat", "u"))
    v = [rng.standard_normal((p.T + 1, C.shape[1])) for C in p.obs.C]
    x, x_hat, u, cost = reference.rollout(general, strategy, p.obs, blind, p.x0_mean,
                                          np.zeros((p.T, p.n)), v, x0_mean=p.x0_mean)
    for got, want in ((x, ro.x[0]), (x_hat, ro.x_hat[0]), (u, ro.u[0]), (cost, ro.cost[0])):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(x[1:], np.einsum("tab,tb->ta", general.A, x[:-1])
                               + np.einsum("tab,tb->ta", general.B, u) + general.d,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cost, strategy.value(p.x0_mean), rtol=1e-10)


def test_every_agents_step_of_the_rollout_is_the_online_filter_step(play, monkeypatch):
    """The literal rollout steps every agent with online.filter_step, the one rule of
    eqs. post_x_update, estimated_control and prior_x_update: at every step, once
    per agent, with that agent's gain of the step."""
    p, design = play
    gains = []

    def recorded(model, t, prior, y, gain, columns, horizon):
        gains.append((t, gain))
        return filter_step(model, t, prior, y, gain, columns, horizon)

    monkeypatch.setattr(reference, "filter_step", recorded)
    w = np.zeros((p.T, p.n))
    v = [np.zeros((p.T + 1, C.shape[1])) for C in p.obs.C]
    reference.rollout(*play_args(p, design), p.x0_mean, w, v, x0_mean=p.x0_mean)
    assert [t for t, _ in gains] == [t for t in range(p.T + 1) for _ in range(p.N)]
    for k, (t, gain) in enumerate(gains):
        np.testing.assert_array_equal(gain, design.K[k % p.N][t])
