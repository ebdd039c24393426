"""JAX's persistent compilation cache, in the user's cache folder by default.

A game's kernels take a minute or more to compile in a fresh process (the
intersection's: 72-118 s on a loaded 2-core machine) and seconds when JAX finds
them in its persistent cache, so the first nonlinear game turns the cache on, in
``$SPARSELQG_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/sparselqg/jax`` (``~/.cache``
without XDG_CACHE_HOME); ``SPARSELQG_JAX_CACHE=0`` leaves it off. A cache folder the
user chose for JAX (``jax_compilation_cache_dir``, or JAX_COMPILATION_CACHE_DIR) is
left as it is. The setting is JAX's, for the whole process (docs/nonlinear.md).
"""

from __future__ import annotations

import os
from pathlib import Path

from ._jax import require_jax

__all__ = ["enable_compilation_cache", "cache_folder"]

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
