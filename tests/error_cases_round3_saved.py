"""Saved files trusted no further than they are checked, objects that do not belong
together, the online estimator's arguments (issue 28, items 2, 3, 4, 8 and parts of
10 and 14). The format is that of ``error_cases.py``.

The files are crafted as an attacker would: the header rewritten and its
checksum recomputed (the checksum is no signature), members replaced by zip
bombs, a named pipe in place of the file. The bombs cost little to build: a
deflate stream of zeros made of one compressed block repeated
(:func:`zero_stream`), written into the archive by hand (:func:`write_zip`).
"""

from __future__ import annotations

import io
import json
import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

import sparselqg as sl
from error_cases import Case, CliCase, design, game, obs, strategy
from sparselqg import saved
from sparselqg.errors import DimensionError, NotFiniteError, SparseLQGError

SAVED = "d.npz"
#: The bomb's size once decompressed: 6 GiB, from about 6 MB on disk.
BOMB_BYTES = 6 << 30


def saved_design(folder: Path) -> Path:
    """The catalogue's design, with its strategy, game and observations, in ``folder``."""
    return design().save(folder / SAVED, strategy=strategy(), game=game(), observations=obs())


def header_and_arrays(path: Path) -> tuple[dict, dict]:
    """A saved file's header (without its checksum) and arrays."""
    with np.load(path, allow_pickle=False) as archive:
        header = json.loads(archive["header"].tobytes().decode())
        arrays = {name: archive[name] for name in archive.files if name != "header"}
    header.pop("checksum")
    return header, arrays


def rewritten(change):
    """A setup that saves the catalogue's design and rewrites it with ``change(header,
    arrays)`` applied and the checksum recomputed: a file that passes the checksum."""
    def setup(folder: Path) -> None:
        path = saved_design(folder)
        header, arrays = header_and_arrays(path)
        change(header, arrays)
        header["checksum"] = saved.schema.checksum(header, arrays)
        np.savez_compressed(path, header=np.frombuffer(json.dumps(header).encode(),
                                                       dtype=np.uint8), **arrays)
    return setup


def npy_header(shape: tuple, dtype=np.float64) -> bytes:
    """The bytes numpy writes before an array of ``shape`` (format 1.0)."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {
        "descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
        "shape": shape})
    return buffer.getvalue()


def zero_stream(n_bytes: int, block: int = 1 << 24) -> bytes:
    """A raw deflate stream of ``n_bytes`` zeros (a multiple of ``block``): one fully
    flushed compressed block (no reference across it), repeated. Its CRC is left 0:
    a reader that got as far as checking it would have decompressed it all."""
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    piece = compressor.compress(bytes(block)) + compressor.flush(zlib.Z_FULL_FLUSH)
    return piece * (n_bytes // block) + compressor.flush(zlib.Z_FINISH)


def deflated(data: bytes) -> tuple[bytes, int, int]:
    compressor = zlib.compressobj(6, zlib.DEFLATED, -15)
    return compressor.compress(data) + compressor.flush(), zlib.crc32(data), len(data)


def write_zip(path: Path, members: list[tuple[str, bytes, int, int]]) -> None:
    """A zip archive of ``(name, raw deflate data, crc, uncompressed size)`` members,
    each with zip64 sizes (what a streamed member of more than 4 GiB needs)."""
    out, central = bytearray(), bytearray()
    for name, data, crc, size in members:
        encoded = name.encode()
        extra = struct.pack("<HHQQ", 1, 16, size, len(data))
        offset = len(out)
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 45, 0, 8, 0, 0x21, crc, 0xFFFFFFFF,
                           0xFFFFFFFF, len(encoded), len(extra)) + encoded + extra + data
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 45, 45, 0, 8, 0, 0x21, crc,
                               0xFFFFFFFF, 0xFFFFFFFF, len(encoded), len(extra), 0, 0, 0, 0,
                               offset) + encoded + extra
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central),
                      len(out), 0)
    path.write_bytes(bytes(out + central + end))


def with_member(folder: Path, name: str, member: tuple[bytes, int, int]) -> None:
    """The catalogue's saved design with member ``name`` replaced (or added)."""
    path = saved_design(folder)
    with zipfile.ZipFile(path) as archive:
        members = {item.filename: deflated(archive.read(item)) for item in archive.infolist()}
    members[name] = member
    write_zip(path, [(n, *m) for n, m in members.items()])


def bomb_gain(folder: Path) -> None:
    """design.K.0 replaced by a streamed 6 GiB member of zeros, its shape (4, 2, 6 GiB/64)."""
    shape = (4, 2, BOMB_BYTES // 64)
    head = npy_header(shape)
    zeros = zero_stream(BOMB_BYTES)
    # the .npy header, then the zeros: two deflate streams cannot be joined, so the
    # header goes in a fully flushed block of its own before the zeros' blocks
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = compressor.compress(head) + compressor.flush(zlib.Z_FULL_FLUSH)
    with_member(folder, "design.K.0.npy", (first + zeros, 0, len(head) + BOMB_BYTES))


def bomb_extra(folder: Path) -> None:
    """A 6 GiB member of zeros that the header does not declare."""
    with_member(folder, "bomb.npy", (zero_stream(BOMB_BYTES), 0, BOMB_BYTES))


def huge_shape(folder: Path) -> None:
    """design.trace_prior's .npy header declares shape (4000000000,), its data absent."""
    with_member(folder, "design.trace_prior.npy", deflated(npy_header((4_000_000_000,))))


def nested_header(folder: Path) -> None:
    """A header of 200,000 nested brackets."""
    data = b"[" * 200_000 + b"]" * 200_000
    with_member(folder, "header.npy", deflated(npy_header((len(data),), np.uint8) + data))


def fifo(folder: Path) -> None:
    os.mkfifo(folder / SAVED)


def folder_named(folder: Path) -> None:
    (folder / SAVED).mkdir()


def _set(path: str, value):
    """A change that sets the header's key at ``path`` (dots) to ``value``."""
    *parents, last = path.split(".")

    def change(header, arrays):
        for key in parents:
            header = header[key]
        header[last] = value
    return change


def _groups(groups):
    """A change of the sensor groups (and their names, one per sensor)."""
    def change(header, arrays):
        header["model"]["groups"] = groups
        header["model"]["names"] = [[f"s{k}" for k in range(len(g))] for g in groups]
    return change


def _delete(path: str):
    *parents, last = path.split(".")

    def change(header, arrays):
        for key in parents:
            header = header[key]
        del header[last]
    return change


def _array(name: str, make):
    def change(header, arrays):
        arrays[name] = make(arrays[name])
    return change


def _nan_at_end(K: np.ndarray) -> np.ndarray:
    K = K.copy()
    K[-1, -1, -1] = np.nan
    return K


#: (id, what is wrong, the change, the error, the message after "d.npz: ")
CRAFTED = [
    ("no-contents", "the header's contents removed", _delete("contents"), SparseLQGError,
     "header field contents is missing"),
    ("no-kind", "the kind of design.K removed", _delete("contents.design.fields.K.kind"),
     SparseLQGError, "header field contents.design.fields.K.kind is missing"),
    ("list-for-mapping", "a list where the model's mapping belongs", _set("model", [1, 2]),
     SparseLQGError, "header field model must be a mapping, got list"),
    ("vector-r_th", "r_th a vector of two numbers",
     _array("design.r_th", lambda r: np.array([0.5, 0.5])), DimensionError,
     "design.r_th has shape (2,), expected 0 dimensions (a scalar)"),
    ("string-control_dims", "control_dims the string '11'",
     _set("model.control_dims", "11"), SparseLQGError,
     "header field model.control_dims must be a non-empty list of non-negative integers, "
     "got '11'"),
    ("groups-used", "agent 0's groups [2]: one sensor, where used has two",
     _groups([[2], [1, 1]]), DimensionError,
     "design.used.0's shape (4, 2) gives P[0] = 2, but model.groups[0] gives 1"),
    ("K-columns", "agent 0's gain with one column, where its sensors have two rows",
     _array("design.K.0", lambda K: np.ascontiguousarray(K[:, :, :1])), DimensionError,
     "design.K.0's shape (4, 2, 1) gives p[0] = 1, but model.groups[0] gives 2"),
    ("nan-gain", "a NaN in agent 0's gain", _array("design.K.0", _nan_at_end), NotFiniteError,
     "design.K[0] (agent 0) is not finite at index (3, 1, 1) (nan)"),
    ("complex-gain", "agent 0's gain complex", _array("design.K.0", lambda K: K + 0j),
     SparseLQGError, "design.K.0 has dtype complex128, expected real float64"),
    ("2d-A", "model.A one 2 x 2 matrix, not one per step", _array("model.A", lambda A: A[0]),
     DimensionError, "model.A has shape (2, 2), expected 3 dimensions (T, n, n)"),
    ("string-handed_back", "handed_back a string",
     _set("contents.design.fields.handed_back.value", "0"), SparseLQGError,
     "header field contents.design.fields.handed_back.value must be int, got '0'"),
]

#: (id, what is wrong, setup, the message after "d.npz")
BOMBS = [
    ("bomb-gain", "design.K.0 a streamed 6 GiB member of zeros (6 MB on disk)", bomb_gain,
     f": design.K.0's shape (4, 2, {BOMB_BYTES // 64}) gives p[0] = {BOMB_BYTES // 64}, but "
     "model.groups[0] gives 2"),
    ("bomb-extra", "an extra streamed 6 GiB member of zeros", bomb_extra,
     ": the archive holds an array 'bomb' that its header does not declare"),
    ("huge-shape", "a member declaring shape (4000000000,)", huge_shape,
     ": design.trace_prior has shape (4000000000,), expected 2 dimensions (N, T+1)"),
    ("nested-header", "a header of 200,000 nested brackets", nested_header,
     ": its header nests too deeply to be a sparselqg header"),
    ("fifo", "a named pipe (FIFO) in place of the file", fifo,
     " is a named pipe (FIFO), not a saved sparselqg file (.npz): only regular files are read"),
    ("folder", "a folder in place of the file", folder_named,
     " is a folder, not a saved sparselqg file (.npz)"),
]


def _loading(setup):
    def call(folder: Path):
        setup(folder)
        return sl.load_design(folder / SAVED)
    return call


def _agent(**kw):
    args = dict(design=design(), strategy=strategy(), game=game(), observations=obs(), agent=0,
                x0_mean=np.zeros(2))
    args.update(kw)
    return sl.AgentEstimator(**args)


def _stepped(then):
    """An agent of the catalogue's game, then ``then(agent)``."""
    return lambda tmp: then(_agent())


def _sensors_given(sensors):
    def call(agent):
        scheduled = agent.sensors(0)
        y = np.zeros(agent.measurement_size(0))
        assert list(scheduled) == [0, 1]          # both sensors at t=0 at λ = 1
        return agent.step(0, y, sensors=sensors)
    return call


NOISIER = dict(V=[2.0 * np.eye(2)] * 2)
OTHER_HORIZON = 4

CASES = [
    *[Case(f"saved-{id_}", "sl.load_design", what, _loading(rewritten(change)), error,
           f"{{tmp}}/{SAVED}: {message}") for id_, what, change, error, message in CRAFTED],
    *[Case(f"saved-{id_}", "sl.load_design", what, _loading(setup),
           DimensionError if id_ in ("bomb-gain", "huge-shape") else SparseLQGError,
           f"{{tmp}}/{SAVED}{message}") for id_, what, setup, message in BOMBS],
    Case("save-strategy-is-design", "sl.saved.save", "a design given as the strategy",
         lambda tmp: saved.save(tmp / "s.npz", strategy=design()), SparseLQGError,
         "save: strategy must be a NashStrategy, got EstimatorDesign"),
    Case("save-empty-path", "EstimatorDesign.save", "the path \"\"",
         lambda tmp: design().save(""), SparseLQGError,
         "save: the path is empty: name the .npz file to write"),
    Case("save-folder", "EstimatorDesign.save", "a folder as the path",
         lambda tmp: design().save(tmp), SparseLQGError,
         "save: {tmp} is a folder: name the .npz file to write in it"),
    Case("save-other-observations", "EstimatorDesign.save",
         "observations with other noise than the design's",
         lambda tmp: design().save(tmp / "s.npz", observations=obs(**NOISIER)), SparseLQGError,
         "save: the observations given differ from those the design was made for (their C, "
         "V or sensor groups): design again with these, or use the design with its own "
         "observations"),
    Case("agent-other-horizon", "sl.AgentEstimator",
         "the design for T = 3 with the strategy of the same game over T = 4",
         lambda tmp: _agent(strategy=sl.solve_feedback_nash(game(horizon=OTHER_HORIZON))),
         SparseLQGError,
         "AgentEstimator: the strategy given differs from the one the design was made for "
         "(its Γ or α): design again with these, or use the design with its own strategy"),
    Case("simulate-other-noise", "sl.simulate", "observations with other noise than the design's",
         lambda tmp: sl.simulate(game(), strategy(), obs(**NOISIER), design(), np.zeros(2),
                                 np.eye(2), n_rollouts=2, seed=0), SparseLQGError,
         "simulate: the observations given differ from those the design was made for (their "
         "C, V or sensor groups): design again with these, or use the design with its own "
         "observations"),
    Case("expected-cost-other-W", "sl.expected_cost",
         "a game with other process noise W than the design's",
         lambda tmp: sl.expected_cost(game(W=0.2 * np.eye(2)), strategy(), obs(), design(),
                                      np.zeros(2), np.eye(2)), SparseLQGError,
         "expected_cost: the game given differs from the one the design was made for (its "
         "process noise W): design again with these, or use the design with its own game"),
    Case("simulate-other-prior", "sl.simulate", "another prior covariance than the design's",
         lambda tmp: sl.simulate(game(), strategy(), obs(), design(), np.zeros(2),
                                 2.0 * np.eye(2), n_rollouts=2, seed=0), SparseLQGError,
         "simulate: the prior covariance given differs from the one the design was made for "
         "(its numbers): design again with these, or use the design with its own prior "
         "covariance"),
    Case("agent-bool", "sl.AgentEstimator", "agent=True",
         lambda tmp: _agent(agent=True), SparseLQGError,
         "agent must be an integer, one of 0..1, got True"),
    Case("agent-step-float", "AgentEstimator.step", "t = 0.0",
         _stepped(lambda agent: agent.step(0.0, np.zeros(2))), SparseLQGError,
         "agent 0: the step t must be an integer, one of 0..3, got 0.0"),
    Case("agent-step-bool", "AgentEstimator.step", "t = False",
         _stepped(lambda agent: agent.step(False, np.zeros(2))), SparseLQGError,
         "agent 0: the step t must be an integer, one of 0..3, got False"),
    Case("agent-sensors-beyond", "AgentEstimator.sensors", "t = 99, beyond T = 3",
         _stepped(lambda agent: agent.sensors(99)), SparseLQGError,
         "agent 0: step t=99 is not one of the steps 0..3 (horizon T = 3)"),
    Case("agent-sensors-negative", "AgentEstimator.sensors", "t = -1 (not step T)",
         _stepped(lambda agent: agent.sensors(-1)), SparseLQGError,
         "agent 0: step t=-1 is not one of the steps 0..3 (horizon T = 3)"),
    Case("agent-size-negative", "AgentEstimator.measurement_size", "t = -1",
         _stepped(lambda agent: agent.measurement_size(-1)), SparseLQGError,
         "agent 0: step t=-1 is not one of the steps 0..3 (horizon T = 3)"),
    Case("agent-sensor-string", "AgentEstimator.step", "sensors=['a']",
         _stepped(_sensors_given(["a"])), SparseLQGError,
         "agent 0 at t=0: sensors must be integers (indices into the agent's 2 sensors), "
         "got 'a'"),
    Case("agent-sensor-bool", "AgentEstimator.step", "sensors=[True, False]",
         _stepped(_sensors_given([True, False])), SparseLQGError,
         "agent 0 at t=0: sensors must be integers (indices into the agent's 2 sensors), "
         "got True"),
    Case("agent-sensor-range", "AgentEstimator.step", "sensors=[0, 5]: no sensor 5",
         _stepped(_sensors_given([0, 5])), SparseLQGError,
         "agent 0 at t=0: sensor 5 is not one of the agent's sensors 0..1"),
    Case("agent-sensor-twice", "AgentEstimator.step", "sensors=[0, 0]",
         _stepped(_sensors_given([0, 0])), SparseLQGError,
         "agent 0 at t=0: sensor 0 is given twice (scheduled: [0, 1])"),
]

CLI_CASES = [
    *[CliCase(f"cli-show-{id_}", f"show a saved design with {what}", ("show", SAVED),
              f"sparselqg: error: {SAVED}: {message}", setup=rewritten(change))
      for id_, what, change, error, message in CRAFTED],
    *[CliCase(f"cli-show-{id_}", f"show {what}", ("show", SAVED),
              f"sparselqg: error: {SAVED}{message}", setup=setup)
      for id_, what, setup, message in BOMBS],
]
