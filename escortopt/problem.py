"""The team and one planning problem, as every solver sees it.

A :class:`Team` lays out the robots of a :class:`~escortopt.params.Config`: principals
first (indices ``0..A-1``), then escorts.  A :class:`PlanningContext` is one receding-
horizon planning problem: every robot's state, the shared belief and the configuration.
``context.objective(r)`` is robot ``r``'s batched reward, the one definition every solver
optimises:

* ``objective.others`` -- the robots whose samples the reward depends on;
* ``objective.condition(others_U)`` -- fix the others' (K, T, nu) control samples and
  return a scorer ``f(U_own: (K, T, nu)) -> (K,)``: own sample k is scored against joint
  sample k, and a single joint sample (1, T, nu) is shared by every own sample (the PA's
  reward ignores the others).

What a reward depends on (the belief, the goal, the active principals, the mates) is
derived once, by :meth:`PlanningContext.problem`, for every solver.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import credit, kernels, motion
from . import satisfaction as sat
from .backend import Backend
from .backend import backend as get_backend
from .belief import Belief
from .methods import EA, PA, needs_principals
from .params import Config
from .rewards import EscortModel, EscortScorer, MovingEscortScorer
from .robots import RobotModel, robot_model


@dataclass(frozen=True)
class Team:
    """Robot layout: roles, motion models (one per robot, chosen per role in
    ``[robots]``), start states (each of its model's size) and the principals' goals."""

    roles: tuple[str, ...]
    models: tuple[RobotModel, ...]
    starts: tuple[np.ndarray, ...]
    goals: np.ndarray  # (A, 2) one goal per principal

    @classmethod
    def from_config(cls, cfg: Config) -> Team:
        sc = cfg.scenario
        A, B = sc.n_principals, cfg.escorts
        pa, ea = robot_model(cfg.robots.pa), robot_model(cfg.robots.ea)
        offsets = (np.arange(A) - (A - 1) / 2) * sc.principal_spacing
        starts = [pa.start(sc.start[0], sc.start[1] + o, sc.start_heading) for o in offsets]
        starts += [ea.start(sc.start[0], sc.start[1], sc.start_heading) for _ in range(B)]
        goals = np.array([(sc.goal[0], sc.goal[1] + o) for o in offsets], dtype=float)
        return cls(roles=(PA,) * A + (EA,) * B, models=(pa,) * A + (ea,) * B, starts=tuple(starts), goals=goals)

    @property
    def principals(self) -> list[int]:
        return [r for r, role in enumerate(self.roles) if role == PA]

    @property
    def escorts(self) -> list[int]:
        return [r for r, role in enumerate(self.roles) if role == EA]

    def __len__(self) -> int:
        return len(self.roles)


@dataclass(frozen=True)
class Objective:
    """Robot ``robot``'s batched reward; see the module docstring."""

    robot: int
    others: tuple[int, ...]
    condition: Callable[[dict[int, np.ndarray]], Callable[[np.ndarray], np.ndarray]]


@dataclass(frozen=True)
class RobotProblem:
    """What robot ``robot``'s reward depends on in one planning problem, derived once
    (:meth:`PlanningContext.problem`) for every solver: the sampler's objective, the
    gradient solvers' parameters and the centralised problem all read it here."""

    robot: int
    role: str
    belief: Belief
    goal: np.ndarray | None
    """The principal's goal (2,); None for an escort."""
    principals: tuple[int, ...]
    """The active principals an escort's SI / SE reward sums over (empty for MI-UCB and PAs)."""
    mates: tuple[int, ...]
    """The other escorts (their planned measurements enter an escort's prediction)."""

    @property
    def others(self) -> tuple[int, ...]:
        """The robots whose planned controls this reward depends on."""
        return self.principals + self.mates


@dataclass(frozen=True)
class PlanningContext:
    """One planning problem: every robot's state (each (nx,) of its model), the shared
    belief, and who is still active."""

    config: Config
    team: Team
    states: tuple[np.ndarray, ...]
    belief: Belief
    active: tuple[bool, ...]
    """A principal that has reached its goal is inactive: it stops and drops out of the
    escorts' rewards."""
    beliefs: tuple[Belief, ...] | None = None
    """Each robot's own belief (what it has been told); None: every robot plans on
    ``belief``."""

    def belief_of(self, r: int) -> Belief:
        """The belief robot r plans on."""
        return self.belief if self.beliefs is None else self.beliefs[r]

    @cached_property
    def backend(self) -> Backend:
        """The backend of this problem (``planner.backend``), chosen once."""
        return get_backend(self.config.planner.backend)

    @property
    def fast(self) -> bool:
        """Whether the compiled kernels (planner.backend = 'numba') are used (the robots'
        compiled rollouts too)."""
        return self.backend.compiled

    def positions(self, r: int, U: np.ndarray) -> np.ndarray:
        """Planned positions (K, T, 2) of robot r under controls U (K, T, nu), excluding now."""
        return self.team.models[r].positions(self.states[r], U, self.config.dynamics.dt, self.fast)

    @property
    def active_principals(self) -> tuple[int, ...]:
        """The principals still planning (not yet at their goals)."""
        return tuple(p for p in self.team.principals if self.active[p])

    def problem(self, r: int) -> RobotProblem:
        """Robot r's reward inputs (see :class:`RobotProblem`)."""
        team = self.team
        if team.roles[r] == PA:
            escorts = tuple(team.escorts) if self.config.planner.pa_counts_on_escorts else ()
            return RobotProblem(r, PA, self.belief_of(r), team.goals[team.principals.index(r)], (), escorts)
        pas = self.active_principals if needs_principals(self.config.method) else ()
        return RobotProblem(r, EA, self.belief_of(r), None, pas, tuple(e for e in team.escorts if e != r))

    def objective(self, r: int) -> Objective:
        """Robot r's reward."""
        problem = self.problem(r)
        if problem.role == PA:
            if problem.mates:  # a PA that counts on its escorts' looks
                return Objective(r, problem.mates, lambda others_U: self._counting_pa_score(problem, others_U))
            score = self._pa_score(problem)
            return Objective(r, (), lambda _others: score)
        return Objective(r, problem.others, lambda others_U: EscortScore(self, problem, others_U))

    def tracked(self, belief: Belief) -> bool:
        """Whether the rewards on ``belief`` are time-indexed, on its :meth:`track`: a
        motion-aware belief, or any belief under causal credit (docs/model.md, When
        information arrives)."""
        return belief.moving or self.config.planner.look_credit == "causal"

    def track(self, belief: Belief) -> motion.Track:
        """A motion-aware belief's prediction over the horizon (docs/model.md, Moving
        objects); a static belief's, held (:func:`escortopt.credit.static_track`)."""
        cfg = self.config
        if not belief.moving:
            return credit.static_track(belief.mean, belief.info, cfg.planner.horizon, cfg.dynamics.dt)
        return motion.track(belief.mean, *belief.kinematics, cfg.planner.horizon, cfg.dynamics.dt,
                            *motion.filter_model(cfg))

    def _pa_score(self, problem: RobotProblem) -> Callable[[np.ndarray], np.ndarray]:
        """The PA's reward f(U (K, T, nu)) -> (K,), on the estimator and backend chosen (a
        full-covariance belief, ``belief.negative_information``, with its covariances; a
        motion-aware one with its track)."""
        task, planner, r = self.config.task, self.config.planner, problem.robot
        if self.tracked(problem.belief):
            moving = self.backend.pa_reward_moving(self.track(problem.belief), problem.goal, task.p_obstacle,
                                                   task.object_radius, task.reach_scale)
            return lambda U: moving(self.positions(r, U))
        reward = self.backend.pa_reward(problem.belief, problem.goal, task.p_obstacle, task.object_radius,
                                        task.reach_scale, planner.estimator, planner.quadrature_points)
        return lambda U: reward(self.positions(r, U))

    def counted_variance(self, problem: RobotProblem, plans: dict[int, np.ndarray],
                         hedge_plans: dict[int, np.ndarray] | None = None) -> np.ndarray:
        """The variance (K, T, N) a PA that counts on its escorts plans with
        (:func:`escortopt.credit.counted_variance`): the causal variance of the looks of the
        escorts' controls ``plans`` (K, T, nu) each (row k of every escort together), hedged
        over ``hedge_plans`` (M, T, nu) each (default: the plans themselves)."""
        cfg = self.config
        tr = self.track(problem.belief)

        def looks(U: dict[int, np.ndarray]) -> np.ndarray:
            if self.fast:  # the compiled counts are (N, T, K)
                return np.sum([np.transpose(kernels.look_counts_moving(self.positions(e, U[e]), tr.mean,
                                                                       cfg.sensor.range), (2, 1, 0))
                               for e in problem.mates], axis=0, dtype=float)
            return np.sum([motion.look_counts(self.positions(e, U[e]), tr.mean, cfg.sensor.range)
                           for e in problem.mates], axis=0)

        counts = looks(plans)
        share = cfg.planner.look_hedge
        hedge = looks(hedge_plans) if share > 0 and hedge_plans is not None else None
        return credit.counted_variance(tr, counts, cfg.sensor.noise_std**2, cfg.planner.look_lead, share, hedge,
                                       kernels.causal_pairs if self.fast else None)

    def _counting_pa_score(self, problem: RobotProblem, others_U: dict[int, np.ndarray]):
        """The PA's reward f(U (K, T, nu)) -> (K,) counting on the escorts' joint samples
        ``others_U`` (K, T, nu) each: own sample k against joint sample k (or every own
        sample against one)."""
        task, r = self.config.task, problem.robot
        tr = self.track(problem.belief)
        var = self.counted_variance(problem, others_U)

        def score(U: np.ndarray) -> np.ndarray:
            P = self.positions(r, U)
            if self.fast:
                avoid = kernels.avoid_per_sample(P, tr.mean, var, task.p_obstacle, task.object_radius)
            else:
                avoid = motion.moving_avoid_terms(P, tr.mean, var, task.p_obstacle, task.object_radius).sum(-1)
            return avoid + sat.log_reach(P, problem.goal, task.reach_scale)
        return score

    def _escort_scorer(self, problem: RobotProblem, others_U: dict[int, np.ndarray],
                       K: int) -> EscortScorer | MovingEscortScorer:
        """The escort reward against K fixed joint samples of the others (K, T, nu) each."""
        cfg, planner = self.config, self.config.planner
        belief = problem.belief
        if self.tracked(belief):
            return self._moving_scorer(problem, others_U, K)
        if planner.prediction == "detection":
            counts = self._mates_looks(problem, others_U, K)
        else:
            counts = np.zeros((len(belief.info), K)).T  # (K, N), objects-first in memory as the kernels' counts
            for e in problem.mates:
                counts += self.backend.visit_counts(self.positions(e, others_U[e]), belief.mean, cfg.sensor.range)
        if problem.principals:
            pa_P = kernels.stack_positions([self.positions(p, others_U[p]) for p in problem.principals])
        else:
            pa_P = np.zeros((K, 0, planner.horizon, 2))
        r = problem.robot
        reach = (*self.states[r][:2], self.team.models[r].reach(self.states[r], planner.horizon, cfg.dynamics.dt))
        model = EscortModel.from_config(cfg, (len(problem.mates) + 1) * planner.horizon)
        return EscortScorer(cfg.method, belief, pa_P, counts, model, self.backend, reach)

    def _moving_scorer(self, problem: RobotProblem, others_U: dict[int, np.ndarray], K: int) -> MovingEscortScorer:
        """The escort reward on a motion-aware belief (docs/model.md, Moving objects)."""
        cfg, planner = self.config, self.config.planner
        tr = self.track(problem.belief)
        counts = None
        for e in problem.mates:
            looks = self.backend.look_counts(self.positions(e, others_U[e]), tr, cfg.sensor.range)
            counts = looks if counts is None else counts + looks
        if problem.principals:
            pa_P = kernels.stack_positions([self.positions(p, others_U[p]) for p in problem.principals])
        else:
            pa_P = np.zeros((K, 0, planner.horizon, 2))
        model = EscortModel.from_config(cfg, (len(problem.mates) + 1) * planner.horizon)
        return MovingEscortScorer(cfg.method, tr, pa_P, counts, model, self.backend)

    def _mates_looks(self, problem: RobotProblem, others_U: dict[int, np.ndarray], K: int):
        """The other escorts' summed detection-aware terms (log_miss, detections), (K, N)
        each (escortopt.prediction.escort_looks), for K joint samples."""
        cfg, belief = self.config, problem.belief
        N = len(belief.info)
        std = np.sqrt(1.0 / belief.info)
        lm, det = np.zeros((K, N)), np.zeros((K, N))
        for e in problem.mates:
            a, b = self.backend.looks(self.positions(e, others_U[e]), belief.mean, std, cfg.sensor.range,
                                      cfg.sensor.detection_probability)
            lm += a
            det += b
        return lm, det


class EscortScore:
    """An escort's reward against fixed joint samples of the others (``others_U``, (K, T,
    nu) each): called with own controls U (n, T, nu) it scores own sample k against joint
    sample k (n = K), or every own sample against a single joint sample (K = 1); the
    scorer for each n is built once, on its first call.

    :meth:`first` is the same reward against the first k joint samples, as conditioning
    on ``{o: J[:k]}`` gives it, bit for bit; where this one's scorer is built and has the
    shortcut (:meth:`escortopt.rewards.EscortScorer.first`) it is derived from it, not
    built again (a sampler re-scoring its plan against the round's first joint sample,
    as MPPI does, then costs a slice, not a second scorer)."""

    def __init__(self, ctx: PlanningContext, problem: RobotProblem, others_U: dict[int, np.ndarray]):
        self.ctx, self.problem, self.others_U = ctx, problem, others_U
        self.K = next(iter(others_U.values())).shape[0] if others_U else None
        self.scorers: dict[int, EscortScorer | MovingEscortScorer] = {}

    def __call__(self, U: np.ndarray) -> np.ndarray:
        n, K = U.shape[0], self.K
        if n not in self.scorers:
            if K not in (None, 1, n):
                raise ValueError(f"{n} own samples against {K} joint samples of the others")
            tiled = self.others_U if K == n else {o: np.repeat(v, n, axis=0) for o, v in self.others_U.items()}
            self.scorers[n] = self.ctx._escort_scorer(self.problem, tiled, n)
        return self.scorers[n](self.ctx.positions(self.problem.robot, U))

    def first(self, k: int) -> EscortScore:
        """The reward against the first ``k`` joint samples (see the class docstring)."""
        sub = EscortScore(self.ctx, self.problem, {o: J[:k] for o, J in self.others_U.items()})
        built = self.scorers.get(self.K) if self.K is not None and k < self.K else None
        derived = built.first(k) if isinstance(built, EscortScorer) else None
        if derived is not None:
            sub.scorers[k] = derived
        return sub
