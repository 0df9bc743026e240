"""Solvers for the coordinated escort problem (they import only ``escortopt``).

Every solver implements :class:`~escortopt.solvers.base.RobotSolver` for one robot; the team
planner :class:`~escortopt.solvers.team.DecentralisedTeam` gives each robot its solver and couples
them only through the communication channel.  :class:`DecCEM` is the paper's planner;
:class:`CentralisedIpopt` plans every robot in one IPOPT problem, as a baseline.
"""

if __name__ != "escortopt.solvers":  # this folder, imported by its folder's name from the repository's root
    raise ImportError(f"{__name__!r} is the package escortopt.solvers: import it by that name (a second name "
                      "would load each of its modules twice, and their compiled caches under both names)")

from . import cma_es, hybrid, ilqr, ipopt_mpc, samplers, scp  # noqa: F401  (registers the solvers)
from .base import SOLVERS, PlanStats, RobotPlan, RobotSolver, make_solver, parse_solver_spec, register
from .cem import CEMSolver, GaussianCEM, cem_maximise
from .dec_cem import DecCEM
from .joint import CentralisedIpopt
from .processes import ProcessTeam
from .samplers import ICEMSolver, MPPISolver, PredictiveSamplingSolver
from .team import DecentralisedTeam, RobotAgent

CENTRALISED = CentralisedIpopt.name
"""The name that stands for the centralised planner wherever a solver spec is taken."""


def team_planner(spec):
    """The team planner for a solver spec: :class:`CentralisedIpopt` for ``CENTRALISED``,
    else a :class:`DecentralisedTeam` giving each robot the named solver(s)."""
    return CentralisedIpopt() if spec == CENTRALISED else DecentralisedTeam(spec)


__all__ = [
    "CENTRALISED",
    "SOLVERS",
    "CEMSolver",
    "CentralisedIpopt",
    "DecCEM",
    "DecentralisedTeam",
    "GaussianCEM",
    "ICEMSolver",
    "MPPISolver",
    "PlanStats",
    "PredictiveSamplingSolver",
    "ProcessTeam",
    "RobotAgent",
    "RobotPlan",
    "RobotSolver",
    "cem_maximise",
    "make_solver",
    "parse_solver_spec",
    "register",
    "team_planner",
]
