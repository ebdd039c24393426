"""What a process pays before it does any work: ``import sparselqg`` and the command
line's refusals load neither scipy.linalg (0.2–0.3 s, most of the package's import)
nor the nonlinear games' modules; their names still resolve, on first use, and a
BLAS loaded on first use inside a one-thread context runs on one thread."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sparselqg

#: Modules that only a function's first use may load (scipy.linalg through
#: sparselqg.numerics.lapack; the nonlinear games through the package's __getattr__).
LAZY = ("scipy.linalg", "sparselqg.nonlinear")


def loaded_after(code: str, argv: list[str], cwd: Path) -> list[str]:
    """The modules of :data:`LAZY` that a fresh Python process running ``code`` with
    ``argv`` has loaded when it exits (written to a file: the command writes to
    stdout and stderr itself)."""
    report = cwd / "loaded.json"
    probe = ("import atexit, json, sys\n"
             f"atexit.register(lambda: open({str(report)!r}, 'w').write(json.dumps(sorted("
             f"m for m in sys.modules for n in {LAZY!r} if m == n or m.startswith(n + '.')))))"
             f"\n{code}\n")
    subprocess.run([sys.executable, "-c", probe, *argv], cwd=cwd, capture_output=True,
                   timeout=120)
    return json.loads(report.read_text())


def test_import_sparselqg_loads_neither_scipy_linalg_nor_the_nonlinear_games(tmp_path):
    assert loaded_after("import sparselqg", [], tmp_path) == []


#: Command lines refused before any number is computed: an option's value, a shipped
#: scenario's name, a file's TOML syntax, a key of a scenario file.
REFUSALS = {
    "option": (["reproduce", "--rollouts", "abc"], {}),
    "name": (["run", "formaton"], {}),
    "syntax": (["run", "bad.toml"], {"bad.toml": "[scenario]\nbuiltin\n"}),
    "key": (["run", "k.toml"], {"k.toml": '[scenario]\nbuiltin = "formation"\nhorizn = 3\n'}),
    "help": (["--help"], {}),
}


@pytest.mark.parametrize("refusal", sorted(REFUSALS))
def test_the_command_line_refuses_without_loading_the_numerics(refusal, tmp_path):
    argv, files = REFUSALS[refusal]
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    # as `python -m sparselqg ARGV` runs it (runpy is what -m uses)
    code = "import runpy\nrunpy.run_module('sparselqg', run_name='__main__')"
    assert loaded_after(code, argv, tmp_path) == []


def test_every_public_name_resolves_the_nonlinear_ones_on_first_use():
    from sparselqg import nonlinear

    for name in sparselqg.__all__:
        assert getattr(sparselqg, name) is not None
    assert set(sparselqg.__all__) <= set(dir(sparselqg))
    assert sparselqg.NonlinearGame is nonlinear.NonlinearGame
    assert "NonlinearGame" in vars(sparselqg)       # kept: the next use is an attribute
    with pytest.raises(AttributeError, match="no attribute 'NonLinearGame'"):
        sparselqg.NonLinearGame  # noqa: B018  (the attribute access is the test)


SHADOW_PROBE = """
import importlib, json, pkgutil, types
import sparselqg
for info in pkgutil.iter_modules(sparselqg.__path__):    # nonlinear, simulate, design, ...
    if info.name != "__main__":                            # (which runs the command)
        importlib.import_module(f"sparselqg.{info.name}")
print(json.dumps([name for name in sparselqg.__all__
                  if isinstance(getattr(sparselqg, name), types.ModuleType)]))
"""


def test_no_public_name_is_shadowed_by_a_module_imported_before_its_first_use():
    """A submodule's import binds its name on the package (decisions 11): a name
    resolved on first use must not be one, or it would read as the module."""
    out = subprocess.run([sys.executable, "-c", SHADOW_PROBE], capture_output=True,
                         text=True, check=True).stdout
    assert json.loads(out) == ["scenarios"]


ONE_CORE_PROBE = """
import json, threadpoolctl
from sparselqg import _parallel, numerics
with _parallel.one_core():
    numerics.lapack()                    # scipy.linalg (and its OpenBLAS) loaded here
    print(json.dumps([(lib["filepath"], lib["num_threads"])
                      for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]))
"""


def test_a_sweeps_task_holds_scipys_blas_to_one_thread_when_it_loads_it():
    """one_core() (a sweep's or a comparison's task) keeps its promise of the same bits
    in any process where scipy.linalg is first imported inside it."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", ONE_CORE_PROBE], capture_output=True,
                         text=True, env=env, check=True).stdout
    inside = json.loads(out)
    assert any("scipy" in path for path, _ in inside), inside      # scipy's own OpenBLAS
    assert all(threads == 1 for _, threads in inside), inside
