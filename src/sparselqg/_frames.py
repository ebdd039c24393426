"""Results as pandas tables (``Rollouts.to_pandas``, ``EstimatorDesign.to_pandas``)
and xarray datasets (``Rollouts.to_xarray``, ``EstimatorDesign.to_xarray``).

Neither pandas nor xarray is a dependency of sparselqg: each is imported when a
table or a dataset is asked for, and its absence is one line saying how to
install it. The tables follow python-control's ``TimeResponseData.to_pandas``:
one row per time step (and per rollout, agent or sensor, as a MultiIndex), one
column per signal, a signal's entries named ``x[0]``, ``x[1]``, ... The datasets
keep the arrays whole, with named dimensions (``rollout``, ``t``, ``agent``,
``player``, ``sensor``, ``state``, ``control``, ``measurement``), each indexed 0, 1,
...; a per-agent list whose agents differ in size (sensors, measurements) is
padded at the end, with NaN (False for ``used``), and the true sizes are the
variables ``n_sensors`` and ``n_measurements``.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from ._optional import require
from .errors import MissingDependencyError

if TYPE_CHECKING:
    from pandas import DataFrame
    from xarray import Dataset

__all__ = ["require_pandas", "table", "signal_columns", "require_xarray", "padded", "dataset",
           "design_dataset", "rollouts_dataset", "control_through_T"]


def require_pandas(what: str) -> ModuleType:
    """The pandas module, or a :class:`~sparselqg.errors.MissingDependencyError`
    naming ``what`` needed it and the install command."""
    try:
        import pandas
    except ImportError:
        raise MissingDependencyError(f"{what} needs pandas, which is not installed: "
                                     "pip install pandas") from None
    return pandas


def signal_columns(name: str, values: np.ndarray) -> dict[str, np.ndarray]:
    """``{"name[0]": values[..., 0], ...}``: one column per entry of the last axis,
    each flattened in C order (the order of :func:`table`'s index)."""
    return {f"{name}[{k}]": values[..., k].ravel() for k in range(values.shape[-1])}


def table(what: str, levels: dict[str, int], columns: dict[Any, np.ndarray]) -> DataFrame:
    """A DataFrame whose index is every combination of ``levels`` (name -> count,
    the first varying slowest, as C order flattens) and whose columns are ``columns``."""
    pandas = require_pandas(what)
    index = pandas.MultiIndex.from_product([range(count) for count in levels.values()],
                                           names=list(levels))
    if len(levels) == 1:
        index = index.get_level_values(0)
    return pandas.DataFrame(columns, index=index)


# --------------------------------------------------------------------------- xarray

#: What each variable of :func:`design_dataset` is (its ``long_name``), and the
#: paper's symbol where it has one.
DESIGN_VARIABLES = {
    "used": ("sensor rho used at step t (eq. reset_rule took the reset branch)", ""),
    "lam": ("the regularisation of sensor rho (NaN where none applies)", "lambda^{i rho}_t"),
    "n_sensors": ("the agent's number of sensors P_i (entries past it are padding)", "P_i"),
    "trace_prior": ("trace of the agent's prior error covariance", "tr Sigma^{i-}_t"),
    "trace_post": ("trace of the agent's posterior error covariance", "tr Sigma^i_t"),
    "norm_post": ("Frobenius norm of the agent's posterior error covariance",
                  "||Sigma^i_t||_F"),
    "bound": ("the Theorem's bound (NaN where C^i_t is not the identity)", "beta^i_t"),
    "guaranteed": ("max over sensors of lam at most the bound", ""),
    "K": ("the gain after the reset rule (eq. reset_rule)", "K^i_t"),
    "K_star": ("the optimal full-sensor gain (eq. alternating_kalman)", "K^{i*}_t"),
    "n_measurements": ("the agent's number of measurements p_i (entries past it are "
                       "padding)", "p_i"),
    "Sigma_prior": ("the agent's own block of the stacked prior error covariance",
                    "Sigma^{i-}_t"),
    "Sigma_post": ("the agent's own block of the stacked posterior error covariance",
                   "Sigma^i_t"),
    "Sigma_stacked_prior": ("the stacked prior error covariance of every agent", ""),
    "Sigma_stacked_post": ("the stacked posterior error covariance of every agent", ""),
}

#: What each variable of :func:`rollouts_dataset` is.
ROLLOUT_VARIABLES = {
    "cost": ("the player's realised cost", "J^i"),
    "x": ("the true joint state", "x_t"),
    "x_hat": ("the agent's posterior estimate of the joint state", "hat x^i_t"),
    "u": ("the applied joint control (NaN at t = T, where none is applied)", "u_t"),
    "y": ("the agent's measurements (NaN past its p_i)", "y^i_t"),
    "n_measurements": ("the agent's number of measurements p_i (entries past it are "
                       "padding)", "p_i"),
}

#: The time coordinate, as every result names it.
STEP_ATTRS = {"long_name": "time step t = 0..T (the paper's t = 1..T+1)"}


def require_xarray(what: str) -> ModuleType:
    """The xarray module, or a :class:`~sparselqg.errors.MissingDependencyError`
    naming ``what`` needed it and the install command."""
    return require("xarray", what)


def padded(arrays: Sequence[np.ndarray], fill: float | bool) -> np.ndarray:
    """Per-agent arrays of one dtype stacked on a new first axis, each padded with
    ``fill`` at the end of every axis to the largest shape (agents may have
    different numbers of sensors and measurements)."""
    shape = tuple(np.max([a.shape for a in arrays], axis=0))
    out = np.full((len(arrays), *shape), fill, dtype=arrays[0].dtype)
    for out_i, a in zip(out, arrays, strict=True):
        out_i[tuple(slice(0, size) for size in a.shape)] = a
    return out


#: A dataset's variables: name -> (its dimensions' names, its values).
Variables = dict[str, tuple[tuple[str, ...], np.ndarray]]


def dataset(what: str, variables: Variables,
            described: dict[str, tuple[str, str]], attrs: dict[str, object]) -> Dataset:
    """An ``xarray.Dataset`` of ``variables`` (name -> (dims, values)), each dimension
    indexed 0, 1, ... (``t`` named as :data:`STEP_ATTRS` says), each variable's
    ``long_name`` and ``symbol`` from ``described``; ``attrs`` without its Nones
    (a netCDF file holds no None)."""
    xarray = require_xarray(what)
    sizes: dict[str, int] = {}
    for dims, values in variables.values():
        sizes.update(zip(dims, values.shape, strict=True))
    return xarray.Dataset(
        {name: (dims, values, _described(described[name]))
         for name, (dims, values) in variables.items()},
        coords={dim: (dim, np.arange(size), STEP_ATTRS if dim == "t" else {})
                for dim, size in sizes.items()},
        attrs={key: value for key, value in attrs.items() if value is not None})


def _described(entry: tuple[str, str]) -> dict[str, str]:
    long_name, symbol = entry
    return {"long_name": long_name, **({"symbol": symbol} if symbol else {})}


def design_dataset(fields: dict[str, Any]) -> Dataset:
    """:meth:`EstimatorDesign.to_xarray` from the design's ``to_dict()``: the per-agent
    lists padded (:func:`padded`: NaN, or False for ``used``), the scalars and the
    fingerprints as attributes."""
    per_agent = {"agent": ("agent", "t"), "sensor": ("agent", "t", "sensor"),
                 "gain": ("agent", "t", "state", "measurement"),
                 "block": ("agent", "t", "state", "state_column"),
                 "stacked": ("t", "stacked_state", "stacked_state_column")}
    layout = {"used": "sensor", "lam": "sensor", "trace_prior": "agent",
              "trace_post": "agent", "norm_post": "agent", "bound": "agent",
              "guaranteed": "agent", "K": "gain", "K_star": "gain", "Sigma_prior": "block",
              "Sigma_post": "block", "Sigma_stacked_prior": "stacked",
              "Sigma_stacked_post": "stacked"}
    variables: Variables = {}
    for name, kind in layout.items():
        if name in fields:
            value = fields[name]
            if isinstance(value, list):
                value = padded(value, False if value[0].dtype == bool else np.nan)
            variables[name] = (per_agent[kind], value)
    variables["n_sensors"] = (("agent",), np.array([u.shape[1] for u in fields["used"]]))
    gains = fields.get("K", fields.get("K_star"))
    if gains is not None:
        variables["n_measurements"] = (("agent",), np.array([K.shape[2] for K in gains]))
    attrs = {key: fields.get(key) for key in ("r_th", "method", "engine", "propagation",
                                              "handed_back", "penalty")}
    attrs.update({f"made_for_{key}": value
                  for key, value in (fields.get("made_for") or {}).items()})
    return dataset("EstimatorDesign.to_xarray", variables, DESIGN_VARIABLES, attrs)


def control_through_T(u: np.ndarray) -> np.ndarray:
    """The applied controls ``u`` (R, T, m) as (R, T+1, m), NaN at t = T, where no
    control is applied: on the steps of the states and the measurements."""
    return np.concatenate([u, np.full((u.shape[0], 1, u.shape[2]), np.nan)], axis=1)


def rollouts_dataset(fields: dict[str, Any]) -> Dataset:
    """:meth:`Rollouts.to_xarray` from the rollouts' ``to_dict()``: ``u`` given a NaN
    step at t = T (as :meth:`Rollouts.to_pandas` does), the agents' ``y`` padded
    with NaN to the most measurements."""
    cost = fields["cost"]
    variables: Variables = {"cost": (("rollout", "player"), cost)}
    if "x" in fields:
        variables["x"] = (("rollout", "t", "state"), fields["x"])
    if "x_hat" in fields:
        variables["x_hat"] = (("rollout", "t", "agent", "state"), fields["x_hat"])
    if "u" in fields:
        variables["u"] = (("rollout", "t", "control"), control_through_T(fields["u"]))
    if "y" in fields:
        variables["y"] = (("rollout", "t", "agent", "measurement"),
                          np.moveaxis(padded(fields["y"], np.nan), 0, 2))
        variables["n_measurements"] = (("agent",), np.array([y.shape[2] for y in fields["y"]]))
    return dataset("Rollouts.to_xarray", variables, ROLLOUT_VARIABLES, {})
