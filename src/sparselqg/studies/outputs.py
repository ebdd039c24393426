"""Writing results safely: every file atomically, every results folder as a whole.

A run writes into a staging folder beside its destination and moves it into
place only when everything is written, so an interrupted run leaves the
previous results intact. A results folder carries a marker file
(:data:`MARKER`), and only a folder with that marker is ever replaced, and only
when the user says ``--force``: a folder of the user's own files, or one that
holds an input of the run, is refused. One process at a time writes into a
destination (a lock file beside it), and whatever an earlier process killed
mid-run left beside the destination (staging folders, a folder set aside) is
cleared by the next run into it.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from .._files import atomic_write_bytes, current_umask
from .._signals import raise_a_swallowed_signal
from .._version import __version__
from ..errors import ScenarioError

__all__ = ["atomic_write_text", "atomic_write_bytes", "write_json", "json_dumps",
           "results_folder", "destination", "exclusive_destination", "staging_folder",
           "check_replaceable", "holds_results", "is_results_folder", "foreign_entries",
           "write_marker", "MARKER"]

#: The file that marks a folder as sparselqg's results (JSON: package, version, command).
MARKER = ".sparselqg-results"

#: The most bytes that the names kept beside a destination add to its name
#: (``.OUT.staging-PID-XXXXXXXX``, a PID of at most 7 digits).
_SIDE_NAME_EXTRA = len("..staging-1234567-") + 8


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_csv(path: str | os.PathLike, columns: list[str], rows, cell) -> Path:
    """A CSV table (a header of ``columns``, then one line per row, a dict; a
    missing key an empty cell), each value written by ``cell``, atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([cell(row.get(column, "")) for column in columns])
    return atomic_write_text(path, buffer.getvalue())


def json_dumps(obj) -> str:
    """Strict, deterministic JSON: key order as given, two-space indent, newline.

    NaN and infinity are refused (``ValueError``): they are not JSON, and the
    callers refuse non-finite results before writing them, so one reaching
    here is a bug.
    """
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def write_json(path, obj) -> Path:
    return atomic_write_text(path, json_dumps(obj))


# ----------------------------------------------------------------------------- the marker


def write_marker(folder: Path, command: str, names=None) -> Path:
    """Mark ``folder`` as the results of ``sparselqg <command>``.

    The marker lists the names that sparselqg writes in the folder (``names``, by
    default what the folder holds now), so that a ``--force`` can tell the
    results from files a user added to the folder since.
    """
    if names is None:
        names = [entry.name for entry in folder.iterdir() if entry.name != MARKER]
    return write_json(folder / MARKER, {"package": "sparselqg", "version": __version__,
                                        "command": command, "files": sorted(names)})


def is_results_folder(folder: Path) -> bool:
    """Whether ``folder`` carries sparselqg's marker (a regular file naming the package)."""
    marker = folder / MARKER
    if marker.is_symlink() or not marker.is_file():
        return False
    try:
        return json.loads(marker.read_text(encoding="utf-8")).get("package") == "sparselqg"
    except (OSError, ValueError, AttributeError):
        return False


def foreign_entries(folder: Path) -> list[str]:
    """The names in results folder ``folder`` that its marker does not list (nor are
    the temporary files of a listed file's interrupted write): files the user added,
    or another run's results folder inside. A marker of an earlier version, which
    lists nothing, accepts everything."""
    try:
        listed = json.loads((folder / MARKER).read_text(encoding="utf-8")).get("files")
    except (OSError, ValueError, AttributeError):
        return []
    if not isinstance(listed, list):
        return []
    ours = {MARKER, *map(str, listed)}
    return sorted(entry.name for entry in folder.iterdir()
                  if entry.name not in ours and not _interrupted_write(entry.name, ours))


def _interrupted_write(name: str, ours: set) -> bool:
    """Whether ``name`` is a temporary file of :func:`atomic_write_bytes` for a name
    in ``ours`` (``.NAME.XXXXXXXX.tmp``)."""
    return any(re.fullmatch(rf"\.{re.escape(listed)}\.[a-z0-9_]{{8}}\.tmp", name)
               for listed in ours)


def _refuse_foreign(real: Path, out) -> None:
    foreign = foreign_entries(real)
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3
                                          else "")
        raise ScenarioError(f"--out {out} holds files that sparselqg did not write there "
                            f"({shown}): nothing was deleted; move them out or choose "
                            "another --out")


def holds_results(folder: Path) -> bool:
    """Whether ``folder`` exists and is not an empty folder."""
    return folder.exists() and (not folder.is_dir() or any(folder.iterdir()))


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_replaceable(real: Path, out, inputs=()) -> None:
    """Refuse to replace ``real`` (the folder ``--out out`` names) unless it is a
    sparselqg results folder that holds no input of the run and not the current
    folder. Nothing is deleted when this refuses."""
    for path in inputs:
        if _inside(Path(os.path.realpath(path)), real):
            raise ScenarioError(f"--out {out} holds an input of this run ({path}): nothing "
                                "was deleted; choose another --out")
    if _inside(Path.cwd().resolve(), real):
        raise ScenarioError(f"--out {out} is the current folder or holds it: nothing was "
                            "deleted; choose another --out")
    if holds_results(real) and not is_results_folder(real):
        raise ScenarioError(f"--out {out} is not empty and is not a sparselqg results folder "
                            f"(it has no {MARKER} file): nothing was deleted; choose another "
                            "--out")
    if holds_results(real):
        _refuse_foreign(real, out)


# ----------------------------------------------------------------------------- the destination


def destination(out) -> Path:
    """The folder that ``--out out`` writes: a symbolic link's target, the path as
    an absolute one otherwise. Refuses what cannot be a folder, before any work."""
    try:
        return _destination(out)
    except OSError as exc:      # a part of the path too long, a loop of links, no access
        raise ScenarioError(f"--out {out}: {exc.strerror or exc}") from None


def _destination(out) -> Path:
    path = Path(out)
    if path.is_symlink() and not path.exists():
        raise ScenarioError(f"--out {out} is a symbolic link to {os.readlink(path)}, which "
                            "does not exist")
    real = Path(os.path.realpath(path))
    if real.exists() and not real.is_dir():
        raise ScenarioError(f"--out {out} exists and is not a folder")
    if real.parent == real:
        raise ScenarioError(f"--out {out} is the root folder: choose a folder for the results")
    ancestor = real.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ScenarioError(f"--out {out}: {ancestor} is a file, not a folder")
    longest = os.pathconf(ancestor, "PC_NAME_MAX") - _SIDE_NAME_EXTRA
    if len(os.fsencode(real.name)) > longest:
        raise ScenarioError(f"--out {out}: the folder's name is too long "
                            f"({len(os.fsencode(real.name))} bytes, at most {longest})")
    return real


def _user_error(out, folder: Path, exc: OSError) -> ScenarioError:
    return ScenarioError(f"--out {out}: cannot write in {folder} ({exc.strerror or exc})")


def _side_name(real: Path, kind: str) -> str:
    """The name of a file or folder that sparselqg keeps beside ``real``."""
    return f".{real.name}.{kind}"


def _leftover(real: Path, name: str) -> str | None:
    """``"staging"`` or ``"old"`` when ``name`` is what a run into ``real`` leaves
    beside it while it runs (``.OUT.staging-PID-XXXXXXXX``, or ``.OUT.staging-XXXXXXXX``
    as earlier versions named it, and ``.OUT.old-PID``)."""
    match = re.fullmatch(rf"\.{re.escape(real.name)}\.(staging-(\d+-)?[a-z0-9_]{{8}}|old-\d+)",
                         name)
    return None if match is None else match.group(1).split("-")[0]


def _clear_leftovers(real: Path) -> None:
    """Remove what runs into ``real`` killed mid-way left beside it; a folder set
    aside by a swap that never completed goes back in place when ``real`` is gone.
    Called with the destination's lock held, so no live writer owns any of it."""
    for entry in sorted(real.parent.iterdir()):
        kind = _leftover(real, entry.name)
        if kind == "old" and not real.exists():
            os.replace(entry, real)
        elif kind is not None:
            shutil.rmtree(entry, ignore_errors=True)


def _lock_holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(os.pread(fd, 32, 0).decode().strip())
        return f"another sparselqg process (PID {pid})"
    return "another sparselqg process"


@contextlib.contextmanager
def _lock(real: Path, out):
    """Hold ``.OUT.lock`` beside ``real`` (an exclusive ``flock``, the holder's PID
    inside) for the block; refuse when another process holds it. The kernel
    releases the lock of a killed process, so a stale lock file blocks nobody."""
    path = real.parent / _side_name(real, "lock")
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~current_umask())
        except OSError as exc:
            raise _user_error(out, real.parent, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(fd)
            os.close(fd)
            raise ScenarioError(f"--out {out} is being written by {holder}: wait for it to "
                                "finish or choose another --out") from None
        with contextlib.suppress(FileNotFoundError):
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        os.close(fd)        # its holder removed the file after we opened it: take a new one
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


@contextlib.contextmanager
def exclusive_destination(out):
    """Yield the folder that ``--out out`` writes (see :func:`destination`) with its
    parents made, its lock held and earlier runs' leftovers cleared. When the block
    fails, the parents made here are removed again (those left empty)."""
    real = destination(out)
    missing = []                      # parents made here, deepest first
    parent = real.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    try:
        try:
            real.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise _user_error(out, parent, exc) from None
        with _lock(real, out):
            _clear_leftovers(real)
            yield real
    except BaseException:
        for folder in missing:        # stop at one that is not empty
            try:
                folder.rmdir()
            except OSError:
                break
        raise


@contextlib.contextmanager
def staging_folder(real: Path, out):
    """A new folder beside ``real`` (``.OUT.staging-PID-XXXXXXXX``), removed if the
    block fails; the block moves it into place."""
    try:
        staging = Path(tempfile.mkdtemp(prefix=f"{_side_name(real, 'staging')}-{os.getpid()}-",
                                        dir=real.parent))
    except OSError as exc:
        raise _user_error(out, real.parent, exc) from None
    try:
        os.chmod(staging, 0o777 & ~current_umask())      # mkdtemp's 0700, as for a plain folder
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _swap(staging: Path, real: Path, out) -> None:
    """Move ``staging`` to ``real``; previous results are set aside meanwhile and put
    back if the move fails, or if files that sparselqg did not write appeared in
    them while this run worked (another run's results folder inside, say)."""
    old = None
    try:
        if real.exists():
            old = real.parent / f"{_side_name(real, 'old')}-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(real, old)
            _refuse_foreign(old, out)
        os.replace(staging, real)
    except BaseException:
        if old is not None and old.exists() and not real.exists():
            os.replace(old, real)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def results_folder(out: str | os.PathLike, force: bool, *, command: str, inputs=()):
    """Yield a staging folder; on success it replaces ``out`` as a whole.

    Parameters
    ----------
    out : str or path-like
        The results folder; a symbolic link to a folder writes its target.
    force : bool
        Replace a folder that holds results.
    command : str
        The sparselqg command writing it, recorded in its :data:`MARKER`.
    inputs : iterable of path-like
        The files the run reads: a folder holding one is never replaced.

    Raises
    ------
    sparselqg.errors.ScenarioError
        Before any work, when ``out`` cannot be a folder or cannot be written,
        when another process writes it, when it holds files but not sparselqg's
        results (even with ``force``), holds an input, or holds results and
        ``force`` is false.
    """
    with exclusive_destination(out) as real:
        if real.exists():
            check_replaceable(real, out, inputs)
        if holds_results(real) and not force:
            raise ScenarioError(f"--out {out} already holds results: pass --force to replace "
                                "them")
        with staging_folder(real, out) as staging:
            yield staging
            write_marker(staging, command)
            raise_a_swallowed_signal()
            _swap(staging, real, out)
