"""The ``sparselqg`` command.

A user error (bad input, a folder that already holds results) prints one line to
stderr and exits 2; an unexpected internal error prints one line naming the log
file that holds the traceback and exits 1. Ctrl-C, SIGTERM and SIGHUP stop a
command after its cleanup (no staging folder or lock is left), with one line and
exit status 128 + the signal's number (130, 143, 129). Nobody sees a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import math
import signal
import sys
import tempfile
import traceback
import warnings
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

from ._optional import require
from ._signals import (
    Interrupted,
    answer_given,
    exit_status,
    raise_a_swallowed_signal,
    stop_on_signals,
)
from ._version import __version__
from .argtypes import integer_at_least, positive_seconds, unit_interval
from .errors import MissingExtraWarning, ScenarioWarning, SparseLQGError
from .studies.compare import DASK_MIN_TASKS
from .studies.engine import CONNECT_TIMEOUT, IN_PROCESS, WORKER_TIMEOUT

if TYPE_CHECKING:
    from pathlib import Path

    #: What ``parser.add_subparsers()`` gives (argparse names its type privately).
    Subparsers = argparse._SubParsersAction

__all__ = ["main", "build_parser"]

EXIT_USER_ERROR = 2
#: The warnings that a user reads as one line ``sparselqg: warning: ...``.
ONE_LINE_WARNINGS = (ScenarioWarning, MissingExtraWarning)
EXIT_INTERNAL_ERROR = 1

#: Failures of the machine rather than of sparselqg: a full disk, a quota, a file
#: system that turned read-only. The results folder is staged, so nothing the user
#: had is touched; the user can free space and run again.
ENVIRONMENT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2, and an option must be
    spelt out (``--rollout`` is not taken for ``--rollouts``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"sparselqg: error: {one_line(message)}\n")


def one_line(text: str) -> str:
    """``text`` on one line: a line break in it (a file name can hold one) written
    as ``\\n``, so that an error is always exactly one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sparselqg", description="LQG games with distributed sparse "
                     "estimation: reproduce the paper, run scenarios, sweep parameters.")
    parser.add_argument("--version", action="version", version=f"sparselqg {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser(
        "reproduce", help="the paper's experiment: four cases, figures, summary.json, "
                          "report.md",
        description="Run the paper's experiment (Section IV): the three-robot formation "
                    "game under four regularisations, Monte Carlo rollouts of each; write "
                    "summary.json, report.md (each claim of the paper with our numbers), the "
                    "figures (with the [plots] extra) and each case's design in designs/.")
    _add_out(rep, "sparselqg-results", "sparselqg-results")
    _add_rollouts_seed(rep, 1000, "Monte Carlo rollouts per case", "random seed")
    rep.add_argument("--solver", choices=("native", "clarabel"), default="native",
                     help="group-lasso solver (default native)")
    rep.add_argument("--horizon", metavar="T", type=integer_at_least(1), default=150,
                     help="the horizon T (default 150, the paper's)")
    rep.add_argument("--r-th", metavar="R", type=unit_interval, default=0.5, dest="r_th",
                     help="reset threshold r_th in (0, 1] (default 0.5)")
    _add_force_quiet(rep, "no progress bar")

    run = sub.add_parser(
        "run", help="one scenario: a file (TOML) or a shipped one's name",
        description="Design, simulate and write summary.json, the figures (with the [plots] "
                    "extra) and the design in designs/ for one scenario: a scenario file, or "
                    "the name of one shipped with sparselqg ('sparselqg scenarios' lists "
                    "them; docs/scenarios.md).")
    run.add_argument("scenario", metavar="SCENARIO",
                     help="a scenario file, or a shipped scenario's name (formation, ...)")
    _add_out(run, None, "sparselqg-results/<the scenario's name>")
    _add_force_quiet(run, "no progress bar and no results summary (only where the results "
                          "went)")

    _add_sweep_parser(sub)
    _add_compare_parser(sub)

    show = sub.add_parser("show", help="a short summary of a saved design (FILE.npz)",
                          description="Print what a saved file holds: the design's agents, "
                                      "horizon, sensor usage per agent and sensor, method, "
                                      "engine and penalty, and the strategy's sizes "
                                      "(docs/deploy.md).")
    show.add_argument("file", metavar="FILE.npz", help="a file saved by sparselqg "
                      "(designs/<case>.npz of a results folder, or EstimatorDesign.save)")
    show.add_argument("--json", action="store_true",
                      help="the same as one JSON object on stdout, for programs")

    sub.add_parser("scenarios", help="the scenario and sweep files shipped with sparselqg",
                   description="List the scenario and sweep files shipped with sparselqg, "
                               "each with the command that runs it and one line on what it "
                               "is, and the folder that holds them (copy one to edit it).")
    return parser


def _add_out(parser: argparse.ArgumentParser, default: str | None, said: str) -> None:
    parser.add_argument("--out", metavar="DIR", default=default,
                        help=f"output folder (default: {said})")


def _add_rollouts_seed(parser: argparse.ArgumentParser, rollouts: int, rollouts_help: str,
                       seed_help: str) -> None:
    parser.add_argument("--rollouts", metavar="N", type=integer_at_least(1), default=rollouts,
                        help=f"{rollouts_help} (default {rollouts})")
    parser.add_argument("--seed", metavar="S", type=integer_at_least(0), default=0,
                        help=f"{seed_help} (default 0)")


def _add_force_quiet(parser: argparse.ArgumentParser, quiet_help: str) -> None:
    parser.add_argument("--force", action="store_true",
                        help="replace a folder that holds results")
    parser.add_argument("--quiet", action="store_true", help=quiet_help)


def lambda_list(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated distinct numbers λ >= 0 (``0,10,1e3``)."""
    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected numbers λ >= 0 separated by commas, "
                                             f"got {item.strip()!r}") from None
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(f"expected numbers λ >= 0 separated by commas, "
                                             f"got {item.strip()!r}")
        values.append(value)
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"a λ is listed twice in {text!r}")
    return tuple(values)


#: What ``--scheduler`` says in every command that takes it.
SCHEDULER_HELP = ("run on the Dask cluster whose scheduler is at ADDRESS (tcp://HOST:PORT, "
                  f"or tls://, ws://, wss://), or '{IN_PROCESS}' to run every task in this "
                  "process, without Dask")


def _add_cluster_options(parser: argparse.ArgumentParser) -> None:
    """``--connect-timeout`` and ``--worker-timeout``: how long to wait for a cluster."""
    parser.add_argument("--connect-timeout", metavar="SECONDS", type=positive_seconds,
                        default=CONNECT_TIMEOUT,
                        help="with --scheduler: how long to wait for the scheduler to "
                             f"answer (default {CONNECT_TIMEOUT:g})")
    parser.add_argument("--worker-timeout", metavar="SECONDS", type=positive_seconds,
                        default=WORKER_TIMEOUT,
                        help="with --scheduler: how long to wait for a cluster without "
                             f"workers to get one (default {WORKER_TIMEOUT:g})")


def _add_sweep_parser(sub: Subparsers) -> None:
    parser = sub.add_parser(
        "sweep", help="a parameter sweep (TOML) on Dask: results.csv and tradeoff.png",
        description="Run every point of a sweep file's grid, for every seed, on a Dask "
                    "cluster (docs/sweeps.md).")
    parser.add_argument("sweep", metavar="SWEEP",
                        help="a sweep file, or a shipped sweep's name (sweep_example)")
    _add_out(parser, None, "sparselqg-results/sweep-<the sweep's name>")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help=SCHEDULER_HELP + " (default: a local cluster)")
    parser.add_argument("--workers", metavar="K", type=integer_at_least(1), default=None,
                        help="worker processes of the local cluster (default: the number "
                             "of cores)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted sweep in DIR, running only what is "
                             "not done")
    _add_cluster_options(parser)
    parser.add_argument("--force", action="store_true",
                        help="replace a folder that holds results (kept until the new sweep "
                             "completes)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_compare_parser(sub: Subparsers) -> None:
    parser = sub.add_parser(
        "compare", help="group lasso against sensor schedules at equal sensing budgets: "
                        "comparison.csv, comparison.png, comparison.md",
        description="Design the group lasso over λ and the sensor schedules (dense, "
                    "periodic, round robin, random, greedy) over their budgets, with the "
                    "paper's and refitted gains, and compare their exact expected costs "
                    "against sensor usage (docs/compare.md).")
    parser.add_argument("scenario", metavar="SCENARIO", nargs="?", default=None,
                        help="a built-in game (formation, the default; swarm, "
                             "highway_merge, pursuit_evasion), a shipped scenario's name "
                             "(two_player_partial, ...) or a scenario file")
    _add_out(parser, None, "sparselqg-results/compare-<scenario>")
    _add_rollouts_seed(parser, 200, "Monte Carlo rollouts per design, a sanity check of the "
                                    "exact costs", "seed of the rollouts and of the random "
                                                   "schedules")
    parser.add_argument("--horizon", metavar="T", type=integer_at_least(1), default=None,
                        help="override the horizon T (default: the scenario's, 150 for "
                             "the formation game): a built-in's horizon, or a file's "
                             "[scenario] horizon or [game] horizon")
    parser.add_argument("--lambdas", metavar="L1,L2,...", type=lambda_list, default=None,
                        help="the group lasso's λ, comma-separated (default: 0 and 20 "
                             "values log-spaced up to the smallest λ that uses no sensor, "
                             "computed from the problem, then bisected until no two "
                             "neighbouring λ differ by more than 10 points of usage)")
    parser.add_argument("--penalty", choices=("paper", "whitened", "both"), default=None,
                        help="the group lasso's penalty: the paper's, the whitened one that "
                             "does not depend on the sensors' units (docs/penalty.md), or "
                             "both, each on its own λ grid (default: the scenario file's "
                             "design.penalty; the paper's for a built-in scenario)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help=SCHEDULER_HELP + " (default: a local cluster where there are "
                             f"more than {DASK_MIN_TASKS} tasks, else this process)")
    parser.add_argument("--workers", metavar="K", type=integer_at_least(0), default=None,
                        help="worker processes of the local cluster (default: the number "
                             f"of cores); 0, deprecated, is --scheduler {IN_PROCESS}")
    _add_cluster_options(parser)
    _add_force_quiet(parser, "no progress bar")


def _reproduce(args: argparse.Namespace) -> None:
    from pathlib import Path

    from .studies.experiment import reproduce

    reproduce(args.out, n_rollouts=args.rollouts, seed=args.seed, solver=args.solver,
              force=args.force, horizon=args.horizon, r_th=args.r_th,
              show_progress=not args.quiet)
    _answer(_written(Path(args.out)))


def _written(out: Path) -> str:
    """The answer of a command that wrote the results folder ``out``: what it holds."""
    written = sorted(p.name + "/" * p.is_dir() for p in out.iterdir()
                     if not p.name.startswith("."))
    return f"results written to {out}/ ({', '.join(written)})"


def _run(args: argparse.Namespace) -> None:
    import json

    from .studies.cases import run_scenario_file, scenario_path
    from .studies.experiment import results_summary
    from .studies.nonlinear import summary_lines

    out = run_scenario_file(scenario_path(args.scenario, "run"), out=args.out,
                            force=args.force, show_progress=not args.quiet)
    if not args.quiet:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        # a nonlinear run (an iterative LQ game) carries its Nash certificate
        lines = summary_lines(summary) if "certificate" in summary else results_summary(summary)
        _answer("\n".join(lines))
    _answer(_written(out))


def _sweep(args: argparse.Namespace) -> None:
    from .studies.cases import scenario_path
    from .studies.sweep import RESULTS_CSV, TRADEOFF_STEM, run_sweep

    out = run_sweep(scenario_path(args.sweep, "sweep"), args.out, scheduler=args.scheduler,
                    workers=args.workers,
                    resume=args.resume, force=args.force, show_progress=not args.quiet,
                    connect_timeout=args.connect_timeout, worker_timeout=args.worker_timeout)
    _answer(f"results written to {out}/ ({RESULTS_CSV}, {TRADEOFF_STEM}.png)")


def _compare(args: argparse.Namespace) -> None:
    from .studies.cases import BUILTINS, scenario_path
    from .studies.compare import CSV_NAME, FIGURE_STEM, REPORT_NAME, compare

    scenario, scheduler, workers = args.scenario, args.scheduler, args.workers
    if scenario is not None and scenario not in BUILTINS:      # a built-in game first
        scenario = str(scenario_path(scenario, "run"))
    if workers == 0:
        _say(f"sparselqg: warning: --workers 0 is deprecated: use --scheduler {IN_PROCESS}")
    if scheduler == IN_PROCESS:           # compare's own spelling of it
        if workers:
            raise SparseLQGError(f"--workers sizes the local cluster: --scheduler "
                                 f"{IN_PROCESS} runs every task in this process")
        scheduler, workers = None, 0
    out = compare(scenario, args.out, n_rollouts=args.rollouts, seed=args.seed,
                  horizon=args.horizon, lambdas=args.lambdas, penalty=args.penalty,
                  scheduler=scheduler, workers=workers,
                  force=args.force, show_progress=not args.quiet,
                  connect_timeout=args.connect_timeout, worker_timeout=args.worker_timeout)
    _answer(f"results written to {out}/ ({CSV_NAME}, {FIGURE_STEM}.png, {REPORT_NAME})")


def _show(args: argparse.Namespace) -> None:
    if args.json:
        import json

        from .studies.show import saved_json

        _answer(json.dumps(saved_json(args.file), indent=2, allow_nan=False))
        return
    from .studies.show import saved_summary

    _answer("\n".join(saved_summary(args.file)))


def _scenarios(args: argparse.Namespace) -> None:
    from .studies.cases import SHIPPED, shipped_file

    width = max(map(len, SHIPPED))
    lines = [f"{name:<{width}}  {reader:<5}  {about}"
             for name, (reader, about) in SHIPPED.items()]
    lines.append(f"'sparselqg run NAME' runs one ('sparselqg sweep NAME' a sweep); the files "
                 f"are in {shipped_file('formation').parent} (copy one to edit it)")
    _answer("\n".join(lines))


COMMANDS = {"reproduce": _reproduce, "run": _run, "sweep": _sweep, "compare": _compare,
            "show": _show, "scenarios": _scenarios}
#: The commands whose figures are their results (and so need matplotlib); run and
#: reproduce write their numbers without it and say that the figures were skipped.
FIGURE_COMMANDS = ("sweep", "compare")


def _answer(text: str, file: TextIO | None = None) -> None:
    """The command's answer, printed once no signal can change it
    (:func:`~sparselqg._signals.answer_given`): a Ctrl-C a moment later adds no
    second line and changes no exit status."""
    answer_given()
    print(text, file=sys.stdout if file is None else file)


def _say(line: str) -> None:
    """One line on stderr; nothing if stderr is gone (a closed terminal's SIGHUP)."""
    with contextlib.suppress(OSError):
        print(line, file=sys.stderr)


def main(argv: Sequence[str] | None = None, *, command: bool = False) -> int:
    """The command line. ``command``: this process is the command itself (the
    console script, ``python -m sparselqg``), which ends with its answer, so a
    stopping signal after it stays ignored; in-process, the caller's handlers
    come back."""
    with stop_on_signals(answered_then=signal.SIG_IGN if command else None):
        try:
            status = _main(argv)
            raise_a_swallowed_signal()
            return status
        except KeyboardInterrupt as exc:      # Ctrl-C, SIGTERM or SIGHUP, even in argparse
            what = f"stopped by {exc}" if isinstance(exc, Interrupted) else "interrupted"
            answer_given()
            _say(f"sparselqg: {what}; earlier results are untouched")
            return exit_status(exc)


@contextlib.contextmanager
def _warnings_in_one_line() -> Iterator[None]:
    """The package's warnings (ScenarioWarning, MissingExtraWarning) as one line each
    on stderr,
    ``sparselqg: warning: ...``, each text once: Python's own format names a source
    file and line of the package, and repeats a warning raised from two places."""
    said, python_format = set(), warnings.showwarning

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: TextIO | None = None, line: str | None = None) -> None:
        if not issubclass(category, ONE_LINE_WARNINGS):
            return python_format(message, category, filename, lineno, file, line)
        text = one_line(str(message))
        if text not in said:
            said.add(text)
            _say(f"sparselqg: warning: {text}")

    with warnings.catch_warnings():
        for category in ONE_LINE_WARNINGS:
            warnings.simplefilter("always", category)        # each text once, by show
        warnings.showwarning = show
        yield


def _announce_compilation(args: argparse.Namespace) -> None:
    """At a terminal, say once that the first run on a machine compiles the native
    solver (one to two minutes on a busy two-core machine, measured; numba caches it
    for every later run), so that
    a first look does not seem to hang. Not in logs or pipes, nor with --quiet."""
    if getattr(args, "quiet", True) or not sys.stderr.isatty():
        return
    from .studies.engine import kernels_cached

    if not kernels_cached():
        _say("sparselqg: compiling the native solver for this machine (once, a minute "
             "or two; later runs load it in a second)")


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    _announce_compilation(args)
    try:
        # a missing matplotlib is said before any work
        if args.command in FIGURE_COMMANDS:
            require("matplotlib", f"sparselqg {args.command} (its figures)")
        with _warnings_in_one_line():
            COMMANDS[args.command](args)
    except SparseLQGError as exc:
        _answer(f"sparselqg: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as exc:
        if exc.errno not in ENVIRONMENT_ERRNOS:
            return _internal_error(exc)
        where = f" ({exc.filename})" if exc.filename else ""
        _answer(one_line(f"sparselqg: error: {exc.strerror}{where}; earlier results are "
                         "untouched"), file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as exc:  # noqa: BLE001 - the one place that turns bugs into a log file
        return _internal_error(exc)
    return 0


def _internal_error(exc: BaseException) -> int:
    """Write the traceback to a log file and say where, in one line."""
    with tempfile.NamedTemporaryFile("w", prefix="sparselqg-error-", suffix=".log",
                                     delete=False) as log:
        traceback.print_exception(exc, file=log)
    _answer(one_line(f"sparselqg: internal error ({type(exc).__name__}: {exc}); full log in "
                     f"{log.name}"), file=sys.stderr)
    return EXIT_INTERNAL_ERROR
