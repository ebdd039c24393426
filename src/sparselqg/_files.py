"""Files written whole or not at all, and input files read only when they are regular
files (support layer: the standard library and the exception family only)."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import SparseLQGError

__all__ = ["atomic_write_bytes", "current_umask", "open_regular", "read_regular_file"]


def current_umask() -> int:
    """The process's file mode creation mask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it, flushed to
    disk, and a rename: a reader sees the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~current_umask())    # mkstemp's 0600 is for secrets, not results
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


def _file_kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _refuse_unless_regular(mode: int, path: str | os.PathLike[str], what: str, prefix: str,
                           error: type[Exception]) -> None:
    if stat.S_ISDIR(mode):
        raise error(f"{prefix}{path} is a folder, not {what}")
    if not stat.S_ISREG(mode):
        raise error(f"{prefix}{path} is {_file_kind(mode)}, not {what}: only "
                    "regular files are read")


@contextlib.contextmanager
def open_regular(path: str | os.PathLike[str], what: str, prefix: str = "",
                 error: type[Exception] = SparseLQGError) -> Iterator[BinaryIO]:
    """``path`` opened for reading in binary, as a file object, if it is a regular
    file; else ``error`` (``prefix`` + the reason) naming it.

    Anything else is refused before it is opened (a named pipe would wait for a
    writer forever, opening a device can act on it), and checked again once
    opened without blocking, in case it was replaced in between. Every input file
    of sparselqg (scenario files and the arrays they name, saved designs) is
    opened here.
    """
    try:
        _refuse_unless_regular(os.stat(path).st_mode, path, what, prefix, error)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except (FileNotFoundError, NotADirectoryError):
        raise error(f"{prefix}no such file: {path}") from None
    except PermissionError:
        raise error(f"{prefix}cannot read {path}: permission denied") from None
    except OSError as exc:
        raise error(f"{prefix}cannot read {path}: {exc.strerror or exc}") from None
    try:
        _refuse_unless_regular(os.fstat(fd).st_mode, path, what, prefix, error)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            yield fh
    finally:
        os.close(fd)


def read_regular_file(path: str | os.PathLike, what: str, prefix: str = "",
                      error: type = SparseLQGError) -> bytes:
    """The bytes of ``path``, a regular file (:func:`open_regular`); a read that
    fails (e.g. EIO) is ``error`` too."""
    with open_regular(path, what, prefix, error) as fh:
        try:
            return fh.read()
        except OSError as exc:
            raise error(f"{prefix}cannot read {path}: {exc.strerror or exc}") from None
