"""What ``--force`` may delete and what sits beside ``--out`` (issue 28, item 1):
a user's file anywhere in a results folder's tree, a result edited since it was
written, a results folder of an earlier version (a marker without a manifest),
and a ``.OUT.lock`` that is not sparselqg's. Every case is refused before any
work, with nothing deleted, moved or touched. The format is that of
``error_cases.py``."""

from __future__ import annotations

import json
from pathlib import Path

from error_cases import Case, CliCase, write
from error_cases_folders import FORMATION_FILE, SWEEP_FILE, both, open_folder, prepared
from sparselqg.errors import ScenarioError
from sparselqg.studies.outputs import MARKER, write_marker

FOREIGN = ("holds files that sparselqg did not write there ({}): nothing was deleted; move "
           "them out or choose another --out")
NOT_A_LOCK = ("{{tmp}}/.{out}.lock is {what} that sparselqg did not make (it is not "
              "sparselqg's lock file): nothing was touched; move it away or choose another "
              "--out")


def run_results(folder: str):
    """A run's results folder as sparselqg writes it: a summary and a design in
    ``designs/``, the marker's manifest listing both."""
    def setup(tmp: Path):
        (tmp / folder / "designs").mkdir(parents=True)
        (tmp / folder / "summary.json").write_text('{"cases": {}}\n')
        (tmp / folder / "designs" / "case.npz").write_bytes(b"PK\x05\x06" + bytes(18))
        write_marker(tmp / folder, "run")
    return setup


def sweep_results(folder: str):
    """A sweep's folder as sparselqg writes it, its ``tasks/`` a folder of records."""
    def setup(tmp: Path):
        (tmp / folder / "tasks").mkdir(parents=True)
        (tmp / folder / "sweep.toml").write_text(SWEEP_FILE)
        (tmp / folder / "sweep.json").write_text("{}\n")
        write_marker(tmp / folder, "sweep", records=("tasks",))
    return setup


def earlier_versions_results(folder: str):
    """A run's results folder of an earlier version: its marker lists names only."""
    def setup(tmp: Path):
        run_results(folder)(tmp)
        (tmp / folder / MARKER).write_text(json.dumps(
            {"package": "sparselqg", "version": "0.1.0", "command": "run",
             "files": ["designs", "summary.json"]}))
    return setup


def lock_look_alike(out: str, kind: str):
    """A user's file or folder named as the lock file beside ``out``."""
    def setup(tmp: Path):
        lock = tmp / f".{out}.lock"
        if kind == "folder":
            lock.mkdir()
            (lock / "notes.txt").write_text("mine\n")
        else:
            lock.write_text("my notes on the lock-in amplifier\n")
    return setup


CASES = [
    Case("round3-force-users-file-one-level-down", "results_folder", "force=True on results "
         "whose designs/ holds a file the user added",
         prepared(both(run_results("res"), write("res/designs/notes.txt", "mine\n")),
                  open_folder("res", force=True)),
         ScenarioError, "--out {tmp}/res " + FOREIGN.format("designs/notes.txt")),
    Case("round3-lock-look-alike-folder", "results_folder", "a folder .out.lock of the "
         "user's beside out", prepared(lock_look_alike("out", "folder"), open_folder("out")),
         ScenarioError, "--out {tmp}/out: " + NOT_A_LOCK.format(out="out", what="a folder")),
]

CLI_CASES = [
    CliCase("cli-round3-run-force-users-file-in-designs", "run --force into results whose "
            "designs/ holds a file the user added",
            ("run", "s.toml", "--out", "res", "--force", "--quiet"),
            "sparselqg: error: --out res " + FOREIGN.format("designs/notes.txt"),
            both(run_results("res"), write("res/designs/notes.txt", "mine\n"),
                 write("s.toml", FORMATION_FILE))),
    CliCase("cli-round3-sweep-force-users-file-in-tasks", "sweep --force into a sweep's "
            "results whose tasks/ holds a file the user added",
            ("sweep", "sw.toml", "--out", "res", "--force", "--scheduler", "in-process",
             "--quiet"),
            "sparselqg: error: --out res " + FOREIGN.format("tasks/notes.json"),
            both(sweep_results("res"), write("res/tasks/notes.json", '{"mine": 1}\n'),
                 write("sw.toml", SWEEP_FILE))),
    CliCase("cli-round3-force-edited-result", "reproduce --force into results whose "
            "summary.json the user edited",
            ("reproduce", "--out", "res", "--force", "--quiet"),
            "sparselqg: error: --out res " + FOREIGN.format(
                "summary.json (changed since sparselqg wrote it)"),
            both(run_results("res"), write("res/summary.json", '{"cases": "edited"}\n'))),
    CliCase("cli-round3-force-earlier-version", "run --force into results of an earlier "
            "version (a marker without a manifest, a user's file in designs/)",
            ("run", "s.toml", "--out", "old", "--force", "--quiet"),
            "sparselqg: error: --out old was written by an earlier sparselqg (0.1.0 or "
            "before), whose .sparselqg-results lists no manifest of the files it wrote, so "
            "--force cannot tell them from yours: nothing was deleted; delete the folder "
            "yourself or choose another --out",
            both(earlier_versions_results("old"), write("old/designs/notes.txt", "mine\n"),
                 write("s.toml", FORMATION_FILE))),
    CliCase("cli-round3-lock-look-alike-file", "run into out beside a file .out.lock of the "
            "user's", ("run", "s.toml", "--out", "out", "--quiet"),
            "sparselqg: error: --out out: " + NOT_A_LOCK.format(out="out", what="a file"),
            both(lock_look_alike("out", "file"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-round3-lock-look-alike-folder", "sweep into out beside a folder .out.lock "
            "of the user's", ("sweep", "sw.toml", "--out", "out", "--scheduler",
                              "in-process", "--quiet"),
            "sparselqg: error: --out out: " + NOT_A_LOCK.format(out="out", what="a folder"),
            both(lock_look_alike("out", "folder"), write("sw.toml", SWEEP_FILE))),
]
