"""The closed-loop episode: true objects, measurements, beliefs, plan, act.

Each step: every escort measures the TRUE objects in range and broadcasts its batch on
the :class:`~escortopt.comms.Channel` (the measurement exchange); every robot folds into
its OWN belief the batches delivered to it (its own at once, the others' as the channel
delivers them: at once, later, or never) as one batch in sender order; every robot plans
(through a :class:`TeamPlanner`, injected so this package never depends on a solver) on
its own belief, exchanging distributions over the same channel; the first control of
each plan is applied; time advances.  With the default synchronous, lossless channel
every robot holds the same belief, the one built from all measurements.

A PA *collides* when the arc it sweeps during a step passes within the collision radius
of a true object (checked exactly along the arc), *reaches* when the arc passes within
the goal radius; the episode ends on a collision, when every PA has reached, or at the
time limit.  A PA's start or goal closer than the collision radius to a true object is
surely not what was meant (the PA collides at its first step): the episode warns
(:class:`ScenarioWarning`, :func:`scenario_warnings`) and runs as asked.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .belief import Belief
from .comms import Channel
from .motion import ObjectMotion, filter_model, moving_clearance, stationary_velocity_variance, velocity_prior_variance
from .params import Config, ConfigError
from .problem import PlanningContext, Team
from .provenance import versions
from .sensor import Measurements, measure

OUTCOMES = ("reached", "collided", "timeout")


class NonFiniteState(ConfigError):
    """A robot's step returned a state with a NaN or an infinity: the episode stops there
    (there is no pose to judge or to plan from).  The message names the robot's config
    section, the robot, the step and the state.  It is a :class:`ConfigError`: the step
    comes from the config (a user's CasADi robot; the built-in models stay finite), so
    ``escortopt run`` reports it as one line with exit status 2, and a study records the run
    as an error."""


@dataclass
class TeamPlan:
    """What a team planner returns for one step.

    controls: each robot's planned controls (T, nu) of its model; first: each robot's
    control (nu,) to apply now; stats: one dict per robot (at least 'success', 'time_s',
    'iterations', 'reward').
    """

    controls: list[np.ndarray]
    first: list[np.ndarray]
    stats: list[dict[str, Any]]


class TeamPlanner(Protocol):
    """Anything that plans for the whole team, one receding-horizon step at a time.

    ``reset`` gets the channel the robots must talk through (the episode's, which also
    carries the measurements)."""

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence,
              channel: Channel | None = None) -> None: ...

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


class ScenarioWarning(UserWarning):
    """A PA starts or ends inside a true object (within task.collision_radius)."""


SECONDS_PER_OBJECT = 1.8e-4
"""Planning time per object, per robot and per step (s): the slope of Dec-CEM's step time
against ``scenario.n_objects`` at the default settings (2 escorts) on a 2-core machine,
0.72 s, 3.1 s and 10.9 s a step at 1,000, 5,000 and 20,000 objects, close to linear."""

SLOW_EPISODE = 600.0
"""An estimated episode time (s) above which :func:`scenario_warnings` warns."""


def episode_time_estimate(cfg: Config, n_objects: int | None = None) -> float:
    """A rough episode time (s) from the object count alone: ``SECONDS_PER_OBJECT`` x
    objects x robots x steps (``task.time_limit / dynamics.dt``, the longest episode)."""
    n = cfg.scenario.n_objects if n_objects is None else n_objects
    robots = cfg.scenario.n_principals + cfg.escorts
    return SECONDS_PER_OBJECT * n * robots * cfg.task.time_limit / cfg.dynamics.dt


def scenario_warnings(cfg: Config, objects: np.ndarray | None = None) -> list[str]:
    """One sentence for each PA start or goal closer than ``task.collision_radius`` to a
    true object (the collision check's own ``d < r``), naming the nearest such object,
    and one when so many objects make the episode's estimated time
    (:func:`episode_time_estimate`) longer than ``SLOW_EPISODE``.

    objects: the true objects (N, 2), by default those of ``environment(cfg)``.  The PAs
    are named by index (``PA 0``, ...) when there are several."""
    if objects is None:
        objects = environment(cfg)[0]
    objects = np.asarray(objects, dtype=float).reshape(-1, 2)
    out = []
    estimate = episode_time_estimate(cfg, len(objects))
    if estimate > SLOW_EPISODE:
        out.append(f"{len(objects)} objects: the episode may take about {estimate / 60:.0f} min "
                   f"(about {SECONDS_PER_OBJECT * 1e3:g} ms per object, robot and step on a 2-core machine, "
                   f"up to {cfg.task.time_limit / cfg.dynamics.dt:g} steps); fewer objects or a shorter "
                   "task.time_limit finish sooner")
    if not len(objects):
        return out
    team, r = Team.from_config(cfg), cfg.task.collision_radius
    several = cfg.scenario.n_principals > 1
    given = cfg.scenario.objects is not None
    for j, pa in enumerate(team.principals):
        for what, point in (("start", team.starts[pa][:2]), ("goal", team.goals[j])):
            d = np.linalg.norm(objects - point, axis=1)
            i = int(np.argmin(d))
            if d[i] < r:
                name = f"PA {j}'s {what}" if several else f"scenario.{what}"
                obj = f"scenario.objects[{i}]" if given else f"true object {i}"
                out.append(f"{name} ({point[0]:g}, {point[1]:g}) is {d[i]:.2f} m from {obj} at "
                           f"({objects[i, 0]:g}, {objects[i, 1]:g}), inside task.collision_radius = {r:g} m"
                           + (": the PA collides at its first step" if what == "start" else ""))
    return out


@dataclass
class EpisodeResult:
    """Everything an episode produced; :meth:`to_dict` is the ``episode.json`` content (JSON:
    a NaN or infinity in the record, such as the speed of a robot that has none, is null)."""

    config: Config
    outcome: str
    pa_outcomes: list[str]
    time_to_goal: float | None
    min_clearance: float
    objects: np.ndarray
    times: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)  # per step (R, 3): x, y, heading, before acting
    speeds: list[np.ndarray] = field(default_factory=list)  # per step (R,), m/s, before acting
    states: list[list[np.ndarray]] = field(default_factory=list)  # per step, each robot's full state (nx,)
    controls: list[list[np.ndarray]] = field(default_factory=list)  # per step, each robot's applied (nu,)
    plans: list[list[np.ndarray]] = field(default_factory=list)  # per step, each robot's plan (T, nu)
    belief_mean: list[np.ndarray] = field(default_factory=list)  # per step (N, 2)
    belief_var: list[np.ndarray] = field(default_factory=list)  # per step (N,)
    n_measurements: list[int] = field(default_factory=list)
    object_measurements: list[np.ndarray] = field(default_factory=list)  # per step (N,): measurements of each object
    true_positions: list[np.ndarray] = field(default_factory=list)  # per step (N, 2), moving worlds only
    true_velocity: list[np.ndarray] = field(default_factory=list)  # per step (N, 2), moving worlds only
    final_true_positions: np.ndarray | None = None  # (N, 2) at the end of the last step, moving worlds only
    final_true_velocity: np.ndarray | None = None  # (N, 2) likewise
    belief_velocity: list[np.ndarray] = field(default_factory=list)  # per step (N, 2), motion-aware beliefs only
    belief_C: list[np.ndarray] = field(default_factory=list)  # per step (N, 3) (c_pp, c_pv, c_vv), motion-aware only
    robot_belief_var: list[np.ndarray] = field(default_factory=list)  # per step (R, N), lossy channels only
    channel_stats: dict[str, int] = field(default_factory=dict)
    plan_stats: list[list[dict[str, Any]]] = field(default_factory=list)
    final_poses: np.ndarray | None = None
    final_states: list[np.ndarray] | None = None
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
            "channel": self.channel_stats,
            "parameters": cfg.to_dict(),
            "versions": versions(),
            "roles": list(Team.from_config(cfg).roles),
            "robots": [m.describe() for m in Team.from_config(cfg).models],
            "record": _json_safe({  # JSON: an unknown speed (a CasADi robot's without one) is null
                "true_objects": self.objects.tolist(),
                "time": self.times,
                "poses": [p.tolist() for p in self.poses],
                "speeds": [v.tolist() for v in self.speeds],
                "states": [[x.tolist() for x in step] for step in self.states],
                "final_poses": None if self.final_poses is None else self.final_poses.tolist(),
                "final_states": None if self.final_states is None else [x.tolist() for x in self.final_states],
                "controls": [[u.tolist() for u in step] for step in self.controls],
                "plans": [[p.tolist() for p in step] for step in self.plans],
                "belief_mean": [m.tolist() for m in self.belief_mean],
                "belief_var": [v.tolist() for v in self.belief_var],
                "n_measurements": self.n_measurements,
                "object_measurements": [c.tolist() for c in self.object_measurements],
                "robot_belief_var": [v.tolist() for v in self.robot_belief_var],
                **({"true_positions": [p.tolist() for p in self.true_positions],
                    "true_velocity": [v.tolist() for v in self.true_velocity],
                    "final_true_positions": _listed(self.final_true_positions),
                    "final_true_velocity": _listed(self.final_true_velocity)} if self.true_positions else {}),
                **({"belief_velocity": [v.tolist() for v in self.belief_velocity],
                    "belief_C": [c.tolist() for c in self.belief_C]} if self.belief_C else {}),
                "plan_stats": self.plan_stats,
            }),
        }


def _listed(a: np.ndarray | None) -> list | None:
    return None if a is None else a.tolist()


def run_episode(cfg: Config, planner: TeamPlanner,
                on_step: Callable[[int, int], None] | None = None) -> EpisodeResult:
    """Run one closed-loop episode. ``on_step(step, n_steps)`` is called after each step."""
    t_start = time.perf_counter()
    team = Team.from_config(cfg)
    objects, belief = environment(cfg)
    for message in scenario_warnings(cfg, objects):
        warnings.warn(message, ScenarioWarning, stacklevel=2)
    # a fifth stream for the objects' motion: the first four are those of a static world
    _, noise_seed, planner_seed, channel_seed, motion_seed = np.random.SeedSequence(cfg.seed).spawn(5)
    noise_rng = np.random.default_rng(noise_seed)
    channel = Channel(len(team), cfg.comms, np.random.default_rng(channel_seed))
    truth = ObjectMotion.from_config(cfg, objects, np.random.default_rng(motion_seed))
    if cfg.moving_belief:
        velocity_variance = (stationary_velocity_variance(cfg.objects.v_rms) if cfg.belief_motion == "ou"
                             else velocity_prior_variance(cfg.objects.v_obj))
        belief = Belief.moving_prior(belief, velocity_variance)
    planner.reset(team, cfg, planner_seed, channel)
    try:
        return _run(cfg, planner, on_step, team, truth, belief, noise_rng, channel, t_start)
    finally:
        close = getattr(planner, "close", None)
        if close is not None:
            close()


def _run(cfg: Config, planner: TeamPlanner, on_step, team: Team, truth: ObjectMotion, belief: Belief,
         noise_rng: np.random.Generator, channel: Channel, t_start: float) -> EpisodeResult:
    """The episode's loop (run_episode sets it up and always closes the planner)."""
    objects = truth.position.copy()  # where the objects are now (they stay there in a static world)
    dyn, task, sensor = cfg.dynamics, cfg.task, cfg.sensor
    observing = (sensor.noise_std, sensor.range, sensor.detection_probability, cfg.belief.negative_information)
    prior = belief
    pas, eas = team.principals, team.escorts
    models = team.models
    states = [x.copy() for x in team.starts]
    beliefs = [belief] * len(team)  # each robot's own; `belief` is the fused one (all measurements)
    status = ["active"] * len(pas)  # active | reached | collided
    time_to_goal: list[float | None] = [None] * len(pas)
    clearance = math.inf
    n_steps = math.ceil(task.time_limit / dyn.dt - 1e-9)
    result = EpisodeResult(config=cfg, outcome="timeout", pa_outcomes=[], time_to_goal=None,
                           min_clearance=math.inf, objects=objects.copy())
    q, a = filter_model(cfg)  # the motion-aware belief's model
    edge = cfg.scenario.map_size if cfg.belief.edge_reflection else None

    for k in range(n_steps):
        t = k * dyn.dt
        if k > 0 and belief.moving:  # the motion-aware beliefs move on to now
            belief = belief.predict(dyn.dt, q, a, edge)
            beliefs = [b.predict(dyn.dt, q, a, edge) for b in beliefs]
        channel.set_positions(_positions(states))
        own = {}  # each escort's batch of this step
        for b in eas:
            m = measure(states[b][None, :2], objects, sensor.range, sensor.noise_std, noise_rng,
                        sensor.detection_probability)
            own[b] = dataclasses.replace(m, sensor=np.full(len(m), b), looks=np.array([[b, *states[b][:2]]]))
            channel.broadcast(b, own[b], kind="meas")
        channel.end_round()  # the measurement exchange
        for r in range(len(team)):
            batches = dict(channel.collect(r))
            if r in own:
                batches[r] = own[r]
            beliefs[r] = beliefs[r].observe(_concat([batches[s] for s in sorted(batches)]), *observing)
        meas = _concat([own[b] for b in eas])
        belief = belief.observe(meas, *observing)
        active = tuple(status[j] == "active" for j in range(len(pas))) + (True,) * len(eas)
        ctx = PlanningContext(config=cfg, team=team, states=tuple(x.copy() for x in states), belief=belief,
                              active=active, beliefs=tuple(beliefs))
        plan = planner.plan(ctx)
        # the team planners already replace a non-finite plan by the previous one; a
        # TeamPlanner of your own that returns NaN gets the neutral control (0), not a crash
        u = [m.clip(np.nan_to_num(np.asarray(f, float).reshape(m.nu))) for m, f in zip(models, plan.first, strict=True)]

        if not cfg.comms.perfect:
            result.robot_belief_var.append(np.array([b.variance for b in beliefs]))
        result.times.append(t)
        result.poses.append(_poses(states))
        result.speeds.append(np.array([m.speed(x) for m, x in zip(models, states, strict=True)]))
        result.states.append([x.copy() for x in states])
        result.controls.append([x.copy() for x in u])
        result.plans.append([np.asarray(c, float).reshape(-1, m.nu).copy()
                             for m, c in zip(models, plan.controls, strict=True)])
        result.belief_mean.append(belief.mean.copy())
        result.belief_var.append(belief.variance.copy())
        result.n_measurements.append(len(meas))
        result.object_measurements.append(np.bincount(meas.index, minlength=len(objects)))
        result.plan_stats.append(plan.stats)
        if truth.moving:
            result.true_positions.append(objects.copy())
            result.true_velocity.append(truth.velocity.copy())
        if belief.moving:
            velocity, C = belief.kinematics
            result.belief_velocity.append(velocity.copy())
            result.belief_C.append(C.copy())

        if truth.moving:  # the objects' segments of this step (pursuers head for the active PAs)
            targets = np.array([states[r][:2] for j, r in enumerate(pas) if status[j] == "active"]).reshape(-1, 2)
            before, after = truth.step(dyn.dt, targets)
        new_states = list(states)
        for j, r in enumerate(pas):
            if status[j] != "active":
                continue
            if truth.moving:
                d_obj = moving_clearance(step_path(models[r], states[r], u[r]), before, after, dyn.dt,
                                         task.collision_radius)
            else:
                d_obj = models[r].clearance(states[r], u[r], dyn.dt, objects)
            if len(d_obj):
                clearance = min(clearance, float(d_obj.min()))
            d_goal = models[r].clearance(states[r], u[r], dyn.dt, team.goals[j:j + 1])[0]
            new_states[r] = models[r].step(states[r], u[r], dyn.dt)
            if len(d_obj) and d_obj.min() < task.collision_radius:
                status[j] = "collided"
            elif d_goal < task.goal_radius:
                status[j] = "reached"
                time_to_goal[j] = t + dyn.dt
        for r in eas:
            new_states[r] = models[r].step(states[r], u[r], dyn.dt)
        for r, x in enumerate(new_states):
            if not np.isfinite(x).all():
                raise _non_finite(cfg, team, r, k, t, states[r], u[r], x)
        states = new_states
        if truth.moving:
            objects = after
        if on_step is not None:
            on_step(k, n_steps)
        if "collided" in status or all(s == "reached" for s in status):
            break

    result.final_poses = _poses(states)
    result.final_states = [x.copy() for x in states]
    if truth.moving:  # where the last step left the objects: the step that decided the outcome ends here
        result.final_true_positions, result.final_true_velocity = objects.copy(), truth.velocity.copy()
    result.pa_outcomes = [s if s != "active" else "timeout" for s in status]
    if "collided" in status:
        result.outcome = "collided"
    elif all(s == "reached" for s in status):
        result.outcome = "reached"
        result.time_to_goal = max(time_to_goal)  # type: ignore[type-var]
    result.min_clearance = clearance
    result.information_gain = prior.information_gain(belief)
    result.channel_stats = channel.stats()
    result.wall_time_s = time.perf_counter() - t_start
    return result


def _non_finite(cfg: Config, team: Team, r: int, k: int, t: float, state, u, new) -> NonFiniteState:
    """The error of robot r's step k (at time t) from ``state`` under ``u`` to the non-finite ``new``."""
    role = team.roles[r]
    spec = getattr(cfg.robots, role)
    where = f"robots.{role}.step_file {spec.step_file!r}" if spec.model == "casadi" else f"robots.{role}"

    def show(x) -> str:
        return "[" + ", ".join(f"{v:.6g}" for v in np.asarray(x, float).ravel()) + "]"

    return NonFiniteState(f"{where} must give finite states: robot {r} ({role}) at step {k} (t = {t:g} s) went "
                          f"from {show(state)} under the control {show(u)} to the non-finite state {show(new)}")


def _json_safe(value):
    """Plain data with every NaN and infinity replaced by None (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def step_path(model, state: np.ndarray, u: np.ndarray):
    """s (M,) -> (M, 2): the robot's positions s after the start of a step, the control held
    (its model's exact step, so on its arc)."""
    return lambda s: np.array([model.step(state, u, float(t))[:2] if t > 0 else state[:2] for t in s])


def _positions(states: list[np.ndarray]) -> np.ndarray:
    """(R, 2) positions of the robots' states."""
    return np.array([x[:2] for x in states], dtype=float)


def _poses(states: list[np.ndarray]) -> np.ndarray:
    """(R, 3) poses (x, y, heading) of the robots' states."""
    return np.array([x[:3] for x in states], dtype=float)


def _concat(batches: list[Measurements]) -> Measurements:
    """One batch of several, in the given order."""
    if not batches:
        return Measurements.empty()
    return Measurements(index=np.concatenate([m.index for m in batches]),
                        value=np.concatenate([m.value for m in batches]),
                        sensor=np.concatenate([m.sensor for m in batches]),
                        looks=np.concatenate([np.reshape(m.looks, (-1, 3)) for m in batches]))
