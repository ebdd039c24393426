"""The documentation site: every public name has a page in the API reference.

The pages list their names by hand (``docs/api/*.rst``, autosummary directives):
these tests compare those lists with ``__all__`` of ``sparselqg`` and of every
public module, so a name added to the package without a page, or a page left
behind by a removed name, fails here rather than silently in the site. The site
itself is built by CI (``python -m sphinx -W --keep-going -b html docs
docs/_build/html``).
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import tomllib
from pathlib import Path

import pytest

import sparselqg

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"

#: Every public module: no part of its name starts with an underscore.
PUBLIC_MODULES = sorted(
    info.name for info in pkgutil.walk_packages(sparselqg.__path__, "sparselqg.")
    if not any(part.startswith("_") for part in info.name.split(".")[1:]))


def autosummary_entries(page: Path) -> list[tuple[str, bool]]:
    """(entry, has its own page) for every entry of every autosummary directive of
    an rst page; an entry has its own page when its directive has ``:toctree:``."""
    entries, in_directive, own = [], False, False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith(".. autosummary::"):
            in_directive, own = True, False
        elif in_directive and line.strip().startswith(":toctree:"):
            own = True
        elif in_directive and line.startswith("   ") and line.strip():
            entries.append((line.strip(), own))
        elif in_directive and line.strip() and not line.startswith(" "):
            in_directive = False
    return entries


def resolve(dotted: str):
    """The object a full dotted name stands for (the attribute of its parent module,
    so ``sparselqg.simulate`` is the function, not the module)."""
    parent, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(parent), name)


def full_name(entry: str, module: str) -> str:
    """An entry's full name: ``~sparselqg.X`` is written in full, ``X`` is in the
    page's module."""
    return entry[1:] if entry.startswith("~") else f"{module}.{entry}"


def page_of(module: str) -> Path:
    return API / ("index.rst" if module == "sparselqg" else f"{module}.rst")


def listed(module: str) -> dict[str, bool]:
    """Full name -> has its own page, for every entry of a module's page."""
    return {full_name(entry, module): own for entry, own in autosummary_entries(page_of(module))}


def documented() -> set[str]:
    """Every full name that has its own page, over all pages (a missing page is
    reported by the first test)."""
    return {name for module in ["sparselqg", *PUBLIC_MODULES] if page_of(module).exists()
            for name, own in listed(module).items() if own}


def test_every_public_module_has_a_page_in_the_reference():
    index = (API / "index.rst").read_text(encoding="utf-8")
    toctree = set(re.findall(r"^   (sparselqg[\w.]*)$", index, flags=re.MULTILINE))
    missing = [module for module in PUBLIC_MODULES if not page_of(module).exists()]
    assert not missing, f"modules without a page in docs/api: {missing}"
    assert set(PUBLIC_MODULES) <= toctree, sorted(set(PUBLIC_MODULES) - toctree)
    stale = {path.stem for path in API.glob("sparselqg*.rst")} - set(PUBLIC_MODULES)
    assert not stale, f"pages of modules that are gone: {sorted(stale)}"


@pytest.mark.parametrize("module", ["sparselqg", *PUBLIC_MODULES])
def test_every_name_of_a_module_is_on_its_page(module):
    names = list(getattr(importlib.import_module(module), "__all__", ()))
    entries = listed(module)
    by_last = {name.rpartition(".")[2]: name for name in entries}
    missing = [name for name in names if name not in by_last]
    assert not missing, f"{page_of(module).name} lists no entry for {missing}"
    stale = sorted(set(by_last) - set(names))
    assert not stale, f"{page_of(module).name} lists names outside __all__: {stale}"
    mod = importlib.import_module(module)
    for name in names:
        assert resolve(by_last[name]) is getattr(mod, name), (module, name, by_last[name])


@pytest.mark.parametrize("module", ["sparselqg", *PUBLIC_MODULES])
def test_every_entry_links_to_a_page(module):
    """An entry without a page of its own points to the one page its object has."""
    pages = documented()
    for name, own in listed(module).items():
        if isinstance(resolve(name), type(sparselqg)):
            assert name in PUBLIC_MODULES, name             # a module: its own page
        else:
            assert own or name in pages, f"{page_of(module).name}: {name} has no page"


def test_the_readme_test_command_runs_the_docstring_examples():
    pytest_table = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]
    options = pytest_table["ini_options"]
    assert "--doctest-modules" in options["addopts"].split()
    assert "src" in options["testpaths"]
