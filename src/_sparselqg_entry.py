"""The ``sparselqg`` console script.

A module of its own, outside the package, so that the first thing the command
does is to install its signal handlers: importing :mod:`sparselqg` (numpy,
scipy) takes a while, and a Ctrl-C (or SIGTERM, SIGHUP) meanwhile ends the
command with one line and 128 + the signal's number, not an import traceback.
Once the package is loaded, :func:`sparselqg.cli.main` handles signals itself.
"""

import os
import signal


def _stop_at_once(signum, frame):
    # the words of sparselqg.cli.main, which cannot be imported yet
    what = ("interrupted" if signum == signal.SIGINT
            else f"stopped by {signal.Signals(signum).name}")
    os.write(2, f"sparselqg: {what}; earlier results are untouched\n".encode())
    os._exit(128 + signum)


#: The signals that stop the command, those the platform has (Windows: no SIGHUP).
STOPPING = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                 if hasattr(signal, name))


def install_handlers() -> None:
    """Until :func:`sparselqg.cli.main` takes over, a signal ends the command at once."""
    for signum in STOPPING:
        if signal.getsignal(signum) is not signal.SIG_IGN:      # as nohup leaves SIGHUP
            signal.signal(signum, _stop_at_once)


def main() -> int:
    install_handlers()
    from sparselqg.cli import main as run

    # once the answer is given, a late signal changes nothing (nor kills the exit
    # unannounced): cli.main leaves the signals ignored from that moment on, and
    # whatever it returns, so does Python's shutdown, which would give them back
    # their default action
    status = run(command=True)
    for signum in STOPPING:
        signal.signal(signum, signal.SIG_IGN)
    return status
