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
