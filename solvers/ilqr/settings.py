"""iLQR / DDP's settings, ``[solvers.ilqr]``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from escortopt.config_errors import ConfigError
from escortopt.settings import Flag, Integer, Real, Settings, setting


@dataclass(frozen=True)
class Ilqr(Settings):
    """Control-limited iLQR / DDP (solvers.ilqr; Tassa, Mansard and Todorov 2014)."""

    SECTION: ClassVar[str] = "solvers.ilqr"

    max_iter: int = setting(100, Integer(1, 100_000))
    """iLQR iterations per round (backward pass, line search); reaching it is a failure, as
    solvers.ipopt.max_iter.  A warm re-solve of the PA needs about 3-10; 100 leaves room for
    a cold start far from the optimum (the escorts' rewards, with their block-diagonal
    model, converge linearly)."""
    tol: float = setting(1e-6, Real(0, 1, lo_open=True))
    """Converged when the inf-norm of the reward's projected gradient in the controls (each
    scaled by its half-range: nats per half-range) is below tol x (1 + |reward|).  1e-6: the
    reward is then within about 1e-10 relative of its local optimum (the error is the square
    of the gradient's); tighter costs iterations the linear convergence on escort rewards
    makes expensive."""
    ddp: bool = setting(True, Flag())
    """Add the dynamics' second-order terms (V_x . f_xx, f_uu, f_ux: full DDP) to the
    backward pass.  On: the unicycle's position is far from linear in its turn rates over a
    horizon, and Gauss-Newton iLQR (off) ignores that curvature: on the PA of
    tests/test_ilqr.py it had not converged after 100 iterations where DDP takes 7
    (docs/solvers.md)."""
    mu_init: float = setting(0.0, Real(0, 1e12))
    """Initial Levenberg-Marquardt regularisation mu of Q_uu (added as mu I), in the reward's
    units per control unit squared.  0: the warm start (the shifted previous plan) is near
    the optimum, where the unregularised Newton-like step converges fastest; a failed
    backward pass raises it at once to mu_min."""
    mu_min: float = setting(1e-6, Real(0, 1e12, lo_open=True))
    """Smallest nonzero mu; below it mu drops to 0 (Tassa 2012's lambdaMin)."""
    mu_max: float = setting(1e10, Real(0, 1e20, lo_open=True))
    """Largest mu: a backward pass or line search that still fails there is a failure
    (Tassa 2012's lambdaMax)."""
    mu_factor: float = setting(1.6, Real(1, 1e3, lo_open=True))
    """The factor by which mu's growth rate rises after a failure and falls after a success
    (Tassa 2012's lambdaFactor 1.6: quadratic increase, gentle decrease)."""
    line_search_steps: int = setting(11, Integer(1, 1000))
    """Step sizes alpha tried per iteration, 1 down to alpha_min, log-spaced (Tassa's iLQG
    default: 11 from 1 to 1e-3)."""
    alpha_min: float = setting(1e-3, Real(0, 1, lo_open=True))
    """The smallest line-search step (Tassa's iLQG default)."""
    armijo: float = setting(1e-4, Real(0, 1, hi_open=True))
    """A step alpha is accepted when the reward rises by at least armijo x the rise the
    quadratic model predicts (the usual Armijo constant, Nocedal and Wright 2006)."""
    sharpness: float = setting(2.0, Real(0, 1e6, lo_open=True))
    """The escorts' smooth range indicator, 1/m (as solvers.ipopt.sharpness)."""
    state_penalty: float = setting(100.0, Real(0, 1e12, lo_open=True))
    """Weight w of the augmented-Lagrangian term that keeps a model's bounded states (the
    bicycle's speed in [0, v_max]) within their bounds at the nodes, in nats per (state
    unit)^2: the multipliers then make the bound exact; 100 weighs a 0.1 m/s violation as
    1 nat, a few reach steps' worth, so the inner problems stay well scaled."""
    constraint_tol: float = setting(1e-6, Real(0, 1e6, lo_open=True))
    """Largest violation of a state bound accepted (the bicycle's speed, m/s); above it the
    augmented-Lagrangian multipliers are updated and iLQR runs on (within max_iter)."""
    broadcast_std: float = setting(0.0, Real(0, 1e6))
    """Standard deviation an iLQR robot broadcasts with its plan, as a fraction of each
    control's half-range, never below planner.min_std (as solvers.ipopt.broadcast_std)."""

    def check(self) -> None:
        if not self.mu_min <= self.mu_max:
            raise ConfigError(f"solvers.ilqr.mu_max must be >= mu_min = {self.mu_min:g}, got {self.mu_max:g}")

    def alphas(self) -> tuple[float, ...]:
        """The line search's steps, 1 down to alpha_min."""
        n = self.line_search_steps
        return tuple(1.0 if n == 1 else self.alpha_min ** (i / (n - 1)) for i in range(n))
