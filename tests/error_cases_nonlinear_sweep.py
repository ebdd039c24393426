"""Sweeps of a [nonlinear] scenario (issue 30, item 4): keys a nonlinear sweep does not
vary, values a design refuses, a scenario without [sensing], a linear sweep given a
nonlinear key. The format is that of ``error_cases.py``."""

from __future__ import annotations

from error_cases import Case, CliCase, sweep, write
from sparselqg.errors import ScenarioError

#: The unicycle formation with its sensors (a shipped scenario, by its name).
NONLINEAR = 'scenario = "unicycle_formation_sensing"\nrollouts = 4\n'
#: What a nonlinear sweep varies, as its message on a key it does not says.
VARIES = ("a nonlinear sweep varies 'regularization' (for λ), 'r_th', 'penalty', "
          "'linearization', 'noise_scale', 'rollouts', 'solver', the sensors' 'gps_sigma', "
          "'odometry_sigma', 'range_sigma', 'bearing_sigma' and the [nonlinear] scenario's "
          "parameters")
#: A [nonlinear] scenario without [sensing].
NO_SENSING = '[nonlinear]\nscenario = "unicycle_formation"\nhorizon = 8\n'


def without_sensing(tmp):
    (tmp / "s.toml").write_text(NO_SENSING)
    return sweep('scenario = "s.toml"\n')(tmp)


CASES = [
    Case("sweep-nonlinear-sensing-key", "sweep file", "grid.lambdas: λ given as [sensing]'s",
         sweep(NONLINEAR + "[grid]\nlambdas = [[0.0], [0.1]]\n"), ScenarioError,
         "{tmp}/sweep.toml: 'grid.lambdas' is a [sensing] key that a sweep does not set: "
         + VARIES),
    Case("sweep-nonlinear-overrides-process", "sweep file",
         "overrides.process_std (the nominal's W is the scenario's)",
         sweep(NONLINEAR + "[overrides]\nprocess_std = {position = 0.1}\n"), ScenarioError,
         "{tmp}/sweep.toml: 'overrides.process_std' is a [sensing] key that a sweep does not "
         "set: " + VARIES),
    Case("sweep-nonlinear-linearization", "sweep file", "linearization = 'second_order'",
         sweep(NONLINEAR + '[grid]\nlinearization = ["statistical", "second_order"]\n'),
         ScenarioError,
         "{tmp}/sweep.toml: 'grid.linearization' = 'second_order': 'linearization' must be "
         "one of ['audited', 'iterated', 'statistical', 'first_order'], got 'second_order'"),
    Case("sweep-nonlinear-noise-scale", "sweep file", "noise_scale = 0",
         sweep(NONLINEAR + "[grid]\nnoise_scale = [1.0, 0.0]\n"), ScenarioError,
         "{tmp}/sweep.toml: 'grid.noise_scale' = 0.0: 'noise_scale' must be a positive "
         "number, got 0.0"),
    Case("sweep-nonlinear-penalty", "sweep file", "penalty = 'plain'",
         sweep(NONLINEAR + '[grid]\npenalty = ["paper", "plain"]\n'), ScenarioError,
         "{tmp}/sweep.toml: 'grid.penalty' = 'plain': 'penalty' must be one of ['paper', "
         "'whitened'], got 'plain'"),
    Case("sweep-nonlinear-r-th", "sweep file", "r_th = 1.5",
         sweep(NONLINEAR + "[grid]\nr_th = [0.5, 1.5]\n"), ScenarioError,
         "{tmp}/sweep.toml: 'grid.r_th' = 1.5: 'r_th' must lie in (0, 1], got 1.5"),
    Case("sweep-nonlinear-adaptive", "sweep file", "an adaptive regularisation without L2",
         sweep(NONLINEAR + '[grid]\nregularization = [{kind = "adaptive", L1 = 0.3}]\n'),
         ScenarioError,
         "{tmp}/sweep.toml: 'grid.regularization' = {'kind': 'adaptive', 'L1': 0.3}: "
         "'regularization' of kind adaptive needs 'L2'"),
    Case("sweep-nonlinear-sensor-sigma", "sweep file", "range_sigma = -0.2",
         sweep(NONLINEAR + "[grid]\nrange_sigma = [0.2, -0.2]\n"), ScenarioError,
         "{tmp}/sweep.toml: 'grid.range_sigma' = -0.2: 'sensing.range_sigma' must be a "
         "positive number, got -0.2"),
    Case("sweep-nonlinear-scenario-key", "sweep file",
         "a grid key that is no parameter of the [nonlinear] scenario",
         sweep(NONLINEAR + "[grid]\nspeed_limit = [1.0, 2.0]\n"), ScenarioError,
         "{tmp}/sweep.toml: 'grid.speed_limit' = 1.0: [nonlinear] unicycle_formation: "
         "unicycle_formation() got an unexpected keyword argument 'speed_limit'"),
    Case("sweep-nonlinear-rollouts", "sweep file", "rollouts = 1 (no sample covariance)",
         sweep('scenario = "unicycle_formation_sensing"\nrollouts = 1\n'), ScenarioError,
         "{tmp}/sweep.toml: 'rollouts' must be an integer of at least 2, got 1"),
    Case("sweep-nonlinear-no-sensing", "sweep file", "a [nonlinear] scenario without [sensing]",
         without_sensing, ScenarioError,
         "{tmp}/s.toml: a nonlinear sweep needs the scenario's [sensing] table (the sensors "
         "whose sparse design it sweeps; docs/nonlinear_estimation.md)"),
    Case("sweep-linear-linearization", "sweep file", "a linear sweep given 'linearization'",
         sweep('scenario = "formation"\n[grid]\nlinearization = ["statistical"]\n'),
         ScenarioError,
         "{tmp}/sweep.toml: 'grid.linearization' is for a sweep of a [nonlinear] scenario; "
         "formation is a linear one"),
]

CLI_CASES = [
    CliCase("cli-sweep-nonlinear-sensing-key", "sweep with grid.lambdas on a nonlinear scenario",
            ("sweep", "sw.toml", "--scheduler", "in-process", "--quiet"),
            "sparselqg: error: sw.toml: 'grid.lambdas' is a [sensing] key that a sweep does "
            "not set: " + VARIES,
            write("sw.toml", NONLINEAR + "[grid]\nlambdas = [[0.0], [0.1]]\n")),
]
