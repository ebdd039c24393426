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


# ------------------------------------------------ files trusted no further than checked


def test_a_bomb_is_refused_in_one_line_under_a_memory_limit(tmp_path):
    """A 6 MB archive with a streamed 6 GiB member of zeros (as design.K.0, or as an
    array no field declares), and a member declaring shape (4000000000,): ``show``
    under a 1 GiB address-space limit refuses each in one line, exit 2, where it
    ran out of memory before (exit 1), and shows a sound file under the same limit."""
    import os
    import resource
    import subprocess
    import sys

    import error_cases  # noqa: F401  (registers the catalogue the module extends)
    import error_cases_round3_saved as crafted

    def limited():
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    for make in (None, crafted.bomb_gain, crafted.bomb_extra, crafted.huge_shape):
        folder = tmp_path / (make.__name__ if make else "sound")
        folder.mkdir()
        (make or crafted.saved_design)(folder)
        proc = subprocess.run([sys.executable, "-m", "sparselqg", "show", crafted.SAVED],
                              cwd=folder, capture_output=True, text=True, env=env,
                              preexec_fn=limited, timeout=300)
        if make is None:
            assert proc.returncode == 0, proc.stderr
            continue
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("sparselqg: error: ")


def test_loading_allocates_about_what_the_arrays_take(problem, tmp_path):
    """The arrays are read once, into arrays of their checked shapes: the peak of
    traced memory while loading stays within three times their bytes."""
    import tracemalloc

    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", design=design, strategy=strategy, game=sc.game,
                      observations=sc.observations)
    with np.load(path) as archive:
        total = sum(archive[name].nbytes for name in archive.files)
    tracemalloc.start()
    try:
        saved.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= 3 * total, (peak, total)


def test_the_sensor_names_are_saved_and_read_back(problem, tmp_path):
    sc, strategy, design = problem
    path = saved.save(tmp_path / "d.npz", design=design, game=sc.game,
                      observations=sc.observations)
    contents, names = saved.inspect(path)
    assert names == sc.observations.names and set(contents) == {"design"}
    assert saved.inspect(saved.save(tmp_path / "bare.npz", design=design))[1] is None


def test_a_loaded_design_is_tied_to_what_it_was_made_from(problem, tmp_path):
    """The fingerprints travel with the file: the loaded design simulates with its own
    game, strategy, observations and prior, and is refused with another prior."""
    sc, strategy, design = problem
    assert set(design.made_for) == {"game", "process_noise", "strategy", "observations",
                                    "prior"}
    back = saved.load_design(saved.save(tmp_path / "d.npz", design=design))
    assert back.made_for == design.made_for
    sl.expected_cost(sc.game, strategy, sc.observations, back, sc.x0_mean, sc.prior_cov)
    with pytest.raises(SparseLQGError, match="prior covariance given differs"):
        sl.expected_cost(sc.game, strategy, sc.observations, back, sc.x0_mean,
                         2.0 * sc.prior_cov)


def test_a_whitened_design_is_tied_to_the_users_observations(problem):
    sc, strategy, _ = problem
    design = sl.design_estimator(sc.game, strategy, sc.observations, sc.prior_cov,
                                 sl.ConstantRegularization(5.0), penalty="whitened")
    assert design.made_for["observations"] == sc.observations.fingerprint
    sl.expected_cost(sc.game, strategy, sc.observations, design, sc.x0_mean, sc.prior_cov)


def test_a_design_saved_with_objects_it_was_not_made_for_is_refused(problem, tmp_path):
    sc, strategy, design = problem
    other, other_strategy = formation_problem(12, dt=0.04)
    with pytest.raises(SparseLQGError, match=r"game given differs .* \(its dynamics or costs\)"):
        saved.save(tmp_path / "d.npz", design=design, game=other.game)
    with pytest.raises(SparseLQGError, match="strategy given differs"):
        saved.save(tmp_path / "d.npz", design=design, strategy=other_strategy)
    assert not (tmp_path / "d.npz").exists()


def _paths(obj, prefix=()):
    """Every key path into a JSON document."""
    if prefix:
        yield prefix
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) \
        else ()
    for key, value in items:
        yield from _paths(value, (*prefix, key))


def test_random_rewrites_with_a_valid_checksum_are_refused_or_run(tmp_path):
    """200 files, each the catalogue's with one header value replaced or removed, or
    one array of another dtype or shape, removed or added, its checksum recomputed:
    each is refused with a SparseLQGError, or loads into a design whose agent runs
    and that ``show`` prints (a KeyError, TypeError or IndexError was the rule)."""
    import copy
    import random

    import error_cases  # noqa: F401  (registers the catalogue the module extends)
    import error_cases_round3_saved as crafted
    from sparselqg.studies.show import saved_summary

    header, arrays = crafted.header_and_arrays(crafted.saved_design(tmp_path))
    keys = list(_paths(header))
    values = [None, True, 0, -1, 2**70, 1.5, float("nan"), "x", [], [1], [[1]], {}, [[-1, 2]],
              {"kind": "array"}, "none"]
    dtypes = [np.float32, np.int64, np.complex128, bool]
    rng = random.Random(0)
    for trial in range(200):
        h, a = copy.deepcopy(header), dict(arrays)
        if trial % 2:
            *parents, last = rng.choice(keys)
            node = h
            for key in parents:
                node = node[key]
            if isinstance(node, dict) and rng.random() < 0.3:
                del node[last]
            else:
                node[last] = rng.choice(values)
        else:
            name = rng.choice(sorted(a))
            change = rng.randrange(4)
            if change == 0:
                a[name] = a[name].astype(rng.choice(dtypes))
            elif change == 1:
                a[name] = a[name].reshape(-1)[:-1] if a[name].size > 1 else a[name][None]
            elif change == 2:
                del a[name]
            else:
                a["extra"] = np.zeros(3)
        try:
            h["checksum"] = saved.schema.checksum(h, a)
        except (TypeError, ValueError):              # not JSON: no file to write
            continue
        path = tmp_path / f"f{trial}.npz"
        np.savez_compressed(path, header=np.frombuffer(json.dumps(h).encode(), dtype=np.uint8),
                            **a)
        try:
            saved.load(path)
        except SparseLQGError:
            continue
        saved_summary(path)
        agent = sl.AgentEstimator.from_file(path, 0, [0.0, 0.0])
        for t in range(agent.horizon + 1):
            agent.step(t, np.zeros(agent.measurement_size(t)))
