"""The nonlinear games' agents in the online estimator: registers
:class:`~sparselqg.nonlinear.closed_loop.NonlinearModel` as the model of an agent of
a :class:`~sparselqg.nonlinear.NonlinearGame` in :class:`sparselqg.AgentEstimator`
(:func:`sparselqg.online.register_model`), so that :mod:`sparselqg.online`, which
the closed loop imports, imports nothing of this package.
"""

from __future__ import annotations

from ..online import register_model
from .closed_loop import NonlinearModel
from .game import NonlinearGame

__all__: list[str] = []

register_model(NonlinearGame, NonlinearModel)
