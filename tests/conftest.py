"""The builders the test files share: random covariances, one agent's step (with
the λ at which K = 0 becomes optimal), games and observation models, and the
formation game at a short horizon.

Plain functions, importable from any test file (``from conftest import
random_game``: pytest puts tests/ on sys.path), and fixtures where a value is
worth building once. Every random builder takes its generator (or seed) and
draws in a fixed order, so a seeded test always sees the same numbers.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import sparselqg as sl
from sparselqg.errors import ScenarioWarning

# ----------------------------------------------------------------------------- covariances


def random_spd(rng, k, cond=10.0, scale=1.0):
    """``scale`` times :math:`Q\\,\\mathrm{diag}(w)\\,Q^\\top`: a random rotation Q and
    eigenvalues w log-uniform in [1, cond], so the condition number is at most ``cond``."""
    Q, _ = np.linalg.qr(rng.standard_normal((k, k)))
    w = np.exp(rng.uniform(0.0, np.log(cond), k))
    return scale * (Q * w) @ Q.T


def random_psd(rng, k, rank=None, *, scale=1.0, floor=0.0, normalised=True):
    """:math:`\\mathrm{scale}\\cdot FF^\\top / k + \\mathrm{floor}\\cdot I` with F a (k, rank)
    standard normal (rank k by default; without the 1/k when not ``normalised``).
    Singular for rank < k and floor = 0; positive definite for floor > 0. Exactly
    symmetric (the product's two triangles may differ in their last bits, by BLAS
    kernel, as a covariance a design forms never does)."""
    F = rng.standard_normal((k, k if rank is None else rank))
    S = scale * F @ F.T
    S = (S + S.T) / 2
    return (S / k if normalised else S) + floor * np.eye(k)


# ----------------------------------------------------------------------------- one agent's step


def random_step(rng, n, groups, cond=20.0):
    """One agent's step: a prior Σ (n × n) and a V (p × p, p the sum of ``groups``),
    :func:`random_spd` of condition at most ``cond`` and scale 0.1 to 10, and a
    standard normal C (p × n)."""
    p = sum(groups)
    Sigma = random_spd(rng, n, cond, scale=10 ** rng.uniform(-1, 1))
    C = rng.standard_normal((p, n))
    V = random_spd(rng, p, cond, scale=10 ** rng.uniform(-1, 1))
    return Sigma, C, V


def blocks(groups):
    """The column slice of every sensor group."""
    edges = np.concatenate([[0], np.cumsum(groups)])
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def zero_thresholds(Sigma, C, V, groups):
    """‖2 Σ Cᵀ M [ρ]‖_F: K = 0 is optimal iff every λ_ρ is at least this."""
    M = C @ Sigma @ C.T + V
    G = Sigma @ C.T @ M
    return np.array([2 * np.linalg.norm(G[:, s]) for s in blocks(groups)])


# ----------------------------------------------------------------------------- games


def random_game(rng, N=3, T=8):
    """A random N-player game: 1-2 states and one control per player, coupled A and B,
    PSD costs on the joint state, unit control costs, correlated process noise."""
    dims = rng.integers(1, 3, size=N).tolist()
    n, m = sum(dims), N
    A = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    Q = []
    for _ in range(N):
        X = rng.normal(size=(n, n))
        Q.append(X @ X.T / n)
    Wh = rng.normal(size=(n, n))
    return sl.LQGame(A, B, Q, np.zeros((N, n)), [np.eye(m)] * N, np.zeros((N, m)),
                     W=0.1 * Wh @ Wh.T, state_dims=dims, control_dims=[1] * N, horizon=T)


def random_game_data(rng, N, T, *, noise=True, constant=False, state_dims=None,
                     control_dims=None, W_rank=None):
    """Random well-posed game data with every term of the cost, time-varying.

    Every R^i is positive definite on the *joint* control (so its cross blocks
    R^i_ij are nonzero yet each player's best-response problem is convex), Q^i is
    positive semidefinite and sometimes singular, q, r, c and W are nonzero.
    With ``constant`` the dynamics are the same at every step (the game receives
    them as constant matrices and must broadcast them). The players' state and
    control sizes are drawn (1-3 and 1-2) unless given; each W_t has rank n unless
    ``W_rank`` says less (singular process noise). A dict of arrays, which
    references can read directly; :func:`game_from_data` makes the game.
    """
    ns = rng.integers(1, 4, size=N) if state_dims is None else np.array(state_dims)
    ms = rng.integers(1, 3, size=N) if control_dims is None else np.array(control_dims)
    n, m = int(ns.sum()), int(ms.sum())
    steps = 1 if constant else T
    A = 0.9 * rng.standard_normal((steps, n, n)) / np.sqrt(n) + 0.3 * np.eye(n)
    B = rng.standard_normal((steps, n, m)) / np.sqrt(n)
    if constant:
        A, B = np.repeat(A, T, axis=0), np.repeat(B, T, axis=0)
    Q, q, R, r, c = [], [], [], [], []
    for _ in range(N):
        k = int(rng.integers(1, n + 1))  # rank of Q^i: often singular
        G = rng.standard_normal((T + 1, n, k))
        Q.append(G @ np.swapaxes(G, 1, 2) / k)
        q.append(rng.standard_normal((T + 1, n)))
        H = rng.standard_normal((T, m, m))
        R.append(H @ np.swapaxes(H, 1, 2) / m + 0.5 * np.eye(m))
        r.append(rng.standard_normal((T, m)))
        c.append(rng.standard_normal(T + 1))
    if noise:
        G = rng.standard_normal((T, n, n if W_rank is None else W_rank))
        W = 0.1 * G @ np.swapaxes(G, 1, 2)
    else:
        W = np.zeros((T, n, n))
    return dict(A=A, B=B, Q=np.array(Q), q=np.array(q), R=np.array(R), r=np.array(r),
                W=W, c=np.array(c), state_dims=[int(d) for d in ns],
                control_dims=[int(d) for d in ms])


def game_from_data(d, constant=False):
    """The :class:`~sparselqg.LQGame` of :func:`random_game_data`'s arrays (with
    ``constant``, its dynamics passed as one matrix each, with the horizon)."""
    A, B = (d["A"][0], d["B"][0]) if constant else (d["A"], d["B"])
    return sl.LQGame(A, B, list(d["Q"]), list(d["q"]), list(d["R"]), list(d["r"]), W=d["W"],
                     state_dims=d["state_dims"], control_dims=d["control_dims"],
                     c=list(d["c"]), horizon=d["B"].shape[0] if constant else None)


# ----------------------------------------------------------------------------- observations


def random_observations(rng, n, groups, T, varying=True) -> sl.Observations:
    """Agent i's sensors in ``groups[i]``; with ``varying``, each agent's C and V
    change over time with probability ½, and a constant C is the identity with
    probability ½ where it is square (the theorem's case)."""
    C, V = [], []
    for g in groups:
        p = sum(g)
        if varying and rng.random() < 0.5:
            C.append(rng.normal(size=(T + 1, p, n)))
            V.append(np.stack([random_psd(rng, p, floor=0.1) for _ in range(T + 1)]))
        else:
            C.append(np.eye(n) if p == n and rng.random() < 0.5 else rng.normal(size=(p, n)))
            V.append(random_psd(rng, p, floor=0.1))
    return sl.Observations(C, V, groups, horizon=T)


def random_problem(seed, N=3, T=8, general_C=True):
    """:func:`random_game`, its Nash strategy, 2-4 sensor rows per agent in two
    groups (general C, or rows of the identity), correlated V and the prior I."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, N, T)
    n = game.n_states
    C, V, groups = [], [], []
    for _ in range(N):
        p = int(rng.integers(2, 5))
        C.append(rng.normal(size=(p, n)) if general_C else np.eye(n)[:p])
        Vh = rng.normal(size=(p, p))
        V.append(Vh @ Vh.T + 0.5 * np.eye(p))
        cut = int(rng.integers(1, p))
        groups.append([cut, p - cut])
    obs = sl.Observations(C, V, groups, horizon=T)
    prior = np.eye(n)
    return game, sl.solve_feedback_nash(game), obs, prior


def random_play(seed=0, state_dims=(2, 2, 2), control_dims=(1, 1, 1), p=(3, 4, 2), T=10,
                W_rank=None, w_scale=0.3, v_scale=0.2, groups=None):
    """A random game with noise and partial, time-varying observations, its Nash
    strategy, the prior mean and covariance: everything a rollout needs."""
    rng = np.random.default_rng(seed)
    n, m, N = sum(state_dims), sum(control_dims), len(state_dims)
    A = np.eye(n) + 0.15 * rng.standard_normal((T, n, n))
    B = 0.5 * rng.standard_normal((T, n, m))
    Q = [random_psd(rng, n) for _ in range(N)]
    q = [0.3 * rng.standard_normal(n) for _ in range(N)]
    R = [random_psd(rng, m) + np.eye(m) for _ in range(N)]
    r = [0.1 * rng.standard_normal(m) for _ in range(N)]
    c = [rng.uniform(0, 1, T + 1) for _ in range(N)]
    W = random_psd(rng, n, rank=W_rank, scale=w_scale)
    game = sl.LQGame(A, B, Q, q, R, r, W=W, state_dims=list(state_dims),
                     control_dims=list(control_dims), c=c)
    C = [rng.standard_normal((T + 1, pi, n)) for pi in p]
    V = [random_psd(rng, pi) * v_scale + 0.05 * np.eye(pi) for pi in p]
    groups = [[pi] for pi in p] if groups is None else groups
    obs = sl.Observations(C=C, V=V, groups=groups, horizon=T)
    strategy = sl.solve_feedback_nash(game)
    x0_mean = rng.standard_normal(n)
    prior_cov = random_psd(rng, n, scale=0.5)
    return SimpleNamespace(game=game, strategy=strategy, obs=obs, x0_mean=x0_mean,
                           prior_cov=prior_cov, n=n, m=m, N=N, T=T)


def rank_deficient_step(lam, seed=3):
    """Σ = 1e8 I (3 states), V = 1e-2 I, five sensors in groups (1, 2, 2) and C of rank
    3 with singular values 1 to 1e-5: cond(CΣCᵀ + V) = 1e10, M² numerically
    singular, where a gain can meet the KKT check and miss the minimum."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    W, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    C = U[:, :3] @ np.diag(np.logspace(0, -5, 3)) @ W.T
    return 1e8 * np.eye(3), C, 1e-2 * np.eye(5), [1, 2, 2], lam


# ----------------------------------------------------------------------------- formation


def formation(horizon=20, **kw):
    """The paper's formation game (its printed variant's warning silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        return sl.scenarios.formation_game(horizon=horizon, **kw)


def formation_problem(horizon=20, **kw):
    """The formation scenario and its Nash strategy."""
    sc = formation(horizon, **kw)
    return sc, sl.solve_feedback_nash(sc.game)


@pytest.fixture(scope="session")
def short_formation():
    """:func:`formation_problem` at T = 20, built once."""
    return formation_problem(20)


def run_edited_scenario(tmp_path, name: str, old: str, new: str) -> int:
    """``sparselqg run`` (in this process, ``--quiet``) of the shipped scenario file
    ``name`` with ``old`` replaced by ``new``, into ``tmp_path/out``; its exit status."""
    from sparselqg.cli import main

    source = Path(__file__).resolve().parent.parent / "scenarios" / name
    text = source.read_text()
    assert old in text, f"{name} no longer holds {old!r}"
    (tmp_path / "s.toml").write_text(text.replace(old, new))
    return main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--quiet"])
