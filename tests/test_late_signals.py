"""A stopping signal the moment a command's answer is decided, deterministically:
just before, the command stops with one line and 128 + the signal's number; just
after, it changes nothing (the answer stays the one line, the exit status its
own). Timed delays (tests/test_folders.py) cover the moments while the package
loads; here the signal is sent from inside the command, at the answer."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

#: Runs ``sparselqg run nofile.toml`` as the console script does, sending itself
#: SIGNAL once, just before or just after the command's answer is decided.
COMMAND = """
import os, signal, sys, _sparselqg_entry
_sparselqg_entry.install_handlers()
import sparselqg.cli as cli
real, sent = cli.answer_given, []
def answer_given():
    if "{when}" == "after":
        real()
    if not sent:
        sent.append(True)
        os.kill(os.getpid(), signal.{signal})
    real()
cli.answer_given = answer_given
sys.argv[1:] = ["run", "nofile.toml"]
sys.exit(_sparselqg_entry.main())
"""

STOPPED = {"SIGINT": "interrupted", "SIGTERM": "stopped by SIGTERM",
           "SIGHUP": "stopped by SIGHUP"}


@pytest.mark.parametrize("when", ["before", "after"])
@pytest.mark.parametrize("name", sorted(STOPPED))
def test_a_signal_at_the_answer_is_one_line(tmp_path, name, when):
    proc = subprocess.run([sys.executable, "-c", COMMAND.format(when=when, signal=name)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    if when == "before":
        expected = (128 + getattr(signal, name),
                    f"sparselqg: {STOPPED[name]}; earlier results are untouched\n")
    else:
        expected = (2, "sparselqg: error: no such file: nofile.toml\n")
    assert (proc.returncode, proc.stderr) == expected
    assert proc.stdout == ""
