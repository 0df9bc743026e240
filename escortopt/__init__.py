"""escortopt: the coordinated escort problem -- models, rewards and closed-loop episodes.

The numeric (numpy, batched) models live in :mod:`dynamics`, :mod:`sensor`,
:mod:`belief`, :mod:`satisfaction` and :mod:`rewards`; their CasADi twins in
:mod:`escortopt.symbolic`.  :func:`run_episode` runs a closed loop with any
:class:`TeamPlanner` (the solvers live in the subpackage ``escortopt.solvers``, which the
core never imports).
"""

from .belief import Belief
from .params import Config, ConfigError, load_config
from .problem import PlanningContext, Team
from .simulation import EpisodeResult, TeamPlan, TeamPlanner, environment, run_episode

__all__ = ["Belief", "Config", "ConfigError", "EpisodeResult", "PlanningContext", "Team",
           "TeamPlan", "TeamPlanner", "environment", "load_config", "run_episode"]
__version__ = "0.1.0"
