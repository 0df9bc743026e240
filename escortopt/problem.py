"""The team and one planning problem, as every solver sees it.

A :class:`Team` lays out the robots of a :class:`~escortopt.params.Config`: principals
first (indices ``0..A-1``), then escorts.  A :class:`PlanningContext` is one receding-
horizon planning problem: every robot's state, the shared belief and the configuration.
``context.objective(r)`` is robot ``r``'s batched reward, the one definition every solver
optimises:

* ``objective.others`` -- the robots whose samples the reward depends on;
* ``objective.condition(others_U)`` -- fix the others' (K, T) control samples and return
  a scorer ``f(U_own: (K, T)) -> (K,)``: own sample k is scored against joint sample k,
  and a single joint sample (1, T) is shared by every own sample (the PA's reward
  ignores the others).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import dynamics, kernels
from .belief import Belief, visit_counts
from .params import Config
from .rewards import EscortScorer, pa_reward
from .satisfaction import gauss_hermite_2d, log_reach

PA, EA = "pa", "ea"


@dataclass(frozen=True)
class Team:
    """Robot layout: roles, speeds and start states."""

    roles: tuple[str, ...]
    speeds: tuple[float, ...]
    starts: np.ndarray  # (R, 3)
    goals: np.ndarray  # (A, 2) one goal per principal

    @classmethod
    def from_config(cls, cfg: Config) -> "Team":
        sc, dyn = cfg.scenario, cfg.dynamics
        A, B = sc.n_principals, cfg.escorts
        offsets = (np.arange(A) - (A - 1) / 2) * sc.principal_spacing
        starts = [(sc.start[0], sc.start[1] + o, sc.start_heading) for o in offsets]
        starts += [(sc.start[0], sc.start[1], sc.start_heading)] * B
        goals = np.array([(sc.goal[0], sc.goal[1] + o) for o in offsets], dtype=float)
        return cls(roles=(PA,) * A + (EA,) * B, speeds=(dyn.pa_speed,) * A + (dyn.ea_speed,) * B,
                   starts=np.array(starts, dtype=float), goals=goals)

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
class PlanningContext:
    """One planning problem: states (R, 3), the shared belief, and who is still active."""

    config: Config
    team: Team
    states: np.ndarray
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

    @property
    def fast(self) -> bool:
        """Whether the compiled kernels (planner.backend = 'numba') are used."""
        return self.config.planner.backend == "numba"

    def positions(self, r: int, U: np.ndarray) -> np.ndarray:
        """Planned positions (K, T, 2) of robot r under controls U (K, T), excluding now."""
        dyn = self.config.dynamics
        if self.fast:
            return kernels.rollout_positions(self.states[r], np.ascontiguousarray(U, dtype=float),
                                             self.team.speeds[r], dyn.dt, dyn.u_max)
        return dynamics.rollout(self.states[r], U, self.team.speeds[r], dyn.dt, dyn.u_max)[:, 1:, :2]

    def objective(self, r: int) -> Objective:
        cfg, team = self.config, self.team
        task, planner = cfg.task, cfg.planner
        belief = self.belief_of(r)
        if team.roles[r] == PA:
            goal = team.goals[r]
            if self.fast:
                mean, var = belief.mean, belief.variance
                if planner.estimator == "closed":
                    def score(U):
                        return kernels.pa_reward(self.positions(r, U), mean, var, goal, task.p_obstacle,
                                                 task.object_radius, task.reach_scale)
                else:
                    Z, logw = gauss_hermite_2d(planner.quadrature_points)

                    def score(U):
                        P = self.positions(r, U)
                        terms = kernels.log_avoid_exact_terms(P[:, None], mean, var, Z, logw, task.p_obstacle,
                                                              task.object_radius)
                        return terms[:, 0].sum(-1) + log_reach(P, goal, task.reach_scale)
                return Objective(r, (), lambda _others: score)

            def condition_pa(_others):
                return lambda U: pa_reward(self.positions(r, U), belief, goal, task.p_obstacle,
                                           task.object_radius, task.reach_scale,
                                           planner.estimator, planner.quadrature_points)
            return Objective(r, (), condition_pa)

        pas = tuple(p for p in team.principals if self.active[p])
        mates = tuple(e for e in team.escorts if e != r)
        needs_pas = cfg.method in ("si", "se")
        others = (pas if needs_pas else ()) + mates

        def build(others_U: dict[int, np.ndarray], K: int) -> EscortScorer:
            if self.fast:  # summed objects-first, (N, K), as the kernels keep them; passed as a (K, N) view
                counts = np.zeros((len(belief.info), K))
                for e in mates:
                    counts += kernels.visit_counts_t(self.positions(e, others_U[e]), belief.mean, cfg.sensor.range)
                counts = counts.T
            else:
                counts = np.zeros((K, len(belief.info)))
                for e in mates:
                    counts += visit_counts(self.positions(e, others_U[e]), belief.mean, cfg.sensor.range)
            if needs_pas and pas:
                pa_P = kernels.stack_positions([self.positions(p, others_U[p]) for p in pas])
            else:
                pa_P = np.zeros((K, 0, cfg.planner.horizon, 2))
            # every own pose lies within speed x horizon of the escort's position
            reach = (*self.states[r, :2], team.speeds[r] * cfg.dynamics.dt * planner.horizon)
            return EscortScorer(cfg.method, belief, pa_P, counts, cfg.sensor.range,
                                cfg.sensor.noise_std, task.p_obstacle, task.object_radius,
                                planner.estimator, planner.quadrature_points, planner.backend, reach)

        def condition_ea(others_U: dict[int, np.ndarray]):
            K = next(iter(others_U.values())).shape[0] if others_U else None
            scorers: dict[int, EscortScorer] = {}

            def score(U: np.ndarray) -> np.ndarray:
                n = U.shape[0]
                if n not in scorers:  # one joint sample per own sample; a single one is shared by all
                    if K not in (None, 1, n):
                        raise ValueError(f"{n} own samples against {K} joint samples of the others")
                    tiled = others_U if K == n else {o: np.repeat(v, n, axis=0) for o, v in others_U.items()}
                    scorers[n] = build(tiled, n)
                return scorers[n](self.positions(r, U))
            return score
        return Objective(r, others, condition_ea)
