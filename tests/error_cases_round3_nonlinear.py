"""Nonlinear games' inputs (issue 28, item 9): every user function called once at the
check point, its failure named with its role; the solver's and the certificate's
options of the wrong kind. The format is that of ``error_cases.py``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from error_cases import Case, CliCase, write
from sparselqg.errors import NotFiniteError, SparseLQGError


def tiny_game(dynamics=None, stage=None):
    """One player, two states, one control, T = 2."""
    import jax.numpy as jnp

    from sparselqg.nonlinear import NonlinearGame
    return NonlinearGame(dynamics or (lambda x, u, t: x + jnp.concatenate([u, u])),
                         [stage or (lambda x, u, t: x @ x + u @ u)], [lambda x, t: x @ x],
                         state_dims=[2], control_dims=[1], horizon=2)


def solve(dynamics=None, stage=None, **options):
    def call(tmp):
        from sparselqg.nonlinear import solve_ilq_game
        return solve_ilq_game(tiny_game(dynamics, stage), np.ones(2), **options)
    return call


def int_state(x, u, t):
    import jax.numpy as jnp
    return jnp.array([1, 2])


def branching(x, u, t):
    return x if x[0] > 0 else -x


def int32_cost(x, u, t):
    import jax.numpy as jnp
    return jnp.int32(3)


def branching_sensor(x, t):
    return x[:1] if x[0] > 0 else -x[:1]


def sensor_check(h):
    def call(tmp):
        from sparselqg.nonlinear import NonlinearObservations, Sensor, gps
        sensing = NonlinearObservations([[gps()], [Sensor("sonar", h, np.eye(1))]])
        return sensing.check_point(np.ones(4))
    return call


def certify_with(change=None, game="tiny", **options):
    """certify of the tiny game's solution, changed by ``change(result)``."""
    def call(tmp):
        from sparselqg.nonlinear import certify, solve_ilq_game
        played = tiny_game()
        result = solve_ilq_game(played, np.ones(2))
        return certify(played if game == "tiny" else game, np.ones(2),
                       result if change is None else change(result), **options)
    return call


def overflowing(result):
    """Finite controls whose cost overflows after the first step."""
    u = result.u.copy()
    u[1] = 1e200
    return replace(result, u=u)


TRACED = ("; the function is traced by JAX: branch with jnp.where or jax.lax.cond, not if, "
          "and use jax.numpy, not numpy, on the state")
INTEGERS = " (JAX cannot differentiate integers: write 0.0, not 0)"

CASES = [
    Case("nonlinear-dynamics-int", "solve_ilq_game", "dynamics returning an int array",
         solve(dynamics=int_state), SparseLQGError,
         f"dynamics f(x0, u, 0) returned int64 values, expected real float64 ones{INTEGERS}"),
    Case("nonlinear-dynamics-list", "solve_ilq_game", "dynamics returning a list",
         solve(dynamics=lambda x, u, t: [x[0], x[1]]), SparseLQGError,
         "dynamics f(x0, u, 0) returned a list, expected an array of shape (2,) (make one "
         "with jnp.stack or jnp.array)"),
    Case("nonlinear-dynamics-complex", "solve_ilq_game", "dynamics returning complex values",
         solve(dynamics=lambda x, u, t: x + 1j), SparseLQGError,
         "dynamics f(x0, u, 0) returned complex128 values, expected real float64 ones (the "
         "state, the costs and the measurements are real)"),
    Case("nonlinear-dynamics-branch", "solve_ilq_game",
         "dynamics branching with if on the (traced) state", solve(dynamics=branching),
         SparseLQGError,
         "dynamics f(x0, u, 0) fails: TracerBoolConversionError: Attempted boolean conversion "
         f"of traced array with shape bool[]{TRACED}"),
    Case("nonlinear-cost-int32", "solve_ilq_game", "a stage cost returning jnp.int32",
         solve(stage=int32_cost), SparseLQGError,
         "player 0's stage cost stage_costs[0](x0, u, 0) returned int32 values, expected real "
         f"float64 ones{INTEGERS}"),
    Case("nonlinear-cost-raises", "solve_ilq_game", "a stage cost that raises",
         solve(stage=lambda x, u, t: 1 / 0), SparseLQGError,
         "player 0's stage cost stage_costs[0](x0, u, 0) fails: ZeroDivisionError: division by "
         "zero"),
    Case("nonlinear-sensor-branch", "NonlinearObservations.check_point (design_about_nominal)",
         "a sensor h branching with if on the (traced) state", sensor_check(branching_sensor),
         SparseLQGError,
         "agent 1's sensor 'sonar': h(x, t) at t=0 fails: TracerBoolConversionError: "
         f"Attempted boolean conversion of traced array with shape bool[]{TRACED}"),
    Case("nonlinear-sensor-raises", "NonlinearObservations.check_point (design_about_nominal)",
         "a sensor h that raises", sensor_check(lambda x, t: 1 / 0), SparseLQGError,
         "agent 1's sensor 'sonar': h(x, t) at t=0 fails: ZeroDivisionError: division by zero"),
    Case("nonlinear-start-huge", "solve_ilq_game", "start=10**30 (beyond int64)",
         solve(start=10**30), SparseLQGError,
         "solve_ilq_game: start must be a non-negative integer of at most 9223372036854775805 "
         "(2**63 - 1 - 2: the step indices are int64), got 1000000000000000000000000000000"),
    Case("nonlinear-damping-bool", "solve_ilq_game", "damping=True", solve(damping=True),
         SparseLQGError, "solve_ilq_game: damping must be a non-negative number, got True"),
    Case("nonlinear-certify-string", "solve_ilq_game", 'certify="yes"', solve(certify="yes"),
         SparseLQGError, "solve_ilq_game: certify must be True or False, got 'yes'"),
    Case("nonlinear-certify-game", "certify", "a game that is not a NonlinearGame",
         certify_with(game="game"), SparseLQGError, "certify needs a NonlinearGame, got str"),
    Case("nonlinear-certify-iterations", "certify", "max_iterations=True",
         certify_with(max_iterations=True), SparseLQGError,
         "certify: max_iterations must be a positive integer, got True"),
    Case("nonlinear-certify-overflow", "certify",
         "a strategy whose cost overflows after the first step", certify_with(overflowing),
         NotFiniteError,
         "certify: player 0's cost under the strategy is not finite (inf): the strategy or its "
         "derivatives leave the floats from x0, so nothing can be certified"),
]

UNICYCLE = '''\
[nonlinear]
scenario = "unicycle"
horizon = 5

[solver]
damping = true
'''

CLI_CASES = [
    CliCase("cli-nonlinear-solver-bool", "a nonlinear scenario's [solver] damping = true",
            ("run", "u.toml", "--out", "out"),
            "sparselqg: error: u.toml: solve_ilq_game: damping must be a non-negative number, "
            "got True", setup=write("u.toml", UNICYCLE)),
]
