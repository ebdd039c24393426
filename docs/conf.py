"""Sphinx configuration of sparselqg's documentation site.

Build it from the repository root (warnings are errors)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

The Markdown pages are read by MyST, the API reference is generated from the
numpydoc docstrings (autosummary stubs in ``api/generated``), and the scripts of
``examples/gallery`` are run by sphinx-gallery into ``gallery/``; both generated
folders are ignored by git. The site needs no network: MathJax is served from the
build (the ``sphinx-mathjax-offline`` package copies it into ``_static/mathjax``),
and the command-line reference is generated from ``sparselqg.cli.build_parser``
(sphinx-argparse). ``docs/check_site.py`` looks at the built site in a headless
browser.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
import weakref
from pathlib import Path

from numpydoc.xref import DEFAULT_LINKS

import sparselqg
import sparselqg.errors

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("MPLBACKEND", "Agg")       # the gallery draws without a display

project = "sparselqg"
author = "the sparselqg authors"
copyright = "2026, the sparselqg authors"
release = sparselqg.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",           # MathJax 3 from the build, not from a CDN
    "sphinxarg.ext",                    # cli.md: the parsers' own help
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["api/_templates"]
exclude_patterns = ["_build", "api/_templates", "gallery/*.ipynb", "gallery/*.py",
                    "gallery/*.zip"]

# Two kinds of warning are left out, both about the Markdown pages as they are:
# compare.md goes from its title (H1) to H3, and scenarios.md shows a TOML
# template with [[...]] placeholders, which Pygments cannot lex (shown plain).
suppress_warnings = ["myst.header", "misc.highlighting_failure"]

# --------------------------------------------------------------------- API reference
autosummary_generate = True
autosummary_imported_members = False
autodoc_member_order = "bysource"
numpydoc_show_class_members = False        # the class template lists members once
numpydoc_class_members_toctree = False
# Types in Parameters, Returns and Raises link to their pages: the package's own
# classes and errors by name; every other word of a type stays plain text.
numpydoc_xref_param_type = True
numpydoc_xref_ignore = "all"
numpydoc_xref_aliases = {
    # numpydoc's own aliases of Python's and numpy's names point into their sites
    # (intersphinx, which needs the network): here they stay plain words
    **{word: word for word in DEFAULT_LINKS},
    **{name: f"sparselqg.{name}" for name in sparselqg.__all__
       if isinstance(getattr(sparselqg, name), type)},
    **{name: f"sparselqg.errors.{name}" for name in sparselqg.errors.__all__},
    "NonlinearScenario": "sparselqg.nonlinear.scenarios.NonlinearScenario",
    "Scenario": "sparselqg.scenarios.Scenario",
    "Problem": "sparselqg.problem.Problem",
}

# --------------------------------------------------------------------- Markdown pages
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3

# --------------------------------------------------------------------- the gallery
_SHOWN_FIGURES: weakref.WeakSet = weakref.WeakSet()


def returned_figures(block, block_vars, gallery_conf):
    """The figures of :mod:`sparselqg.studies.plots`, which are made outside pyplot
    (a notebook shows the returned Figure, and no window opens): every such Figure
    that an example's variables hold after a block is shown once, after it. Runs
    before sphinx-gallery's pyplot scraper, whose figures it marks as shown."""
    from matplotlib._pylab_helpers import Gcf
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst

    _SHOWN_FIGURES.update(manager.canvas.figure for manager in Gcf.get_all_fig_managers())
    shown = []
    for value in list(block_vars["example_globals"].values()):
        if isinstance(value, Figure) and value not in _SHOWN_FIGURES:
            path = next(block_vars["image_path_iterator"])
            value.savefig(path)
            _SHOWN_FIGURES.add(value)
            shown.append(figure_rst([path], gallery_conf["src_dir"]))
    return "".join(shown)


sphinx_gallery_conf = {
    # by name, so that Sphinx can cache the configuration (this file is importable
    # as ``conf``: its folder is on sys.path)
    "image_scrapers": ("conf.returned_figures", "matplotlib"),
    "examples_dirs": str(ROOT / "examples" / "gallery"),
    "gallery_dirs": "gallery",
    "filename_pattern": r".*\.py$",          # every example runs (none is only shown)
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "reference_url": {"sparselqg": None},    # the examples' code links to the API pages
    "doc_module": ("sparselqg",),
    "backreferences_dir": "api/generated/backreferences",
    "matplotlib_animations": False,
    "remove_config_comments": True,
    # the execution-times pages load jQuery and DataTables from CDNs: the site
    # must work offline (check_site.py)
    "write_computation_times": False,
}

# --------------------------------------------------------------------- the site
html_theme = "pydata_sphinx_theme"
html_title = f"sparselqg {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "header_links_before_dropdown": 5,
}
# The left sidebar lists the whole site (the theme's section navigation was empty
# on every page without sub-pages): docs/api/_templates/site-nav.html.
html_sidebars = {"**": ["site-nav"]}
html_static_path: list[str] = []


def _imported(dotted: str):
    """The object a dotted name stands for (the longest importable module, then
    attributes), or None."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attribute in parts[cut:]:
                obj = getattr(obj, attribute)
        except AttributeError:
            return None
        return obj
    return None


def _resolve_documented(app, env, node, contnode):
    """Resolve a Python cross-reference that Sphinx could not: one that names an
    object without its module (``:class:`LQGame``` in any docstring), or by the
    module that defines it (``sparselqg.nonlinear.ilq.ILQResult``), to the page
    where the object is documented, the shallowest name first
    (``sparselqg.LQGame`` before ``sparselqg.game.LQGame``)."""
    from sphinx.util.nodes import make_refnode

    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    domain = env.get_domain("py")
    last = target.rpartition(".")[2]
    same_name = [name for name in domain.objects if name.rpartition(".")[2] == last]
    names = [name for name in same_name if name == target or name.endswith("." + target)]
    if not names and "." in target:
        obj = _imported(target)
        names = [name for name in same_name if obj is not None and _imported(name) is obj]
    if not names:
        return None
    best = min(names, key=lambda name: (name.count("."), name))
    entry = domain.objects[best]
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id,
                        contnode, best)


def _skip_tuple_fields(app, what, name, obj, skip, options):
    """A NamedTuple's fields are documented in its Attributes section already; their
    own docstrings only say "Alias for field number k"."""
    if (getattr(obj, "__doc__", None) or "").startswith("Alias for field number"):
        return True
    return None


# --------------------------------------------------------------------- links in the API text
#: A docstring's mention of a page (``docs/penalty.md``) or a decision
#: (``decision 46``), outside inline literals: the docstrings stay plain text for
#: ``help()``, the site links them.
_PAGE = re.compile(r"\bdocs/(?!decisions\.md)([a-z_]+)\.md\b")
_DECISION = re.compile(r"\b([Dd]ecision) (\d+)\b")
_LITERAL = re.compile(r"(``.+?``|`[^`]+`_?)")
_DECISIONS_DOC = "decisions"


def _link_mentions(app, what, name, obj, options, lines):
    """Turn the mentions of :data:`_PAGE` and :data:`_DECISION` in a docstring into
    a ``:doc:`` and a ``:ref:`` (to the anchor :func:`_number_decisions` adds)."""
    pages = app.env.found_docs                  # docs/X.md is the page X at the root
    for k, line in enumerate(lines):
        parts = _LITERAL.split(line)
        for j in range(0, len(parts), 2):           # the even parts are outside literals
            parts[j] = _PAGE.sub(lambda m: f":doc:`{m.group(0)} </{m.group(1)}>`"
                                 if m.group(1) in pages else m.group(0), parts[j])
            parts[j] = _DECISION.sub(r":ref:`\1 \2 <decision-\2>`", parts[j])
            parts[j] = parts[j].replace("docs/decisions.md", ":doc:`docs/decisions.md "
                                        f"</{_DECISIONS_DOC}>`")
        lines[k] = "".join(parts)


def _number_decisions(app, doctree):
    """Give each numbered decision of decisions.md the anchor ``decision-N`` (a
    label, so that ``:ref:`decision-46``` resolves), the page itself unchanged."""
    from docutils import nodes

    if app.env.docname != _DECISIONS_DOC:
        return
    std = app.env.get_domain("std")
    for listing in doctree.findall(nodes.enumerated_list):
        for number, item in enumerate(listing.children, start=listing.get("start", 1)):
            label = f"decision-{number}"
            item["ids"].append(label)
            std.anonlabels[label] = (_DECISIONS_DOC, label)
            std.labels[label] = (_DECISIONS_DOC, label, f"decision {number}")


def setup(app):
    app.connect("missing-reference", _resolve_documented)
    app.connect("autodoc-skip-member", _skip_tuple_fields)
    app.connect("autodoc-process-docstring", _link_mentions, priority=600)
    app.connect("doctree-read", _number_decisions)
