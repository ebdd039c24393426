"""Sweeps never mix inputs, never hang, and say what failed (issue 12).

A resume is refused when any input changed (the catalogue, error_cases_sweeps.py,
holds the messages); task ids and stored rows belong to one task only; a scheduler
that does not answer, or a cluster without workers, is given up after a time-out;
a failed task is one error naming its grid point and seed. Only one test starts a
real local cluster (a subprocess of the command line).
"""

from __future__ import annotations

import csv
import http.server
import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest

import error_cases  # noqa: F401  (first: it loads the topic modules)
from error_cases_sweeps import NPZ_SWEEP, SMALL_SWEEP, interrupted, new_matrix, npz_sweep
from sparselqg.errors import ScenarioError, SolverError, SparseLQGError
from sparselqg.studies import engine
from sparselqg.studies.cases import regularization_from_table
from sparselqg.studies.compare import compare
from sparselqg.studies.sweep import IN_PROCESS, load_sweep, run_sweep

SILENT = 0.5          # seconds: the time-outs of these tests
#: The formation game on two steps, two rollouts, one seed.
TINY_SWEEP = 'scenario = "formation"\nrollouts = 2\n[overrides]\nhorizon = 2\n'


def rows(out) -> list[dict]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# ----------------------------------------------------------------------------- resume


def test_a_resume_after_a_matrix_file_changed_and_changed_back(tmp_path):
    interrupted(tmp_path)
    original = (tmp_path / "g.npz").read_bytes()
    new_matrix(tmp_path)
    with pytest.raises(ScenarioError, match="'game.file' .*g.npz changed since the sweep"):
        run_sweep(tmp_path / "sw.toml", tmp_path / "out", resume=True, scheduler=IN_PROCESS,
                  show_progress=False)
    assert not (tmp_path / "out" / "results.csv").exists()
    # the same bytes again (a new file, a new time stamp): the content is what counts
    (tmp_path / "g.npz").unlink()
    (tmp_path / "g.npz").write_bytes(original)
    resumed = run_sweep(tmp_path / "sw.toml", tmp_path / "out", resume=True,
                        scheduler=IN_PROCESS, show_progress=False)
    fresh = run_sweep(tmp_path / "sw.toml", tmp_path / "fresh", scheduler=IN_PROCESS,
                      show_progress=False)
    assert (resumed / "results.csv").read_bytes() == (fresh / "results.csv").read_bytes()
    stored = json.loads((resumed / "sweep.json").read_text())
    assert stored["matrix_files"]["game.file"]["path"] == str(tmp_path / "g.npz")


def test_a_moved_project_keeps_its_task_ids(tmp_path):
    (tmp_path / "a").mkdir()
    here = load_sweep(npz_sweep(tmp_path / "a"))
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    there = load_sweep(tmp_path / "b" / "sw.toml")
    assert [t.task_id for t in here.tasks] == [t.task_id for t in there.tasks]


@pytest.mark.parametrize("change", [
    lambda text: text.replace("rollouts = 2", "rollouts = 3"),
    lambda text: text.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"),
])
def test_task_ids_include_every_fixed_setting(tmp_path, change):
    first = load_sweep(npz_sweep(tmp_path))
    (tmp_path / "other.toml").write_text(change(NPZ_SWEEP))
    second = load_sweep(tmp_path / "other.toml")
    assert not {t.task_id for t in first.tasks} & {t.task_id for t in second.tasks}


def test_task_ids_include_the_matrix_files(tmp_path):
    before = load_sweep(npz_sweep(tmp_path))
    new_matrix(tmp_path)
    after = load_sweep(tmp_path / "sw.toml")
    assert not {t.task_id for t in before.tasks} & {t.task_id for t in after.tasks}


def test_a_stored_row_of_another_task_is_not_adopted(tmp_path, monkeypatch):
    interrupted(tmp_path)
    out = tmp_path / "out"
    sweep = load_sweep(tmp_path / "sw.toml")
    victim = out / "tasks" / f"{sweep.tasks[0].task_id}.json"
    record = json.loads(victim.read_text())
    record["fixed"] = {**record["fixed"], "rollouts": 3}     # another sweep's record
    record["row"]["mean_cost"] = -1.0
    victim.write_text(json.dumps(record))
    ran = []
    from sparselqg.studies import sweep as sweep_module

    real = sweep_module.run_sweep_task
    monkeypatch.setattr(sweep_module, "run_sweep_task", lambda task: ran.append(task) or
                        real(task))
    run_sweep(tmp_path / "sw.toml", out, resume=True, scheduler=IN_PROCESS,
              show_progress=False)
    assert [task.task_id for task in ran] == [sweep.tasks[0].task_id]
    assert -1.0 not in [float(r["mean_cost"]) for r in rows(out)]


def resume_counting(tmp_path, monkeypatch) -> list:
    """Resume the sweep in ``tmp_path/out``, in this process; the tasks it ran."""
    from sparselqg.studies import sweep as sweep_module

    ran = []
    real = sweep_module.run_sweep_task
    monkeypatch.setattr(sweep_module, "run_sweep_task", lambda task: ran.append(task) or
                        real(task))
    run_sweep(tmp_path / "sw.toml", tmp_path / "out", resume=True, scheduler=IN_PROCESS,
              show_progress=False)
    return ran


def edit(path, change, checksum: bool = False) -> None:
    """Apply ``change(record)`` to a stored task file; with ``checksum``, write the
    checksum that matches the edit (anyone can: it is not keyed)."""
    import hashlib

    record = json.loads(path.read_text())
    change(record)
    if checksum:
        body = {key: value for key, value in record.items() if key != "checksum"}
        record["checksum"] = hashlib.sha256(json.dumps(
            body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    path.write_text(json.dumps(record))


def set_row(key, value):
    def change(record):
        record["row"][key] = value
    return change


EDITS = {
    "nan": (lambda text: text.replace('"mean_cost": ', '"mean_cost": NaN, "x": ', 1),
            "NaN is not JSON"),
    "infinity": (lambda text: text.replace('"sensor_usage": ', '"sensor_usage": Infinity, '
                                           '"x": ', 1), "Infinity is not JSON"),
    "key twice": (lambda text: text.replace('"seed": ', '"seed": 0, "seed": ', 1),
                  "the key 'seed' appears twice"),
    "truncated": (lambda text: text[:len(text) // 2], "column"),
    "no checksum": (lambda text: json.dumps({k: v for k, v in json.loads(text).items()
                                             if k != "checksum"}),
                    "no checksum (written by an earlier version)"),
    "edited": (lambda text: text.replace('"sensor_usage": ', '"sensor_usage": 0.5, "x": ', 1),
               "its checksum does not match its contents (edited since written)"),
}


@pytest.mark.parametrize("kind", EDITS)
def test_resume_reruns_a_task_file_that_is_not_strict_checked_json(tmp_path, monkeypatch,
                                                                   capsys, kind):
    """Issue 28: a task file edited to hold NaN went straight into results.csv."""
    interrupted(tmp_path)
    sweep = load_sweep(tmp_path / "sw.toml")
    victim = tmp_path / "out" / "tasks" / f"{sweep.tasks[0].task_id}.json"
    good = victim.read_text()
    mangle, why = EDITS[kind]
    victim.write_text(mangle(good))
    capsys.readouterr()
    ran = resume_counting(tmp_path, monkeypatch)
    assert [task.task_id for task in ran] == [sweep.tasks[0].task_id]
    err = capsys.readouterr().err
    assert err.startswith("sparselqg: warning: --resume: a stored task file fails its check "
                          f"and is run again: {victim}: ") and why in err
    assert err.count("\n") == 1
    assert victim.read_text() == good                    # the same task, the same bits


@pytest.mark.parametrize("key, value, why", [
    ("sensor_usage", 99.0, "'row.sensor_usage' = 99.0 lies outside [0, 1]"),
    ("sensor_usage", -0.1, "'row.sensor_usage' = -0.1 lies outside [0, 1]"),
    ("mean_cost", "12.5", "'row.mean_cost' = '12.5' is not a finite number"),
    ("mean_cost", True, "'row.mean_cost' = True is not a finite number"),
    ("expected_cost", 1e400, "Infinity is not JSON"),
    ("mean_trace_Sigma_post", -1.0, "'row.mean_trace_Sigma_post' = -1.0 is negative"),
    ("seed", 7, "'row.seed' = 7 is not the task's seed"),
    ("mean_cost_R9", 1.0, "'row' holds the costs of 3 players, not 1 to 2"),
    ("bonus", 1.0, "'row' holds an unknown column 'bonus'"),
    ("expected_cost_R2", None, "'row' lacks column 'expected_cost_R2'"),
])
def test_resume_validates_every_field_even_under_a_rewritten_checksum(
        tmp_path, monkeypatch, capsys, key, value, why):
    """The checksum is not keyed, so a row with a matching checksum is checked too."""
    interrupted(tmp_path)
    sweep = load_sweep(tmp_path / "sw.toml")
    tasks = tmp_path / "out" / "tasks"
    change = set_row(key, value) if value is not None else (
        lambda record: record["row"].pop(key))
    for task in sweep.tasks[:2]:
        edit(tasks / f"{task.task_id}.json", change, checksum=True)
    capsys.readouterr()
    ran = resume_counting(tmp_path, monkeypatch)
    assert [task.task_id for task in ran] == [task.task_id for task in sweep.tasks[:2]]
    err = capsys.readouterr().err
    assert err.startswith("sparselqg: warning: --resume: 2 stored task files fail their check "
                          f"and are run again: {tasks / sweep.tasks[0].task_id}.json: {why}")
    assert err.endswith(" (and 1 more)\n") and err.count("\n") == 1
    usage = [float(row["sensor_usage"]) for row in rows(tmp_path / "out")]
    assert all(0.0 <= u <= 1.0 for u in usage)


def test_resume_refuses_a_row_moved_to_another_tasks_file(tmp_path, monkeypatch, capsys):
    """A valid record under another task's name (its checksum holds) is that task's."""
    interrupted(tmp_path)
    sweep = load_sweep(tmp_path / "sw.toml")
    tasks = tmp_path / "out" / "tasks"
    first, second = (tasks / f"{task.task_id}.json" for task in sweep.tasks[:2])
    second.write_bytes(first.read_bytes())
    ran = resume_counting(tmp_path, monkeypatch)
    assert [task.task_id for task in ran] == [sweep.tasks[1].task_id]
    assert "it is the record of another task (its identity differs)" in capsys.readouterr().err


def test_resume_reads_no_named_pipe(tmp_path, monkeypatch, capsys):
    """A FIFO in place of a task file is refused at once (reading it would block)."""
    import os

    interrupted(tmp_path)
    sweep = load_sweep(tmp_path / "sw.toml")
    victim = tmp_path / "out" / "tasks" / f"{sweep.tasks[0].task_id}.json"
    victim.unlink()
    os.mkfifo(victim)
    ran = resume_counting(tmp_path, monkeypatch)
    assert [task.task_id for task in ran] == [sweep.tasks[0].task_id]
    assert "not a regular file" in capsys.readouterr().err


def test_resuming_an_earlier_versions_sweep_gives_its_folder_a_manifest(tmp_path):
    """A sweep folder whose marker lists names only (before issue 28) is resumed; its
    marker then holds a manifest of the sweep's own files, and a file the user put
    in tasks/ stays foreign to a later --force."""
    import sparselqg.studies.outputs as sio

    interrupted(tmp_path)
    out = tmp_path / "out"
    (out / sio.MARKER).write_text(json.dumps({
        "package": "sparselqg", "version": "0.1.0", "command": "sweep",
        "files": ["results.csv", "sweep.json", "sweep.toml", "tasks"]}))
    (out / "tasks" / "notes.txt").write_text("mine\n")
    run_sweep(tmp_path / "sw.toml", out, resume=True, scheduler=IN_PROCESS,
              show_progress=False)
    manifest = json.loads((out / sio.MARKER).read_text())["manifest"]
    assert sorted(manifest["files"]) == ["results.csv", "sweep.json", "sweep.toml",
                                         "tradeoff.pdf", "tradeoff.png"]
    assert manifest["records"] == ["tasks"]
    assert sio.foreign_entries(out) == ["tasks/notes.txt"]


# ----------------------------------------------------------------------------- labels


@pytest.mark.parametrize("table, label", [
    ({"L1": 1000.0, "L2": 250.0}, "adaptive L1=1000 L2=250"),          # as before
    ({"L1": 1000, "L2": 250}, "adaptive L1=1000 L2=250"),
    ({"L1": 1000.0001, "L2": 250.0}, "adaptive L1=1000.0001 L2=250"),
    ({"L1": 1000.0004, "L2": 250.0}, "adaptive L1=1000.0004 L2=250"),
    ({"L1": 1234567, "L2": 1234568}, "adaptive L1=1234567 L2=1234568"),
    ({"L1": 0.1, "L2": 2.5e-7}, "adaptive L1=0.1 L2=2.5e-07"),
    ({"L1": 1.0, "L2": 1.0, "zero_tol": 1e-9}, "adaptive L1=1 L2=1"),   # the default
    ({"L1": 1.0, "L2": 1.0, "zero_tol": 1e-6}, "adaptive L1=1 L2=1 zero_tol=1e-06"),
    ({"L1": 1.0, "L2": 1.0, "zero_tol": 0}, "adaptive L1=1 L2=1 zero_tol=0"),
])
def test_adaptive_labels_tell_distinct_values_apart(table, label):
    assert regularization_from_table({"kind": "adaptive", **table})[1] == label


def test_a_sweep_over_close_values_gives_distinct_rows(tmp_path):
    path = tmp_path / "sw.toml"
    path.write_text(TINY_SWEEP + "[grid]\nregularization = ["
                    '{kind = "adaptive", L1 = 1000.0001, L2 = 250},'
                    '{kind = "adaptive", L1 = 1000.0004, L2 = 250}]\n')
    out = run_sweep(path, tmp_path / "out", scheduler=IN_PROCESS, show_progress=False)
    assert [r["regularization"] for r in rows(out)] == ["adaptive L1=1000.0001 L2=250",
                                                         "adaptive L1=1000.0004 L2=250"]


# ----------------------------------------------------------------------------- addresses


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "tls://dask.example.org:8786",
                                     "tcp://[::1]:8786", "ws://node-7:1"])
def test_a_scheduler_address_of_every_form_is_accepted(address):
    assert engine.check_scheduler_address(address) == address


@pytest.fixture
def silent_port():
    """A listener that accepts connections and never answers."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        yield listener.getsockname()[1]


@pytest.fixture
def http_port():
    """A tiny HTTP server (what a dashboard's address is)."""
    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1]
    finally:
        server.shutdown()
        server.server_close()


def small_sweep(tmp_path):
    path = tmp_path / "sw.toml"
    path.write_text(SMALL_SWEEP)
    return path


@pytest.mark.parametrize("port", ["silent_port", "http_port"])
def test_a_server_that_is_no_scheduler_is_given_up(port, request, tmp_path):
    address = f"tcp://127.0.0.1:{request.getfixturevalue(port)}"
    with pytest.raises(SparseLQGError) as info:
        run_sweep(small_sweep(tmp_path), tmp_path / "out", scheduler=address,
                  connect_timeout=SILENT, show_progress=False)
    assert str(info.value) == (
        f"--scheduler {address}: no Dask scheduler answered there within 0.5 s (nothing "
        "listening, or a server that is not a Dask scheduler): check the address, or pass "
        "--connect-timeout SECONDS to wait longer")
    assert not (tmp_path / "out").exists()                  # nothing written


@pytest.fixture
def closed_port():
    """A port where nothing listens (it was bound, then closed)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_an_address_where_nothing_listens_is_refused_at_once(closed_port, tmp_path):
    address = f"tcp://127.0.0.1:{closed_port}"
    with pytest.raises(SparseLQGError) as info:
        run_sweep(small_sweep(tmp_path), tmp_path / "out", scheduler=address,
                  show_progress=False)                     # the default 30 s never waited
    assert str(info.value) == (f"--scheduler {address}: nothing listens there (connection "
                               "refused): start the scheduler (dask scheduler), or check the "
                               "address")
    assert not (tmp_path / "out").exists()


def test_an_unknown_host_is_refused_at_once(tmp_path):
    with pytest.raises(SparseLQGError, match=r"^--scheduler tcp://no-such-host\.invalid:8786: "
                                             r"unknown host 'no-such-host\.invalid' \("):
        run_sweep(small_sweep(tmp_path), tmp_path / "out",
                  scheduler="tcp://no-such-host.invalid:8786", show_progress=False)


def test_the_command_line_gives_up_a_silent_scheduler_in_one_line(silent_port, tmp_path):
    small_sweep(tmp_path)
    address = f"tcp://127.0.0.1:{silent_port}"
    proc = subprocess.run([sys.executable, "-m", "sparselqg", "sweep", "sw.toml", "--out",
                           "out", "--scheduler", address, "--connect-timeout", "0.5",
                           "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                          timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"sparselqg: error: --scheduler {address}: no Dask "
                                  "scheduler answered there within 0.5 s")
    assert proc.stderr.count("\n") == 1 and proc.stdout == ""


def test_a_cluster_without_workers_warns_then_gives_up(tmp_path, capsys):
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, protocol="tcp",
                      dashboard_address=None) as empty:
        address = empty.scheduler_address
        with pytest.raises(SparseLQGError) as info:
            run_sweep(small_sweep(tmp_path), tmp_path / "out", scheduler=address,
                      worker_timeout=SILENT, show_progress=False)
    assert str(info.value) == (
        f"--scheduler {address}: no worker joined the cluster within 0.5 s: start workers "
        f"(dask worker {address}), or pass --worker-timeout SECONDS to wait longer")
    assert capsys.readouterr().err == (
        f"sparselqg: warning: the Dask cluster at {address} has no workers; waiting up to "
        "0.5 s for one\n")
    assert len(list((tmp_path / "out" / "tasks").iterdir())) == 0   # kept for --resume


STARTED = threading.Event()


def slow_task(task):
    """A task that takes a while (on the in-process worker's thread)."""
    STARTED.set()
    time.sleep(2)
    return {}


def test_a_cluster_that_loses_its_workers_mid_sweep_gives_up(tmp_path, capsys, monkeypatch):
    from distributed import Client, LocalCluster

    from sparselqg.studies import sweep as sweep_module

    monkeypatch.setattr(sweep_module, "run_sweep_task", slow_task)
    path = tmp_path / "sw.toml"
    path.write_text(TINY_SWEEP.replace("rollouts = 2", "seeds = [0, 1]"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      dashboard_address=None) as local, Client(local) as client:
        def lose_the_worker():
            STARTED.wait(30)
            local.scale(0)

        threading.Thread(target=lose_the_worker, daemon=True).start()
        with pytest.raises(SparseLQGError) as info:
            run_sweep(path, tmp_path / "out", client=client, worker_timeout=SILENT,
                      show_progress=False)
        address = local.scheduler_address
    assert str(info.value) == (
        f"the Dask cluster at {address} has had no workers for 0.5 s, with 2 tasks left "
        "(start workers, or pass --worker-timeout SECONDS to wait longer); the finished "
        "tasks are stored: rerun with --resume once the cluster is back")
    assert capsys.readouterr().err == (f"sparselqg: warning: the Dask cluster at {address} "
                                       "has no workers left; waiting up to 0.5 s for one\n")


# ----------------------------------------------------------------------------- failures


class FakeFuture:
    def __init__(self, key, outcome):
        self.key, self.outcome, self.released = key, outcome, False

    def result(self):
        if isinstance(self.outcome, BaseException):
            raise self.outcome
        return self.outcome

    def done(self):
        return True

    def release(self):
        self.released = True


def fake_client(status="running"):
    return SimpleNamespace(status=status, cancelled=[],
                           scheduler=SimpleNamespace(address="tcp://10.0.0.1:8786"),
                           cancel=lambda futures: None)


def drained(monkeypatch, outcomes, client):
    futures = [FakeFuture(f"k{k}", outcome) for k, outcome in enumerate(outcomes)]
    monkeypatch.setattr(engine, "_completed", lambda client, futures, *args: iter(futures))
    stored = []
    with pytest.raises(Exception) as info:
        engine.drain(client, futures, lambda k, r: stored.append((k, r)),
                      lambda k: f"grid point {{\"r_th\":0.{k}}} seed 0", "; rerun --resume")
    return info.value, stored


def test_a_task_error_keeps_its_class_and_names_the_task(monkeypatch):
    error, stored = drained(monkeypatch, [1.0, SolverError("no solution at t=2")],
                            fake_client())
    assert type(error) is SolverError
    assert str(error) == 'grid point {"r_th":0.1} seed 0: no solution at t=2'
    assert stored == [(0, 1.0)]                            # what finished is stored


def test_a_bug_in_a_task_is_an_internal_error_naming_the_task(monkeypatch):
    error, _ = drained(monkeypatch, [KeyError("x")], fake_client())
    assert type(error) is RuntimeError
    assert str(error) == "grid point {\"r_th\":0.0} seed 0 failed: KeyError: 'x'"


def test_a_task_out_of_memory_is_a_user_error_naming_the_task(monkeypatch):
    error, _ = drained(monkeypatch, [MemoryError()], fake_client())
    assert type(error) is SparseLQGError
    assert str(error) == ('grid point {"r_th":0.0} seed 0: ran out of memory (MemoryError): '
                          "give the workers more memory, or play fewer rollouts per task")


def test_a_task_that_kills_its_workers_is_named(monkeypatch):
    from distributed import KilledWorker

    error, _ = drained(monkeypatch, [KilledWorker("k0", "tcp://w", 3)], fake_client())
    assert type(error) is SparseLQGError
    assert str(error) == ('grid point {"r_th":0.0} seed 0: the worker running it died 4 times '
                          "(a crash, or not enough memory), so Dask gave up on it "
                          "(distributed.scheduler.allowed-failures)")


def test_a_lost_scheduler_says_to_resume(monkeypatch):
    from distributed.comm import CommClosedError

    error, _ = drained(monkeypatch, [CommClosedError("connection reset")],
                       fake_client("connecting"))
    assert type(error) is SparseLQGError
    assert str(error) == ('lost the Dask scheduler at tcp://10.0.0.1:8786 while running grid '
                          'point {"r_th":0.0} seed 0 (CommClosedError: connection reset); '
                          "rerun --resume")


FAILING_TASK = """\
import sys
import sparselqg.cli, sparselqg.studies.sweep
from sparselqg.errors import SolverError

def fail(task):
    raise SolverError("the Nash system is singular at t=1")

sparselqg.studies.sweep.run_sweep_task = fail      # pickled by value: a function of __main__
sys.exit(sparselqg.cli.main(sys.argv[1:]))
"""


def test_a_failing_task_on_a_local_cluster_is_one_line(tmp_path):
    (tmp_path / "sw.toml").write_text(TINY_SWEEP + "[grid]\nr_th = [0.5]\n")
    proc = subprocess.run([sys.executable, "-c", FAILING_TASK, "sweep", "sw.toml", "--out",
                           "out", "--workers", "1", "--quiet"], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == ('sparselqg: error: grid point {"r_th":0.5} seed 0: the Nash system '
                           "is singular at t=1\n")
    assert proc.stdout == ""
    assert (tmp_path / "out" / "sweep.json").is_file()    # what is stored stays for --resume
    assert not list((tmp_path / "out" / "tasks").iterdir())


KILLING_TASK = FAILING_TASK.replace('raise SolverError("the Nash system is singular at t=1")',
                                    "os._exit(1)").replace("import sys", "import os, sys")


@pytest.mark.slow
def test_a_task_that_kills_every_worker_is_one_line(tmp_path):
    (tmp_path / "sw.toml").write_text(TINY_SWEEP + "[grid]\nr_th = [0.5]\n")
    proc = subprocess.run([sys.executable, "-c", KILLING_TASK, "sweep", "sw.toml", "--out",
                           "out", "--workers", "1", "--quiet"], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == ('sparselqg: error: grid point {"r_th":0.5} seed 0: the worker '
                           "running it died 4 times (a crash, or not enough memory), so Dask "
                           "gave up on it (distributed.scheduler.allowed-failures)\n")


def test_compare_gives_up_a_silent_scheduler_too(silent_port):
    from sparselqg.scenarios import formation_game
    from sparselqg.studies.compare import CompareTask, run_comparison

    address = f"tcp://127.0.0.1:{silent_port}"
    with pytest.raises(SparseLQGError, match=f"^--scheduler {address}: no Dask scheduler "
                                             "answered there within 0.5 s"):
        run_comparison(formation_game(variant="consistent", horizon=2),
                       tasks=[CompareTask("dense")],
                       scheduler=address, connect_timeout=SILENT)


SLOW_TASK = """\
import sys, time
import sparselqg.cli, sparselqg.studies.sweep

def slow(task):
    time.sleep(0.5)
    return {}

sparselqg.studies.sweep.run_sweep_task = slow      # pickled by value: a function of __main__
sys.exit(sparselqg.cli.main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_scheduler_killed_mid_sweep_is_one_line_with_the_hint_to_resume(tmp_path):
    dask = [sys.executable, "-m"]
    scheduler = subprocess.Popen([*dask, "distributed.cli.dask_scheduler", "--host",
                                  "127.0.0.1", "--port", "0", "--no-dashboard",
                                  "--scheduler-file", str(tmp_path / "scheduler.json")],
                                 stderr=subprocess.DEVNULL)
    worker = None
    try:
        for _ in range(300):
            if (tmp_path / "scheduler.json").is_file():
                break
            time.sleep(0.1)
        address = json.loads((tmp_path / "scheduler.json").read_text())["address"]
        worker = subprocess.Popen([*dask, "distributed.cli.dask_worker", address, "--nthreads",
                                   "1", "--no-dashboard"], stderr=subprocess.DEVNULL)
        (tmp_path / "sw.toml").write_text(TINY_SWEEP.replace(
            "rollouts = 2", "seeds = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]"))
        sweep = subprocess.Popen([sys.executable, "-c", SLOW_TASK, "sweep", "sw.toml", "--out",
                                  "out", "--scheduler", address, "--quiet"], cwd=tmp_path,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        tasks = tmp_path / "out" / "tasks"
        for _ in range(600):                               # the first task stored ...
            if tasks.is_dir() and any(tasks.glob("*.json")):
                break
            time.sleep(0.1)
        scheduler.kill()                                   # ... then the scheduler dies
        out, err = sweep.communicate(timeout=120)
    finally:
        for process in (scheduler, worker):
            if process is not None:
                process.kill()
                process.wait()
    assert sweep.returncode == 2 and out == ""
    *warning, error = err.splitlines()       # the worker may not have joined at once
    assert warning in ([], [f"sparselqg: warning: the Dask cluster at {address} has no "
                            "workers; waiting up to 120 s for one"])
    assert error.startswith(f"sparselqg: error: lost the Dask scheduler at {address} while "
                            "running seed ")
    assert error.endswith("; the finished tasks are stored: rerun with --resume once the "
                          "cluster is back")


@pytest.mark.parametrize("command", ["sweep", "compare"])
def test_more_local_workers_than_memory_holds_are_refused(monkeypatch, tmp_path, command):
    """On a machine of 1 GiB, four workers of 256 MiB fit and five do not: refused before
    any worker starts or anything is written."""
    pages = {"SC_PHYS_PAGES": 2**18, "SC_PAGE_SIZE": 4096}
    monkeypatch.setattr(engine.os, "sysconf", pages.__getitem__)
    engine.check_local_workers(4)
    (tmp_path / "sw.toml").write_text(SMALL_SWEEP)
    with pytest.raises(SparseLQGError) as info:
        if command == "sweep":
            run_sweep(tmp_path / "sw.toml", tmp_path / "out", workers=5, show_progress=False)
        else:
            compare(out=tmp_path / "out", horizon=2, workers=5, show_progress=False)
    assert str(info.value) == ("--workers 5: a local cluster of 5 worker processes needs "
                               "about 1 GiB, more than this machine's 1 GiB of memory: give "
                               "at most 4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sw.toml"]
