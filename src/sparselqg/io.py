"""Writing results safely: every file atomically, every results folder as a whole.

A run writes into a staging folder beside its destination and moves it into
place only when everything is written, so an interrupted run leaves the
previous results intact, and a folder that holds results is replaced only when
the user says ``--force``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from .errors import ScenarioError

__all__ = ["atomic_write_text", "atomic_write_bytes", "write_json", "results_folder",
           "json_dumps"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())          # mkstemp's 0600 is for secrets, not results
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_dumps(obj) -> str:
    """Deterministic JSON: fixed key order as given, two-space indent, newline."""
    return json.dumps(obj, indent=2, allow_nan=True) + "\n"


def write_json(path, obj) -> Path:
    return atomic_write_text(path, json_dumps(obj))


def holds_results(folder: Path) -> bool:
    return folder.exists() and (not folder.is_dir() or any(folder.iterdir()))


@contextlib.contextmanager
def results_folder(out: str | os.PathLike, force: bool):
    """Yield a staging folder; on success it replaces ``out`` as a whole.

    Raises :class:`~sparselqg.errors.ScenarioError` before any work when ``out``
    already holds results and ``force`` is false.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out} exists and is not a folder")
    if holds_results(out) and not force:
        raise ScenarioError(f"--out {out} already holds results: pass --force to replace them")
    missing = []                      # parents made here, removed again if the run fails
    parent = out.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    os.chmod(staging, 0o777 & ~_umask())          # mkdtemp's 0700, as for a plain folder
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in missing:        # deepest first; stop at one that is not empty
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    old = None
    try:
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
        os.replace(staging, out)
    except BaseException:
        # the swap itself failed or was interrupted: put the previous results back
        if old is not None and old.exists() and not out.exists():
            os.replace(old, out)
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
