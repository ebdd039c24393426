"""Numbers that describe a design and its rollouts (conventions 13, 17)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import NotFiniteError

if TYPE_CHECKING:
    from ..design import EstimatorDesign
    from ..simulate import Rollouts

__all__ = ["sensor_usage", "overall_sensor_usage", "mean_trace_post", "case_summary",
           "reset_guaranteed_fraction", "to_builtin"]


def sensor_usage(design: EstimatorDesign) -> list[np.ndarray]:
    """Fraction of the T control steps (t = 0..T-1) at which each sensor is used."""
    return design.sensor_usage()


def overall_sensor_usage(design: EstimatorDesign) -> float:
    """The fraction over agents, sensors and control steps."""
    return design.overall_usage()


def mean_trace_post(design: EstimatorDesign) -> np.ndarray:
    """Each agent's trace of Σ_post averaged over the T control steps, shape (N,)."""
    return design.trace_post[:, :-1].mean(axis=1)


def to_builtin(value: Any, where: str = "") -> Any:
    """numpy scalars and arrays to plain Python numbers and lists (for JSON).

    NaN, which the results use for an undefined number (the spread of a single
    rollout), becomes None, so that strict JSON holds it as ``null``. An infinity
    has no place in strict JSON and is no result: it raises
    :class:`~sparselqg.errors.NotFiniteError` naming its key (``where`` and the
    path to it, ``mean_cost[1]``).
    """
    if isinstance(value, dict):
        return {str(k): to_builtin(v, f"{where}.{k}" if where else str(k))
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_builtin(v, f"{where}[{k}]") for k, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return to_builtin(value.tolist(), where)
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        if np.isinf(value):
            raise NotFiniteError(f"{where or 'a result'} is {float(value)}: it overflows double "
                                 "precision (the inputs' scale is too large)")
        return None if np.isnan(value) else float(value)
    return value


def case_summary(design: EstimatorDesign, rollouts: Rollouts, expected_cost: ArrayLike,
                 sensor_names: Sequence[Sequence[str]], label: str) -> dict[str, Any]:
    """One case of ``summary.json`` (its layout is fixed: later versions only add keys)."""
    return to_builtin({
        "regularization": label,
        "sensor_names": sensor_names,
        "sensor_usage": sensor_usage(design),
        "overall_sensor_usage": overall_sensor_usage(design),
        "mean_trace_Sigma_post": mean_trace_post(design),
        "mean_cost": rollouts.mean_cost,
        "std_cost": rollouts.std_cost,
        "expected_cost": expected_cost,
        "reset_guaranteed_fraction": reset_guaranteed_fraction(design),
    }, f"case {label!r}")


def reset_guaranteed_fraction(design: EstimatorDesign) -> np.ndarray:
    """Each agent's fraction of the control steps at which the theorem guarantees the
    reset rule, over the steps where its bound is defined (:math:`C^i_t = I`); NaN
    (``null`` in ``summary.json``) for an agent whose bound is never defined."""
    defined = np.isfinite(design.bound[:, :-1])
    guaranteed = design.guaranteed[:, :-1] & defined
    with np.errstate(invalid="ignore"):
        return np.where(defined.any(axis=1),
                        guaranteed.sum(axis=1) / defined.sum(axis=1), np.nan)
