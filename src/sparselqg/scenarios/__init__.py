"""Built-in scenarios (the paper's formation game, robot swarms) and scenario files."""

from .base import Scenario
from .formation import formation_game
from .swarm import swarm_formation

__all__ = ["Scenario", "formation_game", "swarm_formation"]
