"""The engine of every study: :func:`run_tasks` runs a study's tasks in this
process or on Dask, with a progress bar, storing each result as it completes.

For the work that outgrows one process, the one place that checks a scheduler's
address, opens a client (never waiting forever), and drains futures as they
complete, turning a task's failure into one message (used by sweeps and
comparisons)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import os
import re
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, TextIO, TypeVar

from .._optional import available, require
from .._signals import interrupts_left_to_this_process, signals_deferred
from ..errors import SparseLQGError

if TYPE_CHECKING:      # Dask is optional (the [cluster] extra): for the annotations only
    from distributed import Client, Future

#: A task of :func:`run_tasks`, and what it returns.
Task = TypeVar("Task")
Result = TypeVar("Result")

__all__ = ["IN_PROCESS", "SCHEDULER_SCHEMES", "CONNECT_TIMEOUT", "WORKER_TIMEOUT", "run_tasks",
           "check_scheduler_address", "check_seconds", "probe_scheduler", "dask_client",
           "check_local_workers", "wait_for_a_worker", "drain", "task_error",
           "compile_kernels"]

#: The ``scheduler`` that runs every task in this process, without Dask.
IN_PROCESS = "in-process"

#: The transports of a Dask scheduler's address, ``SCHEME://HOST:PORT``.
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")
_ADDRESS = re.compile(r"(?P<scheme>[a-z]+)://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)"
                      r":(?P<port>[0-9]{1,5})")

#: Seconds to wait for a scheduler to answer (``--connect-timeout``).
CONNECT_TIMEOUT = 30.0
#: Seconds to wait for a cluster without workers to get one (``--worker-timeout``).
WORKER_TIMEOUT = 120.0
#: How often, while no task completes, :func:`drain` asks whether the cluster
#: still has workers (seconds; the time-out, when shorter).
WORKER_CHECK_S = 5.0
#: How long :func:`drain` sleeps between looks at the tasks completed.
POLL_S = 0.05

#: Dask's own loggers: silenced while sparselqg drives a cluster, since every
#: failure they would log (a task's traceback, a lost worker) is reported once,
#: in one line, by :func:`drain`.
DASK_LOGGERS = ("distributed", "tornado")


def check_scheduler_address(address: str, alternative: str = "") -> str:
    """``address`` if it has the form ``SCHEME://HOST:PORT`` of a Dask scheduler.

    ``alternative`` ends the message of a refused address, e.g. ``", or
    'in-process' to run every task here"``.
    """
    match = _ADDRESS.fullmatch(address) if isinstance(address, str) else None
    if (match is None or match["scheme"] not in SCHEDULER_SCHEMES
            or not 0 < int(match["port"]) < 2 ** 16):
        schemes = ", ".join(f"{s}://" for s in SCHEDULER_SCHEMES[1:])
        raise SparseLQGError(f"--scheduler {address!r} is not a Dask scheduler's address: "
                             f"give tcp://HOST:PORT (or {schemes}){alternative}")
    return address


def check_seconds(name: str, value: float) -> float:
    """A positive, finite number of seconds (an int or a float, not a bool)."""
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or value <= 0):
        raise SparseLQGError(f"{name} must be a positive number of seconds, got {value!r}")
    return float(value)


@contextlib.contextmanager
def _quiet_dask_logs() -> Iterator[None]:
    """Dask's loggers at CRITICAL, restored on exit (see :data:`DASK_LOGGERS`).

    Dask's configuration gives some of them (``distributed.client``) a level and
    a handler of their own, so each one is set, not just the parents.
    """
    names = {*DASK_LOGGERS, *(name for name in list(logging.root.manager.loggerDict)
                              if name.split(".")[0] in DASK_LOGGERS)}
    loggers = [logging.getLogger(name) for name in sorted(names)]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


async def _identity(address: str, timeout: float) -> Any:
    """What the server at ``address`` says it is, through Dask's own protocol (with
    the TLS settings of Dask's configuration, as a client would)."""
    require("distributed", "a Dask cluster (--scheduler)")
    from distributed.comm.core import connect
    from distributed.security import Security

    comm = await connect(address, timeout=timeout,
                         **Security().get_connection_args("client"))
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def _refuse_closed_port(address: str, timeout: float) -> None:
    """A TCP address whose host is unknown, or where nothing listens, is refused at
    once (Dask's client would try it again and again for the whole time-out)."""
    match = _ADDRESS.fullmatch(address)
    if match is None or match["scheme"] != "tcp":      # None: refused by its check
        return
    host, port = match["host"].strip("[]"), int(match["port"])
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except socket.gaierror as exc:
        raise SparseLQGError(f"--scheduler {address}: unknown host {host!r} ({exc.strerror}): "
                             "check the address") from None
    except ConnectionRefusedError:
        raise SparseLQGError(f"--scheduler {address}: nothing listens there (connection "
                             "refused): start the scheduler (dask scheduler), or check the "
                             "address") from None
    except OSError:
        return                  # no answer in time: the probe says so


def probe_scheduler(address: str, timeout: float) -> None:
    """Refuse, within ``timeout`` seconds, an address where no Dask scheduler answers.

    ``distributed.Client`` waits forever for the handshake of a server that
    accepts the connection but never answers (a silent listener, an HTTP
    server); the probe runs in a thread of its own, on an event loop of its
    own, so it works where a loop is already running (a notebook).
    """
    advice = "check the address, or pass --connect-timeout SECONDS to wait longer"
    _refuse_closed_port(address, timeout)
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        answer = pool.submit(asyncio.run, asyncio.wait_for(_identity(address, timeout),
                                                           timeout))
        try:
            identity = answer.result()
        except TimeoutError:
            raise SparseLQGError(f"--scheduler {address}: no Dask scheduler answered there "
                                 f"within {timeout:g} s (nothing listening, or a server "
                                 f"that is not a Dask scheduler): {advice}") from None
        except Exception as exc:  # noqa: BLE001 - whatever the server sent, it is not Dask
            raise SparseLQGError(f"--scheduler {address}: cannot talk to a Dask scheduler "
                                 f"there ({_first_line(exc)}): {advice}") from None
    kind = identity.get("type") if isinstance(identity, dict) else None
    if kind != "Scheduler":
        raise SparseLQGError(f"--scheduler {address}: the server there is not a Dask "
                             f"scheduler (it says it is {kind!r}): {advice}")


def wait_for_a_worker(client: Client, timeout: float = WORKER_TIMEOUT) -> None:
    """Return when the client's cluster has a worker; warn (one line on stderr) if it
    has none yet, and refuse after ``timeout`` seconds without one."""
    if client.scheduler_info()["workers"]:
        return
    address = client.scheduler.address
    print(f"sparselqg: warning: the Dask cluster at {address} has no workers; waiting up to "
          f"{timeout:g} s for one", file=sys.stderr, flush=True)
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise SparseLQGError(f"--scheduler {address}: no worker joined the cluster within "
                             f"{timeout:g} s: start workers (dask worker {address}), or pass "
                             "--worker-timeout SECONDS to wait longer") from None


@contextlib.contextmanager
def _closed_in_full(resource: Any) -> Iterator[Any]:
    """Yield ``resource`` (a local cluster or its client); close it on exit, with no
    signal cutting the close short (it takes effect once closed)."""
    try:
        yield resource
    finally:
        with signals_deferred():
            resource.close()


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, *,
                connect_timeout: float = CONNECT_TIMEOUT,
                worker_timeout: float = WORKER_TIMEOUT) -> Iterator[Client]:
    """A ``distributed.Client``: on the cluster whose scheduler is at ``scheduler``
    (``tcp://HOST:8786``, checked by :func:`check_scheduler_address`), or on a new
    ``LocalCluster`` of ``workers`` processes with one thread each (default: one
    per core), closed on exit. An existing cluster must answer within
    ``connect_timeout`` seconds and have a worker within ``worker_timeout``."""
    require("distributed", f"a Dask cluster (--scheduler, --workers; --scheduler {IN_PROCESS} "
                           "runs the tasks in this process)")
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_dask_logs())
        if scheduler is None:
            # compiled here once, the kernels are loaded from the on-disk cache by
            # every worker instead of being compiled by each of them at once
            compile_kernels()
            # a signal while the cluster starts takes effect once it is up, and
            # closes it: cut short, the start leaves a half-made cluster that Dask
            # closes at exit, printing tracebacks (issue 28)
            with signals_deferred():
                with interrupts_left_to_this_process():     # Ctrl-C is for this process
                    cluster = stack.enter_context(_closed_in_full(LocalCluster(
                        n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                        processes=True, dashboard_address=":0",
                        silence_logs=logging.CRITICAL)))
                client = stack.enter_context(_closed_in_full(Client(cluster)))
        else:
            probe_scheduler(scheduler, connect_timeout)
            try:
                client = stack.enter_context(Client(scheduler, timeout=connect_timeout))
            except OSError as exc:
                raise SparseLQGError(f"--scheduler {scheduler}: cannot reach a Dask "
                                     f"scheduler there ({exc})") from None
            wait_for_a_worker(client, worker_timeout)
        yield client


#: What one local worker process needs at least: Python, numpy, scipy, numba and
#: distributed loaded (about 150 MiB measured), with room for its tasks.
WORKER_MEMORY_BYTES = 256 * 2**20


def check_local_workers(workers: int | None) -> None:
    """Refuse a local cluster of more worker processes than this machine's memory
    holds (``--workers 100000`` would exhaust it while the workers start, and the
    system would kill the command)."""
    if not workers:
        return
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):      # not known on this system
        return
    most = max(1, memory // WORKER_MEMORY_BYTES)
    if workers > most:
        raise SparseLQGError(f"--workers {workers}: a local cluster of {workers} worker "
                             f"processes needs about {workers * WORKER_MEMORY_BYTES / 2**30:.0f}"
                             f" GiB, more than this machine's {memory / 2**30:.0f} GiB of "
                             f"memory: give at most {most}")


#: What the progress bar says until its first task completes, where the numerical
#: kernels are not in numba's cache yet (a cold sweep otherwise sits at 0/N).
COMPILING = "compiling numerical kernels, once, a minute or two"


def kernels_cached() -> bool:
    """Whether every numba kernel of the designs is in the on-disk cache, or there is
    nothing to compile (no numba: the designs run on the numpy engine)."""
    from .._compiled import is_cached

    return not available("numba") or all(is_cached(module) for module in
                                         ("lasso", "covariance", "design_loop"))


def compile_kernels() -> None:
    """Compile (or load from the cache) the numba kernels of the designs: a tiny
    group-lasso design through the Python loop with the compiled agents' steps
    (``"structured"``) and through the compiled loop (``"dense"``); nothing
    without numba."""
    if not available("numba"):
        return
    from ..design import design_estimator
    from ..nash import solve_feedback_nash
    from ..regularization import ConstantRegularization
    from ..scenarios import formation_game

    sc = formation_game(variant="consistent", horizon=2)
    strategy = solve_feedback_nash(sc.game)
    for propagation in ("structured", "dense"):
        design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                         ConstantRegularization(50.0), propagation=propagation)


def at_a_terminal(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal (a closed or detached one is not)."""
    try:
        return stream.isatty()
    except (AttributeError, ValueError, OSError):
        return False


def progress_bar(show: bool, **options: Any) -> Any:
    """A tqdm progress bar on stderr (``options`` as for tqdm), where ``show`` and
    where someone watches it: at a terminal, or in a notebook (tqdm's widget). A
    log file or a pipe gets none of its carriage-return frames."""
    from tqdm.auto import tqdm
    from tqdm.notebook import tqdm as notebook

    watched = issubclass(tqdm, notebook) or at_a_terminal(sys.stderr)
    return tqdm(file=sys.stderr, disable=not (show and watched), **options)


def _first_line(exc: BaseException) -> str:
    """An exception in words, on one line: its type and the first line of its text."""
    lines = str(exc).splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def task_error(exc: Exception, task: str) -> Exception:
    """A task's error, prefixed with the task in words: a
    :class:`~sparselqg.errors.SparseLQGError` keeps its class (a user error), any
    other becomes a RuntimeError (a bug), but for memory exhausted (a user error)."""
    if isinstance(exc, SparseLQGError):
        return type(exc)(f"{task}: {exc}")
    if isinstance(exc, MemoryError):
        return SparseLQGError(f"{task}: ran out of memory ({_first_line(exc)}): give the "
                              "workers more memory, or play fewer rollouts per task")
    return RuntimeError(f"{task} failed: {_first_line(exc)}")


def _task_failure(exc: Exception, task: str, client: Client, lost_hint: str) -> Exception:
    """The one error that says which task failed on a cluster, and why."""
    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    if client.status != "running" or isinstance(exc, CommClosedError):
        return SparseLQGError(f"lost the Dask scheduler at {client.scheduler.address} while "
                              f"running {task} ({_first_line(exc)}){lost_hint}")
    if isinstance(exc, KilledWorker):
        return SparseLQGError(f"{task}: the worker running it died {exc.allowed_failures + 1} "
                              "times (a crash, or not enough memory), so Dask gave up on it "
                              "(distributed.scheduler.allowed-failures)")
    return task_error(exc, task)


def _has_workers(client: Client) -> bool:
    """Whether the client's cluster has a worker (True while the scheduler cannot be
    asked: a lost scheduler is reported by the futures themselves)."""
    if client.status != "running":
        return True
    try:
        return bool(client.scheduler_info()["workers"])
    except OSError:
        return True


def _completed(client: Client, futures: Sequence[Future], worker_timeout: float,
               lost_hint: str) -> Iterator[Future]:
    """The futures as they complete, as ``distributed.as_completed`` gives them; a
    cluster that has lost all its workers gets a one-line warning, and after
    ``worker_timeout`` seconds more without one, an error (tasks never run on a
    cluster without workers: Dask would wait forever)."""
    from distributed import as_completed

    pending = as_completed(futures)
    check_every = min(WORKER_CHECK_S, worker_timeout)
    last_check, without_workers_since, warned = time.monotonic(), None, False
    while not pending.is_empty():
        batch = pending.next_batch(block=False)
        if batch:
            last_check, without_workers_since, warned = time.monotonic(), None, False
            yield from batch
            continue
        time.sleep(POLL_S)
        now = time.monotonic()
        if now - last_check < check_every:
            continue
        last_check = now
        if _has_workers(client):
            without_workers_since, warned = None, False
        elif without_workers_since is None:
            # a worker that a local cluster's nanny restarts (a task that crashed it)
            # is back by the next check on a machine not overloaded: warn only then
            without_workers_since = now
            continue
        if without_workers_since is not None and not warned:
            warned = True
            print(f"sparselqg: warning: the Dask cluster at {client.scheduler.address} has "
                  f"no workers left; waiting up to {worker_timeout:g} s for one",
                  file=sys.stderr, flush=True)
        if without_workers_since is not None and now - without_workers_since >= worker_timeout:
            raise SparseLQGError(f"the Dask cluster at {client.scheduler.address} has had no "
                                 f"workers for {worker_timeout:g} s, with {pending.count()} "
                                 "tasks left (start workers, or pass --worker-timeout "
                                 f"SECONDS to wait longer){lost_hint}")


def drain(client: Client, futures: Sequence[Future], store: Callable[[int, Any], None],
          describe: Callable[[int], str], lost_hint: str = "",
          worker_timeout: float = WORKER_TIMEOUT) -> None:
    """Call ``store(k, result)`` for each future as it completes (k its position).

    A failure stops the draining, cancels the futures not done yet and raises one
    error naming the task (``describe(k)``): the task's own error (a
    :class:`~sparselqg.errors.SparseLQGError` keeps its class), a worker that
    died too often, or the scheduler lost; or a cluster left without workers for
    ``worker_timeout`` seconds. The last two end with ``lost_hint``.
    """
    index = {future.key: k for k, future in enumerate(futures)}
    try:
        for future in _completed(client, futures, worker_timeout, lost_hint):
            k = index[future.key]
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 - re-raised as one message
                raise _task_failure(exc, describe(k), client, lost_hint) from exc
            store(k, result)
            future.release()
    finally:
        if client.status == "running":
            client.cancel([future for future in futures if not future.done()])


def run_tasks(function: Callable[..., Result], tasks: Sequence[Task],
              store: Callable[[int, Result], None], *, describe: Callable[[Task], str],
              in_process: bool, scheduler: str | None = None, workers: int | None = None,
              client: Client | None = None, shared: tuple[Any, ...] = (),
              key: Callable[[Task], str] | None = None, lost_hint: str = "",
              progress: str = "",
              done: int = 0, show_progress: bool = False,
              connect_timeout: float = CONNECT_TIMEOUT,
              worker_timeout: float = WORKER_TIMEOUT) -> None:
    """Run ``function(task, *shared)`` for every task, calling ``store(k, result)`` as
    each completes (``k`` its position in ``tasks``).

    Parameters
    ----------
    function : callable
        What one task runs (a module-level function, for Dask to pickle).
    tasks : sequence
    store : callable
        ``store(k, result)``; called in this process, in completion order.
    describe : callable
        ``describe(task)``: the task in words, for the message of its failure.
    in_process : bool
        Run every task here, one after the other, without Dask.
    scheduler, workers, client
        On Dask: ``client``'s cluster; else the cluster whose scheduler is at
        ``scheduler`` (its address already checked); else a new LocalCluster of
        ``workers`` processes (see :func:`dask_client`).
    shared : tuple
        Arguments that every task takes after its own, sent to every worker once.
    key : callable, optional
        ``key(task)``: the task's Dask key (default: Dask's hash of the call).
    lost_hint : str
        How the message of a scheduler, or all the workers, lost ends (what is
        left of the study's work).
    progress, done, show_progress
        The progress bar on stderr: its title, the tasks done before (of
        ``done + len(tasks)``), whether it shows.
    connect_timeout, worker_timeout
        Seconds, already checked (:func:`check_seconds`).

    A task that raises is not resubmitted: on the same inputs it raises again (a
    task whose worker dies is rescheduled by Dask, up to
    ``distributed.scheduler.allowed-failures`` times). Its failure is one error
    naming it (:func:`task_error`, :func:`drain`). No tasks start no cluster.
    """
    with progress_bar(show_progress, total=done + len(tasks), initial=done, desc=progress,
                      unit="task") as bar:
        compiling = not bar.disable and bool(tasks) and not kernels_cached()
        if compiling:
            bar.set_postfix_str(COMPILING, refresh=True)       # decision 57

        def completed(k: int, result: Result) -> None:
            nonlocal compiling
            store(k, result)
            if compiling:
                bar.set_postfix_str("", refresh=False)
                compiling = False
            bar.update(1)

        if not tasks:
            return
        if in_process:
            for k, task in enumerate(tasks):
                try:
                    result = function(task, *shared)
                except Exception as exc:  # noqa: BLE001 - re-raised naming the task
                    raise task_error(exc, describe(task)) from exc
                completed(k, result)
            return
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(dask_client(
                    scheduler, workers, connect_timeout=connect_timeout,
                    worker_timeout=worker_timeout))
            else:
                wait_for_a_worker(client, worker_timeout)
            # each value in a list of its own: scatter splits a dict or a list it is
            # given into one piece per item, and the task would get futures
            scattered = [client.scatter([value], broadcast=True)[0] for value in shared]
            futures = [client.submit(function, task, *scattered,
                                     key=None if key is None else key(task))
                       for task in tasks]
            drain(client, futures, completed, lambda k: describe(tasks[k]), lost_hint,
                  worker_timeout)
