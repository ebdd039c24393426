"""Every function annotated where mypy requires it (issue 32, item 5), read from the
source as tests/test_types.py reads the config: each module outside any override that
lets a module go unannotated has every parameter and return annotated, nested
functions included (so mypy checks their bodies), and the rewritten nonlinear modules
(the iterative LQ solver, game, JAX Nash recursion, estimation, closed loop, sensors
and fused programs, once left unannotated) are out of every such override."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

from test_architecture import MODULES, TREES, functions

ROOT = Path(__file__).resolve().parents[1]

#: The nonlinear modules whose rewrite is finished: annotated, checked as the rest.
REWRITTEN = {"sparselqg.nonlinear.ilq", "sparselqg.nonlinear.game",
             "sparselqg.nonlinear.nash_jax", "sparselqg.nonlinear.estimation",
             "sparselqg.nonlinear.closed_loop", "sparselqg.nonlinear.sensors",
             "sparselqg.nonlinear.fused"}


def overridden(option: str, value: object) -> set[str]:
    """The modules of the mypy overrides that set ``option`` to ``value``."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    return {module for override in config["mypy"].get("overrides", [])
            if override.get(option) == value for module in override["module"]}


def matches(module: str, pattern: str) -> bool:
    """Whether a mypy override's module pattern (``name`` or ``name.*``) names ``module``."""
    return module == pattern or (pattern.endswith(".*") and (
        module == pattern[:-2] or module.startswith(pattern[:-1])))


def unannotated(function: ast.FunctionDef) -> list[str]:
    """What mypy's ``disallow_untyped_defs`` asks of ``function`` and it lacks: each
    parameter's annotation (a leading ``self`` or ``cls`` aside) and the return's (an
    ``__init__`` with an annotated parameter returns None unsaid)."""
    arguments = function.args
    positional = [*arguments.posonlyargs, *arguments.args]
    if positional and positional[0].arg in ("self", "cls"):
        positional = positional[1:]
    named = [*positional, *arguments.kwonlyargs,
             *(star for star in (arguments.vararg, arguments.kwarg) if star is not None)]
    missing = [argument.arg for argument in named if argument.annotation is None]
    if function.returns is None and not (function.name == "__init__"
                                         and len(missing) < len(named)):
        missing.append("return")
    return missing


def test_the_rewritten_nonlinear_modules_are_checked_as_the_rest():
    assert not REWRITTEN & overridden("disallow_untyped_defs", False)


def test_every_function_mypy_requires_annotated_is_annotated():
    lenient = overridden("disallow_untyped_defs", False)
    unchecked = overridden("ignore_errors", True)
    strict = [module for module in MODULES
              if not any(matches(module, pattern) for pattern in lenient | unchecked)]
    assert REWRITTEN <= set(strict)
    missing = [f"{MODULES[module].relative_to(ROOT)}:{function.lineno} "
               f"{'.'.join([*outer, function.name])}: {', '.join(gaps)}"
               for module in strict for outer, function in functions(TREES[module])
               if (gaps := unannotated(function))]
    assert not missing, "\n".join(missing)
