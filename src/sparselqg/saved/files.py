"""Save and load (:mod:`sparselqg.saved`): designs and strategies written to a
file atomically, with what a robot's estimator needs of the game and the
observations, and read back through every check of :mod:`~sparselqg.saved.checks`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np

from .._files import atomic_write_bytes
from .._version import __version__
from ..design.result import EstimatorDesign, check_made_for, register_writer
from ..errors import DimensionError, SparseLQGError
from ..game import LQGame
from ..nash import NashStrategy, check_strategy
from ..observation import Observations
from .checks import read_checked
from .schema import FORMAT, FORMAT_VERSION, HEADER_MEMBER, checksum

__all__ = ["save", "load", "load_design", "load_strategy", "load_robot", "inspect"]


#: What a file holds.
Saved = EstimatorDesign | NashStrategy
#: What a file may hold, by kind.
Kind = Literal["design", "strategy"]


def _fields(obj: Saved) -> list[str]:
    """The names of the fields of a design (a dataclass) or a strategy (a NamedTuple)."""
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj)]
    return list(obj._fields)                                    # a NamedTuple


def _flatten(prefix: str, obj: Saved, arrays: dict[str, np.ndarray]) -> dict:
    """Every field of ``obj`` into ``arrays`` (named ``prefix.field[.i]``) or into
    the returned description (kind and, for small values, the value)."""
    fields: dict[str, dict[str, Any]] = {}
    for name in _fields(obj):
        value, key = getattr(obj, name), f"{prefix}.{name}"
        if value is None:
            fields[name] = {"kind": "none"}
        elif isinstance(value, np.ndarray):
            arrays[key] = value
            fields[name] = {"kind": "array"}
        elif isinstance(value, list) and all(isinstance(v, np.ndarray) for v in value):
            for i, item in enumerate(value):
                arrays[f"{key}.{i}"] = item
            fields[name] = {"kind": "list", "length": len(value)}
        elif isinstance(value, float | np.floating):
            arrays[key] = np.array(value, dtype=float)             # exact, NaN included
            fields[name] = {"kind": "float"}
        elif isinstance(value, tuple):
            fields[name] = {"kind": "tuple", "value": [int(v) for v in value]}
        elif isinstance(value, bool | int | str | np.integer):
            fields[name] = {"kind": "json", "value": value if isinstance(value, bool | str)
                            else int(value)}
        elif isinstance(value, dict) and all(isinstance(v, str) for v in value.values()):
            fields[name] = {"kind": "json", "value": dict(value)}   # fingerprints
        else:
            raise SparseLQGError(f"{type(obj).__name__}.{name} ({type(value).__name__}) "
                                 "cannot be saved")
    return fields


def save(path: str | os.PathLike, *, design: EstimatorDesign | None = None,
         strategy: NashStrategy | None = None, game: LQGame | None = None,
         observations: Observations | None = None) -> Path:
    """Write a design and/or a strategy to ``path`` (``.npz``), atomically.

    Parameters
    ----------
    path : str or path-like
    design : EstimatorDesign, optional
    strategy : NashStrategy, optional
    game, observations : optional
        Recorded by their fingerprint and sizes, so that :func:`load` can refuse
        the file for another game or other sensors, with what an agent's
        estimator reads of them (A, B, the drift; C, the sensor groups and names).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    SparseLQGError
        For anything that could not be read back: an object of another kind
        given as the design or the strategy, a design made for another game,
        strategy or observations than those given, an empty path or a folder.
    """
    if design is None and strategy is None:
        raise SparseLQGError("save: give a design, a strategy or both")
    for name, obj, cls in (("design", design, EstimatorDesign),
                           ("strategy", strategy, NashStrategy)):
        if obj is not None and not isinstance(obj, cls):
            raise SparseLQGError(f"save: {name} must be a {cls.__name__}, got "
                                 f"{type(obj).__name__}")
    if design is not None:
        check_made_for(design, "save", game=game, strategy=strategy,
                       observations=observations)
    if strategy is not None and game is not None:
        check_strategy(game, strategy)
    where = _target(path)
    arrays: dict[str, np.ndarray] = {}
    contents: dict[str, dict] = {}
    for kind, obj in (("design", design), ("strategy", strategy)):
        if obj is not None:
            contents[kind] = {"class": type(obj).__name__, "fields": _flatten(kind, obj, arrays)}
    model = _robot_model(game, observations, arrays)
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "sparselqg": __version__,
              "contents": contents, "model": model,
              "game": _identity(game, ("n_states", "n_players", "horizon")),
              "observations": _identity(observations, ("n_agents", "horizon"))}
    header["checksum"] = checksum(header, arrays)
    buffer = io.BytesIO()
    header_bytes = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    # 3 MB -> 0.3 MB; numpy's stub reads the arrays' ** as its allow_pickle: bool
    np.savez_compressed(buffer, **{HEADER_MEMBER: header_bytes}, **arrays)  # type: ignore[arg-type]
    return atomic_write_bytes(where, buffer.getvalue())


def _target(path: str | os.PathLike) -> Path:
    """Where :func:`save` writes: a file's path, not an empty one nor a folder."""
    text = os.fspath(path)
    if text == "":
        raise SparseLQGError("save: the path is empty: name the .npz file to write")
    if os.path.isdir(text):
        raise SparseLQGError(f"save: {text} is a folder: name the .npz file to write in it")
    return Path(text)


def _robot_model(game: LQGame | None, observations: Observations | None,
                 arrays: dict[str, np.ndarray]) -> dict:
    """What an agent's online estimator needs beyond the design and the strategy
    (:class:`~sparselqg.online.AgentEstimator`): the game's A, B and drift, each
    agent's C, sensor groups and names, stored when the game and observations are
    given, so that a robot runs from the file alone."""
    model: dict[str, Any] = {}
    if game is not None:
        arrays["model.A"], arrays["model.B"] = game.A, game.B
        drift = getattr(game, "d", None)
        has_drift = drift is not None and bool(np.any(drift))
        if has_drift:
            arrays["model.drift"] = np.asarray(drift)
        model.update(horizon=int(game.horizon), n_states=int(game.n_states),
                     control_dims=[int(m) for m in game.control_dims], drift=has_drift)
    if observations is not None:
        if game is not None and observations.horizon is None:     # constant: one step
            observations = observations.over(game.horizon)
        for i, C in enumerate(observations.C):
            arrays[f"model.C.{i}"] = np.asarray(C)
        model.update(groups=[[int(g) for g in groups] for groups in observations.groups],
                     names=[list(names) for names in observations.names])
    return model


def inspect(path: str | os.PathLike) -> tuple[dict, list | None]:
    """What :func:`load` returns, and each agent's sensor names where the file
    holds them (saved with the observations; None otherwise): what ``sparselqg
    show`` prints."""
    header, _, contents = _load(path, None, None)
    return contents, header.get("model", {}).get("names")


def load_robot(path: str | os.PathLike
               ) -> tuple[EstimatorDesign, NashStrategy, SimpleNamespace, SimpleNamespace]:
    """``(design, strategy, game, observations)`` of a file saved with all four,
    the last two as the parts an online estimator reads (A, B, drift, horizon,
    control_dims; C, groups): what :meth:`~sparselqg.AgentEstimator.from_file` uses."""
    where = os.fspath(path)
    header, arrays, contents = _load(path, None, None)
    model = header.get("model") or {}
    if "design" not in contents or "strategy" not in contents or "groups" not in model \
            or "control_dims" not in model:
        raise SparseLQGError(f"{where} cannot run an agent on its own: save it with the "
                             "design, the strategy, the game and the observations")
    game = SimpleNamespace(A=arrays["model.A"], B=arrays["model.B"],
                           drift=arrays.get("model.drift"), horizon=model["horizon"],
                           n_states=model["n_states"], control_dims=tuple(model["control_dims"]))
    observations = SimpleNamespace(C=[arrays[f"model.C.{i}"] for i in range(len(model["groups"]))],
                                   groups=[tuple(g) for g in model["groups"]],
                                   n_agents=len(model["groups"]))
    return contents["design"], contents["strategy"], game, observations


def _identity(obj: LQGame | Observations | None, sizes: tuple[str, ...]) -> dict | None:
    """What the header records of a game or observations: fingerprint and sizes."""
    if obj is None:
        return None
    return {"fingerprint": obj.fingerprint, **{s: _size(getattr(obj, s)) for s in sizes}}


def _size(value: int | None) -> int | None:
    """A recorded size; None where there is none (constant observations have no horizon)."""
    return None if value is None else int(value)


def _check_identity(where: str, header: dict, key: str, obj: LQGame | Observations | None,
                    sizes: tuple[str, ...]) -> None:
    """Refuse a file saved for another game or observations than ``obj``."""
    recorded = header.get(key)
    if obj is None or recorded is None:
        return
    for size in sizes:
        if _size(getattr(obj, size)) != recorded[size]:
            raise DimensionError(f"{where} was saved for a {key} with {size} = "
                                 f"{recorded[size]}, this one has {getattr(obj, size)}")
    if obj.fingerprint != recorded["fingerprint"]:
        raise SparseLQGError(f"{where} was saved for another {key} (same sizes, other "
                             "numbers): load it with the one it was designed for")


def _restore(cls: type[Saved], description: dict, kind: Kind,
             arrays: dict[str, np.ndarray]) -> Saved:
    """A design or a strategy from its header description and the checked arrays."""
    values: dict[str, Any] = {}
    for name, field in description["fields"].items():
        key = f"{kind}.{name}"
        if field["kind"] == "none":
            values[name] = None
        elif field["kind"] == "array":
            values[name] = _read_only(arrays[key])
        elif field["kind"] == "list":
            values[name] = [_read_only(arrays[f"{key}.{i}"]) for i in range(field["length"])]
        elif field["kind"] == "float":
            values[name] = float(arrays[key])
        elif field["kind"] == "tuple":
            values[name] = tuple(field["value"])
        else:
            values[name] = field["value"]
    return cls(**values)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def load(path: str | os.PathLike, *, game: LQGame | None = None,
         observations: Observations | None = None) -> dict[str, Any]:
    """Read a file written by :func:`save`: a dict with ``"design"`` and/or
    ``"strategy"``. With ``game`` or ``observations`` given, refuse a file saved
    for others (sizes, then fingerprints)."""
    return _load(path, game, observations)[2]


def _load(path: str | os.PathLike, game: LQGame | None, observations: Observations | None
          ) -> tuple[dict, dict, dict]:
    """The header, the arrays and what :func:`load` returns."""
    where = os.fspath(path)
    header, arrays = read_checked(path)
    _check_identity(where, header, "game", game, ("n_states", "n_players", "horizon"))
    _check_identity(where, header, "observations", observations, ("n_agents", "horizon"))
    classes = {"design": EstimatorDesign, "strategy": NashStrategy}
    out: dict[str, Any] = {kind: _restore(classes[kind], description, kind, arrays)
           for kind, description in header["contents"].items()}
    design = out.get("design")
    if design is not None and game is not None:
        T, n = game.horizon, game.n_states
        if design.used[0].shape[0] != T + 1 or (design.K is not None
                                                and design.K[0].shape[1] != n):
            raise DimensionError(f"{where}: the design covers T = {design.horizon}, "
                                 f"the game T = {T}, n = {n}")
    return header, arrays, out


def load_design(path: str | os.PathLike, *, game: LQGame | None = None,
                observations: Observations | None = None) -> EstimatorDesign:
    """The :class:`~sparselqg.design.EstimatorDesign` of a saved file (see :func:`load`).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> import sparselqg as sl
    >>> sc = sl.scenarios.formation_game(variant="consistent", horizon=20)
    >>> strategy = sl.solve_feedback_nash(sc.game)
    >>> design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
    ...                              sl.ConstantRegularization(50.0))
    >>> folder = tempfile.TemporaryDirectory()
    >>> path = design.save(Path(folder.name) / "formation.npz", strategy=strategy,
    ...                    game=sc.game, observations=sc.observations)
    >>> loaded = sl.load_design(path)
    >>> all(np.array_equal(a, b) for a, b in zip(loaded.K, design.K))      # bit for bit
    True
    >>> folder.cleanup()
    """
    return _one(path, "design", load(path, game=game, observations=observations))


def load_strategy(path: str | os.PathLike, *, game: LQGame | None = None) -> NashStrategy:
    """The :class:`~sparselqg.nash.NashStrategy` of a saved file (see :func:`load`)."""
    return _one(path, "strategy", load(path, game=game))


def _one(path: str | os.PathLike, kind: Kind, contents: dict[str, Any]) -> Any:
    """The ``kind`` of what a file holds, or an error naming what it holds instead."""
    if kind not in contents:
        raise SparseLQGError(f"{os.fspath(path)} holds no {kind} (it holds "
                             f"{', '.join(contents) or 'nothing'})")
    return contents[kind]


# EstimatorDesign.save writes with it (the result types import no file format)
register_writer(save)
