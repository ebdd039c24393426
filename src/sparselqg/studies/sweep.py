"""Parameter sweeps: many designs and Monte Carlo runs, on Dask.

A sweep file (TOML, docs/sweeps.md) names a scenario and a grid of parameters.
Every point of the grid's Cartesian product, for every seed, is one task: design
the estimator, simulate the rollouts, keep a handful of numbers. The tasks run on
Dask's distributed scheduler, either a :class:`distributed.LocalCluster` started
here or an existing cluster named by its scheduler's address, or in this process
(for comparison).

A sweep of a ``[nonlinear]`` scenario file with ``[sensing]`` designs about the
nominal of an iterative LQ game instead (:mod:`sparselqg.studies.nonlinear_sweep`):
each distinct nominal is solved once, here, and sent to every worker with the
tasks; its rows hold the design's consistency (the NEES columns) beside usage and
the mean costs.

The output folder holds

* ``sweep.toml`` and ``sweep.json``: the sweep file as given, and the fingerprint
  of every input the results depend on (the sweep and scenario documents, each
  matrix file's SHA-256, the package version) that ``--resume`` compares against,
  so that a resumed sweep never mixes inputs;
* ``tasks/<id>.json``: each task's row with the task's identity and a checksum
  of both, written atomically as the task completes, so an interrupted sweep
  resumes without recomputing anything; ``--resume`` reads them as strict JSON
  and adopts a row only when its checksum, its task's identity and every value's
  type and range hold (a file that fails is run again, and a warning says so);
* ``results.csv``: one row per point and seed, in grid order then seed order;
  only numbers that the inputs determine, printed at full precision, so the
  same sweep gives the same bytes on any engine;
* ``tradeoff.png`` (and ``.pdf``): sensor usage against the exact expected total
  cost (a nonlinear sweep's: the mean cost over the rollouts), one point per grid
  point (averaged over the seeds), with the Pareto front.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._version import __version__
from ..errors import ScenarioError, SparseLQGError
from . import nonlinear_sweep
from .cases import BUILTINS, SHIPPED, RunSpec, parse_run_spec, read_toml, shipped_file
from .engine import (
    CONNECT_TIMEOUT,
    IN_PROCESS,
    WORKER_TIMEOUT,
    check_local_workers,
    check_scheduler_address,
    check_seconds,
    probe_scheduler,
    run_tasks,
)
from .outputs import (
    MARKER,
    add_to_marker,
    atomic_write_bytes,
    atomic_write_csv,
    check_replaceable,
    exclusive_destination,
    holds_results,
    is_results_folder,
    read_checked_json,
    read_json,
    set_aside,
    side_folders,
    staging_folder,
    write_checked_json,
    write_json,
    write_marker,
)

if TYPE_CHECKING:      # Dask is optional (the [cluster] extra): for the annotations only
    from distributed import Client

__all__ = ["IN_PROCESS", "SweepTask", "Sweep", "load_sweep", "run_sweep_task",
           "run_nonlinear_sweep_task", "solve_nominals", "run_sweep"]

#: Keys that set how a run is designed and simulated rather than the scenario.
RUN_KEYS = ("regularization", "r_th", "solver", "penalty", "rollouts")

#: The keys that only a sweep of a ``[nonlinear]`` scenario has (docs/sweeps.md).
NONLINEAR_ONLY_KEYS = ("linearization", "noise_scale")

#: The top-level keys of a sweep file and their TOML types.
SWEEP_SCHEMA: dict[str, type | tuple[type, ...]] = {
    "scenario": str, "rollouts": int, "seeds": list, "solver": str, "penalty": str,
    "r_th": (int, float), "regularization": dict, "linearization": str,
    "noise_scale": (int, float), "overrides": dict, "grid": dict}

#: The tables of a custom scenario whose ``file`` names a matrix file (``.npz``).
MATRIX_TABLES = ("game", "observations", "prior")

#: How the message of a scheduler, or all the workers, lost mid-sweep ends.
RESUME_HINT = "; the finished tasks are stored: rerun with --resume once the cluster is back"

#: The tradeoff figure annotates its points only up to this many grid points.
MAX_LABELLED_POINTS = 12

RESULTS_CSV = "results.csv"
TRADEOFF_STEM = "tradeoff"
TASKS_FOLDER = "tasks"
RESOLVED_SWEEP = "sweep.json"
SWEEP_COPY = "sweep.toml"
#: The files a sweep writes in its folder when it completes (its marker's
#: manifest gets them then; ``tasks/`` holds records that check themselves).
RESULT_FILES = (RESULTS_CSV, f"{TRADEOFF_STEM}.png", f"{TRADEOFF_STEM}.pdf")


def _canonical_json(value: object) -> str:
    """One spelling per value: sorted keys, no spaces, floats as ``repr``."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _digest(value: object) -> str:
    """A short hash of a value's canonical JSON."""
    return hashlib.sha256(_canonical_json(value).encode()).hexdigest()[:20]


def _as_numbers(value: Any) -> Any:
    """``value`` with every integer as a float (not a bool): ``1`` and ``1.0`` are one
    grid value."""
    if isinstance(value, dict):
        return {key: _as_numbers(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_as_numbers(item) for item in value]
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _value_label(value: object) -> str:
    """A grid value as it appears in ``results.csv``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (int, str)):
        return str(value)
    return _canonical_json(value)


@dataclass(frozen=True, eq=False)
class SweepTask:
    """One grid point and one seed: everything a worker needs to run it.

    Attributes
    ----------
    task_id : str
        A stable name: a hash of ``point``, ``seed``, ``fixed`` and ``inputs``,
        so that a stored row is adopted only by the very same task.
    point : dict
        Grid key -> value, in the grid's order (the TOML values as written).
    seed : int
        The simulation seed.
    fixed : dict
        The sweep's fixed settings: top-level ``rollouts``, ``solver``, ``r_th``,
        ``regularization`` and the ``[overrides]`` table.
    scenario_doc : dict
        The scenario document given to
        :func:`~sparselqg.studies.cases.parse_run_spec`.
    scenario_base : str
        The folder that the scenario's relative paths (``.npz`` files) start from.
    scenario_source : str
        Where the scenario came from (a built-in name or a file path).
    inputs : str
        A hash of everything the results depend on: the sweep and scenario
        documents, the content of every matrix file and the package version.
    matrix_files : dict
        ``"game.file"`` -> ``{"path": ..., "sha256": ...}`` for every ``.npz``
        file the scenario names: a worker checks the file it reads is that one.
    """

    task_id: str
    point: dict
    seed: int
    fixed: dict
    scenario_doc: dict
    scenario_base: str
    scenario_source: str
    inputs: str
    matrix_files: dict

    @property
    def key(self) -> str:
        """The task's Dask key."""
        return f"sparselqg-sweep-{self.task_id}"

    @property
    def overrides(self) -> dict:
        """The ``overrides`` of :func:`~sparselqg.studies.cases.parse_run_spec`."""
        return {**self.fixed, **self.point, "seed": self.seed}

    @property
    def identity(self) -> dict:
        """What the task's results depend on, as stored with its row."""
        return {"id": self.task_id, "point": self.point, "seed": self.seed,
                "fixed": self.fixed, "inputs": self.inputs}

    @property
    def description(self) -> str:
        """The task in words, for a message: ``grid point {"r_th":0.5} seed 0`` (or
        ``seed 0`` in a sweep without a grid)."""
        where = f"grid point {_canonical_json(self.point)} " if self.point else ""
        return f"{where}seed {self.seed}"


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep file.

    Attributes
    ----------
    source : pathlib.Path
        The sweep file.
    grid : dict
        Grid key -> list of values, in the file's order.
    seeds : tuple of int
    n_players : int
        The most players of any grid point (``results.csv`` has one
        ``mean_cost_R<i>`` column per player).
    resolved : dict
        The fingerprint of the sweep's inputs, what ``--resume`` checks against
        the folder's ``sweep.json``: the sweep document (``"sweep"``), the
        scenario document it names (``"scenario"``, and ``"scenario_file"``, its
        path), the path and SHA-256 of every matrix file the scenario names
        (``"matrix_files"``) and the package version (``"sparselqg"``).
    tasks : tuple of SweepTask
        Grid order (the first key varies slowest), then seed order.
    nonlinear : bool
        Whether the scenario is a ``[nonlinear]`` file's (its tasks design about the
        nominal of an iterative LQ game, :mod:`sparselqg.studies.nonlinear_sweep`).
    """

    source: Path
    grid: dict
    seeds: tuple
    n_players: int
    resolved: dict
    tasks: tuple
    nonlinear: bool = False

    @property
    def columns(self) -> list[str]:
        """The header of ``results.csv``."""
        return [*self.grid, "seed", *_number_columns(self.nonlinear, self.n_players)]


def _number_columns(nonlinear: bool, n_players: int) -> list[str]:
    """The numbers of a row of ``n_players`` players, in ``results.csv``'s order."""
    if nonlinear:
        return nonlinear_sweep.number_columns(n_players)
    costs = [f"mean_cost_R{i + 1}" for i in range(n_players)]
    exact = [f"expected_cost_R{i + 1}" for i in range(n_players)]
    return ["sensor_usage", *costs, "mean_cost", *exact, "expected_cost",
            "mean_trace_Sigma_post"]


def _check_sweep_doc(doc: dict, source: str) -> None:
    """Every top-level key known and of its type; seeds and grid well formed."""
    for key, value in doc.items():
        if key not in SWEEP_SCHEMA:
            raise ScenarioError(f"{source}: unknown key '{key}' (allowed: "
                                f"{', '.join(SWEEP_SCHEMA)})")
        types = SWEEP_SCHEMA[key]
        if isinstance(value, bool) or not isinstance(value, types):
            kinds: dict = {str: "a string", int: "an integer", list: "an array",
                           dict: "a table"}
            kind = kinds.get(types, "a number")
            raise ScenarioError(f"{source}: '{key}' must be {kind}, got {value!r}")
    if "scenario" not in doc:
        raise ScenarioError(f"{source}: the key 'scenario' is needed (a built-in scenario, "
                            f"{' or '.join(map(repr, BUILTINS))}, or a scenario file)")
    if "rollouts" in doc and doc["rollouts"] < 1:
        raise ScenarioError(f"{source}: 'rollouts' must be a positive integer, "
                            f"got {doc['rollouts']}")
    if "seeds" in doc:
        seeds = doc["seeds"]
        if not seeds:
            raise ScenarioError(f"{source}: 'seeds' must not be empty")
        for seed in seeds:
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ScenarioError(f"{source}: 'seeds' must hold non-negative integers, "
                                    f"got {seed!r}")
        if len(set(seeds)) != len(seeds):
            raise ScenarioError(f"{source}: 'seeds' lists a seed twice: {seeds}")
    overrides = doc.get("overrides", {})
    for key in overrides:
        if key in RUN_KEYS or key in NONLINEAR_ONLY_KEYS or key == "seed":
            raise ScenarioError(f"{source}: 'overrides.{key}' is not a scenario parameter: "
                                f"give '{key}' at the top level (or 'seeds')")
    for key, values in doc.get("grid", {}).items():
        if key in ("seed", "seeds"):
            raise ScenarioError(f"{source}: 'grid.{key}': give the seeds as the top-level "
                                "'seeds'")
        if key in doc or key in overrides:
            where = "the top level" if key in doc else "[overrides]"
            raise ScenarioError(f"{source}: 'grid.{key}' is also fixed at {where}: "
                                "give it in one place")
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{source}: 'grid.{key}' must be a non-empty array of "
                                f"values, got {values!r}")
        if key == "regularization":
            for value in values:
                if not isinstance(value, dict):
                    raise ScenarioError(f"{source}: 'grid.regularization' must hold tables "
                                        f"such as {{kind = \"constant\", value = 50.0}}, "
                                        f"got {value!r}")
        spellings = [_canonical_json(_as_numbers(v)) for v in values]
        if len(set(spellings)) != len(spellings):
            raise ScenarioError(f"{source}: 'grid.{key}' lists a value twice: {values} "
                                "(values equal as numbers are the same value)")


def _scenario_document(name: str, sweep_folder: Path, source: str) -> tuple[dict, Path, str]:
    """(document, base folder, source) of a built-in name or a scenario file."""
    if name in BUILTINS:
        return {"scenario": {"builtin": name}}, sweep_folder, name
    path = (sweep_folder / name).resolve()
    if not path.exists() and SHIPPED.get(name, ("",))[0] == "run":
        path = shipped_file(name)       # a shipped scenario's name: unicycle_formation_sensing
    if not path.exists():       # a folder or a named pipe: read_toml says which
        raise ScenarioError(f"{source}: 'scenario' = {name!r} is neither a built-in scenario "
                            f"({', '.join(BUILTINS)}) nor a file (no such file {path})")
    if path == Path(source).resolve():
        raise ScenarioError(f"{source}: 'scenario' = {name!r} is this sweep file itself: give "
                            "a scenario file (docs/scenarios.md) or a built-in scenario")
    return read_toml(path), path.parent, str(path)


def _parse(where: str, doc: dict[str, Any], base: Path, source: str,
           overrides: dict[str, Any]) -> RunSpec:
    """:func:`parse_run_spec`, its error prefixed with where the values came from."""
    try:
        return parse_run_spec(doc, base, source, overrides)
    except SparseLQGError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def _task_id(point: dict, seed: int, fixed: dict, inputs: str) -> str:
    return _digest({"point": point, "seed": seed, "fixed": fixed, "inputs": inputs})


def _matrix_files(scenario_doc: dict, base: Path) -> dict:
    """``"game.file"`` -> its path and SHA-256, for every matrix file the scenario
    names (a scenario that :func:`parse_run_spec` accepted)."""
    files = {}
    for name in MATRIX_TABLES:
        table = scenario_doc.get(name)
        if isinstance(table, dict) and "file" in table:
            path = (base / table["file"]).resolve()
            files[f"{name}.file"] = {"path": str(path), "sha256": _file_sha256(path)}
    return files


def _inputs_digest(resolved: dict) -> str:
    """The hash of a fingerprint's contents; paths left out, so that a moved
    project keeps its task ids."""
    return _digest({"sweep": resolved["sweep"], "scenario": resolved["scenario"],
                    "sparselqg": resolved["sparselqg"],
                    "matrix_files": {key: entry["sha256"]
                                     for key, entry in resolved["matrix_files"].items()}})


def _check_regularization_labels(source: str, values: list, labels: list[str]) -> None:
    """Two regularisations of the grid that are one (same label) are refused."""
    for k, label in enumerate(labels):
        if label in labels[:k]:
            raise ScenarioError(f"{source}: 'grid.regularization' lists the regularisation "
                                f"'{label}' twice: {values[labels.index(label)]!r} and "
                                f"{values[k]!r}")


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate a sweep file; every grid point is parsed once here.

    Parameters
    ----------
    path : str or path-like
        The sweep file (TOML, docs/sweeps.md).

    Returns
    -------
    Sweep

    Raises
    ------
    sparselqg.errors.ScenarioError
        For an unknown key, a wrong type or a value that a run refuses, naming
        the key (``'grid.r_th' = 1.5: r_th must lie in (0, 1], got 1.5``).
    """
    path = Path(path)
    doc = read_toml(path)
    source = str(path)
    _check_sweep_doc(doc, source)
    scenario_doc, base, scenario_source = _scenario_document(doc["scenario"],
                                                             path.parent.resolve(), source)
    nonlinear = "nonlinear" in scenario_doc
    _check_kind(doc, source, scenario_doc, scenario_source, nonlinear)
    run_keys = nonlinear_sweep.RUN_KEYS if nonlinear else RUN_KEYS
    fixed = {**doc.get("overrides", {}), **{k: doc[k] for k in run_keys if k in doc}}
    grid = doc.get("grid", {})
    if nonlinear:
        def check(where: str, overrides: dict, whole: bool) -> _Checked:
            return _nonlinear_point(where, scenario_doc, overrides)
    else:
        def check(where: str, overrides: dict, whole: bool) -> _Checked:
            return _linear_point(where, scenario_doc, base, scenario_source, overrides, whole)
    base_check = check(source, fixed, False)
    for key, values in grid.items():
        checks = [check(f"{source}: 'grid.{key}' = {value!r}", {**fixed, key: value}, False)
                  for value in values]
        if key == "regularization":
            _check_regularization_labels(source, values,
                                         [checked.regularization_label for checked in checks])
    matrix_files = _matrix_files(scenario_doc, base)
    resolved = {"sweep": doc, "scenario": scenario_doc,
                "scenario_file": None if scenario_source in BUILTINS else scenario_source,
                "matrix_files": matrix_files, "sparselqg": __version__}
    inputs = _inputs_digest(resolved)
    seeds = tuple(doc.get("seeds", [base_check.seed]))
    n_players = 0
    tasks: list[SweepTask] = []
    for values in itertools.product(*grid.values()):
        point = dict(zip(grid, values, strict=True))
        checked = check(f"{source}: grid point {_canonical_json(point)}", {**fixed, **point},
                        True)
        n_players = max(n_players, checked.n_players)
        tasks.extend(SweepTask(_task_id(point, seed, fixed, inputs), point, seed, fixed,
                               scenario_doc, str(base), scenario_source, inputs,
                               matrix_files) for seed in seeds)
    return Sweep(path, grid, seeds, n_players, resolved, tuple(tasks), nonlinear)


@dataclass(frozen=True)
class _Checked:
    """What :func:`load_sweep` keeps of a checked point: its game's players, its
    regularisation's label and its seed."""

    n_players: int
    regularization_label: str
    seed: int


def _linear_point(where: str, scenario_doc: dict, base: Path, scenario_source: str,
                  overrides: dict, whole: bool) -> _Checked:
    """A point of a linear sweep parsed (:func:`parse_run_spec`); a whole grid point
    with the paper's penalty warns of mixed noise here, once, not on every worker."""
    spec = _parse(where, scenario_doc, base, scenario_source, overrides)
    if whole and spec.penalty == "paper":
        from ..design import warn_of_mixed_noise

        warn_of_mixed_noise(spec.scenario.observations)
    return _Checked(spec.scenario.game.n_players, spec.regularization_label, spec.seed)


def _nonlinear_point(where: str, scenario_doc: dict, overrides: dict) -> _Checked:
    """A point of a nonlinear sweep checked, its game and sensing built (once per
    process, :func:`~sparselqg.studies.nonlinear_sweep.sensing_setup_of`)."""
    try:
        point = nonlinear_sweep.parse_point(scenario_doc, overrides)
        setup = nonlinear_sweep.sensing_setup_of(point)
        _, label = nonlinear_sweep.regularization_of(point, setup)
    except SparseLQGError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    return _Checked(setup.game.n_players, label, point.seed)


def _check_kind(doc: dict, source: str, scenario_doc: dict, scenario_source: str,
                nonlinear: bool) -> None:
    """The keys a sweep's kind of scenario has: a nonlinear sweep's scenario file has
    its [sensing] and every key of the sweep is one it varies; a linear sweep has no
    ``linearization`` or ``noise_scale``."""
    tables = [(key, f"{table}.{key}") for table in ("grid", "overrides")
              for key in doc.get(table, {})]
    if not nonlinear:
        for key, where in [(key, key) for key in doc] + tables:
            if key in NONLINEAR_ONLY_KEYS:
                raise ScenarioError(f"{source}: '{where}' is for a sweep of a [nonlinear] "
                                    f"scenario; {scenario_source} is a linear one")
        return
    for key, where in tables:
        try:
            nonlinear_sweep.check_key(key, where)
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
    nonlinear_sweep.check_document(scenario_doc, scenario_source)


def _check_matrix_files(task: SweepTask) -> None:
    """The matrix files a task reads are those the sweep started with (a missing
    one is reported by the parser)."""
    for key, entry in task.matrix_files.items():
        path = Path(entry["path"])
        if path.is_file() and _file_sha256(path) != entry["sha256"]:
            raise ScenarioError(f"'{key}' {path} changed while the sweep ran: start the "
                                "sweep again (--force) to use the new file")


def run_sweep_task(task: SweepTask) -> dict:
    """Run one task: design, simulate (no trajectories kept), summarise.

    BLAS and the design's threads run on one (``_parallel.one_core``: the
    scheduler runs a task per core), and a task gives the same bits in this
    process and on any worker.

    Parameters
    ----------
    task : SweepTask

    Returns
    -------
    dict
        The row of ``results.csv``: each grid parameter (a regularisation by its
        label, e.g. ``"adaptive L1=1000 L2=250"``), ``seed``, ``sensor_usage``
        (the fraction over agents, sensors and control steps), ``mean_cost_R<i>``
        (player i's mean cost over the rollouts), ``mean_cost`` (their sum),
        ``expected_cost_R<i>`` (player i's exact expected cost,
        :func:`~sparselqg.expected_cost`: no sampling, the same for every seed),
        ``expected_cost`` (their sum) and ``mean_trace_Sigma_post`` (the agents'
        mean of the trace of Σ_post over the control steps).
    """
    import warnings

    from .._parallel import one_core
    from ..errors import ScenarioWarning
    from ..nash import solve_feedback_nash
    from .experiment import run_case
    from .metrics import mean_trace_post, overall_sensor_usage

    _check_matrix_files(task)
    with one_core(), warnings.catch_warnings():
        # a worker's warnings would print with their source lines, once per process:
        # what a scenario warns of is said once, where the sweep is expanded
        warnings.simplefilter("ignore", ScenarioWarning)
        spec = parse_run_spec(task.scenario_doc, Path(task.scenario_base),
                              task.scenario_source, task.overrides)
        strategy = solve_feedback_nash(spec.scenario.game)
        result = run_case(spec.scenario, strategy, task.task_id, spec.regularization_label,
                          spec.regularization, r_th=spec.r_th, solver=spec.solver,
                          n_rollouts=spec.rollouts, seed=spec.seed, keep=(),
                          penalty=spec.penalty, sensor_costs=spec.sensor_costs)
    row = _grid_labels(task, spec.regularization_label)
    row["sensor_usage"] = overall_sensor_usage(result.design)
    mean_cost = result.rollouts.mean_cost
    for i, cost in enumerate(mean_cost):
        row[f"mean_cost_R{i + 1}"] = float(cost)
    row["mean_cost"] = float(np.sum(mean_cost))
    for i, cost in enumerate(result.expected_cost):
        row[f"expected_cost_R{i + 1}"] = float(cost)
    row["expected_cost"] = float(np.sum(result.expected_cost))
    row["mean_trace_Sigma_post"] = float(np.mean(mean_trace_post(result.design)))
    return row


def _grid_labels(task: SweepTask, regularization_label: str) -> dict:
    """The start of a task's row: each grid value as ``results.csv`` prints it (a
    regularisation by its label), then the seed."""
    row: dict = {key: regularization_label if key == "regularization" else _value_label(value)
                 for key, value in task.point.items()}
    row["seed"] = task.seed
    return row


def run_nonlinear_sweep_task(task: SweepTask, nominals: dict) -> dict:
    """Run one task of a nonlinear sweep: design about the nominal, play the closed
    loop, check the design's covariances
    (:func:`~sparselqg.studies.nonlinear_sweep.point_numbers`).

    Parameters
    ----------
    task : SweepTask
    nominals : dict
        :func:`~sparselqg.studies.nonlinear_sweep.nominal_key` -> the
        :class:`~sparselqg.nonlinear.ILQResult` of every nominal the tasks need,
        solved once (:func:`solve_nominals`).

    Returns
    -------
    dict
        The row of ``results.csv``: the grid values, ``seed``, and the numbers of
        :func:`~sparselqg.studies.nonlinear_sweep.point_numbers`.
    """
    from .._parallel import one_core

    point = nonlinear_sweep.parse_point(task.scenario_doc, task.overrides)
    with one_core():
        label, numbers = nonlinear_sweep.point_numbers(
            point, nominals[nonlinear_sweep.nominal_key(point)])
    return {**_grid_labels(task, label), **numbers}


def solve_nominals(tasks: list[SweepTask], show_progress: bool = False) -> dict:
    """Every nominal that ``tasks`` need, each solved once, here (a progress bar on
    stderr where ``show_progress``): the same nominal for every task wherever it
    runs. Key -> :class:`~sparselqg.nonlinear.ILQResult`."""
    from .engine import progress_bar

    points: dict = {}
    for task in tasks:
        point = nonlinear_sweep.parse_point(task.scenario_doc, task.overrides)
        points.setdefault(nonlinear_sweep.nominal_key(point), point)
    nominals = {}
    with progress_bar(show_progress, total=len(points), desc="nominal", unit="game") as bar:
        for key, point in points.items():
            nominals[key] = nonlinear_sweep.solve_nominal(point)
            bar.update(1)
    return nominals


# ----------------------------------------------------------------------------- the folder


def _inputs(sweep: Sweep) -> list[Path]:
    """The files the sweep reads: the sweep file, its scenario file and the scenario's
    ``.npz`` files (a folder holding one is never replaced)."""
    task = sweep.tasks[0]
    scenario = [] if task.scenario_source in BUILTINS else [Path(task.scenario_source)]
    return [sweep.source, *scenario, *(Path(f["path"]) for f in task.matrix_files.values())]


def _prepare_folder(real: Path, out: Path, sweep: Sweep, resume: bool, force: bool) -> None:
    """Refuse, resume or set aside what ``out`` (whose folder is ``real``) holds.

    A new sweep's folder appears whole, with its marker, ``sweep.toml`` and
    ``sweep.json`` already in it, so an interrupted sweep can always be resumed.
    ``--force`` sets the previous results aside (``.OUT.replaced-PID-XXXXXXXX``)
    until the new sweep completes.
    """
    if holds_results(real):
        if resume:
            _check_same_sweep(out, sweep)
            if not is_results_folder(real) or _legacy_marker(real):
                _mark_legacy_sweep(real)
            return
        check_replaceable(real, out, _inputs(sweep))
        if not force:
            raise ScenarioError(f"--out {out} already holds results: pass --resume to continue "
                                "that sweep or --force to replace it")
        if side_folders(real, "replaced"):
            # out holds the unfinished sweep of an earlier --force (checked above to
            # hold only what sparselqg wrote); the results it was replacing are
            # still set aside and stay so.
            shutil.rmtree(real)
        else:
            set_aside(real, "replaced", out)
    with staging_folder(real, out) as staging:
        atomic_write_bytes(staging / SWEEP_COPY, sweep.source.read_bytes())
        write_json(staging / RESOLVED_SWEEP, sweep.resolved)
        (staging / TASKS_FOLDER).mkdir()
        write_marker(staging, "sweep", records=(TASKS_FOLDER,))
        os.replace(staging, real)                  # real is gone or an empty folder


def _legacy_marker(real: Path) -> bool:
    """Whether ``real``'s marker is an earlier version's, without a manifest."""
    try:
        return not isinstance(read_json(real / MARKER).get("manifest"), dict)
    except (OSError, ValueError, AttributeError):
        return True


def _mark_legacy_sweep(real: Path) -> None:
    """Give the folder of a sweep of an earlier version (no marker, or one without
    a manifest) that is resumed a marker whose manifest lists the sweep's own
    files by name (its ``tasks/`` records are checked one by one): anything else
    in it stays foreign to a later ``--force``."""
    names = [name for name in (SWEEP_COPY, RESOLVED_SWEEP, *RESULT_FILES)
             if (real / name).is_file() and not (real / name).is_symlink()]
    (real / TASKS_FOLDER).mkdir(exist_ok=True)
    write_marker(real, "sweep", records=(TASKS_FOLDER,), names=names)


def _check_same_sweep(out: Path, sweep: Sweep) -> None:
    stored = out / RESOLVED_SWEEP
    if not stored.is_file():
        raise ScenarioError(f"--resume: {out} holds files but no {RESOLVED_SWEEP}, so it is "
                            "not a sweep's folder: choose another --out")
    try:
        previous = json.loads(stored.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"--resume: cannot read {stored} ({exc})") from None
    changed = _changed_inputs(previous if isinstance(previous, dict) else {}, sweep, out)
    if changed:
        what = changed[0] if len(changed) == 1 else ", ".join(changed[:-1]) + " and " + \
            changed[-1]
        raise ScenarioError(f"--resume: {what} changed since the sweep in {out} started: "
                            "use another --out, or --force to start over")


def _changed_inputs(previous: dict, sweep: Sweep, out: Path) -> list[str]:
    """Each input whose fingerprint differs from the one stored (``sweep.json``), in
    words: the sweep file, the scenario file, a matrix file, the package version."""
    current = sweep.resolved
    changed = []
    if _canonical_json(previous.get("sweep")) != _canonical_json(current["sweep"]):
        changed.append(f"the sweep file {sweep.source} (the original is {out / SWEEP_COPY})")
    elif _canonical_json(previous.get("scenario")) != _canonical_json(current["scenario"]):
        changed.append(f"the scenario file {current['scenario_file']}")
    stored_files = previous.get("matrix_files")
    stored_files = stored_files if isinstance(stored_files, dict) else {}
    for key, entry in current["matrix_files"].items():
        stored = stored_files.get(key)
        if not isinstance(stored, dict) or stored.get("sha256") != entry["sha256"]:
            changed.append(f"'{key}' {entry['path']}")
    if previous.get("sparselqg") != __version__:
        changed.append(f"the sparselqg version (was {previous.get('sparselqg', 'not recorded')}"
                       f", now {__version__})")
    return changed


def _stored_rows(out: Path, sweep: Sweep) -> dict:
    """Task id -> row for every task of ``sweep`` stored in ``out`` whose record holds
    (:func:`_record_problem`); a record that does not is run again, and one line
    on stderr says so (the first such file and why, and how many)."""
    rows, failed = {}, []
    for task in sweep.tasks:
        path = out / TASKS_FOLDER / f"{task.task_id}.json"
        if not os.path.lexists(path):
            continue                                # not run yet
        try:
            record = read_checked_json(path)
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            failed.append((path, getattr(exc, "strerror", None) or str(exc)))
            continue
        problem = _record_problem(record, task, sweep)
        if problem is None:
            rows[task.task_id] = record["row"]
        else:
            failed.append((path, problem))
    if failed:
        path, why = failed[0]
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        count = (f"{len(failed)} stored task files fail their check and are" if len(failed) > 1
                 else "a stored task file fails its check and is")
        print(f"sparselqg: warning: --resume: {count} run again: {path}: {why}{more}",
              file=sys.stderr, flush=True)
    return rows


def _record_problem(record: dict, task: SweepTask, sweep: Sweep) -> str | None:
    """Why a task file's record is not ``task``'s result, None when it is: the
    task's identity, then every column of the row, its type and its range."""
    identity = task.identity
    if _canonical_json({key: record.get(key) for key in identity}) != _canonical_json(identity):
        return "it is the record of another task (its identity differs)"
    row = record.get("row")
    if not isinstance(row, dict):
        return "'row' is not a table"
    players = sum(1 for key in row if re.fullmatch(r"mean_cost_R\d+", key))
    if not 1 <= players <= sweep.n_players:
        return f"'row' holds the costs of {players} players, not 1 to {sweep.n_players}"
    numbers = _number_columns(sweep.nonlinear, players)
    columns = [*task.point, "seed", *numbers]
    for key in [*columns, *row]:
        if key not in row or key not in columns:
            return f"'row' {'lacks' if key not in row else 'holds an unknown'} column '{key}'"
    for key, value in task.point.items():
        if not isinstance(row[key], str) or (key != "regularization"
                                             and row[key] != _value_label(value)):
            return f"'row.{key}' = {row[key]!r} is not the task's grid value"
    if isinstance(row["seed"], bool) or row["seed"] != task.seed:
        return f"'row.seed' = {row['seed']!r} is not the task's seed {task.seed}"
    for key in numbers:
        value = row[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            return f"'row.{key}' = {value!r} is not a finite number"
    fractions = nonlinear_sweep.FRACTIONS if sweep.nonlinear else ("sensor_usage",)
    for key in fractions:
        if not 0.0 <= row[key] <= 1.0:
            return f"'row.{key}' = {row[key]!r} lies outside [0, 1]"
    for key, what in NON_NEGATIVE.items():
        if key in row and row[key] < 0:
            return f"'row.{key}' = {row[key]!r} is negative ({what})"
    return None


#: The columns of a row that cannot be negative, and what they are.
NON_NEGATIVE = {"mean_trace_Sigma_post": "a covariance's trace",
                "mean_nees_over_n": "an average NEES",
                "sensors_left_out": "a count of sensors"}


def _store_row(out: Path, task: SweepTask, row: dict) -> dict:
    """Write a task's row with its identity and their checksum, atomically; return
    the row as it reads back."""
    return write_checked_json(out / TASKS_FOLDER / f"{task.task_id}.json",
                              {**task.identity, "row": row})["row"]


def _csv_cell(value: object) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def _coincident_labels(usage: Sequence[float | np.floating[Any]],
                       cost: Sequence[float | np.floating[Any]], labels: list[str]) -> list[str]:
    """One annotation per distinct point: the first label, and how many more share it."""
    first_at: dict[tuple[float | np.floating[Any], float | np.floating[Any]], list[int]] = {}
    for k, xy in enumerate(zip(usage, cost, strict=True)):
        first_at.setdefault(xy, []).append(k)
    merged = [""] * len(labels)
    for members in first_at.values():
        extra = f" (+{len(members) - 1} more)" if len(members) > 1 else ""
        merged[members[0]] = labels[members[0]] + extra
    return merged


def _write_results(out: Path, sweep: Sweep, rows: dict) -> None:
    """``results.csv`` and the tradeoff figure, from every task's row."""
    from . import plots

    ordered = [rows[task.task_id] for task in sweep.tasks]
    atomic_write_csv(out / RESULTS_CSV, sweep.columns, ordered, _csv_cell)

    per_point = [ordered[k:k + len(sweep.seeds)]
                 for k in range(0, len(ordered), len(sweep.seeds))]
    usage = [np.mean([row["sensor_usage"] for row in point]) for point in per_point]
    # a nonlinear game has no exact expected cost: the Monte Carlo's mean stands for it
    cost_column = "mean_cost" if sweep.nonlinear else "expected_cost"
    cost = [np.mean([row[cost_column] for row in point]) for point in per_point]
    labels = None
    if (sweep.grid or sweep.nonlinear) and len(per_point) <= MAX_LABELLED_POINTS:
        labels = _coincident_labels(usage, cost, [
            ", ".join([*(point[0][key] if key == "regularization" else f"{key}={point[0][key]}"
                         for key in sweep.grid),
                       *([f"NEES within {np.mean([r['nees_within'] for r in point]):.2f}"]
                         if sweep.nonlinear else [])]) for point in per_point])
    # a colour per kind of regularisation, per penalty and per linearisation, where the
    # grid varies them
    coloured = [key for key in ("regularization", "penalty", "linearization")
                if key in sweep.grid]
    groups = [", ".join(point[0][key].split()[0] if key == "regularization"
                        else f"{point[0][key]} {key}" for key in coloured)
              for point in per_point] if coloured else None
    plots.plot_tradeoff(usage, cost, labels, out / TRADEOFF_STEM, pareto=True, groups=groups,
                        title=f"{sweep.source.name}: {len(per_point)} grid point"
                              f"{'s' if len(per_point) != 1 else ''}",
                        cost_label=("mean total cost over the rollouts, Σᵢ Jⁱ"
                                    if sweep.nonlinear else
                                    "exact expected total cost, Σᵢ Jⁱ"))


def run_sweep(path: str | os.PathLike, out: str | os.PathLike | None = None, *,
              scheduler: str | None = None, workers: int | None = None, resume: bool = False,
              force: bool = False, client: Client | None = None, show_progress: bool = True,
              connect_timeout: float = CONNECT_TIMEOUT,
              worker_timeout: float = WORKER_TIMEOUT) -> Path:
    """Run a sweep file and write ``results.csv`` and ``tradeoff.png`` into ``out``.

    Parameters
    ----------
    path : str or path-like
        The sweep file (docs/sweeps.md).
    out : str or path-like, optional
        The output folder; default ``sparselqg-results/sweep-<file stem>``.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://HOST:8786``) to run on an existing
        cluster; :data:`IN_PROCESS` (``"in-process"``) to run every task here,
        without Dask; None (default) for a :class:`distributed.LocalCluster`.
    workers : int, optional
        The LocalCluster's worker processes (one thread each); default the
        number of cores.
    resume : bool
        Continue the sweep whose results ``out`` holds, running only the tasks
        not stored yet; refused when the sweep file (or its scenario) changed.
    force : bool
        Replace the results in ``out`` (only when everything in it is what
        sparselqg wrote: its marker's manifest); they are set aside, and deleted
        only when the new sweep completes.
    client : distributed.Client, optional
        Run on this client's cluster (instead of ``scheduler``).
    show_progress : bool
        A progress bar on stderr: tasks done, total, time left.
    connect_timeout : float
        With ``scheduler``: seconds to wait for the scheduler to answer.
    worker_timeout : float
        With ``scheduler`` or ``client``: seconds to wait for a cluster without
        workers to get one (a one-line warning on stderr says it is waiting).

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    sparselqg.errors.ScenarioError
        For a bad sweep file (naming the key), or an output folder that holds
        results without ``resume`` or ``force``, before any task runs.
    sparselqg.errors.SparseLQGError
        For a malformed scheduler address, a scheduler that does not answer, a
        cluster without workers, or a task that failed (naming its grid point
        and seed); the finished tasks are stored for ``resume``.
    """
    if resume and force:
        raise ScenarioError("--resume and --force exclude each other: --resume continues "
                            "the sweep in --out, --force replaces it")
    if client is not None and scheduler is not None:
        raise ScenarioError("give a scheduler address or a client, not both")
    if scheduler is not None and scheduler != IN_PROCESS:
        check_scheduler_address(scheduler, f", or '{IN_PROCESS}' to run every task in this "
                                           "process")
    connect_timeout = check_seconds("--connect-timeout", connect_timeout)
    worker_timeout = check_seconds("--worker-timeout", worker_timeout)
    if workers is not None and (scheduler is not None or client is not None):
        raise ScenarioError("--workers sizes the local cluster: an existing cluster "
                            "(--scheduler) has the workers it has")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ScenarioError(f"--workers must be a positive integer, got {workers!r}")
    check_local_workers(workers)
    sweep = load_sweep(path)
    if scheduler is not None and scheduler != IN_PROCESS:
        probe_scheduler(scheduler, connect_timeout)     # before anything is written
    out = Path(out) if out is not None else (Path("sparselqg-results")
                                             / f"sweep-{Path(path).stem}")
    with exclusive_destination(out) as real:
        _prepare_folder(real, out, sweep, resume, force)
        rows = _stored_rows(out, sweep)
        pending = [task for task in sweep.tasks if task.task_id not in rows]

        def store(k: int, row: dict) -> None:
            rows[pending[k].task_id] = _store_row(out, pending[k], row)

        function: Callable[..., dict] = run_sweep_task
        shared: tuple = ()
        if sweep.nonlinear and pending:
            # each nominal solved once, here, and sent to every worker once
            function = run_nonlinear_sweep_task
            shared = (solve_nominals(pending, show_progress),)
        run_tasks(function, pending, store, describe=lambda task: task.description,
                  in_process=scheduler == IN_PROCESS, scheduler=scheduler, workers=workers,
                  client=client, shared=shared, key=lambda task: task.key,
                  lost_hint=RESUME_HINT,
                  progress=f"sweep {sweep.source.name}", done=len(rows),
                  show_progress=show_progress, connect_timeout=connect_timeout,
                  worker_timeout=worker_timeout)
        _write_results(out, sweep, rows)
        add_to_marker(out, [name for name in RESULT_FILES if (out / name).is_file()])
        for replaced in side_folders(real, "replaced"):
            shutil.rmtree(replaced, ignore_errors=True)
    return out
