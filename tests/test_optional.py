"""Tests sparselqg._optional: a feature whose optional dependency is missing says
which extra installs it (run in a subprocess where the package cannot be imported)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BLOCKER = """
import importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ImportError(name + " is not installed")
sys.meta_path.insert(0, Blocked())
"""


def run_without(blocked: set, code: str) -> subprocess.CompletedProcess:
    program = BLOCKER.format(blocked=blocked) + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("blocked, code, extra", [
    ({"cvxpy"}, """
        import numpy as np, sparselqg as sl
        sl.group_lasso_gain(np.eye(2), np.eye(2), np.eye(2), [1, 1], 1.0, solver="clarabel")
        """, "clarabel"),
    ({"matplotlib"}, "from sparselqg.studies import plots\n", "plots"),
    ({"distributed", "dask"}, """
        from sparselqg.studies.engine import run_tasks
        run_tasks(abs, list(range(20)), lambda t, r: None, describe=str, in_process=False,
                  workers=2)
        """, "cluster"),
])
def test_a_missing_extra_names_its_install_command(blocked, code, extra):
    out = run_without(blocked, code)
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert "MissingDependencyError" in last and f"pip install 'sparselqg[{extra}]'" in last, \
        out.stderr


def test_the_command_line_says_it_in_one_line(tmp_path):
    """``sparselqg sweep`` (its figure is a result) without matplotlib: one line, exit 2,
    nothing written."""
    out = run_without({"matplotlib"}, f"""
        import sys
        sys.argv = ["sparselqg", "sweep", "sweep_example", "--out", {str(tmp_path / "r")!r},
                    "--quiet"]
        from sparselqg.cli import main
        sys.exit(main())
        """)
    assert out.returncode == 2, out.stderr
    assert out.stderr.count("\n") == 1 and "pip install 'sparselqg[plots]'" in out.stderr
    assert not (tmp_path / "r").exists()


def test_reproduce_without_matplotlib_writes_the_numbers(tmp_path):
    """Figures are optional for ``reproduce`` and ``run``: the numbers are written, one
    line says the figures were skipped and how to get them (issue 32, item 3)."""
    out = run_without({"matplotlib"}, f"""
        import sys
        sys.argv = ["sparselqg", "reproduce", "--out", {str(tmp_path / "r")!r}, "--quiet",
                    "--rollouts", "2", "--horizon", "5"]
        from sparselqg.cli import main
        sys.exit(main())
        """)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ("sparselqg: warning: figures skipped: matplotlib is not installed "
                          "(the numbers are written); pip install 'sparselqg[plots]' draws "
                          "them\n")
    assert out.stdout == (f"results written to {tmp_path / 'r'}/ (designs/, report.md, "
                          "summary.json)\n")

#: Every optional dependency (the extras' and the compiled engine's): the core alone.
NOT_CORE = {"numba", "llvmlite", "jax", "jaxlib", "matplotlib", "dask", "distributed", "cvxpy",
            "clarabel"}

#: The README's library snippet (shortened horizon and rollouts), engine="auto", then a
#: design saved, read back and run online by one agent (docs/deploy.md).
CORE_SNIPPET = """
import warnings, sys
import numpy as np, sparselqg as sl
sc = sl.scenarios.formation_game(variant="paper", horizon=20)
strategy = sl.solve_feedback_nash(sc.game)
with warnings.catch_warnings(record=True) as said:
    warnings.simplefilter("always")
    design = sl.design_estimator(sc.game, strategy, sc.observations, prior_cov=sc.prior_cov,
                                 regularization=sl.ControlAdaptiveRegularization(L1=1000, L2=250),
                                 r_th=0.5, solver="native", engine="auto")
    sl.design_estimator(sc.game, strategy, sc.observations, prior_cov=sc.prior_cov,
                        regularization=sl.ConstantRegularization(50.0))
engine = [w for w in said if w.category.__name__ == "MissingExtraWarning"]
print("WARNINGS", len(engine), engine[0].category.__name__, engine[0].message)
rollouts = sl.simulate(sc.game, strategy, sc.observations, design, sc.x0_mean,
                       prior_cov=sc.prior_cov, n_rollouts=20, seed=0)
assert np.all(np.isfinite(rollouts.mean_cost))
design.save(sys.argv[1], strategy=strategy, game=sc.game, observations=sc.observations)
loaded = sl.load_design(sys.argv[1])
assert loaded.horizon == design.horizon
estimator = sl.AgentEstimator.from_file(sys.argv[1], agent=0, x0_mean=sc.x0_mean)
for t in range(3):
    sensors = estimator.sensors(t)
    rows = sum(sc.observations.groups[0][s] for s in sensors)
    x_hat, u = estimator.step(t, np.zeros(rows), sensors=sensors)
    assert np.all(np.isfinite(x_hat))
for name in ("numba", "jax", "matplotlib", "dask", "distributed", "cvxpy"):
    assert name not in sys.modules, name
print("ENGINE", design.engine)
"""


def test_the_core_alone_designs_saves_and_runs_the_online_estimator(tmp_path):
    """numpy and scipy alone (numba, JAX, matplotlib, Dask, cvxpy absent): the README's
    snippet runs with engine="auto" on the numpy engine, saying once how to get the
    compiled one, and a saved design is read back and run online (issue 32, item 1)."""
    saved = repr(str(tmp_path / "d.npz"))
    out = run_without(NOT_CORE, CORE_SNIPPET.replace("sys.argv[1]", saved))
    assert out.returncode == 0, out.stderr
    assert "WARNINGS 1 MissingExtraWarning" in out.stdout and "sparselqg[fast]" in out.stdout
    assert "ENGINE numpy" in out.stdout


def test_the_compiled_engine_without_numba_names_its_extra():
    out = run_without({"numba", "llvmlite"}, """
        import sparselqg as sl
        sc = sl.scenarios.formation_game(variant="paper", horizon=3)
        sl.design_estimator(sc.game, sl.solve_feedback_nash(sc.game), sc.observations,
                            prior_cov=sc.prior_cov, regularization=sl.ConstantRegularization(1.0),
                            engine="compiled")
        """)
    last = out.stderr.strip().splitlines()[-1]
    assert ("MissingDependencyError: engine='compiled' needs numba, which is not installed: "
            "pip install 'sparselqg[fast]'") in last, out.stderr
