"""sparselqg among its neighbours: python-control's and scipy's state-space models
as games, results as pandas tables and plain dicts, a saved design verified by a
program that cannot import sparselqg (docs/file_format.md), and JAX's precision
switched only with a word (issue 32, items 6 and 7)."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import sparselqg as sl
from conftest import formation, random_play
from sparselqg.errors import DimensionError, MissingDependencyError, SparseLQGError

DOCS = Path(__file__).resolve().parents[1] / "docs"


def costs(n=2, m=1):
    """One player's quadratic costs on an (n, m) system."""
    return dict(Q=[np.eye(n)], q=[np.zeros(n)], R=[np.eye(m)], r=[np.zeros(m)],
                state_dims=[n], control_dims=[m])


# --------------------------------------------------------------------- state-space models

def test_a_python_control_model_becomes_the_game_of_its_dynamics():
    control = pytest.importorskip("control")
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    model = control.ss(A, B, [[1.0, 0.0]], 0.0, dt=0.1)
    game = sl.LQGame.from_statespace(model, **costs(), horizon=30, W=0.01 * np.eye(2))
    direct = sl.LQGame(A, B, **costs(), horizon=30, W=0.01 * np.eye(2))
    assert game.fingerprint == direct.fingerprint
    assert game.noise_fingerprint == direct.noise_fingerprint
    np.testing.assert_array_equal(game.A, np.broadcast_to(A, (30, 2, 2)))
    # the LQR of the discretised cart, as python-control's dlqr finds it in steady state
    Gamma = sl.solve_feedback_nash(sl.LQGame.from_statespace(model, **costs(),
                                                             horizon=400)).Gamma[0]
    K, _, _ = control.dlqr(A, B, np.eye(2), np.eye(1))
    np.testing.assert_allclose(Gamma, K, rtol=1e-8)


def test_a_scipy_discrete_model_is_taken_the_same_way():
    import scipy.signal

    model = scipy.signal.StateSpace(np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros((2, 1)),
                                    dt=0.5)
    assert sl.LQGame.from_statespace(model, **costs(), horizon=3).horizon == 3


def test_a_continuous_model_is_refused_saying_how_to_sample_it():
    control = pytest.importorskip("control")
    model = control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), 0.0)
    with pytest.raises(DimensionError) as info:
        sl.LQGame.from_statespace(model, **costs(), horizon=5)
    assert str(info.value) == (
        "model (StateSpace) is not discrete-time (dt=0): the game steps x_{t+1} = A x_t + "
        "B u_t, so sample it first (python-control: control.sample_system(model, Ts); "
        "scipy: model.to_discrete(Ts))")


def test_something_else_is_refused_naming_what_a_model_needs():
    with pytest.raises(DimensionError, match=r"^model must be a state-space model with "
                       r"attributes A, B and dt .*, got dict$"):
        sl.LQGame.from_statespace({"A": np.eye(2)}, **costs(), horizon=5)


def test_a_model_given_as_A_is_refused_in_one_line():
    """Today's message was numpy's 11-line repr of the model."""
    control = pytest.importorskip("control")
    model = control.ss(np.eye(2), np.ones((2, 1)), np.eye(2), 0.0, dt=0.1)
    with pytest.raises(DimensionError) as info:
        sl.LQGame(model, np.ones((2, 1)), **costs(), horizon=5)
    assert str(info.value) == ("A is a state-space model (StateSpace), not an array: build "
                               "the game with LQGame.from_statespace(model, ...)")


# --------------------------------------------------------------------- tables and dicts

@pytest.fixture(scope="module")
def played():
    """A random play, its design (numpy engine) and rollouts keeping everything."""
    p = random_play(seed=5, T=6)
    design = sl.design_estimator(p.game, p.strategy, p.obs, p.prior_cov,
                                 sl.ConstantRegularization(0.3), engine="numpy")
    rollouts = sl.simulate(p.game, p.strategy, p.obs, design, p.x0_mean, prior_cov=p.prior_cov,
                           n_rollouts=4, seed=1, keep=("x", "x_hat", "u", "y"))
    return p, design, rollouts


def test_rollouts_cost_table_has_a_row_per_rollout_and_a_column_per_player(played):
    pytest.importorskip("pandas")
    _, _, rollouts = played
    frame = rollouts.to_pandas()
    assert frame.index.name == "rollout" and frame.columns.name == "player"
    assert frame.shape == rollouts.cost.shape
    np.testing.assert_array_equal(frame.to_numpy(), rollouts.cost)
    np.testing.assert_array_equal(frame.mean().to_numpy(), rollouts.mean_cost)


def test_rollouts_trajectory_table_names_every_signal_as_python_control_does(played):
    pytest.importorskip("pandas")
    p, _, rollouts = played
    frame = rollouts.to_pandas("trajectories")
    assert list(frame.index.names) == ["rollout", "t"]
    assert len(frame) == 4 * (p.T + 1)
    expected = ([f"x[{k}]" for k in range(p.n)] + [f"u[{k}]" for k in range(p.m)]
                + [f"y[{i}][{k}]" for i in range(p.N) for k in range(rollouts.y[i].shape[2])]
                + [f"x_hat[{i}][{k}]" for i in range(p.N) for k in range(p.n)])
    assert list(frame.columns) == expected
    np.testing.assert_array_equal(frame.loc[(2, 3), "x[1]"], rollouts.x[2, 3, 1])
    np.testing.assert_array_equal(frame.loc[(1, 0), "x_hat[2][4]"], rollouts.x_hat[1, 0, 2, 4])
    np.testing.assert_array_equal(frame.loc[(3, 5), "y[1][2]"], rollouts.y[1][3, 5, 2])
    np.testing.assert_array_equal(frame.loc[(0, 2), "u[0]"], rollouts.u[0, 2, 0])
    assert frame.xs(p.T, level="t")["u[0]"].isna().all()      # no control at t = T


def test_rollouts_without_trajectories_say_how_to_keep_them(played):
    pytest.importorskip("pandas")
    _, _, rollouts = played
    with pytest.raises(SparseLQGError, match=r"kept no trajectory: simulate with keep="):
        rollouts._replace(x=None, x_hat=None, u=None, y=None).to_pandas("trajectories")
    with pytest.raises(SparseLQGError, match=r"^what must be 'cost' or 'trajectories', got "
                       r"'costs'$"):
        rollouts.to_pandas("costs")


def test_rollouts_to_dict_holds_the_kept_arrays(played):
    _, _, rollouts = played
    exported = rollouts._replace(u=None).to_dict()
    assert list(exported) == ["cost", "x", "x_hat", "y"]
    assert exported["x"] is rollouts.x and exported["y"] is rollouts.y


def test_design_tables_per_sensor_and_per_agent(played):
    pytest.importorskip("pandas")
    p, design, _ = played
    sensors = design.to_pandas()
    assert list(sensors.index.names) == ["agent", "t", "sensor"]
    assert len(sensors) == sum(u.size for u in design.used)
    for i in range(p.N):
        np.testing.assert_array_equal(sensors.loc[i]["used"].to_numpy(), design.used[i].ravel())
        np.testing.assert_array_equal(sensors.loc[i]["lam"].to_numpy(), design.lam[i].ravel())
    usage = sensors.xs(slice(0, p.T - 1), level="t", drop_level=False)
    np.testing.assert_allclose(usage.groupby(level=["agent", "sensor"])["used"].mean()
                               .to_numpy(), np.concatenate(design.sensor_usage()))
    agents = design.to_pandas("agents")
    assert list(agents.index.names) == ["agent", "t"]
    np.testing.assert_array_equal(agents["trace_post"].to_numpy().reshape(p.N, p.T + 1),
                                  design.trace_post)
    assert agents["guaranteed"].dtype == bool
    with pytest.raises(SparseLQGError, match=r"^what must be 'sensors' or 'agents', got 'x'$"):
        design.to_pandas("x")


def test_design_to_dict_holds_every_stored_field(played):
    _, design, _ = played
    exported = design.to_dict()
    assert exported["used"] is design.used and exported["r_th"] == design.r_th
    assert "Sigma_stacked_prior" not in exported            # not stored: None, left out
    np.savez(__import__("io").BytesIO(), **{k: v for k, v in exported.items()
                                            if isinstance(v, np.ndarray)})


def test_without_pandas_a_table_is_one_line_saying_how_to_install_it(played, monkeypatch):
    _, design, rollouts = played
    monkeypatch.setitem(sys.modules, "pandas", None)          # import pandas fails
    for export, name in ((rollouts.to_pandas, "Rollouts"), (design.to_pandas,
                                                            "EstimatorDesign")):
        with pytest.raises(MissingDependencyError) as info:
            export()
        assert str(info.value) == (f"{name}.to_pandas needs pandas, which is not installed: "
                                   "pip install pandas")


def test_import_sparselqg_does_not_import_pandas():
    probe = "import sys, sparselqg; print('pandas' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------- the file format

def verifier_source() -> str:
    """The reader of docs/file_format.md, as the page shows it."""
    page = (DOCS / "file_format.md").read_text(encoding="utf-8")
    return re.search(r"## Verifying a file without sparselqg.*?```python\n(.*?)```", page,
                     re.S).group(1)


def run_verifier(path):
    """The page's reader run on ``path`` in a process where sparselqg cannot be imported."""
    blocked = "import sys\nsys.modules['sparselqg'] = None\n"
    return subprocess.run([sys.executable, "-c", blocked + verifier_source(), str(path)],
                          capture_output=True, text=True)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A formation design saved with its game and observations, its sensors renamed
    with characters outside ASCII and outside the basic plane (the header's strings
    escaped as the canonical JSON says)."""
    sc = formation(horizon=4)
    names = [["θ-gyro", "R2 \"quoted\"", "𝑅3\\tab\t"]] * 3
    observations = sl.Observations(sc.observations.C, sc.observations.V,
                                   sc.observations.groups, names=names)
    strategy = sl.solve_feedback_nash(sc.game)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        design = sl.design_estimator(sc.game, strategy, observations, sc.prior_cov,
                                     sl.ConstantRegularization(50.0), engine="numpy")
    path = tmp_path_factory.mktemp("saved") / "design.npz"
    design.save(path, strategy=strategy, game=sc.game, observations=observations)
    return path


def test_a_saved_design_is_verified_with_numpy_and_hashlib_alone(saved):
    out = run_verifier(saved)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "verified: design, strategy"


def test_the_verifier_finds_an_altered_array(saved, tmp_path):
    with np.load(saved) as archive:
        arrays = {key: archive[key] for key in archive.files}
    arrays["design.lam.1"] = arrays["design.lam.1"] + 1.0
    altered = tmp_path / "altered.npz"
    np.savez(altered, **arrays)
    out = run_verifier(altered)
    assert out.returncode != 0 and "the checksum does not match" in out.stderr
    with pytest.raises(SparseLQGError, match="its checksum does not match"):
        sl.load_design(altered)


def test_the_verifier_cannot_import_sparselqg():
    out = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys
        sys.modules['sparselqg'] = None
        import sparselqg
        """)], capture_output=True, text=True)
    assert out.returncode != 0 and "ModuleNotFoundError" in out.stderr


# --------------------------------------------------------------------- JAX's precision

X64_PROBE = """
import warnings, jax
{before}
from sparselqg.nonlinear.scenarios import unicycle_example
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    unicycle_example(horizon=3)
    unicycle_example(horizon=3)
print(jax.config.jax_enable_x64)
print(len([w for w in caught if "jax_enable_x64" in str(w.message)]))
print(next((str(w.message) for w in caught if "jax_enable_x64" in str(w.message)), ""))
"""


def x64_probe(before: str) -> list[str]:
    pytest.importorskip("jax")
    out = subprocess.run([sys.executable, "-c", X64_PROBE.format(before=before)],
                         capture_output=True, text=True, env={**__import__("os").environ,
                                                              "JAX_ENABLE_X64": "0"})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()


def test_switching_jax_to_float64_is_said_once():
    enabled, count, message = x64_probe("")
    assert (enabled, count) == ("True", "1")
    assert message.startswith("sparselqg turned on JAX's float64 (jax_enable_x64) for this "
                              "whole process")
    assert 'jax.config.update("jax_enable_x64", True)' in message


def test_a_user_who_chose_float64_hears_nothing():
    enabled, count, *_ = x64_probe('jax.config.update("jax_enable_x64", True)')
    assert (enabled, count) == ("True", "0")


def test_the_command_switches_without_a_word(tmp_path):
    """The sparselqg command's process runs no one else's JAX code: its stderr
    stays the one line per refusal or warning that the command promises."""
    pytest.importorskip("jax")
    out = subprocess.run([sys.executable, "-m", "sparselqg", "run", "unicycle", "--out",
                          str(tmp_path / "out")], capture_output=True, text=True,
                         env={**__import__("os").environ, "JAX_ENABLE_X64": "0"})
    assert out.returncode == 0, out.stderr
    assert "jax_enable_x64" not in out.stderr
