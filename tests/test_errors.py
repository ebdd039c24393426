"""Every bad input of docs/errors.md gets exactly its documented message; the
command line turns user errors into one line and exit 2, bugs into a log and exit 1."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import sparselqg.errors as errors
from error_cases import CASES, CLI_CASES, matches
from make_errors_table import TARGET, render
from sparselqg import cli
from sparselqg.errors import SolverError, SparseLQGError


def test_the_exception_family():
    classes = [c for _, c in inspect.getmembers(errors, inspect.isclass)
               if issubclass(c, Exception) and not issubclass(c, Warning)]
    assert issubclass(SparseLQGError, ValueError)
    assert issubclass(SolverError, SparseLQGError)
    assert all(issubclass(c, SparseLQGError) for c in classes)


def test_enough_distinct_cases():
    assert len(CASES) >= 40
    assert len({c.id for c in CASES} | {c.id for c in CLI_CASES}) == len(CASES) + len(CLI_CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_gets_its_message(case, tmp_path):
    with pytest.raises(SparseLQGError) as info:
        case.call(tmp_path)
    assert type(info.value) is case.error
    assert any(matches(message.replace("{tmp}", str(tmp_path)), str(info.value))
               for message in case.messages), str(info.value)


def test_the_table_is_generated_from_the_cases():
    assert TARGET.read_text(encoding="utf-8") == render(), \
        "docs/errors.md is stale: run python tests/make_errors_table.py"


def run_cli(argv, cwd: Path, extra_code: str | None = None):
    if extra_code is None:
        command = [sys.executable, "-m", "sparselqg", *argv]
    else:
        command = [sys.executable, "-c", extra_code, *argv]
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize("case", CLI_CASES, ids=[c.id for c in CLI_CASES])
def test_command_line_user_error_is_one_line_and_exit_2(case, tmp_path):
    if case.setup is not None:
        case.setup(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    proc = run_cli([a.replace("{tmp}", str(tmp_path)) for a in case.argv], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.endswith("\n") and proc.stderr.count("\n") == 1, proc.stderr
    assert matches(case.message.replace("{tmp}", str(tmp_path)), proc.stderr[:-1]), proc.stderr
    assert proc.stdout == ""
    # a refused command leaves the folder as it was: no staging folder, no partial file
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_subcommand_refuses_an_unknown_option_in_one_line(command, tmp_path):
    proc = run_cli([command, "x.toml", "--no-such-option"], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--no-such-option" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_subcommand_reports_an_internal_error_with_a_log(command, monkeypatch, capsys,
                                                               tmp_path):
    def boom(args):
        raise KeyError("an internal bug")

    monkeypatch.setitem(cli.COMMANDS, command, boom)
    # reproduce and scenarios take no file
    argv = [command] if command in ("reproduce", "scenarios") else [command,
                                                                    str(tmp_path / "x.toml")]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("sparselqg: internal error (KeyError: 'an internal bug'); full log in ")
    log = Path(err.strip().split("full log in ")[1])
    try:
        text = log.read_text()
        assert "Traceback" in text and "an internal bug" in text
    finally:
        log.unlink()


def test_internal_error_in_a_real_process_is_one_line_exit_1(tmp_path):
    code = ("import sys, numpy\nimport sparselqg.cli as c\n"
            "def boom(args):\n    numpy.linalg.cholesky(-numpy.eye(2))\n"
            "c.COMMANDS['reproduce'] = boom\nsys.exit(c.main(sys.argv[1:]))\n")
    proc = run_cli(["reproduce", "--quiet"], tmp_path, extra_code=code)
    assert proc.returncode == 1
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "LinAlgError" in lines[0] and "full log in " in lines[0]
    log = Path(lines[0].split("full log in ")[1])
    assert "Traceback" in log.read_text()
    log.unlink()


def test_a_user_error_inside_a_run_is_exit_2(monkeypatch, capsys, tmp_path):
    """A SparseLQGError raised deep inside a command (not by argparse) is one line too."""
    path = tmp_path / "s.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = 2\n'
                    '[regularization]\nkind = "constant"\nvalue = [1.0, 2.0]\n')
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == (f"sparselqg: error: {path}: 'regularization.value' has 2 values (one per "
                   "sensor), but agent 0 has 3 sensors\n")
    assert not (tmp_path / "out").exists()


def test_an_illustrative_number_is_matched_to_its_order_of_magnitude_only():
    """A round-off-dependent number ({≈x}) matches within a factor of 10, of the same
    sign; every other character of the message must be exact."""
    written = "agent 0 at t=0: objective {≈6.25e+03}, condition number 1.0e+10"
    assert matches(written, "agent 0 at t=0: objective 7.75e+03, condition number 1.0e+10")
    assert matches(written, "agent 0 at t=0: objective 625, condition number 1.0e+10")
    assert not matches(written, "agent 0 at t=0: objective 62, condition number 1.0e+10")
    assert not matches(written, "agent 0 at t=0: objective -6.25e+03, condition number 1.0e+10")
    assert not matches(written, "agent 1 at t=0: objective 6.25e+03, condition number 1.0e+10")
    assert not matches(written, "agent 0 at t=0: objective 6.25e+03, condition number 1.1e+10")
    assert not matches(written, "agent 0 at t=0: objective x, condition number 1.0e+10")
