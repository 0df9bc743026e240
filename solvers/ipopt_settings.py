"""The IPOPT MPC's settings, ``[solvers.ipopt]`` (also read by the cem+ipopt polish and the
centralised planner)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from escortopt.settings import Flag, Integer, Real, Settings, setting


@dataclass(frozen=True)
class Ipopt(Settings):
    """IPOPT MPC (escortopt.solvers.ipopt_mpc, the cem+ipopt polish and the centralised planner)."""

    SECTION: ClassVar[str] = "solvers.ipopt"

    max_iter: int = setting(100, Integer(1, 100_000))
    """IPOPT iterations per solve; reaching it is a failure (the previous plan is applied)."""
    centralised_max_iter: int = setting(200, Integer(1, 100_000))
    """The centralised planner's iteration limit (its problem has every robot's controls)."""
    tol: float = setting(1e-8, Real(0, 1, lo_open=True))
    """IPOPT's convergence tolerance (its default)."""
    sharpness: float = setting(2.0, Real(0, 1e6, lo_open=True))
    """The escorts' smooth range indicator logistic(sharpness (R_S^2 - d^2) / (2 R_S)), 1/m:
    2/m rises from 0.12 to 0.88 between 11 m and 9 m of the mean."""
    warm_start: bool = setting(False, Flag())
    """IPOPT's own warm start from the previous solution and bound multipliers (mu_init
    1e-8, warm_start_init_point, pushes 1e-9): faster re-solves near the last plan; off
    by default (IPOPT's defaults, as every stored study ran)."""
    restarts: int = setting(0, Integer(0, 10_000))
    """Extra starts per solve of the IPOPT MPC besides its shifted previous plan: the best
    ``restarts`` of solvers.cem.samples control sequences drawn from Dec-CEM's first
    distribution N(neutral, planner.init_std), scored on the reference objective with the
    teammates at their broadcast means; the best successful local optimum (on the reward
    IPOPT maximises) is kept.  0: one start (as every stored study ran).  A remedy for a
    local solver that stays in its previous basin (docs/solvers.md)."""
    broadcast_std: float = setting(0.0, Real(0, 1e6))
    """Standard deviation an IPOPT robot broadcasts with its plan, as a fraction of each
    control's half-range, never below planner.min_std (0: that floor, as every stored study
    ran).  The teammates sample its plan from it: a wider one makes the escorts plan for
    the paths near the PA's plan too, as Dec-CEM's PA spread (about 0.25 after its first
    round) does."""

    def options(self, max_iter: int | None = None) -> dict[str, Any]:
        """The IPOPT options these settings mean."""
        opts: dict[str, Any] = {"print_level": 0, "sb": "yes", "max_iter": self.max_iter if max_iter is None
                                else max_iter, "tol": float(self.tol),
                                # iterates stay inside the box, where a rollout's own clip is inactive
                                "bound_relax_factor": 0.0}
        if self.warm_start:
            opts.update(WARM_IPOPT)
        return opts


WARM_IPOPT = {"mu_init": 1e-8, "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
              "warm_start_mult_bound_push": 1e-9, "warm_start_slack_bound_push": 1e-9}
"""IPOPT options for a start point near the solution (``solvers.ipopt.warm_start``): a
small initial barrier parameter and IPOPT's own warm start with the previous bound
multipliers."""
