"""Threads for independent work, one place: how many, and running calls on them.

The agents' steps of a large design are independent of each other (each agent's
K*, closed forms and group lasso read only its own prior block and write only its
own rows), and the compiled kernels release the GIL, so they run in threads
with the same numbers as in one. How many: the cores this process may use
(its CPU affinity, as ``os.sched_getaffinity`` says), or ``SPARSELQG_NUM_THREADS``
where it is set (e.g. 1 where Dask or MPI already runs one design per core);
inside :func:`one_core` (a sweep's or a comparison's task, one process per core),
one.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Generic, TypeVar, cast

from .errors import SparseLQGError

#: The environment variable that sets the number of threads (a positive integer).
THREADS_VARIABLE = "SPARSELQG_NUM_THREADS"

T = TypeVar("T")

_one_core = [0]                  # how many one_core() contexts are open (any thread)


def threads() -> int:
    """The number of threads for independent work (at least 1)."""
    if _one_core[0]:
        return 1
    value = os.environ.get(THREADS_VARIABLE)
    if value is not None:
        if not value.strip().isdigit() or int(value) < 1:
            raise SparseLQGError(f"{THREADS_VARIABLE} must be a positive integer, got {value!r}")
        return int(value)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                       # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def one_core() -> Iterator[None]:
    """A context in which BLAS and this module run on one thread: for tasks that
    a scheduler runs one per core (sweeps, comparisons), whose numbers are then
    the same bits in any process."""
    from threadpoolctl import threadpool_limits

    from .numerics import lapack

    # scipy.linalg (with scipy's own OpenBLAS) loaded first: a limit holds only the
    # libraries loaded when it is set (numerics._blas_controller says why that matters)
    lapack()
    _one_core[0] += 1
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        _one_core[0] -= 1


@functools.cache
def _pool(size: int, purpose: str = "run_all") -> ThreadPoolExecutor:
    """The threads of :func:`run_all` or of :func:`start` (pools of their own: a call
    started beside the caller may itself :func:`run_all`, and its parts must not
    wait for a thread that it holds)."""
    return ThreadPoolExecutor(max_workers=size, thread_name_prefix=f"sparselqg-{purpose}")


def run_all(calls: Sequence[Callable[[], T]]) -> list[T]:
    """The results of the zero-argument ``calls``, in order: the first in this
    thread, the others in the pool's threads at the same time. An exception in
    any call is raised here (the first in order), after every call has ended."""
    if len(calls) <= 1:
        return [call() for call in calls]
    futures = [_pool(threads()).submit(call) for call in calls[1:]]
    try:
        first = calls[0]()
    finally:
        for future in futures:                   # every call ends before anything is raised
            future.exception()
    return [first, *(future.result() for future in futures)]


class _SharedCalls(Generic[T]):
    """Calls that the thread which runs them (:func:`run_shared`) and any thread
    waiting beside it (:func:`help_until`), or several threads
    (:func:`run_in_turn`), take one at a time, in order. With ``stop_at_error``
    no call is begun once one has failed (those left are all later ones)."""

    def __init__(self, calls: Sequence[Callable[[], T]], stop_at_error: bool = False):
        self.calls = list(calls)
        self.results: list[T | None] = [None] * len(self.calls)
        self.errors: list[BaseException | None] = [None] * len(self.calls)
        self.taken, self.unfinished = 0, len(self.calls)
        self.lock, self.finished = threading.Lock(), threading.Event()
        self.stop_at_error, self.failed = stop_at_error, False
        if not self.calls:
            self.finished.set()

    def _take(self) -> int | None:
        with self.lock:
            if self.stop_at_error and self.failed:          # the rest are never begun
                self.unfinished -= len(self.calls) - self.taken
                self.taken = len(self.calls)
                if not self.unfinished:
                    self.finished.set()
            if self.taken == len(self.calls):
                return None
            self.taken += 1
            return self.taken - 1

    def work(self) -> None:
        """Run calls until none is left to take."""
        while (i := self._take()) is not None:
            try:
                self.results[i] = self.calls[i]()
            except BaseException as exc:  # noqa: BLE001 - raised by the owner, in order
                self.errors[i] = exc
                self.failed = True
            with self.lock:
                self.unfinished -= 1
                if not self.unfinished:
                    self.finished.set()

    def outcome(self) -> list[T]:
        """The results in order, once every call begun has ended; the first error in
        order raised instead, if any."""
        self.finished.wait()
        for error in self.errors:
            if error is not None:
                raise error
        return cast(list[T], self.results)    # every call has ended without an error


_open_calls: list[_SharedCalls] = []      # what a waiting thread may help with
_open_lock = threading.Lock()


def run_shared(calls: Sequence[Callable[[], T]]) -> list[T]:
    """The results of the zero-argument ``calls``, in order, run in this thread and
    by any thread that waits for this one with :func:`help_until`: a task started
    beside the caller (:func:`start`) shares its parts with the caller once the
    caller has nothing else to do, so that two threads work, not three. An
    exception in any call is raised here (the first in order), after every call
    has ended."""
    shared = _SharedCalls(calls)
    with _open_lock:
        _open_calls.append(shared)
    try:
        shared.work()
    finally:
        with _open_lock:
            _open_calls.remove(shared)
    return shared.outcome()


def run_in_turn(calls: Sequence[Callable[[], T]], workers: int) -> list[T]:
    """The results of the zero-argument ``calls``, in order, taken one at a time by
    up to ``workers`` threads (this one and :func:`run_all`'s pool), so that a busy
    thread takes fewer. No call after a failed one is begun, and the first error in
    order is raised after every call begun has ended: the outcome of running them
    one after another, where it is an error too."""
    shared = _SharedCalls(calls, stop_at_error=True)
    run_all([shared.work] * max(1, min(workers, len(shared.calls))))
    return shared.outcome()


def help_until(future: Future[T]) -> T:
    """``future.result()``, this thread first taking its share of the calls that
    :func:`run_shared` runs at the time (the work the future waits for)."""
    if not future.done():
        with _open_lock:
            open_now = list(_open_calls)
        for shared in open_now:
            shared.work()
    return future.result()


def start(call: Callable[[], T]) -> Future[T]:
    """Run ``call`` in a thread beside the caller's (a pool apart from
    :func:`run_all`'s); its future (``.result()`` waits for it and raises what it
    raised). With one thread, run it here, now."""
    if threads() == 1:
        future: Future[T] = Future()
        try:
            future.set_result(call())
        except Exception as exc:  # noqa: BLE001 - handed to whoever waits, as a pool would
            future.set_exception(exc)
        return future
    return _pool(threads(), "start").submit(call)


def chunks(count: int, parts: int) -> list[tuple[int, int]]:
    """``count`` items in at most ``parts`` contiguous (start, stop) ranges of
    nearly equal size, none empty."""
    parts = max(1, min(parts, count))
    bounds = [count * i // parts for i in range(parts + 1)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))
