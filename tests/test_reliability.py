"""No result lost or half-written, and the same bytes every time.

Interrupted runs (Ctrl-C or a failure after some files are already written)
leave earlier results as they were and no staging folder or temporary file
behind; ``--force`` replaces only once everything is written; ``reproduce``
gives byte-identical ``summary.json`` for one seed, in-process or not.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sparselqg.studies.outputs as sio
import sparselqg.studies.plots as plots
from sparselqg import cli
from sparselqg.errors import ScenarioError
from sparselqg.studies.experiment import reproduce

SMALL = dict(n_rollouts=6, horizon=4, show_progress=False)
OLD = '{"old": true}\n'


def old_results(folder: Path) -> Path:
    folder.mkdir()
    (folder / "summary.json").write_text(OLD)
    (folder / "report.md").write_text("old report\n")
    sio.write_marker(folder, "reproduce")
    return folder


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def leftovers(parent: Path, keep: set[str]) -> list[str]:
    """Everything in ``parent`` but the named entries (staging folders, temp files)."""
    return sorted(p.name for p in parent.iterdir() if p.name not in keep)


@pytest.fixture
def no_figures(monkeypatch):
    """Figures do not enter summary.json; skipping them keeps these tests fast."""
    for name in ("plot_sensor_usage", "plot_adaptive_lambda", "plot_trajectories"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)


def interrupt_after_summary(monkeypatch, exc: BaseException):
    """Raise ``exc`` at the first figure, after summary.json is written to staging."""
    seen = {}

    def fail(*args, **kwargs):
        stem = Path(args[-1])
        seen["staging"] = stem.parent
        seen["files"] = sorted(p.name for p in stem.parent.iterdir())
        raise exc

    monkeypatch.setattr(plots, "plot_sensor_usage", fail)
    return seen


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("disk on fire")],
                         ids=["ctrl-c", "exception"])
def test_an_interrupted_forced_reproduce_keeps_the_old_results(monkeypatch, tmp_path, exc):
    out = old_results(tmp_path / "results")
    before = snapshot(out)
    seen = interrupt_after_summary(monkeypatch, exc)
    with pytest.raises(type(exc)):
        reproduce(out, force=True, **SMALL)
    assert "summary.json" in seen["files"]           # the new summary was already written...
    assert seen["staging"] != out                    # ...but into staging, not into out
    assert snapshot(out) == before
    assert leftovers(tmp_path, {"results"}) == []    # no staging folder, no temp file


def test_an_interrupted_first_reproduce_leaves_nothing(monkeypatch, tmp_path):
    interrupt_after_summary(monkeypatch, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        reproduce(tmp_path / "results", **SMALL)
    assert leftovers(tmp_path, set()) == []


def test_ctrl_c_on_the_command_line_exits_130_and_keeps_results(monkeypatch, capsys, tmp_path):
    out = old_results(tmp_path / "results")
    before = snapshot(out)
    interrupt_after_summary(monkeypatch, KeyboardInterrupt())
    rc = cli.main(["reproduce", "--out", str(out), "--rollouts", "6", "--horizon", "4",
                   "--force", "--quiet"])
    assert rc == 130
    assert capsys.readouterr().err == ("sparselqg: interrupted; earlier results are "
                                       "untouched\n")
    assert snapshot(out) == before and leftovers(tmp_path, {"results"}) == []


def test_results_are_refused_before_any_work_without_force(monkeypatch, tmp_path):
    out = old_results(tmp_path / "results")
    monkeypatch.setattr("sparselqg.studies.experiment.run_cases",
                        lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(ScenarioError, match="already holds results: pass --force"):
        reproduce(out, **SMALL)
    assert (out / "summary.json").read_text() == OLD


def test_force_replaces_the_whole_folder(no_figures, tmp_path):
    out = old_results(tmp_path / "results")
    (out / "stale.txt").write_text("from an older run\n")
    sio.write_marker(out, "reproduce")                 # written by that run
    summary = reproduce(out, force=True, seed=1, **SMALL)
    assert sorted(p.name for p in out.iterdir()) == [sio.MARKER, "designs", "report.md",
                                                      "summary.json"]
    assert json.loads((out / "summary.json").read_text()) == summary
    assert leftovers(tmp_path, {"results"}) == []


def test_a_failed_swap_puts_the_old_results_back(monkeypatch, tmp_path):
    """The last step moves the old folder aside and the new one in; if the second
    move fails, the old results come back."""
    out = old_results(tmp_path / "results")
    before = snapshot(out)
    real_replace = os.replace

    def replace(src, dst):
        if ".staging-" in str(src) and Path(src).name == sio.SIDE_CONTENT:   # the move in
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(sio.os, "replace", replace)
    with pytest.raises(OSError), sio.results_folder(out, force=True,
                                                         command="run") as staging:
        (staging / "summary.json").write_text("{}\n")
    assert snapshot(out) == before
    assert leftovers(tmp_path, {"results"}) == []


@pytest.mark.parametrize("exc", [KeyboardInterrupt, OSError])
def test_an_interrupted_file_write_leaves_the_old_file(monkeypatch, tmp_path, exc):
    path = tmp_path / "summary.json"
    path.write_text(OLD)

    def fail(fd):
        raise exc()

    monkeypatch.setattr(sio.os, "fsync", fail)
    with pytest.raises(exc):
        sio.atomic_write_text(path, '{"new": true}\n' * 1000)
    assert path.read_text() == OLD
    assert leftovers(tmp_path, {"summary.json"}) == []


def test_the_sweep_refuses_a_folder_of_other_results(tmp_path):
    from sparselqg.studies.sweep import run_sweep

    sweep = tmp_path / "sweep.toml"
    sweep.write_text('scenario = "formation"\nrollouts = 2\n[overrides]\nhorizon = 2\n')
    out = old_results(tmp_path / "out")
    before = snapshot(out)
    with pytest.raises(ScenarioError, match="--resume.*--force"):
        run_sweep(sweep, out, scheduler="in-process", show_progress=False)
    with pytest.raises(ScenarioError, match="not a sweep's folder"):
        run_sweep(sweep, out, scheduler="in-process", resume=True, show_progress=False)
    assert snapshot(out) == before


# ----------------------------------------------------------------------------- determinism


def test_reproduce_is_byte_identical_through_the_python_api(no_figures, tmp_path):
    a = reproduce(tmp_path / "a", seed=7, **SMALL)
    b = reproduce(tmp_path / "b", seed=7, **SMALL)
    assert a == b
    assert (tmp_path / "a" / "summary.json").read_bytes() == \
        (tmp_path / "b" / "summary.json").read_bytes()
    assert (tmp_path / "a" / "report.md").read_bytes() == \
        (tmp_path / "b" / "report.md").read_bytes()
    c = reproduce(tmp_path / "c", seed=8, **SMALL)
    assert c["parameters"]["seed"] == 8
    assert c["cases"]["lambda_0"]["mean_cost"] != a["cases"]["lambda_0"]["mean_cost"]
    assert c["cases"]["lambda_0"]["expected_cost"] == a["cases"]["lambda_0"]["expected_cost"]


@pytest.mark.slow
def test_reproduce_is_byte_identical_in_another_process(no_figures, tmp_path):
    """A fresh interpreter (its own hash seed, its own BLAS start-up) writes the same bytes."""
    reproduce(tmp_path / "here", seed=3, **SMALL)
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    proc = subprocess.run([sys.executable, "-m", "sparselqg", "reproduce", "--out", "there",
                           "--seed", "3", "--rollouts", "6", "--horizon", "4", "--quiet"],
                          cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "there" / "summary.json").read_bytes() == \
        (tmp_path / "here" / "summary.json").read_bytes()


def test_a_failed_run_removes_the_parent_folders_it_made(tmp_path):
    with pytest.raises(ScenarioError), sio.results_folder(tmp_path / "a" / "b" / "out",
                                                          force=False, command="run"):
        raise ScenarioError("a bad scenario, found after the folder was prepared")
    assert leftovers(tmp_path, set()) == []
