"""Built-in scenarios: factories of the paper's formation game and of robot swarms
(scenario files are read by :mod:`sparselqg.studies.cases`)."""

from .base import Scenario
from .formation import formation_game
from .swarm import swarm_formation

__all__ = ["Scenario", "formation_game", "swarm_formation"]
