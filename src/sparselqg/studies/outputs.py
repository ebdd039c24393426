"""Writing results safely: every file atomically, every results folder as a whole.

A run writes into a staging folder beside its destination and moves it into
place only when everything is written, so an interrupted run leaves the
previous results intact. A results folder carries a marker file
(:data:`MARKER`) holding the manifest of what sparselqg wrote in it (every file's
size and SHA-256, every folder, and the folders of self-checked records), and
only a folder with that marker is ever replaced, only when the user says
``--force``, and only when nothing in its whole tree is missing from the
manifest or changed since: a folder of the user's own files, a file the user
added anywhere in it, or one that holds an input of the run, is refused. One
process at a time writes into a destination (a lock file beside it), and
whatever an earlier process killed mid-run left beside the destination (staging
folders, a folder set aside) is cleared by the next run into it. Everything kept
beside a destination carries sparselqg's token (the lock file its first line, a
folder its :data:`SIDE_TOKEN` file): a file or folder of such a name without it
is the user's and is never touched.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import os
import re
import secrets
import shutil
import stat
import tempfile
from collections.abc import Callable, Container, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, NoReturn

from .._files import atomic_write_bytes, current_umask
from .._signals import raise_a_swallowed_signal
from .._version import __version__
from ..errors import ScenarioError

# POSIX: flock, released by the kernel with the process; Windows: msvcrt's
# byte-range lock instead (_lock_at_once)
try:
    import fcntl
except ImportError:
    fcntl = None  # type: ignore[assignment]  # Windows: _lock_at_once asks `is None`

#: Flags that not every platform has (Windows: neither), 0 where it lacks them: a
#: link or a named pipe there is refused by the checks after opening.
O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
O_NONBLOCK = getattr(os, "O_NONBLOCK", 0)

__all__ = ["atomic_write_text", "atomic_write_bytes", "write_json", "json_dumps",
           "results_folder", "destination", "exclusive_destination", "staging_folder",
           "check_replaceable", "holds_results", "is_results_folder", "foreign_entries",
           "side_folder", "side_folders", "set_aside", "write_marker", "add_to_marker",
           "read_json", "write_checked_json", "read_checked_json", "MARKER", "SIDE_TOKEN"]

#: The file that marks a folder as sparselqg's results (JSON: package, version, command).
MARKER = ".sparselqg-results"

#: The file inside every folder that sparselqg keeps beside a destination (a
#: staging folder, results set aside) that says so (JSON: package, kind, the
#: destination's name, the writing process and its random token).
SIDE_TOKEN = ".sparselqg-side"

#: The kinds of folder kept beside a destination ``OUT``, named
#: ``.OUT.KIND-PID-XXXXXXXX``: a run's staging folder, the previous results set
#: aside while a swap moves the new ones in, and those a sweep's ``--force``
#: keeps until the new sweep completes.
SIDE_KINDS = ("staging", "old", "replaced")

#: Inside a side folder, the folder it carries (the staging or set-aside results).
SIDE_CONTENT = "folder"

#: The first line of a lock file (then the holder's PID and token).
LOCK_TOKEN = "sparselqg lock"

#: The most bytes that the names kept beside a destination add to its name
#: (``.OUT.replaced-PID-XXXXXXXX``, a PID of at most 7 digits).
_SIDE_NAME_EXTRA = len("..replaced-1234567-") + 8

#: The largest JSON file sparselqg reads back from a folder it wrote (a task's
#: record, a marker): anything larger is not one.
JSON_READ_LIMIT = 16 * 2**20

#: A file or folder named by the user (``--out``) or by the code.
PathArg = str | os.PathLike[str]


def atomic_write_text(path: PathArg, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_csv(path: PathArg, columns: list[str], rows: Iterable[Mapping[str, Any]],
                     cell: Callable[[Any], object]) -> Path:
    """A CSV table (a header of ``columns``, then one line per row, a dict; a
    missing key an empty cell), each value written by ``cell``, atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([cell(row.get(column, "")) for column in columns])
    return atomic_write_text(path, buffer.getvalue())


def json_dumps(obj: object) -> str:
    """Strict, deterministic JSON: key order as given, two-space indent, newline.

    NaN and infinity are refused (``ValueError``): they are not JSON, and the
    callers refuse non-finite results before writing them, so one reaching
    here is a bug.
    """
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def write_json(path: PathArg, obj: object) -> Path:
    return atomic_write_text(path, json_dumps(obj))


def _refuse_constant(name: str) -> NoReturn:
    raise ValueError(f"{name} is not JSON")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [key for key, _ in pairs]
    for k, key in enumerate(keys):
        if key in keys[:k]:
            raise ValueError(f"the key {key!r} appears twice")
    return dict(pairs)


def read_json(path: Path, limit: int = JSON_READ_LIMIT) -> Any:
    """The strict JSON of the regular file ``path`` (no NaN, no infinity, no key
    twice, at most ``limit`` bytes). A link, a folder, a named pipe or a device
    is refused without blocking (OSError or ValueError, with the reason)."""
    fd = os.open(path, os.O_RDONLY | O_NOFOLLOW | O_NONBLOCK)
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ValueError("not a regular file")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"larger than {limit} bytes")
    return json.loads(data.decode("utf-8"), parse_constant=_refuse_constant,
                      object_pairs_hook=_unique_keys)


def _checksum(record: dict) -> str:
    """The SHA-256 of a record's canonical JSON, its ``checksum`` left out."""
    body = {key: value for key, value in record.items() if key != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()


def write_checked_json(path: PathArg, record: dict[str, Any]) -> dict[str, Any]:
    """Write ``record`` with its ``checksum`` (:func:`read_checked_json` checks it)
    atomically; return it as it reads back."""
    text = json_dumps({**record, "checksum": _checksum(record)})
    atomic_write_text(path, text)
    return json.loads(text)


def read_checked_json(path: Path) -> dict:
    """A record written by :func:`write_checked_json`, its checksum checked (strict
    JSON, :func:`read_json`). Raises ValueError or OSError with the reason."""
    record = read_json(path)
    if not isinstance(record, dict):
        raise ValueError("not a JSON object")
    if "checksum" not in record:
        raise ValueError("no checksum (written by an earlier version)")
    if record["checksum"] != _checksum(record):
        raise ValueError("its checksum does not match its contents (edited since written)")
    return record


# ----------------------------------------------------------------------------- the marker


def write_marker(folder: Path, command: str, records: Iterable[str] = (),
                 names: Iterable[str] | None = None) -> Path:
    """Mark ``folder`` as the results of ``sparselqg <command>``, with the manifest
    of everything it holds now (every file's size and SHA-256 and every folder),
    or of the files ``names`` only (relative paths); ``records`` names the
    folders (relative paths) whose files are records that check themselves
    (:func:`write_checked_json`), written after the marker.

    ``files`` lists the top-level names, as earlier versions' markers did; a
    ``--force`` accepts only what the manifest lists (:func:`foreign_entries`).
    """
    if names is None:
        files, folders = _inventory(folder, set(records))
    else:
        files = {name: _file_entry(folder / name) for name in names}
        folders = [str(Path(name).parent) for name in names if "/" in name]
    return _write_marker(folder, command, files, sorted({*folders, *records}), records)


def add_to_marker(folder: Path, names: Iterable[str]) -> Path:
    """Add the files ``names`` (relative paths), written since the marker was, to
    ``folder``'s manifest (the rest stays as it was recorded)."""
    marker = _marker(folder) or {}
    manifest = _manifest(marker) or {"files": {}, "folders": [], "records": []}
    files = dict(manifest["files"])        # a marker lost meanwhile keeps only these names
    for name in names:
        files[name] = _file_entry(folder / name)
    return _write_marker(folder, str(marker.get("command", "sweep")), files,
                         manifest["folders"], manifest["records"])


def _write_marker(folder: Path, command: str, files: dict[str, Any], folders: Iterable[str],
                  records: Iterable[str]) -> Path:
    top = {name.split("/")[0] for name in [*files, *folders]}
    return write_json(folder / MARKER, {
        "package": "sparselqg", "version": __version__, "command": command,
        "files": sorted(top), "manifest": {"files": dict(sorted(files.items())),
                                           "folders": sorted(folders),
                                           "records": sorted(records)}})


def _file_entry(path: Path) -> dict:
    with open(path, "rb") as fh:
        digest = hashlib.file_digest(fh, "sha256")
    return {"size": path.stat().st_size, "sha256": digest.hexdigest()}


def _inventory(folder: Path, records: set) -> tuple[dict, list]:
    """(relative path -> size and SHA-256, folders) of everything under ``folder``
    but the marker and the files of the ``records`` folders."""
    files, folders = {}, []
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if path.is_dir():
            folders.append(rel)
        elif rel != MARKER and path.parent.relative_to(folder).as_posix() not in records:
            files[rel] = _file_entry(path)
    return files, folders


def is_results_folder(folder: Path) -> bool:
    """Whether ``folder`` carries sparselqg's marker (a regular file naming the package)."""
    return _marker(folder) is not None


def _marker(folder: Path) -> dict | None:
    try:
        marker = read_json(folder / MARKER)
    except (OSError, ValueError):
        return None
    return marker if isinstance(marker, dict) and marker.get("package") == "sparselqg" \
        else None


def _manifest(marker: dict) -> dict | None:
    """The marker's manifest, None for a marker of an earlier version (or a broken one)."""
    manifest = marker.get("manifest")
    if not isinstance(manifest, dict):
        return None
    files, folders, records = (manifest.get(key) for key in ("files", "folders", "records"))
    if not (isinstance(files, dict) and isinstance(folders, list)
            and isinstance(records, list)
            and all(isinstance(entry, dict) for entry in files.values())):
        return None
    return manifest


def foreign_entries(folder: Path) -> list[str]:
    """What in results folder ``folder`` (anywhere in its tree) the manifest of its
    marker does not list, top-down in name order: a file or folder the user
    added, another run's results folder inside, a link, a listed file changed
    since (``"summary.json (changed since sparselqg wrote it)"``). The temporary
    file of a listed file's interrupted write is sparselqg's."""
    manifest = _manifest(_marker(folder) or {})
    if manifest is None:
        return []
    foreign = []
    for dirpath, dirnames, filenames in os.walk(folder):
        here = Path(dirpath)
        keep = []
        for name in sorted([*dirnames, *filenames]):
            rel = (here / name).relative_to(folder).as_posix()
            why = _not_ours(here / name, rel, manifest)
            if why is not None:
                foreign.append(rel + why)
            elif name in dirnames:
                keep.append(name)
        dirnames[:] = keep
    return foreign


def _not_ours(path: Path, rel: str, manifest: dict) -> str | None:
    """None when ``path`` is what the manifest lists, else how it differs ("" when
    it is not listed at all)."""
    mode = path.lstat().st_mode
    parent = rel.rpartition("/")[0]
    if stat.S_ISDIR(mode):
        return None if rel in manifest["folders"] else ""
    if not stat.S_ISREG(mode):
        return ""
    if rel == MARKER:
        return None
    if parent in manifest["records"]:
        return None if _is_record(path) or _interrupted_write(path.name) else ""
    entry = manifest["files"].get(rel)
    if entry is None:
        listed = {name.rpartition("/")[2] for name in manifest["files"]
                  if name.rpartition("/")[0] == parent}
        return None if _interrupted_write(path.name, listed) else ""
    if entry != _file_entry(path):
        return " (changed since sparselqg wrote it)"
    return None


def _is_record(path: Path) -> bool:
    try:
        read_checked_json(path)
    except (OSError, ValueError):
        return False
    return path.suffix == ".json"


def _interrupted_write(name: str, listed: Container[str] | None = None) -> bool:
    """Whether ``name`` is a temporary file of :func:`atomic_write_bytes` for a name
    in ``listed`` (``.NAME.XXXXXXXX.tmp``; for any ``NAME.json`` without ``listed``)."""
    match = re.fullmatch(r"\.(.+)\.[a-z0-9_]{8}\.tmp", name)
    return match is not None and (match[1] in listed if listed is not None
                                  else match[1].endswith(".json"))


def _refuse_foreign(real: Path, out: PathArg) -> None:
    marker = _marker(real)
    if marker is not None and _manifest(marker) is None:
        raise ScenarioError(f"--out {out} was written by an earlier sparselqg "
                            f"({marker.get('version', 'a version')} or before), whose {MARKER} "
                            "lists no manifest of the files it wrote, so --force cannot tell "
                            "them from yours: nothing was deleted; delete the folder yourself "
                            "or choose another --out")
    foreign = foreign_entries(real)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise ScenarioError(f"--out {out} holds files that sparselqg did not write there "
                            f"({foreign[0]}{more}): nothing was deleted; move them out or "
                            "choose another --out")


def holds_results(folder: Path) -> bool:
    """Whether ``folder`` exists and is not an empty folder."""
    return folder.exists() and (not folder.is_dir() or any(folder.iterdir()))


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_replaceable(real: Path, out: PathArg, inputs: Iterable[PathArg] = ()) -> None:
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


def destination(out: PathArg) -> Path:
    """The folder that ``--out out`` writes: a symbolic link's target, the path as
    an absolute one otherwise. Refuses what cannot be a folder, before any work."""
    try:
        return _destination(out)
    except OSError as exc:      # a part of the path too long, a loop of links, no access
        raise ScenarioError(f"--out {out}: {exc.strerror or exc}") from None


def _destination(out: PathArg) -> Path:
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


def _user_error(out: PathArg, folder: Path, exc: OSError) -> ScenarioError:
    return ScenarioError(f"--out {out}: cannot write in {folder} ({exc.strerror or exc})")


def _side_name(real: Path, kind: str) -> str:
    """The name of a file or folder that sparselqg keeps beside ``real``."""
    return f".{real.name}.{kind}"


def side_folder(real: Path, kind: str, out: PathArg) -> Path:
    """A new folder beside ``real``, ``.OUT.KIND-PID-XXXXXXXX`` (a kind of
    :data:`SIDE_KINDS`), holding its :data:`SIDE_TOKEN`; what it carries goes in
    its :data:`SIDE_CONTENT`."""
    try:
        side = Path(tempfile.mkdtemp(prefix=f"{_side_name(real, kind)}-{os.getpid()}-",
                                     dir=real.parent))
        write_json(side / SIDE_TOKEN, {"package": "sparselqg", "kind": kind, "out": real.name,
                                       "pid": os.getpid(), "token": secrets.token_hex(16)})
    except OSError as exc:
        raise _user_error(out, real.parent, exc) from None
    return side


def _side_kind(real: Path, entry: Path) -> str | None:
    """The kind of ``entry`` when it is a folder that sparselqg keeps beside ``real``:
    the name of one and, inside, the token that says so. None for anything else
    (a user's file or folder of such a name: never touched)."""
    kinds = "|".join(SIDE_KINDS)
    match = re.fullmatch(rf"\.{re.escape(real.name)}\.({kinds})-\d+-[a-z0-9_]{{8}}",
                         entry.name)
    if match is None or entry.is_symlink() or not entry.is_dir():
        return None
    try:
        token = read_json(entry / SIDE_TOKEN)
    except (OSError, ValueError):
        return None
    ours = (isinstance(token, dict) and token.get("package") == "sparselqg"
            and token.get("kind") == match[1] and token.get("out") == real.name)
    return match[1] if ours else None


def side_folders(real: Path, kind: str) -> list[Path]:
    """The folders of ``kind`` that sparselqg keeps beside ``real``, in name order."""
    return [entry for entry in sorted(real.parent.iterdir()) if _side_kind(real, entry) == kind]


def set_aside(real: Path, kind: str, out: PathArg) -> Path:
    """Move folder ``real`` into a new side folder of ``kind``; return that folder."""
    side = side_folder(real, kind, out)
    try:
        os.replace(real, side / SIDE_CONTENT)
    except BaseException:
        shutil.rmtree(side, ignore_errors=True)
        raise
    return side


def _clear_leftovers(real: Path) -> None:
    """Remove what runs into ``real`` killed mid-way left beside it (staging folders,
    results set aside by a swap that completed); results set aside by a swap that
    never completed go back in place when ``real`` is gone. What a sweep's
    ``--force`` keeps stays. Called with the destination's lock held, so no live
    writer owns any of it."""
    for entry in sorted(real.parent.iterdir()):
        kind = _side_kind(real, entry)
        if kind == "old" and not real.exists() and (entry / SIDE_CONTENT).is_dir():
            os.replace(entry / SIDE_CONTENT, real)
        if kind in ("staging", "old"):
            shutil.rmtree(entry, ignore_errors=True)


def _lock_text() -> bytes:
    return f"{LOCK_TOKEN}\n{os.getpid()} {secrets.token_hex(16)}\n".encode()


#: Where msvcrt locks its byte: past any lock text, which another process must still
#: read (to name the holder), and a range that msvcrt locks cannot be read by others.
MSVCRT_LOCK_OFFSET = 2**20


def _lock_at_once(fd: int) -> None:
    """Lock the open file ``fd`` exclusively, or raise BlockingIOError at once where
    another process holds it. The system releases it when ``fd`` is closed or its
    process dies (so a killed run's lock file blocks nobody)."""
    if fcntl is not None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return
    import msvcrt

    os.lseek(fd, MSVCRT_LOCK_OFFSET, os.SEEK_SET)
    try:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    except OSError as exc:
        raise BlockingIOError(errno.EAGAIN, "locked by another process") from exc


def _read_start(fd: int, size: int = 256) -> bytes:
    """The first ``size`` bytes of ``fd`` (os.pread where the platform has it)."""
    if hasattr(os, "pread"):
        return os.pread(fd, size, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, size)


def _write_start(fd: int, data: bytes) -> None:
    """``data`` as the whole content of ``fd``."""
    os.ftruncate(fd, 0)
    if hasattr(os, "pwrite"):
        os.pwrite(fd, data, 0)
        return
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, data)


def _lock_holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError, IndexError):
        pid = int(_read_start(fd).decode().split("\n")[1].split()[0])
        return f"another sparselqg process (PID {pid})"
    return "another sparselqg process"


def _not_a_lock(out: PathArg, path: Path) -> ScenarioError:
    what = ("a link" if path.is_symlink() else "a folder" if path.is_dir()
            else "a file" if path.is_file() else "a special file")
    return ScenarioError(f"--out {out}: {path} is {what} that sparselqg did not make (it is "
                         "not sparselqg's lock file): nothing was touched; move it away or "
                         "choose another --out")


def _new_lock(path: Path) -> int | None:
    """Make ``path`` whole, holding this process's lock text, and lock it; None when
    it exists already. (Written beside and linked into place, the file never shows
    without its text; where the file system has no hard links, it is made in
    place, locked at once.)"""
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}-", suffix=".tmp", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):            # mkstemp's 0o600, as a file the user made
            os.fchmod(fd, 0o666 & ~current_umask())
        _write_start(fd, _lock_text())
        _lock_at_once(fd)
        os.link(tmp, path)
    except FileExistsError:
        os.close(fd)
        return None
    except OSError as exc:
        os.close(fd)
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP):
            raise
        return _new_lock_in_place(path)
    except BaseException:
        os.close(fd)
        raise
    finally:
        os.unlink(tmp)
    return fd


def _new_lock_in_place(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | O_NOFOLLOW,
                     0o666 & ~current_umask())
    except FileExistsError:
        return None
    _lock_at_once(fd)
    _write_start(fd, _lock_text())
    return fd


def _existing_lock(path: Path, out: PathArg) -> int | None:
    """Lock the lock file ``path`` that a run left (the kernel released a killed
    holder's lock) and write this process's text in it; refuse when a live
    process holds it, or when ``path`` is not sparselqg's lock (untouched). None
    when it is gone."""
    try:
        fd = os.open(path, os.O_RDWR | O_NOFOLLOW | O_NONBLOCK)
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno in (errno.EISDIR, errno.ELOOP, errno.ENXIO):
            raise _not_a_lock(out, path) from None
        raise
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise _not_a_lock(out, path)
        try:
            _lock_at_once(fd)
        except BlockingIOError:
            raise ScenarioError(f"--out {out} is being written by {_lock_holder(fd)}: wait "
                                "for it to finish or choose another --out") from None
        if not _read_start(fd).startswith(f"{LOCK_TOKEN}\n".encode()):
            raise _not_a_lock(out, path)
        _write_start(fd, _lock_text())
    except BaseException:
        os.close(fd)
        raise
    return fd


@contextlib.contextmanager
def _lock(real: Path, out: PathArg) -> Iterator[None]:
    """Hold ``.OUT.lock`` beside ``real`` (an exclusive lock, :func:`_lock_at_once`;
    inside, the line :data:`LOCK_TOKEN`, the holder's PID and token) for the block;
    refuse when another process holds it. The system releases the lock of a killed process,
    so a stale lock file blocks nobody; a file or folder of that name that is not
    sparselqg's lock is refused and never touched."""
    path = real.parent / _side_name(real, "lock")
    while True:
        try:
            fd = _new_lock(path)
            if fd is None:
                fd = _existing_lock(path, out)
        except OSError as exc:
            raise _user_error(out, real.parent, exc) from None
        if fd is None:
            continue            # its holder removed it between our two looks
        with contextlib.suppress(FileNotFoundError):
            if os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:
                break
        os.close(fd)        # its holder removed the file after we opened it: take a new one
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            if os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:
                os.unlink(path)
        os.close(fd)


@contextlib.contextmanager
def exclusive_destination(out: PathArg) -> Iterator[Path]:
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
def staging_folder(real: Path, out: PathArg) -> Iterator[Path]:
    """A new folder to fill, inside a side folder beside ``real``
    (``.OUT.staging-PID-XXXXXXXX``), which is removed when the block ends: the
    block moves the folder into place, or fails and leaves nothing."""
    side = side_folder(real, "staging", out)
    try:
        staging = side / SIDE_CONTENT
        staging.mkdir()
        yield staging
    finally:
        shutil.rmtree(side, ignore_errors=True)


def _swap(staging: Path, real: Path, out: PathArg) -> None:
    """Move ``staging`` to ``real``; previous results are set aside meanwhile and put
    back if the move fails, or if files that sparselqg did not write appeared in
    them while this run worked (another run's results folder inside, say)."""
    old = None
    try:
        if real.exists():
            old = set_aside(real, "old", out)
            _refuse_foreign(old / SIDE_CONTENT, out)
        os.replace(staging, real)
    except BaseException:
        if old is not None and not real.exists():
            os.replace(old / SIDE_CONTENT, real)
        raise
    finally:
        if old is not None and real.exists():      # else the next run puts them back
            shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def results_folder(out: PathArg, force: bool, *, command: str,
                   inputs: Iterable[PathArg] = ()) -> Iterator[Path]:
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
        when another process writes it (or a ``.OUT.lock`` beside it is not
        sparselqg's), when it holds files but not sparselqg's results (even with
        ``force``: no marker, a marker without a manifest, an earlier version's,
        or anything in its tree that the manifest does not list or that changed
        since), holds an input, or holds results and ``force`` is false.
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
