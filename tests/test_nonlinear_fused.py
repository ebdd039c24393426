"""Tests sparselqg.nonlinear.fused, the fused Monte Carlo, against the step-by-step
engine on the formation of scenarios/unicycle_formation_sensing.toml (the same draws,
the same numbers to round-off), and its chunk loop: the next chunk's normals are drawn
while a chunk plays, and the numbers do not depend on that."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jax")

import sparselqg as sl  # noqa: E402
from sparselqg.nonlinear import (  # noqa: E402
    closed_loop,
    design_about_nominal,
    fused,
    monte_carlo,
    solve_ilq_game,
)
from sparselqg.studies.nonlinear import build_nonlinear_scenario, sensing_setup  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "unicycle_formation_sensing.toml"

#: How far the engines may differ, relative to the largest value of each field: both
#: play the same float64 operations, but XLA fuses the compiled program's (one
#: multiply-add contracted, a dot summed in another order), so every step differs in the
#: last bits, and the closed loop carries that on over its T steps (measured: costs
#: 3e-15, NEES 5e-13 relative).
ENGINE_RTOL = 1e-11


@pytest.fixture(scope="module")
def formation():
    """The scenario file's formation (its game, sensors, noise and prior) over 20 steps
    (60 in the file: the same per step, a third of the compiling), the paper penalty's
    design at λ = 0.1 about its nominal."""
    document = tomllib.loads(SCENARIO.read_text())
    document["nonlinear"]["horizon"] = 20
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # JAX's float64 notice
        scenario = build_nonlinear_scenario(document["nonlinear"])
    setup = sensing_setup(document["sensing"], scenario)
    result = solve_ilq_game(setup.game, scenario.x0, **document["solver"])
    assert result.converged
    return design_about_nominal(
        result, setup.sensing, setup.prior_cov, regularization=sl.ConstantRegularization(0.1),
        game=setup.game)


def test_the_fused_engine_is_the_step_by_step_one_on_the_formation(formation):
    """Three robots, seven rows each, gated range-bearings, over two random streams and a
    padded last chunk: every kept trajectory, the costs, NEES and error moments."""
    keep = ("x", "x_hat", "u")
    ours = monte_carlo(formation, 1100, seed=4, keep=keep)
    theirs = monte_carlo(formation, 1100, seed=4, keep=keep, engine="numpy")
    assert formation.design.overall_usage() < 0.5                   # sensors are skipped
    for field in ("cost", "x", "x_hat", "u", "nees", "error_mean", "error_cov"):
        a, b = getattr(ours, field), getattr(theirs, field)
        np.testing.assert_allclose(a, b, rtol=ENGINE_RTOL, atol=ENGINE_RTOL * np.abs(b).max(),
                                   err_msg=field)


def test_the_next_chunks_normals_are_drawn_while_a_chunk_plays(formation, monkeypatch):
    """A chunk's program is called, the next chunk's normals drawn, and only then the
    chunk's answer read (JAX runs the program meanwhile) and the next chunk played: one
    chunk in flight on the one device; the numbers do not depend on it (those of one
    chunk of every rollout)."""
    events = []
    draw, make = fused.draw_chunk, closed_loop.fused_program

    class Read:
        """An answer's array that says when it is read."""

        def __init__(self, value, chunk):
            self.value, self.chunk = value, chunk

        def __array__(self, dtype=None, copy=None):
            events.append(("read", self.chunk))
            return np.asarray(self.value, dtype=dtype)

    def drawing(streams, block_rows, play):
        events.append(("draw", len(events)))
        return draw(streams, block_rows, play)

    def recording(play, keep):
        program = make(play, keep)

        def played(*args):
            chunk = sum(kind == "play" for kind, _ in events)
            events.append(("play", chunk))
            cost, sums, squares, nees, kept = program(*args)
            return (Read(cost, chunk), sums, squares, nees, kept)
        return played

    monkeypatch.setattr(fused, "draw_chunk", drawing)
    monkeypatch.setattr(closed_loop, "fused_program", recording)
    piped = monte_carlo(formation, 2 * 1024 + 1, seed=7)      # the last chunk padded
    kinds = [kind for kind, _ in events]
    assert kinds == ["draw", "play", "draw", "read", "play", "draw", "read", "play", "read"]
    monkeypatch.undo()
    whole = monte_carlo(formation, 2 * 1024 + 1, seed=7, chunk=4096)
    np.testing.assert_allclose(piped.cost, whole.cost, rtol=1e-13)


DEVICES_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import numpy as np
import jax
import sparselqg as sl
from sparselqg.nonlinear import closed_loop, design_about_nominal, monte_carlo, solve_ilq_game
from test_nonlinear_closed_loop import linear_problem

assert len(jax.local_devices()) == 2
_, game, _, sensing, x0 = linear_problem()
nl = design_about_nominal(solve_ilq_game(game, x0, trust_region=1e9), sensing,
                          0.4 * np.eye(4) + 0.05, regularization=sl.ConstantRegularization(0.5),
                          game=game)
played, make = [], closed_loop.fused_program

def recording(play, keep):
    program = make(play, keep)
    def on_device(x0, noise, valid):
        played.append(next(iter(x0.devices())).id)
        return program(x0, noise, valid)
    return on_device

closed_loop.fused_program = recording
spread = monte_carlo(nl, 3 * 1024, seed=2, keep=("x",))
closed_loop.fused_program = make
assert played == [0, 1, 0], played
np.testing.assert_allclose(spread.x, monte_carlo(nl, 3 * 1024, seed=2, keep=("x",),
                                                 engine="numpy").x, rtol=0, atol={atol})
print("ok")
"""


def test_the_chunks_go_round_jaxs_devices():
    """With two CPU devices (JAX_NUM_CPU_DEVICES=2, set before JAX starts: another
    process) the chunks play on one and the other in turn, one in flight on each, and
    the numbers are those of the step-by-step engine."""
    import os
    import subprocess
    import sys

    tests = str(Path(__file__).resolve().parent)
    script = DEVICES_SCRIPT.format(tests=tests, atol=1e-10)
    env = dict(os.environ, JAX_NUM_CPU_DEVICES="2", JAX_ENABLE_X64="1")
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-3000:]
