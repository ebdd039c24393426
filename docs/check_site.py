"""Look at the built documentation site as a reader without a network would.

Build the site, then run this from the repository root::

    python -m sphinx -W --keep-going -q -b html docs docs/_build/html
    python docs/check_site.py [docs/_build/html] [--out site-check]

It needs Chromium (``apt-get install chromium``; the name ``chromium``,
``chromium-browser`` or ``google-chrome`` on the PATH, or ``CHROMIUM=/path``)
and nothing else beyond Python's standard library. It checks, and says which
page fails:

1. no page loads a script, a stylesheet, a font or an image from the network
   (every ``<script src>``, ``<link href>`` and ``<img src>`` is a file of the
   build): the site works offline, MathJax included;
2. in a headless Chromium whose every network request fails (a proxy that does
   not exist), the math of the method page and of an API page is typeset by
   MathJax (``mjx-container`` elements, no raw ``\\(`` left);
3. screenshots of the landing page, an API page and the gallery's nonlinear
   game, written to ``--out`` for a person to look at.

It is a script, not a test: the test suite runs where Chromium is not installed.
``tests/test_docs_site.py`` checks what needs no browser on a built site.
"""

from __future__ import annotations

import argparse
import html.parser
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

#: The pages whose math must be typeset, and the pages photographed.
MATH_PAGES = ("method.html", "api/generated/sparselqg.LQGame.html")
SCREENSHOTS = {"landing": "index.html", "api": "api/generated/sparselqg.LQGame.html",
               "gallery_nonlinear_game": "gallery/plot_08_nonlinear_game.html"}
#: Attributes that make the browser fetch something (an <a href> is only a link).
FETCHED = {"script": "src", "img": "src", "link": "href", "source": "src", "iframe": "src"}
REMOTE = re.compile(r"^(https?:)?//", re.I)


class _Fetched(html.parser.HTMLParser):
    """The URLs an HTML page makes the browser fetch."""

    def __init__(self):
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag, attrs):
        wanted = FETCHED.get(tag)
        values = dict(attrs)
        if wanted and values.get(wanted):
            self.urls.append(values[wanted])


def remote_fetches(site: Path) -> dict[str, list[str]]:
    """Page (relative to ``site``) -> the network URLs it fetches; empty: offline."""
    found = {}
    for page in sorted(site.rglob("*.html")):
        parser = _Fetched()
        parser.feed(page.read_text(encoding="utf-8", errors="replace"))
        remote = [url for url in parser.urls if REMOTE.match(url)]
        if remote:
            found[str(page.relative_to(site))] = remote
    return found


def chromium() -> str:
    for name in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    raise SystemExit("check_site: Chromium not found: apt-get install chromium, or set "
                     "CHROMIUM=/path/to/chrome")


def browse(browser: str, page: Path, *extra: str) -> subprocess.CompletedProcess:
    """Chromium, headless and offline (every request goes to a proxy that is not
    there), on ``page``, given time to run its scripts."""
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [browser, "--headless=new", "--no-sandbox", "--disable-gpu",
             f"--user-data-dir={profile}", "--proxy-server=http://127.0.0.1:9",
             "--proxy-bypass-list=<-loopback>", "--allow-file-access-from-files",
             "--virtual-time-budget=20000", "--hide-scrollbars", *extra, page.as_uri()],
            capture_output=True, text=True, timeout=180)


def typeset(browser: str, page: Path) -> str | None:
    """None where the page's math is typeset once its scripts ran; else what is wrong."""
    source = page.read_text(encoding="utf-8")
    expected = source.count('class="math notranslate nohighlight"')
    if expected == 0:
        return "holds no math to check"
    dom = browse(browser, page, "--dump-dom").stdout
    rendered = dom.count("<mjx-container")
    raw = len(re.findall(r'class="math notranslate nohighlight">\s*\\[(\[]', dom))
    if rendered < expected or raw:
        return (f"{rendered} of {expected} formulas typeset, {raw} left as raw TeX "
                "(is MathJax served from the build?)")
    return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("site", nargs="?", default="docs/_build/html", type=Path,
                        help="the built site (default: docs/_build/html)")
    parser.add_argument("--out", type=Path, default=Path("site-check"), metavar="DIR",
                        help="where the screenshots go (default: site-check)")
    args = parser.parse_args(argv)
    if not (args.site / "index.html").is_file():
        raise SystemExit(f"check_site: {args.site} holds no built site (index.html): build "
                         "it first")
    failures = [f"{page} fetches from the network: {', '.join(urls)}"
                for page, urls in remote_fetches(args.site).items()]
    browser = chromium()
    for name in MATH_PAGES:
        problem = typeset(browser, args.site / name)
        if problem:
            failures.append(f"{name}: {problem}")
    args.out.mkdir(parents=True, exist_ok=True)
    for shot, name in SCREENSHOTS.items():
        target = (args.out / f"{shot}.png").resolve()
        browse(browser, args.site / name, f"--screenshot={target}", "--window-size=1400,1800")
        if not target.is_file() or target.stat().st_size == 0:
            failures.append(f"{name}: no screenshot was taken")
        else:
            print(f"check_site: {name} -> {target}")
    for failure in failures:
        print(f"check_site: {failure}", file=sys.stderr)
    print(f"check_site: {'FAILED' if failures else 'ok'}: offline fetches, math on "
          f"{len(MATH_PAGES)} pages, {len(SCREENSHOTS)} screenshots")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
