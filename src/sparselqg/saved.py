"""Designs and strategies saved to files a robot can load: ``.npz`` with a JSON
header, no pickle.

A file holds one :class:`~sparselqg.design.EstimatorDesign`, one
:class:`~sparselqg.nash.NashStrategy`, or both. Its header (a JSON document
stored as bytes in the archive) gives the format and its version, the sparselqg
version, what the file holds and every field's kind, the fingerprints of the
game and the observations when they were given, and a SHA-256 checksum over the
header and every array (name, dtype, shape, bytes): docs/file_format.md specifies
every key, the header's JSON schema and the checksum in terms any language can
follow (:func:`_checksum`). Arrays are stored as numpy
writes them, so a round trip is exact, bit for bit. Only numpy is needed to
read them. Files are written atomically (a reader sees the old file or the new
one).

The checksum is not a signature (anyone can recompute it), so a file is
trusted no further than it is checked. Reading (:func:`_read`) goes in this
order, and nothing is allocated beyond what the checked header declares:

1. the path must be a regular file (a named pipe would block, :mod:`._files`);
2. the archive's directory: every member an ``.npy`` of a name the header will
   declare, its stored size no more than deflate can expand (1032:1), the sizes
   together no more than the file's;
3. the header (at most :data:`MAX_HEADER_BYTES`), parsed as JSON and checked
   against the schema (:data:`FIELDS`): every key, its type and its value;
4. every array's ``.npy`` header: dtype (real float64, or bool where declared)
   and shape, consistent with each other and with the sizes the header records
   (agents N, horizon T, states n, controls m, each agent's rows p_i and sensors
   P_i), and its size in the archive what that shape takes;
5. the arrays, then the checksum, then their values (gains, Γ, α, A, B and C
   finite; λ not negative; r_th in (0, 1]).

Each refusal names the file and the field. Loading with the game or the
observations also refuses a file saved for others (sizes, then fingerprints).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._checks import physical_memory
from ._files import atomic_write_bytes, open_regular
from ._version import __version__
from .design.result import register_writer
from .errors import DimensionError, NotFiniteError, SparseLQGError

__all__ = ["FORMAT", "FORMAT_VERSION", "FIELDS", "MAX_HEADER_BYTES", "save", "load",
           "load_design", "load_strategy", "load_robot", "inspect"]

#: What the header's ``format`` says.
FORMAT = "sparselqg"
#: Bumped whenever a change of the layout would make old readers misread a file.
FORMAT_VERSION = 1
_HEADER = "header"
#: The largest header read (a formation design's is 3 kB; the sensor names add little).
MAX_HEADER_BYTES = 1 << 20
#: The most that zlib's deflate expands (its format's limit), plus a margin.
DEFLATE_RATIO = 1032
_F8, _BOOL = np.dtype(float), np.dtype(bool)


class Field(NamedTuple):
    """What one field of a saved object may be: its kinds in the header (``"array"``,
    ``"list"`` one array per agent, ``"float"``, ``"tuple"`` of ints, ``"json"`` a
    value of ``value_type``, ``"none"``), and for arrays the dtype and the shape in
    the sizes' names (``"T+1"``; ``"p"``, ``"P"`` the agent's rows and sensors)."""

    kinds: tuple[str, ...]
    dtype: np.dtype | None = None
    shape: tuple[str, ...] = ()
    value_type: type | tuple[type, ...] | None = None


def _arrays(kind: str, shape: tuple[str, ...], dtype=_F8, optional=False) -> Field:
    return Field((kind, "none") if optional else (kind,), dtype, shape)


def _value(kinds: tuple[str, ...], value_type=None) -> Field:
    return Field(kinds, value_type=value_type)


#: Every field a saved design and strategy may hold (those of the classes).
FIELDS = {
    "design": {
        "K": _arrays("list", ("T+1", "n", "p"), optional=True),
        "K_star": _arrays("list", ("T+1", "n", "p"), optional=True),
        "Sigma_prior": _arrays("list", ("T+1", "n", "n"), optional=True),
        "Sigma_post": _arrays("list", ("T+1", "n", "n"), optional=True),
        "trace_prior": _arrays("array", ("N", "T+1")),
        "trace_post": _arrays("array", ("N", "T+1")),
        "norm_post": _arrays("array", ("N", "T+1")),
        "used": _arrays("list", ("T+1", "P"), _BOOL),
        "lam": _arrays("list", ("T+1", "P")),
        "bound": _arrays("array", ("N", "T+1")),
        "guaranteed": _arrays("array", ("N", "T+1"), _BOOL),
        "Sigma_stacked_prior": _arrays("array", ("T+1", "nN", "nN"), optional=True),
        "Sigma_stacked_post": _arrays("array", ("T+1", "nN", "nN"), optional=True),
        "r_th": Field(("float",), _F8, ()),
        "method": _value(("json",), str),
        "engine": _value(("json",), str),
        "propagation": _value(("json",), str),
        "handed_back": _value(("json",), int),
        "penalty": _value(("json",), str),
        "made_for": _value(("json", "none"), dict),
    },
    "strategy": {
        "Gamma": _arrays("array", ("T", "m", "n")),
        "alpha": _arrays("array", ("T", "m")),
        "P": _arrays("array", ("N", "T+1", "n", "n")),
        "p": _arrays("array", ("N", "T+1", "n")),
        "kappa": _arrays("array", ("N", "T+1")),
        "certificate": Field(("float", "none"), _F8, ()),
        "state_dims": _value(("tuple",)),
        "control_dims": _value(("tuple",)),
        "game_fingerprint": _value(("json", "none"), str),
    },
}
_CLASSES = {"design": "EstimatorDesign", "strategy": "NashStrategy"}
#: The arrays whose values must be finite (a NaN gain gives NaN estimates).
_FINITE = ("design.K", "design.K_star", "design.Sigma_prior", "design.Sigma_post",
           "strategy.Gamma", "strategy.alpha", "strategy.P", "strategy.p", "strategy.kappa",
           "model.A", "model.B", "model.drift", "model.C")
_TOP = {"format", "format_version", "sparselqg", "contents", "model", "game", "observations",
        "checksum"}
_GAME_MODEL = ("horizon", "n_states", "control_dims", "drift")
_IDENTITY = {"game": {"fingerprint": str, "n_states": int, "n_players": int, "horizon": int},
             "observations": {"fingerprint": str, "n_agents": int, "horizon": (int, None)}}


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
        elif isinstance(value, dict) and all(isinstance(v, str) for v in value.values()):
            fields[name] = {"kind": "json", "value": dict(value)}   # fingerprints
        else:
            raise SparseLQGError(f"{type(obj).__name__}.{name} ({type(value).__name__}) "
                                 "cannot be saved")
    return fields


def _checksum(header: dict, arrays: dict) -> str:
    """The file's SHA-256 as docs/file_format.md defines it: the header (without
    its checksum) in canonical JSON, which is what ``json.dumps(sort_keys=True)``
    writes of a header holding no float (ASCII, ``", "`` and ``": "``), then each
    array's name, dtype string, shape written as Python writes a tuple, and bytes."""
    digest = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}{array.dtype.str}{array.shape}".encode())
        digest.update(array.reshape(-1).view(np.uint8))            # no copy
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
    from .design.result import EstimatorDesign, check_made_for
    from .nash import NashStrategy, check_strategy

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
    return atomic_write_bytes(where, buffer.getvalue())


def _target(path) -> Path:
    """Where :func:`save` writes: a file's path, not an empty one nor a folder."""
    text = os.fspath(path)
    if text == "":
        raise SparseLQGError("save: the path is empty: name the .npz file to write")
    if os.path.isdir(text):
        raise SparseLQGError(f"save: {text} is a folder: name the .npz file to write in it")
    return Path(text)


def _robot_model(game, observations, arrays: dict) -> dict:
    """What an agent's online estimator needs beyond the design and the strategy
    (:class:`~sparselqg.online.AgentEstimator`): the game's A, B and drift, each
    agent's C, sensor groups and names, stored when the game and observations are
    given, so that a robot runs from the file alone."""
    model = {}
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


# ---------------------------------------------------------------- reading


def _read(path) -> tuple[dict, dict]:
    """The header and the arrays of a file, checked in the order of the module
    docstring, or an error saying what is wrong and where."""
    where = os.fspath(path)
    with open_regular(where, "a saved sparselqg file (.npz)") as fh:
        try:
            with zipfile.ZipFile(fh) as archive:
                members = _members(where, archive, os.fstat(fh.fileno()).st_size)
                header = _read_header(where, archive, members)
                expected = _check_header(where, header, len(members))
                sizes = _Sizes(where)
                _bind_header(sizes, header)
                layouts = _check_members(where, archive, members, expected, sizes)
                arrays = _read_arrays(where, archive, members, layouts)
        except (zipfile.BadZipFile, EOFError, ValueError, KeyError, OSError,
                UnicodeDecodeError, NotImplementedError) as exc:
            if isinstance(exc, SparseLQGError):
                raise
            raise SparseLQGError(f"{where} is truncated or not a sparselqg file "
                                 f"({type(exc).__name__}: {exc})") from None
    stored = header.pop("checksum")
    if stored != _checksum(header, arrays):
        raise SparseLQGError(f"{where} was altered or damaged: its checksum does not match")
    _check_values(where, header, arrays)
    return header, arrays


def _members(where: str, archive: zipfile.ZipFile, file_size: int) -> dict:
    """The archive's members by array name, each no larger than its stored bytes
    could expand to, together no larger than the file (a zip bomb is refused here,
    before anything is decompressed)."""
    members, stored = {}, 0
    for info in archive.infolist():
        name = info.filename.removesuffix(".npy")
        if name == info.filename or name in members:
            raise SparseLQGError(f"{where}: the archive member {info.filename!r} is not "
                                 "one array of a sparselqg file (.npy, each once)")
        if info.compress_type == zipfile.ZIP_STORED:
            limit = info.compress_size
        elif info.compress_type == zipfile.ZIP_DEFLATED:
            limit = DEFLATE_RATIO * info.compress_size + 1024
        else:
            raise SparseLQGError(f"{where}: the archive member {info.filename!r} is "
                                 f"compressed by method {info.compress_type}, not deflate")
        if info.file_size > limit:
            raise SparseLQGError(f"{where}: the archive member {info.filename!r} declares "
                                 f"{info.file_size} bytes, more than its "
                                 f"{info.compress_size} stored bytes can hold")
        stored += info.compress_size
        members[name] = info
    if stored > file_size:
        raise SparseLQGError(f"{where} is truncated or not a sparselqg file (its members "
                             f"declare {stored} bytes, the file has {file_size})")
    if _HEADER not in members:
        raise SparseLQGError(f"{where} is not a sparselqg file (no header)")
    return members


class _Layout(NamedTuple):
    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    offset: int


def _npy_layout(where: str, archive, info) -> _Layout:
    """An array's ``.npy`` header (shape, order, dtype), read without its data."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, fortran_order, dtype = read(member)
        return _Layout(tuple(shape), bool(fortran_order), dtype, member.tell())


def _read_header(where: str, archive, members: dict) -> dict:
    info = members[_HEADER]
    layout = _npy_layout(where, archive, info)
    if layout.dtype != np.uint8 or len(layout.shape) != 1 \
            or layout.shape[0] > MAX_HEADER_BYTES:
        raise SparseLQGError(f"{where}: its header is not a JSON text of at most "
                             f"{MAX_HEADER_BYTES} bytes (dtype {layout.dtype}, shape "
                             f"{layout.shape})")
    with archive.open(info) as member:
        member.seek(layout.offset)
        data = member.read(layout.shape[0])
    try:
        header = json.loads(data.decode())
    except RecursionError:
        raise SparseLQGError(f"{where}: its header nests too deeply to be a sparselqg "
                             "header") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise SparseLQGError(f"{where} is not a sparselqg file (format "
                             f"{header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise SparseLQGError(f"{where} has format version {header.get('format_version')!r}; "
                             f"this sparselqg ({__version__}) reads version {FORMAT_VERSION}")
    return header


def _bad(where: str, key: str, what: str) -> SparseLQGError:
    return SparseLQGError(f"{where}: header field {key} {what}")


def _is_type(value, value_type) -> bool:
    types = value_type if isinstance(value_type, tuple) else (value_type,)
    return any(value is None if t is None else
               (isinstance(value, t) and not (t is int and isinstance(value, bool)))
               for t in types)


def _mapping(where: str, key: str, value, required=(), allowed=None) -> dict:
    if not isinstance(value, dict):
        raise _bad(where, key, f"must be a mapping, got {type(value).__name__}")
    missing = [k for k in required if k not in value]
    if missing:
        raise _bad(where, f"{key}.{missing[0]}" if key else missing[0], "is missing")
    unknown = [k for k in value if allowed is not None and k not in allowed]
    if unknown:
        raise _bad(where, f"{key}.{unknown[0]}" if key else repr(unknown[0]),
                   "is not a field of a sparselqg file")
    return value


def _check_header(where: str, header: dict, n_members: int) -> dict:
    """The header against the schema (:data:`FIELDS`); returns the arrays it
    declares, by name, with their :class:`Field` and agent (None: not per agent).
    A list is no longer than the archive has members (a length of 2**70 would
    otherwise be a dict of that many names)."""
    _mapping(where, "", header, ("contents", "checksum"), _TOP)
    if not isinstance(header["checksum"], str):
        raise _bad(where, "checksum", "must be a string")
    if "sparselqg" in header and not isinstance(header["sparselqg"], str):
        raise _bad(where, "sparselqg", "must be a version string")
    contents = _mapping(where, "contents", header["contents"], (), FIELDS)
    if not contents:
        raise _bad(where, "contents", "is empty: the file holds neither a design nor a "
                   "strategy")
    expected = {}
    for kind, description in contents.items():
        key = f"contents.{kind}"
        _mapping(where, key, description, ("class", "fields"), ("class", "fields"))
        if description["class"] != _CLASSES[kind]:
            raise _bad(where, f"{key}.class", f"must be {_CLASSES[kind]!r}, got "
                       f"{description['class']!r}")
        spec = FIELDS[kind]
        fields = _mapping(where, f"{key}.fields", description["fields"], _required(kind), spec)
        for name, field in fields.items():
            expected.update(_check_field(where, f"{key}.fields.{name}", f"{kind}.{name}",
                                         field, spec[name], n_members))
    for kind in ("game", "observations"):
        if header.get(kind) is not None:
            identity = _mapping(where, kind, header[kind], _IDENTITY[kind], _IDENTITY[kind])
            for name, value_type in _IDENTITY[kind].items():
                _check_value(where, f"{kind}.{name}", identity[name], value_type)
    expected.update(_check_model(where, header.get("model") or {}))
    return expected


def _required(kind: str) -> list[str]:
    """The fields of the class that have no default (a file must give them)."""
    from .design.result import EstimatorDesign
    from .nash import NashStrategy

    if kind == "design":
        return [f.name for f in dataclasses.fields(EstimatorDesign)
                if f.default is dataclasses.MISSING]
    return [name for name in NashStrategy._fields if name not in NashStrategy._field_defaults]


def _check_value(where: str, key: str, value, value_type) -> None:
    if not _is_type(value, value_type):
        names = " or ".join("null" if t is None else t.__name__ for t in
                            (value_type if isinstance(value_type, tuple) else (value_type,)))
        raise _bad(where, key, f"must be {names}, got {value!r:.60}")
    if isinstance(value, int) and value < 0:
        raise _bad(where, key, f"must not be negative, got {value}")


def _check_field(where: str, key: str, array_name: str, description, field: Field,
                 n_members: int) -> dict:
    description = _mapping(where, key, description, ("kind",))
    kind = description["kind"]
    if kind not in field.kinds:
        raise _bad(where, f"{key}.kind", f"must be {' or '.join(map(repr, field.kinds))}, "
                   f"got {kind!r:.60}")
    if kind in ("array", "float"):
        return {array_name: (field, None)}
    if kind == "list":
        length = description.get("length")
        _check_value(where, f"{key}.length", length, int)
        if not 1 <= length < n_members:
            raise _bad(where, f"{key}.length", f"must be 1 to the {n_members - 1} arrays of "
                       f"the archive, got {length}")
        return {f"{array_name}.{i}": (field, i) for i in range(length)}
    if kind == "tuple":
        value = description.get("value")
        if not isinstance(value, list) or not all(_is_type(v, int) and v >= 0 for v in value):
            raise _bad(where, f"{key}.value", "must be a list of integers (the players' "
                       f"dimensions), got {value!r:.60}")
    if kind == "json":
        value = description.get("value")
        _check_value(where, f"{key}.value", value, field.value_type)
        if isinstance(value, dict):
            from .design.result import MADE_FOR

            _mapping(where, f"{key}.value", value, (), MADE_FOR)
            for name, fingerprint in value.items():
                _check_value(where, f"{key}.value.{name}", fingerprint, str)
    return {}


def _check_model(where: str, model) -> dict:
    """The robot's model (:func:`_robot_model`): its values and the arrays it declares."""
    model = _mapping(where, "model", model, (), (*_GAME_MODEL, "groups", "names"))
    expected = {}
    game_part = [k for k in _GAME_MODEL if k in model]
    if game_part:
        missing = [k for k in _GAME_MODEL if k not in model]
        if missing:
            raise _bad(where, f"model.{missing[0]}", "is missing")
        for name in ("horizon", "n_states"):
            _check_value(where, f"model.{name}", model[name], int)
        _check_value(where, "model.drift", model["drift"], bool)
        _int_list(where, "model.control_dims", model["control_dims"])
        expected["model.A"] = (Field(("array",), _F8, ("T", "n", "n")), None)
        expected["model.B"] = (Field(("array",), _F8, ("T", "n", "m")), None)
        if model["drift"]:
            expected["model.drift"] = (Field(("array",), _F8, ("T", "n")), None)
    if "names" in model and "groups" not in model:
        raise _bad(where, "model.groups", "is missing (the sensor names need it)")
    if "groups" in model:
        groups = model["groups"]
        if not isinstance(groups, list) or not groups:
            raise _bad(where, "model.groups", f"must be a list of each agent's sensor sizes, "
                       f"got {groups!r:.60}")
        for i, agent_groups in enumerate(groups):
            _int_list(where, f"model.groups[{i}]", agent_groups, positive=True)
            expected[f"model.C.{i}"] = (Field(("array",), _F8, ("T+1", "p", "n")), i)
        names = model.get("names")
        if names is not None and not (
                isinstance(names, list) and len(names) == len(groups)
                and all(isinstance(agent, list) and len(agent) == len(g)
                        and all(isinstance(name, str) for name in agent)
                        for agent, g in zip(names, groups, strict=True))):
            raise _bad(where, "model.names", "must be a list of each agent's sensor names, "
                       "one string per sensor of model.groups")
    return expected


def _int_list(where: str, key: str, value, positive: bool = False) -> None:
    if not isinstance(value, list) or not value or not all(
            _is_type(v, int) and v >= (1 if positive else 0) for v in value):
        what = "positive" if positive else "non-negative"
        raise _bad(where, key, f"must be a non-empty list of {what} integers, got "
                   f"{value!r:.60}")


class _Sizes:
    """The sizes a file's parts declare (N, T, n, m, each agent's p and P), each
    with the field that first declared it, so that a disagreement names both."""

    def __init__(self, where: str):
        self.where, self.values, self.sources = where, {}, {}

    def bind(self, name: str, value: int, source: str) -> None:
        if name not in self.values:
            self.values[name], self.sources[name] = value, source
        elif self.values[name] != value:
            raise DimensionError(f"{self.where}: {source} gives {name} = {value}, but "
                                 f"{self.sources[name]} gives {self.values[name]}")

    def bind_shape(self, member: str, shape: tuple, spec: tuple, agent: int | None) -> None:
        if len(shape) != len(spec):
            raise DimensionError(f"{self.where}: {member} has shape {shape}, expected "
                                 f"{len(spec)} dimensions ({', '.join(spec) or 'a scalar'})")
        source = f"{member}'s shape {shape}"
        for size, symbol in zip(shape, spec, strict=True):
            if symbol == "T+1":
                self.bind("T", size - 1, source)
            elif symbol in ("p", "P"):
                self.bind(f"{symbol}[{agent}]", size, source)
            else:
                self.bind(symbol, size, source)


def _bind_header(sizes: _Sizes, header: dict) -> None:
    """The sizes the header records, before any array is looked at."""
    model = header.get("model") or {}
    if "horizon" in model:
        sizes.bind("T", model["horizon"], "model.horizon")
        sizes.bind("n", model["n_states"], "model.n_states")
        sizes.bind("N", len(model["control_dims"]), "model.control_dims")
        sizes.bind("m", sum(model["control_dims"]), "model.control_dims")
    if "groups" in model:
        sizes.bind("N", len(model["groups"]), "model.groups")
        for i, groups in enumerate(model["groups"]):
            sizes.bind(f"P[{i}]", len(groups), f"model.groups[{i}]")
            sizes.bind(f"p[{i}]", sum(groups), f"model.groups[{i}]")
    for kind, names in (("game", ("n_states", "n_players", "horizon")),
                        ("observations", ("n_agents", "horizon"))):
        identity = header.get(kind)
        for name in names if identity else ():
            if identity[name] is not None:
                sizes.bind({"n_states": "n", "horizon": "T"}.get(name, "N"), identity[name],
                           f"{kind}.{name}")
    for kind, description in header["contents"].items():
        for name, field in description["fields"].items():
            key = f"contents.{kind}.fields.{name}"
            if field["kind"] == "list":
                sizes.bind("N", field["length"], f"{key}.length")
            if field["kind"] == "tuple" and field["value"]:
                sizes.bind("N", len(field["value"]), f"{key}.value")
                sizes.bind("n" if name == "state_dims" else "m", sum(field["value"]),
                           f"{key}.value")


def _check_members(where: str, archive, members: dict, expected: dict, sizes: _Sizes) -> dict:
    """Every declared array present, of its dtype, its shape consistent with the
    sizes, its stored size what that shape takes; nothing else in the archive."""
    for name in members:
        if name != _HEADER and name not in expected:
            raise SparseLQGError(f"{where}: the archive holds an array {name!r} that its "
                                 "header does not declare")
    layouts = {}
    for name, (field, agent) in expected.items():
        if name not in members:
            raise SparseLQGError(f"{where}: the array {name} that its header declares is "
                                 "missing")
        layout = _npy_layout(where, archive, members[name])
        if layout.dtype != field.dtype:
            raise SparseLQGError(f"{where}: {name} has dtype {layout.dtype}, expected "
                                 f"{'real float64' if field.dtype == _F8 else field.dtype}")
        sizes.bind_shape(name, layout.shape, field.shape, agent)
        data_bytes = math.prod(layout.shape) * layout.dtype.itemsize
        if members[name].file_size != layout.offset + data_bytes:
            raise SparseLQGError(f"{where}: {name} takes {members[name].file_size} bytes in "
                                 f"the archive, its shape {layout.shape} "
                                 f"{layout.offset + data_bytes}")
        layouts[name] = layout
    values = sizes.values
    if "nN" in values and {"n", "N"} <= values.keys() and values["nN"] != values["n"] * values["N"]:
        raise DimensionError(f"{where}: {sizes.sources['nN']} gives nN = {values['nN']}, "
                             f"but n = {values['n']} and N = {values['N']}")
    for key in [k for k in values if k.startswith("P[")]:
        rows = values.get("p" + key[1:])
        if rows is not None and rows < values[key]:
            raise DimensionError(f"{where}: agent {key[2:-1]} has {values[key]} sensors "
                                 f"({sizes.sources[key]}) but {rows} rows "
                                 f"({sizes.sources['p' + key[1:]]})")
    total = sum(m.file_size for m in members.values())
    if total > physical_memory():
        raise SparseLQGError(f"{where} declares {total / 2**30:.3g} GiB of arrays, more "
                             "than this machine's memory")
    return layouts


def _read_arrays(where: str, archive, members: dict, layouts: dict) -> dict:
    """The checked arrays, each read into an array of its checked shape."""
    arrays = {}
    try:
        for name, layout in layouts.items():
            with archive.open(members[name]) as member:
                member.seek(layout.offset)
                data = member.read(math.prod(layout.shape) * layout.dtype.itemsize)
            order = "F" if layout.fortran_order else "C"       # read-only, on data's bytes
            arrays[name] = np.frombuffer(data, dtype=layout.dtype).reshape(layout.shape,
                                                                          order=order)
    except MemoryError:
        raise SparseLQGError(f"{where}: not enough memory to read its arrays") from None
    return arrays


def _check_values(where: str, header: dict, arrays: dict) -> None:
    """The values the arrays must have: gains and models finite, λ not negative,
    r_th in (0, 1] (NaN: a schedule, which has none)."""
    for name, array in arrays.items():
        family = name.rsplit(".", 1)[0] if name[-1].isdigit() else name
        if family in _FINITE and not np.isfinite(array).all():
            index = tuple(int(k) for k in np.argwhere(~np.isfinite(array))[0])
            raise NotFiniteError(f"{where}: {_readable(name)} is not finite at index {index} "
                                 f"({float(array[index])})")
        if family == "design.lam" and (array < 0).any():
            raise SparseLQGError(f"{where}: {_readable(name)} has a negative λ")
    r_th = arrays.get("design.r_th")
    if r_th is not None and not (np.isnan(r_th) or 0 < r_th <= 1):
        raise SparseLQGError(f"{where}: design.r_th must be in (0, 1], got {float(r_th)}")


def _readable(name: str) -> str:
    """``design.K.1`` as ``design.K[1] (agent 1)``."""
    stem, _, last = name.rpartition(".")
    return f"{stem}[{last}] (agent {last})" if last.isdigit() else name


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
    return cls(**values)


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
    from .design.result import EstimatorDesign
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


# EstimatorDesign.save writes with it (the result types import no file format)
register_writer(save)
