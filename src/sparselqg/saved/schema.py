"""The layout of a saved file (:mod:`sparselqg.saved`): every field a design and a
strategy may hold, with its kinds, dtype and shape (:data:`FIELDS`), the header's
other keys, and the checksum, as docs/file_format.md specifies them.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, NamedTuple

import numpy as np

__all__ = ["FORMAT", "FORMAT_VERSION", "FIELDS", "MAX_HEADER_BYTES", "DEFLATE_RATIO", "Field",
           "checksum"]

#: What the header's ``format`` says.
FORMAT = "sparselqg"
#: Bumped whenever a change of the layout would make old readers misread a file.
FORMAT_VERSION = 1
#: The archive member that holds the header.
HEADER_MEMBER = "header"
#: The largest header read (a formation design's is 3 kB; the sensor names add little).
MAX_HEADER_BYTES = 1 << 20
#: The most that zlib's deflate expands (its format's limit), plus a margin.
DEFLATE_RATIO = 1032
#: The dtypes of the arrays: real float64, and bool where declared.
F8, BOOL = np.dtype(float), np.dtype(bool)


class Field(NamedTuple):
    """What one field of a saved object may be: its kinds in the header (``"array"``,
    ``"list"`` one array per agent, ``"float"``, ``"tuple"`` of ints, ``"json"`` a
    value of ``value_type``, ``"none"``), and for arrays the dtype and the shape in
    the sizes' names (``"T+1"``; ``"p"``, ``"P"`` the agent's rows and sensors)."""

    kinds: tuple[str, ...]
    dtype: np.dtype | None = None
    shape: tuple[str, ...] = ()
    value_type: type | tuple[type, ...] | None = None


def _arrays(kind: str, shape: tuple[str, ...], dtype: np.dtype = F8, optional: bool = False
            ) -> Field:
    """The field of an array (``"array"``) or of one per agent (``"list"``)."""
    return Field((kind, "none") if optional else (kind,), dtype, shape)


def _value(kinds: tuple[str, ...], value_type: type | None = None) -> Field:
    """The field of a value kept in the header."""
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
        "used": _arrays("list", ("T+1", "P"), BOOL),
        "lam": _arrays("list", ("T+1", "P")),
        "bound": _arrays("array", ("N", "T+1")),
        "guaranteed": _arrays("array", ("N", "T+1"), BOOL),
        "Sigma_stacked_prior": _arrays("array", ("T+1", "nN", "nN"), optional=True),
        "Sigma_stacked_post": _arrays("array", ("T+1", "nN", "nN"), optional=True),
        "r_th": Field(("float",), F8, ()),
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
        "certificate": Field(("float", "none"), F8, ()),
        "state_dims": _value(("tuple",)),
        "control_dims": _value(("tuple",)),
        "game_fingerprint": _value(("json", "none"), str),
    },
}
#: The class each kind of content is restored as.
CLASSES = {"design": "EstimatorDesign", "strategy": "NashStrategy"}
#: The arrays whose values must be finite (a NaN gain gives NaN estimates).
FINITE = ("design.K", "design.K_star", "design.Sigma_prior", "design.Sigma_post",
           "strategy.Gamma", "strategy.alpha", "strategy.P", "strategy.p", "strategy.kappa",
           "model.A", "model.B", "model.drift", "model.C")
#: The header's keys.
TOP_KEYS = {"format", "format_version", "sparselqg", "contents", "model", "game", "observations",
        "checksum"}
#: The robot model's keys that come from the game.
GAME_MODEL = ("horizon", "n_states", "control_dims", "drift")
#: The recorded identity of the game and the observations: key -> type.
IDENTITY: dict[str, dict[str, Any]] = {
    "game": {"fingerprint": str, "n_states": int, "n_players": int, "horizon": int},
    "observations": {"fingerprint": str, "n_agents": int, "horizon": (int, None)}}


def checksum(header: dict, arrays: dict) -> str:
    """The file's SHA-256 as docs/file_format.md defines it: the header (without
    its checksum) in canonical JSON, which is what ``json.dumps(sort_keys=True)``
    writes of a header holding no float (ASCII, ``", "`` and ``": "``), then each
    array's name, dtype string, shape written as Python writes a tuple, and bytes."""
    digest = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}{array.dtype.str}{array.shape}".encode())
        digest.update(array.reshape(-1).view(np.uint8).data)       # no copy
    return digest.hexdigest()
