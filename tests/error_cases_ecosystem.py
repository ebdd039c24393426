"""The command line's shipped scenarios and one spelling of "in this process" (issue 32).
The format is that of ``error_cases.py``."""

from __future__ import annotations

from error_cases import CliCase

CASES: list = []

SHIPPED_NAMES = ("formation, two_player_partial, sweep_example, unicycle, unicycle_formation, "
                 "unicycle_formation_sensing, intersection, intersection_sensing")

CLI_CASES = [
    CliCase("cli-run-unknown-name", "run a name that is neither a file nor a shipped scenario",
            ("run", "formaton"),
            f"sparselqg: error: 'formaton' is neither a file nor a shipped scenario "
            f"({SHIPPED_NAMES}; 'sparselqg scenarios' lists them)"),
    CliCase("cli-run-a-sweep-name", "run the name of a shipped sweep file",
            ("run", "sweep_example"),
            "sparselqg: error: 'sweep_example' is a shipped sweep file: sparselqg sweep "
            "sweep_example"),
    CliCase("cli-sweep-a-run-name", "sweep the name of a shipped scenario file",
            ("sweep", "formation"),
            "sparselqg: error: 'formation' is a shipped run file: sparselqg run formation"),
    CliCase("cli-compare-workers-in-process", "compare in this process with local workers",
            ("compare", "--scheduler", "in-process", "--workers", "2"),
            "sparselqg: error: --workers sizes the local cluster: --scheduler in-process "
            "runs every task in this process"),
]
