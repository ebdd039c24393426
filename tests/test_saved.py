"""Tests sparselqg.saved: designs and strategies in files, exact round trips, and
every damaged or foreign file refused."""

from __future__ import annotations

import dataclasses
import json
import zipfile

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation_problem
from sparselqg import saved
from sparselqg.errors import DimensionError, SparseLQGError


@pytest.fixture(scope="module")
def problem():
    sc, strategy = formation_problem(12)
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0),
                                 store=("K", "K_star", "Sigma_prior", "Sigma_post"),
                                 store_stacked=True)
    return sc, strategy, design


def same(a, b) -> bool:
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


def test_a_design_and_its_strategy_round_trip_bit_for_bit(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", design=design, strategy=strategy, game=sc.game,
                      observations=sc.observations)
    back = saved.load(path, game=sc.game, observations=sc.observations)
    for field in dataclasses.fields(design):
        assert same(getattr(design, field.name), getattr(back["design"], field.name)), field
    for name in strategy._fields:
        assert same(getattr(strategy, name), getattr(back["strategy"], name)), name
    assert not back["design"].used[0].flags.writeable
    with np.load(path, allow_pickle=False) as archive:          # no pickle anywhere
        assert all(archive[name].dtype != object for name in archive.files)


def test_a_design_without_its_optional_arrays_round_trips(problem, tmp_path):
    sc, strategy, _ = problem
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(50.0), store=("K",))
    back = saved.load_design(saved.save(tmp_path / "d.npz", design=design))
    assert back.Sigma_prior is None and back.Sigma_stacked_post is None
    assert same(design.K, back.K) and same(design.bound, back.bound)


def damaged(tmp_path, data: bytes, name: str):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_a_truncated_file_is_refused(problem, tmp_path):
    sc, strategy, design = problem
    data = saved.save(tmp_path / "d.npz", design=design).read_bytes()
    for cut in (10, len(data) // 2, len(data) - 5):
        with pytest.raises(SparseLQGError, match="truncated or not a sparselqg file"):
            saved.load(damaged(tmp_path, data[:cut], f"cut{cut}.npz"))


def rewrite(path, out, change):
    """A copy of the archive with ``change(name, bytes) -> bytes`` applied to each member."""
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.infolist():
            target.writestr(item.filename, change(item.filename, source.read(item)))
    return out


def test_an_altered_array_fails_the_checksum(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", design=design)

    def flip_a_gain(name, data):
        if name != "design.K.0.npy":
            return data
        data = bytearray(data)
        data[-1] ^= 0x01                                   # the last bit of one gain
        return bytes(data)

    with pytest.raises(SparseLQGError, match="altered or damaged: its checksum"):
        saved.load(rewrite(path, tmp_path / "altered.npz", flip_a_gain))


def test_another_format_version_is_refused(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", strategy=strategy)

    def newer(name, data):
        if name != "header.npy":
            return data
        with np.load(path) as archive:
            header = json.loads(archive["header"].tobytes().decode())
        header["format_version"] = saved.FORMAT_VERSION + 1
        from io import BytesIO
        buffer = BytesIO()
        np.save(buffer, np.frombuffer(json.dumps(header).encode(), dtype=np.uint8))
        return buffer.getvalue()

    with pytest.raises(SparseLQGError, match=rf"format version {saved.FORMAT_VERSION + 1}"):
        saved.load(rewrite(path, tmp_path / "newer.npz", newer))


def test_a_file_for_another_game_is_refused(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", design=design, game=sc.game,
                      observations=sc.observations)
    other_numbers, _ = formation_problem(12, dt=0.04)
    with pytest.raises(SparseLQGError, match="saved for another game"):
        saved.load(path, game=other_numbers.game)
    other_size, _ = formation_problem(14)
    with pytest.raises(DimensionError, match="horizon = 12, this one has 14"):
        saved.load(path, game=other_size.game)


def test_load_design_says_what_a_file_holds(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "s.npz", strategy=strategy)
    with pytest.raises(SparseLQGError, match="holds no design"):
        saved.load_design(path)
    with pytest.raises(SparseLQGError, match="no such file"):
        saved.load(tmp_path / "none.npz")


def test_a_save_is_atomic(problem, tmp_path, monkeypatch):
    """A failure while writing leaves the earlier file whole and no temporary file."""
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", strategy=strategy)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("sparselqg._files.os.replace", broken)
    with pytest.raises(OSError, match="disk full"):
        saved.save(path, design=design)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]
