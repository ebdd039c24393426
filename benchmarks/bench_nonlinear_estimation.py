"""Sparse estimation in the unicycle formation: design time, Monte Carlo throughput,
online re-linearisation per agent-step, and where the linearisation stops being honest.

Run: ``python benchmarks/bench_nonlinear_estimation.py [--horizon 60] [--rollouts 2048]
[--sweep]``. The game is the paper's formation with 4-D unicycles
(sparselqg.nonlinear.scenarios.unicycle_formation, consistent displacements); each
robot has GPS, odometry and range-bearing to the two others, and process noise W
on every state, as scenarios/unicycle_formation_sensing.toml has them (λ = 0.1).
Compilation (first calls) is timed apart; the other numbers are medians of warm
runs. ``--sweep`` scales every noise (W, V, the prior) and reports the consistency
check's fraction of steps inside the χ² band.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sparselqg as sl
from sparselqg.nonlinear import (
    NonlinearGame,
    NonlinearObservations,
    consistency,
    design_about_nominal,
    gps,
    monte_carlo,
    odometry,
    range_bearing,
    solve_ilq_game,
)
from sparselqg.nonlinear import scenarios as ns
from sparselqg.nonlinear.closed_loop import ENGINES
from sparselqg.scenarios.formation import CONSISTENT_DISPLACEMENTS, paper_reference
from timing import median_time, median_times


def formation(horizon: int, noise: float = 1.0):
    """The game with W, the sensing, the prior and λ of
    scenarios/unicycle_formation_sensing.toml (λ = 0.1), every standard deviation
    scaled by ``noise`` (λ by noise⁴, which keeps the decisions: the group lasso's scale)."""
    base = ns.unicycle_formation(paper_reference(2 * horizon, 0.05), CONSISTENT_DISPLACEMENTS,
                                 horizon=horizon).game
    W = np.diag((noise * np.array([0.02, 0.02, 0.005, 0.02] * 3)) ** 2)
    game = NonlinearGame(base.dynamics, base.stage_costs, base.terminal_costs,
                         state_dims=base.state_dims, control_dims=base.control_dims,
                         horizon=horizon, W=W)
    sensors = []
    for i in range(3):
        own = (4 * i, 4 * i + 1, 4 * i + 2)
        sensors.append([gps(own[:2], 0.5 * noise, name="GPS"),
                        odometry(4 * i + 3, 0.1 * noise, name="odometry")]
                       + [range_bearing(own, (4 * j, 4 * j + 1), 0.2 * noise, 0.02 * noise,
                                        name=f"R{j + 1}") for j in range(3) if j != i])
    prior = np.diag((noise * np.array([0.5, 0.5, 0.05, 0.1] * 3)) ** 2)
    return game, NonlinearObservations(sensors), prior, 0.1 * noise**4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=60)
    parser.add_argument("--rollouts", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sweep", action="store_true")
    args = parser.parse_args()
    game, sensing, prior, lam = formation(args.horizon)
    x0 = ns.unicycle_formation(paper_reference(2 * args.horizon, 0.05),
                               CONSISTENT_DISPLACEMENTS, horizon=args.horizon).x0
    began = time.perf_counter()
    result = solve_ilq_game(game, x0, max_iterations=300)
    solve_s = time.perf_counter() - began
    reg = sl.ConstantRegularization(lam)

    def design():
        return design_about_nominal(result, sensing, prior, regularization=reg, game=game)
    began = time.perf_counter()
    nl = design()
    first_design_s = time.perf_counter() - began
    design_s = median_time(design, args.repeats, warm_up=False)
    print(f"unicycle formation: T = {args.horizon}, n = {game.n_states}, N = 3, sensors "
          f"{[len(g) for g in sensing.groups]}, p = {sum(map(sum, sensing.groups))}")
    print(f"iLQ solve (first, with compilation): {solve_s:.2f} s, {result.iterations} "
          f"iterations, converged {result.converged}")
    print(f"design about the nominal: first {first_design_s:.2f} s (sensors compiled), warm "
          f"{design_s * 1e3:.1f} ms; sensor usage {nl.design.overall_usage():.3f}")

    began = time.perf_counter()
    mc = monte_carlo(nl, args.rollouts, seed=1)       # JAX compiles for each batch shape
    first_s = time.perf_counter() - began
    mc_s = median_time(lambda: monte_carlo(nl, args.rollouts, seed=1), args.repeats,
                       warm_up=False)
    compile_s = first_s - mc_s
    check = consistency(nl, mc)
    print(f"Monte Carlo: compilation about {compile_s:.2f} s; {args.rollouts} rollouts in "
          f"{mc_s:.2f} s = {args.rollouts / mc_s:.0f} rollouts/s "
          f"({args.rollouts * (args.horizon + 1) * 3 / mc_s / 1e6:.2f} M agent-steps/s)")
    engines = {engine: median_times(lambda engine=engine: monte_carlo(
        nl, args.rollouts, seed=1, engine=engine), args.repeats) for engine in ENGINES}
    (fused_wall, fused_cpu), (step_wall, step_cpu) = engines["fused"], engines["numpy"]
    print(f"  fused against step by step (engine='numpy'), the same run: wall "
          f"{fused_wall:.2f} s against {step_wall:.2f} s ({step_wall / fused_wall:.1f}x), "
          f"CPU {fused_cpu:.2f} s against {step_cpu:.2f} s ({step_cpu / fused_cpu:.1f}x); "
          f"load average {open('/proc/loadavg').read().split()[0]}")
    print(f"  mean cost ± sem: {np.round(mc.mean_cost, 2).tolist()} ± "
          f"{np.round(mc.sem_cost, 2).tolist()}")
    print(f"  consistency: steps inside the 95 % band per agent {np.round(check.fraction, 2)}, "
          f"mean NEES {np.round(check.nees.mean(axis=1), 2)} (n = {check.dof}, band "
          f"{np.round(check.band, 2)})")
    print(f"  median NEES inside its band per agent {np.round(check.median_fraction, 2)}, "
          f"outlying rollouts {np.round(check.outlying, 3)}, median trace ratio "
          f"{np.round(np.median(check.trace_ratio, axis=1), 2)}")

    def online():
        agent = sl.AgentEstimator.from_design(nl, 0, relinearize=True)
        for t in range(args.horizon + 1):
            agent.step(t, np.zeros(agent.measurement_size(t)))
    online()
    online_s = median_time(online, args.repeats, warm_up=False)
    print(f"online re-linearisation: {online_s / (args.horizon + 1) * 1e3:.2f} ms per "
          "agent-step (sensor Jacobian, group lasso, Joseph update, dynamics Jacobian)")

    if args.sweep:
        print("noise sweep (every noise scaled, λ by its 4th power; 1 = the case above): "
              "fraction of (agent, step) inside the 95 % band, mean NEES")
        for noise in (0.1, 0.3, 1.0, 3.0, 10.0):
            g, s, p, lam_s = formation(args.horizon, noise)
            d = design_about_nominal(solve_ilq_game(g, x0, max_iterations=300), s, p,
                                     regularization=sl.ConstantRegularization(lam_s), game=g)
            c = consistency(d, monte_carlo(d, args.rollouts, seed=1))
            print(f"  noise × {noise:>4}: inside {c.overall:.2f}, mean NEES "
                  f"{c.nees.mean():.1f}, median inside {c.median_fraction.mean():.2f}, "
                  f"outlying {c.outlying.mean():.3f}, usage {d.design.overall_usage():.3f}")


if __name__ == "__main__":
    main()
