"""The lasso package's shape (issue 31): split by job, the compiled twin taking its
tolerances from the low module without a circle, one meaning per name, and a
short call chain from the public function to the iteration.

Tests sparselqg.lasso (the package) and its import lines; the mathematics is in
test_lasso.py, test_conditioning.py and test_compiled.py.
"""

from __future__ import annotations

import sys
from types import FrameType
from typing import Any

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_spd, zero_thresholds
from sparselqg import gains, lasso
from test_architecture import MODULES, import_graph, strongly_connected

PACKAGE = "sparselqg.lasso"
TWIN = "sparselqg._compiled.lasso"
LOW = "sparselqg.lasso.checks"

#: Where each public name lives: the package re-exports it from there.
HOMES = {
    "api": ("group_lasso_gain", "kkt_residual", "solve_step", "StepResult"),
    "native": ("solve_group_lasso", "solve_globalised", "LassoResult", "compiled"),
    "checks": ("check_residual", "KKT_TOL", "ACCEPT_TOL", "MAX_ITER", "CHECK_TOL",
               "ROUNDOFF_SHARE", "CLARABEL_ZERO", "CLARABEL_CHECK_TOL", "OBJECTIVE_RTOL"),
}


@pytest.mark.parametrize("module, names", HOMES.items())
def test_the_package_re_exports_each_name_from_its_module(module, names):
    home = getattr(lasso, module)
    for name in names:
        assert getattr(lasso, name) is getattr(home, name), name
        assert name in lasso.__all__, name
    assert sl.group_lasso_gain is lasso.group_lasso_gain


def test_the_compiled_twin_checks_with_the_python_solvers_tolerances():
    """One CHECK_TOL and one ROUNDOFF_SHARE: the objects of the low module."""
    pytest.importorskip("numba")
    from sparselqg._compiled import lasso as twin

    assert twin.CHECK_TOL is lasso.checks.CHECK_TOL
    assert twin.ROUNDOFF_SHARE is lasso.checks.ROUNDOFF_SHARE


def test_the_low_module_imports_no_solver_and_the_twin_only_the_low_module():
    graph = import_graph()
    package = {module for module in MODULES if module.startswith(PACKAGE + ".")}
    assert LOW in package
    assert not {target for target in graph[LOW] if target.startswith(PACKAGE)}
    assert TWIN not in graph[LOW]
    assert {target for target in graph[TWIN] if target.startswith(PACKAGE)} == {LOW}
    within = package | {PACKAGE, TWIN}
    circles = [c for c in strongly_connected(graph) if len(c) > 1 and set(c) & within]
    assert not circles


def test_each_residual_name_says_what_it_computes():
    """``kkt_residual`` takes the model (Σ, C, V), ``check_residual`` its M and S:
    the same number; the compiled twin of the check carries the check's name."""
    rng = np.random.default_rng(31)
    groups = [2, 3]
    Sigma, C, V = random_spd(rng, 4, cond=20.0), rng.standard_normal((5, 4)), np.eye(5)
    lam = 0.4 * zero_thresholds(Sigma, C, V, groups)
    M, S = gains.innovation(Sigma, C, V)
    K = lasso.group_lasso_gain(Sigma, C, V, groups, lam, engine="numpy")
    assert lasso.kkt_residual(K, Sigma, C, V, groups, lam) == lasso.check_residual(
        K, M, S, groups, lam)
    pytest.importorskip("numba")
    from sparselqg._compiled import lasso as twin

    assert not hasattr(twin, "kkt_residual")
    _, group_of_col = gains.group_layout(groups)
    assert twin.check_residual(K, M, S, group_of_col, lam, lasso.ROUNDOFF_SHARE) == \
        pytest.approx(lasso.check_residual(K, M, S, groups, lam), rel=1e-9, abs=1e-14)


def calls_above(function: str, run: Any) -> list[list[str]]:
    """For every call of ``function`` during ``run()``, the functions of the lasso
    package on the stack above it, outermost first."""
    chains = []

    def profile(frame: FrameType, event: str, arg: object) -> None:
        if event == "call" and frame.f_code.co_name == function:
            chain, caller = [], frame.f_back
            while caller is not None:
                if caller.f_globals.get("__name__", "").startswith(PACKAGE):
                    chain.append(caller.f_code.co_name)
                caller = caller.f_back
            chains.append(chain[::-1])

    sys.setprofile(profile)
    try:
        run()
    finally:
        sys.setprofile(None)
    return chains


def test_the_public_function_reaches_the_iteration_in_four_calls():
    """group_lasso_gain → solve_group_lasso (the engine) → solve_globalised (the
    check) → the run holding the iteration, which computes the groups' coupling Z:
    no layer that only forwards."""
    rng = np.random.default_rng(7)
    groups = [4, 4, 4]
    Sigma, C, V = random_spd(rng, 12, cond=30.0), np.eye(12), random_spd(rng, 12, cond=20.0)
    lam = 0.5 * zero_thresholds(Sigma, C, V, groups)
    chains = calls_above("_coupling", lambda: sl.group_lasso_gain(
        Sigma, C, V, groups, lam, engine="numpy"))
    assert chains, "the problem needs the Newton iteration"
    for chain in chains:
        assert chain[0] == "group_lasso_gain"
        assert len(chain) <= 4, " -> ".join(chain)
