"""Tests sparselqg.nonlinear.closed_loop and the nonlinear online estimator against
independent references: a linear game with linear sensors written in nonlinear form
against sparselqg.simulate (same seed, to 1e-10); one agent at λ = 0 re-linearising
online against filterpy's ExtendedKalmanFilter (to 1e-10); one linear agent
re-linearising online against the offline design (its group lasso and covariances);
the consistency check inside its χ² band at low noise and outside at high noise."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

pytest.importorskip("jax")

import jax.numpy as jnp  # noqa: E402

import sparselqg as sl  # noqa: E402
from sparselqg._checks import offsets  # noqa: E402
from sparselqg.errors import NotFiniteError, SparseLQGError  # noqa: E402
from sparselqg.nonlinear import (  # noqa: E402
    NonlinearGame,
    NonlinearObservations,
    Sensor,
    design_about_nominal,
    discretize,
    gps,
    linear,
    odometry,
    range_bearing,
    solve_ilq_game,
    wrap_angle,
)
from sparselqg.nonlinear.closed_loop import ENGINES, consistency, monte_carlo  # noqa: E402
from sparselqg.online import AgentEstimator  # noqa: E402

# ----------------------------------------------------------------------------- a linear game


def linear_problem(seed=3, T=15):
    """A 2-player linear game with linear terms, constants and a drift, as an LQGame with
    Observations and as a NonlinearGame with linear Sensors."""
    rng = np.random.default_rng(seed)
    n, m = 4, 2
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    d = 0.05 * rng.standard_normal(n)
    Q, R, q, r, c = [], [], [], [], []
    for _ in range(2):
        M, Rm = rng.standard_normal((n, n)), rng.standard_normal((m, m))
        Q.append(M @ M.T + np.eye(n))
        R.append(Rm @ Rm.T + np.eye(m))
        q.append(rng.standard_normal(n))
        r.append(0.3 * rng.standard_normal(m))
        c.append(rng.uniform(1, 2))
    W = 0.05 * np.eye(n) + 0.01
    dims = dict(state_dims=[2, 2], control_dims=[1, 1])
    lq = sl.LQGame(A, B, Q, q, R, r, W=W, horizon=T, c=[np.full(T + 1, ci) for ci in c],
                   drift=d, **dims)
    game = NonlinearGame(
        lambda x, u, t: A @ x + B @ u + d,
        [lambda x, u, t, i=i: 0.5 * (x @ Q[i] @ x + u @ R[i] @ u) + q[i] @ x + r[i] @ u + c[i]
         for i in range(2)],
        [lambda x, t, i=i: 0.5 * x @ Q[i] @ x + q[i] @ x + c[i] for i in range(2)],
        horizon=T, W=W, **dims)
    C = [[rng.standard_normal((2, n)), rng.standard_normal((1, n))],
         [rng.standard_normal((2, n)), np.eye(n)[:2]]]
    V = [[np.diag([0.3, 0.2]), [[0.1]]], [np.diag([0.5, 0.4]), 0.2 * np.eye(2)]]
    sensing = NonlinearObservations([[linear(ck, vk, f"s{k}") for k, (ck, vk) in
                                      enumerate(zip(C[i], V[i], strict=True))] for i in range(2)])
    obs = sl.Observations([np.vstack(ci) for ci in C], [scipy.linalg.block_diag(*v) for v in V],
                          [(2, 1), (2, 2)])
    x0 = rng.standard_normal(n)
    return lq, game, obs, sensing, x0


@pytest.fixture(scope="module")
def linear_pair():
    lq, game, obs, sensing, x0 = linear_problem()
    P0 = 0.4 * np.eye(4) + 0.05
    reg = sl.ConstantRegularization(0.5)
    result = solve_ilq_game(game, x0, trust_region=1e9)
    assert result.converged
    nl = design_about_nominal(result, sensing, P0, regularization=reg, game=game)
    strategy = sl.solve_feedback_nash(lq)
    design = sl.design_estimator(lq, strategy, obs, P0, regularization=reg)
    assert 0.2 < design.overall_usage() < 0.9                   # some sensors skipped
    return lq, game, obs, strategy, design, nl, x0, P0


def test_a_linear_game_in_nonlinear_form_gives_simulate_numbers(linear_pair):
    """Same seed, same draws: costs, states, every agent's estimates and the controls."""
    lq, game, obs, strategy, design, nl, x0, P0 = linear_pair
    for i in range(2):
        np.testing.assert_array_equal(nl.design.used[i], design.used[i])
    rollouts = 1100                      # two random streams (STREAM_BLOCK = 1024)
    ours = monte_carlo(nl, rollouts, seed=11, keep=("x", "x_hat", "u"))
    theirs = sl.simulate(lq, strategy, obs, design, x0, P0, n_rollouts=rollouts, seed=11,
                         keep=("x", "x_hat", "u"))
    np.testing.assert_allclose(ours.cost, theirs.cost, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.mean_cost, theirs.mean_cost, rtol=1e-10)
    np.testing.assert_allclose(ours.sem_cost, theirs.sem_cost, rtol=1e-9)
    for key in ("x", "x_hat", "u"):
        np.testing.assert_allclose(getattr(ours, key), getattr(theirs, key), rtol=0, atol=1e-10)
    errors = theirs.x[:, :, None, :] - theirs.x_hat                     # (R, T+1, N, n)
    np.testing.assert_allclose(ours.error_mean, errors.mean(axis=0).swapaxes(0, 1), atol=1e-10)
    np.testing.assert_allclose(
        ours.error_cov[1, 7], np.cov(errors[:, 7, 1], rowvar=False), atol=1e-10)
    information = np.linalg.inv(np.stack(design.Sigma_post))              # (N, T+1, n, n)
    nees = np.einsum("rtia,itab,rtib->rit", errors, information, errors)
    np.testing.assert_allclose(ours.nees, nees, rtol=1e-9)
    usage = [u[:-1].mean(axis=0) for u in design.used]
    for a, b in zip(ours.usage, usage, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_monte_carlo_does_not_depend_on_its_chunks(linear_pair):
    *_, nl, _, _ = linear_pair
    one = monte_carlo(nl, 1100, seed=5, chunk=4096)
    two = monte_carlo(nl, 1100, seed=5, chunk=1)                     # rounded up to 1024
    again = monte_carlo(nl, 1100, seed=5, game=nl.nonlinear_game)
    np.testing.assert_allclose(one.cost, two.cost, rtol=1e-13)    # batched round-off only
    np.testing.assert_array_equal(two.cost, again.cost)
    np.testing.assert_allclose(one.error_cov, two.error_cov, rtol=1e-12, atol=1e-14)
    assert not np.array_equal(monte_carlo(nl, 50, seed=6).cost, one.cost[:50])


@pytest.mark.parametrize("case", ["linear", "unicycle"])
def test_the_fused_monte_carlo_is_the_step_by_step_one(linear_pair, one_unicycle, case):
    """One compiled program per chunk against filter_step in numpy, over two chunks (the
    streams of two blocks, several groups of steps drawn ahead): the same draws, the
    same numbers to round-off, every kept trajectory."""
    nl = linear_pair[5] if case == "linear" else one_unicycle[1]
    keep = ("x", "x_hat", "u")
    fused = monte_carlo(nl, 1100, seed=4, keep=keep)
    numpy = monte_carlo(nl, 1100, seed=4, keep=keep, engine="numpy")
    for field in ("cost", "x", "x_hat", "u", "nees", "error_mean", "error_cov"):
        a, b = getattr(fused, field), getattr(numpy, field)
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * np.abs(b).max(), err_msg=field)
    with pytest.raises(SparseLQGError, match="engine must be one of"):
        monte_carlo(nl, 4, engine="jax")


@pytest.mark.parametrize("engine", ENGINES)
def test_the_closed_loop_draws_the_sensors_own_noise(one_unicycle, engine):
    """The rollouts' measurement noise is the sensors' V^i, not the statistical design's
    V^i + Ω^i_t (Ω models the residual of the linearisation, which the true h makes by
    itself): ungated and one gain step (the gate and the iterated update read the
    design's sensor model), the first-order observations in its place give the same
    rollouts."""
    from dataclasses import replace

    nl = replace(one_unicycle[1], linearization="statistical")
    first_order = nl.sensing.linearize(nl.result.x, start=nl.result.start)
    assert np.abs(nl.observations.V[0] - first_order.V[0]).max() > 1e-4      # Ω^0_t > 0
    ours = monte_carlo(nl, 40, seed=3, engine=engine, gate=None)
    same = monte_carlo(replace(nl, observations=first_order), 40, seed=3, engine=engine,
                       gate=None)
    np.testing.assert_array_equal(ours.cost, same.cost)
    np.testing.assert_array_equal(ours.nees, same.nees)


def test_the_gate_shrinks_a_nonlinear_read_onto_its_boundary(one_unicycle, linear_pair):
    """The landmark's range-bearing (nonlinear: its statistical design adds a noise) is
    gated, GPS and odometry (linear) are not; a read far beyond the gate moves the
    estimate as a read on the gate's boundary would (its normalised innovation is the
    χ² quantile), a read inside it is untouched; a linear game has no gate at all."""
    from scipy.stats import chi2

    from sparselqg.nonlinear.closed_loop import NonlinearModel
    from sparselqg.nonlinear.estimation import GATE_PROBABILITY, design_gates

    _, nl = one_unicycle
    gate = design_gates(nl)[0]
    limit = chi2.ppf(GATE_PROBABILITY, 2)
    np.testing.assert_allclose(gate.limit, [np.inf, limit, np.inf])
    t, prior = 5, nl.result.x[5]
    model = NonlinearModel(nl.result, nl.nonlinear_game, nl.sensing, 0, gate)
    y = nl.sensing.measure(0, prior, nl.result.start + t)
    near, far = y.copy(), y.copy()
    near[2:4] += 1e-3
    far[:2] += 50.0                                             # GPS: linear, not gated
    far[2:4] += [30.0, 2.0]                                     # far beyond the gate
    np.testing.assert_array_equal(model.innovation(t, near, prior),
                                  nl.sensing.innovation(0, near, prior, nl.result.start + t))
    gated = model.innovation(t, far, prior)
    raw = nl.sensing.innovation(0, far, prior, nl.result.start + t)
    np.testing.assert_array_equal(gated[[0, 1, 4]], raw[[0, 1, 4]])
    block = gate.inverse[t, 2:4, 2:4]
    assert gated[2:4] @ block @ gated[2:4] == pytest.approx(limit, rel=1e-12)
    np.testing.assert_allclose(gated[2:4] / np.linalg.norm(gated[2:4]),
                               raw[2:4] / np.linalg.norm(raw[2:4]), rtol=1e-12)
    assert design_gates(linear_pair[5]) == [None, None]


def test_the_deployed_estimator_gates_as_the_monte_carlo_does(one_unicycle, linear_pair):
    """AgentEstimator.from_design plays the design's gate (the closed loop the Monte Carlo
    checked): a read far beyond it moves the estimate as the gated model's innovation
    says, and differently from an estimator told gate=None; a linear game's agent has no
    gate to take."""
    from sparselqg.nonlinear.closed_loop import NonlinearModel
    from sparselqg.nonlinear.estimation import design_gates

    _, nl = one_unicycle
    x0 = np.asarray(nl.x0_mean)
    deployed = AgentEstimator.from_design(nl, 0, iterated=None)      # one gain step
    plain = AgentEstimator.from_design(nl, 0, gate=None, iterated=None)
    gate = design_gates(nl)[0]
    assert deployed.model.gate is not None and plain.model.gate is None
    np.testing.assert_array_equal(deployed.model.gate.limit, gate.limit)
    model = NonlinearModel(nl.result, nl.nonlinear_game, nl.sensing, 0, gate)
    y = np.array(nl.sensing.measure(0, x0, nl.result.start))
    y[2:4] += [30.0, 2.0]                                       # far beyond the gate
    rows = np.repeat(deployed.used[0], nl.sensing.groups[0])
    gated = deployed.step(0, y[rows], sensors=deployed.sensors(0))
    ungated = plain.step(0, y[rows], sensors=plain.sensors(0))
    K = np.asarray(nl.design.K[0][0])[:, rows]
    np.testing.assert_allclose(gated.x_hat, x0 + K @ model.innovation(0, y, x0)[rows],
                               rtol=1e-12, atol=1e-12)
    assert not np.allclose(gated.x_hat, ungated.x_hat)
    lq, _, obs, strategy, design, _, x0_lin, _ = linear_pair
    with pytest.raises(SparseLQGError, match="only an agent of a nonlinear game's design"):
        AgentEstimator(design, strategy, lq, obs, 0, x0_lin, gate=gate)


def test_a_linear_game_s_design_is_the_linear_one_and_never_iterates(linear_pair):
    """No sensor is nonlinear over the spread, so the default (audited) design is the
    linear design bit for bit, its gains not refitted, no agent iterates and nothing is
    left out (nothing could be: the audit plays no rollout)."""
    lq, game, obs, strategy, design, nl, x0, P0 = linear_pair
    assert nl.linearization == "audited" and nl.iterations() == [None, None]
    assert nl.left_out == () and nl.sensing is not None
    for i in range(2):
        np.testing.assert_array_equal(nl.design.K[i], design.K[i])
        np.testing.assert_array_equal(nl.design.Sigma_post[i], design.Sigma_post[i])


def test_the_iterated_design_is_the_statistical_one_refitted_on_its_support():
    """The statistical design's decisions and λ, the optimal gains on them
    (schedules.refit_design on its linearised sensors) and their covariances; each agent
    iterates at the steps where it reads its range–bearing (the one nonlinear sensor)."""
    from sparselqg.schedules import refit_design

    game, iterated = robots(1.0, linearization="iterated")
    _, statistical = robots(1.0, linearization="statistical")
    ours, theirs = iterated.design, statistical.design
    assert 0.2 < ours.overall_usage() < 0.9
    refit = refit_design(iterated.game, iterated.result.lq_strategy, statistical.observations,
                         statistical.prior_cov, design=theirs)
    for i in range(2):
        np.testing.assert_array_equal(ours.used[i], theirs.used[i])
        np.testing.assert_array_equal(ours.lam[i], theirs.lam[i])
        np.testing.assert_array_equal(ours.K[i], refit.K[i])
        np.testing.assert_array_equal(ours.Sigma_post[i], refit.Sigma_post[i])
        update = iterated.iterations()[i]
        np.testing.assert_array_equal(update.steps, theirs.used[i][:, 2])
        np.testing.assert_array_equal(update.prior_cov, refit.Sigma_prior[i])
        np.testing.assert_array_equal(update.noise, statistical.observations.V[i])
    # the refit is optimal on the support: no larger a covariance at any step
    assert (ours.trace_post <= theirs.trace_post * (1 + 1e-9)).all()
    assert (ours.trace_post < theirs.trace_post * (1 - 1e-3)).any()
    assert statistical.iterations() == [None, None]


def test_the_deployed_estimator_iterates_as_the_monte_carlo_does(one_unicycle, linear_pair):
    """AgentEstimator.from_design iterates the update where the landmark is read: its
    estimate is the Gauss–Newton posterior from the gain step, with the design's Σ⁻ and
    V + Ω, and not the gain step's (iterated=None); the Monte Carlo's rollouts iterate
    too (they differ from one gain step's), both engines alike (the twin test above)."""
    from dataclasses import replace

    from sparselqg.nonlinear.iterated import ITERATIONS, gauss_newton

    _, nl = one_unicycle
    x0, sensing = np.asarray(nl.x0_mean), nl.sensing
    update = nl.iterations()[0]
    assert update.steps.all()                             # λ = 0: the landmark at every step
    deployed = AgentEstimator.from_design(nl, 0)
    single = AgentEstimator.from_design(nl, 0, iterated=None)
    y = np.array(sensing.measure(0, x0 + np.array([0.3, -0.2, 0.1, 0.0]), nl.result.start))
    step, plain = deployed.step(0, y), single.step(0, y)
    K = np.asarray(nl.design.K[0][0])
    first = x0 + K @ deployed.model.innovation(0, y, x0)
    np.testing.assert_allclose(plain.x_hat, first, rtol=1e-12, atol=1e-12)
    expected = gauss_newton(
        x0[None], first[None], y[None], np.ones(y.size, dtype=bool), update.prior_cov[0],
        update.noise[0], lambda y, x: sensing.innovation(0, y, x, nl.result.start),
        lambda x: sensing.jacobian(0, x, nl.result.start), ITERATIONS)[0]
    np.testing.assert_allclose(step.x_hat, expected, rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(step.x_hat - plain.x_hat) > 1e-4
    ours = monte_carlo(nl, 50, seed=2)
    assert not np.allclose(ours.cost, monte_carlo(replace(nl, linearization="statistical"), 50,
                                                 seed=2).cost)
    lq, _, obs, strategy, design, _, x0_lin, _ = linear_pair
    with pytest.raises(SparseLQGError, match="only an agent of a nonlinear game's design"):
        AgentEstimator(design, strategy, lq, obs, 0, x0_lin, iterated=update)


def test_the_monte_carlo_gates_unless_told_not_to(one_unicycle):
    """The default gate changes some reads of the landmark (its rollouts differ from the
    ungated ones), and both engines gate alike (the twin test above plays the default)."""
    _, nl = one_unicycle
    gated, plain = monte_carlo(nl, 300, seed=2), monte_carlo(nl, 300, seed=2, gate=None)
    assert not np.array_equal(gated.cost, plain.cost)
    np.testing.assert_allclose(gated.cost, monte_carlo(nl, 300, seed=2, engine="numpy").cost,
                               rtol=1e-11)
    with pytest.raises(SparseLQGError, match="gate must be a probability in"):
        monte_carlo(nl, 4, gate=1.0)


def test_a_game_given_to_the_monte_carlo_is_checked_as_the_solver_checks_it(linear_pair):
    """Another game than the design's: of the result's sizes, and its functions called
    at the nominal's x̄_0, their failure named (issue 28, item 9)."""
    from sparselqg.nonlinear import NonlinearGame
    _, game, *_ = linear_pair
    nl = linear_pair[5]
    with pytest.raises(SparseLQGError, match="game must be the NonlinearGame that result "
                                             "solved, got str"):
        monte_carlo(nl, 4, game="game")
    failing = NonlinearGame(game.dynamics, [lambda x, u, t: x[0] / 0, game.stage_costs[1]],
                            game.terminal_costs, state_dims=game.state_dims,
                            control_dims=game.control_dims, horizon=game.horizon, W=game.W)
    with pytest.raises(NotFiniteError, match=r"player 0's stage cost stage_costs\[0\]\(x0, u, "
                                             r"0\) is not finite"):
        monte_carlo(nl, 4, game=failing)


def test_nonlinear_online_agents_replay_a_linear_rollout(linear_pair):
    """The nonlinear form's online estimators (the extended filter with the designed
    gains), fed a simulate rollout's scheduled measurements, give its estimates."""
    lq, game, obs, strategy, design, nl, x0, P0 = linear_pair
    rollouts = sl.simulate(lq, strategy, obs, design, x0, P0, n_rollouts=1, seed=2,
                           keep=("x_hat", "u", "y"))
    agents = [AgentEstimator(nl.design, nl.result, game, nl.sensing, i, x0) for i in range(2)]
    controls = offsets(lq.control_dims)
    for t in range(lq.horizon + 1):
        for i, agent in enumerate(agents):
            rows = np.repeat(agent.used[t], obs.groups[i])
            step = agent.step(t, rollouts.y[i][0, t][rows], sensors=agent.sensors(t))
            np.testing.assert_allclose(step.x_hat, rollouts.x_hat[0, t, i], atol=1e-10)
            if t < lq.horizon:
                np.testing.assert_allclose(step.u, rollouts.u[0, t, controls[i]], atol=1e-10)


# ----------------------------------------------------------------------------- unicycles


def unicycle(x, u, time):
    return jnp.stack([x[3] * jnp.cos(x[2]), x[3] * jnp.sin(x[2]), u[0], u[1]])


def two_unicycles(x, u, time):
    return jnp.concatenate([unicycle(x[:4], u[:2], time), unicycle(x[4:], u[2:], time)])


LANDMARK = np.array([4.0, 6.0])


def landmark(sigma_range, sigma_bearing):
    """Range and bearing from the unicycle to a fixed landmark."""
    def h(x, t):
        dx, dy = LANDMARK[0] - x[0], LANDMARK[1] - x[1]
        return jnp.stack([jnp.sqrt(dx**2 + dy**2), wrap_angle(jnp.arctan2(dy, dx) - x[2])])
    return Sensor("landmark", h, np.diag([sigma_range**2, sigma_bearing**2]), angles=(1,))


@pytest.fixture(scope="module")
def one_unicycle():
    """One player drives a unicycle to (5, 2) at speed 1; GPS and the landmark."""
    T = 40
    goal = jnp.array([5.0, 2.0])

    def stage(x, u, t):
        return 0.5 * (jnp.sum((x[:2] - goal) ** 2) + (x[3] - 1.0) ** 2 + jnp.sum(u**2))
    game = NonlinearGame(discretize(unicycle, 0.1), [stage], [lambda x, t: stage(x, 0 * x[:2], t)],
                         state_dims=[4], control_dims=[2], horizon=T,
                         W=np.diag([1e-3, 1e-3, 4e-4, 1e-3]))
    result = solve_ilq_game(game, np.array([0.0, 0.0, 0.3, 0.5]))
    assert result.converged
    sensing = NonlinearObservations([[gps((0, 1), 0.3), landmark(0.2, 0.05),
                                      odometry(3, 0.1)]])
    P0 = np.diag([0.1, 0.1, 0.05, 0.05])
    nl = design_about_nominal(result, sensing, P0, regularization=sl.ConstantRegularization(0.0),
                              game=game)
    return game, nl


def test_relinearizing_online_at_zero_lambda_is_filterpys_extended_kalman_filter(one_unicycle):
    """Estimates and covariances of one agent at λ = 0 against filterpy's EKF fed the
    same measurements, along a closed loop driven by the agent's own controls."""
    from filterpy.kalman import ExtendedKalmanFilter

    game, nl = one_unicycle
    sensing, f = nl.sensing, game.dynamics
    agent = AgentEstimator.from_design(nl, 0, relinearize=True)
    V, W = sensing.noise(0), game.W
    angles = list(sensing.angle_rows(0))

    class Filter(ExtendedKalmanFilter):
        def predict_x(self, u=0):
            self.x = np.asarray(f(jnp.asarray(self.x), jnp.asarray(u), self.t))

    def residual(a, b):
        d = a - b
        d[angles] = wrap_angle(d[angles])
        return d

    ekf = Filter(dim_x=4, dim_z=V.shape[0])
    ekf.x, ekf.P, ekf.Q = nl.x0_mean.copy(), nl.prior_cov.copy(), W
    rng = np.random.default_rng(0)
    x = nl.x0_mean + rng.multivariate_normal(np.zeros(4), nl.prior_cov)
    for t in range(game.horizon + 1):
        y = sensing.measure(0, x, t) + rng.multivariate_normal(np.zeros(V.shape[0]), V)
        assert agent.sensors(t).tolist() == [0, 1, 2]
        x_hat, u = agent.step(t, y)
        ekf.update(y, lambda z, t=t: sensing.jacobian(0, z, t),
                   lambda z, t=t: sensing.measure(0, z, t), R=V, residual=residual)
        np.testing.assert_allclose(x_hat, ekf.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(agent.Sigma_post[t], ekf.P, rtol=0, atol=1e-10)
        if t == game.horizon:
            break
        np.testing.assert_allclose(u, nl.result.control(t, ekf.x), atol=1e-10)
        ekf.F = np.asarray(agent.model.dynamics_jacobian(t, ekf.x, u))
        ekf.t = t
        ekf.predict(u)
        np.testing.assert_allclose(agent.Sigma_prior[t + 1], ekf.P, rtol=0, atol=1e-10)
        x = np.asarray(f(x, u, t)) + rng.multivariate_normal(np.zeros(4), W)
    assert np.abs(ekf.x - x).max() < 1.0                     # it tracks the true state


def test_a_diverging_closed_loop_is_refused_in_one_line(one_unicycle):
    game, nl = one_unicycle
    from dataclasses import replace

    wild = replace(nl, x0_mean=np.full(4, 1e300))
    with pytest.raises(NotFiniteError, match="rollouts .* overflow"):
        monte_carlo(wild, 4, seed=0)


def test_relinearize_needs_a_prior_and_decides_only_the_current_step(one_unicycle):
    game, nl = one_unicycle
    with pytest.raises(SparseLQGError, match="relinearize=True needs prior_cov"):
        AgentEstimator(nl.design, nl.result, game, nl.sensing, 0, nl.x0_mean, relinearize=True)
    agent = AgentEstimator.from_design(nl, 0, relinearize=True)
    with pytest.raises(SparseLQGError, match="the sensors of t=3 are decided at t=3"):
        agent.sensors(3)


# ----------------------------------------------------------------------------- consistency


def robots(noise: float, T: int = 30, linearization: str = "statistical"):
    """Two unicycles driving to their goals, each with GPS, odometry and range-bearing to
    the other; every noise (W, V, the prior) scaled by ``noise``²."""
    goals = (jnp.array([4.0, 3.0]), jnp.array([0.0, 4.0]))

    def stage(i):
        def cost(x, u, t):
            p, v, ui = x[4 * i:4 * i + 2], x[4 * i + 3], u[2 * i:2 * i + 2]
            return 0.5 * (jnp.sum((p - goals[i]) ** 2) + (v - 1.0) ** 2 + jnp.sum(ui**2))
        return cost
    W = noise**2 * np.diag([1e-3, 1e-3, 1e-3, 1e-3] * 2)
    game = NonlinearGame(discretize(two_unicycles, 0.1), [stage(0), stage(1)],
                         [lambda x, t, i=i: stage(i)(x, jnp.zeros(4), t) for i in range(2)],
                         state_dims=[4, 4], control_dims=[2, 2], horizon=T, W=W)
    result = solve_ilq_game(game, np.array([0.0, 0.0, 0.0, 0.8, 3.0, 0.0, 1.6, 0.8]))
    assert result.converged
    sensing = NonlinearObservations([
        [gps((0, 1), 0.2 * noise), odometry((2, 3), 0.05 * noise, name="heading+speed"),
         range_bearing((0, 1, 2), (4, 5), 0.1 * noise, 0.02 * noise)],
        [gps((4, 5), 0.2 * noise), odometry((6, 7), 0.05 * noise, name="heading+speed"),
         range_bearing((4, 5, 6), (0, 1), 0.1 * noise, 0.02 * noise)]])
    P0 = noise**2 * np.diag([0.05, 0.05, 0.01, 0.01] * 2)
    nl = design_about_nominal(result, sensing, P0, regularization=sl.ConstantRegularization(
        1e-3 * noise**4), game=game, linearization=linearization)
    return game, nl


@pytest.mark.slow
def test_the_linearisation_is_consistent_at_low_noise():
    game, nl = robots(0.2)
    assert 0.1 < nl.design.overall_usage() < 0.95
    check = consistency(nl, monte_carlo(nl, 400, seed=1))
    assert check.fraction.min() >= 0.85, check.fraction
    assert check.median_fraction.min() >= 0.85, check.median_fraction
    assert np.all(np.abs(np.median(check.trace_ratio, axis=1) - 1) < 0.1)
    assert check.outlying.max() <= 0.01


@pytest.mark.slow
def test_the_first_order_linearisation_is_inconsistent_at_high_noise():
    game, nl = robots(8.0, linearization="first_order")
    check = consistency(nl, monte_carlo(nl, 400, seed=1))
    assert check.overall < 0.5, check.fraction
    assert check.nees.mean() > check.band[1]            # the errors exceed the prediction
    assert check.median_fraction.max() < 0.5            # in most rollouts, not a few


@pytest.mark.slow
def test_the_statistical_design_holds_where_the_first_order_one_is_overconfident():
    """At the noise where the first-order design's bearings mislead it (a quarter of the
    rollouts outlying), the statistical one's average NEES is within [0.8 n, 1.25 n] at
    nine steps in ten: with 400 rollouts its standard deviation is √(2n/400) = 0.2, so the
    tolerance is eight of them; at most 1 % outlying against the first-order's 27-31 %."""
    _, first = robots(1.0, linearization="first_order")
    game, nl = robots(1.0)
    before = consistency(first, monte_carlo(first, 400, seed=1))
    check = consistency(nl, monte_carlo(nl, 400, seed=1))
    assert before.outlying.min() > 0.15 and before.within.mean() < 0.8, before.summary()
    assert check.within.min() >= 0.9, check.within
    # the band of the median of 400 χ² draws is tight: a design a few per cent
    # conservative (mean NEES 7.7-8.0 for n = 8, the rollouts drawing the sensors' own
    # noise) leaves it at a fifth of the steps
    assert check.median_fraction.min() >= 0.7, check.median_fraction
    assert check.outlying.max() <= 0.03, check.outlying


@pytest.mark.slow
def test_the_iterated_design_holds_where_one_gain_step_does_not():
    """Three times the tests' noise (position spread 0.67 m against a 0.3 m range and a
    0.06 rad bearing between robots 2-3 m apart): one gain step (the statistical design)
    leaves 5-9 % of the rollouts outlying and the average NEES within [0.8 n, 1.25 n] at
    39-45 % of the steps; the iterated design, the same decisions, at every step with at
    most 0.25 % outlying (400 rollouts: the average NEES's standard deviation
    √(2n/400) = 0.2 for n = 8, so the tolerance is eight of them wide; one outlying
    rollout in 400 is 0.25 %, four are 1 %)."""
    _, statistical = robots(3.0, linearization="statistical")
    game, nl = robots(3.0, linearization="iterated")
    np.testing.assert_array_equal(nl.design.used[0], statistical.design.used[0])
    before = consistency(statistical, monte_carlo(statistical, 400, seed=1))
    check = consistency(nl, monte_carlo(nl, 400, seed=1))
    assert before.within.max() < 0.6 and before.outlying.min() > 0.03, before.summary()
    assert check.within.min() >= 0.9, check.within
    assert check.outlying.max() <= 0.01, check.outlying


def range_to(own, name, point=None, other=None, sigma=0.1):
    """The distance from the robot at state indices ``own`` to a fixed point or to the
    robot at ``other``."""
    def h(x, t):
        target = jnp.asarray(point) if point is not None else x[np.array(other)]
        return jnp.sqrt(jnp.sum((target - x[np.array(own)]) ** 2))[None]
    return Sensor(name, h, np.array([[sigma**2]]))


@pytest.mark.slow
def test_range_only_robots_every_sensor_read_the_statistical_design_is_not_overconfident():
    """Ranges to two landmarks and to the other robot, and odometry, read at every step
    (λ = 0) at twice the tests' noise: the first-order design is over-confident (one
    robot's average NEES ~100 n at some steps), the statistical one's mean NEES stays
    below 1.6 n at every step (its standard deviation with 400 rollouts √(2/(400 n)) n
    = 0.025 n), with at most 5 % of the rollouts outlying."""
    game, nl = robots(2.0)
    sensing = range_only()
    checks = {}
    for linearization in ("first_order", "statistical"):
        design = design_about_nominal(nl.result, sensing, nl.prior_cov, game=game,
                                      regularization=sl.ConstantRegularization(0.0),
                                      linearization=linearization)
        assert design.design.overall_usage() == 1.0
        checks[linearization] = consistency(design, monte_carlo(design, 400, seed=1))
    assert checks["first_order"].nees.max() > 10 * 8
    assert checks["statistical"].nees.max() < 1.6 * 8, checks["statistical"].nees.max(axis=1)
    assert checks["statistical"].outlying.max() <= 0.05


def range_only(own=((0, 1), (4, 5))):
    """Each robot: ranges to two landmarks and to the other robot, and odometry."""
    return NonlinearObservations([
        [range_to(own[i], f"landmark {k}", point=p, sigma=0.2)
         for k, p in enumerate(([2.0, 5.0], [5.0, -1.0]))]
        + [range_to(own[i], "other", other=own[1 - i], sigma=0.2),
           odometry((4 * i + 2, 4 * i + 3), 0.1, name="heading+speed")] for i in range(2)])


@pytest.mark.slow
def test_range_only_robots_reading_sparsely_the_gated_statistical_design_holds_better():
    """The range-only robots at twice the tests' noise with λ = 0.005 (about a quarter of
    the reads): the first-order design is over-confident (its largest average NEES
    2.6 n, 6.5-10 % of the rollouts outlying); the statistical design, played with the
    gate, at most 1.6 n with 3.5-4.5 % outlying, and its average NEES within
    [0.8 n, 1.25 n] at 58-68 % of the steps (first-order 32-61 %; ungated 42-68 %)."""
    game, nl = robots(2.0)
    checks = {}
    for linearization in ("first_order", "statistical"):
        design = design_about_nominal(nl.result, range_only(), nl.prior_cov, game=game,
                                      regularization=sl.ConstantRegularization(0.005),
                                      linearization=linearization)
        assert 0.2 < design.design.overall_usage() < 0.35
        checks[linearization] = consistency(design, monte_carlo(design, 400, seed=1))
    first, ours = checks["first_order"], checks["statistical"]
    assert first.nees.max() > 2.2 * 8 and first.outlying.max() > 0.08, first.summary()
    assert ours.nees.max() < 2.0 * 8 and ours.outlying.max() <= 0.06, ours.summary()
    assert ours.within.min() >= 0.5 and ours.within.mean() > first.within.mean() + 0.1


@pytest.mark.slow
def test_a_linear_game_is_consistent_at_every_noise(linear_pair):
    """No linearisation error: the sweep finds the check inside its band at every scale."""
    from sparselqg.nonlinear.closed_loop import consistency_sweep

    lq, game, obs, strategy, design, nl, x0, P0 = linear_pair

    def design_at(scale):
        return design_about_nominal(nl.result, nl.sensing.with_noise_scaled(scale),
                                    scale**2 * P0, regularization=sl.ConstantRegularization(
                                        0.5 * scale**4), game=game)
    sweep = consistency_sweep(design_at, [0.3, 3.0, 30.0], 400, seed=2)
    assert sweep["first_untrusted"] is None, sweep
    assert min(sweep["fraction_inside"]) >= 0.85
