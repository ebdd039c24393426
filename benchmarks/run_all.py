"""Run every benchmark in this folder, one after another, and print their reports.

Each benchmark measures its reference in the same run and prints ratios; the
numbers recorded in BENCHMARKS.md come from this command.

Run ``python benchmarks/run_all.py [--quick]`` (``--quick`` shrinks the swarm
to 20 robots so that the whole run takes a few minutes).
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def benchmarks(quick: bool) -> list[list[str]]:
    swarm = ["--robots", "20"] if quick else ["--robots", "50"]
    return [["bench_import.py"], ["bench_nash.py"], ["bench_lasso.py"], ["bench_design.py"],
            ["bench_propagation.py"], ["bench_simulate.py"], ["bench_swarm.py", *swarm]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(f"# {time.strftime('%Y-%m-%d')}, {platform.node()}, {platform.processor() or ''} "
          f"{platform.machine()}, Python {platform.python_version()}")
    failed = []
    for command in benchmarks(args.quick):
        script = HERE / command[0]
        if not script.exists():
            continue
        print(f"\n## {' '.join(command)}", flush=True)
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-W", "ignore", str(script), *command[1:]])
        print(f"({time.perf_counter() - start:.0f} s)", flush=True)
        if proc.returncode != 0:
            failed.append(command[0])
    if failed:
        raise SystemExit(f"failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
