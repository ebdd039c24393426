"""The package's layers (:data:`LAYERS`, lowest first): a module imports only from
its own layer or a lower one, every import counted, the lazy ones inside functions
included; and ``import sparselqg`` loads neither the application nor any heavy
library.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "sparselqg"

#: Layer -> the top-level modules and sub-packages (their file or folder names in
#: src/sparselqg) that form it, lowest first; whatever is named nowhere is mathematics.
LAYERS = {
    "support": {"errors", "_checks", "_version", "_signals", "_startup", "_files", "_optional",
                "numerics", "_parallel"},            # one place for numerics and threads
    "mathematics": set(),                  # game, nash, lasso, design, simulate, ...
    "scenarios": {"scenarios", "__init__"},  # factories; __init__: the public API
    "studies": {"studies"},                # scenario files, studies, results folders
    "cli": {"cli", "argtypes", "__main__"},  # the sparselqg command
}
RANK = {layer: rank for rank, layer in enumerate(LAYERS)}

#: What ``import sparselqg`` must not load.
NOT_AT_IMPORT = ("sparselqg.studies", "sparselqg.cli", "matplotlib", "dask", "distributed",
                 "cvxpy", "numba", "jax")


def module_name(path: Path) -> str:
    """``sparselqg.studies.sweep`` for .../sparselqg/studies/sweep.py (a package is
    named by its ``__init__.py``)."""
    parts = ("sparselqg", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str:
    """The layer of a module of the package, by where it lies (see :data:`LAYERS`)."""
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    return next((layer for layer, names in LAYERS.items() if top in names), "mathematics")


MODULES = {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))
           if "__pycache__" not in path.parts}


def imported_modules(module: str, path: Path):
    """(line, module of the package) for every import in the module's source."""
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".")
                anchor = anchor[:len(anchor) - node.level + is_package]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            else:
                base = node.module
            # ``from . import x`` imports the module x, ``from .x import f`` the module x
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                       for alias in node.names]
        else:
            continue
        for target in targets:
            if target == "sparselqg" or target.startswith("sparselqg."):
                yield node.lineno, target


def test_the_table_names_what_the_package_holds():
    held = {path.relative_to(PACKAGE).parts[0].removesuffix(".py") for path in MODULES.values()}
    assert {"studies", "scenarios", "lasso", "design"} <= held
    named = set().union(*LAYERS.values())
    assert named <= held, sorted(named - held)


def test_no_import_goes_to_a_higher_layer():
    offences = []
    for module, path in MODULES.items():
        for line, target in imported_modules(module, path):
            if RANK[layer_of(target)] > RANK[layer_of(module)]:
                offences.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {module} "
                                f"({layer_of(module)}) imports {target} ({layer_of(target)})")
    assert not offences, "\n".join(offences)


def test_the_mathematics_never_imports_the_application():
    offences = [f"{path.relative_to(PACKAGE.parent)}:{line}: {module} imports {target}"
                for module, path in MODULES.items() if layer_of(module) == "mathematics"
                for line, target in imported_modules(module, path)
                if layer_of(target) in ("studies", "cli")]
    assert not offences, "\n".join(offences)


def test_import_sparselqg_loads_neither_the_application_nor_heavy_libraries():
    probe = ("import json, sys\nimport sparselqg\n"
             f"print(json.dumps(sorted({{m for m in sys.modules for n in {NOT_AT_IMPORT!r} "
             "if m == n or m.startswith(n + '.')})))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True)
    assert json.loads(out.stdout) == []
