"""What an episode in a moving world shows: the tracking and planning figures a study
records beside an episode's outcome (:func:`episode_metrics`, {} in a static world).

It reads a finished :class:`escortopt.simulation.EpisodeResult` and rebuilds the team of
its configuration, so it sits above the simulation: nothing in the episode imports it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import satisfaction as sat
from .motion import filter_model, moving_avoid_terms, track
from .problem import Team

if TYPE_CHECKING:
    from .simulation import EpisodeResult

REVISIT_GAP = 5
"""Steps without a measurement after which measuring an object again counts as a revisit."""


def episode_metrics(result: EpisodeResult) -> dict:
    """Tracking and planning figures of an episode in a moving world ({} in a static one,
    so its records stay as they were):

    * ``nees_final``: the median over the objects measured at least once of the normalised
      estimation error squared at the last step, |o - mu|^2 / (2 s^2) (Exp(1) per object for
      a consistent belief: a median of ln 2 = 0.69; the belief's own position variance,
      static or motion-aware);
    * ``revisits``: measurements of an object again after REVISIT_GAP steps without one;
    * ``pa_p_avoid_median``, ``pa_p_below_half``: the median over the steps of the PA's
      planned P_avoid under the belief it planned on, and the fraction of steps where it is
      below 1/2 (where SE's entropy reduction is negative for a look that raises it
      towards 1/2)."""
    if not result.true_positions:
        return {}
    counts = np.array(result.object_measurements)  # (steps, N)
    seen = counts.sum(0) > 0
    last = len(result.true_positions) - 1
    err2 = ((result.true_positions[last] - result.belief_mean[last]) ** 2).sum(-1)
    nees = err2 / (2 * result.belief_var[last])
    revisits = 0
    for i in np.nonzero(seen)[0]:
        steps = np.nonzero(counts[:, i])[0]
        revisits += int((np.diff(steps) > REVISIT_GAP).sum())
    p = pa_planned_p_avoid(result)
    return {"nees_final": float(np.median(nees[seen])) if seen.any() else None, "revisits": revisits,
            "pa_p_avoid_median": float(np.median(p)) if len(p) else None,
            "pa_p_below_half": float(np.mean(p < 0.5)) if len(p) else None}


def pa_planned_p_avoid(result: EpisodeResult) -> np.ndarray:
    """The first PA's planned P_avoid at each step (closed form) under the fused belief of that
    step: the time-indexed one of a motion-aware belief, the paper's of a static one.
    Returns (steps,)."""
    cfg = result.config
    team = Team.from_config(cfg)
    pa = team.principals[0]
    model = team.models[pa]
    task, dt, T = cfg.task, cfg.dynamics.dt, cfg.planner.horizon
    out = []
    for k, plan in enumerate(result.plans):
        P = model.positions(result.states[k][pa], np.asarray(plan[pa])[None], dt)[0]
        mean = result.belief_mean[k]
        if result.belief_C:
            tr = track(mean, result.belief_velocity[k], result.belief_C[k], T, dt, *filter_model(cfg))
            lp = moving_avoid_terms(P[None, :T], tr.mean[: len(P)], tr.var[: len(P)], task.p_obstacle,
                                    task.object_radius).sum()
        else:
            lp = float(sat.log_avoid_closed(P[None], mean, result.belief_var[k], task.p_obstacle,
                                            task.object_radius)[0])
        out.append(float(np.exp(lp)))
    return np.array(out)
