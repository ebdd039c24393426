"""Sweeps and clusters of issue 12: a resume on changed inputs, grid values that are
one value, labels, malformed scheduler addresses and time-outs. The format is that
of ``error_cases.py``."""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import numpy as np

from error_cases import CUSTOM, Case, CliCase, sweep, write
from sparselqg import __version__
from sparselqg.errors import ScenarioError, SparseLQGError
from sparselqg.studies import sweep as sweep_module
from sparselqg.studies.sweep import IN_PROCESS, load_sweep, run_sweep, run_sweep_task

#: A custom scenario whose A comes from ``g.npz``.
NPZ_SCENARIO = CUSTOM.replace("A = [[1.0, 0.0], [0.0, 1.0]]\n", 'file = "g.npz"\n', 1)
NPZ_SWEEP = 'scenario = "s.toml"\nrollouts = 2\nseeds = [0, 1]\n[grid]\nr_th = [0.5, 0.7]\n'
SMALL_SWEEP = 'scenario = "formation"\n[overrides]\nhorizon = 2\n'

SCHEDULER_FORMS = "give tcp://HOST:PORT (or tls://, ws://, wss://)"
IN_PROCESS_FORM = ", or 'in-process' to run every task in this process"


def npz_sweep(tmp: Path) -> Path:
    """The sweep of a scenario whose ``game.file`` is ``g.npz`` (A = I)."""
    np.savez(tmp / "g.npz", A=np.eye(2))
    (tmp / "s.toml").write_text(NPZ_SCENARIO)
    (tmp / "sw.toml").write_text(NPZ_SWEEP)
    return tmp / "sw.toml"


def interrupted(tmp: Path) -> None:
    """Run the npz sweep into ``tmp/out`` and stop it before its results are written
    (every task stored, as a sweep interrupted at its very end)."""
    with mock.patch.object(sweep_module, "_write_results", side_effect=KeyboardInterrupt):
        try:
            run_sweep(npz_sweep(tmp), tmp / "out", scheduler=IN_PROCESS, show_progress=False)
        except KeyboardInterrupt:
            pass


def resume_after(change):
    """Interrupt the npz sweep, apply ``change(tmp)``, resume."""
    def call(tmp):
        interrupted(tmp)
        change(tmp)
        return run_sweep(tmp / "sw.toml", tmp / "out", resume=True, scheduler=IN_PROCESS,
                         show_progress=False)
    return call


def new_matrix(tmp: Path) -> None:
    np.savez(tmp / "g.npz", A=0.9 * np.eye(2))


def new_scenario(tmp: Path) -> None:
    (tmp / "s.toml").write_text(NPZ_SCENARIO.replace("horizon = 3", "horizon = 2"))


def resume_on_another_version(tmp):
    interrupted(tmp)
    with mock.patch.object(sweep_module, "__version__", "0.2.0"):
        return run_sweep(tmp / "sw.toml", tmp / "out", resume=True, scheduler=IN_PROCESS,
                         show_progress=False)


def matrix_changed_mid_sweep(tmp):
    task = load_sweep(npz_sweep(tmp)).tasks[0]
    new_matrix(tmp)
    return run_sweep_task(task)


def run_with(**options):
    def call(tmp):
        (tmp / "sw.toml").write_text(SMALL_SWEEP)
        return run_sweep(tmp / "sw.toml", tmp / "out", show_progress=False, **options)
    return call


def scheduler_message(text: str, alternative: str = IN_PROCESS_FORM) -> str:
    return (f"--scheduler {text!r} is not a Dask scheduler's address: {SCHEDULER_FORMS}"
            f"{alternative}")


def interrupted_cli(tmp: Path) -> None:
    interrupted(tmp)
    new_matrix(tmp)


BAD_SCHEDULERS = [("empty", ""), ("word", "foo"), ("no-host", "tcp://"),
                  ("http", "http://127.0.0.1:8787"), ("upper-case", "IN-PROCESS"),
                  ("no-port", "tcp://127.0.0.1"), ("port-too-big", "tcp://127.0.0.1:70000")]

CASES = [
    Case("sweep-resume-matrix-file", "run_sweep", "resume after the scenario's game.file changed",
         resume_after(new_matrix), ScenarioError,
         "--resume: 'game.file' {tmp}/g.npz changed since the sweep in {tmp}/out started: use "
         "another --out, or --force to start over"),
    Case("sweep-resume-scenario-file", "run_sweep", "resume after the scenario file changed",
         resume_after(new_scenario), ScenarioError,
         "--resume: the scenario file {tmp}/s.toml changed since the sweep in {tmp}/out "
         "started: use another --out, or --force to start over"),
    Case("sweep-resume-version", "run_sweep", "resume with another version of sparselqg",
         resume_on_another_version, ScenarioError,
         f"--resume: the sparselqg version (was {__version__}, now 0.2.0) changed since the "
         "sweep in {tmp}/out started: use another --out, or --force to start over"),
    Case("sweep-matrix-changed-mid-sweep", "run_sweep_task",
         "a task run after its game.file changed", matrix_changed_mid_sweep, ScenarioError,
         "'game.file' {tmp}/g.npz changed while the sweep ran: start the sweep again "
         "(--force) to use the new file"),
    Case("sweep-grid-equal-numbers", "sweep file", "r_th = [1, 1.0]: one value twice",
         sweep('scenario = "formation"\n[grid]\nr_th = [1, 1.0]\n'), ScenarioError,
         "{tmp}/sweep.toml: 'grid.r_th' lists a value twice: [1, 1.0] (values equal as "
         "numbers are the same value)"),
    Case("sweep-grid-same-regularization", "sweep file",
         "two regularisations that differ only by the default zero_tol",
         sweep('scenario = "formation"\n[grid]\nregularization = [{kind = "adaptive", '
               'L1 = 1000, L2 = 250}, {kind = "adaptive", L1 = 1000.0, L2 = 250, '
               'zero_tol = 1e-9}]\n'), ScenarioError,
         "{tmp}/sweep.toml: 'grid.regularization' lists the regularisation 'adaptive L1=1000 "
         "L2=250' twice: {'kind': 'adaptive', 'L1': 1000, 'L2': 250} and {'kind': "
         "'adaptive', 'L1': 1000.0, 'L2': 250, 'zero_tol': 1e-09}"),
    *(Case(f"sweep-scheduler-{name}", "run_sweep", f"scheduler = {text!r}",
           run_with(scheduler=text), SparseLQGError, scheduler_message(text))
      for name, text in BAD_SCHEDULERS),
    Case("sweep-connect-timeout", "run_sweep", "connect_timeout = 0",
         run_with(connect_timeout=0), SparseLQGError,
         "--connect-timeout must be a positive number of seconds, got 0"),
    Case("sweep-worker-timeout", "run_sweep", "worker_timeout = nan",
         run_with(worker_timeout=float("nan")), SparseLQGError,
         "--worker-timeout must be a positive number of seconds, got nan"),
]

CLI_CASES = [
    *(CliCase(f"cli-sweep-scheduler-{name}", f"sweep --scheduler {text!r}",
              ("sweep", "sw.toml", "--scheduler", text),
              "sparselqg: error: " + scheduler_message(text), write("sw.toml", SMALL_SWEEP))
      for name, text in BAD_SCHEDULERS[:5]),
    CliCase("cli-compare-scheduler", "compare --scheduler foo",
            ("compare", "--scheduler", "foo", "--horizon", "2", "--quiet"),
            "sparselqg: error: " + scheduler_message("foo", "")),
    CliCase("cli-sweep-connect-timeout", "sweep --connect-timeout 0",
            ("sweep", "sw.toml", "--connect-timeout", "0"),
            "sparselqg: error: argument --connect-timeout: expected a positive number of "
            "seconds, got '0'", write("sw.toml", SMALL_SWEEP)),
    CliCase("cli-sweep-resume-matrix-file", "sweep --resume after game.file changed",
            ("sweep", "sw.toml", "--out", "out", "--resume", "--scheduler", "in-process",
             "--quiet"),
            "sparselqg: error: --resume: 'game.file' {tmp}/g.npz changed since the sweep in "
            "out started: use another --out, or --force to start over", interrupted_cli),
]
