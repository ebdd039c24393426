"""Run the tests most exposed to round-off under every OpenBLAS kernel this processor runs.

``python tests/blas_kernels.py`` (``.ci/run`` runs it after the suite). numpy and
scipy ship OpenBLAS with every kernel built in and pick one for the processor;
``OPENBLAS_CORETYPE`` forces another. The kernels order their floating-point
operations differently, so the last bits of a product differ between them, and
the machines CI may run on pick different ones (SkylakeX on an Intel Xeon,
Haswell where the environment sets it on an AMD EPYC). An assertion that holds
on one kernel only (exact symmetry of a product, a message quoting a
round-off-dependent number) fails here, on the developer's own machine, before
it fails on another.

Each kernel the processor supports (its instruction sets read from
/proc/cpuinfo) runs the exposed test files (but the command-line cases of
docs/errors.md that round-off cannot reach: :func:`unexposed_cli_cases`) in a
fresh process, checked to have
loaded that kernel (threadpoolctl); the kernel the suite itself just ran with is
skipped unless ``--all`` is given; other arguments go to pytest (``-x``, ``-k
...``). Elsewhere (no /proc/cpuinfo, not OpenBLAS) the script says so and checks
nothing more. ``tests/test_blas_kernels.py``
checks the agreement across kernels that the results guarantee.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The files whose assertions round-off reaches first: stacked covariances and
#: their symmetry, messages about ill-conditioned problems, the lasso's decisions,
#: the designs' bits, the Monte Carlo's moments.
EXPOSED = ("tests/test_covariance.py", "tests/test_errors.py", "tests/test_lasso.py",
           "tests/test_design.py", "tests/test_simulate.py")

#: The test of tests/test_errors.py that runs each command-line case of docs/errors.md
#: in a process of its own (a second each, most of the exposed files' time).
CLI_TEST = "tests/test_errors.py::test_command_line_user_error_is_one_line_and_exit_2"

_NUMBER = re.compile(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?")

#: Each kernel and the instruction sets it needs (as /proc/cpuinfo names them).
KERNELS = {"Sandybridge": {"avx"}, "Haswell": {"avx2", "fma"},
           "SkylakeX": {"avx512f", "avx512dq", "avx512bw", "avx512vl", "avx512cd"}}


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The processor's instruction-set flags (empty where the file is not there)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def supported_kernels(flags: set[str]) -> list[str]:
    return [name for name, needs in KERNELS.items() if needs <= flags]


def loaded_kernel(kernel: str | None) -> str | None:
    """The OpenBLAS kernel a fresh process loads with OPENBLAS_CORETYPE=kernel
    (None: not OpenBLAS)."""
    code = ("import numpy, threadpoolctl\n"
            "arch = [i.get('architecture') for i in threadpoolctl.threadpool_info()"
            " if i['internal_api'] == 'openblas']\n"
            "print(arch[0] if arch else '')")
    found = subprocess.run([sys.executable, "-c", code], env=_environment(kernel),
                           capture_output=True, text=True, check=True).stdout.strip()
    return found or None


def computes_a_number(message: str, argv: Iterable[str]) -> bool:
    """Whether a command-line case's expected ``message`` quotes a number its ``argv``
    does not give: a number that the run computed (a ``{≈x}`` that round-off decides,
    a step, a size) or read from a file. Only such a message can change with the
    kernel; the others (a missing option, a folder that holds results, a misspelt
    key) are fixed words about the command line and the files."""
    given = set(_NUMBER.findall(" ".join(argv)))
    return not set(_NUMBER.findall(message.replace("{tmp}", ""))) <= given


def unexposed_cli_cases(cases: Iterable) -> list[str]:
    """The ids of the command-line cases (``error_cases.CliCase``) that round-off
    cannot reach (:func:`computes_a_number`): under the suite's own kernel only. Every
    in-process case runs under every kernel."""
    return [case.id for case in cases
            if not computes_a_number(case.message, [str(a) for a in case.argv])]


def _deselected() -> list[str]:
    """pytest's ``--deselect`` of each of :func:`unexposed_cli_cases`."""
    sys.path.insert(0, str(ROOT / "tests"))
    from error_cases import CLI_CASES

    return [arg for case in unexposed_cli_cases(CLI_CASES)
            for arg in ("--deselect", f"{CLI_TEST}[{case}]")]


def _environment(kernel: str | None) -> dict:
    env = dict(os.environ)
    if kernel is not None:
        env["OPENBLAS_CORETYPE"] = kernel
    return env


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.partition("\n")[0])
    parser.add_argument("--all", action="store_true",
                        help="also the kernel this environment picks (the suite's own)")
    args, pytest_args = parser.parse_known_args(argv)        # the rest goes to pytest
    kernels = supported_kernels(cpu_flags())
    current = loaded_kernel(os.environ.get("OPENBLAS_CORETYPE"))
    if current is None or not kernels:
        print("blas_kernels: not OpenBLAS on an x86 processor with /proc/cpuinfo: nothing to "
              "check here")
        return 0
    failed, deselected = [], _deselected()
    for kernel in kernels:
        if kernel.lower() == current.lower() and not args.all:
            print(f"blas_kernels: {kernel}: the suite's own kernel, already run")
            continue
        loaded = loaded_kernel(kernel)
        if loaded is None or loaded.lower() != kernel.lower():
            print(f"blas_kernels: {kernel}: OpenBLAS loads {loaded} instead: skipped")
            continue
        print(f"blas_kernels: {kernel}: {' '.join(EXPOSED)}", flush=True)
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              *EXPOSED, *deselected, *pytest_args], cwd=ROOT,
                             env=_environment(kernel))
        if rc != 0:
            failed.append(kernel)
    if failed:
        print(f"blas_kernels: failed under {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
