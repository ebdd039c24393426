"""Nonlinear games by iterative LQ games, certified (docs/nonlinear.md).

Importing this package does not import JAX; the first :class:`NonlinearGame` does
(an optional dependency: ``pip install "sparselqg[nonlinear]"``).
"""

from __future__ import annotations

from . import agents  # noqa: F401  registers the agents' model with sparselqg.online
from .audit import SensorAudit, audit_sensors
from .certificate import Certificate, certify
from .closed_loop import (
    Consistency,
    NonlinearMonteCarlo,
    consistency,
    consistency_sweep,
    monte_carlo,
)
from .design import design_about_nominal
from .estimation import NonlinearDesign
from .game import NonlinearGame, discretize
from .ilq import ILQOptions, ILQResult, Iteration, linearized_game, solve_ilq_game
from .receding import RecedingHorizonResult, receding_horizon
from .sensors import (
    NonlinearObservations,
    Sensor,
    gps,
    linear,
    odometry,
    range_bearing,
    range_to,
    wrap_angle,
)

__all__ = ["NonlinearGame", "discretize", "solve_ilq_game", "ILQOptions", "ILQResult",
           "Iteration", "linearized_game", "certify", "Certificate", "receding_horizon",
           "RecedingHorizonResult"]
__all__ += ["Sensor", "gps", "odometry", "range_bearing", "range_to", "linear", "wrap_angle",
            "NonlinearObservations", "NonlinearDesign", "design_about_nominal"]
__all__ += ["monte_carlo", "NonlinearMonteCarlo", "consistency", "Consistency",
            "consistency_sweep", "audit_sensors", "SensorAudit"]
