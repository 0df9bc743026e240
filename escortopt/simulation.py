"""The closed-loop episode: true objects, measurements, shared belief, plan, act.

Each step: every escort measures the TRUE objects in range; the measurements update the
shared belief; every robot plans (through a :class:`TeamPlanner`, injected so this
package never depends on a solver); the first control of each plan is applied; time
advances.  A PA *collides* when the arc it sweeps during a step passes within the
collision radius of a true object (checked exactly along the arc), *reaches* when the arc
passes within the goal radius; the episode ends on a collision, when every PA has
reached, or at the time limit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from . import dynamics
from .belief import Belief
from .params import Config
from .problem import PA, PlanningContext, Team
from .sensor import Measurements, measure

OUTCOMES = ("reached", "collided", "timeout")


@dataclass
class TeamPlan:
    """What a team planner returns for one step.

    controls: (R, T) each robot's planned turn rates; first: (R,) the controls to apply;
    stats: one dict per robot (at least 'success', 'time_s', 'iterations', 'reward').
    """

    controls: np.ndarray
    first: np.ndarray
    stats: list[dict[str, Any]]


class TeamPlanner(Protocol):
    """Anything that plans for the whole team, one receding-horizon step at a time."""

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence) -> None: ...

    def plan(self, context: PlanningContext) -> TeamPlan: ...


def environment(cfg: Config) -> tuple[np.ndarray, Belief]:
    """True objects (N, 2) and prior belief of the environment with ``cfg.seed``.

    Depends on the seed and the scenario only, never on the method or the team, so every
    method meets the same environment.
    """
    sc = cfg.scenario
    env_seed, = np.random.SeedSequence(cfg.seed).spawn(1)
    rng = np.random.default_rng(env_seed)
    if sc.objects is not None:
        objects = np.array(sc.objects, dtype=float).reshape(-1, 2)
    else:
        lo, hi = sc.object_region
        objects = rng.uniform(lo, hi, size=(sc.n_objects, 2))
    return objects, Belief.prior(objects, sc.prior_variance, rng)


@dataclass
class EpisodeResult:
    """Everything an episode produced; :meth:`to_dict` is the ``episode.json`` content."""

    config: Config
    outcome: str
    pa_outcomes: list[str]
    time_to_goal: float | None
    min_clearance: float
    objects: np.ndarray
    times: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)  # per step (R, 3), before acting
    controls: list[np.ndarray] = field(default_factory=list)  # per step (R,)
    plans: list[np.ndarray] = field(default_factory=list)  # per step (R, T)
    belief_mean: list[np.ndarray] = field(default_factory=list)  # per step (N, 2)
    belief_var: list[np.ndarray] = field(default_factory=list)  # per step (N,)
    n_measurements: list[int] = field(default_factory=list)
    plan_stats: list[list[dict[str, Any]]] = field(default_factory=list)
    final_poses: np.ndarray | None = None
    information_gain: float = 0.0
    wall_time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        plan_time = np.array([[s["time_s"] for s in step] for step in self.plan_stats]) \
            if self.plan_stats else np.zeros((0, 0))
        cfg = self.config
        return {
            "method": cfg.method,
            "escorts": cfg.escorts,
            "seed": cfg.seed,
            "outcome": self.outcome,
            "pa_outcomes": self.pa_outcomes,
            "time_to_goal": self.time_to_goal,
            "min_clearance": self.min_clearance if math.isfinite(self.min_clearance) else None,
            "information_gain": self.information_gain,
            "steps": len(self.times),
            "wall_time_s": self.wall_time_s,
            "planning_time_s": {
                "per_step_per_robot": plan_time.tolist(),
                "median_per_robot": np.median(plan_time, axis=0).tolist() if plan_time.size else [],
            },
            "solver_failures": int(sum(not s.get("success", True) for st in self.plan_stats for s in st)),
            "parameters": cfg.to_dict(),
            "roles": list(Team.from_config(cfg).roles),
            "record": {
                "true_objects": self.objects.tolist(),
                "time": self.times,
                "poses": [p.tolist() for p in self.poses],
                "final_poses": None if self.final_poses is None else self.final_poses.tolist(),
                "controls": [u.tolist() for u in self.controls],
                "plans": [p.tolist() for p in self.plans],
                "belief_mean": [m.tolist() for m in self.belief_mean],
                "belief_var": [v.tolist() for v in self.belief_var],
                "n_measurements": self.n_measurements,
                "plan_stats": self.plan_stats,
            },
        }


def run_episode(cfg: Config, planner: TeamPlanner,
                on_step: Callable[[int, int], None] | None = None) -> EpisodeResult:
    """Run one closed-loop episode. ``on_step(step, n_steps)`` is called after each step."""
    t_start = time.perf_counter()
    team = Team.from_config(cfg)
    dyn, task, sensor = cfg.dynamics, cfg.task, cfg.sensor
    objects, belief = environment(cfg)
    prior = belief
    _, noise_seed, planner_seed = np.random.SeedSequence(cfg.seed).spawn(3)
    noise_rng = np.random.default_rng(noise_seed)
    planner.reset(team, cfg, planner_seed)

    pas, eas = team.principals, team.escorts
    states = team.starts.copy()
    status = ["active"] * len(pas)  # active | reached | collided
    time_to_goal: list[float | None] = [None] * len(pas)
    clearance = math.inf
    n_steps = int(math.ceil(task.time_limit / dyn.dt - 1e-9))
    result = EpisodeResult(config=cfg, outcome="timeout", pa_outcomes=[], time_to_goal=None,
                           min_clearance=math.inf, objects=objects)

    for k in range(n_steps):
        t = k * dyn.dt
        meas = measure(states[eas, :2], objects, sensor.range, sensor.noise_std, noise_rng) \
            if eas else Measurements.empty()
        belief = belief.update(meas, sensor.noise_std)
        active = tuple(status[j] == "active" for j in range(len(pas))) + (True,) * len(eas)
        ctx = PlanningContext(config=cfg, team=team, states=states.copy(), belief=belief, active=active)
        plan = planner.plan(ctx)
        u = np.clip(np.nan_to_num(np.asarray(plan.first, float)), -dyn.u_max, dyn.u_max)

        result.times.append(t)
        result.poses.append(states.copy())
        result.controls.append(u.copy())
        result.plans.append(np.asarray(plan.controls, float).copy())
        result.belief_mean.append(belief.mean.copy())
        result.belief_var.append(belief.variance.copy())
        result.n_measurements.append(len(meas))
        result.plan_stats.append(plan.stats)

        new_states = states.copy()
        for j, r in enumerate(pas):
            if status[j] != "active":
                continue
            d_obj = dynamics.min_distance_along_step(states[r], u[r], team.speeds[r], dyn.dt, dyn.u_max, objects)
            if len(d_obj):
                clearance = min(clearance, float(d_obj.min()))
            d_goal = dynamics.min_distance_along_step(states[r], u[r], team.speeds[r], dyn.dt, dyn.u_max,
                                                      team.goals[j:j + 1])[0]
            new_states[r] = dynamics.step(states[r], u[r], team.speeds[r], dyn.dt, dyn.u_max)
            if len(d_obj) and d_obj.min() < task.collision_radius:
                status[j] = "collided"
            elif d_goal < task.goal_radius:
                status[j] = "reached"
                time_to_goal[j] = t + dyn.dt
        for r in eas:
            new_states[r] = dynamics.step(states[r], u[r], team.speeds[r], dyn.dt, dyn.u_max)
        states = new_states
        if on_step is not None:
            on_step(k, n_steps)
        if "collided" in status or all(s == "reached" for s in status):
            break

    result.final_poses = states
    result.pa_outcomes = [s if s != "active" else "timeout" for s in status]
    if "collided" in status:
        result.outcome = "collided"
    elif all(s == "reached" for s in status):
        result.outcome = "reached"
        result.time_to_goal = max(time_to_goal)  # type: ignore[type-var]
    result.min_clearance = clearance
    result.information_gain = prior.information_gain(belief)
    result.wall_time_s = time.perf_counter() - t_start
    return result
