"""Outputs of any valid game, and no output from an overflow (issue 12).

* ``run``, ``reproduce`` and ``compare`` write their files for one player and for
  horizons T = 1, 2, 3, saying in words what a short run cannot tell (no NaN);
  their expected costs match the textbook scalar LQG cost, computed here by hand.
* A single rollout has no standard error: ``null`` in JSON, an empty CSV cell and
  a sentence in the reports. Every JSON file is strict JSON.
* An overflow is an error naming the step where it first appears, which is
  checked against exact (rational) growth of the recursions.
"""

from __future__ import annotations

import csv
import importlib
import json
import math
import re
import sys
import warnings
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import sparselqg as sl
from sparselqg.errors import DimensionError, NotFiniteError, ScenarioWarning
from sparselqg.scenarios import formation_game
from sparselqg.schedules import random as random_schedule
from sparselqg.schedules import schedule_design
from sparselqg.studies import plots
from sparselqg.studies.cases import run_scenario_file
from sparselqg.studies.compare import compare
from sparselqg.studies.experiment import paper_cases, reproduce, run_cases
from sparselqg.studies.metrics import to_builtin
from sparselqg.studies.report import _covariance_claim, paper_report
from sparselqg.theory import bound_from_extremes

sys.path.insert(0, str(Path(__file__).parent))
from error_cases import game, obs, simulate  # noqa: E402

DBL_MAX = Fraction(sys.float_info.max)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NAN_WORD = re.compile(r"\bnan\b", re.IGNORECASE)

# The scalar game: x' = a x + b u + w, y = x + v, cost ½(q x² + r u²), ½ q x_T² at the end.
A, B, W, Q, R, V, MEAN, VAR = 0.9, 1.0, 0.1, 1.0, 1.0, 1.0, 0.5, 1.0


def one_player_file(folder: Path, horizon: int, rollouts: int) -> Path:
    path = folder / f"one_T{horizon}.toml"
    path.write_text(f"""\
[game]
horizon = {horizon}
state_dims = [1]
control_dims = [1]
A = [[{A}]]
B = [[{B}]]
W = [[{W}]]
Q = [[[{Q}]]]
q = [[0.0]]
R = [[[{R}]]]
r = [[0.0]]
[observations]
C = [[[1.0]]]
V = [[[{V}]]]
groups = [[1]]
[prior]
mean = [{MEAN}]
cov = [[{VAR}]]
[simulation]
rollouts = {rollouts}
""")
    return path


def scalar_lqg_cost(horizon: int) -> float:
    """The expected cost of the scalar game with the Kalman filter and the LQR gains:
    ½P_0(μ² + σ²) + ½Σ_t P_{t+1}w + ½Σ_t (r + b²P_{t+1})Γ_t² Σ_{t|t} (completing the
    square; the measurement of step t comes before its control)."""
    P = [0.0] * (horizon + 1)
    gain = [0.0] * horizon
    P[horizon] = Q
    for t in range(horizon - 1, -1, -1):
        gain[t] = B * P[t + 1] * A / (R + B * B * P[t + 1])
        P[t] = Q + A * A * P[t + 1] - (A * B * P[t + 1]) ** 2 / (R + B * B * P[t + 1])
    cost, prior = 0.5 * P[0] * (MEAN**2 + VAR), VAR
    for t in range(horizon):
        posterior = prior * V / (prior + V)
        cost += 0.5 * P[t + 1] * W + 0.5 * (R + B * B * P[t + 1]) * gain[t] ** 2 * posterior
        prior = A * A * posterior + W
    return cost


def strict_json(path: Path):
    """The file parsed as strict JSON: NaN and Infinity are not JSON."""
    def refuse(constant):
        raise AssertionError(f"{path.name} holds {constant}, which is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def assert_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE


# ----------------------------------------------------------------------- any N, any T


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_run_one_player_at_short_horizons(horizon, tmp_path):
    rollouts = horizon                      # 1 rollout: no standard error
    out = run_scenario_file(one_player_file(tmp_path, horizon, rollouts), out=tmp_path / "o",
                            show_progress=False)
    case = strict_json(out / "summary.json")["cases"]["case"]
    assert_png(out / "fig2_sensor_usage.png")
    assert case["sensor_usage"] == [[1.0]]
    assert case["expected_cost"] == [pytest.approx(scalar_lqg_cost(horizon), rel=1e-12)]
    if rollouts == 1:
        assert case["std_cost"] == [None]
    else:
        assert case["std_cost"][0] > 0


def test_reproduce_with_one_step_and_one_rollout(tmp_path):
    summary = reproduce(tmp_path / "r", n_rollouts=1, horizon=1, show_progress=False)
    assert strict_json(tmp_path / "r" / "summary.json") == summary
    report = (tmp_path / "r" / "report.md").read_text()
    assert not NAN_WORD.search(report), report
    for name in ("fig2_sensor_usage", "fig3_adaptive_lambda", "fig4_trajectories"):
        assert_png(tmp_path / "r" / f"{name}.png")
    assert "one control step: no halves to compare" in report
    assert "**not testable** in this run" in report
    assert "(one rollout: no standard error)" in report
    assert all(case["std_cost"] == [None] * 3 for case in summary["cases"].values())


@pytest.mark.parametrize("horizon", [2, 3])
def test_paper_report_at_horizons_two_and_three(horizon):
    """reproduce's report (without its figures, drawn above) for T = 2 and 3, where
    few or no steps skip or use every sensor."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)       # convention 4, reported
        scenario = formation_game("paper", horizon=horizon)
    _, results = run_cases(scenario, paper_cases(scenario.sensor_targets), r_th=0.5,
                           solver="native", n_rollouts=2, seed=0)
    summary = {"version": sl.__version__, "parameters": {
        "horizon": horizon, "r_th": 0.5, "solver": "native", "rollouts": 2, "seed": 0}}
    report = paper_report(scenario, results, summary)
    assert not NAN_WORD.search(report), report
    assert " ± " in report and "not testable" not in report
    assert "no agent-step with all sensors" in report      # λ = 50 and 1000 sense nothing


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_compare_one_player_at_short_horizons(horizon, tmp_path):
    rollouts = horizon
    out = compare(str(one_player_file(tmp_path, horizon, rollouts)), tmp_path / "c",
                  n_rollouts=rollouts, workers=0, show_progress=False)
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert "expected_cost_R1" in rows[0] and "expected_cost_R2" not in rows[0]
    dense = next(row for row in rows if row["method"] == "dense" and row["gains"] == "paper")
    assert float(dense["expected_cost"]) == pytest.approx(scalar_lqg_cost(horizon), rel=1e-12)
    errors = {row["mc_std_error"] for row in rows}
    report = (out / "comparison.md").read_text()
    assert not NAN_WORD.search(report), report
    assert_png(out / "comparison.png")
    if rollouts == 1:
        assert errors == {""}
        assert "1 rollout per design (seed 0): one rollout has no standard error" in report
    else:
        assert "" not in errors and "standard errors (median" in report


@pytest.mark.parametrize("change", [("Q = [[[1.0]]]", "Q = [[[0.0]]]"),        # costs 0
                                    ("r = [[0.0]]", "r = [[0.0]]\nc = [-10.0]")])  # < 0
def test_compare_of_costs_that_are_not_positive(change, tmp_path):
    """Relative changes and a log scale need positive costs: the report says
    differences instead, and the figure is linear."""
    path = one_player_file(tmp_path, 2, 2)
    path.write_text(path.read_text().replace(*change))
    out = compare(str(path), tmp_path / "c", n_rollouts=2, workers=0, show_progress=False)
    report = (out / "comparison.md").read_text()
    assert not re.search(r"\b(nan|inf)\b", report, re.IGNORECASE), report
    assert "(absolute)" in report
    assert_png(out / "comparison.png")


def test_claim_iii_in_words_from_hand_numbers():
    """T = 3: step 1 uses no sensor (trace 1 -> 3), step 2 all (3 -> 2.5); the second
    half's peak, 3, is more than 1.5 times the first half's, 1."""
    design = SimpleNamespace(used=[np.array([[1, 1], [0, 0], [1, 1], [1, 1]], dtype=bool)],
                             trace_post=np.array([[1.0, 3.0, 2.5, 9.0]]), horizon=3)
    assert _covariance_claim(design) == (
        "1 agent-step with no sensor, mean change of tr Σ_post +2.000; 1 agent-step with "
        "all sensors, mean change of tr Σ_post -0.500; peak tr Σ_post 3.000 "
        "(second half 3.000)", False)
    one_step = SimpleNamespace(used=[np.array([[0, 0], [1, 1]], dtype=bool)],
                               trace_post=np.array([[1.0, 0.5]]), horizon=1)
    assert _covariance_claim(one_step) == (
        "no agent-step with no sensor; no agent-step with all sensors; peak tr Σ_post 1.000 "
        "(one control step: no halves to compare)", None)


def test_sensor_usage_figure_of_one_agent(tmp_path):
    design = SimpleNamespace(used=[np.array([[1, 0], [0, 1], [1, 1]], dtype=bool)],
                             norm_post=np.array([[1.0, 2.0, 1.5]]))
    plots.plot_sensor_usage({"one": design}, [["a", "b"]], ["R1"], 0.1, tmp_path / "fig")
    assert_png(tmp_path / "fig.png")
    with pytest.raises(DimensionError, match=r"^agents\[0\] is 1, not one of the 1 agents "
                                             r"\(0 to 0\)$"):
        plots.plot_sensor_usage({"one": design}, [["a", "b"]], ["R1"], 0.1, tmp_path / "f",
                                agents=[1])


def test_undefined_numbers_become_null():
    assert to_builtin({"std": np.array([np.nan, 1.5]), "x": float("nan")}) == {
        "std": [None, 1.5], "x": None}


def test_results_beyond_the_machines_memory_are_refused_before_allocating(monkeypatch):
    """100 rollouts of the catalogue's game (N = 2, n = 2, T = 3) keeping x need
    8 bytes × 100 × (2 costs + 4 steps × 2 states) = 8000 bytes."""
    simulate_module = importlib.import_module("sparselqg.simulate.montecarlo")
    monkeypatch.setattr(simulate_module, "physical_memory", lambda: 7999)
    with pytest.raises(sl.SparseLQGError, match=r"^simulate needs 8\.0 kB of memory "):
        simulate(n_rollouts=100, keep=("x",))
    monkeypatch.setattr(simulate_module, "physical_memory", lambda: 8000)
    assert simulate(n_rollouts=100, keep=("x",)).x.shape == (100, 4, 2)


# ---------------------------------------------------------------------------- overflow


def first_step_beyond(values_backwards_or_forwards) -> int:
    """The index of the first value beyond the largest float."""
    return next(k for k, value in values_backwards_or_forwards if value > DBL_MAX)


def test_nash_overflow_step_is_where_the_value_function_leaves_the_floats():
    """A = 1.5 I, B = 0, Q = I: p_T = 1, p_t = 1 + 2.25 p_{t+1} exactly; P_t is
    symmetrised as P/2 + Pᵀ/2 (halves first, decision 42), so it overflows where
    p_t itself does, not where 2 p_t would."""
    T = 2000

    def doubled():
        p = Fraction(1)
        for t in range(T - 1, -1, -1):
            p = 1 + Fraction(9, 4) * p
            yield t, p
    expected = first_step_beyond(doubled())
    g = game(A=1.5 * np.eye(2), B=np.zeros((2, 2)), horizon=T)
    with pytest.raises(NotFiniteError, match=rf"overflows at t={expected}: the value "
                                             r"function's quadratic part P of player 0"):
        sl.solve_feedback_nash(g)


def unbounded_state_play(T: int):
    """No cost at all (Q = 0), no control (B = 0), no noise: x_t = 1.5^t exactly."""
    zeros = np.zeros((2, 2))
    g = game(A=1.5 * np.eye(2), B=zeros, Q=[zeros, zeros], W=zeros, horizon=T)
    strategy = sl.solve_feedback_nash(g)
    o = obs(horizon=T)
    d = sl.design_estimator(g, strategy, o, zeros, sl.ConstantRegularization(0.0))
    return g, strategy, o, d, np.ones(2), zeros


@pytest.mark.parametrize("keep", [(), ("x",)])
def test_state_overflow_step_is_where_one_point_five_to_the_t_leaves_the_floats(keep):
    T = 1800
    expected = first_step_beyond((t, Fraction(3, 2) ** t) for t in range(T + 1))
    play = unbounded_state_play(T)
    with pytest.raises(NotFiniteError, match=rf"^simulate: the state x overflows at "
                                             rf"t={expected} \(rollout 0\)"):
        sl.simulate(*play, n_rollouts=2, seed=0, keep=keep)
    with pytest.raises(NotFiniteError, match=rf"^expected_cost: the mean of the state "
                                             rf"overflows at t={expected}:"):
        sl.expected_cost(*play)


def unmeasured_overflow_step(T: int) -> int:
    """The first step at which σ_t = 2.25 σ_{t-1} + 0.1, σ_0 = 1 (exactly, in
    rationals) exceeds the largest float."""
    def variances():
        s = Fraction(1)
        for t in range(1, T + 1):
            s = Fraction(9, 4) * s + Fraction(1, 10)
            yield t, s
    return first_step_beyond(variances())


@pytest.mark.parametrize("propagation", ["structured", "dense"])
def test_covariance_overflow_step_is_where_the_unmeasured_error_leaves_the_floats(
        propagation):
    """A = 1.5 I, W = 0.1 I, no sensor used (a schedule that never measures):
    every agent's error is the same vector, e_{t+1} = A e_t + w, so σ_0 = 1 and
    σ_t = 2.25 σ_{t-1} + 0.1 exactly."""
    T = 900
    expected = unmeasured_overflow_step(T)
    g = game(A=1.5 * np.eye(2), horizon=T)
    with pytest.raises(NotFiniteError, match=rf"^the prior error covariance of agent 0 "
                                             rf"overflows at t={expected}:"):
        schedule_design(g, sl.solve_feedback_nash(g), obs(horizon=T), np.eye(2),
                        random_schedule(0.0), propagation=propagation)


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
@pytest.mark.parametrize("propagation", ["structured", "dense"])
def test_a_group_lasso_of_huge_numbers_is_solved_in_its_own_units(propagation, engine):
    """The same unbounded game under the group lasso with λ = 1e300 (C = V = I, one
    sensor per state): no sensor is used while the common error grows as
    σ_t = 2.25 σ_{t-1} + 0.1, until the lasso's shrinkage ‖K[ρ]‖/‖K*[ρ]‖ =
    1 - λ/(2σ(σ+1)) reaches r_th = ½, i.e. σ(σ+1) ≥ λ: near σ = 1e150, where SM's
    squares leave the floats. The lasso is solved in units of a power of two, so
    that step is found exactly (in rationals here), the measurement cuts the
    error by orders of magnitude, and the errors stay finite, where the sensors were
    once left unused until the covariance overflowed."""
    T = 900
    lam = Fraction(10) ** 300
    sigma, first_used = Fraction(1), None
    for t in range(T + 1):
        if t > 0:
            sigma = Fraction(9, 4) * sigma + Fraction(1, 10)
        if sigma * (sigma + 1) >= lam:
            first_used = t
            break
    assert 400 < first_used < unmeasured_overflow_step(T)
    horizon = first_used + 1       # beyond it, the agents' errors differ by 1e150 in scale
    g = game(A=1.5 * np.eye(2), horizon=horizon)
    d = sl.design_estimator(g, sl.solve_feedback_nash(g), obs(horizon=horizon), np.eye(2),
                            sl.ConstantRegularization(1e300), propagation=propagation,
                            engine=engine)
    used = np.flatnonzero(d.used[0].any(axis=1))
    assert used[0] == first_used and d.used[1][first_used].all()
    assert np.isfinite(d.trace_post).all()
    assert (d.trace_post[:, first_used] < 1e-20 * d.trace_prior[:, first_used]).all()


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_a_design_does_not_depend_on_the_units_of_its_covariances(engine):
    """Σ⁻, W and V all c = 2^400 times larger (covariances near 1e120 to 1e240) and
    λ c² larger: the same group lasso in other units, so the same gains and decisions
    and covariances c times larger, where the products SM and (KM - S)M leave the
    floats (solved in the lasso's own units). Once refused as an overflow."""
    c = 2.0 ** 400
    g = game(A=1.2 * np.eye(2), horizon=6)
    big = game(A=1.2 * np.eye(2), W=c * 0.1 * np.eye(2), horizon=6)
    strategy = sl.solve_feedback_nash(g)
    V = [np.array([[1.0, 0.3], [0.3, 2.0]])] * 2
    store = ("K", "Sigma_post")
    small_d = sl.design_estimator(g, strategy, obs(V=V, horizon=6), np.eye(2),
                                  sl.ConstantRegularization(0.8), engine=engine, store=store)
    big_d = sl.design_estimator(big, strategy, obs(V=[c * v for v in V], horizon=6),
                                c * np.eye(2), sl.ConstantRegularization(0.8 * c * c),
                                engine=engine, store=store)
    decisions = np.concatenate([u.ravel() for u in small_d.used])
    assert decisions.any() and not decisions.all()
    for i in range(2):
        np.testing.assert_array_equal(small_d.used[i], big_d.used[i])
        np.testing.assert_allclose(big_d.K[i], small_d.K[i], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(big_d.Sigma_post[i] / c, small_d.Sigma_post[i], rtol=1e-12)


def test_large_finite_results_are_results():
    """Σ = 1e160 I: the sums of squares overflow, the norms do not."""
    d = sl.design_estimator(game(), sl.solve_feedback_nash(game()), obs(), 1e160 * np.eye(2),
                            sl.ConstantRegularization(1.0))
    reference = [[math.hypot(*d.Sigma_post[i][t].ravel()) for t in range(4)]
                 for i in range(2)]
    np.testing.assert_allclose(d.norm_post, reference, rtol=1e-15)


def test_reset_bound_beyond_an_overflowing_product():
    """(s_min + v_min)² overflows but β = ½ · 1e155 · (1e155 + 1)² / (1e160 + 1) is a
    float; an exact β beyond the floats is +inf. No warning either way."""
    exact = Decimal(1) / 2 * Decimal(1e155) * (Decimal(1e155) + 1) ** 2 / (Decimal(1e160) + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bound_from_extremes(1e155, 1e160, 1.0, 1.0, 0.5, 4) == pytest.approx(
            float(exact), rel=1e-12)
        assert bound_from_extremes(1e200, 1e200, 1.0, 1.0, 0.5, 4) == np.inf


def test_tracking_errors_of_a_path_at_half_the_amplitude_in_x_and_none_in_y():
    from sparselqg.studies.report import tracking_errors

    t = np.arange(11.0)
    reference = np.column_stack([np.cos(t), np.sin(3 * t)])
    path = np.column_stack([0.5 * np.cos(t), np.zeros_like(t)])
    rng = np.random.default_rng(4)
    noise = rng.normal(size=(3, 11, 2))
    x = path + noise - noise.mean(axis=0)            # rollouts whose mean is the path
    e = tracking_errors(x, reference)
    ref_rms = np.sqrt(np.mean(reference**2, axis=0))
    np.testing.assert_allclose(e["reference"], ref_rms, rtol=1e-14)
    np.testing.assert_allclose(e["mean_path"], [0.5 * ref_rms[0], ref_rms[1]], rtol=1e-12)
    np.testing.assert_allclose(e["amplitude"], [0.5, 0.0], atol=1e-12)
    rollouts = [np.sqrt(np.mean([(x[r, k, a] - reference[k, a]) ** 2 for r in range(3)
                                 for k in range(11)])) for a in range(2)]
    np.testing.assert_allclose(e["rollouts"], rollouts, rtol=1e-12)


def test_the_report_gives_a_tracking_verdict():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        scenario = formation_game("paper", horizon=30)
    _, results = run_cases(scenario, paper_cases(scenario.sensor_targets), r_th=0.5,
                           solver="native", n_rollouts=5, seed=0)
    summary = {"version": sl.__version__, "parameters": {
        "horizon": 30, "r_th": 0.5, "solver": "native", "rollouts": 5, "seed": 0}}
    report = paper_report(scenario, results, summary)
    section = report[report.index("## Tracking"):]
    assert section.count("| λ = ") == 3 and "| adaptive" in section
    assert "in y does not follow the reference at all" in section
    assert "**not supported**" in section


def test_reset_guaranteed_fraction_is_null_where_the_bound_is_undefined(tmp_path):
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "two_player_partial.toml"
    out = run_scenario_file(scenario, tmp_path / "o", show_progress=False)   # C ≠ I always
    case = strict_json(out / "summary.json")["cases"]["case"]
    assert case["reset_guaranteed_fraction"] == [None, None]
