"""Signals on the command line.

SIGTERM and SIGHUP stop a command as Ctrl-C does: an exception in the main
thread, so that every ``with`` block cleans up (staging folders, locks, a Dask
cluster) and the command exits with one line. A terminal's Ctrl-C reaches the
whole process group, the worker processes of a local Dask cluster included
(and so does the SIGHUP of a closed terminal); they are started with both
blocked, so that this process alone handles them and closes the workers,
instead of each printing its traceback.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from multiprocessing import resource_tracker
from types import FrameType
from typing import Any, TypeAlias

__all__ = ["Interrupted", "answer_given", "exit_status", "stop_on_signals",
           "interrupts_left_to_this_process", "raise_a_swallowed_signal", "signals_deferred"]

#: The signals that stop a command: Ctrl-C, ``kill``, a closed terminal; those of
#: them that the platform has (Windows has no SIGHUP).
STOPPING = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                 if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A command stopped by SIGTERM or SIGHUP (Ctrl-C stays a plain KeyboardInterrupt)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: The signals whose exception was raised during this command, latest last.
_RAISED: list[int] = []

#: A signal's handler, as ``signal.signal`` takes it.
Handler: TypeAlias = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None

#: Whether the command's answer (its last line) is given: set by answer_given, for
#: the block of stop_on_signals.
_ANSWERED: list[bool] = []


#: The signals held back by the open :func:`signals_deferred` blocks (first
#: first), and how many such blocks are open.
_DEFERRED: list[int] = []
_DEFERRING = [0]


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    if _DEFERRING[0]:
        _DEFERRED.append(signum)
        return
    _RAISED.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """A stopping signal during the block takes effect at its end (the first such
    signal, raised as its exception): the block is never cut short. For what
    must not be left half done, a local Dask cluster's start or close: Dask
    would report a half-started cluster at exit, in tracebacks. Where
    :func:`stop_on_signals` is not in force (a library call), nothing changes."""
    _DEFERRING[0] += 1
    try:
        yield
    finally:
        _DEFERRING[0] -= 1
        if not _DEFERRING[0] and _DEFERRED:
            signum = _DEFERRED[0]
            _DEFERRED.clear()
            if signal.getsignal(signum) is _raise_interrupted:     # not answered since
                _raise_interrupted(signum, None)


def raise_a_swallowed_signal() -> None:
    """Raise again a stopping signal whose exception did not reach the command:
    Python prints one raised in a ctypes callback (numba compiling) or a
    ``__del__`` method and goes on. Called before results replace earlier ones,
    and when the command ends, so such a signal still stops it."""
    if _RAISED:
        signum = _RAISED[-1]
        raise KeyboardInterrupt if signum == signal.SIGINT else Interrupted(signum)


def exit_status(exc: KeyboardInterrupt) -> int:
    """128 + the signal's number, as a shell reports a command the signal ended."""
    return 128 + getattr(exc, "signum", signal.SIGINT)


def _quiet_about_signals(unraisable: sys.UnraisableHookArgs) -> None:
    """``sys.unraisablehook`` without the traceback of a stopping signal's exception,
    which :func:`raise_a_swallowed_signal` raises again."""
    if not isinstance(unraisable.exc_value, KeyboardInterrupt):
        sys.__unraisablehook__(unraisable)


@contextlib.contextmanager
def stop_on_signals(*, answered_then: Handler = None) -> Iterator[None]:
    """For the block, Ctrl-C raises KeyboardInterrupt and SIGTERM and SIGHUP raise
    :class:`Interrupted`; a signal that was ignored when the command started (as
    ``nohup`` ignores SIGHUP) stays ignored. Once :func:`answer_given`, they are
    ignored. After the block the earlier handlers come back, or, where the answer
    was given, ``answered_then`` if given (``signal.SIG_IGN`` for the command
    itself, whose process ends with its answer: a late signal must not add a
    second line or change the exit status). Outside the main thread, nothing
    changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in STOPPING}
    for signum, handler in previous.items():
        if handler is not signal.SIG_IGN:
            signal.signal(signum, _raise_interrupted)
    _RAISED.clear()
    _ANSWERED.clear()
    unraisable_hook, sys.unraisablehook = sys.unraisablehook, _quiet_about_signals
    try:
        yield
    finally:
        sys.unraisablehook = unraisable_hook
        _RAISED.clear()
        after = answered_then if _ANSWERED and answered_then is not None else None
        _ANSWERED.clear()
        for signum, handler in previous.items():
            if after is not None and handler is not signal.SIG_IGN:
                signal.signal(signum, after)
            elif handler is not None:
                signal.signal(signum, handler)


def answer_given() -> None:
    """The command's answer (its last line: the results written, an error, the
    interruption) is decided and about to be said: from now on, in the block of
    :func:`stop_on_signals`, a stopping signal changes nothing, and one whose
    exception was swallowed earlier is not raised again. Outside the main thread,
    or outside such a block, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in STOPPING:
        if signal.getsignal(signum) is _raise_interrupted:
            signal.signal(signum, signal.SIG_IGN)
            _ANSWERED[:] = [True]
    _RAISED.clear()


@contextlib.contextmanager
def interrupts_left_to_this_process() -> Iterator[None]:
    """SIGINT and SIGHUP blocked in this thread for the block, and so in the threads
    started meanwhile (a local Dask cluster's event loop) and in the processes
    they start (its workers, multiprocessing's resource tracker), which keep them
    blocked: Ctrl-C or a closed terminal, which reach the whole process group,
    then stop this process alone, which closes them. A signal during the block
    takes effect at its end."""
    if (threading.current_thread() is not threading.main_thread()
            or not hasattr(signal, "pthread_sigmask")):      # no signal masks (Windows)
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
    try:
        # the resource tracker blocks SIGINT and SIGTERM itself, but starting it
        # unblocks them in the thread that starts it: started now, it is not
        # started from inside the block
        resource_tracker.ensure_running()
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
