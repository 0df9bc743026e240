"""Sequential convex programming's settings, ``[solvers.scp]``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from escortopt.config_errors import ConfigError
from escortopt.settings import Choice, Integer, Real, Settings, setting

QP_SOLVERS = ("CLARABEL", "OSQP")
SCP_MODELS = ("first", "second")


@dataclass(frozen=True)
class Scp(Settings):
    """Sequential convex programming (solvers.scp): trust region and convergence."""

    SECTION: ClassVar[str] = "solvers.scp"

    max_iter: int = setting(50, Integer(1, 100_000))
    """SCP iterations per round; reaching it is a failure."""
    sharpness: float = setting(2.0, Real(0, 1e6, lo_open=True))
    """The escorts' smooth range indicator, 1/m (as solvers.ipopt.sharpness)."""
    model: str = setting("second", Choice(SCP_MODELS))
    """'second' (saddle-free Newton: the Hessian's curvature magnitude) or 'first' (a
    proximal linear model)."""
    mu: float = setting(1e-6, Real(0, 1e6, lo_open=True))
    """Relative curvature floor of the second-order model; proximal weight of the first."""
    rho_init: float = setting(0.5, Real(0, 1e6, lo_open=True))
    """Initial trust region (inf-norm), as a fraction of each control's half-range (0.3
    rad/s for the unicycle)."""
    rho_min: float = setting(1e-5 / 0.6, Real(0, 1e6, lo_open=True))
    """Converged when the trust region falls below this fraction of the half-range."""
    rho_max: float = setting(2.0, Real(0, 1e6, lo_open=True))
    """Largest trust region, fraction of the half-range (2: the whole box)."""
    step_tol: float = setting(1e-6 / 0.6, Real(0, 1e6, lo_open=True))
    """Converged when an accepted step (inf-norm, fraction of the half-range) is smaller."""
    pred_tol: float = setting(1e-9, Real(0, 1e6, lo_open=True))
    """Converged when the predicted gain is below this, relative to 1 + |reward|."""
    qp_solver: str = setting("CLARABEL", Choice(QP_SOLVERS))
    """The cvxpy solver of the subproblem: 'CLARABEL' or 'OSQP'."""

    def check(self) -> None:
        if not self.rho_min <= self.rho_init <= self.rho_max:
            raise ConfigError(f"solvers.scp.rho_init must be in [rho_min, rho_max] = [{self.rho_min:g}, "
                              f"{self.rho_max:g}], got {self.rho_init:g}")
