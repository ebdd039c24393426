"""Native group-lasso solver against cvxpy + Clarabel, per solve.

Run as ``python benchmarks/bench_lasso.py``. Two problems:

* the paper's: n = p = 12, three sensors of 4, V = I₃ ⊗ blockdiag(0.0625 I₂, 1.44 I₂),
  a random SPD prior, λ ∈ {50, 1000, mixed};
* a 50-robot swarm: n = p = 200, fifty sensors of 4 (native only: cvxpy cannot
  compile it in memory).

Times are medians of repeated calls of :func:`sparselqg.group_lasso_gain`
(validation included); the Clarabel problem is compiled before timing, as a
design loop reuses it. Also printed: the largest ‖K_native − K_clarabel‖/‖K*‖
and the native KKT residual.
"""

from __future__ import annotations

import os

# One BLAS thread, set before numpy loads: these matrices are far too small for
# OpenBLAS's threads, which on a busy machine turn microseconds into milliseconds.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import numpy as np  # noqa: E402

import sparselqg as sl  # noqa: E402
from sparselqg.lasso import kkt_residual  # noqa: E402
from timing import median_time


def random_spd(k, rng, cond):
    Q, _ = np.linalg.qr(rng.standard_normal((k, k)))
    w = np.exp(rng.uniform(0.0, np.log(cond), k))
    return (Q * w) @ Q.T


def row(label, args, native_repeats, clarabel_repeats):
    Sigma, C, V, groups, lam = args
    t_native = median_time(lambda: sl.group_lasso_gain(*args), native_repeats)
    K_native = sl.group_lasso_gain(*args)
    residual = kkt_residual(K_native, *args)
    if clarabel_repeats:
        t_clarabel = median_time(
            lambda: sl.group_lasso_gain(*args, solver="clarabel"), clarabel_repeats
        )
        K_clarabel = sl.group_lasso_gain(*args, solver="clarabel")
        error = np.linalg.norm(K_native - K_clarabel) / np.linalg.norm(sl.optimal_gain(Sigma, C, V))
        clarabel = f"{t_clarabel * 1e3:10.2f} {t_clarabel / t_native:7.0f}x {error:9.1e}"
    else:
        clarabel = f"{'-':>10} {'-':>8} {'-':>9}"
    active = sum(K_native[:, s].any() for s in _blocks(groups))
    print(f"{label:<24} {t_native * 1e3:9.3f} {clarabel} {residual:9.1e} {active:4d}/{len(groups)}")


def _blocks(groups):
    edges = np.concatenate([[0], np.cumsum(groups)])
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def main():
    rng = np.random.default_rng(0)
    print(
        f"{'problem':<24} {'native ms':>9} {'clarabel ms':>10} {'ratio':>8} "
        f"{'|dK|/|K*|':>9} {'KKT':>9} {'used':>6}"
    )
    V = np.kron(np.eye(3), np.diag([0.0625, 0.0625, 1.44, 1.44]))
    Sigma = random_spd(12, rng, 30.0)
    C = np.eye(12)
    groups = [4, 4, 4]
    for label, lam in [
        ("paper, lam=50", 50.0),
        ("paper, lam=1000", 1000.0),
        ("paper, lam mixed", np.array([50.0, 1000.0, 250.0])),
        ("paper x10 Sigma, 50", 50.0),
    ]:
        Sigma_used = 10 * Sigma if "x10" in label else Sigma
        row(label, (Sigma_used, C, V, groups, lam), 300, 40)

    n = 200
    V = np.kron(np.eye(50), np.diag([0.0625, 0.0625, 1.44, 1.44]))
    Sigma = 10 * random_spd(n, rng, 30.0)
    C = np.eye(n)
    groups = [4] * 50
    G = Sigma @ (Sigma + V)
    thresholds = np.array([2 * np.linalg.norm(G[:, s]) for s in _blocks(groups)])
    row("swarm, 0.1 thr", (Sigma, C, V, groups, 0.1 * thresholds), 5, 0)
    # Clarabel is not timed here: cvxpy's canonicalisation of K @ M for
    # 40 000 variables asks for tens of GiB.
    row("swarm, mixed", (Sigma, C, V, groups, rng.uniform(0.2, 1.2, 50) * thresholds), 5, 0)


if __name__ == "__main__":
    main()
