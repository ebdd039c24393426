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
