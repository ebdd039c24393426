"""The compiled twins (numba) of the package's inner loops, by domain.

=================  ===========================================  ==========================
module             compiled twin                                its Python twin
=================  ===========================================  ==========================
``linalg``         small Cholesky inverses, pivoted solves,     :mod:`sparselqg.numerics`
                   ``mirror_upper``
``lasso``          ``prior_batch``, ``zero_is_optimal``,         :mod:`sparselqg.gains`,
                   ``check_residual``, ``group_lasso``,          :mod:`sparselqg.lasso`
                   ``uncertain_decision``, ``lasso_batch``
``covariance``     ``predict_dense``, ``update_dense``,          :mod:`sparselqg.covariance`
                   ``predict_block_row``, ``update_block_row``
``blas``           ``matmul``: numpy's own BLAS product;        ``a @ b``;
                   the symbols of numpy's eigen-solve routines  ``np.linalg.eigvalsh``
``design_loop``    ``lasso_design``: the whole design loop,      :func:`sparselqg.design.run_design`
                   ``prior_extremes``: its eigen-solves          with the lasso chooser
``nash``           ``recursion``: the feedback Nash recursion   :mod:`sparselqg.nash`
=================  ===========================================  ==========================

Each compiled function is tested against its Python twin
(``tests/test_compiled.py``). The compiled code changes the cost of a result,
never the result's meaning: every lasso answer it returns has passed the KKT
check, and what it cannot settle it hands back to the Python code with a
status (below), which :mod:`sparselqg.design` turns into a solve or an error
at one place.

Nothing here is imported by ``import sparselqg``: the modules (and numba) load
on first use. Compiled on first use and cached on disk (``cache=True``): the
first design on a machine pays the compilation of what it uses, later
processes load it in well under a second (:func:`is_cached`).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

#: A row's status after :func:`sparselqg._compiled.lasso.lasso_batch`: the one
#: vocabulary between the compiled code and :mod:`sparselqg.design`.
SOLVED = 0          # lasso_norms holds the exact minimiser's group norms
PENDING = 1         # handed back: the caller solves it (globalised solver or Clarabel)
NOT_PD = 2          # M = CΣCᵀ + V is not positive definite
UNCERTAIN = 3       # a reset decision within round-off (``uncertain_decision``)

#: numba's options for every kernel: cached on disk, no GIL (Dask threads), numpy's
#: floating-point semantics (a division by zero gives inf, not an exception).
OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


def is_cached(module: str = "design_loop") -> bool:
    """Whether numba's on-disk cache already holds compiled code of ``module``
    (one of this package's modules) on this machine, so that using it costs no
    compilation. numba writes an index file ``<module>.<function>-<line>.pyXY.nbi``
    per compiled function in ``__pycache__`` beside the source (or under
    ``NUMBA_CACHE_DIR`` where that is set)."""
    source = Path(importlib.util.find_spec(f"{__name__}.{module}").origin)
    pattern = f"{source.stem}.*.nbi"
    if any((source.parent / "__pycache__").glob(pattern)):
        return True
    elsewhere = os.environ.get("NUMBA_CACHE_DIR")            # numba's own override
    return bool(elsewhere) and any(p.parent.name == source.parent.name
                                   for p in Path(elsewhere).rglob(pattern))


# --------------------------------------------------------------------------- the kernels' arguments
# Named tuples (numba passes them to compiled code as they are), so that a
# kernel's signature reads as what it works on, not as dozens of arrays.

from typing import NamedTuple  # noqa: E402

import numpy as np  # noqa: E402


class WarmHistory(NamedTuple):
    """Per agent of a batch, its last problems (M, S and λ scaled to unit norm,
    ``features``) and the group norms of their minimisers (``eta``), in rings of
    ``features.shape[0]`` slots; ``filled`` counts what each agent stored."""

    features: np.ndarray          # (slots, k, p² + np + P)
    eta: np.ndarray               # (slots, k, P)
    filled: np.ndarray            # (k,) int64


class StepBuffers(NamedTuple):
    """What one step of the lasso design computes for a batch of k agents."""

    S: np.ndarray                 # (k, n, p) Σ⁻Cᵀ
    M: np.ndarray                 # (k, p, p) CΣ⁻Cᵀ + V
    K_star: np.ndarray            # (k, n, p) eq. alternating_kalman
    star_norms: np.ndarray        # (k, P) ‖K*[ρ]‖_F
    lasso_norms: np.ndarray       # (k, P) ‖K[ρ]‖_F of the group-lasso minimiser
    status: np.ndarray            # (k,) int64: SOLVED, PENDING, NOT_PD, UNCERTAIN
    condition: np.ndarray         # (k,) ‖M‖_F‖M⁻¹‖_F


class Dynamics(NamedTuple):
    """The closed loop of the game over t = 0..T-1."""

    A: np.ndarray                 # (T, n, n)
    B: np.ndarray                 # (T, n, m)
    Gamma: np.ndarray             # (T, m, n)
    W: np.ndarray                 # (T, n, n)
    control_starts: np.ndarray    # (N+1,) the players' first control columns and m


class Sensors(NamedTuple):
    """Every agent's observation model (one shared layout) and regularisation."""

    C: np.ndarray                 # (T+1, N, p, n)
    V: np.ndarray                 # (T+1, N, p, p)
    lam: np.ndarray               # (T+1, N, P)
    sizes: np.ndarray             # (P,) int64 sensor group sizes
    identity: np.ndarray          # (T+1, N) bool: C^i_t = I


class Settings(NamedTuple):
    r_th: float                   # eq. reset_rule's threshold
    tol: float                    # the secular Newton iteration's stopping tolerance
    max_iter: int


class DesignOutputs(NamedTuple):
    """The series the compiled design fills; a leading dimension of 0: not stored."""

    K: np.ndarray                 # (N, T+1, n, p): agent first (each agent's series a block)
    K_star: np.ndarray            # (N, T+1, n, p)
    prior: np.ndarray             # (N, T+1, n, n)
    post: np.ndarray              # (N, T+1, n, n)
    stacked_prior: np.ndarray     # (T+1, nN, nN)
    stacked_post: np.ndarray      # (T+1, nN, nN)
    trace_prior: np.ndarray       # (N, T+1)
    trace_post: np.ndarray        # (N, T+1)
    norm_post: np.ndarray         # (N, T+1)
    used: np.ndarray              # (T+1, N, P) bool
