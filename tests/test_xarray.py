"""Results as xarray datasets (issue 32, item 6): ``EstimatorDesign.to_xarray`` and
``Rollouts.to_xarray`` keep the arrays whole under named dimensions, pad the agents
that have fewer sensors or measurements (saying how many each has), describe every
variable, and, without xarray, say in one line how to install it."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import sparselqg as sl
from conftest import random_play
from sparselqg.errors import MissingDependencyError


@pytest.fixture(scope="module")
def played():
    """A random play whose three agents have 2, 3 and 1 sensors and 3, 4 and 2
    measurements, its design (numpy engine, everything stored) and rollouts
    keeping every trajectory."""
    p = random_play(seed=7, T=5, groups=[[1, 2], [1, 1, 2], [2]])
    design = sl.design_estimator(p.game, p.strategy, p.obs, p.prior_cov,
                                 sl.ConstantRegularization(0.2), engine="numpy",
                                 store=("K", "K_star", "Sigma_prior", "Sigma_post"))
    rollouts = sl.simulate(p.game, p.strategy, p.obs, design, p.x0_mean, prior_cov=p.prior_cov,
                           n_rollouts=3, seed=2, keep=("x", "x_hat", "u", "y"))
    return p, design, rollouts


def test_a_design_dataset_holds_every_array_under_named_dimensions(played):
    pytest.importorskip("xarray")
    p, design, _ = played
    data = design.to_xarray()
    assert dict(data.sizes) == {"agent": 3, "t": p.T + 1, "sensor": 3, "state": p.n,
                                "measurement": 4, "state_column": p.n}
    assert data["used"].dims == ("agent", "t", "sensor")
    assert data["K"].dims == ("agent", "t", "state", "measurement")
    assert data["Sigma_post"].dims == ("agent", "t", "state", "state_column")
    np.testing.assert_array_equal(data["n_sensors"], [2, 3, 1])
    np.testing.assert_array_equal(data["n_measurements"], [3, 4, 2])
    for i, (P, p_i) in enumerate(((2, 3), (3, 4), (1, 2))):
        agent = data.sel(agent=i)
        np.testing.assert_array_equal(agent["used"][:, :P], design.used[i])
        np.testing.assert_array_equal(agent["lam"][:, :P], design.lam[i])
        assert not agent["used"][:, P:].any() and np.isnan(agent["lam"][:, P:]).all()
        np.testing.assert_array_equal(agent["K"][:, :, :p_i], design.K[i])
        np.testing.assert_array_equal(agent["K_star"][:, :, :p_i], design.K_star[i])
        assert np.isnan(agent["K"][:, :, p_i:]).all()
        np.testing.assert_array_equal(agent["Sigma_prior"], design.Sigma_prior[i])
    np.testing.assert_array_equal(data["trace_post"], design.trace_post)
    assert data["guaranteed"].dtype == bool
    np.testing.assert_array_equal(data["t"], np.arange(p.T + 1))


def test_a_design_dataset_says_what_it_holds_and_how_it_was_made(played):
    pytest.importorskip("xarray")
    _, design, _ = played
    data = design.to_xarray()
    assert data.attrs["engine"] == "numpy" and data.attrs["r_th"] == design.r_th
    assert data.attrs["penalty"] == design.penalty and data.attrs["method"] == design.method
    assert data.attrs["made_for_game"] == design.made_for["game"]
    assert data["lam"].attrs["symbol"] == "lambda^{i rho}_t"
    assert all(data[name].attrs["long_name"] for name in data.data_vars)
    assert "t = 0..T" in data["t"].attrs["long_name"]
    assert "Sigma_stacked_prior" not in data             # not stored: left out


def test_a_rollouts_dataset_pads_the_control_and_the_measurements(played):
    pytest.importorskip("xarray")
    p, _, rollouts = played
    data = rollouts.to_xarray()
    assert data["cost"].dims == ("rollout", "player")
    assert data["x_hat"].dims == ("rollout", "t", "agent", "state")
    assert data["y"].dims == ("rollout", "t", "agent", "measurement")
    np.testing.assert_array_equal(data["cost"], rollouts.cost)
    np.testing.assert_array_equal(data["x"], rollouts.x)
    np.testing.assert_array_equal(data["x_hat"], rollouts.x_hat)
    np.testing.assert_array_equal(data["u"][:, :p.T], rollouts.u)
    assert np.isnan(data["u"].sel(t=p.T)).all()           # no control at t = T
    for i, y in enumerate(rollouts.y):
        p_i = y.shape[2]
        np.testing.assert_array_equal(data["y"].sel(agent=i)[:, :, :p_i], y)
        assert np.isnan(data["y"].sel(agent=i)[:, :, p_i:]).all()
        assert data["n_measurements"][i] == p_i
    np.testing.assert_allclose(data["cost"].mean("rollout"), rollouts.mean_cost)


def test_rollouts_of_costs_alone_are_a_dataset_of_costs(played):
    pytest.importorskip("xarray")
    _, _, rollouts = played
    data = rollouts._replace(x=None, x_hat=None, u=None, y=None).to_xarray()
    assert list(data.data_vars) == ["cost"] and dict(data.sizes) == {"rollout": 3, "player": 3}


def test_without_xarray_a_dataset_is_one_line_saying_how_to_install_it(played, monkeypatch):
    _, design, rollouts = played
    monkeypatch.setitem(sys.modules, "xarray", None)          # import xarray fails
    for export, name in ((rollouts.to_xarray, "Rollouts"), (design.to_xarray,
                                                            "EstimatorDesign")):
        with pytest.raises(MissingDependencyError) as info:
            export()
        assert str(info.value) == (f"{name}.to_xarray needs xarray, which is not installed: "
                                   "pip install 'sparselqg[xarray]' (or 'sparselqg[all]')")
