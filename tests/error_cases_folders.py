"""Output folders that issue 12 found mishandled: ``--force`` on a folder of the
user's own files or on one that holds an input, ``--out`` names that cannot be a
folder or cannot be written, an .npz array that no table reads. Every case is
refused before any work, with nothing deleted or created. The format is that of
``error_cases.py``."""

from __future__ import annotations

import os

import numpy as np

from error_cases import CUSTOM, Case, CliCase, holding_results, toml_file, write
from sparselqg.errors import ScenarioError
from sparselqg.studies.outputs import results_folder

FORMATION_FILE = '[scenario]\nbuiltin = "formation"\nhorizon = 2\n[simulation]\nrollouts = 2\n'
SWEEP_FILE = 'scenario = "formation"\nrollouts = 2\n[overrides]\nhorizon = 2\n'
LONG_NAME = "n" * 240
NOT_RESULTS = ("is not empty and is not a sparselqg results folder (it has no "
               ".sparselqg-results file): nothing was deleted; choose another --out")


def users_folder(folder: str):
    """A folder of the user's own: a file and a subfolder, no marker."""
    def setup(tmp):
        (tmp / folder / "src").mkdir(parents=True)
        (tmp / folder / "thesis.tex").write_text("x\n")
        (tmp / folder / "src" / "main.c").write_text("int main;\n")
    return setup


def marker_not_a_file(folder: str, kind: str):
    """A user's folder whose ``.sparselqg-results`` is a folder or a link to a marker."""
    def setup(tmp):
        holding_results("real")(tmp)
        (tmp / folder).mkdir()
        (tmp / folder / "thesis.tex").write_text("x\n")
        if kind == "folder":
            (tmp / folder / ".sparselqg-results").mkdir()
        else:
            os.symlink(tmp / "real" / ".sparselqg-results", tmp / folder / ".sparselqg-results")
    return setup


def legacy_results(folder: str):
    """A folder holding just what an earlier version's run wrote: no marker."""
    def setup(tmp):
        (tmp / folder).mkdir()
        (tmp / folder / "summary.json").write_text("{}\n")
    return setup


def both(*setups):
    def setup(tmp):
        for step in setups:
            step(tmp)
    return setup


def into(folder: str, name: str, text: str):
    """``write`` into a subfolder (made if needed)."""
    def setup(tmp):
        (tmp / folder).mkdir(exist_ok=True)
        write(f"{folder}/{name}", text)(tmp)
    return setup


def dangling_link(name: str):
    def setup(tmp):
        os.symlink("nowhere", tmp / name)
    return setup


def open_folder(out: str, force: bool = False):
    """The API: ``results_folder`` with an ``out`` relative to the scratch folder."""
    def call(tmp):
        with results_folder(tmp / out, force, command="run"):
            raise AssertionError("the folder was accepted")
    return call


#: A custom scenario whose prior comes from ``p.npz``.
NPZ_PRIOR = CUSTOM.replace("mean = [0.0, 0.0]\ncov = [[1.0, 0.0], [0.0, 1.0]]\n",
                           'file = "p.npz"\n', 1)


def prior_archive(**arrays):
    def setup(tmp):
        np.savez(tmp / "p.npz", **arrays)
    return setup


def prepared(setup, call):
    def run(tmp):
        setup(tmp)
        return call(tmp)
    return run


CASES = [
    Case("folders-force-users-files", "results_folder", "force=True on a folder of the user's "
         "files (no marker)", prepared(users_folder("p"), open_folder("p", force=True)),
         ScenarioError, f"--out {{tmp}}/p {NOT_RESULTS}"),
    Case("folders-dangling-link", "results_folder", "out is a symbolic link to nothing",
         prepared(dangling_link("link"), open_folder("link")), ScenarioError,
         "--out {tmp}/link is a symbolic link to nowhere, which does not exist"),
    Case("folders-parent-file", "results_folder", "a parent of out is a file",
         prepared(write("f.txt", "x"), open_folder("f.txt/out")), ScenarioError,
         "--out {tmp}/f.txt/out: {tmp}/f.txt is a file, not a folder"),
]

CASES += [
    Case("files-npz-misspelt-array", "load_run_spec", "prior.file holds 'mean', 'cov' and a "
         "misspelt 'covv' (ignored before)",
         prepared(prior_archive(mean=np.zeros(2), cov=np.eye(2), covv=2 * np.eye(2)),
                  toml_file(NPZ_PRIOR)), ScenarioError,
         "{tmp}/s.toml: 'prior.file': {tmp}/p.npz holds arrays no table reads (covv): a "
         "misspelt name "
         "would be ignored; rename or remove them"),
]

CLI_CASES = [
    CliCase("cli-folders-run-force-users", "run --force into a folder of the user's files",
            ("run", "s.toml", "--out", "p", "--force", "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}",
            both(users_folder("p"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-run-users", "run (no --force) into a folder of the user's files",
            ("run", "s.toml", "--out", "p", "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}",
            both(users_folder("p"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-reproduce-force-users", "reproduce --force into a user's folder",
            ("reproduce", "--out", "p", "--force", "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}", users_folder("p")),
    CliCase("cli-folders-compare-force-users", "compare --force into a user's folder",
            ("compare", "--out", "p", "--force", "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}", users_folder("p")),
    CliCase("cli-folders-sweep-force-users", "sweep --force into a user's folder",
            ("sweep", "sw.toml", "--out", "proj", "--force", "--scheduler", "in-process",
             "--quiet"),
            f"sparselqg: error: --out proj {NOT_RESULTS}",
            both(users_folder("proj"), write("sw.toml", SWEEP_FILE))),
    CliCase("cli-folders-force-users-notes", "run --force into results the user added a "
            "file and a folder to", ("run", "s.toml", "--out", "res", "--force", "--quiet"),
            "sparselqg: error: --out res holds files that sparselqg did not write there "
            "(mine and 1 more): nothing was deleted; move them out or choose another --out",
            both(holding_results("res"), write("res/notes.txt", "x\n"),
                 into("res/mine", "a.c", "x\n"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-force-results-inside-results", "reproduce --force into results "
            "holding another run's results folder", ("reproduce", "--out", "res", "--force",
                                                     "--quiet"),
            "sparselqg: error: --out res holds files that sparselqg did not write there "
            "(inner): nothing was deleted; move them out or choose another --out",
            lambda tmp: (holding_results("res")(tmp), holding_results("res/inner")(tmp))),
    CliCase("cli-folders-sweep-force-users-notes", "sweep --force into results the user "
            "added a file to", ("sweep", "sw.toml", "--out", "res", "--force", "--scheduler",
                                "in-process", "--quiet"),
            "sparselqg: error: --out res holds files that sparselqg did not write there "
            "(notes.txt): nothing was deleted; move them out or choose another --out",
            both(holding_results("res"), write("res/notes.txt", "x\n"),
                 write("sw.toml", SWEEP_FILE))),
    CliCase("cli-folders-marker-folder", "run --force into a user's folder whose "
            ".sparselqg-results is a folder", ("run", "s.toml", "--out", "p", "--force",
                                                "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}",
            both(marker_not_a_file("p", "folder"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-marker-link", "compare --force into a user's folder whose "
            ".sparselqg-results links to a real marker", ("compare", "--out", "p", "--force",
                                                          "--quiet"),
            f"sparselqg: error: --out p {NOT_RESULTS}", marker_not_a_file("p", "link")),
    CliCase("cli-files-npz-misspelt-array", "run: game.file holds an array named 'a'",
            ("run", "s.toml", "--out", "o", "--quiet"),
            "sparselqg: error: s.toml: 'game.file': {tmp}/g.npz holds arrays no table reads (a): a "
            "misspelt name would be ignored; rename or remove them",
            both(lambda tmp: np.savez(tmp / "g.npz", A=np.eye(2), a=np.eye(2)),
                 write("s.toml", CUSTOM.replace("[game]\n", '[game]\nfile = "g.npz"\n', 1)))),
    CliCase("cli-folders-line-break-in-name", "--force into a user's folder whose name "
            "holds a line break (the error stays one line)",
            ("run", "s.toml", "--out", "a\nb", "--force", "--quiet"),
            f"sparselqg: error: --out a\\nb {NOT_RESULTS}",
            both(users_folder("a\nb"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-files-sweep-names-itself", "a sweep whose 'scenario' is the sweep file "
            "itself", ("sweep", "sw.toml", "--out", "o", "--scheduler", "in-process",
                       "--quiet"),
            "sparselqg: error: sw.toml: 'scenario' = 'sw.toml' is this sweep file itself: "
            "give a scenario file (docs/scenarios.md) or a built-in scenario",
            write("sw.toml", 'scenario = "sw.toml"\n')),
    CliCase("cli-folders-force-legacy", "run --force into the results of an earlier "
            "version (no marker)", ("run", "s.toml", "--out", "old", "--force", "--quiet"),
            f"sparselqg: error: --out old {NOT_RESULTS}",
            both(legacy_results("old"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-run-into-scenario-folder", "run --force with --out the folder "
            "holding the scenario", ("run", "sc/s.toml", "--out", "sc", "--force", "--quiet"),
            "sparselqg: error: --out sc holds an input of this run (sc/s.toml): nothing was "
            "deleted; choose another --out", into("sc", "s.toml", FORMATION_FILE)),
    CliCase("cli-folders-run-into-parent", "run --force with --out a parent of the "
            "scenario's folder", ("run", "a/sc/s.toml", "--out", "a", "--force", "--quiet"),
            "sparselqg: error: --out a holds an input of this run (a/sc/s.toml): nothing was "
            "deleted; choose another --out",
            lambda tmp: ((tmp / "a").mkdir(), into("a/sc", "s.toml", FORMATION_FILE)(tmp))),
    CliCase("cli-folders-run-into-cwd", "run --force with --out the current folder",
            ("run", "s.toml", "--out", ".", "--force", "--quiet"),
            "sparselqg: error: --out . holds an input of this run (s.toml): nothing was "
            "deleted; choose another --out", write("s.toml", FORMATION_FILE)),
    CliCase("cli-folders-compare-into-scenario-folder", "compare --force with --out the "
            "folder holding the scenario", ("compare", "sc/s.toml", "--out", "sc", "--force",
                                            "--quiet"),
            "sparselqg: error: --out sc holds an input of this run (sc/s.toml): nothing was "
            "deleted; choose another --out", into("sc", "s.toml", FORMATION_FILE)),
    CliCase("cli-folders-sweep-into-its-folder", "sweep --force with --out the folder "
            "holding the sweep file", ("sweep", "proj/sw.toml", "--out", "proj", "--force",
                                       "--scheduler", "in-process", "--quiet"),
            "sparselqg: error: --out proj holds an input of this run (proj/sw.toml): nothing "
            "was deleted; choose another --out", into("proj", "sw.toml", SWEEP_FILE)),
    CliCase("cli-folders-parent-file", "--out under a file",
            ("reproduce", "--out", "f.txt/out", "--quiet"),
            "sparselqg: error: --out f.txt/out: {tmp}/f.txt is a file, not a folder",
            write("f.txt", "x")),
    CliCase("cli-folders-dangling-link", "--out a dangling symbolic link",
            ("run", "s.toml", "--out", "link", "--quiet"),
            "sparselqg: error: --out link is a symbolic link to nowhere, which does not exist",
            both(dangling_link("link"), write("s.toml", FORMATION_FILE))),
    CliCase("cli-folders-proc", "--out /proc/x", ("reproduce", "--out", "/proc/x", "--quiet"),
            "sparselqg: error: --out /proc/x: cannot write in /proc (No such file or "
            "directory)"),
    CliCase("cli-folders-long-name", "--out a name of 240 bytes",
            ("sweep", "sw.toml", "--out", LONG_NAME, "--quiet"),
            f"sparselqg: error: --out {LONG_NAME}: the folder's name is too long (240 bytes, "
            "at most 228)", write("sw.toml", SWEEP_FILE)),
    CliCase("cli-folders-name-over-the-limit", "--out a name longer than the system allows",
            ("run", "s.toml", "--out", "n" * 300, "--quiet"),
            f"sparselqg: error: --out {'n' * 300}: File name too long",
            write("s.toml", FORMATION_FILE)),
    CliCase("cli-folders-link-to-file", "--out a symbolic link to a file",
            ("compare", "--out", "link", "--quiet"),
            "sparselqg: error: --out link exists and is not a folder",
            lambda tmp: (write("f.txt", "x")(tmp), os.symlink("f.txt", tmp / "link"))),
]
