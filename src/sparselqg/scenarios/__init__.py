"""Built-in scenarios: factories of the paper's formation game, of robot swarms and
of a highway merge (scenario files are read by :mod:`sparselqg.studies.cases`)."""

from .base import Scenario
from .formation import formation_game
from .merge import highway_merge
from .swarm import swarm_formation

__all__ = ["Scenario", "formation_game", "highway_merge", "swarm_formation"]
