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


def test_a_warning_on_the_command_line_is_one_line_once_without_a_source_path(
        tmp_path, monkeypatch, capsys):
    """The library's warnings, raised from two places (as every design about a nominal
    that did not converge raises its own), reach a user of ``sparselqg run`` once, in
    the command's words: no file of the package, no source line."""
    import warnings

    import sparselqg.studies.nonlinear as studies
    from sparselqg import cli
    from sparselqg.errors import ScenarioWarning

    text = "design_about_nominal: the nominal did not converge (max_iterations = 1 reached)"

    def run(document, out):
        warnings.warn(text, ScenarioWarning, stacklevel=1)
        warnings.warn(text, ScenarioWarning, stacklevel=1)       # another line, another time
        (Path(out) / "summary.json").write_text("{}")
        return {}
    monkeypatch.setattr(studies, "run_nonlinear", run)
    path = tmp_path / "u.toml"
    path.write_text((SCENARIOS / "unicycle.toml").read_text())
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err == f"sparselqg: warning: {text}\n"


def small_sensing(max_iterations: int) -> str:
    """The formation's sensing file at T = 6, four rollouts, two λ, nothing else."""
    import re
    text = (SCENARIOS / "unicycle_formation_sensing.toml").read_text()
    for key, value in (("horizon", "6"), ("max_iterations", str(max_iterations)),
                       ("lambdas", "[0.0, 1.0]"), ("rollouts", "4"), ("noise_scales", "[]")):
        text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
    return re.sub(r"^adaptive = .*\n", "", text, flags=re.M)


@pytest.mark.slow
def test_a_nominal_that_did_not_converge_gets_no_verdict_and_one_warning(tmp_path, capsys):
    """``sparselqg run`` of a sensing scenario whose nominal stops after one iteration:
    one warning line, and report.md and summary.json assess none of the claims."""
    from sparselqg import cli
    from sparselqg.studies.nonlinear import NOT_ASSESSED

    path = tmp_path / "s.toml"
    path.write_text(small_sensing(max_iterations=1))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["sparselqg: warning: unicycle-formation: the nominal did not converge "
                     "(max_iterations = 1 reached): it is no equilibrium; the sensing designs "
                     "are made about it, and report.md assesses none of the paper's claims"]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    claims = summary["sensing"]["claims"]
    assert claims and all(claim["verdict"] == NOT_ASSESSED for claim in claims)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "**The nominal did not converge: it is no equilibrium, and the claims below are " \
           "not assessed**" in report
    verdicts = [line for line in report.splitlines() if line.startswith("### ")]
    assert len(verdicts) == len(claims)
    assert all(line.endswith(f": {NOT_ASSESSED}") for line in verdicts)


def test_a_sensing_table_of_ranges_only_gives_ranges_to_landmarks_and_agents():
    """gps = false, bearings = false, two landmarks: each robot reads its odometry, its
    range to each landmark and its range to each other robot (named by it), each sensor
    observing the robot itself or the other (the adaptive rule's targets), and the ranges
    measure the distances."""
    import numpy as np

    from sparselqg.studies.nonlinear import build_nonlinear_scenario, sensing_setup
    document = tomllib.loads((SCENARIOS / "unicycle_formation_sensing.toml").read_text())
    document["nonlinear"]["horizon"] = 5
    scenario = build_nonlinear_scenario(document["nonlinear"])
    landmarks = [[0.0, 20.0], [-40.0, -30.0]]
    setup = sensing_setup({**document["sensing"], "gps": False, "bearings": False,
                           "landmarks": landmarks}, scenario)
    assert setup.sensing.names[0] == ["odometry", "landmark 0", "landmark 1", "R2", "R3"]
    assert setup.targets[1] == [1, 1, 1, 0, 2]
    assert setup.sensing.angle_rows(0) == ()
    x = np.asarray(scenario.x0, dtype=float)
    y = setup.sensing.measure(0, x, 0)
    p0, p1 = x[0:2], x[4:6]
    np.testing.assert_allclose(y[1:], [np.hypot(*(np.array(landmarks[0]) - p0)),
                                       np.hypot(*(np.array(landmarks[1]) - p0)),
                                       np.hypot(*(p1 - p0)), np.hypot(*(x[8:10] - p0))],
                               rtol=1e-14)
