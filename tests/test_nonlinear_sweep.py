"""Sweeps of a [nonlinear] scenario file with [sensing] (issue 30, item 4): the same
bytes in this process, on a local cluster and on a remote scheduler, an interrupted
sweep resumed, each nominal solved once and shared.

One small sweep serves every test that runs the real thing: the unicycle formation
on a horizon of 8 steps, 8 rollouts, two tasks (the two linearisations). Most of its
time is JAX compiling the game's programs, once per process: the module's fixtures
share the reference and one two-worker cluster.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

pytest.importorskip("jax")
from distributed import Client, LocalCluster  # noqa: E402

from sparselqg.cli import COMMANDS, build_parser  # noqa: E402
from sparselqg.studies import nonlinear_sweep  # noqa: E402
from sparselqg.studies import sweep as sweep_module  # noqa: E402
from sparselqg.studies.sweep import IN_PROCESS, load_sweep, run_sweep  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")   # JAX's float64 notice

#: Two tasks: the statistical and the first-order design at λ = 0.1, noise × 3, the
#: whitened penalty and r_th = 0.6 (every key of the grid but the ones it varies fixed).
SWEEP = """\
scenario = "unicycle_formation_sensing"
rollouts = 8
seeds = [0]
regularization = {kind = "constant", value = 0.1}
noise_scale = 3.0
penalty = "whitened"
r_th = 0.6

[overrides]
horizon = 8

[grid]
linearization = ["statistical", "first_order"]
"""
COLUMNS = ["linearization", "seed", "sensor_usage", "mean_cost_R1", "mean_cost_R2",
           "mean_cost_R3", "mean_cost", "nees_within", "nees_in_band", "mean_nees_over_n",
           "outlying_rollouts", "mean_trace_Sigma_post", "sensors_left_out"]


def write_sweep(folder: Path, text: str = SWEEP) -> Path:
    path = folder / "sweep.toml"
    path.write_text(text)
    return path


def read_rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def in_process(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("nl_in_process")
    return run_sweep(write_sweep(folder), folder / "out", scheduler=IN_PROCESS,
                     show_progress=False)


@pytest.fixture(scope="module")
def remote():
    """A cluster of two workers that the sweeps reach by its scheduler's address."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def test_results_hold_the_nees_fraction_beside_cost_and_usage(in_process):
    rows = read_rows(in_process)
    assert list(rows[0]) == COLUMNS
    assert [r["linearization"] for r in rows] == ["statistical", "first_order"]
    for r in rows:
        usage, within = float(r["sensor_usage"]), float(r["nees_within"])
        assert 0 < usage < 1 and 0 <= within <= 1              # λ = 0.1 skips some reads
        assert 0 <= float(r["nees_in_band"]) <= 1
        assert float(r["mean_cost"]) == pytest.approx(
            sum(float(r[f"mean_cost_R{i}"]) for i in (1, 2, 3)), rel=1e-12)
        assert float(r["mean_nees_over_n"]) > 0 and float(r["mean_trace_Sigma_post"]) > 0
    # at three times the noise the first-order design is over-confident, the
    # statistical one much less so (docs/nonlinear_estimation.md)
    statistical, first_order = (float(r["mean_nees_over_n"]) for r in rows)
    assert statistical < first_order
    assert (in_process / "tradeoff.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.slow
def test_same_bytes_on_a_local_cluster_and_a_remote_scheduler(in_process, remote, tmp_path):
    reference = (in_process / "results.csv").read_bytes()
    out = tmp_path / "cli"
    args = build_parser().parse_args(["sweep", str(write_sweep(tmp_path)), "--out", str(out),
                                      "--workers", "2", "--quiet"])
    COMMANDS["sweep"](args)
    assert (out / "results.csv").read_bytes() == reference
    address = remote.scheduler_info()["address"]
    on_address = run_sweep(write_sweep(tmp_path), tmp_path / "remote", scheduler=address,
                           show_progress=False)
    assert (on_address / "results.csv").read_bytes() == reference


class Interrupt(BaseException):
    """Stands for Ctrl-C in the middle of a sweep."""


@pytest.mark.slow
def test_an_interrupted_sweep_resumed_gives_the_same_bytes(in_process, remote, monkeypatch,
                                                           tmp_path):
    path, out = write_sweep(tmp_path), tmp_path / "out"
    run_task = sweep_module.run_nonlinear_sweep_task
    calls = []

    def once_then_interrupt(task, nominals):
        if calls:
            raise Interrupt
        calls.append(task.task_id)
        return run_task(task, nominals)

    monkeypatch.setattr(sweep_module, "run_nonlinear_sweep_task", once_then_interrupt)
    with pytest.raises(Interrupt):
        run_sweep(path, out, scheduler=IN_PROCESS, show_progress=False)
    monkeypatch.undo()
    stored = {p.name: p.stat().st_mtime_ns for p in (out / "tasks").glob("*.json")}
    assert list(stored) == [f"{calls[0]}.json"] and not (out / "results.csv").exists()
    # the rest on the remote cluster; the stored task is not run again
    run_sweep(path, out, resume=True, scheduler=remote.scheduler_info()["address"],
              show_progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "tasks").glob("*.json")}
    assert len(after) == 2 and after[f"{calls[0]}.json"] == stored[f"{calls[0]}.json"]
    assert (out / "results.csv").read_bytes() == (in_process / "results.csv").read_bytes()


#: Every key a nonlinear sweep varies: 2^5 points, two games (horizons) of 2^4 each.
WIDE = """\
scenario = "unicycle_formation_sensing"
rollouts = 4

[grid]
horizon = [6, 8]
regularization = [{kind = "constant", value = 0.0}, {kind = "adaptive", L1 = 0.3, L2 = 0.1}]
penalty = ["paper", "whitened"]
noise_scale = [1.0, 3.0]
r_th = [0.5, 0.7]
linearization = ["statistical", "first_order"]
"""


def test_each_nominal_is_solved_once_and_shared(monkeypatch, tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, WIDE))
    assert sweep.nonlinear and len(sweep.tasks) == 64
    solved, seen = [], []

    def solve(point):
        solved.append(point.nonlinear["horizon"])
        return f"nominal T={point.nonlinear['horizon']}"

    def numbers(point, nominal):
        seen.append((point.nonlinear["horizon"], nominal))
        return "label", dict.fromkeys(nonlinear_sweep.number_columns(3), 0.5)

    monkeypatch.setattr(nonlinear_sweep, "solve_nominal", solve)
    monkeypatch.setattr(nonlinear_sweep, "point_numbers", numbers)
    nominals = sweep_module.solve_nominals(list(sweep.tasks))
    assert solved == [6, 8] and len(nominals) == 2
    for task in sweep.tasks[::7]:
        sweep_module.run_nonlinear_sweep_task(task, nominals)
    assert all(nominal == f"nominal T={horizon}" for horizon, nominal in seen)


def test_the_nominal_does_not_depend_on_the_sensing(tmp_path):
    text = WIDE.replace("horizon = [6, 8]", "range_sigma = [0.2, 0.4]")
    sweep = load_sweep(write_sweep(tmp_path, text))
    keys = {nonlinear_sweep.nominal_key(nonlinear_sweep.parse_point(t.scenario_doc,
                                                                    t.overrides))
            for t in sweep.tasks}
    assert len(keys) == 1
    sensing = {nonlinear_sweep.parse_point(t.scenario_doc, t.overrides).sensing["range_sigma"]
               for t in sweep.tasks}
    assert sensing == {0.2, 0.4}


def test_a_stored_row_out_of_range_is_run_again(in_process, tmp_path):
    """--resume checks a nonlinear row's NEES columns as it checks usage."""
    from sparselqg.studies.outputs import read_checked_json

    sweep = load_sweep(write_sweep(tmp_path))
    task = sweep.tasks[0]                   # task ids hold no paths: the fixture's task
    record = read_checked_json(in_process / "tasks" / f"{task.task_id}.json")
    assert sweep_module._record_problem(record, task, sweep) is None
    for key, value, why in [("nees_within", 1.5, "lies outside [0, 1]"),
                            ("outlying_rollouts", -0.1, "lies outside [0, 1]"),
                            ("mean_nees_over_n", -2.0, "is negative (an average NEES)"),
                            ("mean_cost_R2", float("nan"), "is not a finite number")]:
        bad = {**record, "row": {**record["row"], key: value}}
        assert sweep_module._record_problem(bad, task, sweep) == \
            f"'row.{key}' = {value!r} {why}"
