"""Scale: the offline design of a large swarm, its time, peak memory and flop rate.

``swarm_formation(N)`` with every robot observing every robot (C^i = I): for
N = 50 the joint state has n = 200 components and the stacked error covariance
is 10,000 × 10,000. The design runs with ``store=()`` (decisions, traces, norms
and bounds are kept; per-step gains and covariance blocks would be gigabytes).
The flop rate counts the propagation's matrix products (the dominant work, from
the sensors each agent actually used), over the whole design time, and is
compared with numpy's matrix-multiply rate measured in the same run, twice: as
the earlier runs counted them (the prediction and the update apart, over every
block) and as performed (each update folded into the next prediction, the
blocks on and above the diagonal). The flops performed are also divided by the
propagation's own time (the wall time of its prediction calls, the update's
factors and the posterior's own blocks; the agents' gains, which run beside the
prediction's blocks off the diagonal, and the Theorem's eigen-solves excluded
as far as they are not on the critical path).

Run ``python benchmarks/bench_swarm.py [--robots 50] [--horizon 150] [--lam 50]``.
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import time

import numpy as np

import sparselqg as sl
from sparselqg import covariance


def matmul_rate(size: int = 3000, repeat: int = 3) -> float:
    """numpy's double-precision matrix-multiply rate on this machine, flop/s."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((size, size)), rng.standard_normal((size, size))
    a @ b
    best = min(_timed(lambda: a @ b) for _ in range(repeat))
    return 2.0 * size**3 / best


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _rows_used(design, i):
    """Agent i's rows of C used at each step (4 per robot observed)."""
    return 4 * design.used[i].sum(axis=1)


def full_block_flops(design, n: int, N: int, control_dims) -> float:
    """Flops of the block formulas as the earlier runs counted them (the issue's
    105 GFLOP a step): the prediction and the update apart, over every block (both
    triangles): the products with F, 2·2n³N², the low-rank products with G, and per
    agent using r rows, 8 r n · nN when 2r < n (low rank) and 2n²·nN + 4 r n · nN
    otherwise. The folded design performs fewer (:func:`performed_flops`): this
    count over its time is the rate the earlier formulas would need to match it."""
    nN = n * N
    m = sum(control_dims)
    predict = 4.0 * n**3 * N**2 + 2.0 * m * n * nN + 2.0 * n * m * nN + 2 * nN * n * m
    total = predict * design.horizon
    for i in range(N):
        rows = _rows_used(design, i)
        low = 2 * rows < n
        total += np.sum(np.where(low, 8.0 * rows * n * nN,
                                 2.0 * n * n * nN + 4.0 * rows * n * nN))
    return float(total)


def performed_flops(design, n: int, N: int, control_dims) -> float:
    """Flops the structured design performs, the update folded into the next
    prediction (``covariance.predict_structured`` with ``posterior=``): the blocks
    on and above the diagonal only, N(N+1)/2 of them at 4n³ (T_i Σ⁻_ik T_kᵀ), the
    low-rank H = GΣ, 4n³N for the terms; per agent reading r > 0 rows, its factors
    (K_u C_u and K_u V_uu K_uᵀ: 4n²r + 2nr²) and its posterior block (4n³), and
    where a prediction follows F L_i, F Q_i Fᵀ (6n³) and L_i on its columns of ΓΣ
    (2mn², m controls in all)."""
    nN = n * N
    m = sum(control_dims)
    blocks = 2.0 * n**3 * N * (N + 1) + 4.0 * m * n * nN + 4.0 * n**3 * N
    total = blocks * design.horizon                      # the predictions, t < T
    for i in range(N):
        rows = _rows_used(design, i).astype(float)
        predicted = np.arange(rows.size) < design.horizon      # steps with a prediction
        total += np.sum(np.where(rows > 0, 4.0 * n * n * rows + 2.0 * n * rows**2
                                 + 4.0 * n**3 + predicted * (6.0 * n**3 + 2.0 * m * n * n),
                                 0.0))
    return float(total)


@contextlib.contextmanager
def propagation_timed():
    """A context in which the designs' propagation steps add their wall time to the
    one-element list it yields."""
    seconds = [0.0]

    def timing(step):
        def run(*args, **kwargs):
            begin = time.perf_counter()
            try:
                return step(*args, **kwargs)
            finally:
                seconds[0] += time.perf_counter() - begin
        return run

    def propagation(*args):
        steps = originals["propagation"](*args)
        return steps._replace(predict=timing(steps.predict), update=timing(steps.update))

    # the update's factors and the posterior's own blocks (apart from the folded
    # prediction) are the propagation's too
    originals = {name: getattr(covariance, name)
                 for name in ("propagation", "posterior_factors", "posterior_blocks")}
    covariance.propagation = propagation
    covariance.posterior_factors = timing(originals["posterior_factors"])
    covariance.posterior_blocks = timing(originals["posterior_blocks"])
    try:
        yield seconds
    finally:
        for name, function in originals.items():
            setattr(covariance, name, function)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--horizon", type=int, default=150)
    parser.add_argument("--lam", type=float, default=50.0, help="constant regularisation")
    args = parser.parse_args()
    rate = matmul_rate()
    start = time.perf_counter()
    sc = sl.scenarios.swarm_formation(args.robots, horizon=args.horizon)
    built = time.perf_counter()
    strategy = sl.solve_feedback_nash(sc.game)
    solved = time.perf_counter()
    with propagation_timed() as in_propagation:
        design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                     sl.ConstantRegularization(args.lam), store=())
    done = time.perf_counter()
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    n, N = sc.game.n_states, sc.game.n_players
    full = full_block_flops(design, n, N, sc.game.control_dims)
    performed = performed_flops(design, n, N, sc.game.control_dims)
    seconds = done - solved
    usage = np.mean([u[:-1].mean() for u in design.used])
    print(f"swarm N = {N}, n = {n}, stacked covariance {n * N} x {n * N}, T = {args.horizon}, "
          f"λ = {args.lam:g}: sensor usage {usage:.3f}")
    print(f"build {built - start:.1f} s, Nash {solved - built:.1f} s, "
          f"design {done - solved:.1f} s ({(done - solved) / (args.horizon + 1):.2f} s/step)")
    print(f"peak memory (max RSS) {peak_gib:.2f} GiB")
    print(f"numpy matmul rate {rate / 1e9:.1f} GFLOP/s; propagation (whole design time):")
    for name, flops in (("as counted", full), ("performed", performed)):
        print(f"  {name:11s} {flops / 1e12:.2f} TFLOP, {flops / seconds / 1e9:.1f} GFLOP/s = "
              f"{flops / seconds / rate:.0%} of the matmul rate")
    own = in_propagation[0]
    print(f"propagation's own time {own:.1f} s ({own / seconds:.0%} of the design): performed "
          f"{performed / own / 1e9:.1f} GFLOP/s = {performed / own / rate:.0%} of the matmul rate")


if __name__ == "__main__":
    main()
