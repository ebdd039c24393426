"""Sparse estimation in the unicycle formation: design time, Monte Carlo throughput,
online re-linearisation per agent-step, and where the linearisation stops being honest.

Run: ``python benchmarks/bench_nonlinear_estimation.py [--horizon 60] [--rollouts 2048]
[--sweep] [--engines-only] [--profile]``. The game is the paper's formation with 4-D
unicycles (sparselqg.nonlinear.scenarios.unicycle_formation, consistent displacements);
each robot has GPS, odometry and range-bearing to the two others, and process noise W
on every state, as scenarios/unicycle_formation_sensing.toml has them (λ = 0.1).
Compilation (first calls) is timed apart; the other numbers are medians of warm
runs. ``--sweep`` scales every noise (W, V, the prior) and reports the consistency
check's fraction of steps inside the χ² band.

The two Monte Carlo engines are compared on the scenario file's own formation
(``sparselqg run``'s setup: its design at λ = 0.1), in one process, the engines taking
turns in every repeat (a load that changes between repeats hits both): each engine's
rollouts/s (wall) and CPU seconds, min–max over the repeats, and the ratios.
``--engines-only`` skips the rest; ``--profile`` adds where a fused chunk's CPU time
goes (the normals, the dynamics and the sensors compiled alone, the whole chunk).
"""

from __future__ import annotations

import argparse
import time
import tomllib
import warnings
from pathlib import Path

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
from sparselqg.studies.nonlinear import build_nonlinear_scenario, sensing_setup
from timing import median_time

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "unicycle_formation_sensing.toml"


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


def scenario_design(lam: float = 0.1):
    """The design of scenarios/unicycle_formation_sensing.toml at λ = ``lam`` (the paper
    penalty, the default linearisation), about its nominal, as ``sparselqg run`` makes it."""
    document = tomllib.loads(SCENARIO.read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # JAX's float64 notice
        scenario = build_nonlinear_scenario(document["nonlinear"])
    setup = sensing_setup(document["sensing"], scenario)
    result = solve_ilq_game(setup.game, scenario.x0, **document["solver"])
    return design_about_nominal(result, setup.sensing, setup.prior_cov,
                                regularization=sl.ConstantRegularization(lam), game=setup.game)


def compare_engines(nl, rollouts: int, repeats: int) -> None:
    """Both engines' rollouts/s and CPU seconds in one process, taking turns (one warm-up
    call each first: compilation), min–max over ``repeats``, and the ratios."""
    times = {engine: [] for engine in ENGINES}
    load = [_load()]
    for engine in ENGINES:
        monte_carlo(nl, rollouts, seed=1, engine=engine)
    for _ in range(repeats):
        for engine in ENGINES:
            began, began_cpu = time.perf_counter(), time.process_time()
            monte_carlo(nl, rollouts, seed=1, engine=engine)
            times[engine].append((time.perf_counter() - began, time.process_time() - began_cpu))
    load.append(_load())
    import jax
    print(f"Monte Carlo engines on {SCENARIO.name} (λ = 0.1, {rollouts} rollouts, {repeats} "
          f"repeats taking turns, {len(jax.local_devices())} JAX device(s), load average "
          f"{load[0]} → {load[1]}):")
    for engine, runs in times.items():
        walls, cpus = (sorted(column) for column in zip(*runs, strict=True))
        print(f"  {engine:>5}: {rollouts / walls[-1]:.0f}–{rollouts / walls[0]:.0f} rollouts/s, "
              f"CPU {cpus[0]:.3f}–{cpus[-1]:.3f} s")
    # each repeat's pair ran at about the same load
    pairs = [(step[0] / fused[0], step[1] / fused[1])
             for fused, step in zip(times["fused"], times["numpy"], strict=True)]
    wall, cpu = (sorted(column) for column in zip(*pairs, strict=True))
    print(f"  fused / step by step, per repeat: rollouts/s {wall[0]:.2f}–{wall[-1]:.2f}x, "
          f"CPU {cpu[0]:.2f}–{cpu[-1]:.2f}x")


def _load() -> str:
    return open("/proc/loadavg").read().split()[0]


def profile_fused(nl, repeats: int, rows: int = 1024) -> None:
    """Where a fused chunk of ``rows`` rollouts spends its CPU time: the normals (the
    same calls as the chunk's draw), the dynamics (the true state and every agent's
    prediction: (N+1)·rows states a step) and every agent's sensors at the truth and
    its innovation at a prior, each compiled alone over the T steps, against the whole
    chunk and the step-by-step engine's."""
    import jax
    jnp = jax.numpy
    game, sensing = nl.nonlinear_game, nl.sensing
    T, N, n = game.horizon, sensing.n_agents, game.n_states
    width = sum(map(sum, sensing.groups)) + int(np.linalg.matrix_rank(np.asarray(game.W)))

    def normals():
        stream = np.random.Generator(np.random.PCG64(np.random.SeedSequence(1, spawn_key=(0,))))
        stream.standard_normal((rows, n))
        stream.standard_normal((T + 1, rows, width))
    step = jax.vmap(game.kernels.step, in_axes=(0, 0, None))
    states = jnp.asarray(np.tile(nl.result.x[0], ((N + 1) * rows, 1)))
    controls = jnp.asarray(np.tile(nl.result.u[0], ((N + 1) * rows, 1)))

    @jax.jit
    def dynamics(x, u):
        return jax.lax.scan(lambda x, t: (step(x, u, t), None), x, jnp.arange(T))[0]
    kernels = sensing.kernels
    measure = [jax.vmap(h, in_axes=(0, None)) for h in kernels.h]
    innovation = [jax.vmap(r, in_axes=(0, 0, None)) for r in kernels.residual]

    @jax.jit
    def sensors(x):
        def one(shift, t):
            total = sum(innovation[i](measure[i](x, t), x + shift, t).sum() for i in range(N))
            return shift + 1e-12 * total, None
        return jax.lax.scan(one, 0.0, jnp.arange(T + 1))[0]
    parts = {"normals (numpy, the streams' calls)": normals,
             "dynamics alone (compiled)": lambda: dynamics(states, controls).block_until_ready(),
             "sensors alone (compiled)": lambda: sensors(states[:rows]).block_until_ready(),
             "whole fused chunk": lambda: monte_carlo(nl, rows, seed=1),
             "whole step-by-step chunk": lambda: monte_carlo(nl, rows, seed=1, engine="numpy")}
    print(f"where a fused chunk of {rows} rollouts goes (CPU ms, median of {repeats}; load "
          f"{_load()}):")
    for name, call in parts.items():
        print(f"  {name}: {median_time(call, repeats, clock=time.process_time) * 1e3:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=60)
    parser.add_argument("--rollouts", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sweep", action="store_true")
    parser.add_argument("--engines-only", action="store_true")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    nl_file = scenario_design()
    compare_engines(nl_file, args.rollouts, args.repeats)
    if args.profile:
        profile_fused(nl_file, args.repeats)
    if args.engines_only:
        return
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
