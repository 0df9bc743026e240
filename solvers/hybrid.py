"""CEM then IPOPT: Dec-CEM finds the basin, IPOPT polishes the elite mean.

In the spirit of CEM-GD (sampling for the global search, gradients for the last digits):
every communication round is Dec-CEM's (:class:`~escortopt.solvers.cem.CEMSolver`); at the end of
the step IPOPT (:class:`~escortopt.solvers.ipopt_mpc.IpoptSolver`) starts from the CEM's elite
mean, with the teammates at their last broadcast means.  The polished plan is kept only
if it scores better on the numpy reference objective (hard indicator, the planner's
estimator, teammates at their means) -- the smooth surrogate IPOPT optimises can disagree
with it -- so the hybrid is never worse than its CEM on that objective.  An IPOPT failure
is not a failure of the hybrid: it falls back to the CEM plan and says so in its stats.

``cem+ilqr`` is the same with control-limited iLQR (:class:`~escortopt.solvers.ilqr.IlqrSolver`,
settings ``[solvers.ilqr]``) as the polish; its stats name it (``ilqr_iterations``,
``ilqr_success``).
"""

from __future__ import annotations

import numpy as np

from escortopt.params import Config
from escortopt.problem import PlanningContext

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register
from .cem import CEMSolver
from .ilqr import IlqrSolver
from .ipopt_mpc import IpoptSolver
from .symbolic_reward import reference_reward


@register("cem+ipopt")
class CEMIpoptSolver(RobotSolver):
    """Dec-CEM rounds, then one IPOPT polish of the elite mean."""

    polisher = "ipopt"
    """The polishing solver's name in the stats (``<name>_iterations``) and the status."""

    def __init__(self, config: Config, rng: np.random.Generator, **ipopt_options):
        super().__init__(config, rng)
        self.cem = CEMSolver(config, rng)
        self.ipopt: IpoptSolver | IlqrSolver = IpoptSolver(config, rng, **ipopt_options)  # [solvers.ipopt]

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.cem.start(ctx, robot, previous)
        self.others: dict[int, Distribution] | None = None

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        self.others = others
        return self.cem.improve(others)

    def finish(self) -> RobotPlan:
        others = self.others
        if others is None:
            raise RuntimeError("finish() before any improve() round")
        cem_plan = self.cem.finish()
        self.ipopt.start(self.ctx, self.robot, None)
        self.ipopt.set_initial_guess(cem_plan.controls)
        self.ipopt.improve(others)
        polished = self.ipopt.finish()
        ref_cem = reference_reward(self.ctx, self.robot, others, cem_plan.controls)
        ref_pol = reference_reward(self.ctx, self.robot, others, polished.controls)
        use_polish = bool(polished.stats.success) and ref_pol > ref_cem
        plan = polished if use_polish else cem_plan
        name = self.polisher
        stats = PlanStats(True, "polished" if use_polish else
                          f"kept CEM plan ({name.upper()}: {polished.stats.status})",
                          cem_plan.stats.iterations + polished.stats.iterations,
                          {**cem_plan.stats.details, f"{name}_iterations": polished.stats.iterations,
                           f"{name}_success": polished.stats.success, "reference_cem": ref_cem,
                           "reference_polished": ref_pol})
        first = plan.controls[0] if use_polish else cem_plan.first
        return RobotPlan(controls=plan.controls.copy(), first=np.array(first, dtype=float),
                         reward=ref_pol if use_polish else ref_cem, stats=stats)


@register("cem+ilqr")
class CEMIlqrSolver(CEMIpoptSolver):
    """Dec-CEM rounds, then one iLQR polish of the elite mean ([solvers.ilqr])."""

    polisher = "ilqr"

    def __init__(self, config: Config, rng: np.random.Generator):
        RobotSolver.__init__(self, config, rng)
        self.cem = CEMSolver(config, rng)
        self.ipopt = IlqrSolver(config, rng)
