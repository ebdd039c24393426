"""A nonlinear scenario file runs: summary.json (converged, certified) and the figure."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("jax")
pytest.importorskip("matplotlib")

from sparselqg.studies.nonlinear import run_nonlinear  # noqa: E402

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def test_the_unicycle_file_runs_and_writes_its_summary_and_figure(tmp_path):
    document = tomllib.loads((SCENARIOS / "unicycle.toml").read_text())
    document["receding"] = {"steps": 2}
    run_nonlinear(document, tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["converged"] and summary["receding"]["converged"]
    assert max(summary["certificate"]["improvement"]) < 1e-6
    assert (tmp_path / "trajectory.png").stat().st_size > 0


def test_sparselqg_run_runs_a_nonlinear_file(tmp_path):
    """The scenario-file entry of ``sparselqg run`` sends a [nonlinear] file to the
    iterative LQ game solver, in a marked results folder; its errors name the file."""
    from sparselqg.errors import ScenarioError
    from sparselqg.studies.cases import run_scenario_file
    from sparselqg.studies.outputs import MARKER

    text = (SCENARIOS / "unicycle.toml").read_text().replace("horizon = 50", "horizon = 20")
    path = tmp_path / "u.toml"
    path.write_text(text)
    out = run_scenario_file(path, out=tmp_path / "out", show_progress=False)
    assert json.loads((out / "summary.json").read_text())["converged"]
    assert (out / MARKER).exists() and (out / "trajectory.png").exists()
    path.write_text(text.replace("[solver]", "[solver]\nmax_iteratons = 3"))
    with pytest.raises(ScenarioError, match=r"u\.toml: \[solver\] has unknown keys"):
        run_scenario_file(path, out=tmp_path / "bad", show_progress=False)
