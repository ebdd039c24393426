"""The observation model's sensor names, kept as given.

Tests sparselqg.observation.
"""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl


@pytest.mark.parametrize("names", [[["$x_1$", "a$b"], ["\\$5", "plain"]]])
def test_names_that_matplotlib_can_draw_are_kept(names):
    obs = sl.Observations([np.eye(2)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2, names, horizon=2)
    assert obs.names == names


def test_names_from_an_npz_array_are_kept():
    names = np.array([["a", "b"], ["c", "d"]])
    obs = sl.Observations([np.eye(2)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2, names, horizon=2)
    assert obs.names == [["a", "b"], ["c", "d"]]


def test_constant_observations_need_no_horizon_and_broadcast_to_the_games():
    """The README's form: constant C and V, no horizon; over(T) is T+1 equal steps."""
    C, V = [np.eye(2), np.array([[1.0, 0.0]])], [np.eye(2), np.eye(1)]
    obs = sl.Observations(C=C, V=V, groups=[[1, 1], [1]])
    assert obs.horizon is None
    over = obs.over(5)
    assert over.horizon == 5 and over.groups == obs.groups
    for i in range(2):
        np.testing.assert_array_equal(over.C[i], np.broadcast_to(C[i], (6, *C[i].shape)))
        np.testing.assert_array_equal(over.V[i], np.broadcast_to(V[i], (6, *V[i].shape)))
        assert not over.C[i].flags.writeable


def test_time_varying_observations_over_their_own_horizon_are_themselves():
    obs = sl.Observations([np.repeat(np.eye(2)[None], 4, 0)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2)
    assert obs.horizon == 3 and obs.over(3) is obs


@pytest.mark.parametrize("steps", [4, 6])
def test_a_series_of_another_length_is_refused_never_read_as_another_horizon(steps):
    V = np.repeat(np.eye(2)[None], steps, 0)
    obs = sl.Observations([np.eye(2)] * 2, [np.eye(2), V], [[1, 1]] * 2)
    with pytest.raises(sl.DimensionError, match=rf"^V\[1\] has {steps} time steps, expected 5 "
                       r"\(T\+1 for the horizon T=4\)$"):
        obs.over(4)


def test_a_name_that_is_not_mathtext_is_kept_as_given():
    """The figures draw it as typed (studies.plots.drawn); the model does not judge it."""
    obs = sl.Observations([np.eye(2)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2,
                          [["x", "$a_^b$"], ["y", "z"]], horizon=2)
    assert obs.names[0] == ["x", "$a_^b$"]


def test_building_observations_does_not_import_matplotlib():
    """The mathematics layer imports no plotting code, even for a name with $...$."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, sparselqg as sl\n"
            "sl.Observations([np.eye(2)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2,\n"
            "                [['$x_1$', '$y$'], ['a', 'b']], horizon=2)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "[]"


def test_sensor_targets_given_here_say_where_they_go():
    with pytest.raises(sl.SparseLQGError, match=r"^Observations takes no sensor_targets .*"
                       r"ControlAdaptiveRegularization\(L1, L2, sensor_targets=\.\.\.\) or to "
                       r"sparselqg\.scenarios\.Scenario"):
        sl.Observations([np.eye(2)] * 2, [np.eye(2)] * 2, [[1, 1]] * 2,
                        sensor_targets=[[0, 1], [1, 0]])
