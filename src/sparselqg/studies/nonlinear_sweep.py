"""One task of a sweep over a ``[nonlinear]`` scenario file with ``[sensing]``.

A nonlinear sweep (docs/sweeps.md, "Nonlinear scenarios") varies how the sparse
estimators are designed about the nominal of an iterative LQ game: λ (the
``regularization`` tables), the penalty, a scale of every noise's standard deviation
(``noise_scale``), r_th, the sensors' linearisation (``linearization``), the rollouts,
the sensors' standard deviations and the ``[nonlinear]`` scenario's own parameters.
:mod:`sparselqg.studies.sweep` owns the grid, the folder, resuming and Dask; this
module owns what one grid point means:

* :func:`parse_point`: a point's settings, checked without building anything;
* :func:`nominal_key` and :func:`solve_nominal`: the nominal depends on the game
  (``[nonlinear]``, ``[solver]`` and the process noise), not on the sensing, so it is
  solved once per key, in the process that runs the sweep, and given to every task
  that needs it (the same bits wherever the tasks run);
* :func:`point_numbers`: design about the nominal, play the closed loop, check the
  design's covariances against it (:func:`sparselqg.nonlinear.consistency`).

A worker builds each game and sensing once (:func:`sensing_setup_of`, a cache of
this process): JAX compiles a game's functions per game object, so the tasks that
share one reuse its compiled code.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..design.penalty import PENALTIES
from ..errors import ScenarioError, ScenarioWarning, SparseLQGError
from ..nonlinear.design import DESIGNS
from .cases import regularization_from_table
from .nonlinear import SENSING_SCHEMA, SOLVER_KEYS, build_nonlinear_scenario, sensing_setup

if TYPE_CHECKING:
    from ..nonlinear import ILQResult
    from .nonlinear import SensingSetup

__all__ = ["RUN_KEYS", "SENSOR_KEYS", "FRACTIONS", "NonlinearPoint", "check_document",
           "check_key", "parse_point", "sensing_setup_of", "regularization_of", "nominal_key",
           "solve_nominal", "number_columns", "point_numbers"]

#: The keys that set how a point is designed and played (top level or grid).
RUN_KEYS = ("regularization", "r_th", "solver", "penalty", "rollouts", "linearization",
            "noise_scale")
#: The ``[sensing]`` keys a sweep may set (``[overrides]`` or grid): the sensors' noise.
SENSOR_KEYS = ("gps_sigma", "odometry_sigma", "range_sigma", "bearing_sigma")
#: The group lasso's solvers (as a linear sweep's).
SOLVERS = ("native", "clarabel")
#: The columns of a row that are fractions, in [0, 1].
FRACTIONS = ("sensor_usage", "nees_within", "nees_in_band", "outlying_rollouts")


@dataclass(frozen=True)
class NonlinearPoint:
    """A grid point's settings (:func:`parse_point`): the scenario's tables with the
    sweep's values in them, and how to design and play."""

    nonlinear: dict
    sensing: dict
    solver: dict
    regularization: dict
    r_th: float
    lasso_solver: str
    penalty: Literal["paper", "whitened"]
    rollouts: int
    seed: int
    linearization: Literal["audited", "iterated", "statistical", "first_order"]
    noise_scale: float


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def check_document(doc: dict, source: str) -> None:
    """The scenario file of a nonlinear sweep: a ``[sensing]`` table (the sensors whose
    design is swept), no ``[receding]``, known ``[solver]`` keys, and its own values
    as a run reads them (errors start with ``source``, the file)."""
    if not isinstance(doc["nonlinear"], dict):
        raise ScenarioError(f"{source}: [nonlinear] must be a table, got {doc['nonlinear']!r}")
    if not isinstance(doc.get("sensing"), dict):
        raise ScenarioError(f"{source}: a nonlinear sweep needs the scenario's [sensing] table "
                            "(the sensors whose sparse design it sweeps; "
                            "docs/nonlinear_estimation.md)")
    if "receding" in doc:
        raise ScenarioError(f"{source}: [receding] is not for a sweep: the sparse designs are "
                            "made about one nominal trajectory")
    unknown = sorted(set(doc.get("solver", {})) - set(SOLVER_KEYS))
    if unknown:
        raise ScenarioError(f"{source}: [solver] has unknown keys {unknown}; allowed: "
                            f"{list(SOLVER_KEYS)}")
    try:                    # the file's own values, before any of the sweep's
        point = parse_point(doc, {})
        regularization_of(point, sensing_setup_of(point))
    except SparseLQGError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def check_key(key: str, where: str) -> None:
    """Refuse a ``[sensing]`` key that a sweep does not set (``where`` is the key as the
    sweep file spells it, ``grid.lambdas``): the sweep's own keys say it."""
    if key in SENSING_SCHEMA and key not in (*SENSOR_KEYS, *RUN_KEYS):
        raise ScenarioError(f"'{where}' is a [sensing] key that a sweep does not set: a "
                            "nonlinear sweep varies 'regularization' (for λ), 'r_th', "
                            "'penalty', 'linearization', 'noise_scale', 'rollouts', "
                            f"'solver', the sensors' {', '.join(map(repr, SENSOR_KEYS))} "
                            "and the [nonlinear] scenario's parameters")


def _choice(key: str, value: Any, allowed: tuple) -> Any:
    if value not in allowed:
        raise ScenarioError(f"'{key}' must be one of {list(allowed)}, got {value!r}")
    return value


def _number(key: str, value: Any, high: float = math.inf) -> float:
    """A finite number in (0, high]."""
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or not 0 < value <= high):
        within = f"lie in (0, {high:g}]" if high < math.inf else "be a positive number"
        raise ScenarioError(f"'{key}' must {within}, got {value!r}")
    return float(value)


def _count(key: str, value: Any, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ScenarioError(f"'{key}' must be an integer of at least {least}, got {value!r}")
    return value


def parse_point(doc: dict, overrides: dict) -> NonlinearPoint:
    """A point's settings: ``overrides`` (a sweep's fixed values, grid values and seed)
    over the scenario file's ``[sensing]`` defaults; a sensor key goes into
    ``[sensing]``, any other key not a run key into ``[nonlinear]`` (checked when the
    game is built, :func:`sensing_setup_of`)."""
    overrides = dict(overrides)
    run = {key: overrides.pop(key) for key in (*RUN_KEYS, "seed") if key in overrides}
    table = doc["sensing"]
    sensing = {**table, **{k: v for k, v in overrides.items() if k in SENSOR_KEYS}}
    nonlinear = {**doc["nonlinear"],
                 **{k: v for k, v in overrides.items() if k not in SENSOR_KEYS}}
    seed = run.get("seed", table.get("seed", 0))
    return NonlinearPoint(
        nonlinear=nonlinear, sensing=sensing, solver=dict(doc.get("solver", {})),
        regularization=run.get("regularization", {"kind": "constant", "value": 0.0}),
        r_th=_number("r_th", run.get("r_th", table.get("r_th", 0.5)), 1.0),
        lasso_solver=_choice("solver", run.get("solver", "native"), SOLVERS),
        penalty=_choice("penalty", run.get("penalty", table.get("penalty", "paper")),
                        PENALTIES),
        # two rollouts at least: the consistency check's sample covariance
        rollouts=_count("rollouts", run.get("rollouts", table.get("rollouts", 500)), 2),
        seed=_count("seed", seed, 0),
        linearization=_choice("linearization", run.get("linearization", "audited"),
                              DESIGNS),
        noise_scale=_number("noise_scale", run.get("noise_scale", 1.0)))


def _game_json(point: NonlinearPoint) -> str:
    return _canonical(point.nonlinear)


def _sensing_json(point: NonlinearPoint) -> str:
    return _canonical(point.sensing)


@functools.lru_cache(maxsize=8)
def _setup(game_json: str, sensing_json: str) -> SensingSetup:
    return sensing_setup(json.loads(sensing_json), build_nonlinear_scenario(
        json.loads(game_json)))


def sensing_setup_of(point: NonlinearPoint) -> SensingSetup:
    """The point's game with its process noise, its sensors and prior
    (:func:`~sparselqg.studies.nonlinear.sensing_setup`), built once per process for
    each scenario and sensing (the compiled code of a game is its object's)."""
    return _setup(_game_json(point), _sensing_json(point))


def regularization_of(point: NonlinearPoint, setup: SensingSetup) -> tuple[object, str]:
    """(schedule, label) of the point's ``regularization`` table; the adaptive rule
    reads the sensors' targets (the player each sensor observes)."""
    return regularization_from_table(point.regularization, "regularization",
                                     sensor_targets=setup.targets)


def nominal_key(point: NonlinearPoint) -> str:
    """What the nominal depends on: the ``[nonlinear]`` scenario, the ``[solver]``
    options and the process noise (the linearised game's W), not the sensors."""
    return _canonical({"nonlinear": point.nonlinear, "solver": point.solver,
                       "process_std": point.sensing.get("process_std", {})})


def solve_nominal(point: NonlinearPoint) -> ILQResult:
    """The point's nominal: :func:`sparselqg.nonlinear.solve_ilq_game` on its game (with
    its process noise) from the scenario's x0, with the ``[solver]`` options. One that
    did not converge is warned of once, here (the designs about it warn not).

    The solve is deterministic, so this process keeps the last few nominals by their
    :func:`nominal_key`: a sweep resumed or run again here does not solve again."""
    result = _solved(nominal_key(point))
    if not result.converged:
        warnings.warn(f"{point.nonlinear.get('scenario')}: the nominal did not converge "
                      f"({result.reason}): it is no equilibrium; the sweep's designs are made "
                      "about it", ScenarioWarning, stacklevel=2)
    return result


@functools.lru_cache(maxsize=4)
def _solved(key: str) -> ILQResult:
    from ..nonlinear import solve_ilq_game

    inputs = json.loads(key)
    # the game with its process noise W, which is all the nominal reads of [sensing]
    setup = _setup(_canonical(inputs["nonlinear"]),
                   _canonical({"process_std": inputs["process_std"]}))
    return solve_ilq_game(setup.game, setup.scenario.x0, **inputs["solver"])


def number_columns(n_players: int) -> list[str]:
    """The numbers of a row, in ``results.csv``'s order (:func:`point_numbers`)."""
    return ["sensor_usage", *(f"mean_cost_R{i + 1}" for i in range(n_players)), "mean_cost",
            "nees_within", "nees_in_band", "mean_nees_over_n", "outlying_rollouts",
            "mean_trace_Sigma_post", "sensors_left_out"]


def point_numbers(point: NonlinearPoint, nominal: ILQResult) -> tuple[str, dict]:
    """Design about ``nominal``, play the closed loop, check the covariances.

    Returns the regularisation's label and the numbers of the row: ``sensor_usage``
    (the fraction over agents, sensors and control steps), ``mean_cost_R<i>`` (player
    i's mean realised cost over the rollouts) and ``mean_cost`` (their sum),
    ``nees_within`` (:attr:`Consistency.within`: the fraction of agent-steps whose
    average NEES over the rollouts lies within [0.8 n, 1.25 n]), ``nees_in_band``
    (:attr:`Consistency.overall`: inside its 95 % χ² band, which tightens with the
    rollouts), ``mean_nees_over_n`` (the average NEES over agents and steps, over n),
    ``outlying_rollouts`` (the largest fraction of an agent's rollouts whose NEES
    passes the χ²_n quantile 1 - 1e-6 at some step), ``mean_trace_Sigma_post`` and
    ``sensors_left_out`` (how many sensors the default design's audit left out; the
    usage counts them as never read).
    """
    from ..nonlinear import consistency, design_about_nominal, monte_carlo
    from .metrics import mean_trace_post
    from .nonlinear import overall_usage, with_noise_scaled

    setup = sensing_setup_of(point)
    regularization, label = regularization_of(point, setup)
    if point.noise_scale != 1.0:
        setup, nominal = with_noise_scaled(setup, nominal, point.noise_scale)
    with warnings.catch_warnings():
        # a nominal that did not converge was warned of once, where it was solved
        warnings.simplefilter("ignore", ScenarioWarning)
        design = design_about_nominal(nominal, setup.sensing, setup.prior_cov,
                                      regularization=regularization, game=setup.game,
                                      r_th=point.r_th, solver=point.lasso_solver,
                                      penalty=point.penalty, linearization=point.linearization,
                                      audit_rollouts=setup.settings["audit_rollouts"])
    played = monte_carlo(design, point.rollouts, point.seed)
    check = consistency(design, played)
    costs = played.mean_cost
    numbers = {"sensor_usage": overall_usage(setup, design),
               **{f"mean_cost_R{i + 1}": float(c) for i, c in enumerate(costs)},
               "mean_cost": float(np.sum(costs)),
               "nees_within": float(np.mean(check.within)),
               "nees_in_band": float(check.overall),
               "mean_nees_over_n": float(np.mean(check.nees)) / check.dof,
               "outlying_rollouts": float(np.max(check.outlying)),
               "mean_trace_Sigma_post": float(np.mean(mean_trace_post(design.design))),
               "sensors_left_out": float(len(design.left_out))}
    return label, numbers
