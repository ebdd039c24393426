"""The public names of sparselqg.nonlinear (issue 30, item 5) given bad input: the
game, discretisation, the sensors and their lists, receding horizon, the design about
the nominal and its Monte Carlo. Each message names the argument (and the sensor, the
agent). The format is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

from error_cases import Case, CliCase, write
from sparselqg.errors import DimensionError, SparseLQGError


def dynamics(x, u, t):
    import jax.numpy as jnp
    return x + jnp.concatenate([u, u])


def stage(x, u, t):
    return x @ x + u @ u


def terminal(x, t):
    return x @ x


def sonar(x, t):
    return x[:1]


def game(**changes):
    """One player, two states, one control, T = 2 (``changes`` to its arguments)."""
    def call(tmp=None):
        from sparselqg.nonlinear import NonlinearGame
        args = dict(dynamics=dynamics, stage_costs=[stage], terminal_costs=[terminal],
                    state_dims=[2], control_dims=[1], horizon=2)
        args.update(changes)
        return NonlinearGame(args.pop("dynamics"), args.pop("stage_costs"),
                             args.pop("terminal_costs"), **args)
    return call


def solve_with(**changes):
    """solve_ilq_game on :func:`game` with ``changes``, from x0 = (1, 1)."""
    def call(tmp=None):
        from sparselqg.nonlinear import solve_ilq_game
        return solve_ilq_game(game(**changes)(), np.ones(2))
    return call


def nominal():
    from sparselqg.nonlinear import solve_ilq_game
    return solve_ilq_game(game()(), np.ones(2))


def one_gps():
    from sparselqg.nonlinear import NonlinearObservations, gps
    return NonlinearObservations([[gps()]])


def nl(name: str, *args, **kwargs):
    """``sparselqg.nonlinear.<name>(*args, **kwargs)``, imported when called."""
    def call(tmp):
        import sparselqg.nonlinear as module
        return getattr(module, name)(*args, **kwargs)
    return call


def observations(make_sensors):
    def call(tmp):
        from sparselqg.nonlinear import NonlinearObservations
        return NonlinearObservations(make_sensors())
    return call


def gps_list(count: int):
    def make():
        from sparselqg.nonlinear import gps
        return [[gps()] for _ in range(count)]
    return make


def design(sensing=one_gps, **kwargs):
    def call(tmp):
        from sparselqg.nonlinear import design_about_nominal
        from sparselqg.regularization import ConstantRegularization
        return design_about_nominal(nominal(), sensing(), np.eye(2),
                                    regularization=ConstantRegularization(0.0), **kwargs)
    return call


def monte_carlo_rollouts(tmp):
    from sparselqg.nonlinear import monte_carlo
    return monte_carlo(design(game=game()())(tmp), 0)


def consistency_sweep_rollouts(tmp):
    from sparselqg.nonlinear import consistency_sweep
    made = design(game=game()())(tmp)
    return consistency_sweep(lambda scale: made, [1.0], 0)


def audit_with(design_at=None, sensing=None, rollouts=1000, seed=0):
    """audit_sensors on the one-player game's GPS design (``design_at``, ``sensing``,
    ``rollouts``, ``seed`` replaced where given)."""
    def call(tmp):
        from sparselqg.nonlinear import audit_sensors
        made = design(game=game()())(tmp)
        return audit_sensors(design_at or (lambda sensing: made),
                             one_gps() if sensing is None else sensing, rollouts, seed)
    return call


CASES = [
    Case("nonlinear-api-game-dims", "NonlinearGame", "state_dims for one player, control_dims "
         "for two", game(control_dims=[1, 1]), DimensionError,
         "state_dims names 1 players but control_dims names 2"),
    Case("nonlinear-api-game-dynamics", "NonlinearGame", "dynamics is a string",
         game(dynamics="f"), SparseLQGError, "dynamics must be a function f(x, u, t) or a list "
         "of 1 (one per player's subsystem), got 'f'"),
    Case("nonlinear-api-game-subsystem-count", "NonlinearGame", "two subsystems for one player",
         game(dynamics=[dynamics, dynamics]), DimensionError,
         "dynamics has 2 functions, expected 1 (one per player)"),
    Case("nonlinear-api-game-subsystem-callable", "NonlinearGame", "a subsystem that is a "
         "string", game(dynamics=["f"]), SparseLQGError, "dynamics[0] must be a function, got 'f'"),
    Case("nonlinear-api-game-subsystem-shape", "solve_ilq_game", "a subsystem that returns one "
         "state of its two", solve_with(dynamics=[lambda x, u, t: x[:1]]), DimensionError,
         "player 0's subsystem dynamics[0](x0[0:2], u[0:1], 0) returned shape (1,), "
         "expected (2,)"),
    Case("nonlinear-api-game-stage-count", "NonlinearGame", "two stage costs for one player",
         game(stage_costs=[stage, stage]), DimensionError,
         "stage_costs has 2 functions, expected 1 (one per player)"),
    Case("nonlinear-api-game-stage-callable", "NonlinearGame", "a stage cost that is a number",
         game(stage_costs=[3]), SparseLQGError, "stage_costs[0] must be a function, got 3"),
    Case("nonlinear-api-game-W", "NonlinearGame", "W of 3 states for a 2-state game",
         game(W=np.eye(3)), DimensionError, "W has shape (3, 3), expected (2, 2)"),
    Case("nonlinear-api-game-horizon", "NonlinearGame", "horizon = 0", game(horizon=0),
         DimensionError, "horizon must be a positive integer, got 0"),
    Case("nonlinear-api-discretize-method", "discretize", "method = 'midpoint'",
         nl("discretize", stage, 0.1, method="midpoint"), SparseLQGError,
         "discretize: method must be 'rk4' or 'euler', got 'midpoint'"),
    Case("nonlinear-api-discretize-substeps", "discretize", "substeps = 0",
         nl("discretize", stage, 0.1, substeps=0), SparseLQGError,
         "discretize: substeps must be a positive integer, got 0"),
    Case("nonlinear-api-discretize-dt", "discretize", "dt = -0.1", nl("discretize", stage, -0.1),
         SparseLQGError, "discretize: dt must be a positive number, got -0.1"),
    Case("nonlinear-api-sensor-name", "Sensor", "an empty name",
         nl("Sensor", "", sonar, np.eye(1)), SparseLQGError,
         "a sensor's name must be a non-empty string, got ''"),
    Case("nonlinear-api-sensor-h", "Sensor", "h is a number", nl("Sensor", "sonar", 3, np.eye(1)),
         SparseLQGError, "sensor 'sonar': h must be a function h(x, t), got 3"),
    Case("nonlinear-api-sensor-noise", "Sensor", "a 2x3 noise",
         nl("Sensor", "sonar", sonar, np.ones((2, 3))), DimensionError,
         "sensor 'sonar': noise has shape (2, 3), expected a non-empty square (p, p) "
         "covariance"),
    Case("nonlinear-api-sensor-angles", "Sensor", "an angle row beyond the measurement",
         nl("Sensor", "sonar", sonar, np.eye(1), angles=(3,)), DimensionError,
         "sensor 'sonar': angle row 3 is not a row of its 1 measurements"),
    Case("nonlinear-api-gps-sigma", "gps", "sigma = -1", nl("gps", (0, 1), -1.0),
         SparseLQGError, "sensor 'gps': sigma must be positive numbers, got -1.0"),
    Case("nonlinear-api-gps-position", "gps", "one position index", nl("gps", (0,), 1.0),
         DimensionError, "sensor 'gps': position must name 2 state indices, got (0,)"),
    Case("nonlinear-api-odometry-index", "odometry", "speed index -1", nl("odometry", -1),
         SparseLQGError, "sensor 'odometry': speed must be non-negative state indices, got -1"),
    Case("nonlinear-api-range-bearing-own", "range_bearing", "own = (x, y) without the heading",
         nl("range_bearing", (0, 1), (4, 5)), DimensionError,
         "sensor 'range-bearing to x[4], x[5]': own must name 3 state indices, got (0, 1)"),
    Case("nonlinear-api-range-bearing-sigma", "range_bearing", "sigma_bearing = 0",
         nl("range_bearing", sigma_bearing=0.0), SparseLQGError,
         "sensor 'range-bearing to x[4], x[5]': sigma_bearing must be positive numbers, got "
         "0.0"),
    Case("nonlinear-api-range-to-both", "range_to", "both a target and a point",
         nl("range_to", (0, 1), (4, 5), point=(1.0, 2.0)), SparseLQGError,
         "range_to: give one of target= (another robot's state indices) or point= (a fixed "
         "position)"),
    Case("nonlinear-api-range-to-point", "range_to", "a point of three numbers",
         nl("range_to", (0, 1), point=(1.0, 2.0, 3.0)), SparseLQGError,
         "range_to: point must be two finite numbers (x, y), got (1.0, 2.0, 3.0)"),
    Case("nonlinear-api-range-to-sigma", "range_to", "sigma = 0",
         nl("range_to", (0, 1), (4, 5), sigma=0.0), SparseLQGError,
         "sensor 'range to x[4], x[5]': sigma must be positive numbers, got 0.0"),
    Case("nonlinear-api-linear-C", "linear", "C is a vector", nl("linear", np.ones(3), np.eye(1)),
         DimensionError, "sensor 'linear': C has shape (3,), expected (p, n)"),
    Case("nonlinear-api-linear-rows", "linear", "C of 2 rows, noise 1x1",
         nl("linear", np.ones((2, 3)), np.eye(1)), DimensionError,
         "sensor 'linear': C has 2 rows but its noise is 1 × 1"),
    Case("nonlinear-api-observations-flat", "NonlinearObservations",
         "one Sensor instead of a list per agent",
         observations(lambda: one_gps().sensors[0][0]), DimensionError,
         "sensors must be a list with one list of Sensors per agent, got Sensor('gps', p=2, "
         "angles=())"),
    Case("nonlinear-api-observations-empty", "NonlinearObservations", "agent 1 has no sensor",
         observations(lambda: [*gps_list(1)(), []]), DimensionError,
         "sensors[1] is empty: agent 1 has no sensor (every agent needs at least one)"),
    Case("nonlinear-api-observations-not-sensor", "NonlinearObservations",
         "a string among the sensors", observations(lambda: [[gps_list(1)()[0][0], "radar"]]),
         SparseLQGError,
         "sensors[0][1] (agent 0) must be a Sensor (gps, odometry, range_bearing, linear or "
         "Sensor(...)), got 'radar'"),
    Case("nonlinear-api-observations-twice", "NonlinearObservations", "two sensors named gps",
         observations(lambda: [[gps_list(1)()[0][0]] * 2]), SparseLQGError,
         "agent 0 has two sensors named 'gps' (sensors 0 and 1)"),
    Case("nonlinear-api-observations-scale", "NonlinearObservations.with_noise_scaled",
         "scale = 0", lambda tmp: one_gps().with_noise_scaled(0.0), SparseLQGError,
         "with_noise_scaled: scale must be a positive number, got 0.0"),
    Case("nonlinear-api-receding-game", "receding_horizon", "a string for the game",
         nl("receding_horizon", "game", np.ones(2), 3), SparseLQGError,
         "receding_horizon needs a NonlinearGame, got str"),
    Case("nonlinear-api-receding-steps", "receding_horizon", "steps = 0",
         lambda tmp: nl("receding_horizon", game()(), np.ones(2), 0)(tmp), SparseLQGError,
         "receding_horizon: steps must be a positive integer, got 0"),
    Case("nonlinear-api-design-result", "design_about_nominal", "a string for the result",
         nl("design_about_nominal", "result", None, np.eye(2)), SparseLQGError,
         "design_about_nominal needs an ILQResult (from solve_ilq_game), got str"),
    Case("nonlinear-api-design-sensing", "design_about_nominal", "a list for the sensing",
         design(sensing=gps_list(1)), SparseLQGError,
         "design_about_nominal needs a NonlinearObservations, got list"),
    Case("nonlinear-api-design-agents", "design_about_nominal",
         "two agents' sensors for a one-player game",
         design(sensing=lambda: observations(gps_list(2))(None)), DimensionError,
         "the game has 1 players but the sensing describes 2 agents"),
    Case("nonlinear-api-design-game", "design_about_nominal", "a string for the game",
         design(game="g"), SparseLQGError,
         "game must be the NonlinearGame that result solved, got str"),
    Case("nonlinear-api-design-horizon", "design_about_nominal",
         "the game of another horizon than the result's",
         lambda tmp: design(game=game(horizon=3)())(tmp), DimensionError,
         "game has horizon, state_dims, control_dims (3, (2,), (1,)), but the result was "
         "solved for (2, (2,), (1,))"),
    Case("nonlinear-api-design-W", "design_about_nominal", "the game with another W",
         lambda tmp: design(game=game(W=np.eye(2))())(tmp), SparseLQGError,
         "game's W is not the W of the game the result was solved for"),
    Case("nonlinear-api-monte-carlo-rollouts", "monte_carlo", "rollouts = 0",
         monte_carlo_rollouts, SparseLQGError, "rollouts must be a positive integer, got 0"),
    Case("nonlinear-api-consistency-sweep-rollouts", "consistency_sweep", "rollouts = 0",
         consistency_sweep_rollouts, SparseLQGError,
         "rollouts must be a positive integer, got 0"),
    Case("nonlinear-api-audit-sensing", "audit_sensors", "a list for the sensing",
         audit_with(sensing=[]), SparseLQGError,
         "audit_sensors needs a NonlinearObservations, got list"),
    Case("nonlinear-api-audit-rollouts", "audit_sensors", "rollouts = 0",
         audit_with(rollouts=0), SparseLQGError,
         "audit_sensors: rollouts must be a positive integer, got 0"),
    Case("nonlinear-api-audit-few", "audit_sensors", "rollouts = 400 (too few to pass anything)",
         audit_with(rollouts=400), SparseLQGError,
         "audit_sensors: rollouts must be at least 459, so that a design none of whose "
         "rollouts is outlying can pass (the 99% bound on a share of 0 of them is then below "
         "1%), got 400"),
    Case("nonlinear-api-audit-seed", "audit_sensors", "a Generator for the seed",
         audit_with(seed=np.random.default_rng(0)), SparseLQGError,
         "audit_sensors: seed must be an integer (every design plays the same rollouts), "
         "got Generator"),
    Case("nonlinear-api-audit-design", "audit_sensors", "design_at returns a string",
         audit_with(design_at=lambda sensing: "design"), SparseLQGError,
         "audit_sensors: design_at must return a NonlinearDesign (design_about_nominal's), "
         "got str"),
]

RANGE_ONLY_SENSING = '''[nonlinear]
scenario = "unicycle"
horizon = 4

[sensing]
gps = false
bearings = false
landmarks = [[0.0, 5.0], [1.0]]
lambdas = [0.1]
'''

CLI_CASES = [
    CliCase("cli-nonlinear-audit-rollouts", "[sensing] audit_rollouts = 100",
            ("run", "u.toml", "--out", "out"),
            "sparselqg: error: u.toml: 'sensing.audit_rollouts' must be at least 459, so that a "
            "design none of whose rollouts is outlying can pass (the 99% bound on a share of 0 "
            "of them is then below 1%), got 100",
            setup=write("u.toml", RANGE_ONLY_SENSING.replace(
                "landmarks = [[0.0, 5.0], [1.0]]", "audit_rollouts = 100"))),
    CliCase("cli-nonlinear-landmark", "[sensing] a landmark of one number",
            ("run", "u.toml", "--out", "out"),
            "sparselqg: error: u.toml: 'sensing.landmarks[1]' must be a position [x, y] of two "
            "finite numbers, got [1.0]", setup=write("u.toml", RANGE_ONLY_SENSING)),
]
