"""``sparselqg compare``: end to end on a short horizon, the rows against direct designs,
the same numbers on Dask and in this process, and the errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem
from sparselqg import schedules
from sparselqg.cli import COMMANDS, build_parser
from sparselqg.errors import ScenarioError, SparseLQGError
from sparselqg.studies import compare as compare_module
from sparselqg.studies.compare import (
    CompareTask,
    compare,
    comparison_tasks,
    run_comparison,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HORIZON = 8


def compare_command(argv):
    """``sparselqg compare ARGV`` through the command line's parser and command."""
    COMMANDS["compare"](build_parser().parse_args(["compare", *argv]))


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "out"
    compare_command(["--out", str(out), "--horizon", str(HORIZON), "--rollouts", "30",
                     "--seed", "3", "--workers", "0", "--quiet"])
    return out


@pytest.fixture(scope="module")
def formation():
    return formation_problem(HORIZON)


def test_compare_writes_csv_figure_and_summary(short_run):
    rows = read_rows(short_run / "comparison.csv")
    tasks = comparison_tasks(3)
    assert len(rows) == 2 * len(tasks)
    assert list(rows[0]) == ["method", "parameter", "gains", "sensor_usage",
                             "expected_cost_R1", "expected_cost_R2", "expected_cost_R3",
                             "expected_cost", "mc_mean_cost", "mc_std_error",
                             "mean_trace_Sigma_post"]
    assert [r["gains"] for r in rows] == ["paper", "refit"] * len(tasks)
    assert {r["method"] for r in rows} == set(compare_module.METHODS)
    for suffix in ("png", "pdf"):
        assert (short_run / f"comparison.{suffix}").stat().st_size > 1000
    assert (short_run / "comparison.png").read_bytes()[:8] == PNG_SIGNATURE
    report = (short_run / "comparison.md").read_text()
    for band in ("≤ 10.0%", "10.0%–25.0%", "25.0%–50.0%", "50.0%–100.0%"):
        assert f"**usage {band}**" in report
    # the best design of the sparsest band, recomputed from the csv
    sparse = [r for r in rows if float(r["sensor_usage"]) <= 0.1]
    best = min(sparse, key=lambda r: float(r["expected_cost"]))
    line = next(ln for ln in report.splitlines() if ln.startswith("- **usage ≤ 10.0%**"))
    assert f"{float(best['expected_cost']):,.1f} by {best['method']}" in line
    for r in rows:
        total = sum(float(r[f"expected_cost_R{i}"]) for i in (1, 2, 3))
        assert float(r["expected_cost"]) == pytest.approx(total, rel=1e-12)
        # 30 seeded rollouts: the Monte Carlo mean within 5 standard errors of the exact cost
        assert abs(float(r["mc_mean_cost"]) - float(r["expected_cost"])) <= \
            5 * float(r["mc_std_error"])


def test_rows_match_direct_designs(short_run, formation):
    sc, strategy = formation
    rows = {(r["method"], r["parameter"], r["gains"]): r
            for r in read_rows(short_run / "comparison.csv")}
    args = (sc.game, strategy, sc.observations, sc.prior_cov)

    def exact(design):
        return sl.expected_cost(sc.game, strategy, sc.observations, design, sc.x0_mean,
                                sc.prior_cov)

    lasso = sl.design_estimator(*args, sl.ConstantRegularization(50.0))
    cases = {("group_lasso", "50.0", "paper"): lasso,
             ("group_lasso", "50.0", "refit"): schedules.refit_design(*args, lasso),
             ("greedy", "1", "refit"): schedules.schedule_design(*args, schedules.greedy(1),
                                                                 "refit"),
             ("random", "0.25", "paper"): schedules.schedule_design(
                 *args, schedules.random(0.25, 3))}
    for key, design in cases.items():
        cost = exact(design)
        assert float(rows[key]["expected_cost"]) == pytest.approx(cost.sum(), rel=1e-10)
        assert float(rows[key]["sensor_usage"]) == pytest.approx(
            np.mean([u[:-1].mean() for u in design.used]), rel=1e-12)
    for gains in ("paper", "refit"):         # every sensor: one design four ways
        costs = {float(rows[key]["expected_cost"]) for key in [
            ("group_lasso", "0.0", gains), ("dense", "", gains), ("periodic", "1", gains),
            ("greedy", "3", gains)]}
        assert max(costs) - min(costs) <= 1e-9 * max(costs)


def test_dask_gives_the_same_rows_as_in_process(formation):
    sc, _ = formation
    tasks = [CompareTask("group_lasso", 50.0), CompareTask("random", 0.5),
             CompareTask("greedy", 1)]
    here = run_comparison(sc, n_rollouts=10, seed=1, tasks=tasks, workers=0)
    on_dask = run_comparison(sc, n_rollouts=10, seed=1, tasks=tasks, workers=2)
    assert here == on_dask


def test_compare_refuses_bad_arguments(tmp_path, short_run, formation):
    sc, _ = formation
    with pytest.raises(ScenarioError, match="--out .* already holds results"):
        compare(None, short_run, horizon=HORIZON, workers=0, show_progress=False)
    with pytest.raises(ScenarioError, match="SCENARIO 'nowhere.toml'"):
        compare("nowhere.toml", tmp_path / "a", show_progress=False)
    with pytest.raises(ScenarioError, match="--horizon"):
        compare(None, tmp_path / "b", horizon=0, show_progress=False)
    with pytest.raises(ScenarioError, match="--rollouts"):
        run_comparison(sc, n_rollouts=0, tasks=[])
    with pytest.raises(ScenarioError, match="--seed"):
        run_comparison(sc, seed=-1, tasks=[])
    with pytest.raises(ScenarioError, match="--workers sizes the local cluster"):
        run_comparison(sc, workers=2, scheduler="tcp://127.0.0.1:1", tasks=[])
    with pytest.raises(ScenarioError, match="solver"):
        run_comparison(sc, solver="gurobi", tasks=[])
    with pytest.raises(ScenarioError, match="task method"):
        run_comparison(sc, tasks=[CompareTask("oracle")])
    with pytest.raises(SparseLQGError, match="periodic: k"):
        run_comparison(sc, tasks=[CompareTask("periodic", 0)], workers=0)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["compare", "--rollouts", "0"])


def test_compare_reads_a_scenario_file(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = 4\n\n[design]\nr_th = 0.7\n')
    out = compare(str(path), tmp_path / "out", n_rollouts=5, workers=0, show_progress=False)
    report = (out / "comparison.md").read_text()
    assert "horizon T = 4" in report and "r_th = 0.7" in report
