"""Nonlinear sensing and the design about the nominal, against independent mathematics.

JAX Jacobians of every built-in sensor against central differences; the bearing's
wrap-around at ±π; a linear game with linear sensors written in nonlinear form
against the linear design on the LQGame and Observations themselves (decisions,
gains, covariances to 1e-10, with every regularisation, both penalties and two
engines); bad sensors refused naming the agent, the sensor and the step.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

pytest.importorskip("jax")

import sparselqg as sl  # noqa: E402
from sparselqg.errors import (  # noqa: E402
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    ScenarioWarning,
    SparseLQGError,
)
from sparselqg.nonlinear import (  # noqa: E402
    NonlinearDesign,
    NonlinearGame,
    NonlinearObservations,
    Sensor,
    design_about_nominal,
    gps,
    linear,
    odometry,
    range_bearing,
    range_to,
    solve_ilq_game,
    wrap_angle,
)


def central_difference(fn, x, step=1e-6):
    """(p, n) Jacobian of fn at x by central differences."""
    columns = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = step
        columns.append((fn(x + e) - fn(x - e)) / (2 * step))
    return np.stack(columns, axis=1)


@pytest.fixture(scope="module")
def robots():
    """Two unicycles [px, py, θ, v] each; robot 0 senses itself and robot 1."""
    sensing = NonlinearObservations([
        [gps((0, 1), 0.5), odometry(3, 0.1), odometry((2, 3), (0.2, 0.1), name="heading+speed"),
         range_bearing((0, 1, 2), (4, 5), 1.0, 0.05, name="R1")],
        [gps((4, 5), (0.5, 0.7)), linear(np.arange(8.0)[None] / 8, [[0.3]])]])
    return sensing


def test_every_built_in_jacobian_matches_central_differences(robots):
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.uniform(-3, 3, size=8)
        for i in range(robots.n_agents):
            exact = robots.jacobian(i, x, 0)
            numeric = central_difference(lambda z, i=i: robots.measure(i, z, 0), x)
            np.testing.assert_allclose(exact, numeric, rtol=0, atol=1e-7)


def test_range_to_is_the_distance_to_a_robot_or_a_landmark():
    """Its value, its noise, its default names, and its Jacobian against central
    differences (one agent: a range to the other robot and one to a landmark)."""
    sensing = NonlinearObservations([[range_to((0, 1), (4, 5), sigma=0.2),
                                      range_to((0, 1), point=(2.0, -1.0), sigma=0.3)]])
    assert sensing.names[0] == ["range to x[4], x[5]", "range to (2, -1)"]
    np.testing.assert_array_equal(sensing.noise(0), np.diag([0.2**2, 0.3**2]))
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.uniform(-3, 3, size=8)
        np.testing.assert_allclose(sensing.measure(0, x, 0), [
            np.hypot(x[4] - x[0], x[5] - x[1]), np.hypot(2.0 - x[0], -1.0 - x[1])],
            rtol=1e-15, atol=0)
        np.testing.assert_allclose(sensing.jacobian(0, x, 0), central_difference(
            lambda z: sensing.measure(0, z, 0), x), rtol=0, atol=1e-7)


def test_the_stacked_measurement_is_each_sensor_in_order(robots):
    x = np.random.default_rng(1).uniform(-3, 3, size=8)
    y = robots.measure(0, x, 0)
    dx, dy = x[4] - x[0], x[5] - x[1]
    bearing = wrap_angle(np.arctan2(dy, dx) - x[2])
    np.testing.assert_allclose(y, [x[0], x[1], x[3], x[2], x[3], np.hypot(dx, dy), bearing],
                               rtol=0, atol=1e-14)
    assert robots.groups == [(2, 1, 2, 2), (2, 1)]
    assert robots.angle_rows(0) == (6,) and robots.angle_rows(1) == ()
    np.testing.assert_array_equal(robots.noise(0), scipy.linalg.block_diag(
        np.diag([0.5, 0.5]) ** 2, [[0.1**2]], np.diag([0.2, 0.1]) ** 2, np.diag([1.0, 0.05]) ** 2))


def test_batched_calls_are_the_single_ones(robots):
    rng = np.random.default_rng(2)
    xs, ys = rng.uniform(-3, 3, size=(6, 8)), rng.uniform(-3, 3, size=(6, 7))
    ts = np.arange(6)
    np.testing.assert_array_equal(robots.measure(0, xs, ts), np.stack(
        [robots.measure(0, x, t) for x, t in zip(xs, ts, strict=True)]))
    np.testing.assert_array_equal(robots.jacobian(0, xs, 3),
                                  np.stack([robots.jacobian(0, x, 3) for x in xs]))
    np.testing.assert_array_equal(robots.innovation(0, ys, xs, 0), np.stack(
        [robots.innovation(0, y, x, 0) for x, y in zip(xs, ys, strict=True)]))
    # any leading shape: (2, 3, n) states
    np.testing.assert_array_equal(robots.measure(0, xs.reshape(2, 3, 8), 1),
                                  robots.measure(0, xs, 1).reshape(2, 3, 7))
    np.testing.assert_array_equal(robots.innovation(0, ys.reshape(2, 3, 7), xs.reshape(2, 3, 8),
                                                    ts.reshape(2, 3)),
                                  robots.innovation(0, ys, xs, ts).reshape(2, 3, 7))


def test_a_noise_sweep_shares_the_compiled_functions(robots):
    x = np.random.default_rng(5).uniform(-3, 3, size=8)
    robots.measure(0, x, 0)
    louder = robots.with_noise_scaled(3.0)
    assert louder.kernels is robots.kernels
    np.testing.assert_allclose(louder.noise(0), 9.0 * robots.noise(0), rtol=1e-15)
    assert louder.names == robots.names and louder.angle_rows(0) == robots.angle_rows(0)
    with pytest.raises(SparseLQGError, match="scale must be a positive number"):
        robots.with_noise_scaled(0.0)


def test_wrap_angle_maps_into_minus_pi_pi():
    a = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi + 1e-3, 0.1, 7.0])
    w = wrap_angle(a)
    assert (w > -np.pi).all() and (w <= np.pi).all()
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(w[:2], [np.pi, np.pi], rtol=0, atol=0)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_bearing_across_the_cut_gives_a_small_innovation(robots, side):
    """Robot 1 just behind robot 0 (bearing ≈ ±π): measured a hair on one side of the
    cut, predicted a hair on the other, the innovation is the small true difference."""
    x = np.array([0.0, 0.0, 0.0, 1.0, -10.0, side * 0.01, 0.0, 1.0])
    prior = x.copy()
    prior[5] = -side * 0.01                      # the other side of the cut
    y = robots.measure(0, x, 0)
    assert abs(abs(y[6]) - np.pi) < 2e-3                          # near the cut
    assert np.sign(y[6]) != np.sign(robots.measure(0, prior, 0)[6])
    innovation = robots.innovation(0, y, prior, 0)
    expected = wrap_angle(np.arctan2(x[5], x[4]) - np.arctan2(prior[5], prior[4]))
    assert abs(innovation[6]) < 3e-3
    np.testing.assert_allclose(innovation[6], expected, rtol=0, atol=1e-14)
    # the heading itself wraps too: a heading of 2π + 0.1 is a heading of 0.1
    turned = x.copy()
    turned[2] += 2 * np.pi
    assert abs(robots.innovation(0, y, turned, 0)[6]) < 1e-12
    # rows that are not angles are never wrapped: y - h(prior) as it is
    far = prior.copy()
    far[0] += 10.0
    np.testing.assert_allclose(robots.innovation(0, y, far, 0)[:6],
                               y[:6] - robots.measure(0, far, 0)[:6], rtol=0, atol=0)


def test_linearize_follows_the_nominal_and_its_step_indices():
    t_sensor = Sensor("clock", lambda x, t: x[:1] * t, [[0.1]])
    sensing = NonlinearObservations([[t_sensor], [range_bearing((0, 1, 2), (3, 4), name="rb")]])
    xs = np.random.default_rng(3).uniform(1, 2, size=(5, 5))
    obs = sensing.linearize(xs, start=10)
    assert obs.horizon == 4 and obs.groups == [(1,), (2,)] and obs.names == [["clock"], ["rb"]]
    np.testing.assert_array_equal(obs.C[0][:, 0, 0], 10 + np.arange(5))
    for t in range(5):
        np.testing.assert_array_equal(obs.C[1][t], sensing.jacobian(1, xs[t], 10 + t))
    np.testing.assert_array_equal(obs.V[1][2], np.diag([1.0, 0.05]) ** 2)


# ---- a linear game in nonlinear form gives the linear design ----

def linear_nonlinear_game(lq):
    """The LQ game (no linear terms) written as a NonlinearGame."""
    A, B, Q, R = lq.A[0], lq.B[0], [q[0] for q in lq.Q], [r[0] for r in lq.R]
    return NonlinearGame(lambda x, u, t: A @ x + B @ u,
                         [lambda x, u, t, i=i: 0.5 * (x @ Q[i] @ x + u @ R[i] @ u)
                          for i in range(2)],
                         [lambda x, t, i=i: 0.5 * x @ Q[i] @ x for i in range(2)],
                         horizon=lq.horizon, W=lq.W[0], state_dims=lq.state_dims,
                         control_dims=lq.control_dims)


def linear_case(seed=4, n=4, T=20):
    rng = np.random.default_rng(seed)
    m = 2
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    Q, R = [], []
    for _ in range(2):
        M, Rm = rng.standard_normal((n, n)), rng.standard_normal((m, m))
        Q.append(M @ M.T + np.eye(n))
        R.append(Rm @ Rm.T + np.eye(m))
    W = 0.05 * np.eye(n)
    dims = dict(state_dims=[2, 2], control_dims=[1, 1])
    lq = sl.LQGame(A, B, Q, [np.zeros(n)] * 2, R, [np.zeros(m)] * 2, W=W, horizon=T, **dims)
    game = linear_nonlinear_game(lq)
    C = [[rng.standard_normal((2, n)), rng.standard_normal((1, n))],
         [rng.standard_normal((2, n)), np.eye(n)[:2]]]
    V = [[np.diag([0.3, 0.2]), [[0.1]]], [np.diag([0.5, 0.4]), 0.2 * np.eye(2)]]
    sensing = NonlinearObservations([[linear(c, v, f"s{k}") for k, (c, v) in
                                      enumerate(zip(C[i], V[i], strict=True))] for i in range(2)])
    obs = sl.Observations([np.vstack(c) for c in C], [scipy.linalg.block_diag(*v) for v in V],
                          [(2, 1), (2, 2)], [["s0", "s1"], ["s0", "s1"]])
    result = solve_ilq_game(game, rng.standard_normal(n), trust_region=1e9)
    return lq, result, sensing, obs


@pytest.fixture(scope="module")
def linear_game():
    return linear_case()


def regularisation(name, scale):
    """Each kind of λ, ``scale`` times a level at which some sensors are skipped."""
    if name == "constant":
        return sl.ConstantRegularization(0.5 * scale)
    if name == "adaptive":
        return sl.ControlAdaptiveRegularization(L1=0.3 * scale, L2=2.0 * scale,
                                                sensor_targets=[[0, 1], [1, 0]])
    return lambda t, agent, strategy: scale * (0.2 + 0.05 * (t % 3) + 0.1 * agent)


@pytest.mark.parametrize("options", [dict(), dict(penalty="whitened"), dict(engine="numpy"),
                                     dict(r_th=0.3, store=("K", "K_star", "Sigma_prior",
                                                           "Sigma_post"))])
@pytest.mark.parametrize("name", ["constant", "adaptive", "user"])
def test_a_linear_game_in_nonlinear_form_gives_the_linear_design(linear_game, name, options):
    lq, result, sensing, obs = linear_game
    assert result.converged and not result.regularized
    # the whitened penalty weighs these sensors more: the same skipping needs more λ
    reg = regularisation(name, 10.0 if options.get("penalty") == "whitened" else 1.0)
    P0 = 0.5 * np.eye(4)
    nl = design_about_nominal(result, sensing, P0, regularization=reg, **options)
    linear_design = sl.design_estimator(lq, sl.solve_feedback_nash(lq), obs, P0,
                                        regularization=reg, **options)
    assert isinstance(nl, NonlinearDesign) and nl.game is result.lq_game
    ours, theirs = nl.design, linear_design
    assert 0.1 < ours.overall_usage() < 0.95                 # some skipped, some read
    for i in range(2):
        np.testing.assert_array_equal(ours.used[i], theirs.used[i])
        np.testing.assert_array_equal(nl.observations.C[i], np.broadcast_to(
            obs.C[i][0], nl.observations.C[i].shape))
        for field in ("K", "K_star", "Sigma_prior", "Sigma_post"):
            a, b = getattr(ours, field), getattr(theirs, field)
            if a is None:
                assert b is None
                continue
            np.testing.assert_allclose(a[i], b[i], rtol=0, atol=1e-10)
        np.testing.assert_allclose(ours.lam[i], theirs.lam[i], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours.trace_post, theirs.trace_post, rtol=0, atol=1e-10)
    assert (ours.engine, ours.penalty) == (theirs.engine, theirs.penalty)
    np.testing.assert_array_equal(nl.x0_mean, result.x[0])


def spreads_of(n, T, seed=0, scale=0.3):
    """Two agents' (Σ⁻, D): random positive definite (T+1, n, n) covariances."""
    rng = np.random.default_rng(seed)

    def cov():
        M = scale * rng.standard_normal((T + 1, n, n))
        return M @ np.swapaxes(M, -1, -2) + 1e-3 * np.eye(n)
    return [(cov(), cov()) for _ in range(2)]


def test_the_statistical_linearisation_of_a_linear_sensor_is_its_first_order_one(linear_game):
    """Exactly (a linear game in nonlinear form gives the linear design bit for bit)."""
    _, result, sensing, _ = linear_game
    first = sensing.linearize(result.x)
    statistical = sensing.linearize_statistically(result.x, spreads_of(4, result.x.shape[0] - 1))
    for i in range(2):
        np.testing.assert_array_equal(statistical.C[i], first.C[i])
        np.testing.assert_array_equal(statistical.V[i], np.broadcast_to(
            sensing.noise(i), statistical.V[i].shape))


def test_the_statistical_linearisation_is_the_regression_over_the_spread(robots):
    """Robot 0's range-bearing: over a vanishing spread, its Jacobian and no added noise;
    over a wide one, the least-squares regression of the innovation h(x̂ + e) - h(x̂) on e
    and its residual's second moment, against an independent sampling (200,000 draws)."""
    xs = np.array([[0.0, 0.0, 0.3, 1.0, 3.0, 1.0, 0.0, 1.0]] * 2)
    rows = slice(5, 7)                                  # R1 after gps, odometry and (θ, v)
    tiny = [(np.broadcast_to(1e-10 * np.eye(8), (2, 8, 8)),) * 2] * 2
    jac = robots.jacobian(0, xs[0], 0)[rows]
    near = robots.linearize_statistically(xs, tiny)
    np.testing.assert_allclose(near.C[0][0, rows], jac, rtol=0, atol=1e-6)
    assert np.abs(near.V[0][0, rows, rows] - robots.noise(0)[rows, rows]).max() < 1e-12
    spread = spreads_of(8, 1, seed=3, scale=0.1)
    wide = robots.linearize_statistically(xs, spread)
    rng = np.random.default_rng(7)
    prior, deviation = spread[0][0][0], spread[0][1][0]
    e = rng.multivariate_normal(np.zeros(8), prior, 200_000)
    estimate = xs[0] + rng.multivariate_normal(np.zeros(8), deviation, 200_000)
    g = robots.innovation(0, robots.measure(0, estimate + e, 0), estimate, 0)[:, rows]
    C = np.linalg.lstsq(e, g, rcond=None)[0].T
    r = g - e @ C.T
    np.testing.assert_allclose(wide.C[0][0, rows], C, rtol=0, atol=0.03 * np.abs(C).max())
    added = wide.V[0][0, rows, rows] - robots.noise(0)[rows, rows]
    np.testing.assert_allclose(np.diag(added), np.mean(r**2, axis=0), rtol=0.1)
    assert added[1, 1] > 0.2 * robots.noise(0)[6, 6]     # the bearing's curvature: not small


def test_the_first_order_and_statistical_designs_are_kept_under_their_names(linear_game):
    _, result, sensing, _ = linear_game
    reg = sl.ConstantRegularization(0.5)
    first = design_about_nominal(result, sensing, np.eye(4), regularization=reg,
                                 linearization="first_order")
    assert first.linearization == "first_order"
    np.testing.assert_array_equal(first.observations.C[0], sensing.linearize(result.x).C[0])
    assert design_about_nominal(result, sensing, np.eye(4), regularization=reg,
                                linearization="statistical").linearization == "statistical"
    assert design_about_nominal(result, sensing, np.eye(4), regularization=reg,
                                linearization="iterated").linearization == "iterated"
    assert design_about_nominal(result, sensing, np.eye(4),
                                regularization=reg).linearization == "audited"
    with pytest.raises(SparseLQGError, match="linearization must be one of"):
        design_about_nominal(result, sensing, np.eye(4), regularization=reg,
                             linearization="second_order")


def test_the_nonlinear_game_is_kept_for_the_closed_loop():
    lq, result, sensing, _ = linear_case(T=5)
    reg = sl.ConstantRegularization(0.5)
    game = linear_nonlinear_game(lq)
    nl = design_about_nominal(result, sensing, np.eye(4), regularization=reg, game=game)
    assert nl.nonlinear_game is game and nl.horizon == 5 and nl.n_agents == 2
    assert design_about_nominal(result, sensing, np.eye(4), regularization=reg).nonlinear_game \
        is None
    other = NonlinearGame(game.dynamics, game.stage_costs, game.terminal_costs, horizon=6,
                          state_dims=[2, 2], control_dims=[1, 1], W=game.W)
    with pytest.raises(DimensionError, match="game has horizon, state_dims, control_dims"):
        design_about_nominal(result, sensing, np.eye(4), regularization=reg, game=other)
    noisier = NonlinearGame(game.dynamics, game.stage_costs, game.terminal_costs, horizon=5,
                            state_dims=[2, 2], control_dims=[1, 1], W=2 * game.W)
    with pytest.raises(SparseLQGError, match="game's W is not the W"):
        design_about_nominal(result, sensing, np.eye(4), regularization=reg, game=noisier)


def test_the_design_reads_the_lq_game_of_the_nominal(linear_game):
    """What the design reads of the game, A_t, B_t and W, are the linearised
    dynamics about the nominal: zero process noise in the game is zero there."""
    lq, result, sensing, _ = linear_game
    np.testing.assert_allclose(result.lq_game.A, lq.A, rtol=0, atol=1e-14)
    np.testing.assert_allclose(result.lq_game.B, lq.B, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(result.lq_game.W, lq.W)


# ---- errors ----

def test_bad_sensors_are_refused_naming_the_sensor():
    with pytest.raises(NotPositiveDefiniteError, match="sensor 'gps': noise is not positive"):
        Sensor("gps", lambda x, t: x[:2], np.diag([1.0, -1.0]))
    with pytest.raises(DimensionError, match="sensor 'b': angle row 2 is not a row of its 2"):
        Sensor("b", lambda x, t: x[:2], np.eye(2), angles=(2,))
    with pytest.raises(SparseLQGError, match="sensor 'gps': sigma must be positive"):
        gps((0, 1), sigma=0.0)
    with pytest.raises(DimensionError, match="sensor 'rb': target must name 2 state"):
        range_bearing((0, 1, 2), (3,), name="rb")
    with pytest.raises(SparseLQGError, match="sensor 'odometry': speed must be non-negative"):
        odometry(-1)
    with pytest.raises(DimensionError, match=r"sensors\[1\] is empty: agent 1 has no sensor"):
        NonlinearObservations([[gps()], []])
    with pytest.raises(SparseLQGError, match=r"sensors\[0\]\[1\] \(agent 0\) must be a Sensor"):
        NonlinearObservations([[gps(), "gps"]])
    with pytest.raises(SparseLQGError, match="agent 0 has two sensors named 'gps'"):
        NonlinearObservations([[gps(), gps((2, 3))]])


def test_a_sensor_that_fails_at_a_point_is_named_with_its_agent():
    x = np.zeros(4)
    wrong = NonlinearObservations([[gps()], [Sensor("sonar", lambda x, t: x[:3], np.eye(2))]])
    with pytest.raises(DimensionError, match="agent 1's sensor 'sonar': h.x, t. at t=0 returned "
                                             r"shape \(3,\), expected \(2,\) \(its noise is "
                                             "2 × 2\\)"):
        wrong.check_point(x)
    outside = NonlinearObservations([[gps((4, 5))]])
    with pytest.raises(SparseLQGError, match="agent 0's sensor 'gps': h.x, t. at t=0 fails: "
                                                "IndexError: state index 5 is beyond"):
        outside.check_point(x)
    infinite = NonlinearObservations([[Sensor("log", lambda x, t: 1 / x[:1], [[1.0]])]])
    with pytest.raises(NotFiniteError,
                       match="agent 0's sensor 'log': h.x, t. at t=0 is not finite"):
        infinite.check_point(x)


def test_a_sensor_undefined_along_the_nominal_names_the_step():
    sensing = NonlinearObservations([[gps()], [range_bearing((0, 1, 2), (3, 4), name="R0")]])
    xs = np.ones((6, 5))
    xs[:, 3] = 2.0
    xs[4, 3] = 1.0                # at t = 4 the target sits on the observer
    with pytest.raises(NotFiniteError, match="agent 1's sensor 'R0': the Jacobian of h at the "
                                             "nominal's step t=7 holds NaN"):
        sensing.linearize(xs, start=3)


def test_design_about_nominal_refuses_what_does_not_fit(linear_game):
    _, result, sensing, _ = linear_game
    reg = sl.ConstantRegularization(0.5)
    one = NonlinearObservations([[gps((0, 1))]])
    with pytest.raises(DimensionError, match="the game has 2 players but the sensing "
                                             "describes 1 agents"):
        design_about_nominal(result, one, np.eye(4), regularization=reg)
    with pytest.raises(SparseLQGError, match="needs an ILQResult"):
        design_about_nominal(result.lq_strategy, sensing, np.eye(4), regularization=reg)
    with pytest.raises(SparseLQGError, match="regularization is missing"):
        design_about_nominal(result, sensing, np.eye(4))
    with pytest.raises(DimensionError, match="prior_cov has shape"):
        design_about_nominal(result, sensing, np.eye(3), regularization=reg)
    from dataclasses import replace
    with pytest.warns(ScenarioWarning, match="the nominal did not converge"):
        design_about_nominal(replace(result, converged=False, reason="max_iterations"),
                             sensing, np.eye(4), regularization=reg)


def _branching_h(x, t):
    return x[:1] if x[0] > 0 else -x[:1]


@pytest.mark.parametrize("h, message", [
    (lambda x, t: 1 / 0, "fails: ZeroDivisionError: division by zero"),
    (_branching_h, "fails: TracerBoolConversionError: Attempted boolean conversion of traced "
                   "array with shape bool[]; the function is traced by JAX: branch with "
                   "jnp.where or jax.lax.cond, not if, and use jax.numpy, not numpy, on the state"),
    (lambda x, t: [x[0]], "returned a list, expected an array of shape (1,) (make one with "
                          "jnp.stack or jnp.array)"),
    (lambda x, t: x[:1].astype(int), "returned int64 values, expected real float64 ones (JAX "
                                     "cannot differentiate integers: write 0.0, not 0)"),
    (lambda x, t: x[:1] + 1j, "returned complex128 values, expected real float64 ones (the "
                              "state, the costs and the measurements are real)"),
], ids=["raises", "branches", "list", "int", "complex"])
def test_a_sensor_that_cannot_serve_is_named_with_its_agent_at_the_check(h, message):
    """Traced as the design traces it (a branch on the state passes an eager call)."""
    sensing = NonlinearObservations([[gps()], [Sensor("sonar", h, np.eye(1))]])
    with pytest.raises(SparseLQGError) as info:
        sensing.check_point(np.ones(4))
    assert str(info.value) == f"agent 1's sensor 'sonar': h(x, t) at t=0 {message}"


def test_a_step_index_beyond_int64_is_refused_naming_it():
    sensing = NonlinearObservations([[gps()]])
    with pytest.raises(SparseLQGError, match=r"check_point: t must be a non-negative integer "
                                             r"of at most 9223372036854775807 \(2\*\*63 - 1: "):
        sensing.check_point(np.ones(4), t=10**30)
    with pytest.raises(SparseLQGError, match="linearize: start must be a non-negative integer"):
        sensing.linearize(np.ones((3, 4)), start=-1)


def test_sensing_with_the_same_sensors_shares_their_compiled_functions(robots):
    """A NonlinearObservations of the same Sensor objects (an audit's candidate, a sweep's
    task) reuses each agent's compiled functions, and one that differs in agent 1's
    sensors only recompiles agent 1's: JAX compiles once per function object."""
    again = NonlinearObservations(robots.sensors)
    fewer = NonlinearObservations([robots.sensors[0], robots.sensors[1][:1]])
    for k in ("measure", "jacobian", "innovation"):
        assert getattr(again.kernels, k)[0] is getattr(robots.kernels, k)[0]
        assert getattr(again.kernels, k)[1] is getattr(robots.kernels, k)[1]
        assert getattr(fewer.kernels, k)[0] is getattr(robots.kernels, k)[0]
        assert getattr(fewer.kernels, k)[1] is not getattr(robots.kernels, k)[1]
    x = np.random.default_rng(3).uniform(-3, 3, size=(4, 8))
    np.testing.assert_array_equal(fewer.measure(1, x, 0), robots.measure(1, x, 0)[:, :2])
