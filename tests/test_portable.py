"""The command line on a platform without POSIX's parts (issue 32, item 3): no
``fcntl``, no ``signal.SIGHUP``, no signal masks, as on Windows. Simulated in a
subprocess: ``import fcntl`` fails, the signal module lacks them, and ``msvcrt``
is a stand-in whose byte-range lock is an flock (taken before fcntl is hidden)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

#: Hides what Windows lacks, then runs the test's code.
WINDOWS_LIKE = """
import errno, os, signal, sys, types
import fcntl as real_fcntl
sys.modules["fcntl"] = None                   # import fcntl: ImportError
for name in ("SIGHUP", "pthread_sigmask"):
    delattr(signal, name)
LOCKED_AT = []


def locking(fd, mode, nbytes):                # msvcrt.locking's contract
    LOCKED_AT.append((os.lseek(fd, 0, os.SEEK_CUR), mode, nbytes))
    try:
        real_fcntl.flock(fd, real_fcntl.LOCK_EX | real_fcntl.LOCK_NB)
    except BlockingIOError:
        raise PermissionError(errno.EACCES, "Permission denied") from None


# the standard library's modules that test for Windows by importing msvcrt, loaded first
import asyncio, multiprocessing.resource_tracker, subprocess, tempfile  # noqa: E401, F401
sys.modules["msvcrt"] = types.SimpleNamespace(locking=locking, LK_NBLCK=2)
"""


def run_windows_like(code: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WINDOWS_LIKE + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


def test_the_version_without_sighup_or_fcntl(tmp_path):
    out = run_windows_like("""
        sys.argv = ["sparselqg", "--version"]
        import _sparselqg_entry
        sys.exit(_sparselqg_entry.main())
        """, tmp_path)
    assert (out.returncode, out.stderr) == (0, ""), out.stderr
    assert out.stdout.startswith("sparselqg ")


def test_the_run_lock_without_fcntl(tmp_path):
    """The lock file keeps its token (first line, then PID and token), the lock sits
    on a byte past the text, and a second writer is refused naming the first."""
    out = run_windows_like("""
        import pytest
        from sparselqg.errors import ScenarioError
        from sparselqg.studies import outputs as sio
        assert sio.fcntl is None
        with sio.results_folder("out", False, command="run") as staging:
            (staging / "summary.json").write_text("{}\\n")
            first, holder = open(".out.lock").read().splitlines()
            assert (first, holder.split()[0]) == ("sparselqg lock", str(os.getpid()))
            with pytest.raises(ScenarioError, match=f"being written by another sparselqg "
                               f"process \\\\(PID {os.getpid()}\\\\)"):
                with sio.results_folder("out", True, command="run"):
                    pass
        assert sorted(os.listdir(".")) == ["out"]
        assert {at for at, _, _ in LOCKED_AT} == {sio.MSVCRT_LOCK_OFFSET}
        print("OK")
        """, tmp_path)
    assert out.returncode == 0 and out.stdout == "OK\n", out.stderr


def test_stopping_signals_without_sighup(tmp_path):
    out = run_windows_like("""
        from sparselqg import _signals
        assert _signals.STOPPING == (signal.SIGINT, signal.SIGTERM)
        with _signals.stop_on_signals(), _signals.interrupts_left_to_this_process():
            pass
        print("OK")
        """, tmp_path)
    assert out.returncode == 0 and out.stdout == "OK\n", out.stderr
