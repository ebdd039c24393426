"""Scenario files (TOML): a whole run in one file.

Two forms (docs/scenarios.md):

* a built-in scenario with overrides: ``[scenario] builtin = "formation"`` and any
  keyword of :func:`~sparselqg.scenarios.formation_game` (or ``"swarm"`` and
  :func:`~sparselqg.scenarios.swarm_formation`);
* a custom game: ``[game]``, ``[observations]`` and ``[prior]`` tables holding the
  matrices inline, or naming an ``.npz`` file (relative to the scenario file).

Then ``[regularization]``, ``[design]`` and ``[simulation]`` say how to run it.
Unknown keys and wrong types are errors naming the key; syntax errors name the line.
"""

from __future__ import annotations

import io
import os
import re
import tomllib
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _files
from .._checks import as_float_array, check_finite, check_matrix_covariance
from .._optional import require
from ..errors import ScenarioError, SparseLQGError
from ..game import LQGame
from ..observation import Observations
from ..regularization import (
    DEFAULT_ZERO_TOL,
    ConstantRegularization,
    ControlAdaptiveRegularization,
    Regularization,
    sensor_targets,
)
from ..scenarios.base import Scenario
from .tables import NUMBER, Penalty, Schema, Solver, check_table, keyed, prefixed, type_name

__all__ = ["RunSpec", "load_run_spec", "parse_run_spec", "builtin_scenario",
           "regularization_from_table", "run_scenario_file", "scenario_inputs", "BUILTINS",
           "SHIPPED", "shipped_file", "scenario_path"]

#: A factory parameter's annotation -> the TOML types it accepts.
_ANNOTATION_TYPES: dict[str, type | tuple[type, ...]] = {"int": int, "float": NUMBER,
                                                           "str": str, "bool": bool}


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs: the scenario and how to design and simulate."""

    scenario: Scenario
    regularization: Regularization
    regularization_label: str
    r_th: float = 0.5
    solver: Solver = "native"
    rollouts: int = 1000
    seed: int = 0
    source: str = ""
    penalty: Penalty = "paper"
    sensor_costs: list[NDArray[np.float64]] | None = None     # checked: (P_i,) per agent


def _builtins() -> dict[str, Any]:
    from ..scenarios.formation import formation_game
    from ..scenarios.merge import highway_merge
    from ..scenarios.pursuit import pursuit_evasion
    from ..scenarios.swarm import swarm_formation

    return {"formation": formation_game, "swarm": swarm_formation,
            "highway_merge": highway_merge, "pursuit_evasion": pursuit_evasion}


BUILTINS = ("formation", "swarm", "highway_merge", "pursuit_evasion")

#: The scenario and sweep files shipped in the package (``sparselqg scenarios``), by
#: name (the file's name without .toml): the command that reads it and one line on it.
SHIPPED = {
    "formation": ("run", "the paper's formation game, control-adaptive regularisation "
                         "(reproduce's adaptive case)"),
    "two_player_partial": ("run", "two carts given by their matrices, each sensing "
                                  "positions only"),
    "sweep_example": ("sweep", "the formation game: three regularisations x two reset "
                               "thresholds x two seeds (12 tasks)"),
    "unicycle": ("run", "nonlinear: two players share one unicycle (iLQGames.jl's example; "
                        "[nonlinear])"),
    "unicycle_formation": ("run", "nonlinear: the paper's formation with unicycle robots "
                                  "([nonlinear])"),
    "unicycle_formation_sensing": ("run", "nonlinear: the unicycle formation, each robot "
                                          "choosing among GPS, odometry, range and bearing "
                                          "([nonlinear])"),
    "intersection": ("run", "nonlinear: ilqgames' intersection, two cars and a pedestrian "
                            "([nonlinear])"),
    "intersection_sensing": ("run", "nonlinear: the intersection with noisy sensing, "
                                    "every agent estimating all 14 states ([nonlinear])"),
}


def shipped_file(name: str) -> Path:
    """The path of the shipped file ``name`` (one of :data:`SHIPPED`)."""
    from importlib.resources import files

    return Path(str(files("sparselqg.scenarios") / "files" / f"{name}.toml"))


def scenario_path(argument: str, command: str = "run") -> Path:
    """The file that ``sparselqg COMMAND ARGUMENT`` reads: a path (with a folder or
    ending in .toml), a shipped file's name (``formation``, :data:`SHIPPED`), or
    else a file of that name here. A shipped file of the other command is refused
    saying which command reads it."""
    path = Path(argument)
    if path.name != argument or path.suffix == ".toml":       # a folder, or .toml: a path
        return path
    if argument not in SHIPPED:
        if path.exists():
            return path
        raise ScenarioError(f"{argument!r} is neither a file nor a shipped scenario "
                            f"({', '.join(SHIPPED)}; 'sparselqg scenarios' lists them)")
    reader, _ = SHIPPED[argument]
    if reader != command:
        raise ScenarioError(f"{argument!r} is a shipped {reader} file: "
                            f"sparselqg {reader} {argument}")
    return shipped_file(argument)


REGULARIZATION_SCHEMA: Schema = {"kind": str, "value": (*NUMBER, list), "L1": NUMBER, "L2": NUMBER,
                         "zero_tol": NUMBER}
DESIGN_SCHEMA: Schema = {"r_th": NUMBER, "solver": str, "penalty": str, "sensor_costs": list}
SIMULATION_SCHEMA: Schema = {"rollouts": int, "seed": int}
TOP_SCHEMA: Schema = {"name": str, "scenario": dict, "game": dict, "observations": dict,
              "prior": dict, "regularization": dict, "design": dict, "simulation": dict}
GAME_SCHEMA: Schema = {"file": str, "horizon": int, "state_dims": list, "control_dims": list,
               "A": list, "B": list, "Q": list, "q": list, "R": list, "r": list, "W": list,
               "c": list, "S": list, "drift": list, "dt": NUMBER}
OBS_SCHEMA: Schema = {"file": str, "C": list, "V": list, "groups": list, "names": list,
              "sensor_targets": list}
PRIOR_SCHEMA: Schema = {"file": str, "mean": list, "cov": list}


def regularization_from_table(table: dict[str, Any], where: str = "regularization",
                              sensor_targets: list[list[int]] | None = None,
                              ) -> tuple[Regularization, str]:
    """``{kind = "constant", value = 50}`` or ``{kind = "adaptive", L1, L2}``
    -> (schedule, label)."""
    check_table(where, table, REGULARIZATION_SCHEMA, required=("kind",))
    kind = table["kind"]
    if kind == "constant":
        allowed = {"kind", "value"}
        if "value" not in table:
            raise ScenarioError(f"'{where}' of kind constant needs 'value'")
        reg: Regularization
        try:
            reg = ConstantRegularization(table["value"])
        except SparseLQGError as exc:
            raise ScenarioError(f"'{where}.value': {exc}") from None
        label = f"constant {table['value']}"
    elif kind == "adaptive":
        allowed = {"kind", "L1", "L2", "zero_tol"}
        for key in ("L1", "L2"):
            if key not in table:
                raise ScenarioError(f"'{where}' of kind adaptive needs '{key}'")
        try:
            reg = ControlAdaptiveRegularization(table["L1"], table["L2"],
                                                table.get("zero_tol", DEFAULT_ZERO_TOL),
                                                sensor_targets=sensor_targets)
        except SparseLQGError as exc:
            raise ScenarioError(f"'{where}': {exc}") from None
        label = reg.label()
    else:
        raise ScenarioError(f"'{where}.kind' must be 'constant' or 'adaptive', got {kind!r}")
    extra = set(table) - allowed
    if extra:
        raise ScenarioError(f"'{where}' of kind {kind} does not take {sorted(extra)}")
    return reg, label


def _robot_pairs(table: object) -> dict[tuple[int, int], Any]:
    """``scenario.displacements``: keys ``"ij"`` (d^ij, robots numbered from 1) ->
    the factory's ``(i - 1, j - 1)``; anything else is refused, never half read."""
    from ..scenarios.formation import N_ROBOTS

    if not isinstance(table, dict):
        raise ScenarioError("'scenario.displacements' must be a table such as "
                            f"{{21 = [-2.0, -2.0]}} (d^21), got {table!r}")
    pairs: dict[tuple[int, int], Any] = {}
    for key, value in table.items():
        if (not re.fullmatch(f"[1-{N_ROBOTS}]{{2}}", key, flags=re.ASCII)
                or key[0] == key[1]):
            raise ScenarioError(f"'scenario.displacements' key {key!r} must be two different "
                                f"robot numbers from 1 to {N_ROBOTS}, such as \"21\" (d^21)")
        pairs[(int(key[0]) - 1, int(key[1]) - 1)] = value
    return pairs


def builtin_scenario(name: str, overrides: dict[str, Any] | None = None) -> Scenario:
    """A built-in scenario by name, with keyword overrides (errors name the key)."""
    import inspect
    import warnings

    from ..errors import ScenarioWarning

    factories = _builtins()
    if name not in factories:
        raise ScenarioError(f"unknown built-in scenario {name!r} (known: {', '.join(factories)})")
    factory = factories[name]
    overrides = dict(overrides or {})
    params = inspect.signature(factory).parameters
    for key in overrides:
        if key not in params:
            raise ScenarioError(f"unknown key 'scenario.{key}' for the {name} scenario "
                                f"(allowed: {', '.join(p for p in params)})")
    if "displacements" in overrides:
        overrides["displacements"] = _robot_pairs(overrides["displacements"])
    for key, value in overrides.items():
        # the factories' scalar parameters, by their annotations: 'scenario.dt' must be a number
        annotation = str(params[key].annotation).replace(" | None", "")
        # a Literal of names (formation_game's variant) is a string
        expected = str if annotation.startswith("Literal[") else _ANNOTATION_TYPES.get(annotation)
        if expected is not None and (isinstance(value, bool) or not isinstance(value, expected)):
            raise ScenarioError(f"'scenario.{key}' must be {type_name(expected)}, "
                                f"got {value!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)   # kept in scenario.warnings
        try:
            with keyed("scenario", params):    # 'scenario.horizon: ...'
                return factory(**overrides)
        except SparseLQGError:
            raise
        except (TypeError, ValueError) as exc:     # e.g. a reference that is not numbers
            raise ScenarioError(f"scenario: {exc}") from None


#: The first bytes of an .npy file (numpy.save), which np.load reads as one array.
NPY_MAGIC = b"\x93NUMPY"
#: The first bytes of a zip archive, which an .npz file is.
ZIP_MAGIC = b"PK"


def _load_npz(base: Path, where: str, filename: str) -> dict[str, NDArray[Any]]:
    path = (base / filename).resolve()
    data = read_regular_file(path, "an .npz file", f"'{where}.file': ")
    if data.startswith(NPY_MAGIC):
        raise ScenarioError(f"'{where}.file': {path} is an .npy file (one array); "
                            f"'{where}.file' needs an .npz archive of named arrays "
                            "(numpy.savez)")
    if not data.startswith(ZIP_MAGIC):
        raise ScenarioError(f"'{where}.file': {path} is not an .npz archive (numpy.savez "
                            "writes one)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ScenarioError(f"'{where}.file': cannot read {path} as .npz ({exc})") from None
    unknown = sorted(name for name in arrays if not _known_array(name))
    if unknown:
        raise ScenarioError(f"'{where}.file': {path} holds arrays no table reads "
                            f"({', '.join(unknown)}): a misspelt name would be ignored; "
                            "rename or remove them")
    return arrays


#: The names that an .npz file's arrays may have: the keys of the three tables
#: (one archive may serve all three), and the per-agent C_0, V_0, ...
NPZ_NAMES = (set(GAME_SCHEMA) | set(OBS_SCHEMA) | set(PRIOR_SCHEMA)) - {"file"}


def _known_array(name: str) -> bool:
    per_agent = re.fullmatch(r"[CV]_(0|[1-9][0-9]*)", name, flags=re.ASCII)
    return name in NPZ_NAMES or per_agent is not None


def _per_agent_arrays(values: dict[str, Any], key: str, n_agents: int | None) -> Any:
    """``key`` as one stacked array or as ``key_0, key_1, ...`` from an .npz."""
    if key in values:
        return values[key]
    items, k = [], 0
    while f"{key}_{k}" in values:
        items.append(values[f"{key}_{k}"])
        k += 1
    return items or None


def _block_sizes(value: Any) -> Any:
    """``state_dims`` / ``control_dims`` as given: a TOML list, or an array from an
    .npz as the same nested lists (a nested list is refused by the game, never
    flattened)."""
    return value.tolist() if isinstance(value, np.ndarray) else value


def _nesting(value: object) -> int:
    """How deeply a TOML array (or an .npz array) nests: 2 for a matrix."""
    if isinstance(value, np.ndarray):
        return value.ndim
    return 1 + _nesting(value[0]) if isinstance(value, list) and value else int(
        isinstance(value, list))


def _time_step(dt: object, horizon: int) -> float:
    """``game.dt``: the time axis of the figures, t·dt for t = 0..T, must be finite."""
    if isinstance(dt, np.ndarray) and dt.ndim == 0:     # from an .npz
        dt = dt.item()
    if isinstance(dt, bool) or not isinstance(dt, NUMBER) or not 0 < dt < np.inf:
        raise ScenarioError(f"'game.dt' must be a positive finite number, got {dt!r}")
    if not np.isfinite(float(dt) * horizon):
        raise ScenarioError(f"'game.dt' = {dt!r} is too large: the time axis T*dt = "
                            f"{horizon}*{dt!r} overflows")
    return float(dt)


def _custom_scenario(doc: dict[str, Any], base: Path) -> Scenario:
    for table in ("game", "observations", "prior"):
        if table not in doc:
            raise ScenarioError(f"a custom scenario needs a [{table}] table")
    g, o, p = doc["game"], doc["observations"], doc["prior"]
    check_table("game", g, GAME_SCHEMA, required=("state_dims", "control_dims"))
    check_table("observations", o, OBS_SCHEMA, required=("groups",))
    check_table("prior", p, PRIOR_SCHEMA)
    gv = {**(_load_npz(base, "game", g["file"]) if "file" in g else {}), **g}
    ov = {**(_load_npz(base, "observations", o["file"]) if "file" in o else {}), **o}
    pv = {**(_load_npz(base, "prior", p["file"]) if "file" in p else {}), **p}
    for key in ("A", "B", "Q", "q", "R", "r"):
        if key not in gv:
            raise ScenarioError(f"'game.{key}' is missing (inline or in game.file)")
    for key in ("mean", "cov"):
        if key not in pv:
            raise ScenarioError(f"'prior.{key}' is missing (inline or in prior.file)")
    horizon = gv.get("horizon")
    if horizon is None and all(_nesting(gv[key]) == 2 for key in ("A", "B")):
        raise ScenarioError("'game.horizon' is needed: A and B are constant, so the number "
                            "of steps T is not known")
    with keyed("game", GAME_SCHEMA):
        game = LQGame(gv["A"], gv["B"], gv["Q"], gv["q"], gv["R"], gv["r"], W=gv.get("W"),
                      state_dims=_block_sizes(gv["state_dims"]),
                      control_dims=_block_sizes(gv["control_dims"]), c=gv.get("c"),
                      horizon=None if horizon is None else int(horizon), S=gv.get("S"),
                      drift=gv.get("drift"))
    dt = _time_step(gv.get("dt", 1.0), game.horizon)
    C = _per_agent_arrays(ov, "C", game.n_players)
    V = _per_agent_arrays(ov, "V", game.n_players)
    if C is None or V is None:
        raise ScenarioError("'observations.C' and 'observations.V' are needed "
                            "(inline, or C_0, C_1, ... and V_0, ... in observations.file)")
    with keyed("observations", OBS_SCHEMA):
        obs = Observations(C, V, ov["groups"], ov.get("names"), horizon=game.horizon)
    targets = ov.get("sensor_targets")
    if targets is not None:
        with prefixed("observations.sensor_targets: "):
            targets = sensor_targets(obs, game.state_dims, _block_sizes(targets))
    mean = as_float_array("'prior.mean'", pv["mean"])
    cov = as_float_array("'prior.cov'", pv["cov"])
    if mean.shape != (game.n_states,):
        raise ScenarioError(f"'prior.mean' has shape {mean.shape}, expected ({game.n_states},)")
    if cov.shape != (game.n_states, game.n_states):
        raise ScenarioError(f"'prior.cov' has shape {cov.shape}, expected "
                            f"({game.n_states}, {game.n_states})")
    check_finite("'prior.mean'", mean)
    check_matrix_covariance("'prior.cov'", cov, strict=False)
    params = {"horizon": game.horizon, "dt": dt}
    return Scenario(game, obs, cov, mean, name=doc.get("name", "custom"), params=params,
                    sensor_targets=targets)


def parse_run_spec(doc: dict[str, Any], base: Path = Path("."), source: str = "",
                   overrides: dict[str, Any] | None = None) -> RunSpec:
    """A :class:`RunSpec` from a parsed TOML document.

    ``overrides`` (from a sweep) may set scenario parameters (for a built-in
    scenario), ``regularization`` (a table), ``r_th``, ``solver``, ``penalty``,
    ``rollouts`` and ``seed``. Every error names its key; one that comes from the document (not
    from an override) starts with ``source``, the file it was read from.
    """
    in_file = f"{source}: " if source else ""
    overrides = dict(overrides or {})
    run_keys = {k: overrides.pop(k) for k in ("regularization", "r_th", "solver", "rollouts",
                                              "seed", "penalty") if k in overrides}
    with prefixed("" if overrides else in_file):
        scenario = _scenario(doc, base, overrides)

    def setting(key: str, table_name: str, default: object) -> tuple[Any, str, str]:
        """(value, its key, the prefix of its errors): an override keeps its own name."""
        if key in run_keys:
            return run_keys[key], key, ""
        return doc.get(table_name, {}).get(key, default), f"{table_name}.{key}", in_file

    if "regularization" in run_keys:
        reg_table, reg_file = run_keys["regularization"], ""
    else:
        reg_table, reg_file = doc.get("regularization", {"kind": "constant", "value": 0.0}), \
            in_file
    with prefixed(reg_file):
        reg, label = _regularization(reg_table, scenario)
    with prefixed(in_file):
        for table, schema in (("design", DESIGN_SCHEMA), ("simulation", SIMULATION_SCHEMA)):
            check_table(table, doc.get(table, {}), schema)
    from .._checks import check_r_th

    r_th, r_th_key, r_th_file = setting("r_th", "design", 0.5)
    with prefixed(r_th_file + ("" if r_th_key == "r_th" else f"{r_th_key}: ")):
        r_th = check_r_th(r_th)
    solver, solver_key, solver_file = setting("solver", "design", "native")
    if solver not in ("native", "clarabel"):
        raise ScenarioError(f"{solver_file}'{solver_key}' must be 'native' or 'clarabel', "
                            f"got {solver!r}")
    rollouts, rollouts_key, rollouts_file = setting("rollouts", "simulation", 1000)
    seed, seed_key, seed_file = setting("seed", "simulation", 0)
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise ScenarioError(f"{rollouts_file}'{rollouts_key}' must be a positive integer, "
                            f"got {rollouts!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{seed_file}'{seed_key}' must be a non-negative integer, "
                            f"got {seed!r}")
    design_table = dict(doc.get("design", {}))
    penalty_file = in_file
    if "penalty" in run_keys:                      # a sweep's penalty keeps its own name
        design_table["penalty"], penalty_file = run_keys["penalty"], ""
    with prefixed(penalty_file):
        penalty, sensor_costs = _penalty(design_table, scenario)
    if "name" in doc:
        scenario = replace(scenario, name=doc["name"])
    return RunSpec(scenario, reg, label, r_th, solver, rollouts, seed, source, penalty,
                   sensor_costs)


def _scenario(doc: dict[str, Any], base: Path, overrides: dict[str, Any]) -> Scenario:
    """The document's scenario: a built-in one with overrides, or a custom game."""
    check_table("(top level)", doc, TOP_SCHEMA)
    if "scenario" not in doc:
        if overrides:
            raise ScenarioError(f"a custom scenario has no parameters {sorted(overrides)} "
                                "to override")
        return _custom_scenario(doc, base)
    if "game" in doc or "observations" in doc:
        raise ScenarioError("give either [scenario] (built-in) or [game] and "
                            "[observations] (custom), not both")
    table = dict(doc["scenario"])
    if "builtin" not in table:
        raise ScenarioError("'scenario.builtin' is needed (e.g. \"formation\")")
    name = table.pop("builtin")
    if not isinstance(name, str):
        raise ScenarioError(f"'scenario.builtin' must be a string, got {name!r}")
    return builtin_scenario(name, {**table, **overrides})


def _regularization(table: dict[str, Any], scenario: Scenario) -> tuple[Regularization, str]:
    """(schedule, label) of a ``[regularization]`` table for this scenario: a
    per-sensor value one per sensor; the adaptive rule given its sensors' targets
    (the scenario's, or read from C: decision 46)."""
    targets = None
    if isinstance(table, dict) and table.get("kind") == "adaptive":
        with prefixed("observations.sensor_targets: "):
            targets = sensor_targets(scenario.observations, scenario.game.state_dims,
                                     scenario.sensor_targets)
    reg, label = regularization_from_table(table, sensor_targets=targets)
    if isinstance(reg, ConstantRegularization) and reg.value.ndim == 1:
        for i in range(scenario.observations.n_agents):
            P = scenario.observations.n_sensors(i)
            if reg.value.shape[0] != P:
                raise ScenarioError(f"'regularization.value' has {reg.value.shape[0]} values "
                                    f"(one per sensor), but agent {i} has {P} sensors")
    return reg, label


def _penalty(design: dict[str, Any], scenario: Scenario,
             ) -> tuple[Penalty, list[NDArray[np.float64]] | None]:
    """``design.penalty`` and ``design.sensor_costs``, checked as
    :func:`~sparselqg.design_estimator` checks them."""
    from ..design import PENALTIES, check_sensor_costs

    penalty = design.get("penalty", "paper")
    if penalty not in PENALTIES:
        raise ScenarioError(f"'design.penalty' must be 'paper' or 'whitened', got {penalty!r}")
    costs = design.get("sensor_costs")
    if costs is None:
        return penalty, None
    with prefixed("design.sensor_costs: "):
        return penalty, check_sensor_costs(costs, scenario.observations)


#: The UTF-8 byte order mark that some editors put at the start of a text file.
UTF8_BOM = b"\xef\xbb\xbf"


def read_regular_file(path: Path, what: str, prefix: str = "") -> bytes:
    """The bytes of ``path``, which must be a regular file (a named pipe would wait
    for a writer forever); else a :class:`ScenarioError` (``prefix`` + the reason)
    naming the file (:func:`sparselqg._files.read_regular_file`)."""
    return _files.read_regular_file(path, what, prefix, ScenarioError)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error names the file and the line.

    The file must be UTF-8 (TOML's rule); a UTF-8 byte order mark at its start,
    as some editors write, is skipped.
    """
    path = Path(path)
    data = read_regular_file(path, "a TOML file")
    data = data.removeprefix(UTF8_BOM)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                            f"offset {exc.start}): save it as UTF-8, as TOML requires"
                            ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None


def load_run_spec(path: str | Path, overrides: dict[str, Any] | None = None) -> RunSpec:
    """Read a scenario file into a :class:`RunSpec` (:func:`parse_run_spec` of its
    document)."""
    path = Path(path)
    return parse_run_spec(read_toml(path), path.parent, str(path), overrides)


def scenario_inputs(path: str | os.PathLike[str]) -> list[Path]:
    """The files a run of the scenario file reads: the file and the ``.npz`` files
    that its tables name (a results folder holding one is never replaced)."""
    path = Path(path)
    doc = read_toml(path)
    named = [table.get("file") for table in (doc.get(key) for key in ("game", "observations",
                                                                       "prior"))
             if isinstance(table, dict)]
    return [path, *(path.parent / name for name in named if isinstance(name, str))]


def run_scenario_file(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None,
                      force: bool = False, show_progress: bool = True) -> Path:
    """``sparselqg run``: design, simulate and write summary.json and the figures."""
    from .engine import progress_bar
    from .experiment import run_cases, write_case_outputs
    from .outputs import results_folder

    out = Path(out) if out is not None else Path("sparselqg-results") / Path(path).stem
    document = read_toml(Path(path))
    if "nonlinear" in document:             # an iterative LQ game (docs/nonlinear.md)
        # its figures are drawn as it goes: asked for before any work
        require("matplotlib", f"sparselqg run {path} (a nonlinear game's figures)")
        from .nonlinear import run_nonlinear

        with results_folder(out, force, command="run", inputs=[Path(path)]) as staging:
            with prefixed(f"{path}: "):
                run_nonlinear(document, staging)
        return out
    spec = parse_run_spec(document, Path(path).parent, str(path))   # load_run_spec, read once
    with results_folder(out, force, command="run", inputs=scenario_inputs(path)) as staging:
        cases = {"case": (spec.regularization_label, spec.regularization)}
        with progress_bar(show_progress, total=1, desc=f"run {Path(path).name}",
                          unit="case") as bar:
            strategy, results = run_cases(spec.scenario, cases, r_th=spec.r_th,
                                          solver=spec.solver, n_rollouts=spec.rollouts,
                                          seed=spec.seed, progress=bar, penalty=spec.penalty,
                                          sensor_costs=spec.sensor_costs)
        parameters = {"source": spec.source, "regularization": spec.regularization_label,
                      "r_th": spec.r_th, "solver": spec.solver, "rollouts": spec.rollouts,
                      "seed": spec.seed}
        if spec.penalty != "paper" or spec.sensor_costs is not None:
            parameters["penalty"] = spec.penalty
            parameters["sensor_costs"] = (None if spec.sensor_costs is None else
                                          [list(map(float, c)) for c in spec.sensor_costs])
        write_case_outputs(staging, spec.scenario, strategy, results, parameters)
    return out
