"""The core install, as a user gets it (issue 32, item 1): build the wheel, install
it without extras into a fresh virtual environment (no system site packages), and
run there the README's library snippet with engine="auto" (numpy engine: numba is
not installed), a design saved, read back and run online, and the command line
from the wheel alone (``sparselqg run formation``, figures skipped without
matplotlib). Prints each step's time; exits non-zero at the first failure.

    python tests/core_install.py [--keep DIR]

pip uses the package index this machine is configured with (the wheel's build
needs setuptools from it, in pip's isolated build environment).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_optional import CORE_SNIPPET, NOT_CORE  # noqa: E402

#: What the command line prints, checked line by line (the numbers are the summary's).
FIGURES_SKIPPED = ("sparselqg: warning: figures skipped: matplotlib is not installed (the "
                   "numbers are written); pip install 'sparselqg[plots]' draws them")


def step(what: str, command: list, **kwargs) -> subprocess.CompletedProcess:
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, **kwargs)
    print(f"{time.perf_counter() - start:6.1f} s  {what}", flush=True)
    if done.returncode != 0:
        sys.exit(f"core_install: {what} failed ({done.returncode}):\n{done.stdout}{done.stderr}")
    return done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", metavar="DIR", default=None,
                        help="work in DIR and keep it (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="sparselqg-core-") as temporary:
        work = Path(args.keep or temporary)
        work.mkdir(parents=True, exist_ok=True)
        dist, env, run_in = work / "dist", work / "venv", work / "run"
        run_in.mkdir(exist_ok=True)
        step("build the wheel", [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                                 "-w", str(dist), str(ROOT)])
        wheel = max(dist.glob("sparselqg-*.whl"), key=lambda p: p.stat().st_mtime)
        start = time.perf_counter()
        venv.create(env, with_pip=True, system_site_packages=False)
        print(f"{time.perf_counter() - start:6.1f} s  a fresh virtual environment", flush=True)
        python = env / ("Scripts" if sys.platform == "win32" else "bin") / "python"
        step("install the wheel without extras", [str(python), "-m", "pip", "install", "-q",
                                                  str(wheel)])
        absent = step("the extras are absent", [str(python), "-c", (
            "import importlib.util as u; print(sorted(m for m in "
            f"{sorted(NOT_CORE)!r} if u.find_spec(m)))")]).stdout.strip()
        if absent != "[]":
            sys.exit(f"core_install: the core install holds {absent}")
        out = step("the library snippet, engine='auto', save, load_design, AgentEstimator",
                   [str(python), "-c", CORE_SNIPPET, str(work / "d.npz")], cwd=run_in)
        if "ENGINE numpy" not in out.stdout or "sparselqg[fast]" not in out.stdout:
            sys.exit(f"core_install: unexpected output:\n{out.stdout}")
        sparselqg = python.parent / "sparselqg"
        listed = step("sparselqg scenarios", [str(sparselqg), "scenarios"], cwd=run_in)
        if not listed.stdout.startswith("formation "):
            sys.exit(f"core_install: unexpected list:\n{listed.stdout}")
        ran = step("sparselqg run formation (from the wheel alone)",
                   [str(sparselqg), "run", "formation", "--out", "formation"], cwd=run_in)
        said = ran.stderr.splitlines()
        if FIGURES_SKIPPED not in said or not (run_in / "formation" / "summary.json").is_file():
            sys.exit(f"core_install: unexpected run:\n{ran.stdout}{ran.stderr}")
        print(ran.stdout + ran.stderr, end="")
        print("core_install: the core install works")


if __name__ == "__main__":
    main()
