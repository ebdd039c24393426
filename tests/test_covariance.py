"""The stacked error covariance's propagation: the dense and the structured formulas,
each compiled and in numpy, against the literal Algorithm 1, and the choice between them.

Tests sparselqg.covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_problem
from sparselqg import covariance

ENGINES = ["compiled", "numpy"]
PROPAGATIONS = ["dense", "structured"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("seed", range(4))
def test_every_engine_and_propagation_equals_the_reference(seed, propagation, engine):
    """Each engine's dense and structured propagation (several agents' layouts, so
    the Python loop runs) against the literal Algorithm 1 of sparselqg.reference."""
    game, strategy, obs, prior = random_problem(seed)
    reg = sl.ConstantRegularization(0.7)
    reference = sl.design_estimator(game, strategy, obs, prior, reg, engine="reference")
    fast = sl.design_estimator(game, strategy, obs, prior, reg, propagation=propagation,
                               engine=engine, store_stacked=True)
    assert (fast.engine, fast.propagation) == (engine, propagation)
    scale = np.abs(reference.Sigma_stacked_post).max()
    assert np.abs(reference.Sigma_stacked_post - fast.Sigma_stacked_post).max() <= 1e-12 * scale
    assert np.abs(reference.Sigma_stacked_prior - fast.Sigma_stacked_prior).max() <= \
        1e-12 * scale
    for i in range(game.n_players):
        np.testing.assert_array_equal(reference.used[i], fast.used[i])


@pytest.mark.parametrize("formulas, compiled, size, expected", [
    ("auto", True, 12, "dense"),
    ("auto", True, 128, "dense"),
    ("auto", True, 129, "structured"),
    ("auto", False, 12, "dense"),
    ("auto", False, 129, "structured"),
    ("structured", True, 12, "structured"),
    ("dense", True, 400, "dense"),
    ("dense", False, 400, "dense"),
])
def test_propagation_says_which_formulas_run(formulas, compiled, size, expected):
    """auto is dense up to a stacked size nN of 128 (DENSE_SIZE), structured above."""
    steps = covariance.propagation(formulas, compiled, size)
    assert (steps.formulas, steps.compiled) == (expected, compiled)
