"""The package's architecture, read from the source (every import statement, the
lazy ones inside functions included, at module granularity: a package's
``__init__`` is its own module, and the implicit run of a parent package's
``__init__`` is no edge):

- layers (:data:`LAYERS`, lowest first): a module imports only from its own layer
  or a lower one, and ``import sparselqg`` loads neither the application nor any
  heavy library;
- no import cycle among the package's modules;
- no private name (``_x``, not a dunder) taken from another module of the package
  (a private *module* such as ``_compiled.lasso`` may be imported, its private
  names not);
- nothing below the studies imports plotting, cluster or progress code;
- no file of the mathematics layer over :data:`MAX_FILE_LINES` lines, no function
  anywhere over :data:`MAX_FUNCTION_LINES` lines;
- ``engine=``, not ``compiled=``, in every public signature.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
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

#: Plotting, cluster and progress libraries: the studies' business, never a lower layer's.
STUDIES_ONLY = ("matplotlib", "dask", "distributed", "tqdm")

#: Functions that import the module named by their first argument (a string).
IMPORTING_CALLS = {"import_module", "__import__", "require", "available"}

MAX_FILE_LINES = 600
#: A function's length: its ``def`` line to its last line, its docstring left out
#: (a numpydoc docstring documents, it does not make the function do more).
MAX_FUNCTION_LINES = 80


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
TREES = {module: ast.parse(path.read_text(encoding="utf-8"), str(path))
         for module, path in MODULES.items()}


def where(module: str, line: int) -> str:
    return f"{MODULES[module].relative_to(PACKAGE.parent)}:{line}"


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def in_package(name: str) -> bool:
    return name == "sparselqg" or name.startswith("sparselqg.")


@dataclass(frozen=True)
class Import:
    """One imported module: ``names`` are the names taken from it that are not
    themselves modules (empty for ``import x`` and for a module taken by ``from``)."""

    line: int
    target: str
    names: tuple[str, ...] = ()


def absolute_base(module: str, node: ast.ImportFrom) -> str:
    """The module a ``from ... import`` names, relative levels resolved."""
    if not node.level:
        return node.module or ""
    anchor = module.split(".")
    anchor = anchor[:len(anchor) - node.level + (MODULES[module].name == "__init__.py")]
    return ".".join([*anchor, *([node.module] if node.module else [])])


def imports(module: str) -> Iterator[Import]:
    """Every module the source of ``module`` imports (inside the package or not), each
    ``from x import a, b`` split into the submodules it takes and the names it takes."""
    for node in ast.walk(TREES[module]):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(node.lineno, alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = absolute_base(module, node)
            names = []
            for alias in node.names:
                if f"{base}.{alias.name}" in MODULES:
                    yield Import(node.lineno, f"{base}.{alias.name}")
                else:
                    names.append(alias.name)
            if names:
                yield Import(node.lineno, base, tuple(names))
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None)) in IMPORTING_CALLS):
            yield Import(node.lineno, node.args[0].value)


def imported_modules(module: str, path: Path | None = None) -> Iterator[tuple[int, str]]:
    """(line, module of the package) for every import in the module's source."""
    for item in imports(module):
        if in_package(item.target):
            yield item.line, item.target


def import_graph() -> dict[str, dict[str, int]]:
    """Module -> {imported module of the package: the first line importing it}."""
    graph: dict[str, dict[str, int]] = {module: {} for module in MODULES}
    for module in MODULES:
        for line, target in imported_modules(module):
            if target in MODULES and target != module:
                graph[module].setdefault(target, line)
    return graph


def strongly_connected(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of ``graph`` (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            successor = next(successors, None)
            if successor is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while not component or component[-1] != node:
                        component.append(stack.pop())
                        on_stack.discard(component[-1])
                    components.append(sorted(component))
            elif successor not in index:
                index[successor] = low[successor] = len(index)
                stack.append(successor)
                on_stack.add(successor)
                work.append((successor, iter(graph[successor])))
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
    return components


def shortest_cycle(graph: dict[str, dict[str, int]], start: str, within: set[str]) -> list[str]:
    """A shortest path start -> ... -> start inside ``within`` (breadth first)."""
    came_from = {start: start}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for successor in graph[node]:
                if successor == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [*reversed(path), start]
                if successor in within and successor not in came_from:
                    came_from[successor] = node
                    following.append(successor)
        frontier = following
    raise AssertionError(f"{start} lies on no cycle")


def describe_cycle(graph: dict[str, dict[str, int]], component: list[str]) -> str:
    cycle = shortest_cycle(graph, component[0], set(component))
    steps = [f"    {a} -> {b} ({where(a, graph[a][b])})"
             for a, b in zip(cycle[:-1], cycle[1:], strict=True)]
    return "\n".join([f"cycle among {component}:", *steps])


def functions(tree: ast.AST) -> Iterator[tuple[list[str], ast.FunctionDef]]:
    """(the names of the enclosing classes and functions, the def) for every function."""
    def walk(node: ast.AST, outer: list[str]
             ) -> Iterator[tuple[list[str], ast.FunctionDef]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield outer, child
                yield from walk(child, [*outer, child.name])
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, [*outer, child.name])
            else:
                yield from walk(child, outer)
    yield from walk(tree, [])


def length(function: ast.FunctionDef) -> int:
    """Lines from the ``def`` to the function's end, less the docstring's."""
    lines = function.end_lineno - function.lineno + 1
    first = function.body[0]
    if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
            and isinstance(first.value.value, str)):
        lines -= first.end_lineno - first.lineno + 1
    return lines


def test_the_table_names_what_the_package_holds():
    held = {path.relative_to(PACKAGE).parts[0].removesuffix(".py") for path in MODULES.values()}
    assert {"studies", "scenarios", "lasso", "design"} <= held
    named = set().union(*LAYERS.values())
    assert named <= held, sorted(named - held)


def test_no_import_goes_to_a_higher_layer():
    offences = []
    for module in MODULES:
        for line, target in imported_modules(module):
            if RANK[layer_of(target)] > RANK[layer_of(module)]:
                offences.append(f"{where(module, line)}: {module} ({layer_of(module)}) "
                                f"imports {target} ({layer_of(target)})")
    assert not offences, "\n".join(offences)


def test_the_mathematics_never_imports_the_application():
    offences = [f"{where(module, line)}: {module} imports {target}"
                for module in MODULES if layer_of(module) == "mathematics"
                for line, target in imported_modules(module)
                if layer_of(target) in ("studies", "cli")]
    assert not offences, "\n".join(offences)


def test_import_sparselqg_loads_neither_the_application_nor_heavy_libraries():
    probe = ("import json, sys\nimport sparselqg\n"
             f"print(json.dumps(sorted({{m for m in sys.modules for n in {NOT_AT_IMPORT!r} "
             "if m == n or m.startswith(n + '.')})))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True)
    assert json.loads(out.stdout) == []


def test_no_import_cycle_among_the_modules():
    graph = import_graph()
    cycles = [describe_cycle(graph, component) for component in strongly_connected(graph)
              if len(component) > 1]
    assert not cycles, "\n".join(cycles)


def test_no_private_name_is_taken_from_another_module():
    offences = []
    for module in MODULES:
        bound = {}  # a local name -> the module of the package it names
        for node in ast.walk(TREES[module]):
            if isinstance(node, ast.ImportFrom):
                base = absolute_base(module, node)
                bound.update((alias.asname or alias.name, f"{base}.{alias.name}")
                             for alias in node.names if f"{base}.{alias.name}" in MODULES)
            elif isinstance(node, ast.Import):
                bound.update((alias.asname, alias.name) for alias in node.names
                             if alias.asname and alias.name in MODULES)
        for item in imports(module):
            offences += [f"{where(module, item.line)}: {module} imports {name} from {item.target}"
                         for name in item.names if in_package(item.target) and is_private(name)]
        for node in ast.walk(TREES[module]):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in bound and is_private(node.attr)
                    and f"{bound[node.value.id]}.{node.attr}" not in MODULES):
                offences.append(f"{where(module, node.lineno)}: {module} uses "
                                f"{node.value.id}.{node.attr} of {bound[node.value.id]}")
    assert not offences, "\n".join(offences)


def test_no_plotting_cluster_or_progress_import_below_the_studies():
    offences = [f"{where(module, item.line)}: {module} ({layer_of(module)}) imports {item.target}"
                for module in MODULES if RANK[layer_of(module)] < RANK["studies"]
                for item in imports(module) if item.target.split(".")[0] in STUDIES_ONLY]
    assert not offences, "\n".join(offences)


def test_no_file_of_the_mathematics_layer_is_over_600_lines():
    offences = [f"{path.relative_to(PACKAGE.parent)}: {lines} lines"
                for module, path in MODULES.items() if layer_of(module) == "mathematics"
                if (lines := len(path.read_text(encoding="utf-8").splitlines())) > MAX_FILE_LINES]
    assert not offences, "\n".join(offences)


def test_no_function_is_over_80_lines():
    offences = [f"{where(module, function.lineno)}: {'.'.join([*outer, function.name])} "
                f"{length(function)} lines"
                for module, tree in TREES.items() for outer, function in functions(tree)
                if length(function) > MAX_FUNCTION_LINES]
    assert not offences, "\n".join(offences)


def test_no_public_signature_has_a_compiled_parameter():
    offences = []
    for module, tree in TREES.items():
        for outer, function in functions(tree):
            arguments = function.args
            parameters = [*arguments.posonlyargs, *arguments.args, *arguments.kwonlyargs]
            public = not any(map(is_private, [*outer, function.name]))
            if public and "compiled" in {parameter.arg for parameter in parameters}:
                offences.append(f"{where(module, function.lineno)}: "
                                f"{'.'.join([*outer, function.name])}(compiled=...)")
    assert not offences, "\n".join(offences)


def test_the_cycle_finder_names_each_cycle_and_nothing_else():
    graph = {"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3, "d": 4}, "d": {}, "e": {"d": 5}}
    components = [c for c in strongly_connected(graph) if len(c) > 1]
    assert components == [["a", "b", "c"]]
    assert shortest_cycle(graph, "b", {"a", "b", "c"}) == ["b", "c", "a", "b"]
