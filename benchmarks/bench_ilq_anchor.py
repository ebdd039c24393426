"""The intersection beside its C++ anchor, HJReachability/ilqgames, in one run.

Run: ``python benchmarks/bench_ilq_anchor.py ILQGAMES_SOURCES [--build DIR] [--states 25 100]
[--runs 3] [--steps 19]``. ILQGAMES_SOURCES is a copy of ilqgames' public sources (its
``include/`` and ``src/``); nothing of them is kept in this repository. The benchmark
builds their non-GUI sources with ``g++ -O3`` into DIR (default
``$XDG_CACHE_HOME/sparselqg/ilqgames-build``, outside the repository; objects are
reused by later runs and across horizons where the horizon does not reach them), once
per horizon (ilqgames fixes its horizon at compile time,
``time::kTimeHorizon`` in ``utils/types.h``: the copy of the headers in DIR is
patched, never the sources given), with a driver written from :data:`DRIVER` below
(our code, not theirs). It skips with one line when g++, Eigen, glog or gflags are
missing.

The problem is ours, stated with their classes: scenarios.INTERSECTION (the 14-state
intersection of ilqgames at f079a38: 5-D cars, its weights, x0 and goal window)
built from ilqgames' own cost and dynamics classes, and on our side
``intersection(horizon=N, convention="ilqgames")`` (N states, N - 1 controls, the goal
window on the last stages). The benchmark checks the match first: our costs of the
C++ solver's own final trajectory against the costs it reports (float32 in C++).

Timed, in the same run, each side ``--runs`` times (min-max):

* the first solve from zero controls to ilqgames' stopping rule, no state of
  successive operating points moving more than 0.1 (``stop_state_change=0.1`` here;
  in C++ its log's operating points give the iterate, and a solve capped at that many
  iterations is timed), and to its own rule (its merit function's change below
  ``convergence_tolerance``); ours also to max|α| ≤ 1e-6;
* the receding horizon: ``--steps`` re-solves, each from the state one step on,
  warm-started from the previous solution shifted by one step (the C++ driver shifts
  the operating point and strategies itself, and solves each by a fresh solver to its
  own rule; ours to ilqgames' rule, the goal window counted from each re-solve's
  start as ilqgames counts it), median and max of a re-solve and how many did not
  converge;
* our compilation apart (the first calls in this process).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

#: ilqgames' sources that need a GUI (OpenGL, ImGui) or are examples of their own.
GUI_OR_EXAMPLE = re.compile(r"(control_sliders|cost_inspector|top_down_renderer|example)")

#: The C++ driver: scenarios.INTERSECTION stated with ilqgames' classes, its solver
#: timed to both stopping rules and over a receding horizon. Arguments: runs, receding
#: steps, state and control regularisation. Prints one JSON object.
DRIVER = r"""
#include <ilqgames/cost/final_time_cost.h>
#include <ilqgames/cost/proximity_cost.h>
#include <ilqgames/cost/quadratic_cost.h>
#include <ilqgames/cost/quadratic_polyline2_cost.h>
#include <ilqgames/cost/semiquadratic_cost.h>
#include <ilqgames/cost/semiquadratic_polyline2_cost.h>
#include <ilqgames/dynamics/concatenated_dynamical_system.h>
#include <ilqgames/dynamics/single_player_car_5d.h>
#include <ilqgames/dynamics/single_player_unicycle_4d.h>
#include <ilqgames/geometry/polyline2.h>
#include <ilqgames/solver/ilq_solver.h>
#include <ilqgames/solver/problem.h>
#include <ilqgames/solver/solver_params.h>
#include <ilqgames/utils/relative_time_tracker.h>
#include <ilqgames/utils/solver_log.h>
#include <ilqgames/utils/types.h>
#include <glog/logging.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <vector>

using namespace ilqgames;
using Car = SinglePlayerCar5D;
using Walker = SinglePlayerUnicycle4D;

static float state_reg = 1.0, control_reg = 10.0;
static bool last_success = false;   // whether the last timed solve ended without a failure

// scenarios.INTERSECTION (sparselqg): the three-player intersection at f079a38.
class Intersection : public Problem {
 public:
  void ConstructDynamics() {
    dynamics_.reset(new ConcatenatedDynamicalSystem(
        {std::make_shared<Car>(4.0), std::make_shared<Car>(4.0),
         std::make_shared<Walker>()}));
  }
  void ConstructInitialState() {
    x0_ = VectorXf::Zero(14);
    const float x0[14] = {-2.0, -30.0, M_PI_2, 0.0, 5.0, -10.0, 45.0, -M_PI_2,
                          0.0, 5.0, -11.0, 16.0, 0.0, 1.25};
    for (int k = 0; k < 14; k++) x0_(k) = x0[k];
  }
  void ConstructPlayerCosts() {
    const float x1 = -2.0, x2 = -10.0, y3 = 16.0;
    const std::vector<Polyline2> lanes = {
        Polyline2({Point2(x1, -1000.0), Point2(x1, 1000.0)}),
        Polyline2({Point2(x2, 1000.0), Point2(x2, 18.0), Point2(x2 + 0.5, 15.0),
                   Point2(x2 + 1.0, 14.0), Point2(x2 + 3.0, 12.5),
                   Point2(x2 + 6.0, 12.0), Point2(1000.0, 12.0)}),
        Polyline2({Point2(-1000.0, y3), Point2(1000.0, y3)})};
    const Dimension px[3] = {0, 5, 10}, py[3] = {1, 6, 11}, v[3] = {4, 9, 13};
    const float nominal_v[3] = {8.0, 5.0, 1.5}, max_v[3] = {12.0, 12.0, 2.0};
    const float proximity[3] = {50.0, 50.0, 10.0};
    const float goal[3][2] = {{-6.0, 600.0}, {500.0, 12.0}, {100.0, 16.0}};
    const Time goal_from = time::kTimeHorizon - 0.5 - 0.5 * time::kTimeStep;
    for (int i = 0; i < 3; i++) {
      player_costs_.emplace_back("P", state_reg, control_reg);
      PlayerCost& c = player_costs_.back();
      const auto pos = std::make_pair(px[i], py[i]);
      c.AddStateCost(std::make_shared<QuadraticPolyline2Cost>(25.0, lanes[i], pos));
      c.AddStateCost(std::make_shared<SemiquadraticPolyline2Cost>(100.0, lanes[i], pos,
                                                                  2.5, true));
      c.AddStateCost(std::make_shared<SemiquadraticPolyline2Cost>(100.0, lanes[i], pos,
                                                                  -2.5, false));
      c.AddStateCost(std::make_shared<QuadraticCost>(10.0, v[i], nominal_v[i]));
      c.AddStateCost(std::make_shared<SemiquadraticCost>(10.0, v[i], max_v[i], true));
      c.AddStateCost(std::make_shared<SemiquadraticCost>(10.0, v[i], 1.0, false));
      c.AddControlCost(i, std::make_shared<QuadraticCost>(0.1, -1, 0.0));
      for (int j = 0; j < 3; j++)
        if (j != i)
          c.AddStateCost(std::make_shared<ProximityCost>(
              proximity[i], pos, std::make_pair(px[j], py[j]), 6.0));
      c.AddStateCost(std::make_shared<FinalTimeCost>(
          std::make_shared<QuadraticCost>(0.1, px[i], goal[i][0]), goal_from));
      c.AddStateCost(std::make_shared<FinalTimeCost>(
          std::make_shared<QuadraticCost>(0.1, py[i], goal[i][1]), goal_from));
    }
  }
};

static double seconds_since(std::chrono::steady_clock::time_point began) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - began).count();
}

static std::shared_ptr<Intersection> fresh_problem() {
  RelativeTimeTracker::ResetInitialTime(0.0);
  auto problem = std::make_shared<Intersection>();
  problem->Initialize();
  return problem;
}

// The first iterate whose operating point moved no state by more than 0.1 from the last
// (0: none did).
static size_t state_change_stop(const SolverLog& log) {
  for (size_t it = 1; it < log.NumIterates(); it++) {
    float moved = 0.0;
    for (size_t k = 0; k < time::kNumTimeSteps; k++)
      moved = std::max(moved, (log.State(it, k) - log.State(it - 1, k)).cwiseAbs().maxCoeff());
    if (moved <= 0.1) return it;
  }
  return 0;
}

// A solve from zero controls; with own_rule false its merit rule never stops it (the
// state-change rule is read off its log), at most max_iterations iterations.
static double timed_solve(size_t max_iterations, bool own_rule,
                          std::shared_ptr<const SolverLog>* out) {
  SolverParams params;
  params.max_solver_iters = max_iterations;
  if (!own_rule) params.convergence_tolerance = 0.0;
  auto problem = fresh_problem();
  ILQSolver solver(problem, params);
  const auto began = std::chrono::steady_clock::now();
  bool success = false;
  *out = solver.Solve(&success);
  const double seconds = seconds_since(began);
  last_success = success;
  return seconds;
}

static void shift_by_one(Problem* problem, const SolverLog& log) {
  OperatingPoint op = log.FinalOperatingPoint();
  std::vector<Strategy> strategies = log.FinalStrategies();
  const size_t N = op.xs.size();
  for (size_t k = 0; k + 1 < N; k++) {
    op.xs[k] = op.xs[k + 1];
    op.us[k] = op.us[k + 1];
    for (auto& s : strategies) {
      s.Ps[k] = s.Ps[k + 1];
      s.alphas[k] = s.alphas[k + 1];
    }
  }
  op.t0 += time::kTimeStep;
  problem->OverwriteSolution(op, strategies);
  problem->ResetInitialState(log.State(log.NumIterates() - 1, 1));
  RelativeTimeTracker::ResetInitialTime(op.t0);
}

int main(int argc, char** argv) {
  google::InitGoogleLogging(argv[0]);
  const int runs = std::atoi(argv[1]), steps = std::atoi(argv[2]);
  state_reg = std::atof(argv[3]);
  control_reg = std::atof(argv[4]);
  std::shared_ptr<const SolverLog> log;
  timed_solve(1000, false, &log);
  const size_t stop = state_change_stop(*log);
  std::printf("{\"moves\": [");
  for (size_t it = 1; it < log->NumIterates(); it++) {
    float moved = 0.0;
    for (size_t k = 0; k < time::kNumTimeSteps; k++)
      moved = std::max(moved, (log->State(it, k) - log->State(it - 1, k)).cwiseAbs().maxCoeff());
    std::printf("%s%.4g", it > 1 ? ", " : "", moved);
  }
  std::printf("], ");
  const bool no_rule_success = last_success;
  timed_solve(1000, true, &log);
  const size_t own_stop = log->NumIterates() - 1;
  std::printf("\"no_rule_success\": %d, \"own_success\": %d, \"own_converged\": %d, ",
              no_rule_success, last_success, log->WasConverged());
  std::printf("\"states\": %zu, \"own_iterations\": %zu, \"stop_iterations\": %zu, ",
              time::kNumTimeSteps, own_stop, stop);
  if (stop > 0) timed_solve(stop, false, &log);
  std::printf("\"costs\": [%.7g, %.7g, %.7g], ", log->TotalCosts()[0],
              log->TotalCosts()[1], log->TotalCosts()[2]);
  const OperatingPoint& op = log->FinalOperatingPoint();
  std::printf("\"x\": [");
  for (size_t k = 0; k < op.xs.size(); k++)
    for (int d = 0; d < 14; d++)
      std::printf("%s%.9g", (k || d) ? ", " : "", op.xs[k](d));
  std::printf("], \"u\": [");
  for (size_t k = 0; k < op.us.size(); k++)
    for (int i = 0; i < 3; i++)
      for (int d = 0; d < 2; d++)
        std::printf("%s%.9g", (k || i || d) ? ", " : "", op.us[k][i](d));
  std::printf("], \"own_seconds\": [");
  for (int r = 0; r < runs; r++)
    std::printf("%s%.6g", r ? ", " : "", timed_solve(1000, true, &log));
  std::printf("], \"stop_seconds\": [");
  for (int r = 0; r < runs && stop > 0; r++)
    std::printf("%s%.6g", r ? ", " : "", timed_solve(stop, false, &log));
  // each re-solve by a fresh solver (one kept across re-solves compares the new
  // problem's merit with the last one's and fails its line search), its own rule
  std::printf("], \"receding_seconds\": [");
  for (int r = 0; r < runs; r++) {
    timed_solve(1000, true, &log);
    auto problem = fresh_problem();
    problem->OverwriteSolution(log->FinalOperatingPoint(), log->FinalStrategies());
    std::printf("%s[", r ? ", " : "");
    for (int k = 0; k < steps; k++) {
      shift_by_one(problem.get(), *log);
      ILQSolver solver(problem, SolverParams());
      bool success = false;
      const auto began = std::chrono::steady_clock::now();
      log = solver.Solve(&success);
      std::printf("%s[%.6g, %zu, %d]", k ? ", " : "", seconds_since(began),
                  log->NumIterates() - 1, success && log->WasConverged() ? 1 : 0);
      problem->OverwriteSolution(log->FinalOperatingPoint(), log->FinalStrategies());
    }
    std::printf("]");
  }
  std::printf("]}\n");
  return 0;
}
"""


def missing_tools() -> str | None:
    """What of g++, Eigen, glog and gflags is missing (None: all there)."""
    if shutil.which("g++") is None:
        return "g++"
    probe = "#include <Eigen/Dense>\n#include <glog/logging.h>\n#include <gflags/gflags.h>\n"
    found = subprocess.run(["g++", "-fsyntax-only", "-x", "c++", "-I/usr/include/eigen3", "-"],
                           input=probe, capture_output=True, text=True)
    if found.returncode != 0:
        return "Eigen, glog or gflags headers (" + found.stderr.strip().splitlines()[0] + ")"
    return None


def patched_headers(sources: Path, folder: Path, states: int) -> Path:
    """A copy of ilqgames' headers whose compiled-in horizon gives ``states`` steps."""
    include = folder / "include"
    if include.exists():
        return include
    shutil.copytree(sources / "include", include)
    types = include / "ilqgames" / "utils" / "types.h"
    text, count = re.subn(r"kTimeHorizon = [0-9.]+;", f"kTimeHorizon = {states / 10};",
                          types.read_text())
    if count != 1:
        raise SystemExit(f"{types}: kTimeHorizon not found once ({count})")
    types.write_text(text)
    return include


def build(sources: Path, folder: Path, states: int) -> Path:
    """The driver for a horizon of ``states``, built in ``folder / f"states-{states}"``.
    Objects are kept in ``folder / "objects"`` under the hash of their preprocessed
    source: a unit the horizon does not reach is compiled once for every horizon, and a
    changed source is compiled again."""
    here = folder / f"states-{states}"
    objects = folder / "objects"
    for made in (here, objects):
        made.mkdir(parents=True, exist_ok=True)
    include = patched_headers(sources, here, states)
    flags = ["-O3", "-std=c++17", f"-I{include}", "-I/usr/include/eigen3",
             '-DILQGAMES_LOG_DIR="/tmp"', "-w"]
    driver = here / "driver.cpp"
    driver.write_text(DRIVER)
    units = [p for p in sorted((sources / "src").glob("*.cpp"))
             if not GUI_OR_EXAMPLE.search(p.name)]

    def compile_one(unit: Path) -> Path:
        source = subprocess.run(["g++", *flags, "-E", "-P", str(unit)], check=True,
                                capture_output=True).stdout
        obj = objects / f"{unit.stem}-{hashlib.sha256(source).hexdigest()[:16]}.o"
        if not obj.exists():
            partial = obj.with_suffix(".partial.o")
            subprocess.run(["g++", *flags, "-c", str(unit), "-o", str(partial)], check=True)
            partial.replace(obj)
        return obj

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        linked = list(pool.map(compile_one, [*units, driver]))
    binary = here / "driver"
    subprocess.run(["g++", *linked, "-o", str(binary), "-lglog", "-lgflags", "-lpthread"],
                   check=True)
    return binary


def run_anchor(binary: Path, runs: int, steps: int, regularization: tuple) -> dict:
    out = subprocess.run([str(binary), str(runs), str(steps), *map(str, regularization)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def receding(game, x0, steps: int, options) -> list:
    """``steps`` re-solves, each from the state one step on, warm-started from the last
    solution shifted by one step, each at start 0: the goal window counted from each
    solve's start, as ilqgames' FinalTimeCost now counts it. ``(seconds, result)``
    each."""
    from sparselqg.nonlinear import solve_ilq_game
    from sparselqg.nonlinear.receding import shifted_controls

    last, x, solves = solve_ilq_game(game, x0, options=options), x0, []
    for _ in range(steps):
        x = np.asarray(game.kernels.step(x, last.control(0, x), 0))
        began = time.perf_counter()
        last = solve_ilq_game(game, x, initial_controls=shifted_controls(last), options=options)
        solves.append((time.perf_counter() - began, last))
    return solves


def ours(states: int, runs: int, steps: int) -> dict:
    """Our solver on the matched problem: compile, the first solve to both rules (and,
    to ilqgames' rule, without the second-order term), the receding horizon."""
    from sparselqg.nonlinear import ILQOptions, solve_ilq_game
    from sparselqg.nonlinear.scenarios import intersection

    scenario = intersection(horizon=states, convention="ilqgames")
    game, x0 = scenario.game, scenario.x0
    began = time.perf_counter()
    solve_ilq_game(game, x0, max_iterations=2)
    result = {"compile": time.perf_counter() - began, "game": scenario}
    variants = {"stop": ILQOptions(max_iterations=300, stop_state_change=0.1),
                "stop, Gauss-Newton": ILQOptions(max_iterations=300, stop_state_change=0.1,
                                                 second_order=False),
                "tight": ILQOptions(max_iterations=300)}
    for name, options in variants.items():
        seconds, solve = [], None
        for _ in range(runs):
            began = time.perf_counter()
            solve = solve_ilq_game(game, x0, options=options)
            seconds.append(time.perf_counter() - began)
        result[name] = (seconds, solve)
    result["receding"] = [receding(game, x0, steps, variants["stop"]) for _ in range(runs)]
    return result


def span(values, scale=1e3) -> str:
    return f"{min(values) * scale:.1f}–{max(values) * scale:.1f}"


def report_match(anchor: dict, mine: dict) -> None:
    """Our costs of the C++ final trajectory beside the costs the C++ solver reports."""
    game = mine["game"].game
    n, N = game.n_states, anchor["states"]
    xs = np.array(anchor["x"]).reshape(N, n)
    us = np.array(anchor["u"]).reshape(N, game.n_controls)
    costs = np.asarray(game.kernels.costs(xs, us[:-1], np.arange(N)))
    last_controls = 0.5 * 0.1 * np.sum(us[-1].reshape(3, 2) ** 2, axis=1)
    relative = np.abs(costs + last_controls - anchor["costs"]) / np.abs(anchor["costs"])
    print(f"  match: our costs of the C++ trajectory {np.round(costs, 3)}, C++ reports "
          f"{np.round(anchor['costs'], 3)} (relative difference {relative.max():.1e}; "
          f"max|phi| on it {np.abs(xs[:, [3, 8]]).max():.2f} rad)")


def report(anchor: dict, mine: dict) -> None:
    N = anchor["states"]
    print(f"{N} states ({N - 1} controls):")
    report_match(anchor, mine)
    moves = ", ".join(f"{m:.2g}" for m in anchor["moves"])
    ended = "its iteration limit" if anchor["no_rule_success"] else "a failed line search"
    to_stop = (f"{span(anchor['stop_seconds'])} ms, {anchor['stop_iterations']} iterations"
               if anchor["stop_seconds"] else
               f"never in its {len(anchor['moves'])} iterations (max‖Δx‖ of each: {moves}; "
               f"ended by {ended})")
    print(f"  C++ first solve, to max‖Δx‖ ≤ 0.1: {to_stop}; to its own rule "
          f"{span(anchor['own_seconds'])} ms, {anchor['own_iterations']} iterations "
          f"(converged {bool(anchor['own_converged'])}, line search failed "
          f"{not anchor['own_success']})")
    for name, label in (("stop", "max‖Δx‖ ≤ 0.1"),
                        ("stop, Gauss-Newton", "max‖Δx‖ ≤ 0.1 without the DDP term"),
                        ("tight", "max|α| ≤ 1e-6")):
        seconds, solve = mine[name]
        print(f"  ours first solve, to {label}: {span(seconds)} ms, {solve.iterations} "
              f"iterations ({np.median(seconds) / max(solve.iterations, 1) * 1e3:.2f} ms "
              f"each), converged {solve.converged}, fastest over C++'s fastest to its "
              f"own rule {min(seconds) / min(anchor['own_seconds']):.0f}×")
    cpp = np.array(anchor["receding_seconds"])        # (runs, steps, 3)
    print(f"  C++ re-solves ({cpp.shape[1]} a run, its own rule): median "
          f"{span(np.median(cpp[..., 0], 1))} ms, max {span(cpp[..., 0].max(1))} ms, "
          f"iterations median {np.median(cpp[..., 1]):.0f}, not converged "
          f"{int(np.sum(cpp[..., 2] == 0))} of {cpp[..., 2].size}")
    seconds = np.array([[s for s, _ in run] for run in mine["receding"]])
    iterations = [r.iterations for run in mine["receding"] for _, r in run]
    late = sum(not r.converged for run in mine["receding"] for _, r in run)
    print(f"  ours re-solves ({seconds.shape[1]} a run, max‖Δx‖ ≤ 0.1): median "
          f"{span(np.median(seconds, 1))} ms, max {span(seconds.max(1))} ms, iterations median "
          f"{np.median(iterations):.0f}, not converged {late} of {seconds.size}")
    print(f"  ours compilation (this process): {mine['compile']:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", type=Path, help="a copy of ilqgames' sources")
    default_build = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    parser.add_argument("--build", type=Path,
                        default=default_build / "sparselqg" / "ilqgames-build")
    parser.add_argument("--states", type=int, nargs="+", default=[25, 100])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=19, help="receding-horizon re-solves")
    parser.add_argument("--regularization", type=float, nargs=2, default=(1.0, 10.0),
                        help="ilqgames' state and control regularisation")
    args = parser.parse_args()
    missing = missing_tools()
    if missing is not None:
        print(f"bench_ilq_anchor: skipped, {missing} missing")
        return
    if not (args.sources / "src" / "ilq_solver.cpp").exists():
        print(f"bench_ilq_anchor: skipped, {args.sources} holds no ilqgames sources")
        return
    print(f"load average {open('/proc/loadavg').read().split()[:3]}, {os.cpu_count()} cores")
    for states in args.states:
        began = time.perf_counter()
        binary = build(args.sources, args.build, states)
        print(f"built the C++ anchor for {states} states in {time.perf_counter() - began:.0f} s")
        anchor = run_anchor(binary, args.runs, args.steps, tuple(args.regularization))
        report(anchor, ours(states, args.runs, args.steps))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
