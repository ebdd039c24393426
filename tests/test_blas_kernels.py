"""What the results guarantee across OpenBLAS kernels (docs/conventions.md,
"Bit for bit, and across machines"): on one machine and kernel, the same bits;
across kernels, the same sensor decisions and every number to AGREEMENT
relative. ``tests/blas_kernels.py`` runs the exposed tests under each kernel."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import sparselqg as sl
import test_errors
from blas_kernels import (
    CLI_TEST,
    KERNELS,
    computes_a_number,
    cpu_flags,
    loaded_kernel,
    supported_kernels,
    unexposed_cli_cases,
)
from error_cases import CLI_CASES, CliCase

#: The agreement of any two kernels' results, relative to the larger magnitude
#: (measured: 5e-16 on the paper's experiment, Haswell, SkylakeX and Sandybridge).
AGREEMENT = 1e-12


def test_the_kernels_are_read_off_the_processors_flags(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\n")
    assert supported_kernels(cpu_flags(cpuinfo)) == ["Sandybridge", "Haswell"]
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse2\n")
    assert supported_kernels(cpu_flags(cpuinfo)) == []
    assert cpu_flags(tmp_path / "absent") == set()
    assert supported_kernels(set().union(*KERNELS.values())) == list(KERNELS)


def test_a_command_line_case_runs_under_every_kernel_where_its_message_computes_a_number():
    """The cases that blas_kernels.py leaves to the suite's own kernel: those whose
    message quotes no number beyond the command line's; a new case is sorted by the
    same rule, so the list cannot go stale."""
    assert computes_a_number("agent 0 at t=0: cond {≈1.9e+15}", ["run", "s.toml"])
    assert computes_a_number("the Nash recursion overflows at t=1125", ["run", "s.toml"])
    assert not computes_a_number("argument --horizon: expected a positive integer, got 0",
                                 ["reproduce", "--horizon", "0"])
    assert not computes_a_number("--out {tmp}/old already holds results", ["run", "--out", "old"])
    cases = [CliCase("a", "", ("run", "--rollouts", "3"), "got 3"),
             CliCase("b", "", ("run",), "got {≈3.2}")]
    assert unexposed_cli_cases(cases) == ["a"]
    left_out = set(unexposed_cli_cases(CLI_CASES))
    rounded = {case.id for case in CLI_CASES if "{≈" in case.message}
    assert rounded and not rounded & left_out
    assert "cli-reproduce-holds" in left_out and "cli-outputs-unbounded" not in left_out
    # the test the left-out cases are deselected from (by node id) is that one
    file, _, name = CLI_TEST.partition("::")
    assert file == "tests/test_errors.py" and callable(getattr(test_errors, name))


def leaves(obj, path=""):
    """(path, value) of every number, string and flag of a JSON document."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from leaves(value, f"{path}/{key}")
    elif isinstance(obj, list):
        for k, value in enumerate(obj):
            yield from leaves(value, f"{path}[{k}]")
    else:
        yield path, obj


def differences(a, b) -> list[str]:
    """Where two summaries differ beyond AGREEMENT (floats) or at all (the rest)."""
    left, right = dict(leaves(a)), dict(leaves(b))
    if left.keys() != right.keys():
        return sorted(left.keys() ^ right.keys())
    out = []
    for key, x in left.items():
        y = right[key]
        if isinstance(x, float) and isinstance(y, float):
            if abs(x - y) > AGREEMENT * max(abs(x), abs(y)):
                out.append(f"{key}: {x!r} against {y!r}")
        elif x != y or type(x) is not type(y):
            out.append(f"{key}: {x!r} against {y!r}")
    return out


def test_differences_sees_a_change_beyond_the_agreement():
    base = {"a": [1.0, 2.0], "b": "x", "c": True}
    assert differences(base, {"a": [1.0 + 1e-15, 2.0], "b": "x", "c": True}) == []
    assert differences(base, {"a": [1.0 + 1e-9, 2.0], "b": "x", "c": True}) != []
    assert differences(base, {"a": [1.0, 2.0], "b": "x", "c": False}) != []
    assert differences(base, {"a": [1.0, 2.0], "b": "x"}) == ["/c"]


#: ``sparselqg reproduce ARGV`` with matplotlib hidden: the figures (four fifths of
#: the run's time, and compared by no test across kernels) are skipped, every number
#: and design is written as with them (test_cli.py checks the figures).
WITHOUT_FIGURES = ("import sys; sys.modules['matplotlib'] = None\n"
                   "from sparselqg.cli import main\n"
                   "sys.exit(main(['reproduce', *sys.argv[1:]]))")


@pytest.mark.slow
def test_the_paper_experiment_agrees_across_kernels(tmp_path):
    """`sparselqg reproduce` under each kernel the processor runs: the same
    decisions in every design, every number of summary.json within AGREEMENT."""
    kernels = [k for k in supported_kernels(cpu_flags())
               if (loaded_kernel(k) or "").lower() == k.lower()]
    if len(kernels) < 2:
        pytest.skip(f"fewer than two OpenBLAS kernels run here ({kernels})")
    results = {}
    for kernel in kernels:
        out = tmp_path / kernel
        env = {**os.environ, "OPENBLAS_CORETYPE": kernel}
        subprocess.run([sys.executable, "-c", WITHOUT_FIGURES, "--out", str(out),
                        "--rollouts", "200", "--quiet"], env=env, check=True,
                       capture_output=True, timeout=600)
        designs = {path.stem: sl.load_design(path).used for path in (out / "designs").iterdir()}
        results[kernel] = json.loads((out / "summary.json").read_text()), designs
    (first_summary, first_designs), *others = results.values()
    for kernel, (summary, designs) in zip(kernels[1:], others, strict=True):
        assert differences(first_summary, summary) == [], kernel
        assert designs.keys() == first_designs.keys()
        for case, used in designs.items():
            for mine, theirs in zip(used, first_designs[case], strict=True):
                np.testing.assert_array_equal(mine, theirs, err_msg=f"{kernel}: {case}")
