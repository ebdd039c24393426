"""Saved designs on the command line: ``sparselqg show`` of a damaged file (issue 15).
The format is that of ``error_cases.py``."""

from __future__ import annotations

import zipfile
from pathlib import Path

from error_cases import CliCase, design, game, obs, strategy

SAVED = "d.npz"


def saved_design(folder: Path) -> Path:
    """The catalogue's design, with its strategy, game and observations, in ``folder``."""
    return design().save(folder / SAVED, strategy=strategy(), game=game(), observations=obs())


def truncated(folder: Path) -> None:
    """A saved design cut to its first half (a copy interrupted mid-way)."""
    path = saved_design(folder)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def altered_copy(path: Path, out: Path) -> Path:
    """A copy of a saved file whose first gain has its last bit flipped, the archive
    itself intact (a file changed after it was written)."""
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "design.K.0.npy":
                data = data[:-1] + bytes([data[-1] ^ 0x01])
            target.writestr(item.filename, data)
    return out


def altered(folder: Path) -> None:
    path = saved_design(folder)
    altered_copy(path, folder / "altered.npz").replace(path)


CASES: list = []

CLI_CASES = [
    CliCase("cli-show-truncated", "show a saved design cut to half its size",
            ("show", SAVED),
            f"sparselqg: error: {SAVED} is truncated or not a sparselqg file (BadZipFile: "
            "File is not a zip file)", setup=truncated),
    CliCase("cli-show-altered", "show a saved design with one bit of a gain flipped",
            ("show", SAVED),
            f"sparselqg: error: {SAVED} was altered or damaged: its checksum does not match",
            setup=altered),
]
