"""Solvers for the coordinated escort problem (they import only ``escortopt``).

Every solver implements :class:`~solvers.base.RobotSolver` for one robot; the team
planner :class:`~solvers.team.DecentralisedTeam` gives each robot its solver and couples
them only through the communication channel.  :class:`DecCEM` is the paper's planner.
"""

from . import cma_es, hybrid, ipopt_mpc, scp  # noqa: F401  (registers the solvers)
from .base import SOLVERS, RobotPlan, RobotSolver, make_solver, parse_solver_spec, register
from .cem import CEMSolver, GaussianCEM, cem_maximise
from .dec_cem import DecCEM
from .processes import ProcessTeam
from .team import DecentralisedTeam, RobotAgent

__all__ = ["CEMSolver", "DecCEM", "DecentralisedTeam", "ProcessTeam", "RobotAgent", "GaussianCEM", "RobotPlan", "RobotSolver", "SOLVERS",
           "cem_maximise", "make_solver", "parse_solver_spec", "register"]
