"""Sweeps on Dask: end to end, a worker killed mid-sweep, resume, same bytes as in-process.

The sweeps here play the formation game on a short horizon (T = 10) with few
rollouts, so that a task takes a few hundredths of a second; the clusters are
LocalClusters of two worker processes with one thread each.
"""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import cloudpickle
import matplotlib.image
import numpy as np
import pytest
from distributed import Client, LocalCluster, WorkerPlugin

import sparselqg.studies.outputs as sio
from sparselqg.cli import COMMANDS, build_parser
from sparselqg.errors import ScenarioError
from sparselqg.studies import sweep as sweep_module
from sparselqg.studies.outputs import MARKER
from sparselqg.studies.sweep import (
    IN_PROCESS,
    load_sweep,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: 3 regularisations x 2 thresholds x 2 seeds = 12 tasks.
SWEEP = """\
scenario = "formation"
rollouts = 20
seeds = [0, 1]

[overrides]
horizon = 10

[grid]
regularization = [{kind = "constant", value = 0.0}, {kind = "constant", value = 50.0}, \
{kind = "adaptive", L1 = 1000.0, L2 = 250.0}]
r_th = [0.5, 0.7]
"""
N_TASKS = 12
COLUMNS = ["regularization", "r_th", "seed", "sensor_usage", "mean_cost_R1", "mean_cost_R2",
           "mean_cost_R3", "mean_cost", "expected_cost_R1", "expected_cost_R2",
           "expected_cost_R3", "expected_cost", "mean_trace_Sigma_post"]


def write_sweep(folder: Path, text: str = SWEEP, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def read_rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def task_files(out: Path) -> dict:
    """Task file name -> (inode, mtime): a rewritten file gets a new inode (atomic rename)."""
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in (out / "tasks").glob("*.json")}


@pytest.fixture(scope="module")
def client():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as dask_client:
        yield dask_client


@pytest.fixture(scope="module")
def in_process(tmp_path_factory) -> Path:
    """The reference: the sweep run in this process, without Dask."""
    folder = tmp_path_factory.mktemp("in_process")
    return run_sweep(write_sweep(folder), folder / "out", scheduler=IN_PROCESS,
                     show_progress=False)


@pytest.fixture(scope="module")
def via_cli(tmp_path_factory) -> Path:
    """The sweep through the ``sweep`` subcommand, on its own LocalCluster of two workers."""
    folder = tmp_path_factory.mktemp("cli")
    out = folder / "out"
    args = build_parser().parse_args(["sweep", str(write_sweep(folder)), "--out", str(out),
                                      "--workers", "2", "--quiet"])
    COMMANDS["sweep"](args)
    return out


def test_sweep_end_to_end(via_cli):
    rows = read_rows(via_cli)
    assert list(rows[0]) == COLUMNS
    assert len(rows) == N_TASKS
    # grid order (first key slowest), then seed
    assert [(r["regularization"], r["r_th"], r["seed"]) for r in rows[:4]] == [
        ("constant 0.0", "0.5", "0"), ("constant 0.0", "0.5", "1"),
        ("constant 0.0", "0.7", "0"), ("constant 0.0", "0.7", "1")]
    assert rows[-1]["regularization"] == "adaptive L1=1000 L2=250"
    usage = np.array([float(r["sensor_usage"]) for r in rows])
    assert ((0 <= usage) & (usage <= 1)).all()
    assert (usage[:4] == 1.0).all()                       # λ = 0 uses every sensor
    assert usage[-1] < 1.0                                # the adaptive rule drops some
    # usage is a multiple of 1 / (agents x sensors x control steps) = 1 / 90
    np.testing.assert_allclose(usage * 90, np.round(usage * 90), atol=1e-9)
    for r in rows:
        players = [float(r[f"mean_cost_R{i}"]) for i in (1, 2, 3)]
        assert float(r["mean_cost"]) == pytest.approx(sum(players), rel=1e-12)
        assert float(r["mean_trace_Sigma_post"]) > 0
    # the design does not depend on the seed, the rollouts do; the exact cost does not
    assert rows[0]["sensor_usage"] == rows[1]["sensor_usage"]
    assert rows[0]["mean_cost"] != rows[1]["mean_cost"]
    assert rows[0]["expected_cost"] == rows[1]["expected_cost"]
    png = via_cli / "tradeoff.png"
    assert png.read_bytes().startswith(PNG_SIGNATURE)
    image = matplotlib.image.imread(png)
    assert image.shape[0] > 100 and image.shape[1] > 100 and np.ptp(image) > 0
    assert len(task_files(via_cli)) == N_TASKS
    # no temporary files left (the marker says the folder holds results)
    assert [p.name for p in via_cli.rglob(".*")] == [MARKER]


def test_same_bytes_on_a_cluster_as_in_process(via_cli, in_process, client, tmp_path):
    reference = (in_process / "results.csv").read_bytes()
    assert (via_cli / "results.csv").read_bytes() == reference
    on_address = run_sweep(write_sweep(tmp_path), tmp_path / "out",
                           scheduler=client.scheduler_info()["address"], show_progress=False)
    assert (on_address / "results.csv").read_bytes() == reference


class KillOnTask(WorkerPlugin):
    """Kill the worker process as it starts executing ``key``, once (a marker file says so)."""

    def __init__(self, key: str, marker: str):
        self.key = key
        self.marker = marker

    def setup(self, worker):
        self.worker = worker

    def transition(self, key, start, finish, **kwargs):
        if key != self.key or finish != "executing":
            return
        try:
            with open(self.marker, "x") as fh:
                fh.write(self.worker.address)
        except FileExistsError:
            return
        os._exit(1)


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_no_row(client, in_process, tmp_path):
    path = write_sweep(tmp_path)
    victim = load_sweep(path).tasks[N_TASKS // 2]       # the seventh task of twelve
    marker = tmp_path / "killed"
    module = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(module)         # workers cannot import the tests
    try:
        client.register_plugin(KillOnTask(victim.key, str(marker)), name="kill-on-task")
        out = run_sweep(path, tmp_path / "out", client=client, show_progress=False)
    finally:
        client.unregister_worker_plugin("kill-on-task")
        cloudpickle.unregister_pickle_by_value(module)
    killed = marker.read_text()
    assert killed                                          # the worker did die mid-sweep ...
    client.wait_for_workers(2, timeout=30)                 # ... and its nanny restarted it
    assert killed not in client.scheduler_info()["workers"]
    assert (out / "results.csv").read_bytes() == (in_process / "results.csv").read_bytes()


class Interrupt(BaseException):
    """Stands for Ctrl-C in the middle of a sweep."""


def counting(monkeypatch, stop_after: int | None = None) -> list:
    """Count the tasks run in this process; raise :class:`Interrupt` after ``stop_after``."""
    calls = []
    run_task = sweep_module.run_sweep_task

    def run(task):
        if stop_after is not None and len(calls) == stop_after:
            raise Interrupt
        calls.append(task.task_id)
        return run_task(task)

    monkeypatch.setattr(sweep_module, "run_sweep_task", run)
    return calls


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_without_recomputing(monkeypatch, client, in_process,
                                                          tmp_path):
    path = write_sweep(tmp_path)
    out = tmp_path / "out"
    counting(monkeypatch, stop_after=5)
    with pytest.raises(Interrupt):
        run_sweep(path, out, scheduler=IN_PROCESS, show_progress=False)
    monkeypatch.undo()
    before = task_files(out)
    assert len(before) == 5 and not (out / "results.csv").exists()
    with pytest.raises(ScenarioError, match="--resume"):
        run_sweep(path, out, scheduler=IN_PROCESS, show_progress=False)
    changed = write_sweep(tmp_path, SWEEP.replace("rollouts = 20", "rollouts = 21"), "b.toml")
    with pytest.raises(ScenarioError, match="the sweep file .*b.toml .* changed since the "
                                            "sweep in"):
        run_sweep(changed, out, resume=True, scheduler=IN_PROCESS, show_progress=False)
    # resume on the cluster: the 7 missing tasks run, the 5 stored ones are not touched
    run_sweep(path, out, resume=True, client=client, show_progress=False)
    after = task_files(out)
    assert len(after) == N_TASKS
    assert {name: after[name] for name in before} == before
    assert (out / "results.csv").read_bytes() == (in_process / "results.csv").read_bytes()
    # a finished sweep resumed runs nothing and writes the same file
    calls = counting(monkeypatch)
    run_sweep(path, out, resume=True, scheduler=IN_PROCESS, show_progress=False)
    assert calls == []
    assert (out / "results.csv").read_bytes() == (in_process / "results.csv").read_bytes()


def test_force_keeps_the_old_results_until_the_new_sweep_completes(monkeypatch, tmp_path):
    small = SWEEP.replace("seeds = [0, 1]", "seeds = [3]").replace(", 0.7]", "]")
    first = write_sweep(tmp_path, small.replace("rollouts = 20", "rollouts = 5"), "a.toml")
    second = write_sweep(tmp_path, small, "b.toml")
    out = tmp_path / "out"
    old_csv = (run_sweep(first, out, scheduler=IN_PROCESS, show_progress=False)
               / "results.csv").read_bytes()
    counting(monkeypatch, stop_after=1)
    with pytest.raises(Interrupt):
        run_sweep(second, out, force=True, scheduler=IN_PROCESS, show_progress=False)
    monkeypatch.undo()
    [replaced] = sio.side_folders(out, "replaced")
    assert (replaced / sio.SIDE_CONTENT / "results.csv").read_bytes() == old_csv
    calls = counting(monkeypatch)
    run_sweep(second, out, resume=True, scheduler=IN_PROCESS, show_progress=False)
    assert len(calls) == 2                                 # 3 tasks, 1 stored before
    assert len(read_rows(out)) == 3 and (out / "results.csv").read_bytes() != old_csv
    assert not replaced.exists()


def test_a_scenario_file_named_by_the_sweep(tmp_path):
    (tmp_path / "short.toml").write_text('[scenario]\nbuiltin = "formation"\nhorizon = 10\n'
                                         "[simulation]\nrollouts = 10\nseed = 4\n")
    path = write_sweep(tmp_path, 'scenario = "short.toml"\n[grid]\n'
                                 "position_noise_std = [0.25, 1.0]\n")
    sweep = load_sweep(path)
    assert [t.seed for t in sweep.tasks] == [4, 4]         # the scenario file's seed
    rows = read_rows(run_sweep(path, tmp_path / "out", scheduler=IN_PROCESS,
                               show_progress=False))
    assert [r["position_noise_std"] for r in rows] == ["0.25", "1.0"]
    assert float(rows[0]["mean_trace_Sigma_post"]) < float(rows[1]["mean_trace_Sigma_post"])


def test_the_shipped_example_is_valid():
    sweep = load_sweep(ROOT / "scenarios" / "sweep_example.toml")
    assert len(sweep.tasks) == 12 and sweep.columns == COLUMNS
    assert len({t.task_id for t in sweep.tasks}) == 12


@pytest.mark.parametrize("text, key", [
    ('scenario = "formation"\nrollout = 5\n', "'rollout'"),
    ('scenario = "formation"\nrollouts = "many"\n', "'rollouts'"),
    ('rollouts = 5\n', "'scenario'"),
    ('scenario = "nowhere"\n', "'scenario'"),
    ('scenario = "formation"\nseeds = [0, -1]\n', "'seeds'"),
    ('scenario = "formation"\nseeds = [1, 1]\n', "'seeds'"),
    ('scenario = "formation"\n[grid]\nr_th = 0.5\n', "'grid.r_th'"),
    ('scenario = "formation"\n[grid]\nr_th = [0.5, 1.5]\n', "'grid.r_th'"),
    ('scenario = "formation"\n[grid]\nsolver = ["fast"]\n', "'grid.solver'"),
    ('scenario = "formation"\n[grid]\nhorizn = [10]\n', "horizn"),
    ('scenario = "formation"\n[grid]\nregularization = [{kind = "constant"}]\n',
     "'grid.regularization'"),
    ('scenario = "formation"\n[grid]\nregularization = [50.0]\n', "'grid.regularization'"),
    ('scenario = "formation"\n[grid]\nseed = [0, 1]\n', "'grid.seed'"),
    ('scenario = "formation"\n[overrides]\nhorizon = 10\n[grid]\nhorizon = [5]\n',
     "'grid.horizon'"),
    ('scenario = "formation"\n[overrides]\nr_th = 0.5\n', "'overrides.r_th'"),
    ('scenario = "formation"\n[overrides]\nn_robots = 5\n', "n_robots"),
])
def test_a_bad_sweep_file_names_the_key(tmp_path, text, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_sweep(write_sweep(tmp_path, text))


def test_bad_options_are_refused_before_any_work(tmp_path):
    path = write_sweep(tmp_path)
    with pytest.raises(ScenarioError, match="exclude each other"):
        run_sweep(path, tmp_path / "out", resume=True, force=True)
    with pytest.raises(ScenarioError, match="--workers"):
        run_sweep(path, tmp_path / "out", scheduler="tcp://127.0.0.1:1", workers=2)
    assert not (tmp_path / "out").exists()


def test_the_exact_cost_columns_are_expected_cost_called_directly(via_cli):
    """Each row's expected_cost_R<i> against sl.expected_cost of the design built here."""
    import warnings

    import sparselqg as sl
    from sparselqg.studies.cases import builtin_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = builtin_scenario("formation", {"horizon": 10})
    strategy = sl.solve_feedback_nash(sc.game)
    regularizations = {"constant 50.0": sl.ConstantRegularization(50.0),
                       "adaptive L1=1000 L2=250": sl.ControlAdaptiveRegularization(
                           1000.0, 250.0, sensor_targets=sc.sensor_targets)}
    for row in read_rows(via_cli):
        if row["regularization"] not in regularizations:
            continue
        design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                     regularizations[row["regularization"]],
                                     r_th=float(row["r_th"]))
        exact = sl.expected_cost(sc.game, strategy, sc.observations, design, sc.x0_mean,
                                 sc.prior_cov)
        for i in range(3):
            assert float(row[f"expected_cost_R{i + 1}"]) == pytest.approx(exact[i], rel=1e-12)
        assert float(row["expected_cost"]) == pytest.approx(exact.sum(), rel=1e-12)
        # and the Monte Carlo mean of 20 rollouts lies near it (a few per cent)
        assert float(row["mean_cost"]) == pytest.approx(exact.sum(), rel=0.1)


def test_a_sweep_over_the_penalty_form(tmp_path):
    """``grid.penalty = ["paper", "whitened"]``: each row is the design of its form."""
    import sparselqg as sl
    from sparselqg.studies.cases import builtin_scenario

    text = ('scenario = "highway_merge"\nrollouts = 5\nseeds = [0]\n\n[overrides]\n'
            'horizon = 20\nmerge_step = 10\ntunnel = [5, 12]\n\n[grid]\n'
            'regularization = [{kind = "constant", value = 2.0}]\n'
            'penalty = ["paper", "whitened"]\n')
    out = run_sweep(write_sweep(tmp_path, text), tmp_path / "out", scheduler=IN_PROCESS,
                    show_progress=False)
    rows = {row["penalty"]: row for row in read_rows(out)}
    sc = builtin_scenario("highway_merge", {"horizon": 20, "merge_step": 10,
                                            "tunnel": [5, 12]})
    strategy = sl.solve_feedback_nash(sc.game)
    for form in ("paper", "whitened"):
        design = sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(2.0),
                                     penalty=form)
        assert float(rows[form]["sensor_usage"]) == design.overall_usage()
    assert rows["paper"]["sensor_usage"] != rows["whitened"]["sensor_usage"]
