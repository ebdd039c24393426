"""JAX's persistent compilation cache, in the user's cache folder by default.

A game's kernels take a minute or more to compile in a fresh process (the
intersection's: 72-118 s on a loaded 2-core machine) and seconds when JAX finds
them in its persistent cache, so the first nonlinear game turns the cache on, in
``$SPARSELQG_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/sparselqg/jax`` (``~/.cache``
without XDG_CACHE_HOME); ``SPARSELQG_JAX_CACHE=0`` leaves it off. A cache folder the
user chose for JAX (``jax_compilation_cache_dir``, or JAX_COMPILATION_CACHE_DIR) is
left as it is. The setting is JAX's, for the whole process (docs/nonlinear.md).

JAX's cache saves compiling, not tracing, and tracing and lowering a game's iteration
is most of a later process's first call: :func:`saved_program` keeps that program,
exported, in the same folder, keyed by what the game's functions compute
(:func:`function_fingerprint`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ._jax import require_jax

__all__ = ["enable_compilation_cache", "cache_folder", "function_fingerprint", "saved_program"]

#: Set to "0" to leave JAX's persistent compilation cache off.
OPT_OUT = "SPARSELQG_JAX_CACHE"
#: The folder of the cache, where not the default.
FOLDER = "SPARSELQG_JAX_CACHE_DIR"


def cache_folder() -> Path | None:
    """Where the cache goes (None: opted out)."""
    if os.environ.get(OPT_OUT, "1").strip() in ("0", "false", "no", "off"):
        return None
    if os.environ.get(FOLDER):
        return Path(os.environ[FOLDER]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "sparselqg" / "jax"


def enable_compilation_cache() -> None:
    """Point JAX's persistent compilation cache at :func:`cache_folder` (once; never
    over a folder the user chose; every program cached, the small ones too: a game
    has a dozen, each compiled in well under JAX's default threshold of 1 s)."""
    jax, _ = require_jax()
    folder = cache_folder()
    if folder is None or jax.config.jax_compilation_cache_dir is not None:
        return
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


#: Parameters that print as a name, not as what they compute.
FUNCTIONS = (types.FunctionType, types.MethodType, types.BuiltinFunctionType, functools.partial)

#: The package's sources whose code builds a game's compiled programs: a change to any
#: of them is a new program, so their bytes are part of every saved program's key.
_BUILDERS = ("nonlinear/game.py", "nonlinear/nash_jax.py", "nonlinear/_compile_cache.py",
             "nash.py")


def function_fingerprint(function: Callable[..., Any], *shapes: Any) -> bytes | None:
    """A digest of ``function``'s program at the abstract arguments ``shapes``
    (``jax.ShapeDtypeStruct``): its jaxpr as JAX prints it and the bytes of every
    constant it captured. None where a piece of it does not print in full (a custom
    derivative rule, a callback: JAX prints such a function by name only), so that two
    functions with one digest are one program."""
    jax, _ = require_jax()
    try:
        closed = jax.make_jaxpr(function)(*shapes)
    except Exception:  # noqa: BLE001 - a user function may raise anything: named later
        return None
    digest = hashlib.sha256()
    return digest.digest() if _digest_closed(closed, digest) else None


def _digest_closed(closed: Any, digest: Any) -> bool:
    digest.update(str(closed.jaxpr).encode())
    for constant in closed.consts:
        array = np.asarray(constant)
        digest.update(f"{array.dtype}{array.shape}".encode())
        digest.update(array.tobytes())
    return _prints_in_full(closed.jaxpr, digest)


def _prints_in_full(jaxpr: Any, digest: Any) -> bool:
    """Whether every equation prints in full: no custom derivative rule or callback
    (their functions print by name only), no function-valued parameter; nested
    programs digested with their constants."""
    from jax.extend.core import ClosedJaxpr, Jaxpr
    for equation in jaxpr.eqns:
        name = equation.primitive.name
        if "custom" in name or "callback" in name:
            return False
        for value in equation.params.values():
            for item in value if isinstance(value, tuple | list) else (value,):
                if isinstance(item, ClosedJaxpr):
                    if not _digest_closed(item, digest):
                        return False
                elif isinstance(item, Jaxpr):
                    if not _prints_in_full(item, digest):
                        return False
                elif isinstance(item, FUNCTIONS) or type(item).__name__ == "WrappedFun":
                    return False
    return True


def _program_key(name: str, fingerprint: bytes, arguments: tuple) -> str:
    jax, _ = require_jax()
    import jaxlib
    digest = hashlib.sha256(fingerprint)
    here = Path(__file__).parent.parent         # the package
    for source in _BUILDERS:
        digest.update((here / source).read_bytes())
    avals = [(np.shape(a), str(np.result_type(a))) for a in jax.tree_util.tree_leaves(arguments)]
    digest.update(repr((name, jax.__version__, jaxlib.__version__, jax.default_backend(),
                        avals)).encode())
    return digest.hexdigest()[:32]


def saved_program(name: str, jitted: Any,
                  fingerprint: Callable[[], bytes | None],
                  output_types: tuple[type, ...] = ()) -> Callable[..., Any]:
    """``jitted`` as a program traced once per machine rather than once per process:
    on its first call, the program JAX exported (``jax.export``) for the same
    ``fingerprint`` (the game's functions, :func:`function_fingerprint`), the same
    arguments' shapes and the same package and JAX, read from :func:`cache_folder`,
    else exported and saved there; then called through it (the first process and
    every later one run the same program). Tracing and lowering a game's iteration
    are most of a fresh process's first solve once JAX's compilation cache is warm.
    ``output_types`` are the NamedTuples in its output (registered with JAX's
    serialisation by their qualified names). Opted out, without a fingerprint, or
    where JAX cannot serialise (its ``flatbuffers`` missing), ``jitted`` itself."""
    call: Callable[..., Any] | None = None

    def first_call(*given: Any) -> Any:
        nonlocal call
        # scalars as NumPy arrays: one program for Python's weakly typed numbers and
        # NumPy's, which an exported program would tell apart
        arguments = tuple(np.asarray(a) if isinstance(a, bool | int | float | np.generic)
                          else a for a in given)
        if call is None:
            call = _exported_or_jitted(name, jitted, fingerprint, arguments, output_types)
        return call(*arguments)
    return first_call


#: The NamedTuples registered with JAX's serialisation (once a process: twice raises).
_REGISTERED: set[type] = set()


def _exported_or_jitted(name: str, jitted: Any,
                        fingerprint: Callable[[], bytes | None], arguments: tuple,
                        output_types: tuple[type, ...]) -> Callable[..., Any]:
    folder = cache_folder()
    if folder is None or importlib.util.find_spec("flatbuffers") is None:
        return jitted
    key = fingerprint()
    if key is None:
        return jitted
    jax, _ = require_jax()
    from jax import export
    for kind in set(output_types) - _REGISTERED:
        export.register_namedtuple_serialization(
            kind, serialized_name=f"{kind.__module__}.{kind.__qualname__}")
        _REGISTERED.add(kind)
    path = folder / "programs" / f"{name}-{_program_key(name, key, arguments)}.jaxexport"
    try:
        return jax.jit(export.deserialize(bytearray(path.read_bytes())).call)
    except Exception:  # noqa: BLE001 - absent, or written by another JAX: export anew
        pass
    exported = export.export(jitted)(*arguments)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_bytes(exported.serialize())
        os.replace(partial, path)       # whole or not at all, for a concurrent reader
    except OSError:
        pass                            # a read-only cache: this process still runs it
    return jax.jit(exported.call)
