"""The documentation site shows what it says, offline (issue 32, item 4).

Three kinds of check: the site's configuration (MathJax served from the build,
the mentions of docs/*.md and of decisions in the docstrings made links, the
whole site in the sidebar); the gallery's scripts (every figure drawn in the
block that makes it, no stray repr printed) and Fig. 2's panel titles inside the
figure; and, where a built site is there (``docs/_build/html``, or
``SPARSELQG_SITE``; set ``SPARSELQG_SITE`` to make its absence a failure, as CI
does after the build), that no page fetches anything from the network and the
gallery's nonlinear game draws its path. ``docs/check_site.py`` looks at the
site in a headless browser.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
GALLERY = ROOT / "examples" / "gallery"


def load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def conf():
    """docs/conf.py as a module (it imports sparselqg and numpydoc, not Sphinx's app)."""
    pytest.importorskip("numpydoc")
    return load("sparselqg_docs_conf", DOCS / "conf.py")


# --------------------------------------------------------------------- configuration

def test_math_is_served_from_the_build_not_a_cdn(conf):
    assert "sphinx-mathjax-offline" in conf.extensions
    spec = importlib.util.find_spec("sphinx-mathjax-offline")
    if spec is None:
        pytest.skip("sphinx-mathjax-offline (the docs extra) is not installed")
    served = Path(spec.origin).parent / "static" / "mathjax" / "tex-chtml.js"
    assert served.is_file()


def test_mentions_of_pages_and_decisions_become_links(conf):
    app = SimpleNamespace(env=SimpleNamespace(found_docs={"nonlinear", "penalty", "decisions",
                                                          "api/index"}))
    lines = ["Switched to float64 (docs/nonlinear.md); see decision 46 and",
             "docs/decisions.md, decision 61; ``docs/penalty.md`` stays literal, and",
             "docs/unknown.md, which is no page, stays text."]
    conf._link_mentions(app, "function", "f", None, {}, lines)
    assert lines == [
        "Switched to float64 (:doc:`docs/nonlinear.md </nonlinear>`); see "
        ":ref:`decision 46 <decision-46>` and",
        ":doc:`docs/decisions.md </decisions>`, :ref:`decision 61 <decision-61>`; "
        "``docs/penalty.md`` stays literal, and",
        "docs/unknown.md, which is no page, stays text."]


def test_every_page_has_the_site_in_its_sidebar(conf):
    assert conf.html_sidebars == {"**": ["site-nav"]}
    template = (DOCS / "api" / "_templates" / "site-nav.html").read_text(encoding="utf-8")
    assert 'generate_toctree_html("sidebar", startdepth=0' in template


def test_the_command_line_page_is_generated_from_the_parsers(conf):
    assert "sphinxarg.ext" in conf.extensions
    page = (DOCS / "cli.md").read_text(encoding="utf-8")
    assert ":module: sparselqg.cli" in page and ":func: build_parser" in page
    assert "cli" in (DOCS / "index.md").read_text(encoding="utf-8").split()


# --------------------------------------------------------------------- the gallery

def blocks(path: Path) -> list[ast.Module]:
    """The code blocks of a gallery script, as sphinx-gallery cuts them (at ``# %%``)."""
    source = path.read_text(encoding="utf-8")
    return [ast.parse(part) for part in re.split(r"^# %%.*$", source, flags=re.M)]


def figure_names(block: ast.Module) -> set[str]:
    """The names a block binds to what ``plt.subplots`` or ``plt.figure`` returns."""
    names = set()
    for node in ast.walk(block):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and \
                getattr(node.value.func, "attr", "") in ("subplots", "figure"):
            names |= {n.id for target in node.targets for n in ast.walk(target)
                      if isinstance(n, ast.Name)}
    return names


#: Methods of matplotlib's axes whose value sphinx-gallery would print as a stray repr.
DRAWING = re.compile(r"^(set_[xy]label|set_title|set_[xy]lim|suptitle|plot|semilog[xy]|loglog"
                     r"|scatter|bar|barh|hist|imshow|legend|text|annotate|ax[hv](line|span))$")


@pytest.mark.parametrize("script", sorted(GALLERY.glob("plot_*.py")), ids=lambda p: p.stem)
def test_a_gallery_figure_is_drawn_in_the_block_that_makes_it(script):
    """sphinx-gallery shows a pyplot figure at the end of the block that makes it,
    and prints the value of a block's last expression: a panel drawn in a later
    block was shown empty, and a block ending on ``ax.set_ylabel(...)`` printed
    ``Text(...)`` (the nonlinear game's, issue 32)."""
    parts = blocks(script)
    for k, block in enumerate(parts):
        made = figure_names(block)
        for later in parts[k + 1:]:
            remade = figure_names(later)        # a new figure under the same name
            used = {n.id for n in ast.walk(later) if isinstance(n, ast.Name)} & made - remade
            assert not used, f"{script.name}: {sorted(used)} drawn after the block that made it"
            made -= remade
        last = block.body[-1] if block.body else None
        if isinstance(last, ast.Expr) and isinstance(last.value, ast.Call):
            name = getattr(last.value.func, "attr", "")
            assert not DRAWING.match(name), f"{script.name}: a block ends on .{name}(...)"


def test_fig2_panel_titles_stay_inside_the_figure():
    """The paper's case names in three panels: "(c) adaptive (L1 = 1000, L2 = 250)"
    ran past the figure's right edge."""
    pytest.importorskip("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from sparselqg.studies import plots
    from sparselqg.studies.experiment import paper_cases

    rng = np.random.default_rng(4)
    labels = [label for label, _ in paper_cases().values()][1:]
    cases = {label: SimpleNamespace(used=[rng.random((13, 3)) < 0.5 for _ in range(3)],
                                    norm_post=rng.random((3, 13)) + 0.5) for label in labels}
    figure = plots.plot_sensor_usage(cases, [["R1", "R2", "R3"]] * 3, ["R1", "R2", "R3"], 0.1)
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    titles = [ax.title for ax in figure.axes if ax.get_title()]
    assert [t.get_text().replace("\n", " ") for t in titles] == \
        [f"({letter}) {label}" for letter, label in zip("abc", labels, strict=True)]
    for title in titles:
        box = title.get_window_extent(canvas.get_renderer())
        assert figure.bbox.x0 <= box.x0 and box.x1 <= figure.bbox.x1, title.get_text()


# --------------------------------------------------------------------- the built site

@pytest.fixture(scope="module")
def site() -> Path:
    path = Path(os.environ.get("SPARSELQG_SITE", DOCS / "_build" / "html"))
    if not (path / "index.html").is_file():
        if "SPARSELQG_SITE" in os.environ:
            pytest.fail(f"SPARSELQG_SITE={path} holds no built site")
        pytest.skip("the site is not built (python -m sphinx -b html docs docs/_build/html)")
    return path


@pytest.fixture(scope="module")
def check_site():
    return load("check_site", DOCS / "check_site.py")


def test_no_page_of_the_built_site_fetches_from_the_network(site, check_site):
    assert check_site.remote_fetches(site) == {}
    assert (site / "_static" / "mathjax" / "tex-chtml.js").is_file()
    assert re.search(r'<script [^>]*src="_static/mathjax/tex-chtml\.js[?"]',
                     (site / "method.html").read_text("utf-8"))


def test_the_built_site_links_the_docstrings_mentions(site):
    page = (site / "api" / "generated" / "sparselqg.design_estimator.html").read_text("utf-8")
    assert 'href="../../decisions.html#decision-46"' in page
    assert 'id="decision-46"' in (site / "decisions.html").read_text("utf-8")


def test_the_gallery_nonlinear_game_shows_its_path_and_no_stray_text(site):
    import matplotlib.image

    page = (site / "gallery" / "plot_08_nonlinear_game.html").read_text("utf-8")
    assert "Text(" not in page
    images = re.findall(r'src="(\.\./_images/sphx_glr_plot_08_nonlinear_game_\d+\.png)"', page)
    assert len(images) == 1
    image = matplotlib.image.imread(site / "gallery" / images[0])
    left = image[:, : image.shape[1] // 2, :3]
    # the path panel: a drawn line, not an empty white axes (a blank panel is a few
    # per cent of dark pixels: its frame and ticks)
    assert (left.mean(axis=2) < 0.8).mean() > 0.01

