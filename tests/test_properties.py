"""Property-based tests (hypothesis, derandomised) over random games, observation
models and scenario files.

The Nash best-response property has its own test (tests/test_nash.py); here:
design invariants on random games, the observation model's validation on random
valid and perturbed models, and scenario files with random valid values and
single mutations.
"""

from __future__ import annotations

import tomllib
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import sparselqg as sl
from conftest import game_from_data, random_game_data, random_observations, random_psd
from sparselqg.errors import (
    DimensionError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotSymmetricError,
    ScenarioError,
    SolverError,
)
from sparselqg.studies.cases import parse_run_spec

SETTINGS = settings(derandomize=True, deadline=None, max_examples=30, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- random models


def psd(rng, k):
    """A covariance of random rank 0..k (singular unless the rank is k)."""
    return random_psd(rng, k, rank=int(rng.integers(0, k + 1)), normalised=False)


@st.composite
def layouts(draw):
    """Players' state and control sizes, the horizon and each agent's sensor groups."""
    N = draw(st.integers(1, 3))
    state_dims = draw(st.lists(st.integers(1, 2), min_size=N, max_size=N))
    control_dims = draw(st.lists(st.integers(1, 2), min_size=N, max_size=N))
    groups = draw(st.lists(st.lists(st.integers(1, 2), min_size=1, max_size=3),
                           min_size=N, max_size=N))
    T = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    return state_dims, control_dims, groups, T, seed


def problem(layout):
    state_dims, control_dims, groups, T, seed = layout
    rng = np.random.default_rng(seed)
    W_rank = int(rng.integers(0, sum(state_dims) + 1))          # singular noise too
    game = game_from_data(random_game_data(rng, len(state_dims), T, state_dims=state_dims,
                                           control_dims=control_dims, W_rank=W_rank))
    try:
        strategy = sl.solve_feedback_nash(game)
    except SolverError:
        assume(False)
    obs = random_observations(rng, game.n_states, groups, T)
    return game, strategy, obs, psd(rng, game.n_states) + 0.01 * np.eye(game.n_states), rng


def loewner_gap(big, small):
    """Smallest eigenvalue of big - small, relative to the size of big, per step."""
    scale = np.maximum(np.abs(big).max(axis=(-2, -1)), 1e-300)
    return np.linalg.eigvalsh(big - small)[..., 0] / scale


STORE = ("K", "K_star", "Sigma_prior", "Sigma_post")


# ----------------------------------------------------------------------------- design invariants


@SETTINGS
@given(layouts(), st.floats(0.0, 20.0), st.floats(0.05, 1.0))
def test_design_invariants_on_random_games(layout, lam_scale, r_th):
    game, strategy, obs, prior, rng = problem(layout)
    lam = [lam_scale * rng.random(len(g)) for g in obs.groups]
    reg = lambda t, i, s: lam[i]                            # noqa: E731 - a user's schedule
    d = sl.design_estimator(game, strategy, obs, prior, reg, r_th=r_th, store=STORE)
    dense = sl.design_estimator(game, strategy, obs, prior, reg, r_th=r_th, store=STORE,
                                propagation="dense")
    T = game.horizon
    for i, g in enumerate(obs.groups):
        assert d.used[i].dtype == bool and d.used[i].shape == (T + 1, len(g))
        np.testing.assert_array_equal(d.lam[i], np.broadcast_to(lam[i], (T + 1, len(g))))
        # the reset rule: a used sensor's columns are K*'s, an unused one's are zero
        columns = np.repeat(d.used[i], g, axis=1)[:, None, :]
        np.testing.assert_array_equal(d.K[i], np.where(columns, d.K_star[i], 0.0))
        for name in ("Sigma_prior", "Sigma_post"):
            S = getattr(d, name)[i]
            assert np.all(np.isfinite(S))
            assert loewner_gap(S, np.zeros_like(S)).min() >= -1e-9
        np.testing.assert_allclose(np.trace(d.Sigma_post[i], axis1=1, axis2=2), d.trace_post[i],
                                   rtol=1e-12, atol=1e-300)
        # structured and dense propagation are the same mathematics
        np.testing.assert_array_equal(d.used[i], dense.used[i])
        scale = np.abs(d.Sigma_prior[i]).max()
        np.testing.assert_allclose(d.Sigma_post[i], dense.Sigma_post[i], rtol=1e-9,
                                   atol=1e-10 * scale)
    assert np.all(np.isfinite(d.trace_prior)) and np.all(d.trace_post >= -1e-12)
    assert d.bound.shape == (game.n_players, T + 1)
    finite = np.isfinite(d.bound)
    assert np.all(d.bound[finite] >= 0)
    assert not d.guaranteed[~finite].any()


@SETTINGS
@given(layouts())
def test_without_regularisation_the_posterior_is_below_the_prior(layout):
    """λ = 0: every agent uses K*, so Σ_post ⪯ Σ_prior (Loewner order) at every step,
    and at t = 0, where every design has the same prior, no design does better."""
    game, strategy, obs, prior, rng = problem(layout)
    d = sl.design_estimator(game, strategy, obs, prior, sl.ConstantRegularization(0.0))
    other = sl.design_estimator(game, strategy, obs, prior,
                                sl.ConstantRegularization(float(rng.uniform(0.1, 5.0))))
    for i in range(game.n_players):
        assert d.used[i].all()
        assert loewner_gap(d.Sigma_prior[i], d.Sigma_post[i]).min() >= -1e-9
        assert loewner_gap(other.Sigma_post[i][0], d.Sigma_post[i][0]) >= -1e-9


@SETTINGS
@given(layouts())
def test_an_unaffordable_lambda_uses_nothing(layout):
    game, strategy, obs, prior, rng = problem(layout)
    d = sl.design_estimator(game, strategy, obs, prior, sl.ConstantRegularization(1e15))
    for i in range(game.n_players):
        assert not d.used[i].any() and not d.K[i].any()
        np.testing.assert_allclose(d.Sigma_post[i], d.Sigma_prior[i], rtol=1e-12,
                                   atol=1e-14 * np.abs(d.Sigma_prior[i]).max())


# ----------------------------------------------------------------------------- observations


@st.composite
def observation_models(draw):
    n = draw(st.integers(1, 4))
    groups = draw(st.lists(st.lists(st.integers(1, 3), min_size=1, max_size=3),
                           min_size=1, max_size=3))
    T = draw(st.integers(1, 5))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    C, V = [], []
    for g in groups:      # always time-varying here, so that a perturbation has a step
        p = sum(g)
        C.append(rng.normal(size=(T + 1, p, n)))
        V.append(np.stack([random_psd(rng, p, floor=1e-3) for _ in range(T + 1)]))
    return n, groups, T, C, V, rng


@SETTINGS
@given(observation_models())
def test_every_valid_observation_model_is_accepted(model):
    n, groups, T, C, V, rng = model
    obs = sl.Observations(C, V, groups, horizon=T)
    assert obs.n_agents == len(groups) and obs.horizon == T and obs.n_states == n
    for i, g in enumerate(groups):
        np.testing.assert_array_equal(obs.C[i], C[i])
        np.testing.assert_array_equal(obs.V[i], V[i])
        assert obs.groups[i] == tuple(g) and len(obs.names[i]) == len(g)
    constant = sl.Observations([c[0] for c in C], [v[0] for v in V], groups, horizon=T)
    assert constant.C[0].shape == (T + 1, sum(groups[0]), n)


@SETTINGS
@given(observation_models(), st.sampled_from(["nan_C", "inf_V", "indefinite", "asymmetric",
                                              "groups_short", "groups_zero"]), st.data())
def test_a_perturbed_observation_model_is_refused_by_name(model, kind, data):
    n, groups, T, C, V, rng = model
    i = data.draw(st.integers(0, len(groups) - 1), label="agent")
    t = data.draw(st.integers(0, T), label="t")
    p = sum(groups[i])
    C = [c.copy() for c in C]
    V = [v.copy() for v in V]
    groups = [list(g) for g in groups]
    if kind == "nan_C":
        C[i][t, data.draw(st.integers(0, p - 1)), data.draw(st.integers(0, n - 1))] = np.nan
        error, message = NotFiniteError, f"C[{i}] at t={t} holds NaN or inf"
    elif kind == "inf_V":
        V[i][t, 0, 0] = -np.inf
        error, message = NotFiniteError, f"V[{i}] at t={t} holds NaN or inf"
    elif kind == "indefinite":
        V[i][t] = -V[i][t]
        error, message = NotPositiveDefiniteError, f"V[{i}] at t={t} is not positive definite"
    elif kind == "asymmetric":
        assume(p >= 2)
        V[i][t, 0, p - 1] += 0.5 * np.abs(V[i][t]).max()
        error, message = NotSymmetricError, f"V[{i}] at t={t} is not symmetric"
    elif kind == "groups_short":
        groups[i][-1] += 1
        error, message = DimensionError, (f"groups[{i}] sum to {p + 1}, but the number of rows "
                                          f"p_{i} of C[{i}] is {p}")
    else:
        k = data.draw(st.integers(0, len(groups[i]) - 1))
        groups[i][k] = 0
        error, message = DimensionError, f"groups[{i}][{k}] must be a positive integer, got 0"
    with pytest.raises(error) as info:
        sl.Observations(C, V, groups, horizon=T)
    assert str(info.value).startswith(message), str(info.value)


# ----------------------------------------------------------------------------- scenario files

FLOAT_OVERRIDES = {
    "dt": (0.01, 0.2), "leader_control_weight": (0.1, 10.0),
    "follower_control_weight": (0.1, 10.0), "position_noise_std": (0.05, 2.0),
    "velocity_noise_std": (0.05, 2.0), "process_velocity_std": (0.0, 2.0),
    "prior_position_std": (0.0, 2.0), "prior_velocity_std": (0.0, 2.0),
}


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return str(value)


def render(doc: dict) -> str:
    lines = []
    for table, entries in doc.items():
        lines.append(f"[{table}]")
        lines += [f"{key} = {toml_value(value)}" for key, value in entries.items()]
    return "\n".join(lines) + "\n"


@st.composite
def scenario_documents(draw):
    """A built-in formation scenario with random valid overrides and run settings."""
    scenario = {"builtin": "formation", "horizon": draw(st.integers(1, 6))}
    if draw(st.booleans()):
        scenario["variant"] = draw(st.sampled_from(["paper", "consistent"]))
    for key in draw(st.lists(st.sampled_from(sorted(FLOAT_OVERRIDES)), unique=True,
                             max_size=4)):
        low, high = FLOAT_OVERRIDES[key]
        value = draw(st.floats(low, high, allow_subnormal=False))
        assume(value > 0 or low == 0.0)
        scenario[key] = value
    doc = {"scenario": scenario}
    if draw(st.booleans()):
        doc["design"] = {"r_th": draw(st.floats(0.01, 1.0)),
                         "solver": draw(st.sampled_from(["native", "clarabel"]))}
    if draw(st.booleans()):
        doc["simulation"] = {"rollouts": draw(st.integers(1, 500)),
                             "seed": draw(st.integers(0, 10**6))}
    kind = draw(st.sampled_from(["none", "constant", "per-sensor", "adaptive"]))
    if kind == "constant":
        doc["regularization"] = {"kind": "constant", "value": draw(st.floats(0.0, 1e4))}
    elif kind == "per-sensor":
        doc["regularization"] = {"kind": "constant", "value": draw(
            st.lists(st.floats(0.0, 1e4), min_size=3, max_size=3))}
    elif kind == "adaptive":
        doc["regularization"] = {"kind": "adaptive", "L1": draw(st.floats(1.0, 1e4)),
                                 "L2": draw(st.floats(1.0, 1e4))}
    return doc


def parse(text):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sl.errors.ScenarioWarning)
        return parse_run_spec(tomllib.loads(text))


@SETTINGS
@given(scenario_documents())
def test_every_valid_scenario_document_loads(doc):
    spec = parse(render(doc))
    sc = doc["scenario"]
    assert spec.scenario.game.horizon == sc["horizon"]
    assert spec.scenario.params["variant"] == sc.get("variant", "paper")
    for key in FLOAT_OVERRIDES:
        if key in sc:
            assert spec.scenario.params[key] == sc[key]
    assert spec.r_th == doc.get("design", {}).get("r_th", 0.5)
    assert spec.rollouts == doc.get("simulation", {}).get("rollouts", 1000)
    assert spec.seed == doc.get("simulation", {}).get("seed", 0)


def keys_of(doc):
    return [(table, key) for table, entries in doc.items() for key in entries
            if (table, key) != ("scenario", "builtin")]


@SETTINGS
@given(scenario_documents(), st.data())
def test_a_misspelt_key_is_refused_by_name(doc, data):
    table, key = data.draw(st.sampled_from(keys_of(doc)), label="key")
    entries = dict(doc[table])
    entries[key + "_x"] = entries.pop(key)
    with pytest.raises(ScenarioError) as info:
        parse(render({**doc, table: entries}))
    assert f"'{table}.{key}_x'" in str(info.value)


@SETTINGS
@given(scenario_documents(), st.data())
def test_a_value_of_the_wrong_type_is_refused_by_name(doc, data):
    table, key = data.draw(st.sampled_from([k for k in keys_of(doc)
                                            if k != ("regularization", "kind")]), label="key")
    entries = dict(doc[table])
    entries[key] = 7 if isinstance(entries[key], str) else "seven"
    with pytest.raises(ScenarioError) as info:
        parse(render({**doc, table: entries}))
    assert f"'{table}.{key}'" in str(info.value)
