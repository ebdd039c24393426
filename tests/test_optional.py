"""Tests sparselqg._optional: a feature whose optional dependency is missing says
which extra installs it (run in a subprocess where the package cannot be imported)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BLOCKER = """
import importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ImportError(name + " is not installed")
sys.meta_path.insert(0, Blocked())
"""


def run_without(blocked: set, code: str) -> subprocess.CompletedProcess:
    program = BLOCKER.format(blocked=blocked) + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("blocked, code, extra", [
    ({"cvxpy"}, """
        import numpy as np, sparselqg as sl
        sl.group_lasso_gain(np.eye(2), np.eye(2), np.eye(2), [1, 1], 1.0, solver="clarabel")
        """, "clarabel"),
    ({"matplotlib"}, "from sparselqg.studies import plots\n", "plots"),
    ({"distributed", "dask"}, """
        from sparselqg.studies.engine import run_tasks
        run_tasks(abs, list(range(20)), lambda t, r: None, describe=str, in_process=False,
                  workers=2)
        """, "cluster"),
])
def test_a_missing_extra_names_its_install_command(blocked, code, extra):
    out = run_without(blocked, code)
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert "MissingDependencyError" in last and f"pip install 'sparselqg[{extra}]'" in last, \
        out.stderr


def test_the_command_line_says_it_in_one_line(tmp_path):
    """``sparselqg reproduce`` without matplotlib: one line, exit 2, nothing written."""
    out = run_without({"matplotlib"}, f"""
        import sys
        sys.argv = ["sparselqg", "reproduce", "--out", {str(tmp_path / "r")!r}, "--quiet",
                    "--rollouts", "2", "--horizon", "5"]
        from sparselqg.cli import main
        sys.exit(main())
        """)
    assert out.returncode == 2, out.stderr
    assert out.stderr.count("\n") == 1 and "pip install 'sparselqg[plots]'" in out.stderr
    assert not (tmp_path / "r").exists()
