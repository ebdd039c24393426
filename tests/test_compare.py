"""``sparselqg compare``: end to end on a short horizon, the rows against direct designs,
the same numbers on Dask and in this process, and the errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem, zero_thresholds
from sparselqg import schedules
from sparselqg.cli import COMMANDS, build_parser
from sparselqg.errors import ScenarioError, SparseLQGError
from sparselqg.studies import compare as compare_module
from sparselqg.studies.cases import builtin_scenario
from sparselqg.studies.compare import (
    CompareTask,
    compare,
    comparison_tasks,
    lambda_grid,
    run_comparison,
    write_comparison,
    zero_lambda,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HORIZON = 8


def compare_command(argv):
    """``sparselqg compare ARGV`` through the command line's parser and command."""
    COMMANDS["compare"](build_parser().parse_args(["compare", *argv]))


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "out"
    compare_command(["--out", str(out), "--horizon", str(HORIZON), "--rollouts", "30",
                     "--seed", "3", "--workers", "0", "--quiet"])
    return out


@pytest.fixture(scope="module")
def formation():
    return formation_problem(HORIZON)


def test_compare_writes_csv_figure_and_summary(short_run, formation):
    rows = read_rows(short_run / "comparison.csv")
    grid = lambda_grid(formation[0])
    lambdas = [float(r["parameter"]) for r in rows[::2] if r["method"] == "group_lasso"]
    assert set(grid) <= set(lambdas)                 # the log-spaced grid, and its bisections
    tasks = comparison_tasks(3, lambdas)
    assert len(rows) == 2 * len(tasks)
    assert list(rows[0]) == ["method", "parameter", "gains", "sensor_usage",
                             "expected_cost_R1", "expected_cost_R2", "expected_cost_R3",
                             "expected_cost", "mc_mean_cost", "mc_std_error",
                             "mean_trace_Sigma_post"]
    assert [r["gains"] for r in rows] == ["paper", "refit"] * len(tasks)
    # every method but the whitened lasso, which --penalty whitened|both adds
    assert {r["method"] for r in rows} == set(compare_module.METHODS) - {"whitened_lasso"}
    for suffix in ("png", "pdf"):
        assert (short_run / f"comparison.{suffix}").stat().st_size > 1000
    assert (short_run / "comparison.png").read_bytes()[:8] == PNG_SIGNATURE
    report = (short_run / "comparison.md").read_text()
    for band in ("≤ 10.0%", "10.0%–25.0%", "25.0%–50.0%", "50.0%–100.0%"):
        assert f"**usage {band}**" in report
    # the best design of the sparsest band, recomputed from the csv
    sparse = [r for r in rows if float(r["sensor_usage"]) <= 0.1]
    best = min(sparse, key=lambda r: float(r["expected_cost"]))
    line = next(ln for ln in report.splitlines() if ln.startswith("- **usage ≤ 10.0%**"))
    assert f"{float(best['expected_cost']):,.1f} by {best['method']}" in line
    for r in rows:
        total = sum(float(r[f"expected_cost_R{i}"]) for i in (1, 2, 3))
        assert float(r["expected_cost"]) == pytest.approx(total, rel=1e-12)
        # 30 seeded rollouts: the Monte Carlo mean within 5 standard errors of the exact cost
        assert abs(float(r["mc_mean_cost"]) - float(r["expected_cost"])) <= \
            5 * float(r["mc_std_error"])


def test_rows_match_direct_designs(short_run, formation):
    sc, strategy = formation
    rows = {(r["method"], r["parameter"], r["gains"]): r
            for r in read_rows(short_run / "comparison.csv")}
    args = (sc.game, strategy, sc.observations, sc.prior_cov)

    def exact(design):
        return sl.expected_cost(sc.game, strategy, sc.observations, design, sc.x0_mean,
                                sc.prior_cov)

    lam = next(key[1] for key in rows if key[0] == "group_lasso"
               and 0.2 < float(rows[key]["sensor_usage"]) < 0.9)     # a sparse design
    lasso = sl.design_estimator(*args, sl.ConstantRegularization(float(lam)))
    cases = {("group_lasso", lam, "paper"): lasso,
             ("group_lasso", lam, "refit"): schedules.refit_design(*args, lasso),
             ("greedy", "1", "refit"): schedules.schedule_design(*args, schedules.greedy(1),
                                                                 "refit"),
             ("random", "0.25", "paper"): schedules.schedule_design(
                 *args, schedules.random(0.25, 3))}
    for key, design in cases.items():
        cost = exact(design)
        assert float(rows[key]["expected_cost"]) == pytest.approx(cost.sum(), rel=1e-10)
        assert float(rows[key]["sensor_usage"]) == pytest.approx(
            np.mean([u[:-1].mean() for u in design.used]), rel=1e-12)
    for gains in ("paper", "refit"):         # every sensor: one design four ways
        costs = {float(rows[key]["expected_cost"]) for key in [
            ("group_lasso", "0.0", gains), ("dense", "", gains), ("periodic", "1", gains),
            ("greedy", "3", gains)]}
        assert max(costs) - min(costs) <= 1e-9 * max(costs)


def test_dask_gives_the_same_rows_as_in_process(formation):
    sc, _ = formation
    tasks = [CompareTask("group_lasso", 50.0), CompareTask("random", 0.5),
             CompareTask("greedy", 1)]
    here = run_comparison(sc, n_rollouts=10, seed=1, tasks=tasks, workers=0)
    on_dask = run_comparison(sc, n_rollouts=10, seed=1, tasks=tasks, workers=2)
    assert here == on_dask


def test_compare_refuses_bad_arguments(tmp_path, short_run, formation):
    sc, _ = formation
    with pytest.raises(ScenarioError, match="--out .* already holds results"):
        compare(None, short_run, horizon=HORIZON, workers=0, show_progress=False)
    with pytest.raises(ScenarioError, match="SCENARIO 'nowhere.toml'"):
        compare("nowhere.toml", tmp_path / "a", show_progress=False)
    with pytest.raises(ScenarioError, match="--horizon"):
        compare(None, tmp_path / "b", horizon=0, show_progress=False)
    with pytest.raises(ScenarioError, match="--rollouts"):
        run_comparison(sc, n_rollouts=0, tasks=[])
    with pytest.raises(ScenarioError, match="--seed"):
        run_comparison(sc, seed=-1, tasks=[])
    with pytest.raises(ScenarioError, match="--workers sizes the local cluster"):
        run_comparison(sc, workers=2, scheduler="tcp://127.0.0.1:1", tasks=[])
    with pytest.raises(ScenarioError, match="solver"):
        run_comparison(sc, solver="gurobi", tasks=[])
    with pytest.raises(ScenarioError, match="task method"):
        run_comparison(sc, tasks=[CompareTask("oracle")])
    with pytest.raises(SparseLQGError, match="periodic: k"):
        run_comparison(sc, tasks=[CompareTask("periodic", 0)], workers=0)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["compare", "--rollouts", "0"])


def test_compare_reads_a_scenario_file(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = 4\n\n[design]\nr_th = 0.7\n')
    out = compare(str(path), tmp_path / "out", n_rollouts=5, workers=0, show_progress=False)
    report = (out / "comparison.md").read_text()
    assert "horizon T = 4" in report and "r_th = 0.7" in report


# ----------------------------------------------------------------------------- the λ grid


def _largest_threshold(design, observations):
    """max over agents, steps and sensors of ‖2ΣCᵀ(CΣCᵀ+V)[ρ]‖_F on the design's priors."""
    return max(zero_thresholds(design.Sigma_prior[i][t], observations.C[i][t],
                               observations.V[i][t], observations.groups[i]).max()
               for i in range(observations.n_agents)
               for t in range(len(design.Sigma_prior[i])))


def test_the_grid_top_is_the_smallest_lambda_that_uses_no_sensor(formation):
    sc, strategy = formation
    top = zero_lambda(sc, strategy)
    grid = lambda_grid(sc, strategy)
    assert grid[0] == 0.0 and grid[-1] == pytest.approx(top, rel=1e-12)
    assert all(a < b for a, b in zip(grid, grid[1:], strict=False))
    args = (sc.game, strategy, sc.observations, sc.prior_cov)
    at_top = sl.design_estimator(*args, sl.ConstantRegularization(top))
    # K = 0 at every step, and every group's zero condition holds on the design's own
    # priors, with equality at some agent and step
    assert all(not np.any(K) for K in at_top.K)
    assert _largest_threshold(at_top, sc.observations) == pytest.approx(top, rel=1e-12)
    below = 0.999 * top
    just_below = sl.design_estimator(*args, sl.ConstantRegularization(below))
    assert _largest_threshold(just_below, sc.observations) > below   # some group not zero


def test_a_custom_scenario_spans_usage_from_all_to_none(tmp_path):
    out = compare("scenarios/two_player_partial.toml", tmp_path / "out", n_rollouts=5,
                  workers=0, show_progress=False)
    lasso = [r for r in read_rows(out / "comparison.csv")
             if r["method"] == "group_lasso" and r["gains"] == "paper"]
    usage = [float(r["sensor_usage"]) for r in lasso]
    assert usage[0] == 1.0 and usage[-1] == 0.0
    assert sum(0.0 < u < 1.0 for u in usage) >= 5
    assert "No group lasso design falls" not in (out / "comparison.md").read_text()


def test_lambdas_and_horizon_of_a_custom_file(tmp_path):
    compare_command(["scenarios/two_player_partial.toml", "--out", str(tmp_path / "out"),
                     "--lambdas", "0,0.01,1e3", "--horizon", "6", "--rollouts", "5",
                     "--workers", "0", "--quiet"])
    rows = read_rows(tmp_path / "out" / "comparison.csv")
    assert [r["parameter"] for r in rows if r["method"] == "group_lasso"] == \
        ["0.0", "0.0", "0.01", "0.01", "1000.0", "1000.0"]
    assert "horizon T = 6" in (tmp_path / "out" / "comparison.md").read_text()
    for bad in ("1,-2", "1,x", "1,1", "nan"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["compare", "--lambdas", bad])
    varying = tmp_path / "varying.toml"
    varying.write_text(open("scenarios/two_player_partial.toml").read()
                       .replace("horizon = 40\n", ""))
    with pytest.raises(ScenarioError, match="--horizon: .* has no 'game.horizon' key"):
        compare(str(varying), tmp_path / "v", horizon=5, show_progress=False)


def test_the_python_api_names_what_is_missing(tmp_path, formation):
    sc, _ = formation
    rows = run_comparison(sc, n_rollouts=5, workers=0, tasks=[CompareTask("dense")])
    parameters = {"r_th": 0.5, "solver": "native", "rollouts": 5, "seed": 0}
    with pytest.raises(ScenarioError, match="parameters lacks 'rollouts', 'seed'"):
        write_comparison(tmp_path, rows, sc, {"r_th": 0.5, "solver": "native"})
    with pytest.raises(ScenarioError, match=r"rows\[1\] lacks 'mc_mean_cost'"):
        write_comparison(tmp_path, [rows[0], {k: v for k, v in rows[1].items()
                                              if k != "mc_mean_cost"}], sc, parameters)
    with pytest.raises(ScenarioError, match="scenario must be the Scenario"):
        write_comparison(tmp_path, rows, None, parameters)
    with pytest.raises(ScenarioError, match="scenario must be a Scenario"):
        run_comparison(object(), tasks=[])
    with pytest.raises(ScenarioError, match="lambdas must hold finite numbers"):
        comparison_tasks(2, lambdas=[0, -1])
    with pytest.raises(ScenarioError, match="give tasks or lambdas"):
        run_comparison(sc, tasks=[], lambdas=[0])
    write_comparison(tmp_path, rows, sc, parameters)
    assert (tmp_path / "comparison.md").is_file()


def test_both_penalty_forms_on_their_own_grids():
    """--penalty both: the whitened group lasso's rows beside the paper's, each on
    the λ grid sized by its own zero condition (the whitened one on the whitened
    measurement model), each spanning 100 % to 0 % sensor usage."""
    from sparselqg.studies import compare as cmp

    sc = sl.scenarios.highway_merge(horizon=20, merge_step=10, tunnel=(5, 12))
    rows = cmp.run_comparison(sc, n_rollouts=5, workers=0, penalty="both",
                              tasks=None)
    for method in ("group_lasso", "whitened_lasso"):
        usage = [row["sensor_usage"] for row in rows if row["method"] == method]
        assert max(usage) == 1.0 and min(usage) == 0.0 and len(set(usage)) > 4
    whitened_top = cmp.zero_lambda(sc, penalty="whitened")
    design = sl.design_estimator(sc, sl.solve_feedback_nash(sc.game),
                                 regularization=sl.ConstantRegularization(whitened_top),
                                 penalty="whitened")
    assert not any(u.any() for u in design.used)
    # the top is the largest 2‖(S̃M̃)[ρ]‖ of the whitened model over the priors of
    # the design that uses no sensor: computed here with plain numpy
    from sparselqg.design import whitened_observations

    strategy = sl.solve_feedback_nash(sc.game)
    unused = schedules.schedule_design(sc, strategy, schedule=schedules.greedy(0),
                                       store=("Sigma_prior",))
    white = whitened_observations(sc.observations)[0]
    largest = 0.0
    for i in range(white.n_agents):
        edges = np.cumsum([0, *white.groups[i]])
        for t, Sigma in enumerate(unused.Sigma_prior[i]):
            C, V = white.C[i][t], white.V[i][t]
            G = Sigma @ C.T @ (C @ Sigma @ C.T + V)
            largest = max(largest, max(2 * np.linalg.norm(G[:, a:b])
                                       for a, b in zip(edges[:-1], edges[1:], strict=True)))
    assert whitened_top == pytest.approx(largest, rel=1e-12)
    with pytest.raises(ScenarioError, match="--penalty must be one of"):
        cmp.run_comparison(sc, penalty="units")


# ------------------------------------------- the scenario's penalty; the whole usage curve


def mixed_noise_platoon(n_vehicles=3, horizon=8, dt=0.5):
    """A platoon on a line, vehicle j's state (position, speed): each agent reads the
    GPS position of every vehicle (σ = 3 m), a radar gap to the vehicle ahead
    (σ = 0.1 m; the leader's to its follower) and its own wheel speed (σ = 0.05 m/s):
    noise levels 60× apart within one agent. Player i keeps its speed low and its gap
    (the leader: its position) near zero."""
    from sparselqg.scenarios.base import Scenario

    N, n = n_vehicles, 2 * n_vehicles
    A, B = np.eye(n), np.zeros((n, N))
    for j in range(N):
        A[2 * j, 2 * j + 1] = dt
        B[2 * j:2 * j + 2, j] = 0.5 * dt**2, dt

    def row(*entries):
        r = np.zeros(n)
        for k, value in entries:
            r[k] = value
        return r

    ahead = [1 if i == 0 else i - 1 for i in range(N)]
    Q = np.zeros((N, horizon + 1, n, n))
    R = np.zeros((N, horizon, N, N))
    C, V = [], []
    for i in range(N):
        kept = row((0, 1.0)) if i == 0 else row((2 * ahead[i], 1.0), (2 * i, -1.0))
        Q[i] = np.outer(kept, kept) + np.outer(row((2 * i + 1, 1.0)), row((2 * i + 1, 1.0)))
        R[i, :, i, i] = 1.0
        C.append(np.array([*(row((2 * j, 1.0)) for j in range(N)),
                           row((2 * ahead[i], 1.0), (2 * i, -1.0)), row((2 * i + 1, 1.0))]))
        V.append(np.diag([3.0**2] * N + [0.1**2, 0.05**2]))
    W = np.diag(np.tile([1e-3, 1e-2], N))
    game = sl.LQGame(A, B, Q, np.zeros((N, horizon + 1, n)), R, np.zeros((N, horizon, N)), W,
                     state_dims=[2] * N, control_dims=[1] * N, horizon=horizon)
    names = [[f"gps{j + 1}" for j in range(N)] + ["gap", "speed"]] * N
    obs = sl.Observations(C, V, [[1] * (N + 2)] * N, names)
    x0 = np.zeros(n)
    x0[0::2] = -10.0 * np.arange(N)
    return Scenario(game, obs, np.diag(np.tile([25.0, 1.0], N)), x0, name="platoon",
                    params={"horizon": horizon, "dt": dt})


@pytest.fixture(scope="module")
def platoon_rows():
    return run_comparison(mixed_noise_platoon(), n_rollouts=5, workers=0, penalty="both")


def lasso_curve(rows, method):
    """(λ, usage) of a lasso method's rows with the paper's gains, λ increasing."""
    points = sorted((float(r["parameter"]), float(r["sensor_usage"])) for r in rows
                    if r["method"] == method and r["gains"] == "paper")
    return [lam for lam, _ in points], [u for _, u in points]


@pytest.mark.parametrize("method", ["group_lasso", "whitened_lasso"])
def test_the_default_grid_leaves_no_gap_in_usage_over_ten_points(platoon_rows, method):
    """On mixed sensor noise the log-spaced grid jumps in usage (the whitened lasso
    from 100 % at λ = 0 to 7 % at its first positive λ); bisection in log λ closes
    every gap to 10 points, or says why a gap is left (a jump, the cap)."""
    lambdas, usage = lasso_curve(platoon_rows, method)
    assert usage[0] == 1.0 and usage[-1] == 0.0
    assert lambdas == sorted(set(lambdas)) and len(lambdas) <= compare_module.MAX_LAMBDAS
    gaps = np.abs(np.diff(usage))
    left = compare_module.usage_gaps(lambdas, usage)
    assert [(g.low, g.high) for g in left] == \
        [(lambdas[k], lambdas[k + 1]) for k in np.flatnonzero(gaps > 0.1 + 1e-9)]
    assert all(g.reason in ("jump", "cap") for g in left)
    assert gaps.max() <= 0.1 + 1e-9 or left
    # the csv's rows are the lasso's λ in increasing order, both gains each
    methods = [r["method"] for r in platoon_rows]
    first = methods.index(method)
    block = platoon_rows[first:first + 2 * len(lambdas)]
    assert [r["parameter"] for r in block[::2]] == lambdas
    assert [r["gains"] for r in block] == ["paper", "refit"] * len(lambdas)


def test_gaps_that_bisection_cannot_close_are_named():
    gaps = compare_module.usage_gaps([0.0, 1.0, 2.0, 2.001, 5.0], [1.0, 0.95, 0.5, 0.2, 0.0])
    assert [(g.low, g.high, g.reason) for g in gaps] == \
        [(1.0, 2.0, "open"), (2.0, 2.001, "jump"), (2.001, 5.0, "open")]
    lambdas = list(np.geomspace(1.0, 2.0, compare_module.MAX_LAMBDAS))
    capped = compare_module.usage_gaps(lambdas, [1.0] * (len(lambdas) - 1) + [0.0])
    assert [g.reason for g in capped] == ["cap"]


def test_the_report_says_how_far_the_grid_was_refined(tmp_path, platoon_rows):
    sc = mixed_noise_platoon()
    write_comparison(tmp_path, platoon_rows, sc, {"r_th": 0.5, "solver": "native",
                                                  "rollouts": 5, "seed": 0})
    report = (tmp_path / "comparison.md").read_text()
    for method in ("group_lasso", "whitened_lasso"):
        widest = np.max(np.abs(np.diff(lasso_curve(platoon_rows, method)[1])))
        assert f"({method}, docs/penalty.md) at " in report
        assert f"The largest gap in usage between neighbouring λ is {100 * widest:.1f} " \
               "points" in report


def test_the_refined_grid_is_the_same_on_dask():
    sc = mixed_noise_platoon(horizon=6)
    here = run_comparison(sc, n_rollouts=3, workers=0, penalty="whitened")
    on_dask = run_comparison(sc, n_rollouts=3, workers=2, penalty="whitened")
    assert here == on_dask
    assert len(lasso_curve(here, "whitened_lasso")[0]) > compare_module.N_LAMBDAS + 1


def test_a_whitened_scenario_file_runs_and_names_the_whitened_lasso(tmp_path):
    """[design] penalty = "whitened" is the penalty compare runs, labelled as such;
    --penalty overrides it."""
    path = tmp_path / "white.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = 4\n\n'
                    '[design]\npenalty = "whitened"\n')
    out = compare(str(path), tmp_path / "out", n_rollouts=3, workers=0, show_progress=False)
    rows = read_rows(out / "comparison.csv")
    lasso = {r["method"] for r in rows} & {"group_lasso", "whitened_lasso"}
    assert lasso == {"whitened_lasso"}
    sc = builtin_scenario("formation", {"horizon": 4})
    top = max(float(r["parameter"]) for r in rows if r["method"] == "whitened_lasso")
    assert top == pytest.approx(zero_lambda(sc, penalty="whitened"), rel=1e-12)
    report = (out / "comparison.md").read_text()
    # every band says where the whitened lasso stands, and nothing of a lasso not run
    assert report.count("whitened group lasso") >= 4 and "No group lasso" not in report
    assert "group-lasso" not in report
    compare_command([str(path), "--out", str(tmp_path / "paper"), "--penalty", "paper",
                     "--rollouts", "3", "--workers", "0", "--quiet"])
    paper = {r["method"] for r in read_rows(tmp_path / "paper" / "comparison.csv")}
    assert "group_lasso" in paper and "whitened_lasso" not in paper


def test_a_scenario_files_sensor_costs_weigh_the_lasso(tmp_path):
    """design.sensor_costs multiply each sensor's λ in compare as in run; the grid's
    top is the smallest λ that uses no sensor with them."""
    path = tmp_path / "costly.toml"
    path.write_text('[scenario]\nbuiltin = "formation"\nhorizon = 4\n\n'
                    '[design]\nsensor_costs = [[2, 3, 4], [2, 3, 4], [2, 3, 4]]\n')
    out = compare(str(path), tmp_path / "out", n_rollouts=3, workers=0, show_progress=False)
    rows = [r for r in read_rows(out / "comparison.csv") if r["method"] == "group_lasso"]
    sc = builtin_scenario("formation", {"horizon": 4})
    costs = [[2, 3, 4]] * 3
    top = zero_lambda(sc, sensor_costs=costs)
    assert max(float(r["parameter"]) for r in rows) == pytest.approx(top, rel=1e-12)
    assert top < zero_lambda(sc)
    strategy = sl.solve_feedback_nash(sc.game)
    design = sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(top),
                                 sensor_costs=costs)
    assert not any(u.any() for u in design.used)
    row = next(r for r in rows if r["gains"] == "paper" and 0 < float(r["sensor_usage"]) < 1)
    lam = float(row["parameter"])
    direct = sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(lam),
                                 sensor_costs=costs)
    assert float(row["expected_cost"]) == pytest.approx(
        sl.expected_cost(sc.game, strategy, sc.observations, direct, sc.x0_mean,
                         sc.prior_cov).sum(), rel=1e-10)
