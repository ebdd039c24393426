"""The threads of independent work (sparselqg._parallel) and a design's numbers
with any number of them."""

from __future__ import annotations

import threading
import warnings

import numpy as np
import pytest

import sparselqg as sl
from sparselqg import _parallel, design
from sparselqg.design import lasso_step
from sparselqg.errors import SparseLQGError


@pytest.mark.parametrize("count, parts", [(1, 1), (1, 4), (5, 2), (12, 2), (12, 5), (7, 7),
                                          (3, 8)])
def test_chunks_cover_every_item_once_in_order(count, parts):
    ranges = _parallel.chunks(count, parts)
    assert len(ranges) == min(count, parts)
    assert [i for lo, hi in ranges for i in range(lo, hi)] == list(range(count))
    sizes = [hi - lo for lo, hi in ranges]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


def test_threads_follows_the_environment_variable(monkeypatch):
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "3")
    assert _parallel.threads() == 3
    for bad in ("0", "-2", "two", "1.5", ""):
        monkeypatch.setenv(_parallel.THREADS_VARIABLE, bad)
        with pytest.raises(SparseLQGError, match=f"{_parallel.THREADS_VARIABLE} must be a "
                                                 f"positive integer, got '{bad}'"):
            _parallel.threads()
    monkeypatch.delenv(_parallel.THREADS_VARIABLE)
    assert _parallel.threads() >= 1


def test_run_all_runs_the_calls_at_the_same_time(monkeypatch):
    """Each call waits for the other at a barrier: in one thread this would time out."""
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "2")
    barrier = threading.Barrier(2, timeout=20)

    def call(value):
        return lambda: (barrier.wait(), value)[1]

    assert _parallel.run_all([call("a"), call("b")]) == ["a", "b"]


@pytest.mark.parametrize("run", [_parallel.run_all, _parallel.run_shared])
def test_the_first_error_in_order_is_raised_after_every_call_ended(run, monkeypatch):
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "3")
    ended = []

    def fails(name):
        def call():
            ended.append(name)
            raise ValueError(name)
        return call

    def slow():
        threading.Event().wait(0.2)
        ended.append("slow")

    with pytest.raises(ValueError, match="first"):
        run([fails("first"), slow, fails("third")])
    assert sorted(ended) == ["first", "slow", "third"]
    assert run([]) == []


def test_calls_in_turn_come_in_order_and_stop_at_the_first_error(monkeypatch):
    """run_in_turn: the results in order, each call run once, by both threads; where
    calls fail, the first error in order is raised (even if a later call failed
    first), after the calls begun ended, and no call after a failure is begun."""
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "2")
    ran_in = {}

    def square(i):
        def run():
            threading.Event().wait(0.05)
            ran_in[i] = threading.get_ident()
            return i * i
        return run

    assert _parallel.run_in_turn([square(i) for i in range(6)], 2) == [i * i for i in range(6)]
    assert sorted(ran_in) == list(range(6)) and len(set(ran_in.values())) == 2
    assert _parallel.run_in_turn([], 2) == []
    begun = []

    def fails(name, wait):
        def run():
            begun.append(name)
            threading.Event().wait(wait)
            raise ValueError(name)
        return run

    with pytest.raises(ValueError, match="^first$"):
        _parallel.run_in_turn([fails("first", 0.3), fails("second", 0.0),
                               square(7), square(8)], 2)
    assert sorted(begun) == ["first", "second"] and 7 not in ran_in


def test_a_waiting_thread_helps_with_the_shared_calls(monkeypatch):
    """run_shared in a started task; the caller's help_until takes some of its calls:
    every call runs once, the results come in order, both threads worked."""
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "2")
    shared_open = threading.Event()
    ran_in = {}

    def call(i):
        def run():
            shared_open.set()
            threading.Event().wait(0.2)
            ran_in[i] = threading.get_ident()
            return i * i
        return run

    future = _parallel.start(lambda: _parallel.run_shared([call(i) for i in range(6)]))
    assert shared_open.wait(20)
    assert _parallel.help_until(future) == [i * i for i in range(6)]
    assert sorted(ran_in) == list(range(6))
    assert threading.get_ident() in ran_in.values() and len(set(ran_in.values())) == 2


def test_start_with_one_thread_runs_now_and_keeps_the_error(monkeypatch):
    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "1")
    assert _parallel.start(lambda: 5).result() == 5

    def fails():
        raise KeyError("x")

    future = _parallel.start(fails)
    with pytest.raises(KeyError):
        future.result()


def test_agent_rings_find_each_agents_row():
    rings = lasso_step.AgentRings(_parallel.chunks(5, 2), [object(), object()])
    assert [(rings.rings.index(rings.of(j)[0]), rings.of(j)[1]) for j in range(5)] == \
        [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2)]
    with pytest.raises(IndexError):
        rings.of(5)


@pytest.fixture(scope="module")
def swarm():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = sl.scenarios.swarm_formation(8, horizon=12)
    return sc, sl.solve_feedback_nash(sc.game)


def test_a_design_has_the_same_numbers_in_any_number_of_threads(swarm, monkeypatch):
    """n·p = 32·32 reaches design.THREADED_AGENT_SIZE: the agents' steps run split
    over the threads, each range with its own warm-start rings; every number is
    the one of one thread, bit for bit."""
    sc, strategy = swarm
    assert sc.game.n_states * sc.observations.C[0].shape[1] >= design.THREADED_AGENT_SIZE
    designs = []
    for count in ("1", "3"):
        monkeypatch.setenv(_parallel.THREADS_VARIABLE, count)
        designs.append(sl.design_estimator(
            sc, strategy, regularization=sl.ConstantRegularization(5), propagation="structured",
            store=("K", "K_star", "Sigma_prior", "Sigma_post")))
    one, three = designs
    assert 0 < np.mean(one.used) < 1                  # decisions of both kinds
    for name in ("K", "K_star", "Sigma_prior", "Sigma_post", "used", "lam"):
        for a, b in zip(getattr(one, name), getattr(three, name), strict=True):
            assert np.array_equal(a, b), name
    for name in ("trace_prior", "trace_post", "norm_post", "bound"):
        assert np.array_equal(getattr(one, name), getattr(three, name), equal_nan=True), name


def test_one_core_limits_blas_and_these_threads(monkeypatch):
    from threadpoolctl import threadpool_info

    monkeypatch.setenv(_parallel.THREADS_VARIABLE, "4")
    with _parallel.one_core():
        assert _parallel.threads() == 1
        assert {lib["num_threads"] for lib in threadpool_info()
                if lib["user_api"] == "blas"} == {1}
        with _parallel.one_core():
            assert _parallel.threads() == 1
        assert _parallel.threads() == 1
    assert _parallel.threads() == 4
