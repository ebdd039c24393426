"""The offline design against an independent, literal implementation of the paper.

The reference below builds the paper's stacked matrices (Section III-A) as
printed, with the stacked noise of conventions 1-3, solves every group lasso with its
own cvxpy/Clarabel model written here, and applies eq. reset_rule by hand.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from scipy.linalg import block_diag

import sparselqg as sl
from conftest import formation_problem, random_game
from sparselqg import design as design_module
from sparselqg.design import compiled_loop
from sparselqg.errors import DimensionError, SparseLQGError


def reference_design(game, Gamma, C, V, groups, prior, lam_of, r_th):
    """Algorithm 1's estimation part, written from the paper's equations."""
    T, n, N = game.horizon, game.n_states, game.n_players
    m = game.n_controls
    E = []
    for cu in game.control_slices:
        Ej = np.zeros((m, m))
        Ej[cu, cu] = np.eye(cu.stop - cu.start)
        E.append(Ej)
    Sigma = np.kron(np.ones((N, N)), prior)                      # convention 2
    used_all, traces = [], []
    for t in range(T + 1):
        if t > 0:
            A, B, W, G = game.A[t - 1], game.B[t - 1], game.W[t - 1], Gamma[t - 1]
            calA = np.kron(np.eye(N), A - B @ G)
            calB = np.vstack([np.hstack([B @ E[j] @ G for j in range(N)])] * N)
            Sigma = (calA + calB) @ Sigma @ (calA + calB).T + np.kron(np.ones((N, N)), W)
        Ks, used_t = [], []
        for i in range(N):
            S = Sigma[i * n:(i + 1) * n, i * n:(i + 1) * n]
            Ci, Vi = C[i][t], V[i][t]
            M = Ci @ S @ Ci.T + Vi
            K_star = S @ Ci.T @ np.linalg.inv(M)
            lam = lam_of(t, i)
            K = cp.Variable(K_star.shape)
            edges = np.cumsum([0, *groups[i]])
            penalty = sum(lam[g] * cp.norm(K[:, edges[g]:edges[g + 1]], "fro")
                          for g in range(len(groups[i])))
            scale = np.linalg.norm(S @ Ci.T) ** 2
            prob = cp.Problem(cp.Minimize((cp.sum_squares(K @ M - S @ Ci.T) + penalty) / scale))
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11,
                       tol_feas=1e-11, max_iter=400)
            Kl = K.value
            Kr = np.zeros_like(K_star)
            u = []
            for g in range(len(groups[i])):
                cols = slice(edges[g], edges[g + 1])
                keep = np.linalg.norm(Kl[:, cols]) >= r_th * np.linalg.norm(K_star[:, cols])
                u.append(keep)
                if keep:
                    Kr[:, cols] = K_star[:, cols]
            Ks.append(Kr)
            used_t.append(u)
        calK = block_diag(*[Ks[i] @ C[i][t] for i in range(N)])
        KK = block_diag(*Ks)
        L = np.eye(n * N) - calK
        Sigma = L @ Sigma @ L.T + KK @ block_diag(*[V[i][t] for i in range(N)]) @ KK.T
        used_all.append(used_t)
        traces.append([np.trace(Sigma[i * n:(i + 1) * n, i * n:(i + 1) * n]) for i in range(N)])
    return np.array(used_all, dtype=bool), np.array(traces)


def adaptive_reference(strategy, L1, L2, N, dims):
    """Eq. adaptive_lambda with conventions 10, 14, 15, independently of the package."""
    edges = np.cumsum([0, *dims])
    cedges = np.cumsum([0] + [2] * N)

    def lam(t, i):
        G = strategy.Gamma[min(max(t - 1, 0), strategy.Gamma.shape[0] - 1)]
        out = []
        for j in range(N):
            block = G[cedges[i]:cedges[i + 1], edges[j]:edges[j + 1]]
            norm = np.linalg.norm(block)
            out.append(L2 if norm <= 1e-9 * np.linalg.norm(G) else L1 / norm)
        return np.array(out)
    return lam


@pytest.mark.parametrize("case", ["lambda_0", "lambda_50", "lambda_1000", "adaptive"])
def test_formation_design_matches_literal_paper(short_formation, case):
    sc, strategy = short_formation
    obs = sc.observations
    if case == "adaptive":
        reg = sl.ControlAdaptiveRegularization(1000.0, 250.0)
        lam_of = adaptive_reference(strategy, 1000.0, 250.0, 3, [4, 4, 4])
    else:
        value = float(case.split("_")[1])
        reg = sl.ConstantRegularization(value)
        lam_of = lambda t, i: np.full(3, value)  # noqa: E731
    design = sl.design_estimator(sc.game, strategy, obs, sc.prior_cov, reg, r_th=0.5)
    used_ref, traces_ref = reference_design(sc.game, strategy.Gamma, obs.C, obs.V, obs.groups,
                                            sc.prior_cov, lam_of, 0.5)
    for i in range(3):
        np.testing.assert_array_equal(design.used[i], used_ref[:, i])
        np.testing.assert_allclose(design.trace_post[i], traces_ref[:, i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(design.lam[i], np.array([lam_of(t, i) for t in range(21)]),
                                   rtol=1e-12)


def one_player(n):
    """A one-player game of n states (stacked size n) seen through n sensors."""
    game = sl.LQGame(np.eye(n), np.ones((n, 1)), [np.eye(n)], [np.zeros(n)], [np.eye(1)],
                     [np.zeros(1)], state_dims=[n], control_dims=[1], horizon=1)
    return game, sl.Observations([np.eye(n)], [np.eye(n)], [[1] * n], horizon=1)


@pytest.mark.parametrize("engine, propagation, size, solver, expected", [
    ("auto", "auto", 12, "native", ("compiled", "dense", True)),
    ("auto", "auto", 128, "native", ("compiled", "dense", True)),
    ("auto", "auto", 129, "native", ("compiled", "structured", False)),
    ("numpy", "auto", 12, "native", ("numpy", "dense", False)),
    ("compiled", "structured", 12, "native", ("compiled", "structured", False)),
    ("compiled", "dense", 400, "native", ("compiled", "dense", True)),
    ("compiled", "dense", 12, "clarabel", ("compiled", "dense", False)),
    ("reference", "auto", 12, "native", ("reference", "dense", False)),
])
def test_resolve_engine_says_what_runs(engine, propagation, size, solver, expected):
    """The one function that picks the code: auto is compiled, dense up to nN = 128, and
    the whole loop compiled where the engine is, the solver native and the propagation
    dense."""
    game, obs = one_player(size)
    resolved = design_module.resolve_engine(engine, propagation, game, obs, solver)
    name, formulas, whole_loop = expected
    assert (resolved.name, resolved.propagation.formulas) == (name, formulas)
    assert resolved.propagation.engine == ("compiled" if name == "compiled" else "numpy")
    assert resolved.whole_loop == whole_loop


def test_engine_and_propagation_are_checked(short_formation):
    sc, strategy = short_formation
    reg = sl.ConstantRegularization(1.0)
    with pytest.raises(SparseLQGError, match=r"engine must be one of \['auto', 'compiled', "
                                             r"'numpy', 'reference'\], got 'fast'"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg,
                            engine="fast")
    with pytest.raises(SparseLQGError, match="structured"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg,
                            engine="reference", propagation="structured")


def test_the_compiled_path_does_not_hand_every_problem_back(short_formation):
    """On the formation game the compiled solver settles nearly every group lasso
    itself: were it to hand them all back, the design would still be right (the
    globalised solver solves them) but slow, and nothing else would notice."""
    sc, strategy = short_formation
    reg = sl.ControlAdaptiveRegularization(1000.0, 250.0, sensor_targets=sc.sensor_targets)
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg)
    assert d.engine == "compiled"
    lassos = sum(int(((lam > 0).any(axis=1) & ~u.all(axis=1)).sum())
                 for lam, u in zip(d.lam, d.used, strict=True))
    assert lassos >= 20                                # real group lassos were solved
    assert d.handed_back <= 0.05 * lassos
    numpy_design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg,
                                       engine="numpy")
    assert numpy_design.handed_back == 0
    for i in range(3):
        np.testing.assert_array_equal(d.used[i], numpy_design.used[i])


def shared_layout_problem(seed, N, T=12):
    """Every agent with the same sensor layout: the compiled design loop's case."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, N, T)
    n = game.n_states
    groups = [1] * n                                       # one sensor per state
    V = []
    for _ in range(N):
        Vh = rng.normal(size=(n, n))
        V.append(Vh @ Vh.T / n + 0.3 * np.eye(n))
    obs = sl.Observations([np.eye(n)] * N, V, [groups] * N, horizon=T)
    return game, sl.solve_feedback_nash(game), obs, np.eye(n)


@pytest.mark.parametrize("seed", range(6))
def test_compiled_design_loop_equals_the_python_loop(seed, monkeypatch):
    """The compiled loop (one layout, small stack) gives the design of its Python
    twin (the numpy engine), and the same when every lasso is handed back to the
    globalised solver."""
    game, strategy, obs, prior = shared_layout_problem(seed, N=1 + seed % 4)
    rng = np.random.default_rng(seed)
    # λ around the size of ‖2(SM)[ρ]‖ at t = 0 (Σ = I, C = I: 2‖(I + V)[:, ρ]‖)
    scale = 2.0 * np.linalg.norm(np.eye(game.n_states) + obs.V[0][0], axis=0).mean()
    reg = sl.ConstantRegularization(float(rng.uniform(0.2, 0.6)) * scale)
    store = ("K", "K_star", "Sigma_prior", "Sigma_post")
    compiled = sl.design_estimator(game, strategy, obs, prior, reg, store=store,
                                   store_stacked=True)
    reference = sl.design_estimator(game, strategy, obs, prior, reg, engine="numpy",
                                    store=store, store_stacked=True)
    assert (compiled.engine, reference.engine) == ("compiled", "numpy")
    monkeypatch.setattr(compiled_loop, "MAX_ITER", 0)     # the compiled solver gives up
    handed_back = sl.design_estimator(game, strategy, obs, prior, reg, store=store)
    assert handed_back.handed_back > 0                    # the hand-back path ran
    scale = np.abs(reference.Sigma_stacked_post).max()
    assert np.abs(compiled.Sigma_stacked_post - reference.Sigma_stacked_post).max() <= \
        1e-12 * scale
    assert np.abs(compiled.Sigma_stacked_prior - reference.Sigma_stacked_prior).max() <= \
        1e-12 * scale
    decisions = np.concatenate([u[:-1].ravel() for u in reference.used])
    assert decisions.any() and not decisions.all()       # real lassos, not closed forms
    for i in range(game.n_players):
        for d in (compiled, handed_back):
            np.testing.assert_array_equal(d.used[i], reference.used[i])
            np.testing.assert_allclose(d.K[i], reference.K[i], rtol=0,
                                       atol=1e-10 * np.abs(reference.K_star[i]).max())
            np.testing.assert_allclose(d.trace_post[i], reference.trace_post[i], rtol=1e-12)
            np.testing.assert_allclose(d.bound[i], reference.bound[i], rtol=1e-10)
            np.testing.assert_array_equal(d.guaranteed[i], reference.guaranteed[i])


@pytest.mark.parametrize("horizon", [1, 3, 20])
@pytest.mark.parametrize(("numpy_lapack", "threads"), [(True, "2"), (True, "1"), (False, "2")])
def test_compiled_design_bound_is_eigvalsh_s_of_its_priors(horizon, numpy_lapack, threads,
                                                           monkeypatch):
    """The compiled design's eigen-solves (in parts, beside the loop) give the
    Theorem's bound of eigvalsh on its own prior blocks, bit for bit, on every step,
    with numpy's LAPACK or without it, on one thread or two."""
    from sparselqg._compiled import blas
    from sparselqg.theory import bound_from_extremes

    sc, strategy = formation_problem(horizon)
    monkeypatch.setenv("SPARSELQG_NUM_THREADS", threads)
    monkeypatch.setattr(blas, "LAPACK_AVAILABLE", numpy_lapack)
    r_th, reg = 0.5, sl.ConstantRegularization(50)
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg, r_th=r_th,
                            store=("Sigma_prior",))
    lean = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg,
                               r_th=r_th, store=())
    assert d.engine == "compiled" and lean.Sigma_prior is None
    V = sc.observations.V
    for i in range(3):
        s = np.linalg.eigvalsh(d.Sigma_prior[i])
        v = np.linalg.eigvalsh(np.broadcast_to(V[i], (horizon + 1, *V[i].shape[-2:])))
        expected = bound_from_extremes(s[:, 0], s[:, -1], v[:, 0], v[:, -1], r_th, 3)
        assert d.bound[i].tobytes() == expected.tobytes()
        assert lean.bound[i].tobytes() == expected.tobytes()


def test_lambda_zero_is_the_optimal_gain_everywhere(short_formation):
    sc, strategy = short_formation
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            sl.ConstantRegularization(0.0), store=("K", "K_star", "Sigma_prior"))
    for i in range(3):
        assert d.used[i].all()
        np.testing.assert_array_equal(d.K[i], d.K_star[i])
        S = d.Sigma_prior[i][5]
        np.testing.assert_allclose(d.K[i][5], S @ np.linalg.inv(S + sc.observations.V[i][5]),
                                   rtol=1e-10, atol=1e-12)


def test_sensor_usage_falls_as_lambda_grows(short_formation):
    sc, strategy = short_formation
    usage = []
    for lam in (0.0, 50.0, 1000.0, 1e7):
        d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                sl.ConstantRegularization(lam))
        usage.append(np.mean([u.mean() for u in d.sensor_usage()]))
    assert usage[0] == 1.0
    assert all(a >= b for a, b in zip(usage, usage[1:], strict=False))
    assert usage[-1] == 0.0


def test_guaranteed_steps_reset_every_sensor(short_formation):
    sc, strategy = short_formation
    d = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            sl.ConstantRegularization(1e-6))
    assert d.guaranteed[:, :-1].all()
    for i in range(3):
        assert d.used[i][d.guaranteed[i]].all()


def test_design_validation(short_formation):
    sc, strategy = short_formation
    reg = sl.ConstantRegularization(1.0)
    with pytest.raises(SparseLQGError, match="r_th"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg, r_th=0.0)
    with pytest.raises(SparseLQGError, match="solver"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg, solver="x")
    with pytest.raises(SparseLQGError, match="propagation"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov, reg,
                            propagation="x")
    with pytest.raises(SparseLQGError, match=r"lam\[0\] at t=0 has 2 values"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            lambda t, i, s: [1.0, 2.0])
    with pytest.raises(SparseLQGError, match=r"lam\[1\] at t=3"):
        sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                            lambda t, i, s: -1.0 if (t, i) == (3, 1) else 1.0)
    with pytest.raises(DimensionError, match="prior_cov"):
        sl.design_estimator(sc.game, strategy, sc.observations, np.eye(3), reg)
    two = sl.Observations(sc.observations.C[:2], sc.observations.V[:2],
                          sc.observations.groups[:2])
    with pytest.raises(DimensionError, match="3 players .* 2 agents"):
        sl.design_estimator(sc.game, strategy, two, sc.prior_cov, reg)


# ------------------------------------------------------------------ the package's structure
# (issue 31: the design package split by job, λ once, the engine resolved once)

def imported_modules(module: str) -> set[str]:
    """The package's modules that the source of ``module`` imports, lazy imports
    included (read by tests/test_architecture.py's one reader of the import graph)."""
    from test_architecture import MODULES, imports

    return {found.target for found in imports(module) if found.target in MODULES}


def closure(module: str) -> set[str]:
    """Every module of the package that ``module`` imports, directly or not."""
    seen, todo = set(), [module]
    while todo:
        for target in imported_modules(todo.pop()) - seen:
            seen.add(target)
            todo.append(target)
    return seen


THE_LOOP = {"sparselqg.design", "sparselqg.design.loop", "sparselqg.design.estimator",
            "sparselqg.design.lasso_step", "sparselqg.design.compiled_loop",
            "sparselqg.design.engine", "sparselqg.reference", "sparselqg.saved"}


def test_the_result_types_import_no_design_loop():
    """EstimatorDesign and BatchGain live in a module that imports nothing of the
    design loop, the engines, the reference or the saved files (its save method
    included), so that all of them import it without a circle."""
    reached = closure("sparselqg.design.result")
    assert not {name for name in reached
                if name in THE_LOOP or name.startswith("sparselqg.saved.")}, reached


@pytest.mark.parametrize("module", ["sparselqg.reference", "sparselqg.saved",
                                    "sparselqg.simulate", "sparselqg.online"])
def test_who_needs_the_result_types_imports_them_alone(module):
    """The literal reference, the saved files and the simulations (each a module or
    a package of modules) take the result types (and the wording of an agent's
    error) from their own modules, never the design package with its loop: no
    circle design - reference - saved."""
    from test_architecture import MODULES

    parts = {name for name in MODULES if name == module or name.startswith(module + ".")}
    taken = set().union(*(imported_modules(part) for part in parts)) - parts
    assert "sparselqg.design.result" in taken
    assert not taken & (THE_LOOP - {"sparselqg.reference", "sparselqg.saved"})
    assert not parts & closure("sparselqg.design.result")


def test_a_design_resolves_its_engine_and_checks_its_inputs_once(short_formation,
                                                                 monkeypatch):
    """design_estimator checks the game, observations and strategy once, reads
    engine= once and hands the Engine itself to the loop, which reads neither again."""
    from sparselqg.design import estimator, loop

    calls = {"resolve": 0, "consistent": 0}

    def counted(name, function):
        def count(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)
        return count

    def forbidden(*args, **kwargs):
        raise AssertionError("the loop resolved the engine or checked the inputs again")

    monkeypatch.setattr(estimator, "resolve_engine", counted("resolve", estimator.resolve_engine))
    monkeypatch.setattr(estimator, "check_consistent",
                        counted("consistent", estimator.check_consistent))
    monkeypatch.setattr(loop, "resolve_engine", forbidden)
    monkeypatch.setattr(loop, "check_consistent", forbidden)
    sc, strategy = short_formation
    for engine in ("numpy", "compiled"):
        for propagation in ("dense", "structured"):
            calls.update(resolve=0, consistent=0)
            sl.design_estimator(sc, strategy, regularization=sl.ConstantRegularization(50.0),
                                engine=engine, propagation=propagation,
                                sensor_costs=[[1.0, 2.0, 1.0]] * 3, penalty="whitened")
            assert calls == {"resolve": 1, "consistent": 1}


def test_the_reference_takes_lambda_as_arrays(short_formation):
    """λ computed once (sensor costs applied) is what every engine is handed, the
    literal Algorithm 1 included: a list of (T+1, P_i) arrays designs as the
    schedule it came from."""
    from sparselqg import reference
    from sparselqg.regularization import schedule

    sc, strategy = short_formation
    reg = sl.ControlAdaptiveRegularization(1000.0, 250.0)
    lam = schedule(reg, strategy, sc.observations)
    given = reference.design(sc.game, strategy, sc.observations, sc.prior_cov, lam)
    literal = reference.design(sc.game, strategy, sc.observations, sc.prior_cov, reg)
    for a, b in zip(given.used + given.lam + given.K, literal.used + literal.lam + literal.K,
                    strict=True):
        assert a.tobytes() == b.tobytes()
    costs = [[2.0, 1.0, 1.0]] * 3
    costed = sl.design_estimator(sc, strategy, regularization=reg, engine="reference",
                                 sensor_costs=costs)
    for i in range(3):
        np.testing.assert_array_equal(costed.lam[i], lam[i] * np.array(costs[i]))
    assert "sensor costs [2, 1, 1; 2, 1, 1; 2, 1, 1]" in costed.method
