"""What ``python -m sparselqg`` does before the package loads: install the
command's signal handlers, so that a Ctrl-C while numpy and scipy load ends the
command in one line (as the console script does, in ``_sparselqg_entry``)."""

import sys


def started_as_the_command() -> bool:
    """Whether this import is ``python -m sparselqg`` locating its ``__main__``
    (Python sets ``sys.argv[0]`` to ``"-m"`` meanwhile)."""
    argv = getattr(sys, "orig_argv", [])
    return sys.argv[:1] == ["-m"] and any(
        a == "-m" and b == "sparselqg" for a, b in zip(argv, argv[1:], strict=False))


if started_as_the_command():
    import _sparselqg_entry

    _sparselqg_entry.install_handlers()
