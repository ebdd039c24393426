"""Built-in scenarios: factories of the paper's formation game, of robot swarms, of a
highway merge and of a pursuit-evasion game (scenario files are read by
:mod:`sparselqg.studies.cases`)."""

from .base import Scenario
from .formation import formation_game
from .merge import highway_merge
from .pursuit import pursuit_evasion
from .swarm import swarm_formation

__all__ = ["Scenario", "formation_game", "highway_merge", "pursuit_evasion",
           "swarm_formation"]
