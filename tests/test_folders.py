"""Results folders: only sparselqg's own results are ever replaced, one writer at a
time, and nothing is left behind by an interrupted or killed run.

The bad inputs with their exact messages are in ``error_cases_folders.py``; here
are the behaviours: what ``--force`` keeps, the lock, the clean-up of what killed
runs leave, signals, and symbolic links.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import sparselqg.studies.outputs as sio
import sparselqg.studies.plots as plots
import sparselqg.studies.sweep as sweep_module
from error_cases import CUSTOM
from sparselqg import __version__, cli
from sparselqg.errors import ScenarioError
from sparselqg.studies.cases import run_scenario_file, scenario_inputs
from sparselqg.studies.sweep import IN_PROCESS, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = '[scenario]\nbuiltin = "formation"\nhorizon = 3\n[simulation]\nrollouts = 4\n'
SWEEP = 'scenario = "formation"\nrollouts = 2\nseeds = [0, 1]\n[overrides]\nhorizon = 2\n'


@pytest.fixture
def no_figures(monkeypatch):
    """Figures are not what these tests are about; skipping them keeps them fast."""
    for name in ("plot_sensor_usage", "plot_adaptive_lambda", "plot_trajectories",
                 "plot_tradeoff"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)


def tree(folder: Path) -> dict:
    """Every entry under ``folder`` (hidden ones too): path -> bytes, or None for a folder."""
    return {p.relative_to(folder): None if p.is_dir() else p.read_bytes()
            for p in sorted(folder.rglob("*"))}


def users_folder(folder: Path) -> Path:
    (folder / "src").mkdir(parents=True)
    (folder / "thesis.tex").write_text("chapter 1\n")
    (folder / "src" / "main.c").write_text("int main;\n")
    return folder


def results(folder: Path, command: str = "run") -> Path:
    folder.mkdir(exist_ok=True)
    (folder / "summary.json").write_text('{"old": true}\n')
    sio.write_marker(folder, command)
    return folder


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_scenario(folder: Path, name: str = "s.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(SCENARIO)
    return path


def run_python(code: str, cwd: Path, **kwargs) -> subprocess.Popen:
    """A Python process running ``code`` in ``cwd``, its output piped."""
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kwargs)


def wait_for(condition, what: str, timeout: float = 60.0):
    """Poll until ``condition()`` holds (never a timing assertion: a bound on waiting)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.01)


# ----------------------------------------------------------------------------- the marker


def test_every_command_marks_its_folder(no_figures, tmp_path):
    path = write_scenario(tmp_path)
    run_scenario_file(path, out=tmp_path / "run", show_progress=False)
    (tmp_path / "sw.toml").write_text(SWEEP)
    run_sweep(tmp_path / "sw.toml", tmp_path / "sweep", scheduler=IN_PROCESS,
              show_progress=False)
    written = {"run": (["designs/case.npz", "summary.json"], ["designs"], []),
               "sweep": (["sweep.json", "sweep.toml"], ["tasks"], ["tasks"])}
    for command, (files, folders, records) in written.items():
        folder = tmp_path / command
        marker = json.loads((folder / sio.MARKER).read_text())
        top = {*files, *folders, *(["results.csv"] if command == "sweep" else [])}
        assert marker["files"] == sorted({name.split("/")[0] for name in top})
        assert {key: marker[key] for key in ("package", "version", "command")} == {
            "package": "sparselqg", "version": __version__, "command": command}
        manifest = marker["manifest"]
        assert (manifest["folders"], manifest["records"]) == (folders, records)
        for name in files:
            assert manifest["files"][name] == {"size": (folder / name).stat().st_size,
                                               "sha256": sha256(folder / name)}
        assert sio.is_results_folder(folder)
        assert sio.foreign_entries(folder) == []


@pytest.mark.parametrize("content", ["", "not json", '["sparselqg"]', '{"package": "other"}'])
def test_a_marker_that_is_not_sparselqgs_is_no_marker(tmp_path, content):
    (tmp_path / sio.MARKER).write_text(content)
    assert not sio.is_results_folder(tmp_path)


def test_a_linked_marker_is_no_marker(tmp_path):
    results(tmp_path / "real")
    (tmp_path / "fake").mkdir()
    os.symlink(tmp_path / "real" / sio.MARKER, tmp_path / "fake" / sio.MARKER)
    assert not sio.is_results_folder(tmp_path / "fake")


# ----------------------------------------------------------------------------- --force


def test_force_replaces_a_results_folder(no_figures, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.png").write_text("a figure this run does not draw\n")
    results(out)
    run_scenario_file(write_scenario(tmp_path / "in"), out=out, force=True,
                      show_progress=False)
    assert sorted(p.name for p in out.iterdir()) == [sio.MARKER, "designs", "summary.json"]
    assert [p.name for p in (out / "designs").iterdir()] == ["case.npz"]
    assert json.loads((out / "summary.json").read_text())["package"] == "sparselqg"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out"]


def test_force_refuses_a_results_folder_holding_files_it_did_not_write(no_figures, tmp_path):
    """Notes the user saved among the results, or another run's results folder inside,
    are not the results: --force deletes nothing."""
    out = results(tmp_path / "out")
    (out / "notes.txt").write_text("the run with lambda = 50 looked odd\n")
    run_scenario_file(write_scenario(tmp_path / "in"), out=out / "inner", show_progress=False)
    before = tree(tmp_path)
    with pytest.raises(ScenarioError) as info:
        run_scenario_file(tmp_path / "in" / "s.toml", out=out, force=True, show_progress=False)
    assert str(info.value) == (f"--out {out} holds files that sparselqg did not write there "
                               "(inner and 1 more): nothing was deleted; move them out or "
                               "choose another --out")
    assert tree(tmp_path) == before


def test_force_checks_again_before_replacing(no_figures, tmp_path):
    """A run into a folder inside ``out`` that finishes while ``out`` is being replaced
    keeps its results: the replacement is refused and ``out`` put back."""
    out = results(tmp_path / "out")
    path = write_scenario(tmp_path / "in")
    with pytest.raises(ScenarioError, match=r"did not write there \(inner\)"):
        with sio.results_folder(out, True, command="run") as staging:
            (staging / "summary.json").write_text("{}\n")
            run_scenario_file(path, out=out / "inner", show_progress=False)
    assert sio.is_results_folder(out / "inner")
    assert json.loads((out / "summary.json").read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out"]


@pytest.mark.parametrize("force", [False, True])
def test_a_folder_of_the_users_files_is_never_touched(no_figures, tmp_path, force):
    out = users_folder(tmp_path / "p")
    path = write_scenario(tmp_path / "in")
    before = tree(tmp_path)
    with pytest.raises(ScenarioError, match="not a sparselqg results folder.*nothing was "
                                            "deleted"):
        run_scenario_file(path, out=out, force=force, show_progress=False)
    assert tree(tmp_path) == before


def test_the_folder_holding_the_scenario_is_never_replaced(no_figures, tmp_path):
    """Even when it carries the marker (the user saved the scenario in a results folder)."""
    out = results(tmp_path / "sc")
    path = write_scenario(out)
    before = tree(tmp_path)
    for target in (out, tmp_path):
        with pytest.raises(ScenarioError, match="holds an input of this run"):
            run_scenario_file(path, out=target, force=True, show_progress=False)
    assert tree(tmp_path) == before


def test_a_folder_holding_a_matrix_file_is_never_replaced(no_figures, tmp_path):
    data = results(tmp_path / "data")
    path = tmp_path / "c.toml"
    path.write_text(CUSTOM.replace("[game]\n", '[game]\nfile = "data/g.npz"\n', 1))
    assert scenario_inputs(path) == [path, tmp_path / "data" / "g.npz"]
    with pytest.raises(ScenarioError, match=r"holds an input of this run \(.*g\.npz\)"):
        with sio.results_folder(data, True, command="run", inputs=scenario_inputs(path)):
            pytest.fail("the folder was accepted")
    assert (data / "summary.json").exists()


def test_a_sweep_never_replaces_the_folder_of_its_matrix_file(no_figures, tmp_path):
    data = results(tmp_path / "data")
    np.savez(data / "g.npz", W=0.1 * np.eye(2))
    (tmp_path / "c.toml").write_text(CUSTOM.replace("[game]\n", '[game]\nfile = "data/g.npz"\n'))
    (tmp_path / "sw.toml").write_text('scenario = "c.toml"\nrollouts = 2\n')
    before = tree(tmp_path)
    with pytest.raises(ScenarioError, match=r"--out .*data holds an input of this run "
                                            r"\(.*data/g\.npz\)"):
        run_sweep(tmp_path / "sw.toml", data, force=True, scheduler=IN_PROCESS,
                  show_progress=False)
    assert tree(tmp_path) == before


def test_the_current_folder_is_never_replaced(tmp_path, monkeypatch):
    out = results(tmp_path / "out")
    (out / "inner").mkdir()
    for cwd in (out, out / "inner"):
        monkeypatch.chdir(cwd)
        with pytest.raises(ScenarioError, match="is the current folder or holds it"):
            with sio.results_folder(out, True, command="run"):
                pytest.fail("the folder was accepted")
    assert (out / "summary.json").exists()


def test_sweep_force_on_a_users_folder_refuses_and_hides_nothing(no_figures, tmp_path):
    (tmp_path / "sw.toml").write_text(SWEEP)
    out = users_folder(tmp_path / "proj")
    before = tree(tmp_path)
    with pytest.raises(ScenarioError, match="not a sparselqg results folder"):
        run_sweep(tmp_path / "sw.toml", out, force=True, scheduler=IN_PROCESS,
                  show_progress=False)
    assert tree(tmp_path) == before                       # no .proj.replaced


def test_sweep_force_replaces_a_results_folder(no_figures, tmp_path):
    (tmp_path / "sw.toml").write_text(SWEEP)
    out = results(tmp_path / "out", command="reproduce")
    run_sweep(tmp_path / "sw.toml", out, force=True, scheduler=IN_PROCESS,
              show_progress=False)
    assert not (out / "summary.json").exists() and (out / "results.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "sw.toml"]


# ----------------------------------------------------------------------------- links


def test_a_link_to_a_folder_writes_its_target_and_stays_a_link(no_figures, tmp_path):
    (tmp_path / "target").mkdir()
    link = tmp_path / "linkdir"
    os.symlink("target", link)
    path = write_scenario(tmp_path / "in")
    run_scenario_file(path, out=link, show_progress=False)
    run_scenario_file(path, out=link, force=True, show_progress=False)
    assert link.is_symlink() and os.readlink(link) == "target"
    assert sio.is_results_folder(tmp_path / "target")
    assert (tmp_path / "target" / "summary.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "linkdir", "target"]


def test_a_sweep_into_a_link_writes_its_target(no_figures, tmp_path):
    (tmp_path / "sw.toml").write_text(SWEEP)
    (tmp_path / "target").mkdir()
    os.symlink("target", tmp_path / "linkdir")
    for force in (False, True):
        run_sweep(tmp_path / "sw.toml", tmp_path / "linkdir", force=force,
                  scheduler=IN_PROCESS, show_progress=False)
    assert (tmp_path / "linkdir").is_symlink()
    assert (tmp_path / "target" / "results.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["linkdir", "sw.toml", "target"]


# ----------------------------------------------------------------------------- impossible --out


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_parent_is_a_user_error(tmp_path):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        with pytest.raises(ScenarioError, match=r"cannot write in .*ro \(Permission denied\)"):
            with sio.results_folder(parent / "out", False, command="run"):
                pytest.fail("the folder was accepted")
    finally:
        parent.chmod(0o755)


def test_a_folder_that_cannot_be_written_is_a_user_error(monkeypatch, tmp_path):
    """As a read-only folder is for anyone but root: the lock file cannot be made."""
    real_open = os.open

    def read_only(path, flags, *args):
        if flags & os.O_CREAT:
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(sio.os, "open", read_only)
    with pytest.raises(ScenarioError) as info:
        with sio.results_folder(tmp_path / "out", False, command="run"):
            pytest.fail("the folder was accepted")
    assert str(info.value) == (f"--out {tmp_path / 'out'}: cannot write in {tmp_path} "
                               "(Permission denied)")
    assert list(tmp_path.iterdir()) == []


def test_json_is_strict():
    assert sio.json_dumps({"a": 1.5}) == '{\n  "a": 1.5\n}\n'
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            sio.json_dumps({"cost": bad})


# ----------------------------------------------------------------------------- one writer


def test_a_second_writer_is_refused_naming_the_first(tmp_path):
    out = tmp_path / "out"
    with sio.results_folder(out, False, command="run") as staging:
        (staging / "summary.json").write_text("{}\n")
        with pytest.raises(ScenarioError) as info:
            with sio.results_folder(out, True, command="run"):
                pytest.fail("a second writer was let in")
        assert str(info.value) == (f"--out {out} is being written by another sparselqg "
                                   f"process (PID {os.getpid()}): wait for it to finish or "
                                   "choose another --out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]       # lock file removed


@pytest.mark.parametrize("ending", ["success", "user error", "ctrl-c"])
def test_the_lock_is_released_on_every_exit(tmp_path, ending):
    out = tmp_path / "out"
    failure = {"user error": ScenarioError("bad"), "ctrl-c": KeyboardInterrupt()}.get(ending)
    try:
        with sio.results_folder(out, False, command="run"):
            if failure is not None:
                raise failure
    except (ScenarioError, KeyboardInterrupt):
        pass
    assert not (tmp_path / ".out.lock").exists()
    with sio.results_folder(out, True, command="run"):               # free again
        pass


def test_two_processes_one_folder(tmp_path, capsys):
    """Another process writing ``out`` (here: holding it open) makes ``reproduce`` refuse
    before any work; once it is gone, the same command succeeds."""
    holder = run_python("""
        import sys
        from sparselqg.studies.outputs import results_folder
        with results_folder("out", False, command="reproduce"):
            print("holding", flush=True)
            sys.stdin.readline()
        """, tmp_path, stdin=subprocess.PIPE)
    try:
        assert holder.stdout.readline() == "holding\n"
        code = cli.main(["reproduce", "--out", str(tmp_path / "out"), "--quiet"])
        assert (code, capsys.readouterr().err) == (2, (
            f"sparselqg: error: --out {tmp_path / 'out'} is being written by another "
            f"sparselqg process (PID {holder.pid}): wait for it to finish or choose another "
            "--out\n"))
    finally:
        holder.communicate("done\n", timeout=60)
    assert holder.returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_sweep_force_into_a_running_sweeps_folder_is_refused(no_figures, tmp_path):
    (tmp_path / "sw.toml").write_text(SWEEP)
    out = tmp_path / "out"
    run_sweep(tmp_path / "sw.toml", out, scheduler=IN_PROCESS, show_progress=False)
    before = tree(out)
    with sio.exclusive_destination(out):                  # the running sweep
        with pytest.raises(ScenarioError, match=f"being written by .*PID {os.getpid()}"):
            run_sweep(tmp_path / "sw.toml", out, force=True, scheduler=IN_PROCESS,
                      show_progress=False)
    assert tree(out) == before


def test_a_killed_writers_lock_blocks_nobody(tmp_path):
    holder = run_python("""
        import os
        from sparselqg.studies.outputs import results_folder
        with results_folder("out", False, command="run"):
            print("holding", flush=True)
            os.kill(os.getpid(), 9)
        """, tmp_path)
    holder.communicate(timeout=60)
    assert holder.returncode == -signal.SIGKILL
    assert (tmp_path / ".out.lock").exists()
    with sio.results_folder(tmp_path / "out", False, command="run") as staging:
        (staging / "summary.json").write_text("{}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ----------------------------------------------------------------------------- leftovers


def test_leftovers_of_killed_runs_are_cleared_by_the_next(tmp_path):
    out = results(tmp_path / "out")
    staging = sio.side_folder(out, "staging", out)            # as a killed run leaves them
    (staging / sio.SIDE_CONTENT).mkdir()
    (staging / sio.SIDE_CONTENT / "summary.json").write_text("{}\n")
    old = sio.side_folder(out, "old", out)                    # a swap that completed
    os.replace(results(tmp_path / "previous"), old / sio.SIDE_CONTENT)
    for name in (".out2.staging-4242-abcdefgh", ".out.staging-4242-abcdefgh.txt", "keep"):
        (tmp_path / name).mkdir()                         # not leftovers of runs into out
    with sio.results_folder(out, True, command="run"):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".out.staging-4242-abcdefgh.txt", ".out2.staging-4242-abcdefgh", "keep", "out"]


def test_results_set_aside_by_an_unfinished_swap_come_back(tmp_path):
    """Killed between moving the old results aside and moving the new ones in."""
    old = sio.set_aside(results(tmp_path / "out"), "old", tmp_path / "out")
    with pytest.raises(ScenarioError, match="already holds results"):
        with sio.results_folder(tmp_path / "out", False, command="run"):
            pytest.fail("the folder was accepted")
    assert not old.exists() and (tmp_path / "out" / "summary.json").exists()


def users_look_alikes(parent: Path, name: str = "out") -> None:
    """A user's folders and files named as those sparselqg keeps beside ``--out``
    (staging folders, results set aside, a sweep's replaced results), without
    sparselqg's token."""
    for kind in ("staging-4242-abcdefgh", "staging-zyxw_123", "old-4242", "replaced",
                 "replaced-4242-abcdefgh", "old-4242-abcdefgh"):
        folder = parent / f".{name}.{kind}"
        (folder / "folder").mkdir(parents=True)
        (folder / "thesis.tex").write_text("chapter 1\n")
        (folder / "folder" / "summary.json").write_text("{}\n")
    (parent / f".{name}.staging-4243-abcdefgh").write_text("a file\n")
    fake = parent / f".{name}.old-4244-abcdefgh"            # a token that is not sparselqg's
    fake.mkdir()
    (fake / sio.SIDE_TOKEN).write_text('{"package": "mine", "kind": "old", "out": "out"}')


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_look_alikes_beside_out_are_never_touched(no_figures, tmp_path, command):
    """Issue 28: a user's ``.out.replaced/`` or ``.out.staging-...`` was deleted."""
    users_look_alikes(tmp_path)
    path = write_scenario(tmp_path / "in")
    (tmp_path / "in" / "sw.toml").write_text(SWEEP)
    before = tree(tmp_path)
    for force in (False, True):                # into a new folder, then replacing it
        if command == "run":
            run_scenario_file(path, out=tmp_path / "out", force=force, show_progress=False)
        else:
            run_sweep(tmp_path / "in" / "sw.toml", tmp_path / "out", force=force,
                      scheduler=IN_PROCESS, show_progress=False)
        after = tree(tmp_path)
        assert {key: after.get(key) for key in before} == before
        assert sorted({p.parts[0] for p in after} - {p.parts[0] for p in before}) == ["out"]


@pytest.mark.parametrize("kind", ["file", "folder", "link", "empty file"])
def test_a_look_alike_lock_is_refused_and_never_touched(tmp_path, kind):
    """Issue 28: a user's ``.out.lock`` was overwritten and deleted (a folder of that
    name gave "Is a directory")."""
    lock = tmp_path / ".out.lock"
    if kind == "folder":
        lock.mkdir()
        (lock / "notes.txt").write_text("mine\n")
    elif kind == "link":
        (tmp_path / "target").write_text("mine\n")
        os.symlink("target", lock)
    else:
        lock.write_text("" if kind == "empty file" else "my lock notes\n")
    before = tree(tmp_path)
    what = {"file": "a file", "empty file": "a file", "folder": "a folder", "link": "a link"}
    with pytest.raises(ScenarioError) as info:
        with sio.results_folder(tmp_path / "out", False, command="run"):
            pytest.fail("the folder was accepted")
    assert str(info.value) == (f"--out {tmp_path / 'out'}: {lock} is {what[kind]} that "
                               "sparselqg did not make (it is not sparselqg's lock file): "
                               "nothing was touched; move it away or choose another --out")
    assert tree(tmp_path) == before


def test_a_lock_file_carries_sparselqgs_token(tmp_path):
    out = tmp_path / "out"
    with sio.results_folder(out, False, command="run"):
        first, holder = (tmp_path / ".out.lock").read_text().splitlines()
        pid, token = holder.split()
        assert (first, pid, len(token)) == ("sparselqg lock", str(os.getpid()), 32)


def test_a_lock_where_the_file_system_has_no_hard_links(monkeypatch, tmp_path):
    import errno

    def no_links(src, dst):
        raise OSError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(sio.os, "link", no_links)
    out = tmp_path / "out"
    with sio.results_folder(out, False, command="run") as staging:
        (staging / "summary.json").write_text("{}\n")
        assert (tmp_path / ".out.lock").read_text().startswith("sparselqg lock\n")
        with pytest.raises(ScenarioError, match="is being written by another sparselqg"):
            with sio.results_folder(out, True, command="run"):
                pytest.fail("a second writer was let in")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("where", ["designs/notes.txt", "designs/mine/a.c", "summary.json"])
def test_force_refuses_a_users_file_anywhere_in_the_tree(no_figures, tmp_path, where):
    """Issue 28: a user's file one level down (``designs/``) was deleted by --force,
    and so was a result the user edited."""
    path = write_scenario(tmp_path / "in")
    out = run_scenario_file(path, out=tmp_path / "out", show_progress=False)
    target = out / where
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text("the user's own words\n")
    before = tree(tmp_path)
    shown = {"designs/notes.txt": "designs/notes.txt", "designs/mine/a.c": "designs/mine",
             "summary.json": "summary.json (changed since sparselqg wrote it)"}[where]
    with pytest.raises(ScenarioError) as info:
        run_scenario_file(path, out=out, force=True, show_progress=False)
    assert str(info.value) == (f"--out {out} holds files that sparselqg did not write there "
                               f"({shown}): nothing was deleted; move them out or choose "
                               "another --out")
    assert tree(tmp_path) == before


def test_sweep_force_refuses_a_users_file_in_tasks(no_figures, tmp_path):
    (tmp_path / "sw.toml").write_text(SWEEP)
    out = run_sweep(tmp_path / "sw.toml", tmp_path / "out", scheduler=IN_PROCESS,
                    show_progress=False)
    assert sio.foreign_entries(out) == []
    (out / "tasks" / "notes.json").write_text('{"mine": true}\n')
    before = tree(tmp_path)
    with pytest.raises(ScenarioError, match=r"did not write there \(tasks/notes\.json\)"):
        run_sweep(tmp_path / "sw.toml", out, force=True, scheduler=IN_PROCESS,
                  show_progress=False)
    assert tree(tmp_path) == before
    (out / "tasks" / "notes.json").unlink()
    run_sweep(tmp_path / "sw.toml", out, force=True, scheduler=IN_PROCESS, show_progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "sw.toml"]


def test_an_earlier_versions_results_are_refused_under_force(no_figures, tmp_path):
    """A marker without a manifest (this project before issue 28) cannot tell the
    results from the user's files: --force refuses, as for a folder without marker."""
    out = results(tmp_path / "out")
    (out / sio.MARKER).write_text(json.dumps({"package": "sparselqg", "version": "0.1.0",
                                              "command": "run", "files": ["summary.json"]}))
    (out / "designs").mkdir()
    (out / "designs" / "notes.txt").write_text("mine\n")
    before = tree(tmp_path)
    with pytest.raises(ScenarioError) as info:
        run_scenario_file(write_scenario(tmp_path / "in"), out=out, force=True,
                          show_progress=False)
    assert str(info.value) == (
        f"--out {out} was written by an earlier sparselqg (0.1.0 or before), whose "
        ".sparselqg-results lists no manifest of the files it wrote, so --force cannot tell "
        "them from yours: nothing was deleted; delete the folder yourself or choose another "
        "--out")
    assert {key: value for key, value in tree(tmp_path).items() if key.parts[0] == "out"} == {
        key: value for key, value in before.items() if key.parts[0] == "out"}


def test_a_killed_run_leaves_nothing_after_the_next_run(tmp_path):
    victim = run_python("""
        import os
        from sparselqg.studies.outputs import results_folder
        with results_folder("out", False, command="run") as staging:
            (staging / "summary.json").write_text("{}")
            print("writing", flush=True)
            os.kill(os.getpid(), 9)
        """, tmp_path)
    victim.communicate(timeout=60)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left[0] == ".out.lock" and left[1].startswith(f".out.staging-{victim.pid}-")
    with sio.results_folder(tmp_path / "out", False, command="run"):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_new_sweeps_folder_appears_whole(monkeypatch, tmp_path):
    """Killed while the folder is being made, a sweep leaves no folder that
    ``--resume`` would refuse; made, it holds its description before any task."""
    (tmp_path / "sw.toml").write_text(SWEEP)

    def killed(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_module, "write_json", killed)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(tmp_path / "sw.toml", tmp_path / "out", scheduler=IN_PROCESS,
                  show_progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sw.toml"]
    monkeypatch.undo()
    monkeypatch.setattr(sweep_module, "run_sweep_task", killed)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(tmp_path / "sw.toml", tmp_path / "out", scheduler=IN_PROCESS,
                  show_progress=False)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        sio.MARKER, "sweep.json", "sweep.toml", "tasks"]
    monkeypatch.undo()
    run_sweep(tmp_path / "sw.toml", tmp_path / "out", resume=True, scheduler=IN_PROCESS,
              show_progress=False)
    assert (tmp_path / "out" / "results.csv").exists()


# ----------------------------------------------------------------------------- signals

#: A command that writes into its staging folder and then waits to be stopped.
SLOW_COMMAND = """
    import sys, time
    import sparselqg.cli as c
    from sparselqg.studies.outputs import results_folder

    def slow(args):
        with results_folder("out", True, command="run") as staging:
            (staging / "summary.json").write_text("{}")
            print("writing", flush=True)
            time.sleep(120)

    c.COMMANDS["reproduce"] = slow
    sys.exit(c.main(["reproduce"]))
    """


@pytest.mark.parametrize("signum, status, line", [
    (signal.SIGINT, 130, "sparselqg: interrupted; earlier results are untouched"),
    (signal.SIGTERM, 143, "sparselqg: stopped by SIGTERM; earlier results are untouched"),
    (signal.SIGHUP, 129, "sparselqg: stopped by SIGHUP; earlier results are untouched"),
], ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_stopped_command_cleans_up_and_says_so_in_one_line(tmp_path, signum, status, line):
    results(tmp_path / "out")
    before = tree(tmp_path)
    proc = run_python(SLOW_COMMAND, tmp_path)
    assert proc.stdout.readline() == "writing\n"
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert (proc.returncode, err) == (status, line + "\n")
    assert tree(tmp_path) == before                       # no staging folder, no lock


#: A command whose SIGTERM arrives in a ctypes callback (as while numba compiles),
#: where Python prints the exception and goes on.
SWALLOWED_SIGNAL_COMMAND = """
    import ctypes, signal, sys
    import sparselqg.cli as c
    from sparselqg.studies.outputs import results_folder

    def swallowing(args):
        with results_folder("out", True, command="run") as staging:
            (staging / "summary.json").write_text("{}")
            ctypes.CFUNCTYPE(None)(lambda: signal.raise_signal(signal.SIGTERM))()
            print("went on", flush=True)

    c.COMMANDS["reproduce"] = swallowing
    sys.exit(c.main(["reproduce"]))
    """


def test_a_signal_raised_where_python_ignores_exceptions_still_stops(tmp_path):
    results(tmp_path / "out")
    before = tree(tmp_path)
    proc = run_python(SWALLOWED_SIGNAL_COMMAND, tmp_path)
    out, err = proc.communicate(timeout=60)
    assert (proc.returncode, out, err) == (
        143, "went on\n", "sparselqg: stopped by SIGTERM; earlier results are untouched\n")
    assert tree(tmp_path) == before


def test_an_ignored_hangup_stays_ignored(tmp_path):
    """Under ``nohup`` (SIGHUP ignored) a closed terminal does not stop the command."""
    code = ("import signal, sys; signal.signal(signal.SIGHUP, signal.SIG_IGN)\n"
            "import sparselqg._signals as s\n"
            "with s.stop_on_signals():\n"
            "    assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN\n"
            "    assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL\n"
            "assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_the_console_script_handles_signals_before_importing_the_package():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["sparselqg"] == "_sparselqg_entry:main"
    assert "_sparselqg_entry" in pyproject["tool"]["setuptools"]["py-modules"]
    assert (ROOT / "src" / "_sparselqg_entry.py").is_file()


def hangup_is_caught(pid: int) -> bool:
    """Whether the process has a handler for SIGHUP (Linux: /proc/PID/status, SigCgt):
    Python has none of its own, the entry module installs it after SIGINT's."""
    with open(f"/proc/{pid}/status") as fh:
        caught = next(line for line in fh if line.startswith("SigCgt:")).split()[1]
    return bool(int(caught, 16) & (1 << (signal.SIGHUP - 1)))


#: The two ways the command starts: the console script (its entry module, as the
#: script calls it) and ``python -m sparselqg`` (the package's first import).
STARTS = {
    "console script": ["-c", "import sys, _sparselqg_entry\n"
                             "sys.argv[1:] = ['run', 'nofile.toml']\n"
                             "sys.exit(_sparselqg_entry.main())\n"],
    "python -m": ["-m", "sparselqg", "run", "nofile.toml"],
}


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux's /proc")
@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1, 0.2, 0.3])
@pytest.mark.parametrize("start", sorted(STARTS))
def test_ctrl_c_while_the_package_loads_is_one_line(tmp_path, start, delay):
    """Ctrl-C at any moment after the handlers are in (the entry module's first
    line, or the first thing ``import sparselqg`` does under ``python -m``) is one
    line and exit 130 (or, once the command is done, its answer)."""
    proc = subprocess.Popen([sys.executable, *STARTS[start]], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: proc.poll() is not None or hangup_is_caught(proc.pid),
             "the command's signal handlers")
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert (proc.returncode, err) in {
        (130, "sparselqg: interrupted; earlier results are untouched\n"),
        (2, "sparselqg: error: no such file: nofile.toml\n")}


def test_importing_the_package_leaves_the_signals_alone():
    code = ("import signal, sparselqg\n"
            "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler,"
            " signal.getsignal(signal.SIGHUP) is signal.SIG_DFL)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.split() == ["True", "True"]


def test_workers_started_in_the_block_leave_ctrl_c_to_this_process():
    """The mask is inherited by threads and by the processes that multiprocessing
    starts from them, the resource tracker notwithstanding; this thread's comes back."""
    import multiprocessing
    import threading

    from sparselqg._signals import interrupts_left_to_this_process

    child_code = ("import signal, sys; blocked = signal.pthread_sigmask(signal.SIG_BLOCK, []); "
                  "sys.exit((signal.SIGINT in blocked) + 2 * (signal.SIGHUP in blocked))")
    codes = []

    def start_a_worker():
        process = multiprocessing.get_context("spawn").Process(
            target=exec, args=(child_code,))
        process.start()
        process.join()
        codes.append(process.exitcode)

    with interrupts_left_to_this_process():
        thread = threading.Thread(target=start_a_worker)
        thread.start()
    thread.join()
    assert codes == [3]                          # SIGINT and SIGHUP blocked in the worker
    assert not {signal.SIGINT, signal.SIGHUP} & signal.pthread_sigmask(signal.SIG_BLOCK, [])


@pytest.mark.slow
def test_ctrl_c_during_a_local_cluster_sweep_is_one_line(tmp_path):
    """Ctrl-C at a terminal reaches the whole process group, workers included."""
    import psutil

    (tmp_path / "sw.toml").write_text(SWEEP.replace("rollouts = 2", "rollouts = 2000")
                                      .replace("horizon = 2", "horizon = 150")
                                      .replace("[0, 1]", "[0, 1, 2, 3]"))
    proc = subprocess.Popen([sys.executable, "-m", "sparselqg", "sweep", "sw.toml", "--out",
                             "out", "--workers", "2", "--quiet"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    wait_for(lambda: len([c for c in psutil.Process(proc.pid).children(recursive=True)
                          if "from Nanny" in " ".join(c.cmdline()) or
                          "spawn_main" in " ".join(c.cmdline())]) >= 2, "two workers")
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert (proc.returncode, err) == (130, "sparselqg: interrupted; earlier results are "
                                           "untouched\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "sw.toml"]


#: The console script, with a SIGTERM sent to itself ``argv[1]`` seconds after the
#: kernels are compiled, as the local cluster starts.
TERM_AT_CLUSTER_START = """
    import os, signal, sys, threading
    if __name__ == "__main__":           # not again in the spawned workers
        import _sparselqg_entry
        from sparselqg.studies import engine

        delay, compile_kernels = float(sys.argv.pop(1)), engine.compile_kernels

        def compile_then_arm():
            compile_kernels()
            threading.Timer(delay, os.kill, (os.getpid(), signal.SIGTERM)).start()

        engine.compile_kernels = compile_then_arm
        sys.exit(_sparselqg_entry.main())
"""

#: Moments of the SIGTERM after the cluster's start begins (seconds): at once, then
#: drawn (seeded) over the start, which takes about a second or two.
START_MOMENTS = [0.0, *np.round(np.sort(np.random.default_rng(28).uniform(0.05, 2.0, 5)), 2)]


@pytest.mark.slow
@pytest.mark.parametrize("delay", START_MOMENTS)
def test_sigterm_while_a_local_cluster_starts_is_one_line(tmp_path, delay):
    """Issue 28: a SIGTERM as the cluster started printed tracebacks of Dask's exit
    handler and of half-started workers (close_clusters ... AssertionError:
    Status.init, Nanny failed to start) after the line."""
    (tmp_path / "sw.toml").write_text(SWEEP)
    script = tmp_path / "term.py"
    script.write_text(textwrap.dedent(TERM_AT_CLUSTER_START))
    proc = subprocess.run([sys.executable, str(script), str(delay), "sweep", "sw.toml",
                           "--out", "out", "--workers", "2", "--quiet"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert (proc.returncode, proc.stderr) == (
        143, "sparselqg: stopped by SIGTERM; earlier results are untouched\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "sw.toml", "term.py"]


def test_a_signal_during_a_deferred_block_takes_effect_at_its_end():
    """The mechanism of the test above, in-process: the block runs to its end."""
    from sparselqg._signals import Interrupted, signals_deferred, stop_on_signals

    steps = []
    with stop_on_signals(), pytest.raises(Interrupted) as info:
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGHUP)
            steps.append("the block went on")
        steps.append("not reached")
    assert steps == ["the block went on"] and info.value.signum == signal.SIGTERM


def test_a_full_disk_is_one_line_and_exit_2(monkeypatch, capsys, tmp_path):
    """ENOSPC while writing results: the machine's failure, said in one line, no log."""
    import errno

    from sparselqg import cli

    def full_disk(args):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "summary.json"))

    monkeypatch.setitem(cli.COMMANDS, "reproduce", full_disk)
    assert cli.main(["reproduce", "--quiet"]) == 2
    assert capsys.readouterr().err == (f"sparselqg: error: No space left on device "
                                       f"({tmp_path / 'summary.json'}); earlier results are "
                                       "untouched\n")


def test_another_os_error_is_still_an_internal_error(monkeypatch, capsys):
    from sparselqg import cli

    def bug(args):
        raise FileNotFoundError(2, "No such file or directory", "/nowhere/internal")

    monkeypatch.setitem(cli.COMMANDS, "reproduce", bug)
    assert cli.main(["reproduce", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sparselqg: internal error (FileNotFoundError") and err.count("\n") == 1
    Path(err.strip().split("full log in ")[1]).unlink()


def test_once_the_answer_is_given_no_signal_changes_the_exit(monkeypatch):
    """Python gives signals their default action while it shuts down: a SIGTERM
    then would end a finished command with 143 and no word; they are ignored."""
    import _sparselqg_entry

    stopping = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before = {signum: signal.getsignal(signum) for signum in stopping}
    monkeypatch.setattr(cli, "main", lambda command=False: 0)
    try:
        assert _sparselqg_entry.main() == 0
        assert [signal.getsignal(signum) for signum in stopping] == [signal.SIG_IGN] * 3
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)


@pytest.mark.slow
def test_ctrl_c_of_a_dask_compare_is_sparselqg_s_line_only(tmp_path):
    """A terminal's Ctrl-C signals the whole process group, the Dask workers too: the
    command still says only its own line (no warning of distributed's)."""
    proc = subprocess.Popen([sys.executable, "-m", "sparselqg", "compare", "--out", "out",
                             "--workers", "2", "--horizon", "150", "--quiet"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(5.0)                                        # the cluster is running tasks
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert (proc.returncode, err) == (
        130, "sparselqg: interrupted; earlier results are untouched\n")
    assert not (tmp_path / "out").exists()
