"""The sparse estimation experiment of a [sensing] scenario file: it runs end to end
(summary, report, figures), its claims are computed by their stated criteria, and a
bad [sensing] table is refused naming the key."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("jax")
pytest.importorskip("matplotlib")

from sparselqg.errors import ScenarioError  # noqa: E402
from sparselqg.studies.nonlinear import (  # noqa: E402
    FILTER_PEERS,
    adaptive_pattern,
    build_nonlinear_scenario,
    run_nonlinear,
    sensing_setup,
    skipping_pattern,
    summary_lines,
    vehicles,
    with_noise_scaled,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def small(name: str, **sensing) -> dict:
    """A scenario file of scenarios/, shortened to run in seconds."""
    document = tomllib.loads((SCENARIOS / name).read_text())
    document["nonlinear"]["horizon"] = 12
    document["sensing"].update(rollouts=40, sweep_rollouts=20, peer_rollouts=3,
                               audit_rollouts=1000, **sensing)
    return document


def test_the_formation_experiment_runs_and_reports_every_claim(tmp_path):
    document = small("unicycle_formation_sensing.toml", lambdas=[0.0, 0.1, 1.0],
                     noise_scales=[1.0, 3.0])
    summary = run_nonlinear(document, tmp_path)
    sensing = summary["sensing"]
    assert list(sensing["cases"]) == ["λ = 0", "λ = 0.1", "λ = 1", "adaptive"]
    assert sensing["sensors"][0] == ["GPS", "odometry", "R2", "R3"]
    assert sensing["targets"] == [[0, 0, 1, 2], [1, 1, 0, 2], [2, 2, 0, 1]]
    usage = [sensing["cases"][k]["usage"] for k in ("λ = 0", "λ = 0.1", "λ = 1")]
    assert usage[0] == 1.0 and usage[2] <= usage[1] < 1.0
    for case in sensing["cases"].values():
        assert len(case["cost_mean"]) == 3 and all(np.isfinite(case["cost_sem"]))
        assert 0.0 <= case["consistency"]["overall_inside"] <= 1.0
    assert sensing["noise_sweep"]["case"] == "adaptive"
    assert sensing["noise_sweep"]["scales"] == [1.0, 3.0]
    report = (tmp_path / "report.md").read_text()
    claims = [c["claim"] for c in sensing["claims"]]
    assert len(claims) == 6
    for claim in sensing["claims"]:
        assert f"### {claim['claim']}: {claim['verdict']}" in report
    assert "Where the linearisation stops being trustworthy" in report
    for stem in ("sensor_usage", "sensing_events", "consistency"):
        assert (tmp_path / f"{stem}.png").stat().st_size > 0
        assert (tmp_path / f"{stem}.pdf").stat().st_size > 0
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["sensing"]["cases"]["λ = 1"]["usage"] == usage[2]
    lines = summary_lines(written)
    assert lines[0].startswith("unicycle-formation: converged") and len(lines) == 5
    peers = sensing["peers"]
    assert list(peers) == [f"{k} ({how})" for how in ("audited", "statistical", "first-order")
                           for k in sensing["cases"]] + list(FILTER_PEERS.values())
    for label, row in peers.items():
        assert f"| {label} | {row['rollouts']} | {row['usage']:.3f} |" in report
        assert all(np.isfinite(row["cost_mean"])) and 0 <= row["overall_within_tolerance"] <= 1
    assert peers["λ = 0.1 (audited)"]["cost_mean"] == sensing["cases"]["λ = 0.1"]["cost_mean"]
    # the formation's design holds: its audit leaves nothing out
    assert all(case["left_out"] == [] for case in sensing["cases"].values())
    for label in FILTER_PEERS.values():
        assert peers[label]["usage"] == 1.0 and peers[label]["rollouts"] == 3


def test_a_noise_sweep_scales_every_noise_about_the_same_nominal():
    from sparselqg.nonlinear import solve_ilq_game
    document = small("unicycle_formation_sensing.toml")
    document["nonlinear"]["horizon"] = 6
    scenario = build_nonlinear_scenario(document["nonlinear"])
    setup = sensing_setup(document["sensing"], scenario)
    result = solve_ilq_game(setup.game, scenario.x0, max_iterations=300)
    scaled, again = with_noise_scaled(setup, result, 3.0)
    np.testing.assert_array_equal(again.x, result.x)
    np.testing.assert_allclose(again.lq_strategy.Gamma, result.lq_strategy.Gamma, rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(again.lq_strategy.alpha, result.lq_strategy.alpha, rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(again.lq_game.W, 9.0 * result.lq_game.W, rtol=1e-15)
    np.testing.assert_allclose(scaled.game.W, 9.0 * setup.game.W, rtol=1e-15)
    np.testing.assert_allclose(scaled.prior_cov, 9.0 * setup.prior_cov, rtol=1e-15)
    np.testing.assert_allclose(scaled.sensing.noise(1), 9.0 * setup.sensing.noise(1), rtol=1e-15)


def test_summary_lines_of_a_run_without_sensing():
    summary = {"scenario": "unicycle", "converged": False, "iterations": 7, "costs": [1.0, 2.5]}
    assert summary_lines(summary) == ["unicycle: NOT converged in 7 iterations; nominal costs "
                                      "1.00, 2.50"]


def test_the_intersection_agents_are_vehicles():
    scenario = build_nonlinear_scenario({"scenario": "intersection", "horizon": 5})
    fleet = vehicles(scenario.game)
    assert [(v.position, v.heading, v.speed, v.other) for v in fleet] == [
        ((0, 1), 2, 4, (3,)), ((5, 6), 7, 9, (8,)), ((10, 11), 12, 13, ())]
    setup = sensing_setup({"process_std": {"other": 0.1}, "lambdas": [0.5]}, scenario)
    assert setup.sensing.names[2] == ["GPS", "odometry", "car 1", "car 2"]
    W = np.diag(setup.game.W)
    assert W[3] == pytest.approx(0.01) and W[4] == pytest.approx(0.02**2)
    assert setup.sensing.angle_rows(0) == (4, 6)


def test_skipping_pattern_counts_growth_and_drops():
    used = [np.array([[1], [0], [0], [1], [1]], dtype=bool)]
    norm = np.array([[1.0, 2.0, 1.5, 1.0, 1.2]])
    grows, drops = skipping_pattern(used, norm)
    assert grows == 0.5            # skipped at t = 1 (grows) and t = 2 (falls)
    assert drops == 0.5            # measured at t = 3 (drops) and t = 4 (grows)


def test_the_honesty_claim_judges_by_the_nees_tolerance_and_the_outlying_rollouts():
    """A design a few per cent conservative at every step with no outlying rollout is
    honest although its average NEES leaves the χ² band (which tightens with the
    rollouts); one within the tolerance everywhere but with 2 % of its rollouts outlying
    is partly honest at best; one within it at 30 % of the steps is not."""
    import sparselqg.studies.nonlinear as study

    def case(within, outlying, in_band):
        return SimpleNamespace(consistency=SimpleNamespace(
            within=np.full(3, within), outlying=np.full(3, outlying), overall=in_band,
            median_fraction=np.full(3, 0.3)))
    claim = study._honesty_claim({"a": case(1.0, 0.0, 0.1), "b": case(1.0, 0.02, 0.95),
                                  "c": case(0.3, 0.0, 0.0)})
    assert claim["verdict"] == "a holds, b partly, c does not hold"
    assert "a: within 1.00, outlying 0.000, average in band 0.10" in claim["numbers"]


def test_adaptive_pattern_splits_by_dependence():
    lam = [np.array([[0.3, 5.0], [0.3, 1.0], [0.3, 2.0], [0.3, 2.0], [0.3, 2.0]])]
    used = [np.array([[0, 0], [0, 1], [1, 0], [0, 1], [0, 0]], dtype=bool)]
    design = SimpleNamespace(lam=lam, used=used, horizon=4)
    case = SimpleNamespace(design=SimpleNamespace(design=design))
    pattern = adaptive_pattern(case, L2=0.3)
    assert pattern["independent"] == 0.25 and pattern["depends"] == 0.5
    assert pattern["end_of_horizon"] == 0.5          # the last step of 4: (0, 1)


@pytest.mark.parametrize(("change", "message"), [
    ({"gps_sigma": -1.0}, "'sensing.gps_sigma' must be a positive number"),
    ({"gps_sigm": 1.0}, "unknown key 'sensing.gps_sigm'"),
    ({"rollouts": "many"}, "'sensing.rollouts' must be an integer"),
    ({"process_std": {"position": -0.1}}, "'sensing.process_std.position' must be a non-"),
    ({"prior_std": {"angle": 0.1}}, "unknown key 'sensing.prior_std.angle'"),
    ({"lambdas": [0.1, -1.0]}, "'sensing.lambdas' must be non-negative numbers"),
    ({"noise_scales": [0.0]}, "'sensing.noise_scales' must be positive numbers"),
    ({"lambdas": [], "adaptive": None}, "'sensing' needs 'lambdas' or 'adaptive'"),
    ({"adaptive": {"L1": 1.0}}, "'sensing.adaptive' needs the key 'L2'"),
    ({"adaptive": {"L1": 1.0, "L2": -1.0}}, "'sensing.adaptive': L2 must be a positive"),
    ({"penalty": "lasso"}, "'sensing.penalty' must be 'paper' or 'whitened'"),
    ({"agent_names": ["a", "b"]}, "'sensing.agent_names' must be 3 names"),
    ({"rollouts": 1}, "'sensing.rollouts' must be at least 2"),
])
def test_a_bad_sensing_table_names_the_key(change, message):
    document = tomllib.loads((SCENARIOS / "unicycle_formation_sensing.toml").read_text())
    table = {**document["sensing"], **change}
    table = {k: v for k, v in table.items() if v is not None}
    scenario = build_nonlinear_scenario({"scenario": "unicycle_formation", "horizon": 5})
    with pytest.raises(ScenarioError, match=message):
        sensing_setup(table, scenario)


def test_sensing_and_receding_horizon_are_not_combined(tmp_path):
    document = small("unicycle_formation_sensing.toml")
    document["receding"] = {"steps": 2}
    with pytest.raises(ScenarioError, match=r"\[sensing\] and \[receding\] cannot be combined"):
        run_nonlinear(document, tmp_path)
