"""The nonlinear design, its closed loop and its experiment (issue 30): the
linearisation's name, the spreads of the statistical linearisation, the Monte Carlo's
and the consistency check's options, the [sensing] table's peer_rollouts. The format
is that of ``error_cases.py``."""

from __future__ import annotations

import numpy as np

import sparselqg as sl
from error_cases import Case, CliCase, write
from error_cases_round3_nonlinear import tiny_game
from sparselqg.errors import DimensionError, SparseLQGError


def tiny_design(**options):
    """The tiny game's design with a GPS on its two states (T = 2)."""
    from sparselqg.nonlinear import NonlinearObservations, design_about_nominal, gps, solve_ilq_game
    game = tiny_game()
    result = solve_ilq_game(game, np.ones(2))
    return design_about_nominal(result, NonlinearObservations([[gps((0, 1), 0.5)]]),
                                np.eye(2), game=game,
                                regularization=sl.ConstantRegularization(0.1), **options)


def design_with(**options):
    def call(tmp):
        return tiny_design(**options)
    return call


def spreads(count):
    def call(tmp):
        from sparselqg.nonlinear import NonlinearObservations, gps
        sensing = NonlinearObservations([[gps((0, 1))], [gps((0, 1))]])
        cov = np.broadcast_to(np.eye(2), (3, 2, 2))
        return sensing.linearize_statistically(np.ones((3, 2)), [(cov, cov)] * count)
    return call


def play(**options):
    def call(tmp):
        from sparselqg.nonlinear import monte_carlo
        return monte_carlo(tiny_design(), 4, **options)
    return call


def check(level):
    def call(tmp):
        from sparselqg.nonlinear import consistency, monte_carlo
        nl = tiny_design()
        return consistency(nl, monte_carlo(nl, 4), level=level)
    return call


UNICYCLE_SENSING = '''[nonlinear]
scenario = "unicycle"
horizon = 4

[sensing]
lambdas = [0.1]
peer_rollouts = 1
'''

CASES = [
    Case("nonlinear-design-linearization", "design_about_nominal",
         'linearization="second_order"', design_with(linearization="second_order"),
         SparseLQGError, "linearization must be one of ['audited', 'iterated', "
         "'statistical', 'first_order'], got 'second_order'"),
    Case("nonlinear-design-audit-rollouts", "design_about_nominal", "audit_rollouts=100",
         design_with(audit_rollouts=100), SparseLQGError,
         "design_about_nominal: audit_rollouts must be at least 459, so that a design none of "
         "whose rollouts is outlying can pass (the 99% bound on a share of 0 of them is then "
         "below 1%), got 100"),
    Case("nonlinear-statistical-spreads", "NonlinearObservations.linearize_statistically",
         "one spread for two agents", spreads(1), DimensionError,
         "spreads has 1 entries, expected one per agent (2)"),
    Case("nonlinear-monte-carlo-keep", "monte_carlo", 'keep=("y",)', play(keep=("y",)),
         SparseLQGError, "keep names unknown trajectories ['y']; choose from ('x', 'x_hat', 'u')"),
    Case("nonlinear-monte-carlo-chunk", "monte_carlo", "chunk=0", play(chunk=0),
         SparseLQGError, "chunk must be a positive integer, got 0"),
    Case("nonlinear-monte-carlo-engine", "monte_carlo", 'engine="jax"', play(engine="jax"),
         SparseLQGError, "monte_carlo: engine must be one of ['fused', 'numpy'], got 'jax'"),
    Case("nonlinear-monte-carlo-gate", "monte_carlo", "gate=1.0 (a gate that lets nothing by)",
         play(gate=1.0), SparseLQGError,
         "monte_carlo: gate must be a probability in (0, 1) or None, got 1.0"),
    Case("nonlinear-consistency-level", "consistency", "level=95 (a percentage)", check(95),
         SparseLQGError, "consistency: level must be a number in (0, 1), got 95"),
]

CLI_CASES = [
    CliCase("cli-nonlinear-peer-rollouts", "[sensing] peer_rollouts = 1",
            ("run", "u.toml", "--out", "out"),
            "sparselqg: error: u.toml: 'sensing.peer_rollouts' must be 0 (no peers) or at "
            "least 2, got 1", setup=write("u.toml", UNICYCLE_SENSING)),
]
