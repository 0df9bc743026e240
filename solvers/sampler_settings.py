"""The sampling planners' settings: ``[solvers.cma_es]``, ``[solvers.icem]``, ``[solvers.mppi]``
and ``[solvers.predictive_sampling]``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from escortopt.config_errors import ConfigError
from escortopt.settings import Choice, Flag, Integer, Real, Settings, setting

SAMPLER_ACTIONS = ("best", "mean")
"""solvers.icem.action's choices."""


@dataclass(frozen=True)
class CmaEs(Settings):
    """CMA-ES (solvers.cma_es, the ``cma`` package)."""

    SECTION: ClassVar[str] = "solvers.cma_es"

    budget: int | None = setting(None, Integer(1, 10**9, optional=True))
    """Reward evaluations per round; unset: CEM's budget, solvers.cem.samples x iterations."""
    popsize: int | None = setting(None, Integer(2, 10**6, optional=True))
    """Population size; unset: cma's default 4 + 3 ln(T nu)."""
    tolfun: float = setting(1e-10, Real(0, 1e6))
    """cma's tolfun stop."""


@dataclass(frozen=True)
class Icem(Settings):
    """iCEM (solvers.icem; Pinneri et al. 2020): CEM with colored noise, a decaying
    population, kept and shifted elites, momentum and the best sample executed.  The
    defaults are the paper's except where a field says otherwise."""

    SECTION: ClassVar[str] = "solvers.icem"

    samples: int = setting(200, Integer(2, 1_000_000))
    """Population of the first iteration of a step. Chosen: Dec-CEM's solvers.cem.samples, so
    the two start every step from populations of the same size."""
    elites: int = setting(10, Integer(1, 100_000))
    """Best samples the Gaussian is refitted to (paper: 10)."""
    iterations: int = setting(3, Integer(1, 10_000))
    """Iterations per communication round (paper: 3 per step)."""
    decay: float = setting(1.25, Real(1, 100))
    """gamma: each iteration's population is the previous one divided by this, and never
    below 2 x elites (paper: 1.25): the population follows the shrinking std."""
    keep_fraction: float = setting(0.3, Real(0, 1))
    """xi: the fraction of the elites carried into the next iteration and, shifted by one
    step, into the next step's first iteration (paper: 0.3; all of them would collapse the
    variance of the first iteration)."""
    keep_elites: bool = setting(True, Flag())
    """Carry the best keep_fraction of an iteration's elites into the next (paper: on)."""
    shift_elites: bool = setting(True, Flag())
    """Carry the best keep_fraction of a step's final elites into the next step's first
    iteration, advanced by one step with a fresh last control (paper: on)."""
    momentum: float = setting(0.1, Real(0, 1, hi_open=True))
    """alpha: the refitted mean and std keep this weight of their previous values (paper: 0.1)."""
    beta: float = setting(2.0, Real(0, 10))
    """Exponent of the noise's power spectrum 1/f^beta along the horizon (0: white).
    Chosen: the paper's range for low-frequency control is 2-3.5, and turn-rate and
    steering plans are low-frequency; 2 is brown noise."""
    init_std: float = setting(0.5, Real(0, 1e6, lo_open=True))
    """Standard deviation every step starts from, as a fraction of each control's
    half-range (paper: 0.5)."""
    add_mean: bool = setting(True, Flag())
    """Put the mean among the samples of every round's last iteration (paper: on, last
    iteration only), so the distribution broadcast has been scored."""
    action: str = setting("best", Choice(SAMPLER_ACTIONS))
    """Plan executed: 'best' (the best sample of the last iteration, paper) or 'mean' (the
    Gaussian's mean, as Dec-CEM's default)."""
    broadcast_std: float = setting(0.0, Real(0, 1e6))
    """Floor of the std broadcast with the mean, as a fraction of each control's
    half-range (0: its own std, as every stored study ran).  A test of what an iCEM PA's
    narrow spread does to its escorts (docs/solvers.md)."""

    def check(self) -> None:
        if 2 * self.elites > self.samples:
            raise ConfigError(f"solvers.icem.samples must be at least 2 x elites = {2 * self.elites}, "
                              f"got {self.samples}")


@dataclass(frozen=True)
class Mppi(Settings):
    """MPPI (solvers.mppi; Williams et al. 2017, as pytorch_mppi does it)."""

    SECTION: ClassVar[str] = "solvers.mppi"

    samples: int = setting(200, Integer(1, 1_000_000))
    """Perturbed plans per iteration. Chosen with iterations: Dec-CEM's budget per round
    (solvers.cem.samples x iterations), so the solvers compare at one budget."""
    iterations: int = setting(5, Integer(1, 10_000))
    """Iterations per communication round, each from the plan the last one updated."""
    temperature: float = setting(1.0, Real(0, 1e9, lo_open=True))
    """lambda, in nats of reward: a sample 1 x lambda worse than the best weighs 1/e as
    much (pytorch_mppi's default 1; the rewards are log-probabilities)."""
    noise: float = setting(0.5, Real(0, 1e6, lo_open=True))
    """Standard deviation of the perturbations, as a fraction of each control's half-range.
    Chosen: planner.init_std, the spread Dec-CEM starts every step from."""
    control_cost: float = setting(1.0, Real(0, 1e6))
    """Weight of the control-cost term lambda (U - neutral)^T Sigma^-1 eps in the cost, as
    a multiple of it: 1 is Williams et al.'s and pytorch_mppi's (the plan then tends to
    the mean of N(neutral, Sigma) reweighted by exp(reward / lambda), pulled towards the
    neutral control); 0 drops it (the weighted mean's fixed point is the reward's optimum);
    in between is Williams et al.'s later (1 - alpha)."""


@dataclass(frozen=True)
class PredictiveSampling(Settings):
    """Predictive sampling (solvers.predictive_sampling; MuJoCo MPC's default planner)."""

    SECTION: ClassVar[str] = "solvers.predictive_sampling"

    samples: int = setting(200, Integer(2, 1_000_000))
    """Plans scored per iteration: the nominal and samples - 1 noisy copies. Chosen with
    iterations: Dec-CEM's budget per round (solvers.cem.samples x iterations)."""
    iterations: int = setting(5, Integer(1, 10_000))
    """Iterations per communication round, each from the best plan of the last."""
    noise: float = setting(0.1, Real(0, 1e6, lo_open=True))
    """Standard deviation of the copies' noise, as a fraction of each control's half-range
    (MuJoCo MPC's default sampling_exploration, 0.1 of the half-range)."""
