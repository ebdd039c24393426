"""Types a user's checker can use (issue 32, item 5): every public callable of the
package annotated, ``design.used`` typed precisely, mypy clean on a typed user
script (and refusing a misspelt option), and the edge cases that mypy found in
the annotated code."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import shutil
import subprocess
import sys
import textwrap
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation
from sparselqg.errors import DimensionError

ROOT = Path(__file__).resolve().parents[1]


def public_modules() -> Iterator[ModuleType]:
    """The package and every submodule no part of whose name is private."""
    yield sl
    for info in pkgutil.walk_packages(sl.__path__, "sparselqg."):
        if not any(part.startswith("_") for part in info.name.split(".")[1:]):
            yield importlib.import_module(info.name)


def members(cls: type) -> Iterator[tuple[str, Callable]]:
    """A class's own public methods, properties' getters and ``__init__``."""
    for name, member in vars(cls).items():
        if name.startswith("_") and name != "__init__":
            continue
        if isinstance(member, property):
            member = member.fget
        elif isinstance(member, staticmethod | classmethod):
            member = member.__func__
        if inspect.isfunction(member):
            yield name, member


def public_callables() -> Iterator[tuple[str, Callable]]:
    """(qualified name, function) for every function and method that a module's
    ``__all__`` makes public, where the package defines it."""
    seen = set()
    for module in public_modules():
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not getattr(obj, "__module__", "").startswith("sparselqg"):
                continue
            found = (members(obj) if inspect.isclass(obj)
                     else [("", obj)] if inspect.isfunction(obj) else [])
            for attr, function in found:
                if function not in seen:
                    seen.add(function)
                    yield f"{obj.__module__}.{obj.__qualname__}{'.' * bool(attr)}{attr}", function


def unannotated(function: Callable) -> list[str]:
    """The parameters of ``function`` without an annotation (``self`` and ``cls``
    aside), and ``return`` if it has none."""
    signature = inspect.signature(function)
    missing = [p.name for i, p in enumerate(signature.parameters.values())
               if p.annotation is inspect.Parameter.empty
               and not (i == 0 and p.name in ("self", "cls"))]
    if signature.return_annotation is inspect.Signature.empty:
        missing.append("return")
    return missing


def test_every_public_callable_is_annotated():
    missing = {name: gaps for name, function in public_callables()
               if (gaps := unannotated(function))}
    assert not missing, "\n".join(f"{name}: {', '.join(gaps)}"
                                  for name, gaps in sorted(missing.items()))


def test_mypy_checks_every_module_but_the_numba_kernels():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    skipped = [module for override in config["mypy"].get("overrides", [])
               if override.get("ignore_errors") for module in override["module"]]
    assert skipped == ["sparselqg._compiled", "sparselqg._compiled.*"]
    assert config["mypy"]["disallow_untyped_defs"] is True


def test_the_inspection_sees_the_public_api():
    names = {name for name, _ in public_callables()}
    assert {"sparselqg.game.LQGame.__init__", "sparselqg.game.LQGame.from_statespace",
            "sparselqg.observation.Observations.__init__", "sparselqg.gains.optimal_gain",
            "sparselqg.regularization.ConstantRegularization.schedule",
            "sparselqg.schedules.random"} <= names


def test_a_design_says_what_its_per_agent_lists_hold():
    hints = typing.get_type_hints(sl.EstimatorDesign)
    assert hints["used"] == list[np.typing.NDArray[np.bool_]]
    assert hints["lam"] == list[np.typing.NDArray[np.float64]]
    assert hints["K"] == list[np.typing.NDArray[np.float64]] | None


# ---------------------------------------------------------------- what mypy found

def test_constant_observations_given_a_horizon_refuse_another_in_one_line():
    obs = sl.Observations(C=[np.eye(2)], V=[np.eye(2)], groups=[[1, 1]], horizon=5)
    with pytest.raises(DimensionError) as info:
        obs.over(10)         # was a TypeError: the message read a series that was not there
    assert str(info.value) == ("the observations were given horizon=5, but the game's "
                               "horizon is T=10")
    assert obs.over(5) is obs


def test_a_schedule_takes_constant_observations_over_the_strategy():
    sc = formation(horizon=8)
    strategy = sl.solve_feedback_nash(sc.game)
    constant = sl.Observations(C=[C[0] for C in sc.observations.C],
                               V=[V[0] for V in sc.observations.V],
                               groups=sc.observations.groups)
    assert constant.horizon is None
    for regularization in (sl.ConstantRegularization(2.0),
                           sl.ControlAdaptiveRegularization(L1=1000, L2=250)):
        lam = regularization.schedule(strategy, constant)       # was a TypeError
        expected = regularization.schedule(strategy, constant.over(8))
        for got, want in zip(lam, expected, strict=True):
            np.testing.assert_array_equal(got, want)
            assert got.shape == (9, 3)


def test_a_trajectory_figure_of_no_case_says_so():
    pytest.importorskip("matplotlib")
    from sparselqg.studies.plots import plot_trajectories

    with pytest.raises(DimensionError) as info:       # was a ZeroDivisionError
        plot_trajectories({}, np.zeros((3, 2)))
    assert str(info.value) == "cases is empty: give at least one case's rollouts to draw"


# ---------------------------------------------------------------- a user's checker

USER_SCRIPT = '''
from typing import assert_type

import numpy as np
from numpy.typing import NDArray

import sparselqg as sl

sc = sl.scenarios.formation_game(variant="paper", horizon=10)
strategy = sl.solve_feedback_nash(sc.game)
design = sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(50.0),
                             r_th=0.5, solver="native", engine="numpy")
assert_type(design.used, list[NDArray[np.bool_]])
assert_type(design.lam, list[NDArray[np.float64]])
rollouts = sl.simulate(sc, strategy, design=design, n_rollouts=4, seed=0)
assert_type(rollouts.mean_cost, NDArray[np.float64])
K, used = sl.reset_rule(np.eye(2), np.eye(2), [1, 1], 0.5)
assert_type(used, NDArray[np.bool_])
assert_type(sl.optimal_gain(np.eye(2), np.eye(2), np.eye(2)), NDArray[np.float64])
sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(50.0),
                    solver="natve")
'''


@pytest.mark.slow
def warm_mypy_cache(folder: Path) -> Path:
    """``folder``, a copy of the repository's .mypy_cache where mypy has run there (CI
    runs it before the suite), so that the package, numpy and scipy are not analysed
    from nothing again (13 s): mypy checks each cached module against its source and
    analyses anew what changed. Where there is none, mypy starts ``folder`` itself."""
    found = ROOT / ".mypy_cache"
    if found.is_dir():
        shutil.copytree(found, folder, ignore=shutil.ignore_patterns("*.lock"))
    return folder


def test_mypy_checks_a_typed_user_script_and_catches_a_misspelt_option(tmp_path):
    pytest.importorskip("mypy")
    script = tmp_path / "user.py"
    script.write_text(textwrap.dedent(USER_SCRIPT), encoding="utf-8")
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-error-summary", "--cache-dir",
         str(warm_mypy_cache(tmp_path / "cache")), "--config-file", str(ROOT / "pyproject.toml"),
         str(script)],
        capture_output=True, text=True, cwd=ROOT, check=False)
    errors = [line for line in result.stdout.splitlines() if ": error:" in line]
    assert len(errors) == 1 and '"solver"' in errors[0], result.stdout      # the misspelt one
    line = int(errors[0].split(":")[1])
    assert line >= len(textwrap.dedent(USER_SCRIPT).splitlines()) - 1, result.stdout
