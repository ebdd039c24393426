"""Designs and strategies saved to files a robot can load: ``.npz`` with a JSON
header, no pickle.

A file holds one :class:`~sparselqg.design.EstimatorDesign`, one
:class:`~sparselqg.nash.NashStrategy`, or both. Its header (a JSON document
stored as bytes in the archive) gives the format and its version, the sparselqg
version, what the file holds and every field's kind, the fingerprints of the
game and the observations when they were given, and a SHA-256 checksum over the
header and every array (name, dtype, shape, bytes). Arrays are stored as numpy
writes them, so a round trip is exact, bit for bit. Loading refuses a file of
another format or version, a truncated or altered one, and one whose shapes or
fingerprints do not match the game or observations it is loaded for. Files are
written atomically (a reader sees the old file or the new one). Only numpy is
needed to read them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ._files import atomic_write_bytes
from ._version import __version__
from .errors import DimensionError, SparseLQGError

__all__ = ["FORMAT", "FORMAT_VERSION", "save", "load", "load_design", "load_strategy",
           "load_robot"]

#: What the header's ``format`` says.
FORMAT = "sparselqg"
#: Bumped whenever a change of the layout would make old readers misread a file.
FORMAT_VERSION = 1
_HEADER = "header"


def _fields(obj) -> list[str]:
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj)]
    return list(obj._fields)                                    # a NamedTuple


def _flatten(prefix: str, obj, arrays: dict) -> dict:
    """Every field of ``obj`` into ``arrays`` (named ``prefix.field[.i]``) or into
    the returned description (kind and, for small values, the value)."""
    fields = {}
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
        else:
            raise SparseLQGError(f"{type(obj).__name__}.{name} ({type(value).__name__}) "
                                 "cannot be saved")
    return fields


def _checksum(header: dict, arrays: dict) -> str:
    digest = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def save(path: str | os.PathLike, *, design=None, strategy=None, game=None,
         observations=None) -> Path:
    """Write a design and/or a strategy to ``path`` (``.npz``), atomically.

    Parameters
    ----------
    path : str or path-like
    design : EstimatorDesign, optional
    strategy : NashStrategy, optional
    game, observations : optional
        Recorded by their :func:`fingerprint` and sizes, so that :func:`load`
        can refuse the file for another game or other sensors.

    Returns
    -------
    pathlib.Path
    """
    if design is None and strategy is None:
        raise SparseLQGError("save: give a design, a strategy or both")
    arrays, contents = {}, {}
    for kind, obj in (("design", design), ("strategy", strategy)):
        if obj is not None:
            contents[kind] = {"class": type(obj).__name__, "fields": _flatten(kind, obj, arrays)}
    model = _robot_model(game, observations, arrays)
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "sparselqg": __version__,
              "contents": contents, "model": model,
              "game": _identity(game, ("n_states", "n_players", "horizon")),
              "observations": _identity(observations, ("n_agents", "horizon"))}
    header["checksum"] = _checksum(header, arrays)
    buffer = io.BytesIO()
    header_bytes = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez_compressed(buffer, **{_HEADER: header_bytes}, **arrays)   # 3 MB -> 0.3 MB

    return atomic_write_bytes(path, buffer.getvalue())


def _robot_model(game, observations, arrays: dict) -> dict:
    """What an agent's online estimator needs beyond the design and the strategy
    (:class:`~sparselqg.online.AgentEstimator`): the game's A, B and drift, each
    agent's C and sensor groups, stored when the game and observations are given,
    so that a robot runs from the file alone."""
    model = {}
    if game is not None:
        arrays["model.A"], arrays["model.B"] = game.A, game.B
        drift = getattr(game, "drift", None)
        if drift is not None:
            arrays["model.drift"] = np.asarray(drift)
        model.update(horizon=int(game.horizon), n_states=int(game.n_states),
                     control_dims=[int(m) for m in game.control_dims],
                     drift=drift is not None)
    if observations is not None:
        if game is not None and observations.horizon is None:     # constant: one step
            observations = observations.over(game.horizon)
        for i, C in enumerate(observations.C):
            arrays[f"model.C.{i}"] = np.asarray(C)
        model.update(groups=[[int(g) for g in groups] for groups in observations.groups])
    return model


def load_robot(path: str | os.PathLike):
    """``(design, strategy, game, observations)`` of a file saved with all four,
    the last two as the parts an online estimator reads (A, B, drift, horizon,
    control_dims; C, groups): what :meth:`~sparselqg.AgentEstimator.from_file` uses."""
    from types import SimpleNamespace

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


def _identity(obj, sizes) -> dict | None:
    if obj is None:
        return None
    return {"fingerprint": obj.fingerprint, **{s: _size(getattr(obj, s)) for s in sizes}}


def _size(value) -> int | None:
    """A recorded size; None where there is none (constant observations have no horizon)."""
    return None if value is None else int(value)


def _read(path) -> tuple[dict, dict]:
    """The header and the arrays of a file, or an error saying what is wrong."""
    where = os.fspath(path)
    try:
        with np.load(where, allow_pickle=False) as archive:
            if _HEADER not in archive.files:
                raise SparseLQGError(f"{where} is not a sparselqg file (no header)")
            header = json.loads(archive[_HEADER].tobytes().decode())
            arrays = {name: archive[name] for name in archive.files if name != _HEADER}
    except FileNotFoundError:
        raise SparseLQGError(f"no such file: {where}") from None
    except (zipfile.BadZipFile, EOFError, ValueError, KeyError, OSError,
            UnicodeDecodeError) as exc:
        raise SparseLQGError(f"{where} is truncated or not a sparselqg file "
                             f"({type(exc).__name__}: {exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise SparseLQGError(f"{where} is not a sparselqg file (format "
                             f"{header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise SparseLQGError(f"{where} has format version {header.get('format_version')!r}; "
                             f"this sparselqg ({__version__}) reads version {FORMAT_VERSION}")
    stored = header.pop("checksum", None)
    if stored != _checksum(header, arrays):
        raise SparseLQGError(f"{where} was altered or damaged: its checksum does not match")
    return header, arrays


def _check_identity(where, header, key, obj, sizes) -> None:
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


def _restore(cls, description, kind, arrays):
    values = {}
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
    try:
        return cls(**values)
    except TypeError as exc:
        raise SparseLQGError(f"the file's {kind} does not fit this sparselqg's "
                             f"{cls.__name__} ({exc})") from None


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def load(path: str | os.PathLike, *, game=None, observations=None) -> dict:
    """Read a file written by :func:`save`: a dict with ``"design"`` and/or
    ``"strategy"``. With ``game`` or ``observations`` given, refuse a file saved
    for others (sizes, then fingerprints)."""
    return _load(path, game, observations)[2]


def _load(path, game, observations) -> tuple[dict, dict, dict]:
    """The header, the arrays and what :func:`load` returns."""
    from .design import EstimatorDesign
    from .nash import NashStrategy

    where = os.fspath(path)
    header, arrays = _read(path)
    _check_identity(where, header, "game", game, ("n_states", "n_players", "horizon"))
    _check_identity(where, header, "observations", observations, ("n_agents", "horizon"))
    classes = {"design": EstimatorDesign, "strategy": NashStrategy}
    out = {kind: _restore(classes[kind], description, kind, arrays)
           for kind, description in header["contents"].items()}
    design = out.get("design")
    if design is not None and game is not None:
        T, n = game.horizon, game.n_states
        if design.used[0].shape[0] != T + 1 or (design.K is not None
                                                and design.K[0].shape[1] != n):
            raise DimensionError(f"{where}: the design covers T = {design.horizon}, "
                                 f"the game T = {T}, n = {n}")
    return header, arrays, out


def load_design(path: str | os.PathLike, *, game=None, observations=None):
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


def load_strategy(path: str | os.PathLike, *, game=None):
    """The :class:`~sparselqg.nash.NashStrategy` of a saved file (see :func:`load`)."""
    return _one(path, "strategy", load(path, game=game))


def _one(path, kind, contents):
    if kind not in contents:
        raise SparseLQGError(f"{os.fspath(path)} holds no {kind} (it holds "
                             f"{', '.join(contents) or 'nothing'})")
    return contents[kind]
