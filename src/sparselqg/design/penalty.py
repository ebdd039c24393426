"""What the group lasso penalises: the paper's penalty on the gain blocks and the
whitened one (docs/penalty.md), the sensor costs that weigh λ, and the warning of
the paper's penalty on sensors whose noise differs by orders of magnitude.

The whitened design is the design of the model in units of each sensor's own
noise (:func:`whitened_observations`, :func:`sparselqg.gains.whiten`), its gains
mapped back (:func:`in_original_units`); λ is computed once on the user's
observations, with the sensor costs applied (:func:`costed_lambda`).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import as_float_array
from ..errors import DimensionError, ScenarioWarning, SparseLQGError
from ..gains import whiten, whitening_inverse
from ..nash import NashStrategy
from ..observation import Observations
from ..regularization import describe, schedule
from .inputs import short
from .result import EstimatorDesign

__all__ = ["PENALTIES", "MIXED_NOISE_RATIO", "check_sensor_costs", "costed_lambda",
           "whitened_observations", "in_original_units", "mixed_noise",
           "warn_of_mixed_noise"]

#: What the group lasso's ``penalty=`` may say (:func:`design_estimator`, docs/penalty.md).
PENALTIES = ("paper", "whitened")

#: From this ratio of two sensors' noise variances within one agent on, the
#: paper's penalty (which favours the small gains of noisy sensors) is warned of.
MIXED_NOISE_RATIO = 100.0


def check_sensor_costs(sensor_costs: Any, observations: Observations) -> list[np.ndarray]:
    """Per agent, a positive finite weight per sensor, (P_i,) each."""
    N = observations.n_agents
    if isinstance(sensor_costs, str) or not isinstance(sensor_costs, Sequence | np.ndarray) \
            or len(sensor_costs) != N:
        raise DimensionError(f"sensor_costs must hold one list of sensor costs per agent "
                             f"({N} agents), got {short(sensor_costs)}")
    costs = []
    for i, agent_costs in enumerate(sensor_costs):
        P = observations.n_sensors(i)
        values = as_float_array(f"sensor_costs[{i}]", agent_costs)
        if values.shape != (P,):
            raise DimensionError(f"sensor_costs[{i}] has shape {values.shape}, expected "
                                 f"({P},): one cost per sensor of agent {i}")
        for rho, value in enumerate(values):
            if not np.isfinite(value) or value <= 0:
                raise SparseLQGError(f"sensor_costs[{i}][{rho}] (agent {i}, sensor {rho}) "
                                     f"must be a positive finite number, got {float(value)!r}")
        costs.append(values)
    return costs


def costed_lambda(regularization: Any, strategy: NashStrategy, observations: Observations,
                  sensor_costs: Any = None) -> tuple[list[np.ndarray], str]:
    """Every agent's λ^{iρ}_t, (T+1, P_i) each, computed once on the user's
    observations (the adaptive rule reads them) with every λ multiplied by sensor
    ρ's cost where costs are given, and its label: what every engine is handed."""
    costs = None if sensor_costs is None else check_sensor_costs(sensor_costs, observations)
    lam = schedule(regularization, strategy, observations)
    if costs is None:
        return lam, describe(regularization)
    shown = "; ".join(", ".join(f"{c:g}" for c in agent) for agent in costs)
    return ([lam_i * c for lam_i, c in zip(lam, costs, strict=True)],
            f"{describe(regularization)}, sensor costs [{shown}]")


def whitened_observations(observations: Observations
                          ) -> tuple[Observations, list[np.ndarray]]:
    """The observations in units of each sensor's own noise
    (:func:`sparselqg.gains.whiten`) and each agent's :math:`L^{-1}`, (T+1, p, p) or
    (p, p) where V is constant (then a constant C stays constant too)."""
    C, V, inverses = [], [], []
    constant = all(c.strides[0] == 0 and v.strides[0] == 0
                   for c, v in zip(observations.C, observations.V, strict=True))
    for c, v, groups in zip(observations.C, observations.V, observations.groups, strict=True):
        if constant:
            c, v = c[0], v[0]
        L_inverse = whitening_inverse(np.asarray(v), groups)
        c_white, v_white = whiten(c, v, L_inverse)
        C.append(c_white)
        V.append(v_white)
        inverses.append(L_inverse)
    whitened = Observations(C, V, observations.groups, observations.names,
                            horizon=observations.horizon if constant else None)
    return whitened, inverses


def in_original_units(design: EstimatorDesign, inverses: list[np.ndarray],
                      method: str) -> EstimatorDesign:
    """A design on whitened observations with its gains :math:`K = \\tilde K L^{-1}`
    (the covariances and decisions are the same in either coordinates)."""
    def mapped(gains: list | None) -> list | None:
        if gains is None:
            return None
        out = [K @ L_inverse for K, L_inverse in zip(gains, inverses, strict=True)]
        for K in out:
            K.setflags(write=False)
        return out

    return dataclasses.replace(design, K=mapped(design.K), K_star=mapped(design.K_star),
                               method=method, penalty="whitened")


def mixed_noise(observations: Observations) -> tuple[int, int, int, int, float] | None:
    """The first agent, step and pair of its sensors (the noisiest, the most precise)
    whose noise variances (each sensor's mean variance, the trace of its block of V
    over its rows) differ by :data:`MIXED_NOISE_RATIO` or more, with their ratio; None
    where no agent's do."""
    for i, (V, slices) in enumerate(zip(observations.V, observations.group_slices,
                                        strict=True)):
        V = V[:1] if V.strides[0] == 0 else V          # a constant: one step is all
        level = np.stack([np.trace(V[:, sl, sl], axis1=1, axis2=2) / (sl.stop - sl.start)
                          for sl in slices], axis=1)                       # (steps, P_i)
        ratio = level.max(axis=1) / level.min(axis=1)
        mixed = ratio >= MIXED_NOISE_RATIO
        if mixed.any():
            t = int(np.argmax(mixed))
            return i, t, int(np.argmax(level[t])), int(np.argmin(level[t])), float(ratio[t])
    return None


def warn_of_mixed_noise(observations: Observations) -> None:
    """Warn once (:class:`~sparselqg.errors.ScenarioWarning`) where the paper's
    penalty meets sensors of one agent whose noise differs by 100x or more: it
    penalises the gain blocks ‖K[ρ]‖, small for a noisy sensor and large for a
    precise one, and so tends to keep the noisy sensors (docs/penalty.md)."""
    found = mixed_noise(observations)
    if found is None:
        return
    i, t, noisy, precise, ratio = found
    names = observations.names[i]
    warnings.warn(
        f"penalty='paper': agent {i}'s sensors {names[noisy]!r} and {names[precise]!r} have "
        f"noise variances {ratio:.3g} times apart (at t={t}); the paper's penalty on the "
        "gain blocks tends to keep the noisy sensor and drop the precise one: "
        "penalty='whitened' weighs each sensor in units of its own noise (docs/penalty.md)",
        ScenarioWarning, stacklevel=3)
