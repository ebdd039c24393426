"""Running a nonlinear scenario file: ``[nonlinear]`` names the scenario, ``[solver]``
the options of solve_ilq_game, ``[receding]`` (optional) the number of steps, and
``[sensing]`` (optional) the sparse estimation experiment about the nominal.

``run_nonlinear(document, out)`` takes the parsed TOML document and a staging
folder (the caller owns the results folder: studies.outputs.results_folder) and
writes summary.json and trajectory.png; with ``[sensing]`` also report.md and the
figures sensor_usage, sensing_events and consistency (:func:`run_sensing`,
docs/nonlinear_estimation.md).

The experiment: every agent is a vehicle whose state starts [px, py, heading] and
ends with its speed (the unicycle robots, the cars, the pedestrian); each reads its
own GPS and odometry and the range and bearing to every other agent. The nominal is
solved once (with the process noise W of ``[sensing]`` in its linearised game), the
sparse design made about it at each λ and with the adaptive rule
(:func:`sparselqg.nonlinear.design_about_nominal`), the nonlinear closed loop
played (:func:`sparselqg.nonlinear.closed_loop.monte_carlo`) and its errors checked
against the design's covariances (:func:`~sparselqg.nonlinear.closed_loop.consistency`).
"""

from __future__ import annotations

import itertools
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..design.result import overall_usage as share_read
from ..design.result import sensor_usage
from ..errors import ScenarioError, ScenarioWarning, SparseLQGError
from ..regularization import ConstantRegularization, ControlAdaptiveRegularization, number_label
from .outputs import atomic_write_text, write_json
from .tables import NUMBER, Schema, check_table

if TYPE_CHECKING:      # for the annotations only: the nonlinear package needs JAX
    from matplotlib.figure import Figure

    from ..nonlinear import (
        Consistency,
        ILQResult,
        NonlinearDesign,
        NonlinearGame,
        NonlinearMonteCarlo,
        NonlinearObservations,
    )
    from ..nonlinear.closed_loop import NonlinearModel
    from ..nonlinear.scenarios import NonlinearScenario

#: The regularisations of the cases of a ``[sensing]`` table.
CaseRegularization = ConstantRegularization | ControlAdaptiveRegularization
#: design_about_nominal's ``linearization`` (its DESIGNS).
Linearization = Literal["audited", "iterated", "statistical", "first_order"]

__all__ = ["run_nonlinear", "build_nonlinear_scenario", "NONLINEAR_SCENARIOS", "SensingSetup",
           "sensing_setup", "run_sensing", "sensing_claims", "summary_lines", "peers",
           "filter_peer", "nees_summary", "FILTER_PEERS"]

NONLINEAR_SCENARIOS = ("intersection", "unicycle", "unicycle_formation")
SOLVER_KEYS = ("max_iterations", "tolerance", "trust_region", "max_halvings", "regularization",
               "damping")


def build_nonlinear_scenario(section: dict[str, Any]) -> NonlinearScenario:
    """The scenario named by a ``[nonlinear]`` section (its other keys: parameters)."""
    from ..nonlinear import scenarios as ns
    params = dict(section)
    name = params.pop("scenario", None)
    if name not in NONLINEAR_SCENARIOS:
        raise ScenarioError(f"[nonlinear] scenario must be one of {list(NONLINEAR_SCENARIOS)}, "
                            f"got {name!r}")
    try:
        if name == "intersection":
            return ns.intersection(**params)
        if name == "unicycle":
            return ns.unicycle_example(**params)
        from ..scenarios.formation import (
            CONSISTENT_DISPLACEMENTS,
            PAPER_DISPLACEMENTS,
            paper_reference,
        )
        variant = params.pop("variant", "consistent")
        displacements = CONSISTENT_DISPLACEMENTS if variant == "consistent" else (
            PAPER_DISPLACEMENTS)
        horizon, dt = params.get("horizon", 150), params.get("dt", 0.05)
        extra = params.pop("reference_steps", horizon)
        return ns.unicycle_formation(paper_reference(horizon + extra, dt), displacements,
                                     **params)
    except TypeError as exc:
        raise ScenarioError(f"[nonlinear] {name}: {exc}") from None


def not_converged_warning(name: str, reason: str, sensing: bool) -> str:
    """The one warning of a run whose nominal did not converge (the library's own,
    design_about_nominal's once per design, is not repeated)."""
    text = f"{name}: the nominal did not converge ({reason}): it is no equilibrium"
    return text + ("; the sensing designs are made about it, and report.md assesses none "
                   "of the paper's claims" if sensing else "")


def run_nonlinear(document: dict[str, Any], out: str | os.PathLike[str]) -> dict[str, Any]:
    """Solve (or run receding horizon), certify, write summary.json and trajectory.png;
    with a ``[sensing]`` table, the sparse estimation experiment too (:func:`run_sensing`)."""
    from ..nonlinear import Certificate, receding_horizon, solve_ilq_game
    section = document.get("nonlinear")
    if not isinstance(section, dict):
        raise ScenarioError("a nonlinear scenario file needs a [nonlinear] table")
    solver = dict(document.get("solver", {}))
    unknown = sorted(set(solver) - set(SOLVER_KEYS))
    if unknown:
        raise ScenarioError(f"[solver] has unknown keys {unknown}; allowed: {list(SOLVER_KEYS)}")
    scenario = build_nonlinear_scenario(section)
    setup = None
    if "sensing" in document:
        if "receding" in document:
            raise ScenarioError("[sensing] and [receding] cannot be combined: the sparse design "
                                "is made about one nominal trajectory")
        setup = sensing_setup(document["sensing"], scenario)
    game = scenario.game if setup is None else setup.game
    result = solve_ilq_game(game, scenario.x0, certify=True, **solver)
    if not result.converged:
        warnings.warn(not_converged_warning(scenario.name, result.reason, setup is not None),
                      ScenarioWarning, stacklevel=2)
    assert isinstance(result.certificate, Certificate), "asked for with certify=True"
    summary: dict[str, Any] = {"scenario": scenario.name, "params": scenario.params,
               "converged": result.converged, "reason": result.reason,
               "iterations": result.iterations, "costs": result.costs.tolist(),
               "regularized": result.regularized,
               "certificate": {"improvement": result.certificate.improvement.tolist(),
                               "stationarity": result.certificate.stationarity.tolist()}}
    states = result.x
    steps = document.get("receding", {}).get("steps")
    if steps is not None:
        run = receding_horizon(scenario.game, scenario.x0, steps, **solver)
        states = run.x
        summary["receding"] = {"steps": steps, "converged": run.converged,
                               "iterations": run.iterations.tolist(),
                               "seconds": run.seconds.tolist()}
    out = Path(out)
    if setup is not None:
        summary["sensing"] = run_sensing(setup, result, out)
    write_json(out / "summary.json", summary)
    _trajectory_figure(scenario, states, out / "trajectory.png")
    return summary


# ----------------------------------------------------------------------------- [sensing]

#: The ``[sensing]`` table's keys and their types (docs/nonlinear_estimation.md).
SENSING_SCHEMA: Schema = {"gps_sigma": NUMBER, "odometry_sigma": NUMBER, "range_sigma": NUMBER,
                  "bearing_sigma": NUMBER, "process_std": dict, "prior_std": dict,
                  "lambdas": list, "adaptive": dict, "rollouts": int, "seed": int,
                  "r_th": NUMBER, "penalty": str, "noise_scales": list, "sweep_rollouts": int,
                  "agent_names": list, "peer_rollouts": int, "gps": bool, "bearings": bool,
                  "landmarks": list, "audit_rollouts": int}
#: Standard deviations per kind of vehicle state component.
STD_SCHEMA: Schema = {"position": NUMBER, "heading": NUMBER, "speed": NUMBER, "other": NUMBER}
SENSING_DEFAULTS: dict[str, Any] = dict(
    gps_sigma=0.5, odometry_sigma=0.1, range_sigma=0.2, bearing_sigma=0.02,
    process_std=dict(position=0.02, heading=0.005, speed=0.02, other=0.005),
    prior_std=dict(position=0.5, heading=0.05, speed=0.1, other=0.02),
    lambdas=[0.0, 0.01, 0.1, 1.0], adaptive=None, rollouts=500, seed=0, r_th=0.5,
    penalty="paper", noise_scales=[], sweep_rollouts=200, agent_names=None, peer_rollouts=100,
    gps=True, bearings=True, landmarks=[], audit_rollouts=2000)
#: The agents' names in figures and sensor names, per scenario.
AGENT_NAMES = {"unicycle-formation": ("R1", "R2", "R3"),
               "intersection": ("car 1", "car 2", "pedestrian")}
#: The fraction of the horizon at its end where the adaptive rule's λ grows without
#: bound (the Nash gains vanish), reported separately.
END_FRACTION = 0.1


@dataclass(frozen=True)
class Vehicle:
    """One agent's state indices: position (x, y), heading, speed, the others."""

    position: tuple[int, int]
    heading: int
    speed: int
    other: tuple[int, ...]


@dataclass(frozen=True)
class SensingSetup:
    """Everything :func:`run_sensing` needs, checked: the game with its process noise,
    the sensors, the prior, the cases and the Monte Carlo settings."""

    scenario: NonlinearScenario
    game: NonlinearGame
    sensing: NonlinearObservations
    targets: list[list[int]]
    prior_cov: NDArray[np.float64]
    cases: dict[str, CaseRegularization]
    agent_names: tuple[str, ...]
    settings: dict[str, Any]


def vehicles(game: NonlinearGame) -> list[Vehicle]:
    """Every agent's :class:`Vehicle` from its state slice [px, py, θ, ..., v]."""
    out = []
    for i, s in enumerate(game.state_slices):
        if s.stop - s.start < 4:
            raise ScenarioError(f"[sensing] needs every agent to be a vehicle [px, py, heading, "
                                f"..., speed]; agent {i} has {s.stop - s.start} states")
        out.append(Vehicle((s.start, s.start + 1), s.start + 2, s.stop - 1,
                           tuple(range(s.start + 3, s.stop - 1))))
    return out


def vehicle_noise(fleet: list[Vehicle], std: dict[str, float], n: int) -> NDArray[np.float64]:
    """The (n, n) diagonal covariance with each kind of component's standard deviation."""
    variance = np.zeros(n)
    for v in fleet:
        variance[list(v.position)] = std["position"] ** 2
        variance[v.heading] = std["heading"] ** 2
        variance[v.speed] = std["speed"] ** 2
        variance[list(v.other)] = std["other"] ** 2
    return np.diag(variance)


def vehicle_sensing(fleet: list[Vehicle], names: Sequence[str], settings: dict[str, Any],
                    ) -> tuple[NonlinearObservations, list[list[int]]]:
    """Each agent's GPS (unless ``gps`` is false), odometry, range to each landmark
    (``landmark k``) and range–bearing (range alone where ``bearings`` is false) to every
    other agent (named by the other agent), and the player each sensor observes (the
    adaptive rule's targets: the agent itself for its own sensors)."""
    from ..nonlinear import NonlinearObservations, gps, odometry, range_bearing, range_to
    sensors, targets = [], []
    for i, v in enumerate(fleet):
        own = [gps(v.position, settings["gps_sigma"], "GPS")] if settings["gps"] else []
        own += [odometry(v.speed, settings["odometry_sigma"], "odometry")]
        own += [range_to(v.position, point=point, sigma=settings["range_sigma"],
                         name=f"landmark {k}") for k, point in enumerate(settings["landmarks"])]
        others = [(j, w) for j, w in enumerate(fleet) if j != i]
        if settings["bearings"]:
            between = [range_bearing((*v.position, v.heading), w.position,
                                     settings["range_sigma"], settings["bearing_sigma"],
                                     name=names[j]) for j, w in others]
        else:
            between = [range_to(v.position, w.position, sigma=settings["range_sigma"],
                                name=names[j]) for j, w in others]
        sensors.append(own + between)
        targets.append([i] * len(own) + [j for j, _ in others])
    return NonlinearObservations(sensors), targets


def _checked_settings(table: dict[str, Any]) -> dict[str, Any]:
    """``[sensing]`` over the defaults, every key known and every number in range."""
    check_table("sensing", table, SENSING_SCHEMA)
    settings = {**SENSING_DEFAULTS, **table}
    for key in ("gps_sigma", "odometry_sigma", "range_sigma", "bearing_sigma", "r_th"):
        if not np.isfinite(settings[key]) or settings[key] <= 0:
            raise ScenarioError(f"'sensing.{key}' must be a positive number, got "
                                f"{settings[key]!r}")
    for key in ("process_std", "prior_std"):
        check_table(f"sensing.{key}", table.get(key, {}), STD_SCHEMA)
        settings[key] = {**SENSING_DEFAULTS[key], **table.get(key, {})}
        for kind, value in settings[key].items():
            if not np.isfinite(value) or value < 0:
                raise ScenarioError(f"'sensing.{key}.{kind}' must be a non-negative number, "
                                    f"got {value!r}")
    for key in ("lambdas", "noise_scales"):
        values = settings[key]
        if any(isinstance(v, bool) or not isinstance(v, NUMBER) or not np.isfinite(v) or v < 0
               for v in values):
            raise ScenarioError(f"'sensing.{key}' must be non-negative numbers, got {values!r}")
    if any(v == 0 for v in settings["noise_scales"]):
        raise ScenarioError("'sensing.noise_scales' must be positive numbers, got "
                            f"{settings['noise_scales']!r}")
    landmarks = settings["landmarks"]
    for k, point in enumerate(landmarks):
        if (not isinstance(point, list) or len(point) != 2 or any(
                isinstance(c, bool) or not isinstance(c, NUMBER) or not np.isfinite(c)
                for c in point)):
            raise ScenarioError(f"'sensing.landmarks[{k}]' must be a position [x, y] of two "
                                f"finite numbers, got {point!r}")
    if not settings["lambdas"] and settings["adaptive"] is None:
        raise ScenarioError("'sensing' needs 'lambdas' or 'adaptive' (no case to design)")
    for key in ("rollouts", "sweep_rollouts"):
        if settings[key] < 2:
            raise ScenarioError(f"'sensing.{key}' must be at least 2, got {settings[key]!r}")
    from ..nonlinear.audit import check_audit_rollouts
    try:
        check_audit_rollouts(settings["audit_rollouts"], "'sensing.audit_rollouts'")
    except SparseLQGError as exc:
        raise ScenarioError(str(exc)) from None
    if settings["peer_rollouts"] == 1 or settings["peer_rollouts"] < 0:
        raise ScenarioError("'sensing.peer_rollouts' must be 0 (no peers) or at least 2, got "
                            f"{settings['peer_rollouts']!r}")
    if settings["seed"] < 0:
        raise ScenarioError(f"'sensing.seed' must be a non-negative integer, got "
                            f"{settings['seed']!r}")
    if settings["penalty"] not in ("paper", "whitened"):
        raise ScenarioError(f"'sensing.penalty' must be 'paper' or 'whitened', got "
                            f"{settings['penalty']!r}")
    return settings


def _cases(settings: dict[str, Any], targets: list[list[int]],
           ) -> dict[str, CaseRegularization]:
    """Case label -> regularisation: each constant λ, then the adaptive rule."""
    cases: dict[str, CaseRegularization] = {
        f"λ = {number_label(v)}": ConstantRegularization(float(v)) for v in settings["lambdas"]}
    if settings["adaptive"] is not None:
        table = settings["adaptive"]
        check_table("sensing.adaptive", table, {"L1": NUMBER, "L2": NUMBER},
                     required=("L1", "L2"))
        try:
            cases["adaptive"] = ControlAdaptiveRegularization(table["L1"], table["L2"],
                                                              sensor_targets=targets)
        except SparseLQGError as exc:
            raise ScenarioError(f"'sensing.adaptive': {exc}") from None
    return cases


def sensing_setup(table: dict[str, Any], scenario: NonlinearScenario) -> SensingSetup:
    """The checked experiment of a ``[sensing]`` table on ``scenario``: its game again
    with the process noise W (the nominal does not depend on it; the design does)."""
    from ..nonlinear import NonlinearGame
    settings = _checked_settings(table)
    g = scenario.game
    fleet = vehicles(g)
    names = settings["agent_names"] or AGENT_NAMES.get(
        scenario.name, tuple(f"agent {i + 1}" for i in range(g.n_players)))
    if len(names) != g.n_players or not all(isinstance(x, str) and x for x in names):
        raise ScenarioError(f"'sensing.agent_names' must be {g.n_players} names, got {names!r}")
    W = vehicle_noise(fleet, settings["process_std"], g.n_states)
    game = NonlinearGame(g.dynamics, g.stage_costs, g.terminal_costs, state_dims=g.state_dims,
                         control_dims=g.control_dims, horizon=g.horizon, W=W)
    prior_cov = vehicle_noise(fleet, settings["prior_std"], g.n_states)
    sensing, targets = vehicle_sensing(fleet, names, settings)
    return SensingSetup(scenario, game, sensing, targets, prior_cov, _cases(settings, targets),
                        tuple(names), settings)


#: The start of design_about_nominal's warning on a nominal that did not converge.
NOT_CONVERGED = "design_about_nominal: the nominal did not converge"
#: The verdict of every claim about a nominal that did not converge.
NOT_ASSESSED = "not assessed (the nominal did not converge)"


@dataclass(frozen=True)
class SensingCase:
    """One case of the experiment: the design, its Monte Carlo and its check."""

    design: NonlinearDesign
    monte_carlo: NonlinearMonteCarlo     # its true trajectories x kept
    consistency: Consistency
    seconds: dict[str, float]


def _design(setup: SensingSetup, result: ILQResult, regularization: CaseRegularization,
            linearization: Linearization = "audited") -> NonlinearDesign:
    from ..nonlinear import design_about_nominal
    with warnings.catch_warnings():
        # said once by run_nonlinear, not once per design
        warnings.filterwarnings("ignore", NOT_CONVERGED, ScenarioWarning)
        return design_about_nominal(result, setup.sensing, setup.prior_cov,
                                    regularization=regularization, game=setup.game,
                                    r_th=setup.settings["r_th"],
                                    penalty=setup.settings["penalty"],
                                    linearization=linearization,
                                    audit_rollouts=setup.settings["audit_rollouts"])


def with_noise_scaled(setup: SensingSetup, result: ILQResult,
                      scale: float) -> tuple[SensingSetup, ILQResult]:
    """The experiment and its nominal with every noise's standard deviation times
    ``scale``: the sensors', the prior's and the process noise W. The nominal and the
    feedback strategy do not depend on W (an LQ game's Nash gains and feedforward do not,
    and the nominal is noise-free), so the result is the same but for its linearised
    game's W, whose Nash strategy is solved again (the same Γ, α) to carry its
    fingerprint."""
    from dataclasses import replace

    from ..game import LQGame
    from ..nash import solve_feedback_nash
    from ..nonlinear import NonlinearGame
    g, lq = setup.game, result.lq_game
    assert g.W is not None, "sensing_setup gives the game its process noise"
    game = NonlinearGame(g.dynamics, g.stage_costs, g.terminal_costs, state_dims=g.state_dims,
                         control_dims=g.control_dims, horizon=g.horizon, W=g.W * scale**2)
    noisier = LQGame(lq.A, lq.B, list(lq.Q), list(lq.q), list(lq.R), list(lq.r),
                     lq.W * scale**2, state_dims=lq.state_dims, control_dims=lq.control_dims,
                     c=list(lq.c), S=list(lq.S), drift=lq.d)
    scaled = replace(setup, game=game, sensing=setup.sensing.with_noise_scaled(scale),
                     prior_cov=setup.prior_cov * scale**2)
    return scaled, replace(result, lq_game=noisier, lq_strategy=solve_feedback_nash(noisier))


def play_case(setup: SensingSetup, result: ILQResult, regularization: CaseRegularization,
              linearization: Linearization = "audited") -> SensingCase:
    """Design about the nominal, play the closed loop, check the linearisation."""
    from ..nonlinear.closed_loop import consistency, monte_carlo
    began = time.perf_counter()
    nl = _design(setup, result, regularization, linearization)
    designed = time.perf_counter()
    mc = monte_carlo(nl, setup.settings["rollouts"], setup.settings["seed"], keep=("x",))
    played = time.perf_counter()
    return SensingCase(nl, mc, consistency(nl, mc),
                       {"design": designed - began, "monte_carlo": played - designed})


def _case_summary(setup: SensingSetup, case: SensingCase,
                  regularization: CaseRegularization) -> dict[str, Any]:
    from ..regularization import describe
    mc = case.monte_carlo
    return {"regularization": describe(regularization), "usage": overall_usage(setup, case.design),
            "usage_per_sensor": [u.tolist() for u in sensor_usage(
                case.design.used_on(setup.sensing.names))],
            "left_out": [list(pair) for pair in case.design.left_out],
            "cost_mean": mc.mean_cost.tolist(), "cost_sem": mc.sem_cost.tolist(),
            "cost_median": np.median(mc.cost, axis=0).tolist(),
            "consistency": case.consistency.summary(), "seconds": case.seconds,
            "engine": case.design.design.engine}


# ----------------------------------------------------------------------------- peers

#: The peers' labels: filterpy's filters reading every sensor at every step.
FILTER_PEERS = {"ekf": "filterpy EKF, every sensor", "ukf": "filterpy UKF, every sensor"}


def nees_summary(nees: NDArray[np.float64], dof: int, level: float = 0.95) -> dict[str, Any]:
    """Plain numbers of per-rollout NEES (R, N, T+1), each under its own predicted
    covariance: the fraction of (agent, step) whose average over the rollouts lies within
    :data:`~sparselqg.nonlinear.closed_loop.NEES_TOLERANCE` times n and in the χ² band,
    the mean NEES, and the fraction of rollouts outlying at some step (the measures of
    :func:`~sparselqg.nonlinear.closed_loop.consistency`)."""
    from scipy.stats import chi2

    from ..nonlinear.closed_loop import NEES_TOLERANCE, OUTLYING_PROBABILITY
    R = nees.shape[0]
    mean = nees.mean(axis=0)
    band = np.array([chi2.ppf(0.5 * (1 - level), R * dof),
                     chi2.ppf(0.5 * (1 + level), R * dof)]) / R
    low, high = NEES_TOLERANCE
    return {"rollouts": R, "dof": dof, "mean_nees": float(mean.mean()),
            "overall_within_tolerance": float(((mean >= low * dof) & (mean <= high * dof)).mean()),
            "overall_inside": float(((mean >= band[0]) & (mean <= band[1])).mean()),
            "outlying_fraction": (nees > chi2.ppf(OUTLYING_PROBABILITY, dof)).any(
                axis=2).mean(axis=0).tolist()}


def _peer_filter(kind: str, model: NonlinearModel, start: int, prior_mean: NDArray[np.float64],
                 prior_cov: NDArray[np.float64],
                 ) -> tuple[Any, Callable[[int, NDArray[np.float64]], None],
                            Callable[[int, NDArray[np.float64]], None]]:
    """Agent ``model.agent``'s filterpy filter (``kind`` "ekf" or "ukf") on every one of
    its sensors, with ``update(t, y)`` and ``predict(t, u)`` in the closed loop's terms
    (innovation angle rows wrapped; the UKF's mean of angles circular)."""
    from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

    from ..nonlinear import wrap_angle
    sensing, agent, n = model.sensing, model.agent, prior_mean.size
    V = sensing.noise(agent)
    angles = np.zeros(V.shape[0], dtype=bool)
    angles[list(sensing.angle_rows(agent))] = True

    def residual(a: ArrayLike, b: NDArray[np.float64]) -> NDArray[np.float64]:
        d = np.asarray(a, dtype=float) - b
        return np.where(angles, wrap_angle(d), d)

    def angle_mean(sigmas: NDArray[np.float64], weights: NDArray[np.float64],
                   ) -> NDArray[np.float64]:
        plain = weights @ sigmas
        circular = np.arctan2(weights @ np.sin(sigmas), weights @ np.cos(sigmas))
        return np.where(angles, circular, plain)

    def measure(x: NDArray[np.float64], t: int) -> NDArray[np.float64]:
        return sensing.measure(agent, x, start + t)
    if kind == "ukf":
        flt = UnscentedKalmanFilter(n, V.shape[0], 1.0, hx=measure,
                                    fx=lambda x, dt, t, u: model.predict(t, x, u),
                                    points=MerweScaledSigmaPoints(n, 1.0, 2.0, 0.0),
                                    residual_z=residual, z_mean_fn=angle_mean)

        def update(t: int, y: NDArray[np.float64]) -> None:
            flt.update(y, t=t)

        def predict(t: int, u: NDArray[np.float64]) -> None:
            flt.predict(t=t, u=u)
    else:
        flt = ExtendedKalmanFilter(n, V.shape[0])

        def update(t: int, y: NDArray[np.float64]) -> None:
            flt.update(y, lambda x: model.sensor_jacobian(t, x), lambda x: measure(x, t),
                       residual=residual)

        def predict(t: int, u: NDArray[np.float64]) -> None:
            F = model.dynamics_jacobian(t, flt.x, u)
            flt.x = model.predict(t, flt.x, u)
            flt.P = F @ flt.P @ F.T + flt.Q
    flt.x, flt.P, flt.R, flt.Q = prior_mean.copy(), prior_cov.copy(), V, model.W
    return flt, update, predict


def filter_peer(setup: SensingSetup, result: ILQResult, kind: str, rollouts: int,
                seed: int) -> dict[str, Any]:
    """The closed loop with every agent running filterpy's EKF or UKF (``kind``) on all its
    sensors at every step (no sparsity): the consistency and cost reference of the sparse
    designs. As in :func:`sparselqg.nonlinear.closed_loop.monte_carlo` each agent
    updates, estimates the joint control about the nominal at its estimate, applies its
    own player's part and predicts with it; its NEES is under its own filter's covariance.
    Its random numbers come from ``numpy.random.default_rng(seed)``, not the Monte
    Carlo's streams (another sample of the same noise). Returns ``usage`` (1), each
    player's ``cost_mean`` and ``cost_sem`` and :func:`nees_summary`'s numbers."""
    from ..nonlinear.closed_loop import NonlinearModel
    from ..nonlinear.fused import batched_game
    game, sensing = setup.game, setup.sensing
    N, T, n, start = sensing.n_agents, game.horizon, game.n_states, result.start
    models = [NonlinearModel(result, game, sensing, i) for i in range(N)]
    compiled = batched_game(game)
    roots = [np.linalg.cholesky(sensing.noise(i)) for i in range(N)]
    w_root, p_root = _sqrt_psd(models[0].W), _sqrt_psd(setup.prior_cov)
    mean0 = np.asarray(result.x[0], dtype=float)
    rng = np.random.default_rng(seed)
    cost, nees = np.zeros((rollouts, N)), np.empty((rollouts, N, T + 1))
    for r in range(rollouts):
        x = mean0 + p_root @ rng.standard_normal(n)
        filters = [_peer_filter(kind, m, start, mean0, setup.prior_cov) for m in models]
        for t in range(T + 1):
            u, estimated = np.zeros(game.n_controls), []
            for i, (flt, update, _) in enumerate(filters):
                update(t, sensing.measure(i, x, start + t)
                       + roots[i] @ rng.standard_normal(roots[i].shape[0]))
                e = x - flt.x
                nees[r, i, t] = e @ np.linalg.solve(flt.P, e)
                if t < T:
                    estimated.append(result.control(t, flt.x))
                    u[game.control_slices[i]] = estimated[i][game.control_slices[i]]
            if t == T:
                break
            cost[r] += np.asarray(compiled.stage(x[None], u[None], start + t))[0]
            for (_, _, predict), u_hat in zip(filters, estimated, strict=True):
                predict(t, u_hat)
            x = np.asarray(compiled.step(x[None], u[None], start + t))[0] \
                + w_root @ rng.standard_normal(n)
        cost[r] += np.asarray(compiled.terminal(x[None], start + T))[0]
    return {"usage": 1.0, "cost_mean": cost.mean(axis=0).tolist(),
            "cost_sem": (cost.std(axis=0, ddof=1) / np.sqrt(rollouts)).tolist(),
            **nees_summary(nees, n)}


def _sqrt_psd(S: np.ndarray) -> np.ndarray:
    """L with L Lᵀ = S for a positive semidefinite S."""
    w, Q = np.linalg.eigh(0.5 * (S + S.T))
    return Q * np.sqrt(np.clip(w, 0.0, None))


def _design_row(setup: SensingSetup, case: SensingCase) -> dict[str, Any]:
    """A design's row of the peers' table (its Monte Carlo's numbers)."""
    mc, check = case.monte_carlo, case.consistency
    return {"usage": overall_usage(setup, case.design),
            "left_out": [list(pair) for pair in case.design.left_out],
            "cost_mean": mc.mean_cost.tolist(),
            "cost_sem": mc.sem_cost.tolist(), "rollouts": mc.n_rollouts, "dof": check.dof,
            "mean_nees": float(check.nees.mean()),
            "overall_within_tolerance": float(check.within.mean()),
            "overall_inside": check.overall, "outlying_fraction": check.outlying.tolist()}


def peers(setup: SensingSetup, result: ILQResult,
          cases: dict[str, SensingCase]) -> dict[str, dict[str, Any]]:
    """The peers' table: every case's design (``cases``, the audited one) beside its
    statistical and its first-order design, and filterpy's EKF and UKF on every sensor
    where filterpy is installed and ``peer_rollouts`` > 0 (label -> row)."""
    rows = {f"{label} (audited)": _design_row(setup, case) for label, case in cases.items()}
    others: tuple[tuple[Linearization, str], ...] = (("statistical", "statistical"),
                                                      ("first_order", "first-order"))
    for linearization, how in others:
        rows.update({f"{label} ({how})": _design_row(setup, play_case(
            setup, result, setup.cases[label], linearization)) for label in cases})
    count = setup.settings["peer_rollouts"]
    try:
        import filterpy  # noqa: F401
    except ImportError:
        return rows
    for kind, label in FILTER_PEERS.items():
        if count:
            rows[label] = filter_peer(setup, result, kind, count, setup.settings["seed"])
    return rows


def run_sensing(setup: SensingSetup, result: ILQResult, out: Path) -> dict[str, Any]:
    """Every case designed, played and checked; a noise sweep where asked; the figures
    and report.md written to ``out``. Returns the summary's ``sensing`` entry."""
    from ..nonlinear.closed_loop import consistency_sweep
    cases = {label: play_case(setup, result, reg) for label, reg in setup.cases.items()}
    summary = {"settings": {k: v for k, v in setup.settings.items()},
               "sensors": setup.sensing.names, "targets": setup.targets,
               "nominal_costs": result.costs.tolist(),
               "cases": {label: _case_summary(setup, case, setup.cases[label])
                         for label, case in cases.items()},
               "peers": peers(setup, result, cases)}
    if setup.settings["noise_scales"]:
        label = "adaptive" if "adaptive" in cases else next(iter(cases))
        regularization = setup.cases[label]
        sweep = consistency_sweep(
            lambda scale: _design(*with_noise_scaled(setup, result, scale), regularization),
            setup.settings["noise_scales"], setup.settings["sweep_rollouts"],
            setup.settings["seed"])
        summary["noise_sweep"] = {"case": label, **sweep}
    claims = sensing_claims(setup, cases)
    # a design about a trajectory that is no equilibrium says nothing of the paper's claims
    summary["claims"] = claims if result.converged else [
        {**claim, "verdict": NOT_ASSESSED} for claim in claims]
    _sensing_figures(setup, result, cases, out)
    atomic_write_text(out / "report.md", sensing_report(setup, result, summary))
    return summary


# ----------------------------------------------------------------------------- claims

def _constant_levels(setup: SensingSetup) -> dict[str, ArrayLike]:
    """Label -> λ of the constant cases, in increasing λ."""
    levels = {label: reg.value for label, reg in setup.cases.items()
              if isinstance(reg, ConstantRegularization)}
    return dict(sorted(levels.items(), key=lambda item: float(np.max(item[1]))))


def _verdict(fraction: float, holds: float = 0.9, partly: float = 0.5) -> str:
    return "holds" if fraction >= holds else "partly" if fraction >= partly else "does not hold"


def skipping_pattern(used: Sequence[ArrayLike], norm: ArrayLike) -> tuple[float, float]:
    """Over agents and steps t = 1..T: the fraction of steps where an agent reads no
    sensor at which its covariance norm grows, and of those where it reads one at which
    the norm drops (against step t-1). ``used`` N × (T+1, P_i), ``norm`` (N, T+1)."""
    grows, drops = [], []
    for i, u in enumerate(used):
        measured = np.asarray(u)[1:].any(axis=1)
        change = np.diff(np.asarray(norm)[i])
        grows += list(change[~measured] > 0)
        drops += list(change[measured] < 0)
    return (float(np.mean(grows)) if grows else float("nan"),
            float(np.mean(drops)) if drops else float("nan"))


def adaptive_pattern(case: SensingCase, L2: float) -> dict[str, float]:
    """The adaptive rule's reads over the control steps: where the player's control does
    not depend on the observed agent (λ = L2, convention 15) and where it does, split there
    at the median λ; and in the last :data:`END_FRACTION` of the horizon."""
    d = case.design.design
    T = d.horizon
    lam = np.concatenate([np.asarray(x)[:T].ravel() for x in d.lam])
    used = np.concatenate([np.asarray(u)[:T].ravel() for u in d.used])
    step = np.concatenate([np.repeat(np.arange(T), np.asarray(u).shape[1]) for u in d.used])
    independent = lam == L2
    depends = ~independent
    low = depends & (lam <= np.median(lam[depends])) if depends.any() else depends
    end = step >= T - max(1, int(round(END_FRACTION * T)))

    def rate(mask: NDArray[np.bool_]) -> float:
        return float(used[mask].mean()) if mask.any() else float("nan")
    return {"independent": rate(independent), "depends": rate(depends),
            "depends_low_lambda": rate(low), "depends_high_lambda": rate(depends & ~low),
            "end_of_horizon": rate(end), "before_end": rate(~end)}


def paired_cost_difference(case: SensingCase, dense: SensingCase) -> dict[str, list[float]]:
    """Each player's cost minus the dense case's over the same rollouts (the same seed
    draws the same x_0 and noise): the mean difference with its standard error, and the
    relative difference of the medians (robust to a few diverging rollouts)."""
    diff = case.monte_carlo.cost - dense.monte_carlo.cost
    dense_median = np.median(dense.monte_carlo.cost, axis=0)
    return {"mean": diff.mean(axis=0).tolist(),
            "sem": (diff.std(axis=0, ddof=1) / np.sqrt(len(diff))).tolist(),
            "median_relative": ((np.median(case.monte_carlo.cost, axis=0) - dense_median)
                                / np.abs(dense_median)).tolist()}


#: "Costs little": every player's median cost at most this much above the dense case's.
COSTS_LITTLE = 0.05


def sensing_claims(setup: SensingSetup, cases: dict[str, SensingCase]) -> list[dict[str, str]]:
    """The paper's qualitative claims (README's reading of Fig. 2), each with a stated
    criterion, our numbers and a verdict."""
    levels = _constant_levels(setup)
    return [*_skipping_claim(levels, cases), *_covariance_claim(cases),
            *_adaptive_claims(setup, cases), *_sparse_cost_claim(levels, cases),
            _honesty_claim(cases)]


def _skipping_claim(levels: dict[str, ArrayLike],
                    cases: dict[str, SensingCase]) -> list[dict[str, str]]:
    """Larger λ skips more (where there are two constant levels to compare)."""
    usage = [cases[label].design.design.overall_usage() for label in levels]
    if len(usage) < 2:
        return []
    monotone = all(b <= a for a, b in itertools.pairwise(usage))
    return [{"claim": "Larger λ skips more measurements",
             "criterion": "overall usage non-increasing in λ and lower at the largest "
                          "λ than at the smallest",
             "numbers": ", ".join(f"{label}: {u:.3f}" for label, u in
                                  zip(levels, usage, strict=True)),
             "verdict": "holds" if monotone and usage[-1] < usage[0]
             else "does not hold"}]


def _covariance_claim(cases: dict[str, SensingCase]) -> list[dict[str, str]]:
    """The covariance grows while skipping and drops when measuring, in the design and
    in the Monte Carlo (over the cases that skip, if any)."""
    sparse = [label for label, case in cases.items() if case.design.design.overall_usage() < 1]
    if not sparse:
        return []
    predicted = [skipping_pattern(cases[k].design.design.used, cases[k].design.design.norm_post)
                 for k in sparse]
    realised = [skipping_pattern(cases[k].design.design.used, np.linalg.norm(
        cases[k].monte_carlo.error_second_moment(), axis=(2, 3))) for k in sparse]
    grow, drop = np.nanmean(predicted, axis=0)
    mc_grow, mc_drop = np.nanmean(realised, axis=0)
    return [{"claim": "The covariance grows while measurements are skipped and drops "
                      "when they are taken",
             "criterion": "over the cases that skip, agents and steps: the fraction "
                          "of skipped steps where ‖Σ^i_t‖_F grows and of measured steps "
                          "where it drops, for the design's Σ and for the Monte Carlo "
                          "E[e eᵀ]; holds at 0.9",
             "numbers": f"design: grows {grow:.2f}, drops {drop:.2f}; Monte Carlo: "
                        f"grows {mc_grow:.2f}, drops {mc_drop:.2f}",
             "verdict": _verdict(min(grow, drop)) + " (design), " + _verdict(
                 min(mc_grow, mc_drop)) + " (Monte Carlo)"}]


def _adaptive_claims(setup: SensingSetup,
                     cases: dict[str, SensingCase]) -> list[dict[str, str]]:
    """The adaptive rule's two claims: it measures where the control depends on the
    measured agent, and nobody measures at the end (where there is an adaptive case)."""
    if "adaptive" not in cases:
        return []
    adaptive = setup.cases["adaptive"]
    assert isinstance(adaptive, ControlAdaptiveRegularization), "_cases makes it so"
    pattern = adaptive_pattern(cases["adaptive"], adaptive.L2)
    ordered = (pattern["depends_low_lambda"] >= pattern["depends_high_lambda"])
    return [{"claim": "The adaptive rule measures where the control depends on the "
                      "measured agent",
             "criterion": "usage of the sensors whose agent the player's gain reads "
                          "(low λ = L1/‖Γ^i[j]‖ first) against those it does not "
                          "(λ = L2)",
             "numbers": (f"depends: {pattern['depends']:.3f} (low-λ half "
                         f"{pattern['depends_low_lambda']:.3f}, high-λ half "
                         f"{pattern['depends_high_lambda']:.3f}); does not depend "
                         f"(λ = L2): {pattern['independent']:.3f}"),
             "verdict": "holds" if ordered else "does not hold"},
            {"claim": "Near the end of the horizon the gains vanish and nobody "
                      "measures",
             "criterion": f"adaptive usage in the last {END_FRACTION:.0%} of the "
                          "control steps against before; holds below 0.02",
             "numbers": f"end {pattern['end_of_horizon']:.3f}, before "
                        f"{pattern['before_end']:.3f}",
             "verdict": "holds" if pattern["end_of_horizon"] < 0.02 else
             "partly" if pattern["end_of_horizon"] < pattern["before_end"]
             else "does not hold"}]


def _sparse_cost_claim(levels: dict[str, ArrayLike],
                       cases: dict[str, SensingCase]) -> list[dict[str, str]]:
    """Sparse sensing costs little against the case that reads every sensor (λ = 0),
    paired over the same rollouts (where there is such a case)."""
    dense = next((label for label, reg in levels.items() if np.all(np.asarray(reg) == 0)), None)
    if dense is None:
        return []
    rows, verdicts = [], []
    for label, case in cases.items():
        if label != dense:
            d = paired_cost_difference(case, cases[dense])
            holds = max(d["median_relative"]) <= COSTS_LITTLE
            verdicts.append(f"{label} {'holds' if holds else 'does not hold'}")
            rows.append(f"{label}: mean " + ", ".join(
                f"{m:+.4g} ± {e:.2g}" for m, e in zip(d["mean"], d["sem"], strict=True))
                + "; median " + ", ".join(f"{r:+.1%}" for r in d["median_relative"]))
    return [{"claim": "Sparse sensing costs little against reading every sensor",
             "criterion": f"each player's cost minus that of {dense} over the same "
                          "rollouts (paired): the mean difference ± its standard "
                          "error, and the medians' relative difference; holds for a "
                          f"case when no median is more than {COSTS_LITTLE:.0%} above",
             "numbers": "; ".join(rows), "verdict": ", ".join(verdicts)}]


def _honesty_claim(cases: dict[str, SensingCase]) -> dict[str, str]:
    """The design's covariance is the error covariance: its NEES consistency, judged by
    the measure that does not tighten with the rollouts (the χ² band does: at 2,048
    rollouts and n = 12 it is ±1.8 %, and a design 4 % conservative leaves it)."""
    from ..nonlinear.audit import HONEST_OUTLYING

    checks = {label: c.consistency for label, c in cases.items()}

    def verdict(c: Consistency) -> str:
        within = float(c.within.mean())
        return _verdict(within if c.outlying.max() <= HONEST_OUTLYING else min(within, 0.5))
    return {"claim": "The design's covariance is the error covariance (the "
                     "linearisation is honest)",
            "criterion": "the fraction of (agent, step) whose average NEES over the "
                         "rollouts lies within [0.8 n, 1.25 n] (holds at 0.9), with at "
                         "most 1 % of the rollouts outlying (NEES beyond the χ²_n quantile "
                         "1 - 1e-6 at some step; more: partly at best); beside it the "
                         "fractions in the 95 % χ² bands of the average and the median",
            "numbers": "; ".join(f"{label}: within {c.within.mean():.2f}, outlying "
                                 f"{c.outlying.max():.3f}, average in band {c.overall:.2f}, "
                                 f"median in band {c.median_fraction.mean():.2f}"
                                 for label, c in checks.items()),
            "verdict": ", ".join(f"{label} {verdict(c)}" for label, c in checks.items())}


def _stds(std: dict[str, float]) -> str:
    return ", ".join(f"{kind} {value:g}" for kind, value in std.items())


def sensing_report(setup: SensingSetup, result: ILQResult, summary: dict[str, Any]) -> str:
    """report.md: the settings, one row per case, each claim with its verdict."""
    s = setup.settings
    lines = [f"# Sparse estimation about the nominal: {setup.scenario.name}", "",
             f"Nominal: {'converged' if result.converged else 'NOT converged'} in "
             f"{result.iterations} iterations ({result.reason}); T = {result.lq_game.horizon}, "
             f"noise-free costs {', '.join(f'{c:.4g}' for c in result.costs)}.", "",
             *([] if result.converged else [
                 "**The nominal did not converge: it is no equilibrium, and the claims below "
                 "are not assessed** (their numbers are shown for what they are worth; solve "
                 "to convergence, e.g. with more [solver] max_iterations or some damping, "
                 "for a verdict).", ""]),
             f"Sensors of every agent: {_sensors_line(s)}. Process noise std per step: "
             f"{_stds(s['process_std'])}; prior std: {_stds(s['prior_std'])}. {s['rollouts']} "
             "rollouts, "
             f"seed {s['seed']}, r_th = {s['r_th']}, penalty {s['penalty']}.", "",
             "| case | usage | " + " | ".join(f"cost {n} (mean ± sem)" for n in setup.agent_names)
             + " | average NEES in band | median NEES in band | outlying rollouts |",
             "|---" * (5 + len(setup.agent_names)) + "|"]
    for label, case in summary["cases"].items():
        costs = " | ".join(f"{m:.5g} ± {e:.2g}" for m, e in zip(case["cost_mean"],
                                                                 case["cost_sem"], strict=True))
        check = case["consistency"]
        lines.append(f"| {label} | {case['usage']:.3f} | {costs} | "
                     f"{check['overall_inside']:.2f} | "
                     f"{np.mean(check['median_fraction_inside']):.2f} | "
                     f"{max(check['outlying_fraction']):.3f} |")
    lines += ["", "Usage per agent and sensor (fraction of the T control steps, convention 13):",
              ""]
    for label, case in summary["cases"].items():
        per = "; ".join(f"{agent}: " + ", ".join(f"{name} {u:.2f}" for name, u in zip(
            names, usage, strict=True)) for agent, names, usage in zip(
            setup.agent_names, setup.sensing.names, case["usage_per_sensor"], strict=True))
        lines.append(f"- {label}: {per}")
    lines += _peers_lines(setup, summary["peers"])
    lines += ["", "## The paper's claims", ""]
    for claim in summary["claims"]:
        lines += [f"### {claim['claim']}: {claim['verdict']}", "",
                  f"Criterion: {claim['criterion']}.", "", f"Ours: {claim['numbers']}.", ""]
    if "noise_sweep" in summary:
        sweep = summary["noise_sweep"]
        lines += ["## Where the linearisation stops being trustworthy", "",
                  f"The {sweep['case']} case with every noise's standard deviation (the "
                  "sensors', the prior's, the process noise's) times a scale:", "",
                  "| scale | NEES in band | mean NEES |", "|---|---|---|"]
        lines += [f"| {sc} | {f:.2f} | {m:.3g} |" for sc, f, m in zip(
            sweep["scales"], sweep["fraction_inside"], sweep["mean_nees"], strict=True)]
        untrusted = [sc for sc, f in zip(sweep["scales"], sweep["fraction_inside"], strict=True)
                     if f < 0.8]
        lines += ["", "Scales whose fraction inside the band falls below 0.8: "
                  + (", ".join(map(str, untrusted)) if untrusted else "none of these") + ".", ""]
    return "\n".join(lines) + "\n"


def _peers_lines(setup: SensingSetup, rows: dict[str, dict[str, Any]]) -> list[str]:
    """report.md's table of the designs and their references (:func:`peers`)."""
    lines = ["", "## Beside the peers", "",
             "Each case's audited design (the default: the statistical design's decisions "
             "with refitted gains and an iterated update of every nonlinear read, checked "
             "by its own Monte Carlo and made again without any sensor that left an agent "
             "over-confident), its statistical design (one gain step) and its first-order design "
             "(Jacobians at the nominal), and filterpy's EKF and UKF reading every sensor at "
             "every step (their NEES under each rollout's own covariance; their own random "
             "draws). NEES within: the fraction of (agent, step) whose average NEES over "
             "the rollouts lies in [0.8 n, 1.25 n]; in band: in its 95 % χ² band (which "
             "tightens with the rollouts); outlying: the largest fraction of an agent's "
             "rollouts beyond the χ²_n quantile 1 − 1e-6 at some step.", "",
             "| design | rollouts | usage | " + " | ".join(
                 f"cost {n} (mean ± sem)" for n in setup.agent_names)
             + " | NEES within | NEES in band | mean NEES / n | outlying |",
             "|---" * (8 + len(setup.agent_names)) + "|"]
    for label, row in rows.items():
        costs = " | ".join(f"{m:.5g} ± {e:.2g}" for m, e in zip(row["cost_mean"],
                                                                 row["cost_sem"], strict=True))
        lines.append(f"| {label} | {row['rollouts']} | {row['usage']:.3f} | {costs} | "
                     f"{row['overall_within_tolerance']:.2f} | {row['overall_inside']:.2f} | "
                     f"{row['mean_nees'] / row['dof']:.2f} | "
                     f"{max(row['outlying_fraction']):.3f} |")
    dropped = {label: row["left_out"] for label, row in rows.items() if row.get("left_out")}
    if dropped:
        lines += ["", "Left out by the audit (their reads left an agent's errors in two "
                  "modes, which no covariance describes; the usage counts them as never "
                  "read):", ""]
        lines += [f"* {label}: " + ", ".join(f"{setup.agent_names[i]}'s {name}"
                                            for i, name in pairs)
                  for label, pairs in dropped.items()]
    return lines


def summary_lines(summary: dict[str, Any]) -> list[str]:
    """A few lines on a nonlinear run's ``summary.json`` (what ``sparselqg run`` prints):
    the nominal, and each sensing case's usage, mean costs and consistency."""
    lines = [f"{summary['scenario']}: {'converged' if summary['converged'] else 'NOT converged'} "
             f"in {summary['iterations']} iterations; nominal costs "
             + ", ".join(f"{c:,.2f}" for c in summary["costs"])]
    for label, case in summary.get("sensing", {}).get("cases", {}).items():
        lines.append(f"{label}: sensor usage {case['usage']:.3f}; mean cost "
                     + ", ".join(f"{m:,.2f} ± {e:.2g}" for m, e in zip(
                         case["cost_mean"], case["cost_sem"], strict=True))
                     + f"; NEES in band {case['consistency']['overall_inside']:.2f}")
    return lines


# ----------------------------------------------------------------------------- figures

def _sensing_figures(setup: SensingSetup, result: ILQResult, cases: dict[str, SensingCase],
                     out: Path) -> None:
    from .plots import plot_sensor_usage
    dt = setup.scenario.params.get("dt", 1.0)
    plot_sensor_usage({label: _usage_on(setup, c.design) for label, c in cases.items()},
                      setup.sensing.names, setup.agent_names, dt, stem=out / "sensor_usage",
                      agents=None)
    sensing_events_figure(setup, result, cases, out / "sensing_events")
    consistency_figure(setup, cases, dt, out / "consistency")


def _sensors_line(s: dict[str, Any]) -> str:
    """report.md's words for the sensors of every agent (:func:`vehicle_sensing`)."""
    parts = [f"GPS (σ = {s['gps_sigma']})"] if s["gps"] else []
    parts.append(f"odometry (σ = {s['odometry_sigma']})")
    if s["landmarks"]:
        parts.append(f"range to each of {len(s['landmarks'])} landmarks (σ = {s['range_sigma']})")
    parts.append(f"range–bearing to each other agent (σ = {s['range_sigma']}, "
                 f"{s['bearing_sigma']} rad)" if s["bearings"] else
                 f"range to each other agent (σ = {s['range_sigma']})")
    return ", ".join(parts)


def _own_sensors(setup: SensingSetup) -> str:
    """The kinds of sensor the first agent reads of itself, for a legend:
    "GPS/odometry", ... (its sensor names, a landmark's number dropped)."""
    kinds = dict.fromkeys(name.rstrip("0123456789 ") for name, observed in zip(
        setup.sensing.names[0], setup.targets[0], strict=True) if observed == 0)
    return "/".join(kinds)


def overall_usage(setup: SensingSetup, design: NonlinearDesign) -> float:
    """The fraction of (agent, sensor, control step) slots of the experiment's sensors
    that ``design`` reads (a sensor its audit left out counts as never read)."""
    return share_read(design.used_on(setup.sensing.names))


@dataclass(frozen=True)
class _Usage:
    """A design's reads on the experiment's sensors and its covariance norms (what
    :func:`~sparselqg.studies.plots.plot_sensor_usage` draws)."""

    used: list[NDArray[np.bool_]]
    norm_post: NDArray[np.float64]


def _usage_on(setup: SensingSetup, design: NonlinearDesign) -> _Usage:
    return _Usage(design.used_on(setup.sensing.names), np.asarray(design.design.norm_post))


def sensing_events_figure(setup: SensingSetup, result: ILQResult,
                          cases: dict[str, SensingCase],
                          stem: str | os.PathLike[str] | None) -> Figure:
    """One panel per case: the nominal paths (dashed), rollout 0's true paths, a dot
    where an agent reads its own GPS or odometry and a line to the agent whose range and
    bearing it reads, at each step it does."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from .plots import PAGE_WIDTH_IN, PANEL_LETTERS, STYLE, finish_figure, series_colors
    fleet = vehicles(setup.game)
    colors = series_colors(len(fleet))
    ncols = min(len(cases), 3)
    nrows = math.ceil(len(cases) / ncols)
    xlim = _extent(result.x, cases, [v.position[0] for v in fleet])
    ylim = _extent(result.x, cases, [v.position[1] for v in fleet])
    with matplotlib.rc_context(STYLE):
        width = PAGE_WIDTH_IN / ncols
        # panels of equal aspect: each as tall as its data, plus its title and ticks
        # (a fixed square left too little room for a title above a taller extent)
        panel = width * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
        fig = Figure(figsize=(PAGE_WIDTH_IN, 0.6 + nrows * (panel + 0.3)),
                     layout="constrained")
        axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False).ravel()
        for ax in axes[len(cases):]:
            ax.set_visible(False)
        for k, (label, case) in enumerate(cases.items()):
            ax, x = axes[k], _first_rollout(case)
            reads = case.design.used_on(setup.sensing.names)
            for path in setup.scenario.paths.values():
                ax.plot(path[:, 0], path[:, 1], ":", color="0.6", lw=0.7)
            for i, v in enumerate(fleet):
                px, py = v.position
                ax.plot(result.x[:, px], result.x[:, py], "--", color=colors[i], lw=0.7)
                ax.plot(x[:, px], x[:, py], color=colors[i], lw=1.0)
                used = reads[i]
                observed = np.asarray(setup.targets[i])
                own = used[:, observed == i].any(axis=1)
                ax.plot(x[own, px], x[own, py], "o", color=colors[i], ms=2.2)
                for col in np.flatnonzero(observed != i):
                    qx, qy = fleet[observed[col]].position
                    for t in np.flatnonzero(used[:, col]):
                        ax.plot([x[t, px], x[t, qx]], [x[t, py], x[t, qy]], color=colors[i],
                                lw=0.4, alpha=0.5)
            ax.set_title(f"({PANEL_LETTERS[k]}) {label}: usage "
                         f"{overall_usage(setup, case.design):.2f}")
            ax.set_aspect("equal", adjustable="box")
            ax.grid(True)
        axes[0].set_xlim(*xlim)
        axes[0].set_ylim(*ylim)
        handles = [Line2D([], [], color=colors[i], label=name)
                   for i, name in enumerate(setup.agent_names)]
        handles += [Line2D([], [], color="0.3", ls="--", lw=0.7, label="nominal"),
                    Line2D([], [], color="0.3", marker="o", ms=2.2, ls="none",
                           label=f"own {_own_sensors(setup)} read"),
                    Line2D([], [], color="0.3", lw=0.4,
                           label="range–bearing read" if setup.settings["bearings"]
                           else "range read")]
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles),
                   frameon=False)
        return finish_figure(fig, stem)


def _first_rollout(case: SensingCase) -> NDArray[np.float64]:
    """(T+1, n) the true states of the case's rollout 0."""
    x = case.monte_carlo.x
    assert x is not None, "play_case keeps the true trajectories"
    return x[0]


def _extent(nominal: NDArray[np.float64], cases: dict[str, SensingCase],
            columns: list[int]) -> tuple[float, float]:
    """The range of the agents' coordinates ``columns`` over the nominal and every case's
    rollout 0, with a margin (the lanes of a scenario reach far beyond)."""
    values = np.concatenate([nominal[:, columns].ravel(),
                             *(_first_rollout(c)[:, columns].ravel() for c in cases.values())])
    low, high = float(values.min()), float(values.max())
    margin = 0.1 * (high - low) + 2.0
    return low - margin, high + margin


def consistency_figure(setup: SensingSetup, cases: dict[str, SensingCase], dt: float,
                       stem: str | os.PathLike[str] | None) -> Figure:
    """One panel per case: each agent's average NEES over n at each step against the
    95 % band of a consistent estimator (shaded), log scale."""
    import matplotlib
    from matplotlib.figure import Figure

    from .plots import PAGE_WIDTH_IN, PANEL_LETTERS, STYLE, finish_figure, series_colors
    colors = series_colors(len(setup.agent_names))
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(PAGE_WIDTH_IN, 1.9), layout="constrained")
        axes = fig.subplots(1, len(cases), sharey=True, squeeze=False)[0]
        for k, (label, case) in enumerate(cases.items()):
            check, ax = case.consistency, axes[k]
            time_axis = np.arange(check.nees.shape[1]) * dt
            ax.axhspan(*(check.band / check.dof), color="0.85", label="95 % band")
            for i, name in enumerate(setup.agent_names):
                ax.plot(time_axis, check.nees[i] / check.dof, color=colors[i], label=name)
            ax.set_yscale("log")
            ax.set_title(f"({PANEL_LETTERS[k]}) {label}")
            ax.set_xlabel("time [s]")
            ax.grid(True)
        axes[0].set_ylabel("average NEES / n")
        axes[0].legend(fontsize=6)
        return finish_figure(fig, stem)


def _trajectory_figure(scenario: NonlinearScenario, states: NDArray[np.float64],
                       path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, line in scenario.paths.items():
        ax.plot(line[:, 0], line[:, 1], ":", color="grey", label=name)
    for k, (ix, iy) in enumerate(scenario.positions):
        ax.plot(states[:, ix], states[:, iy], "-", label=f"agent {k + 1}")
        ax.plot(states[0, ix], states[0, iy], "o", color=ax.lines[-1].get_color())
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(scenario.name)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
