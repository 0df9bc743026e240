"""Dec-CEM's settings, ``[solvers.cem]`` (registered under that name in pyproject.toml's
entry points, group ``escortopt.solver_settings``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from escortopt.settings import Choice, Flag, Integer, Settings, setting

ACTIONS = ("mean", "sample")
"""solvers.cem.action's choices."""


@dataclass(frozen=True)
class Cem(Settings):
    """Dec-CEM's settings (solvers.cem; the paper's planner, and the default solver).  Its
    initial spread and its early stop are the team's: planner.init_std, planner.min_std."""

    SECTION: ClassVar[str] = "solvers.cem"

    samples: int = setting(200, Integer(2, 1_000_000))
    """K, control sequences sampled per CEM iteration (a prototype's value: 200)."""
    elites: int = setting(20, Integer(2, "samples"))
    """N_e, best samples kept to refit the Gaussian (top-N_e, as the paper's code: 10%)."""
    iterations: int = setting(5, Integer(1, 10_000))
    """CEM iterations per communication round."""
    warm_start: bool = setting(False, Flag())
    """Start each step from the previous elite mean shifted by one step (an allowed
    option) instead of the paper's N(0, sigma_0^2) (sigma_0: planner.init_std). Off by default: a warm-started
    escort stays in the basin of its previous plan and cannot answer a teammate that
    already covers it (tests/test_coordination.py); the std is always reset to planner.init_std."""
    action: str = setting("mean", Choice(ACTIONS))
    """Applied control: 'mean' (elite mean, an allowed option) or 'sample' (paper)."""
    escort_samples: int | None = setting(None, Integer(2, 1_000_000, optional=True))
    """K of the escorts' CEMs, where it differs from the principals' (None: samples, as in
    the paper, where every robot samples alike).  Each robot scores its own samples against
    as many joint samples of its teammates, so the robots' budgets need not match; the
    detection-aware prediction costs in the escorts' rewards, so this is its price's knob."""
    escort_elites: int | None = setting(None, Integer(2, lambda s: s.budget(True)[0], optional=True))
    """N_e of the escorts' CEMs (None: elites, or with escort_samples set, the same fraction
    of it, rounded, at least 2)."""

    def budget(self, escort: bool) -> tuple[int, int]:
        """(samples, elites) of a principal's CEM (escort False) or an escort's."""
        if not escort or (self.escort_samples is None and self.escort_elites is None):
            return self.samples, self.elites
        samples = self.samples if self.escort_samples is None else self.escort_samples
        if self.escort_elites is not None:
            return samples, self.escort_elites
        return samples, max(2, min(samples, round(self.elites * samples / self.samples)))
