"""The stacked error covariance's propagation: the dense and the structured formulas,
each compiled and in numpy, against the literal Algorithm 1, and the choice between them.

Tests sparselqg.covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_problem, random_psd
from sparselqg import covariance

ENGINES = ["compiled", "numpy"]
PROPAGATIONS = ["dense", "structured"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("seed", range(4))
def test_every_engine_and_propagation_equals_the_reference(seed, propagation, engine):
    """Each engine's dense and structured propagation (several agents' layouts, so
    the Python loop runs) against the literal Algorithm 1 of sparselqg.reference."""
    game, strategy, obs, prior = random_problem(seed)
    reg = sl.ConstantRegularization(0.7)
    reference = sl.design_estimator(game, strategy, obs, prior, reg, engine="reference")
    fast = sl.design_estimator(game, strategy, obs, prior, reg, propagation=propagation,
                               engine=engine, store_stacked=True)
    assert (fast.engine, fast.propagation) == (engine, propagation)
    scale = np.abs(reference.Sigma_stacked_post).max()
    assert np.abs(reference.Sigma_stacked_post - fast.Sigma_stacked_post).max() <= 1e-12 * scale
    assert np.abs(reference.Sigma_stacked_prior - fast.Sigma_stacked_prior).max() <= \
        1e-12 * scale
    for i in range(game.n_players):
        np.testing.assert_array_equal(reference.used[i], fast.used[i])
        # the agents' own blocks (folded into the prediction, the structured design
        # has its posterior's apart from the stacked one it stores)
        for name in ("Sigma_prior", "Sigma_post"):
            ours, theirs = getattr(fast, name)[i], getattr(reference, name)[i]
            assert np.abs(ours - theirs).max() <= 1e-12 * scale, name
        np.testing.assert_allclose(fast.trace_post[i], reference.trace_post[i], rtol=1e-12)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_folded_design_names_a_posterior_that_overflows(engine, monkeypatch):
    """With the update folded into the prediction, a non-finite posterior block is
    still named as the posterior's, with its agent and step (not as the next
    prior's), and the design stops there."""
    from sparselqg.errors import NotFiniteError

    game, strategy, obs, prior = random_problem(1)
    blocks = covariance.posterior_blocks
    seen = []

    def broken(prior_blocks, factors):
        out = blocks(prior_blocks, factors)
        seen.append(len(seen))
        if len(seen) == 3:                       # t = 2
            out[1, 0, 1] = np.inf
        return out

    monkeypatch.setattr(covariance, "posterior_blocks", broken)
    with pytest.raises(NotFiniteError,
                       match="posterior error covariance of agent 1 overflows at t=2"):
        sl.design_estimator(game, strategy, obs, prior, sl.ConstantRegularization(0.7),
                            propagation="structured", engine=engine)
    assert len(seen) == 3


@pytest.mark.parametrize("formulas, engine, size, expected", [
    ("auto", "compiled", 12, "dense"),
    ("auto", "compiled", 128, "dense"),
    ("auto", "compiled", 129, "structured"),
    ("auto", "numpy", 12, "dense"),
    ("auto", "numpy", 129, "structured"),
    ("structured", "compiled", 12, "structured"),
    ("dense", "compiled", 400, "dense"),
    ("dense", "numpy", 400, "dense"),
    ("dense", "auto", 12, "dense"),
])
def test_propagation_says_which_formulas_run(formulas, engine, size, expected):
    """auto is dense up to a stacked size nN of 128 (DENSE_SIZE), structured above;
    the engine is the one resolver's reading (auto: compiled, numba being installed)."""
    steps = covariance.propagation(formulas, engine, size)
    assert (steps.formulas, steps.engine) == (expected, "numpy" if engine == "numpy"
                                              else "compiled")


# ------------------------------------------------------------------ the structured kernels

def closed_loop(seed, N=4, n=5, m=2):
    """A random closed loop of N players (m controls each, blocks of n), a stacked Σ."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    B = rng.normal(size=(n, N * m))
    Gamma = 0.3 * rng.normal(size=(N * m, n))
    W = random_psd(rng, n, floor=0.1)
    Sigma = random_psd(rng, N * n)
    return Sigma, A, B, Gamma, W, [slice(j * m, (j + 1) * m) for j in range(N)]


def gains(seed, N=4, n=5):
    """Per-agent K, C, V of every kind the update tells apart: no sensor used, a
    selection of few components (a gather), general low rank, nearly full rank,
    and agents with different numbers of sensors."""
    rng = np.random.default_rng(seed + 100)
    K, C, V = [], [], []
    for i in range(N):
        kind = i % 4
        p = 2 + i % 3
        if kind == 0:                                             # selection, one used
            Ci = np.eye(n)[rng.choice(n, p, replace=False)]
            Ki = rng.normal(size=(n, p)) * (np.arange(p) == 0)
        elif kind == 1:                                           # general, some used
            Ci = rng.normal(size=(p, n))
            Ki = rng.normal(size=(n, p)) * (np.arange(p) < 2)
        elif kind == 2:                                           # nearly full rank
            Ci = rng.normal(size=(n, n))
            Ki = 0.2 * rng.normal(size=(n, n))
        else:                                                     # no sensor used
            Ci = rng.normal(size=(p, n))
            Ki = np.zeros((n, p))
        K.append(Ki)
        C.append(Ci)
        V.append(random_psd(rng, Ci.shape[0], floor=0.5))
    return K, C, V


def relative_error(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


def swarm_gains(seed, N, n):
    """Gains as a swarm's design makes them: C = I read by groups of 4 components,
    a few groups used per agent (a gather of 4r rows), some agents none, one nearly
    all (L itself)."""
    rng = np.random.default_rng(seed)
    K = []
    for i in range(N):
        used = np.repeat(rng.random(n // 4) < (0.9 if i == 1 else 0.3 * (i % 3 != 0)), 4)
        K.append(0.1 * rng.normal(size=(n, n)) * used)
    return K, [np.eye(n)] * N, [np.diag(1.0 + rng.random(n))] * N


def step_case(case: str, seed: int):
    """(Σ, the closed loop, K, C, V) of the kind of step ``case`` names: every kind
    of update factor (6 agents), the same with gathers of two rows, a swarm's
    blocks (48 states, C = I read by groups), an agent of one general sensor row,
    players of one control, no sensor read, blocks of one state."""
    if case == "swarm":
        (Sigma, *loop), (K, C, V) = closed_loop(seed, N=5, n=48), swarm_gains(seed, N=5, n=48)
    elif case == "one state":
        ones = [np.ones((1, 1))] * 5
        (Sigma, *loop), (K, C, V) = closed_loop(seed, N=5, n=1), ([0.3 * ones[0]] * 5, ones, ones)
    elif case == "one control":
        (Sigma, *loop), (K, C, V) = closed_loop(seed, N=4, m=1), gains(seed, N=4)
    else:
        N = 3 if case in ("one general row", "no sensor read") else 6
        (Sigma, *loop), (K, C, V) = closed_loop(seed, N=N), gains(seed, N=N)
    if case == "every kind, rows >= 2":
        rng = np.random.default_rng(10)                  # the gathers read two rows
        K = [rng.normal(size=k.shape) * (np.arange(k.shape[1]) < 2) if i % 4 == 0 else k
             for i, k in enumerate(K)]
    elif case == "one general row":
        K[1] = K[1] * (np.arange(K[1].shape[1]) == 0)
    elif case == "no sensor read":
        K = [np.zeros_like(k) for k in K]
    return Sigma, loop, K, C, V


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("seed", range(3))
def test_structured_steps_are_the_dense_formulas(seed, engine):
    """The structured prediction and update (blocks above the diagonal, mirrored) agree
    with the paper's matrices to 1e-12, are exactly symmetric, leave their input
    alone unless told to overwrite it, and write the same bits over it when told."""
    flags = {"engine": engine}
    Sigma, *loop = closed_loop(seed)
    given = Sigma.copy()
    prior = covariance.predict_structured(Sigma, *loop, **flags)
    np.testing.assert_array_equal(Sigma, given)
    assert relative_error(prior, covariance.predict_dense(Sigma, *loop)) <= 1e-12
    np.testing.assert_array_equal(prior, prior.T)
    written = covariance.predict_structured(given, *loop, overwrite=True, **flags)
    assert written is given
    np.testing.assert_array_equal(written, prior)

    K, C, V = gains(seed)
    kept = prior.copy()
    post = covariance.update_structured(prior, K, C, V, **flags)
    np.testing.assert_array_equal(prior, kept)
    assert relative_error(post, covariance.update_dense(prior, K, C, V)) <= 1e-12
    np.testing.assert_array_equal(post, post.T)
    written = covariance.update_structured(kept, K, C, V, overwrite=True, **flags)
    assert written is kept
    np.testing.assert_array_equal(written, post)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("case", ["every kind", "swarm", "no sensor read", "one state"])
def test_the_folded_update_is_the_update_then_the_prediction(case, engine):
    """predict_structured with ``posterior=`` (the update folded in) is the paper's
    update followed by its prediction (update_dense, predict_dense: the matrices
    built literally) to 1e-12, exactly symmetric, leaves its input alone unless told
    to overwrite it; posterior_blocks are the update's diagonal blocks; the compiled
    and numpy steps give the same bits."""
    Sigma, loop, K, C, V = step_case(case, {"every kind": 3, "swarm": 4, "no sensor read": 5,
                                            "one state": 8}[case])
    n, N = loop[0].shape[0], len(K)
    other_engine = "numpy" if engine == "compiled" else "compiled"
    factors = covariance.posterior_factors(K, C, V, engine)
    np.testing.assert_array_equal(factors.reads, [np.any(k != 0) for k in K])
    posterior = covariance.update_dense(Sigma, K, C, V)
    expected = covariance.predict_dense(posterior, *loop)
    given = Sigma.copy()
    folded = covariance.predict_structured(Sigma, *loop, posterior=factors, engine=engine)
    np.testing.assert_array_equal(Sigma, given)
    assert relative_error(folded, expected) <= 1e-12
    np.testing.assert_array_equal(folded, folded.T)
    written = covariance.predict_structured(given, *loop, posterior=factors, overwrite=True,
                                            engine=engine)
    assert written is given
    np.testing.assert_array_equal(written, folded)
    diagonal = np.arange(N)
    own = Sigma.reshape(N, n, N, n)[diagonal, :, diagonal, :]
    blocks = covariance.posterior_blocks(own, factors)
    assert relative_error(blocks, posterior.reshape(N, n, N, n)[diagonal, :, diagonal, :]) \
        <= 1e-12
    np.testing.assert_array_equal(blocks, blocks.transpose(0, 2, 1))
    other = covariance.predict_structured(
        Sigma, *loop, posterior=covariance.posterior_factors(K, C, V, other_engine),
        engine=other_engine)
    assert other.tobytes() == folded.tobytes()


@pytest.mark.parametrize("case", ["every kind", "swarm"])
def test_the_structured_steps_take_the_one_engine_vocabulary(case):
    """``engine=`` (not ``compiled=``) on every structured step, read by the one
    resolver (issue 31, item 3): "auto" is the compiled twins (numba is installed
    here), numpy's bits; an unknown name gets the resolver's message."""
    Sigma, loop, K, C, V = step_case(case, 21)
    for engine in ("auto", "compiled"):
        factors = covariance.posterior_factors(K, C, V, engine=engine)
        numpy_factors = covariance.posterior_factors(K, C, V, engine="numpy")
        for a, b in zip(factors, numpy_factors, strict=True):
            np.testing.assert_array_equal(a, b)
        assert covariance.predict_structured(Sigma, *loop, engine=engine).tobytes() == \
            covariance.predict_structured(Sigma, *loop, engine="numpy").tobytes()
        assert covariance.update_structured(Sigma, K, C, V, engine=engine).tobytes() == \
            covariance.update_structured(Sigma, K, C, V, engine="numpy").tobytes()
    with pytest.raises(sl.errors.SparseLQGError,
                       match=r"engine must be one of \['auto', 'compiled', 'numpy'\], "
                             r"got 'jit'"):
        covariance.update_structured(Sigma, K, C, V, engine="jit")


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("case", ["every kind", "swarm"])
def test_the_folded_update_is_the_same_in_threads(case, engine, monkeypatch):
    """The folded step's per-agent factors (compiled where no agent reads a single
    row: the swarm), terms and block rows, and the posterior's own blocks, in two
    threads (as from THREADED_BLOCK states on) or in one: the same bits."""
    Sigma, loop, K, C, V = step_case(case, 13)

    n, N = loop[0].shape[0], len(K)
    own = Sigma.reshape(N, n, N, n)[np.arange(N), :, np.arange(N), :]

    def folded():
        factors = covariance.posterior_factors(K, C, V, engine)
        return (covariance.predict_structured(Sigma, *loop, posterior=factors,
                                              engine=engine).tobytes(),
                covariance.posterior_blocks(own, factors).tobytes())

    one = folded()
    monkeypatch.setattr(covariance.blocks, "THREADED_BLOCK", 1)
    monkeypatch.setenv("SPARSELQG_NUM_THREADS", "2")
    assert folded() == one


@pytest.mark.parametrize("case", ["every kind", "every kind, rows >= 2", "swarm",
                                  "one general row", "one state", "one control"])
def test_compiled_structured_steps_are_numpys_bits(case):
    """The compiled work on a block row (predict_block_row, update_block_row: numpy's
    own products, sparselqg._compiled.blas) and the compiled update factors give
    numpy's structured steps bit for bit: every kind of update factor (a gather of
    one row among them: numpy's column-times-row loop), a swarm's blocks (48 states,
    C = I read by groups), and where numpy multiplies by a vector (a general factor
    of one row, blocks of one state, the terms of players of one control) the numpy
    code itself; the compiled factors hand an agent of one sensor row to numpy's."""
    from sparselqg._compiled import covariance as compiled

    seed = {"every kind": 5, "every kind, rows >= 2": 5, "swarm": 6, "one general row": 7,
            "one state": 8, "one control": 9}[case]
    Sigma, loop, K, C, V = step_case(case, seed)
    numpy_prior = covariance.predict_structured(Sigma, *loop)
    prior = covariance.predict_structured(Sigma, *loop, engine="compiled")
    assert prior.tobytes() == numpy_prior.tobytes()
    numpy_post = covariance.update_structured(prior, K, C, V)
    assert covariance.update_structured(prior, K, C, V, engine="compiled").tobytes() == \
        numpy_post.tobytes()
    kernels = covariance.blocks.compiled_kernels(loop[0].shape[0], "compiled")
    packed = covariance.update._compiled_factors(
        [covariance.update._update_factor(*x) for x in zip(K, C, V, strict=True)], loop[0].shape[0])
    assert (kernels is None or packed is None) == (case in ("one general row", "one state"))
    assert (kernels is None) == (case == "one state")
    one_control = covariance.structured._a_player_of_one_control(loop[-1])
    terms_compiled = kernels is not None and not one_control
    assert terms_compiled == (case not in ("one state", "one control"))
    if packed is not None:
        assert set(packed.kind) <= {compiled.NO_SENSOR, compiled.GATHER, compiled.LOW_RANK}
    if kernels is not None:
        found, fast = compiled.update_factors(*covariance.update.padded(K, C, V))
        one_row = any(np.count_nonzero(np.any(k != 0, axis=0)) == 1 for k in K)
        assert found == (not one_row)
        assert found == (case in ("every kind, rows >= 2", "swarm"))
        if found:
            assert set(fast.kind) == ({compiled.NO_SENSOR, compiled.GATHER, compiled.LOW_RANK}
                                      if case != "swarm" else
                                      {compiled.NO_SENSOR, compiled.GATHER})
            assert fast.full.any() and not fast.full.all()
            for field in compiled.UpdateFactors._fields:
                assert getattr(fast, field).tobytes() == getattr(packed, field).tobytes(), field


@pytest.mark.parametrize("seed", range(2))
def test_block_terms_are_added_to_views(seed):
    """add_block_terms on blocks that are views of a larger matrix."""
    rng = np.random.default_rng(seed)
    n, N = 37, 4
    out = rng.normal(size=(N * n, N * n))
    by_row, by_column = rng.normal(size=(n, n)), rng.normal(size=(N, n, n))
    for i, k0, k1 in [(0, 0, 1), (0, 1, 4), (1, 2, 3), (3, 3, 4)]:
        result = out.copy()
        covariance.add_block_terms(covariance.blocks.blocks_of(result, i, k0, k1, n), by_row,
                                   by_column[k0:k1])
        for k in range(k0, k1):
            block = (slice(i * n, (i + 1) * n), slice(k * n, (k + 1) * n))
            np.testing.assert_array_equal(result[block], out[block] + (by_row + by_column[k]))


@pytest.mark.parametrize("i, k0, k1", [(0, 0, 1), (0, 0, 3), (0, 2, 3), (1, 1, 3), (2, 2, 3)])
def test_mirror_blocks_copies_the_transposed_blocks(i, k0, k1):
    """Blocks (k, i) become the transposes of blocks (i, k); a diagonal block its upper
    triangle mirrored; nothing else moves."""
    rng = np.random.default_rng(i + 3 * k0 + 9 * k1)
    n, N = 37, 3
    out = rng.normal(size=(N * n, N * n))
    expected = out.copy()
    for k in range(k0, k1):
        if k == i:
            diagonal = expected[i * n:(i + 1) * n, i * n:(i + 1) * n]
            diagonal[:] = np.triu(diagonal) + np.triu(diagonal, 1).T
        else:
            expected[k * n:(k + 1) * n, i * n:(i + 1) * n] = \
                expected[i * n:(i + 1) * n, k * n:(k + 1) * n].T
    np.testing.assert_array_equal(covariance.mirror_blocks(out, i, k0, k1, n), expected)


@pytest.mark.parametrize("n, chunk", [(200, 1), (128, 4), (48, 28), (4, 4096)])
def test_blocks_are_taken_as_many_as_fit_in_cache(n, chunk):
    """Large blocks one at a time, small ones many at a time; every block once."""
    ranges = covariance.blocks.chunks_of_blocks(2, 60, n)
    assert ranges[0] == (2, min(2 + chunk, 60))
    assert [k for k0, k1 in ranges for k in range(k0, k1)] == list(range(2, 60))


@pytest.mark.parametrize("engine", ENGINES)
def test_structured_steps_are_the_same_in_any_chunks(monkeypatch, engine):
    """The blocks of a block row one at a time or all in one stacked product: the same
    bits (the same products on every block)."""
    Sigma, *loop = closed_loop(11, N=5)
    K, C, V = gains(11, N=5)
    flags = {"engine": engine}

    def step():
        return covariance.update_structured(
            covariance.predict_structured(Sigma, *loop, **flags), K, C, V,
            **flags)

    many = step()
    monkeypatch.setattr(covariance.blocks, "CACHED_BLOCKS_BYTES", 1)
    np.testing.assert_array_equal(step(), many)


@pytest.mark.parametrize("engine", ENGINES)
def test_structured_steps_have_the_same_bits_in_threads(monkeypatch, engine):
    """The block rows spread over threads (here for blocks of any size) give the
    same bits as one thread: a block's numbers never depend on which thread made it."""
    Sigma, *loop = closed_loop(7, N=6)
    K, C, V = gains(7, N=6)
    flags = {"engine": engine}

    def step(n_threads):
        monkeypatch.setenv("SPARSELQG_NUM_THREADS", str(n_threads))
        return covariance.update_structured(
            covariance.predict_structured(Sigma, *loop, **flags), K, C, V,
            **flags)

    one = step(1)
    monkeypatch.setattr(covariance.blocks, "THREADED_BLOCK", 1)
    np.testing.assert_array_equal(step(2), one)
    np.testing.assert_array_equal(step(3), one)


@pytest.mark.parametrize("engine", ENGINES)
def test_structured_steps_sum_each_block_row_for_the_overflow_check(engine):
    """row_sums: each block row's blocks on and above the diagonal, summed while they
    are in cache (to rounding: a finiteness test, not a number); the steps' numbers
    are the same with and without them; a NaN reaches the sums, and check_overflow
    then names the agent without a pass over Σ."""
    from sparselqg.errors import NotFiniteError

    Sigma, *loop = closed_loop(12, N=5)
    K, C, V = gains(12, N=5)
    flags = {"engine": engine}
    n, N = loop[0].shape[0], 5

    def upper_sums(M):
        return np.array([M[i * n:(i + 1) * n, i * n:].sum() for i in range(N)])

    sums = np.full(N, 7.0)                       # written over, not added to
    prior = covariance.predict_structured(Sigma, *loop, row_sums=sums, **flags)
    np.testing.assert_array_equal(prior, covariance.predict_structured(Sigma, *loop, **flags))
    np.testing.assert_allclose(sums, upper_sums(prior), atol=1e-12 * np.abs(prior).sum())
    post = covariance.update_structured(prior, K, C, V, row_sums=sums, **flags)
    np.testing.assert_array_equal(post, covariance.update_structured(prior, K, C, V, **flags))
    np.testing.assert_allclose(sums, upper_sums(post), atol=1e-12 * np.abs(post).sum())
    covariance.check_overflow(post, 3, "posterior", n, row_sums=sums)
    broken = prior.copy()
    broken[2 * n + 1, 4 * n] = broken[4 * n, 2 * n + 1] = np.nan
    covariance.update_structured(broken, K, C, V, row_sums=sums, **flags)
    assert not np.isfinite(sums[2]) and np.isfinite(sums[[0, 1, 3, 4]]).all()
    with pytest.raises(NotFiniteError, match="posterior error covariance of agent 2 overflows"):
        covariance.check_overflow(broken, 3, "posterior", n, row_sums=sums)


@pytest.mark.parametrize("threaded_block", [1, covariance.blocks.THREADED_BLOCK])
def test_check_overflow_names_the_first_agent_in_threads_and_in_one(threaded_block,
                                                                    monkeypatch):
    """The check (its bands summed in threads, or one sum) passes a finite matrix,
    also one whose sum overflows, and names the first agent whose rows hold inf/NaN."""
    from sparselqg.errors import NotFiniteError

    monkeypatch.setattr(covariance.blocks, "THREADED_BLOCK", threaded_block)
    monkeypatch.setenv("SPARSELQG_NUM_THREADS", "2")
    n, N = 3, 4
    Sigma = np.full((n * N, n * N), 1e308)
    covariance.check_overflow(Sigma, 5, "prior", n)
    Sigma[7, 10] = Sigma[10, 7] = np.nan
    with pytest.raises(NotFiniteError, match="prior error covariance of agent 2 overflows at t=5"):
        covariance.check_overflow(Sigma, 5, "prior", n)
