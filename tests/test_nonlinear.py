"""Nonlinear games: iterative LQ games against independent mathematics.

An LQ game in nonlinear form against solve_feedback_nash, one player against
scipy's optimiser over the control sequence, JAX derivatives against finite
differences, the best-response certificate at convergence and on a perturbed
strategy, non-convergence reported, bad input named.
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize

pytest.importorskip("jax")

import sparselqg as sl  # noqa: E402
from sparselqg.errors import (  # noqa: E402
    DimensionError,
    MissingDependencyError,
    NotFiniteError,
    NotPositiveDefiniteError,
    ScenarioError,
)
from sparselqg.nonlinear import (  # noqa: E402
    ILQOptions,
    NonlinearGame,
    certify,
    discretize,
    receding_horizon,
    solve_ilq_game,
)
from sparselqg.nonlinear import scenarios as ns  # noqa: E402
from sparselqg.scenarios.formation import (  # noqa: E402
    CONSISTENT_DISPLACEMENTS,
    paper_reference,
)


def random_lq(seed=1, n=4, m=2, T=10):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    d = 0.1 * rng.standard_normal(n)
    Q, q, R, r, S = [], [], [], [], []
    for _ in range(2):
        M = rng.standard_normal((n, n))
        Q.append(M @ M.T)
        q.append(rng.standard_normal(n))
        Rm = rng.standard_normal((m, m))
        R.append(Rm @ Rm.T + np.eye(m))
        r.append(rng.standard_normal(m))
        S.append(0.1 * rng.standard_normal((n, m)))
    lq = sl.LQGame(A, B, Q, q, R, r, state_dims=[2, 2], control_dims=[1, 1], horizon=T, S=S,
                   drift=d)

    def stage(i):
        return lambda x, u, t: (0.5 * (x @ Q[i] @ x + 2 * x @ S[i] @ u + u @ R[i] @ u)
                                + q[i] @ x + r[i] @ u)
    game = NonlinearGame(lambda x, u, t: A @ x + B @ u + d, [stage(0), stage(1)],
                         [lambda x, t, i=i: 0.5 * x @ Q[i] @ x + q[i] @ x for i in range(2)],
                         state_dims=[2, 2], control_dims=[1, 1], horizon=T)
    return lq, game, rng.standard_normal(n)


@pytest.fixture(scope="module")
def lq_case():
    lq, game, x0 = random_lq()
    return lq, game, x0, solve_ilq_game(game, x0, trust_region=1e9)


def test_an_lq_game_converges_in_one_step_to_the_nash_strategy(lq_case):
    lq, _, _, result = lq_case
    exact = sl.solve_feedback_nash(lq)
    Gamma, alpha = result.absolute_strategy()
    assert result.converged and result.iterations == 2      # one step, one check
    assert result.history[0].step == 1.0
    np.testing.assert_allclose(Gamma, exact.Gamma, rtol=0, atol=1e-10)
    np.testing.assert_allclose(alpha, exact.alpha, rtol=0, atol=1e-10)
    assert not result.regularized


def test_the_certificate_of_the_lq_solution_is_zero_and_a_perturbed_one_is_not(lq_case):
    _, game, x0, result = lq_case
    good = certify(game, x0, result)
    assert good.worst < 1e-10 and good.stationarity.max() < 1e-9
    bad = certify(game, x0, replace(result, u=result.u + 0.3))
    assert bad.worst > 1e-2 and bad.stationarity.max() > 1.0


def test_the_compiled_nash_recursion_is_the_python_one(lq_case):
    """The compiled twin that the iterative LQ games use: the same strategy and value
    functions to round-off (noise, cross terms and drift included), and where it
    cannot settle a game (a failed second-order condition) the Python recursion's
    error."""
    from conftest import random_game
    lq = lq_case[0]
    noisy = random_game(np.random.default_rng(4))
    for game in (lq, noisy):
        python = sl.solve_feedback_nash(game)
        compiled = sl.solve_feedback_nash(game, engine="compiled")
        for a, b in zip(python[:5], compiled[:5], strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.abs(a).max())
        assert compiled.game_fingerprint == python.game_fingerprint
    unbounded = sl.LQGame(np.eye(2), np.eye(2), [-np.eye(2)] * 2, np.zeros((2, 2)),
                          [0.1 * np.eye(2)] * 2, np.zeros((2, 2)), state_dims=[1, 1],
                          control_dims=[1, 1], horizon=5)
    with pytest.raises(NotPositiveDefiniteError) as python_error:
        sl.solve_feedback_nash(unbounded)
    with pytest.raises(NotPositiveDefiniteError, match=str(python_error.value)[:40]):
        sl.solve_feedback_nash(unbounded, engine="compiled")


def jax_nash(game):
    from sparselqg.nonlinear.nash_jax import nash_recursion
    bounds = tuple(int(b) for b in np.concatenate([[0], np.cumsum(game.control_dims)]))
    return nash_recursion(game.A, game.B, game.Q, game.q, game.R, game.r, game.S, game.d,
                          game.W, game.c, bounds)


def test_the_jax_nash_recursion_is_the_python_one(lq_case):
    """The JAX twin that the iterative LQ games' compiled iteration runs: the Python
    recursion's strategy and value functions to ~1e-12 (cross weights and drift; noise,
    constants and cross control blocks), and, where a second-order condition fails,
    not settled (the Python recursion then names the failure)."""
    from conftest import game_from_data, random_game_data
    full = game_from_data(random_game_data(np.random.default_rng(5), 3, 6))
    for game in (lq_case[0], full):
        python = sl.solve_feedback_nash(game)
        *twin, settled = jax_nash(game)
        assert bool(settled)
        for a, b in zip(python[:5], twin, strict=True):
            np.testing.assert_allclose(np.asarray(b), a, rtol=1e-12,
                                       atol=1e-12 * np.abs(a).max())
    unbounded = sl.LQGame(np.eye(2), np.eye(2), [-np.eye(2)] * 2, np.zeros((2, 2)),
                          [0.1 * np.eye(2)] * 2, np.zeros((2, 2)), state_dims=[1, 1],
                          control_dims=[1, 1], horizon=5)
    assert not bool(jax_nash(unbounded)[-1])


@pytest.mark.parametrize("damping, level", [(0.0, 0), (0.5, 2), (0.0, 7)])
def test_one_compiled_iteration_is_the_lq_game_of_linearized_game_and_its_rollouts(
        damping, level):
    """Kernels.iterate, the solver's one compiled call an iteration: the strategy of
    ilq.linearized_game's LQ game (second-order term, held damping, the control-block
    damping of DAMPINGS[level], the last level projected onto the PSD cone) by the
    Python recursion, and the rollouts of every step size at once."""
    from sparselqg.nonlinear import ilq
    scenario = ns.unicycle_example(horizon=12)
    game, x0 = scenario.game, scenario.x0
    times = np.arange(game.horizon + 1)
    rng = np.random.default_rng(7)
    us = 0.3 * rng.standard_normal((game.horizon, game.n_controls))
    xs = np.asarray(game.kernels.rollout(x0, np.zeros((13, 4)), us, np.zeros((12, 2, 4)),
                                         np.zeros((12, 2)), 0.0, times)[0])
    gains = 0.1 * rng.standard_normal((12, 2, 4))
    levels = np.array([*ilq.DAMPINGS, 1e-6])
    steps = np.array([1.0, 0.5, 0.25])
    (Gamma, alpha, solved_level, settled, costs, new_xs, _, within,
     itself) = game.kernels.iterate(x0, xs, us, times, gains, True, damping, levels, level,
                                    steps, 1e9)
    approximation, curvature = game.kernels.second_order(xs, us, times, gains)
    # the approximation it returns, for the result's LQ game, carries the curvature in H
    np.testing.assert_allclose(np.asarray(itself.H),
                               np.asarray(approximation.H) + np.asarray(curvature),
                               rtol=1e-12, atol=1e-12)
    convexify = level == len(ilq.DAMPINGS)
    lq = ilq.linearized_game(game, approximation, curvature=curvature, convexify=convexify,
                             regularization=levels[level], damping=damping)
    exact = sl.solve_feedback_nash(lq)
    assert bool(settled) and int(solved_level) == level and bool(np.all(within))
    np.testing.assert_allclose(np.asarray(Gamma), exact.Gamma, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(alpha), exact.alpha, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(costs), lq.c.sum(axis=1), rtol=1e-12)
    for step, new_x in zip(steps, new_xs, strict=True):
        one = game.kernels.rollout(x0, xs, us, exact.Gamma, exact.alpha, step, times)[0]
        np.testing.assert_allclose(np.asarray(new_x), np.asarray(one), rtol=1e-9, atol=1e-9)


def unicycle_dxdt(x, u, time):
    import jax.numpy as jnp
    return jnp.stack([x[3] * jnp.cos(x[2]), x[3] * jnp.sin(x[2]), u[0], u[1]])


def test_one_player_nominal_is_the_open_loop_optimum_of_scipy():
    import jax
    import jax.numpy as jnp
    T, dt = 15, 0.1
    f = discretize(unicycle_dxdt, dt)
    goal = jnp.array([1.0, 2.0, 0.0, 0.0])

    def stage(x, u, t):
        return 0.5 * jnp.sum((x[:2] - goal[:2])**2) + 0.5 * jnp.sum(u**2)

    def terminal(x, t):
        return 5.0 * jnp.sum((x - goal)**2)
    game = NonlinearGame(f, [stage], [terminal], state_dims=[4], control_dims=[2], horizon=T)
    x0 = np.array([0.0, 0.0, 0.3, 1.0])
    result = solve_ilq_game(game, x0, tolerance=1e-10)
    assert result.converged

    def total(flat):
        def one(x, inputs):
            u, t = inputs
            return f(x, u, t), stage(x, u, t)
        last, costs = jax.lax.scan(one, jnp.asarray(x0), (flat.reshape(T, 2), jnp.arange(T)))
        return jnp.sum(costs) + terminal(last, T)
    value = jax.jit(total)
    grad = jax.jit(jax.grad(total))
    best = scipy.optimize.minimize(lambda v: float(value(v)), np.zeros(2 * T),
                                   jac=lambda v: np.asarray(grad(v)), method="BFGS",
                                   options={"gtol": 1e-11, "maxiter": 2000})
    np.testing.assert_allclose(result.u.ravel(), best.x, rtol=0, atol=1e-6)


def finite_difference_check(game, x, u, t=1):
    """JAX's linearisation and quadraticisation against central differences."""
    kern = game.kernels
    n, m, T = game.n_states, game.n_controls, game.horizon
    xs = np.tile(x, (T + 1, 1))
    us = np.tile(u, (T, 1))
    times = np.arange(T + 1)
    A, B, _, H, g, _, HT, gT, _ = (np.asarray(a) for a in kern.approximate(xs, us, times))
    import jax
    z = np.concatenate([x, u])
    h = 1e-5
    dynamics = jax.jit(game.dynamics)

    def f(z):
        return np.asarray(dynamics(z[:n], z[n:], t))
    J = np.column_stack([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(n + m)])
    np.testing.assert_allclose(np.hstack([A[t], B[t]]), J, rtol=1e-6, atol=1e-6)
    for i, lc in enumerate(game.stage_costs):
        lc = jax.jit(lc)

        def cost(z, lc=lc):
            return float(lc(z[:n], z[n:], t))

        def grad(z, cost=cost):
            return np.array([(cost(z + h * e) - cost(z - h * e)) / (2 * h) for e in np.eye(n + m)])
        np.testing.assert_allclose(g[i, t], grad(z), rtol=1e-5, atol=1e-5)
        Hfd = np.column_stack([(grad(z + 1e-4 * e) - grad(z - 1e-4 * e)) / 2e-4
                               for e in np.eye(n + m)])
        # second differences of a cost whose gradient is ~100: accurate to ~1e-2
        np.testing.assert_allclose(H[i, t], Hfd, rtol=1e-3, atol=1e-2)
    for i, tc in enumerate(game.terminal_costs):
        def cost(x, tc=tc):
            return float(tc(x, T))
        fd = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in np.eye(n)])
        np.testing.assert_allclose(gT[i], fd, rtol=1e-5, atol=1e-5)
        assert np.all(np.isfinite(HT[i]))


def formation(horizon=30):
    return ns.unicycle_formation(paper_reference(horizon + 20, 0.05), CONSISTENT_DISPLACEMENTS,
                                 horizon=horizon)


@pytest.mark.parametrize("name", ["unicycle", "formation", "intersection"])
def test_jax_derivatives_match_finite_differences(name):
    rng = np.random.default_rng(3)
    scenario = {"unicycle": lambda: ns.unicycle_example(horizon=3),
                "formation": lambda: formation(3),
                "intersection": lambda: ns.intersection(horizon=3)}[name]()
    x = scenario.x0 + 0.1 * rng.standard_normal(scenario.x0.shape)
    if name == "intersection":        # the cars near each other: proximity costs active
        x[5:7] = x[0:2] + np.array([1.0, 3.0])
    finite_difference_check(scenario.game, x, 0.3 * rng.standard_normal(scenario.game.n_controls))


def test_an_unsolvable_lq_game_is_named_from_the_iteration_s_own_approximation():
    """Where the compiled Nash recursion settles no level (a cost whose Hessian is NaN at
    the nominal), the package's recursion names the failure from the approximation the
    compiled iteration made: no second program is traced (in a receding-horizon run, a
    new program is a stall of many seconds)."""
    import jax.numpy as jnp
    game = NonlinearGame(lambda x, u, t: x + u, [lambda x, u, t: jnp.sqrt(x @ x) + u @ u],
                         [lambda x, t: x @ x], state_dims=[1], control_dims=[1], horizon=3)
    with pytest.raises(sl.SparseLQGError, match="the LQ game about the initial nominal cannot "
                                                r"be solved: Q\[0\] at t=0 holds NaN or inf"):
        solve_ilq_game(game, np.zeros(1))
    assert game.kernels.second_order._cache_size() == 0
    assert game.kernels.approximate._cache_size() == 0


def test_an_iteration_the_compiled_recursion_cannot_settle_goes_to_the_package_s(
        monkeypatch):
    """Where the compiled Nash recursion settles no level (its conditioning test is ten
    times stricter than the package's), the package's recursion solves the same LQ game
    and the line search rolls out one step size at a time: the same solve (a receding
    intersection re-solve stopped here, not converged, before)."""
    from sparselqg.nonlinear import ilq
    scenario = ns.unicycle_example(horizon=20)
    compiled = solve_ilq_game(scenario.game, scenario.x0)
    solve_compiled = ilq._solve_iteration

    def unsettled(*arguments):
        outcome, _ = solve_compiled(*arguments)
        return outcome[6], len(ilq.DAMPINGS)        # its approximation, as if unsettled
    monkeypatch.setattr(ilq, "_solve_iteration", unsettled)
    handed = solve_ilq_game(scenario.game, scenario.x0)
    assert compiled.converged and handed.converged, handed.reason
    assert handed.iterations == compiled.iterations
    np.testing.assert_allclose(handed.x, compiled.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(handed.Gamma, compiled.Gamma, rtol=1e-8, atol=1e-9)


def test_a_game_of_subsystems_is_the_joint_game_differentiated_block_by_block():
    """dynamics as one function per player's subsystem (the intersection's cars and
    pedestrian) gives the Jacobians and the DDP term of the same joint dynamics
    differentiated whole (zero off the blocks), and the same solve."""
    scenario = ns.intersection(horizon=6)
    blocks = scenario.game
    assert blocks.subsystems is not None and len(blocks.subsystems) == 3
    joint = NonlinearGame(blocks.dynamics, blocks.stage_costs, blocks.terminal_costs,
                          state_dims=blocks.state_dims, control_dims=blocks.control_dims,
                          horizon=blocks.horizon)
    rng = np.random.default_rng(11)
    times = np.arange(7)
    us = 0.3 * rng.standard_normal((6, 6))
    xs = np.asarray(joint.kernels.rollout(scenario.x0, np.zeros((7, 14)), us,
                                          np.zeros((6, 6, 14)), np.zeros((6, 6)), 0.0,
                                          times)[0])
    gains = 0.1 * rng.standard_normal((6, 6, 14))
    (approx_b, curv_b), (approx_j, curv_j) = (
        game.kernels.second_order(xs, us, times, gains) for game in (blocks, joint))
    assert np.abs(np.asarray(curv_j)).max() > 1e-3      # the term is there to compare
    for name in ("A", "B", "drift", "H", "g", "c"):
        np.testing.assert_allclose(np.asarray(getattr(approx_b, name)),
                                   np.asarray(getattr(approx_j, name)), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(curv_b), np.asarray(curv_j), rtol=1e-12, atol=1e-12)
    solved_b, solved_j = (solve_ilq_game(game, scenario.x0) for game in (blocks, joint))
    assert solved_b.converged and solved_b.iterations == solved_j.iterations
    np.testing.assert_allclose(solved_b.x, solved_j.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(solved_b.Gamma, solved_j.Gamma, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("name", ["unicycle", "formation"])
def test_the_certificate_is_near_zero_at_convergence_and_not_when_perturbed(name):
    scenario = ns.unicycle_example(horizon=50) if name == "unicycle" else formation(30)
    result = solve_ilq_game(scenario.game, scenario.x0, max_iterations=300, certify=True)
    assert result.converged, result.reason
    assert result.certificate.worst < 1e-6
    assert result.certificate.stationarity.max() < 1e-4
    perturbed = replace(result, u=result.u + 0.2)
    assert certify(scenario.game, scenario.x0, perturbed).worst > 1e-3


@pytest.mark.slow
def test_the_unicycle_example_converges_at_its_full_horizon():
    """iLQGames.jl's README example at T = 200: the second-order dynamics terms make
    the last iterations quadratic (the Gauss-Newton iteration needed > 300; with the
    line search's shorter first steps after a rise of max|α|, ~62)."""
    scenario = ns.unicycle_example(horizon=200)
    result = solve_ilq_game(scenario.game, scenario.x0, certify=True)
    assert result.converged, result.reason
    assert result.iterations <= 80
    assert np.all(np.diff([h.feedforward for h in result.history[-4:]]) < 0)
    assert result.certificate.worst < 1e-6
    assert (result.certificate.stationarity / np.abs(result.certificate.costs)).max() < 1e-6


def test_ilqgames_stopping_rule_stops_once_a_step_moves_the_nominal_little():
    """stop_state_change: ilqgames' rule (no state of successive nominals moving more
    than 0.1), looser than max|α| ≤ tolerance: fewer iterations, converged, the reason
    naming the rule; the options as an ILQOptions are the keywords (issue 29)."""
    scenario = ns.unicycle_example(horizon=60)
    game, x0 = scenario.game, scenario.x0
    tight = solve_ilq_game(game, x0)
    loose = solve_ilq_game(game, x0, options=ILQOptions(stop_state_change=0.1))
    assert tight.converged and loose.converged, (tight.reason, loose.reason)
    assert loose.reason.startswith("converged: the step moved the nominal by ")
    assert float(loose.reason.rsplit(" by ", 1)[1].split()[0]) <= 0.1
    assert loose.iterations < tight.iterations
    assert loose.history[-1].feedforward > loose.tolerance
    keywords = solve_ilq_game(game, x0, stop_state_change=0.1)
    np.testing.assert_array_equal(keywords.x, loose.x)
    assert keywords.iterations == loose.iterations


@pytest.mark.slow
def test_the_intersection_at_a_short_horizon_converges_and_is_certified():
    scenario = ns.intersection(horizon=25)
    result = solve_ilq_game(scenario.game, scenario.x0, certify=True)
    assert result.converged, result.reason
    assert result.certificate.worst < 1e-6
    perturbed = replace(result, u=result.u + 0.5)
    assert certify(scenario.game, scenario.x0, perturbed).worst > 1e-3


@pytest.mark.slow
def test_the_intersection_in_ilqgames_counting_converges_undamped_and_is_certified():
    """The anchor's own problem (100 states, 99 control steps, the goal window), from
    zero controls with no damping given, converges to an undamped fixed point certified
    against its gains (an undamped iteration cycles there if the schedule's floor is
    dropped while max|α| is still large)."""
    scenario = ns.intersection(horizon=100, convention="ilqgames")
    result = solve_ilq_game(scenario.game, scenario.x0, max_iterations=300, certify=True)
    assert result.converged, result.reason
    assert result.damping == 0.0 and result.undamped_residual <= result.tolerance
    assert np.abs(result.x[:, [3, 8]]).max() < 1.0
    assert result.certificate.worst < 1e-6


@pytest.mark.slow
def test_the_intersection_converges_undamped_at_ilqgames_horizon_and_is_certified():
    """ilqgames' example at its 10 s horizon (T = 100), from zero controls, with no
    damping given: the automatic schedule damps the early iterations and ends at an
    undamped fixed point (Γ, α the undamped LQ game's), certified against those
    gains, its steering angles within the scenario's limit (1 rad, penalised beyond).
    With ilqgames' damping held (1.0) the answer is another point: its undamped
    residual says so."""
    scenario = ns.intersection(horizon=100)
    result = solve_ilq_game(scenario.game, scenario.x0, max_iterations=300, certify=True)
    assert result.converged, result.reason
    assert result.damping == 0.0 and result.history[-1].damping == 0.0
    assert result.undamped_residual <= result.tolerance
    assert max(h.damping for h in result.history) > 0       # the schedule did damp
    assert np.abs(result.x[:, [3, 8]]).max() < 1.0
    assert result.certificate.worst < 1e-6
    assert (result.certificate.stationarity / np.abs(result.certificate.costs)).max() < 1e-8
    damped = solve_ilq_game(scenario.game, scenario.x0, damping=1.0, max_iterations=300)
    assert damped.converged and damped.damping == 1.0
    assert damped.undamped_residual > 1e-3


def test_a_held_damping_moves_a_feedback_equilibrium_and_the_result_says_so(lq_case):
    """Damping changes Γ, and the players' feedback first-order conditions read the
    others' Γ: held in every iteration, it converges to a fixed point of the damped LQ
    games, not of the undamped one (the LQ game's exact Nash strategy)."""
    lq, game, x0, exact = lq_case
    assert exact.damping == 0.0 and exact.undamped_residual <= 1e-10
    damped = solve_ilq_game(game, x0, damping=1.0, trust_region=1e9, max_iterations=300)
    assert damped.converged and damped.damping == 1.0
    assert damped.undamped_residual > 1e-3
    assert np.abs(damped.u - exact.u).max() > 1e-3


def test_the_automatic_damping_schedule_rises_on_failure_and_switches_off_near_the_answer():
    from sparselqg.nonlinear import ilq
    first, up = ilq.DAMPING_FIRST, ilq.DAMPING_UP
    assert ilq._next_damping(0.0, False, 5.0) == first
    assert ilq._next_damping(first, False, 5.0) == up * first
    assert ilq._next_damping(ilq.DAMPING_LARGEST, False, 5.0) == ilq.DAMPING_LARGEST
    assert ilq._next_damping(first, True, 5.0) == ilq.DAMPING_DOWN * first
    assert ilq._next_damping(first, True, ilq.DAMPING_OFF) == 0.0       # near the answer
    below_floor = 0.9 * ilq.DAMPING_FLOOR / ilq.DAMPING_DOWN
    assert ilq._next_damping(below_floor, True, 5.0) == ilq.DAMPING_FLOOR   # held, far off
    assert ilq._next_damping(below_floor, True, ilq.DAMPING_HELD) == 0.0
    assert ilq._next_damping(0.0, True, 5.0) == 0.0


def goal_stages(scenario):
    """The stages t = 0..T (T the terminal one) whose cost carries the goal term: where
    the same state and control cost more than at t = 0 (the goal is the costs' only
    time-varying term)."""
    game, x, u = scenario.game, scenario.x0, np.zeros(6)
    base = float(game.stage_costs[0](x, u, 0))
    costs = [float(game.stage_costs[0](x, u, t)) for t in range(game.horizon)]
    costs.append(float(game.terminal_costs[0](x, game.horizon)))
    return [t for t, cost in enumerate(costs) if cost > base + 1.0]


def test_the_intersection_in_ilqgames_convention_counts_states_and_its_goal_window():
    """ilqgames' horizon counts states: 25 states are T = 24 control steps, the goal in
    its last 0.5 s, the 5 stages 20-24 (the last our terminal one); ours counts control
    steps, T = 25, the goal on the 6 stages 20-25 (issue 29, item 1)."""
    ours = ns.intersection(horizon=25)
    theirs = ns.intersection(horizon=25, convention="ilqgames")
    assert ours.game.horizon == 25 and theirs.game.horizon == 24
    assert goal_stages(ours) == list(range(20, 26))
    assert goal_stages(theirs) == list(range(20, 25))
    assert theirs.params["convention"] == "ilqgames" and ours.params["convention"] == "sparselqg"
    with pytest.raises(ScenarioError, match="convention must be one of"):
        ns.intersection(horizon=25, convention="C++")
    with pytest.raises(ScenarioError, match="at least 2 states"):
        ns.intersection(horizon=1, convention="ilqgames")


def test_the_intersection_penalises_steering_beyond_its_limit():
    """½·100·(|φ| - limit)² beyond the limit, on each car; None: ilqgames' costs."""
    bounded, free = ns.intersection(horizon=3), ns.intersection(horizon=3, steering_limit=None)
    x, u = bounded.x0.copy(), np.zeros(6)
    x[3], x[8] = 1.5, -1.25
    for i, extra in enumerate((0.5 * 100 * 0.5**2, 0.5 * 100 * 0.25**2, 0.0)):
        difference = (bounded.game.stage_costs[i](x, u, 0) - free.game.stage_costs[i](x, u, 0))
        assert float(difference) == pytest.approx(extra, rel=1e-12)
    x[3], x[8] = 0.9, -0.9
    assert float(bounded.game.stage_costs[0](x, u, 0)) == float(free.game.stage_costs[0](x, u, 0))
    assert bounded.params["steering_limit"] == 1.0 and free.params["steering_limit"] is None


def test_non_convergence_is_reported_not_hidden():
    scenario = ns.unicycle_example(horizon=50)
    result = solve_ilq_game(scenario.game, scenario.x0, max_iterations=2)
    assert not result.converged
    assert result.reason == "max_iterations = 2 reached"
    assert result.iterations == 2
    # the strategy returned is the one about the nominal returned
    assert result.x.shape == (51, 4) and np.isfinite(result.alpha).all()


def test_a_time_budget_stops_the_solve_with_its_best_iterate():
    """An anytime solve (a receding horizon's re-solve): past its time budget no
    iteration starts, the result is not converged and says so, and whatever stops a
    solve short, it returns the iterate of the smallest max|α| seen."""
    scenario = ns.unicycle_example(horizon=50)
    result = solve_ilq_game(scenario.game, scenario.x0, time_budget=1e-9)
    assert not result.converged and result.reason == "time_budget = 1e-09 s reached"
    assert result.iterations == 0
    short = solve_ilq_game(scenario.game, scenario.x0, max_iterations=4)
    assert not short.converged
    assert np.abs(short.alpha).max() <= min(h.feedforward for h in short.history) + 1e-9
    run = receding_horizon(scenario.game, scenario.x0, 2, time_budget=1e-9)
    assert not run.converged and len(run.solves) == 2


def test_receding_horizon_warm_starts_converge():
    scenario = ns.unicycle_example(horizon=50)
    run = receding_horizon(scenario.game, scenario.x0, 3, max_iterations=300)
    assert run.converged
    assert run.x.shape == (4, 4) and run.u.shape == (3, 2)
    assert max(run.iterations[1:]) < run.iterations[0]
    np.testing.assert_allclose(run.x[1], np.asarray(scenario.game.kernels.step(
        scenario.x0, run.solves[0].control(0, scenario.x0), 0)))


def test_bad_functions_are_named():
    f = discretize(unicycle_dxdt, 0.1)
    good = [lambda x, u, t: x @ x + u @ u]
    term = [lambda x, t: x @ x]
    short = NonlinearGame(lambda x, u, t: x[:3], good, term, state_dims=[4], control_dims=[2],
                          horizon=3)
    with pytest.raises(DimensionError, match=r"dynamics f\(x0, u, 0\) returned shape \(3,\)"):
        solve_ilq_game(short, np.ones(4))
    nan = NonlinearGame(f, [lambda x, u, t: x[0] * np.nan], term, state_dims=[4],
                        control_dims=[2], horizon=3)
    with pytest.raises(NotFiniteError, match=r"stage_costs\[0\]\(x0, u, 0\) is not finite"):
        solve_ilq_game(nan, np.ones(4))
    with pytest.raises(DimensionError, match="stage_costs has 2 functions, expected 1"):
        NonlinearGame(f, good * 2, term, state_dims=[4], control_dims=[2], horizon=3)
    with pytest.raises(DimensionError, match=r"x0 has shape \(3,\), expected \(4,\)"):
        solve_ilq_game(NonlinearGame(f, good, term, state_dims=[4], control_dims=[2],
                                     horizon=3), np.ones(3))


def test_without_jax_the_error_says_how_to_install(monkeypatch):
    from sparselqg.nonlinear import _jax
    monkeypatch.setitem(sys.modules, "jax", None)
    with pytest.raises(MissingDependencyError, match=r'pip install "sparselqg\[nonlinear\]"'):
        _jax.require_jax()


# ---- every user function's failure named at the check point (issue 28, item 9) ----

def tiny_game(dynamics=None, stage=None, terminal=None):
    """One player, two states, one control, T = 2: the smallest game to check inputs on."""
    import jax.numpy as jnp
    return NonlinearGame(dynamics or (lambda x, u, t: x + jnp.concatenate([u, u])),
                         [stage or (lambda x, u, t: x @ x + u @ u)],
                         [terminal or (lambda x, t: x @ x)],
                         state_dims=[2], control_dims=[1], horizon=2)


def _branching(x, u, t):
    return x if x[0] > 0 else -x


@pytest.mark.parametrize("game, message", [
    (lambda jnp: tiny_game(dynamics=lambda x, u, t: jnp.array([1, 2])),
     "dynamics f(x0, u, 0) returned int64 values, expected real float64 ones (JAX cannot "
     "differentiate integers: write 0.0, not 0)"),
    (lambda jnp: tiny_game(dynamics=lambda x, u, t: [x[0], x[1]]),
     "dynamics f(x0, u, 0) returned a list, expected an array of shape (2,) (make one with "
     "jnp.stack or jnp.array)"),
    (lambda jnp: tiny_game(dynamics=lambda x, u, t: x + 1j),
     "dynamics f(x0, u, 0) returned complex128 values, expected real float64 ones (the state, "
     "the costs and the measurements are real)"),
    (lambda jnp: tiny_game(dynamics=_branching),
     "dynamics f(x0, u, 0) fails: TracerBoolConversionError: Attempted boolean conversion of "
     "traced array with shape bool[]; the function is traced by JAX: branch with jnp.where or "
     "jax.lax.cond, not if, and use jax.numpy, not numpy, on the state"),
    (lambda jnp: tiny_game(stage=lambda x, u, t: jnp.int32(3)),
     "player 0's stage cost stage_costs[0](x0, u, 0) returned int32 values, expected real "
     "float64 ones (JAX cannot differentiate integers: write 0.0, not 0)"),
    (lambda jnp: tiny_game(stage=lambda x, u, t: 1 / 0),
     "player 0's stage cost stage_costs[0](x0, u, 0) fails: ZeroDivisionError: division by zero"),
    (lambda jnp: tiny_game(terminal=lambda x, t: 0),
     "player 0's terminal cost terminal_costs[0](x0, T) returned int64 values, expected real "
     "float64 ones (JAX cannot differentiate integers: write 0.0, not 0)"),
], ids=["int-dynamics", "list-dynamics", "complex-dynamics", "branching-dynamics",
        "int32-cost", "raising-cost", "int-terminal-cost"])
def test_a_user_function_that_cannot_serve_is_named_in_one_error(game, message):
    import jax.numpy as jnp
    with pytest.raises(sl.SparseLQGError) as info:
        solve_ilq_game(game(jnp), np.ones(2))
    assert str(info.value) == message


@pytest.mark.parametrize("option, message", [
    ({"damping": True}, "solve_ilq_game: damping must be a non-negative number, got True"),
    ({"tolerance": True}, "solve_ilq_game: tolerance must be a positive number, got True"),
    ({"time_budget": 0}, "solve_ilq_game: time_budget must be a positive number, got 0"),
    ({"certify": "yes"}, "solve_ilq_game: certify must be True or False, got 'yes'"),
    ({"certify": 1}, "solve_ilq_game: certify must be True or False, got 1"),
    ({"start": 10**30}, "solve_ilq_game: start must be a non-negative integer of at most "
                        "9223372036854775805 (2**63 - 1 - 2: the step indices are int64), got "
                        f"{10**30}"),
    ({"start": True}, "solve_ilq_game: start must be a non-negative integer of at most "
                      "9223372036854775805 (2**63 - 1 - 2: the step indices are int64), got True"),
    ({"max_iterations": 2.0}, "solve_ilq_game: max_iterations must be a positive integer, "
                              "got 2.0"),
    ({"initial_controls": np.ones((2, 1)) * 1j},
     "solve_ilq_game: initial_controls must hold real numbers, got an array of complex "
     "numbers"),
    ({"stop_state_change": -0.1},
     "solve_ilq_game: stop_state_change must be a positive number, got -0.1"),
    ({"second_order": "no"}, "solve_ilq_game: second_order must be True or False, got 'no'"),
    ({"max_iteration": 3}, "solve_ilq_game: unknown option 'max_iteration' (the options: "
                           "max_iterations, tolerance, trust_region, max_halvings, "
                           "regularization, damping, time_budget, stop_state_change, "
                           "second_order)"),
    ({"options": {"tolerance": 1e-3}},
     "solve_ilq_game: options must be an ILQOptions, got dict"),
])
def test_options_of_the_wrong_kind_are_refused(option, message):
    with pytest.raises(sl.SparseLQGError) as info:
        solve_ilq_game(tiny_game(), np.ones(2), **option)
    assert str(info.value).startswith(message)


def test_receding_horizon_checks_its_start_and_its_game():
    with pytest.raises(sl.SparseLQGError, match="receding_horizon: start must be a non-negative "
                                                "integer of at most 9223372036854775802 "):
        receding_horizon(tiny_game(), np.ones(2), 3, start=2**63 - 4)
    with pytest.raises(sl.SparseLQGError, match="receding_horizon needs a NonlinearGame"):
        receding_horizon("game", np.ones(2), 3)


def test_certify_checks_its_arguments_and_refuses_a_non_finite_certificate():
    game = tiny_game()
    result = solve_ilq_game(game, np.ones(2))
    with pytest.raises(sl.SparseLQGError, match="certify needs a NonlinearGame, got str"):
        certify("game", np.ones(2), result)
    with pytest.raises(DimensionError, match=r"x0 has shape \(3,\), expected \(2,\)"):
        certify(game, np.ones(3), result)
    with pytest.raises(sl.SparseLQGError, match="certify: max_iterations must be a positive "
                                                "integer, got True"):
        certify(game, np.ones(2), result, max_iterations=True)
    with pytest.raises(DimensionError, match=r"certify: result.Gamma has shape \(2, 1, 3\), "
                                             r"expected \(2, 1, 2\)"):
        certify(game, np.ones(2), replace(result, Gamma=np.zeros((2, 1, 3))))
    with pytest.raises(NotFiniteError, match="certify: result.alpha at t=1 holds NaN"):
        certify(game, np.ones(2), replace(result, alpha=np.array([[0.0], [np.nan]])))
    with pytest.raises(sl.SparseLQGError, match="certify: result must be an ILQResult .* got "
                                                "NashStrategy without x, u, start"):
        certify(game, np.ones(2), result.lq_strategy)
    # finite numbers whose cost overflows after the first step: nothing to certify
    huge = result.u.copy()
    huge[1] = 1e200
    with pytest.raises(NotFiniteError, match="certify: player 0's cost under the strategy is "
                                             "not finite \\(inf\\)"):
        certify(game, np.ones(2), replace(result, u=huge))


def test_the_check_point_is_at_the_solve_s_own_step_index():
    """A function that fails only from step 5 on is named at start = 5, with that step."""
    import jax.numpy as jnp
    late = tiny_game(dynamics=lambda x, u, t: x * jnp.sqrt(4.0 - t) + jnp.concatenate([u, u]))
    assert solve_ilq_game(late, np.ones(2), max_iterations=1).start == 0
    with pytest.raises(NotFiniteError, match=r"^dynamics f\(x0, u, 5\) is not finite"):
        solve_ilq_game(late, np.ones(2), start=5)
    with pytest.raises(NotFiniteError, match=r"^dynamics f\(x0, u, 5\) is not finite"):
        receding_horizon(late, np.ones(2), 1, start=5)


CACHED_SOLVE = """
import hashlib
import jax.numpy as jnp, numpy as np
from sparselqg.nonlinear import NonlinearGame, solve_ilq_game
game = NonlinearGame(lambda x, u, t: x + jnp.concatenate([u, u]), [lambda x, u, t: x @ x + u @ u],
                     [lambda x, t: x @ x], state_dims=[2], control_dims=[1], horizon=2)
result = solve_ilq_game(game, np.ones(2))
print(result.converged, hashlib.sha256(result.x.tobytes() + result.Gamma.tobytes()).hexdigest())
"""


@pytest.mark.slow
def test_compiled_programs_are_cached_in_the_user_cache_folder_unless_opted_out(tmp_path):
    """A second process finds the first one's programs (JAX's persistent cache, in
    $XDG_CACHE_HOME/sparselqg/jax by default) and the iteration's program as the first
    exported it (read, not exported again), and answers the same bits as a process
    that traced everything itself; SPARSELQG_JAX_CACHE=0 leaves both off."""
    import os
    import subprocess
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    cached = tmp_path / "cache" / "sparselqg" / "jax"
    answers, saved = [], []
    for opt_out in ("0", "1", "1"):
        run = subprocess.run([sys.executable, "-c", CACHED_SOLVE], capture_output=True,
                             text=True, env={**env, "SPARSELQG_JAX_CACHE": opt_out}, check=False)
        converged, answer = run.stdout.split()
        assert converged == "True", run.stderr
        answers.append(answer)
        assert cached.is_dir() == (opt_out == "1")
        if opt_out == "1":
            saved.append({path.name: path.stat().st_mtime_ns
                          for path in (cached / "programs").glob("iterate-*.jaxexport")})
    assert len(answers) == 3 and len(set(answers)) == 1
    assert len(saved[0]) == 1 and saved[1] == saved[0]
    assert len([path for path in cached.iterdir() if path.is_file()]) >= 3   # JAX's cache


def test_a_saved_program_that_cannot_be_read_is_exported_again(tmp_path, monkeypatch):
    """A damaged file in the cache folder (a disk full, another JAX's format) is no
    error: the program is exported again over it, with the same answer."""
    import jax.numpy as jnp
    monkeypatch.setenv("SPARSELQG_JAX_CACHE_DIR", str(tmp_path))

    def solved():
        game = NonlinearGame(lambda x, u, t: x + 0.5 * jnp.concatenate([u, u]),
                             [lambda x, u, t: x @ x + u @ u], [lambda x, t: 2.0 * x @ x],
                             state_dims=[2], control_dims=[1], horizon=3)
        return solve_ilq_game(game, np.ones(2))
    first = solved()
    [saved] = (tmp_path / "programs").glob("iterate-*.jaxexport")
    saved.write_bytes(b"not a program")
    again = solved()
    np.testing.assert_array_equal(again.x, first.x)
    np.testing.assert_array_equal(again.Gamma, first.Gamma)
    assert saved.read_bytes() != b"not a program"


def test_a_function_s_fingerprint_is_what_it_computes_and_none_where_jax_prints_a_name():
    """The saved programs' key: equal for the same computation, different for another
    captured constant or another literal, None for a custom derivative rule or a
    callback (JAX prints those by name only: two would share a key)."""
    import jax
    import jax.numpy as jnp

    from sparselqg.nonlinear._compile_cache import function_fingerprint
    from sparselqg.nonlinear._jax import require_jax
    require_jax()       # float64 before the constants below are made
    x = jax.ShapeDtypeStruct((2,), np.float64)

    def captured(values):
        table = jnp.asarray(values)
        return lambda x: jnp.sum(x * table)
    same = function_fingerprint(captured([1.0, 2.0]), x)
    assert same is not None and function_fingerprint(captured([1.0, 2.0]), x) == same
    assert function_fingerprint(captured([1.0, 2.0 + 1e-15]), x) != same
    assert (function_fingerprint(lambda x: jnp.sum(0.1 * x), x)
            != function_fingerprint(lambda x: jnp.sum(0.1000000000000001 * x), x))
    assert function_fingerprint(lambda x: jnp.sum(jax.nn.relu(x)), x) is None
    assert function_fingerprint(lambda x: jax.pure_callback(
        np.sum, jax.ShapeDtypeStruct((), np.float64), x), x) is None
