"""Reading a saved file that nobody vouches for (:mod:`sparselqg.saved`): every
check, in the order of the package's docstring, before anything is allocated
beyond what the checked header declares; each refusal names the file and the
field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from collections.abc import Container, Iterable
from typing import Any, Literal, NamedTuple

import numpy as np

from .._checks import physical_memory
from .._files import open_regular
from .._version import __version__
from ..design.result import MADE_FOR, EstimatorDesign
from ..errors import DimensionError, NotFiniteError, SparseLQGError
from ..nash import NashStrategy
from .schema import (
    CLASSES,
    DEFLATE_RATIO,
    F8,
    FIELDS,
    FINITE,
    FORMAT,
    FORMAT_VERSION,
    GAME_MODEL,
    HEADER_MEMBER,
    IDENTITY,
    MAX_HEADER_BYTES,
    TOP_KEYS,
    Field,
    checksum,
)

__all__ = ["read_checked"]

#: A type a header value must have (None: null), or a choice of them.
ValueType = type | None | tuple[type | None, ...]


def read_checked(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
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
    if stored != checksum(header, arrays):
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
    if HEADER_MEMBER not in members:
        raise SparseLQGError(f"{where} is not a sparselqg file (no header)")
    return members


class _Layout(NamedTuple):
    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    offset: int


def _npy_layout(where: str, archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> _Layout:
    """An array's ``.npy`` header (shape, order, dtype), read without its data."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, fortran_order, dtype = read(member)
        return _Layout(tuple(shape), bool(fortran_order), dtype, member.tell())


def _read_header(where: str, archive: zipfile.ZipFile, members: dict[str, zipfile.ZipInfo]
                 ) -> dict:
    """The header, parsed as JSON, of this format and version."""
    info = members[HEADER_MEMBER]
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


def _is_type(value: object, value_type: ValueType) -> bool:
    """Whether ``value`` is of ``value_type`` (None: null; a bool is no int)."""
    types = value_type if isinstance(value_type, tuple) else (value_type,)
    return any(value is None if t is None else
               (isinstance(value, t) and not (t is int and isinstance(value, bool)))
               for t in types)


def _mapping(where: str, key: str, value: Any, required: Iterable[str] = (),
             allowed: Container[str] | None = None) -> dict:
    """``value``, a mapping holding every ``required`` key and only ``allowed`` ones."""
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
    """The header against the schema (:data:`~sparselqg.saved.schema.FIELDS`);
    returns the arrays it declares, by name, with their
    :class:`~sparselqg.saved.schema.Field` and agent (None: not per agent).
    A list is no longer than the archive has members (a length of 2**70 would
    otherwise be a dict of that many names)."""
    _mapping(where, "", header, ("contents", "checksum"), TOP_KEYS)
    if not isinstance(header["checksum"], str):
        raise _bad(where, "checksum", "must be a string")
    if "sparselqg" in header and not isinstance(header["sparselqg"], str):
        raise _bad(where, "sparselqg", "must be a version string")
    contents = _mapping(where, "contents", header["contents"], (), FIELDS)
    if not contents:
        raise _bad(where, "contents", "is empty: the file holds neither a design nor a "
                   "strategy")
    expected: dict[str, tuple[Field, int | None]] = {}
    for kind, description in contents.items():
        key = f"contents.{kind}"
        _mapping(where, key, description, ("class", "fields"), ("class", "fields"))
        if description["class"] != CLASSES[kind]:
            raise _bad(where, f"{key}.class", f"must be {CLASSES[kind]!r}, got "
                       f"{description['class']!r}")
        spec = FIELDS[kind]
        fields = _mapping(where, f"{key}.fields", description["fields"], _required(kind), spec)
        for name, field in fields.items():
            expected.update(_check_field(where, f"{key}.fields.{name}", f"{kind}.{name}",
                                         field, spec[name], n_members))
    for kind in ("game", "observations"):
        if header.get(kind) is not None:
            identity = _mapping(where, kind, header[kind], IDENTITY[kind], IDENTITY[kind])
            for name, value_type in IDENTITY[kind].items():
                _check_value(where, f"{kind}.{name}", identity[name], value_type)
    expected.update(_check_model(where, header.get("model") or {}))
    return expected


def _required(kind: str) -> list[str]:
    """The fields of the class that have no default (a file must give them)."""
    if kind == "design":
        return [f.name for f in dataclasses.fields(EstimatorDesign)
                if f.default is dataclasses.MISSING]
    return [name for name in NashStrategy._fields if name not in NashStrategy._field_defaults]


def _check_value(where: str, key: str, value: object, value_type: ValueType) -> None:
    """``value`` of ``value_type``, and not negative where it is a number."""
    if not _is_type(value, value_type):
        names = " or ".join("null" if t is None else t.__name__ for t in
                            (value_type if isinstance(value_type, tuple) else (value_type,)))
        raise _bad(where, key, f"must be {names}, got {value!r:.60}")
    if isinstance(value, int) and value < 0:
        raise _bad(where, key, f"must not be negative, got {value}")


def _check_field(where: str, key: str, array_name: str, description: Any, field: Field,
                 n_members: int) -> dict:
    """One field's description against its :class:`~sparselqg.saved.schema.Field`;
    returns the arrays it declares (see :func:`_check_header`)."""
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
            _mapping(where, f"{key}.value", value, (), MADE_FOR)
            for name, fingerprint in value.items():
                _check_value(where, f"{key}.value.{name}", fingerprint, str)
    return {}


def _check_model(where: str, model: Any) -> dict:
    """The robot's model (what :func:`~sparselqg.saved.save` records of the game and
    the observations): its values and the arrays it declares."""
    model = _mapping(where, "model", model, (), (*GAME_MODEL, "groups", "names"))
    expected: dict[str, tuple[Field, int | None]] = {}
    game_part = [k for k in GAME_MODEL if k in model]
    if game_part:
        missing = [k for k in GAME_MODEL if k not in model]
        if missing:
            raise _bad(where, f"model.{missing[0]}", "is missing")
        for name in ("horizon", "n_states"):
            _check_value(where, f"model.{name}", model[name], int)
        _check_value(where, "model.drift", model["drift"], bool)
        _int_list(where, "model.control_dims", model["control_dims"])
        expected["model.A"] = (Field(("array",), F8, ("T", "n", "n")), None)
        expected["model.B"] = (Field(("array",), F8, ("T", "n", "m")), None)
        if model["drift"]:
            expected["model.drift"] = (Field(("array",), F8, ("T", "n")), None)
    if "names" in model and "groups" not in model:
        raise _bad(where, "model.groups", "is missing (the sensor names need it)")
    if "groups" in model:
        groups = model["groups"]
        if not isinstance(groups, list) or not groups:
            raise _bad(where, "model.groups", f"must be a list of each agent's sensor sizes, "
                       f"got {groups!r:.60}")
        for i, agent_groups in enumerate(groups):
            _int_list(where, f"model.groups[{i}]", agent_groups, positive=True)
            expected[f"model.C.{i}"] = (Field(("array",), F8, ("T+1", "p", "n")), i)
        names = model.get("names")
        if names is not None and not (
                isinstance(names, list) and len(names) == len(groups)
                and all(isinstance(agent, list) and len(agent) == len(g)
                        and all(isinstance(name, str) for name in agent)
                        for agent, g in zip(names, groups, strict=True))):
            raise _bad(where, "model.names", "must be a list of each agent's sensor names, "
                       "one string per sensor of model.groups")
    return expected


def _int_list(where: str, key: str, value: object, positive: bool = False) -> None:
    """``value``, a non-empty list of non-negative (or positive) integers."""
    if not isinstance(value, list) or not value or not all(
            _is_type(v, int) and v >= (1 if positive else 0) for v in value):
        what = "positive" if positive else "non-negative"
        raise _bad(where, key, f"must be a non-empty list of {what} integers, got "
                   f"{value!r:.60}")


class _Sizes:
    """The sizes a file's parts declare (N, T, n, m, each agent's p and P), each
    with the field that first declared it, so that a disagreement names both."""

    def __init__(self, where: str) -> None:
        self.where = where
        self.values: dict[str, int] = {}
        self.sources: dict[str, str] = {}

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
        identity = header.get(kind) or {}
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


def _check_members(where: str, archive: zipfile.ZipFile, members: dict[str, zipfile.ZipInfo],
                   expected: dict, sizes: _Sizes) -> dict[str, _Layout]:
    """Every declared array present, of its dtype, its shape consistent with the
    sizes, its stored size what that shape takes; nothing else in the archive."""
    for name in members:
        if name != HEADER_MEMBER and name not in expected:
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
                                 f"{'real float64' if field.dtype == F8 else field.dtype}")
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


def _read_arrays(where: str, archive: zipfile.ZipFile, members: dict[str, zipfile.ZipInfo],
                 layouts: dict[str, _Layout]) -> dict[str, np.ndarray]:
    """The checked arrays, each read into an array of its checked shape."""
    arrays = {}
    try:
        for name, layout in layouts.items():
            with archive.open(members[name]) as member:
                member.seek(layout.offset)
                data = member.read(math.prod(layout.shape) * layout.dtype.itemsize)
            order: Literal["C", "F"] = "F" if layout.fortran_order else "C"  # read-only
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
        if family in FINITE and not np.isfinite(array).all():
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
