"""One robot's reward as CasADi functions of its own controls and one parameter vector.

Shared by the gradient solvers (:mod:`solvers.ipopt_mpc`, :mod:`solvers.scp`).  The
reward is built from :mod:`escortopt.symbolic` -- nothing here re-states a model -- with
every input that is not the robot's own controls ``U`` (T,) gathered into one flat
parameter vector ``p``.  A solver is therefore built once per problem *size*
(:class:`RewardKey`) and re-used at every step with new numbers in ``p``.

Roles (rewards maximised):

* PA: ``symbolic.pa_reward(T, N, estimator, points)``; parameters are the PA's state, the
  current belief (mean (2, N), variance (N)), its goal and the model scalars.
* EA: ``symbolic.mi_ucb_reward`` / ``si_reward`` / ``se_reward`` ``(T, N, B, 'smooth')``:
  this escort's controls are column 0 of ``U_E`` (T, B), the teammates'
  broadcast means are the other columns (parameters), every escort's state is a column of
  ``x0_E`` (3, B).  SI and SE are summed over the active PAs; each PA's trajectory
  ``X_A`` (2, T) is the rollout of its broadcast mean from its current state
  (certainty-equivalent: one PA trajectory, not samples).  The symbolic escort rewards use
  the closed-form avoid probability whatever ``planner.estimator`` says.

The smooth indicator's ``sharpness`` (1/m) is a parameter.  The rollout's clip to
``u_max`` is kept (the parameter is ``u_max``); the solvers bound ``U`` to the same box,
so the clip is inactive at every point they evaluate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Mapping

import casadi as ca
import numpy as np

from escortopt import symbolic
from escortopt.problem import PA, PlanningContext

Layout = tuple[tuple[str, tuple[int, int]], ...]


@dataclass(frozen=True)
class RewardKey:
    """Everything that fixes the SIZE of a robot's reward graph (not its numbers).

    method: 'pa' for a principal, else the escort method 'mi-ucb' | 'si' | 'se';
    horizon T; n_objects N; n_escorts B (escorts only, else 0); n_principals A (the active
    PAs in an SI/SE reward, else 0); estimator and points (the PA's avoid estimator).
    """

    method: str
    horizon: int
    n_objects: int
    n_escorts: int = 0
    n_principals: int = 0
    estimator: str = "closed"
    points: int = 6


@dataclass(frozen=True)
class ParametrisedReward:
    """reward(U (T), p (n_p)) -> scalar, its gradient and Hessian in U, and the layout of p.

    ``U`` and ``p`` are the SX symbols and ``expr`` the SX reward expression (for building
    an ``nlpsol``); ``layout`` names the blocks of ``p`` in order, each with its (rows,
    cols) shape, stored column-major as CasADi does.
    """

    key: RewardKey
    U: ca.SX
    p: ca.SX
    expr: ca.SX
    layout: Layout
    reward: ca.Function  # (U, p) -> reward
    gradient: ca.Function  # (U, p) -> (reward, gradient (T))
    hessian: ca.Function  # (U, p) -> hessian (T, T)

    @property
    def n_params(self) -> int:
        return int(self.p.numel())

    def pack(self, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """The flat parameter vector (n_p,) from one value per layout block."""
        parts = []
        for name, shape in self.layout:
            v = np.asarray(values[name], dtype=float)
            if v.size != shape[0] * shape[1]:
                raise ValueError(f"parameter {name!r} must have {shape[0]}x{shape[1]} entries, got shape {v.shape}")
            parts.append(v.reshape(shape).ravel(order="F"))
        return np.concatenate(parts) if parts else np.zeros(0)

    def value(self, U: np.ndarray, p: np.ndarray) -> float:
        """reward at U (T,) with parameters p (n_p,)."""
        return float(self.reward(U, p))


_SCALARS_PA = ("speed", "dt", "u_max", "P_O", "r_O", "r_D")
_SCALARS_EA = ("speed", "dt", "u_max", "R_S", "sigma")


def _layout(key: RewardKey) -> Layout:
    T, N, B, A = key.horizon, key.n_objects, key.n_escorts, key.n_principals
    if key.method == "pa":
        return (("x0", (3, 1)), ("mean", (2, N)), ("variance", (N, 1)), ("goal", (2, 1)),
                *((s, (1, 1)) for s in _SCALARS_PA))
    blocks: list[tuple[str, tuple[int, int]]] = []
    if key.method in ("si", "se"):
        blocks.append(("X_A", (2, T * A)))
    blocks += [("x0_E", (3, B)), ("U_mates", (T, B - 1)), ("mean", (2, N)), ("info", (N, 1)),
               *((s, (1, 1)) for s in _SCALARS_EA)]
    if key.method in ("si", "se"):
        blocks += [("P_O", (1, 1)), ("r_O", (1, 1))]
    blocks.append(("sharpness", (1, 1)))
    return tuple(blocks)


@lru_cache(maxsize=None)
def parametrised_reward(key: RewardKey) -> ParametrisedReward:
    """Build (once per key) the robot's reward as SX functions of (U, p)."""
    if key.method not in ("pa", "mi-ucb", "si", "se"):
        raise ValueError(f"method must be 'pa', 'mi-ucb', 'si' or 'se', got {key.method!r}")
    if key.method != "pa" and key.n_escorts < 1:
        raise ValueError(f"an escort reward needs n_escorts >= 1, got {key.n_escorts}")
    T = key.horizon
    layout = _layout(key)
    U = ca.SX.sym("U", T)
    syms = {name: ca.SX.sym(name, *shape) for name, shape in layout}
    p = ca.vertcat(*[ca.vec(s) for s in syms.values()]) if syms else ca.SX(0, 1)
    if key.method == "pa":
        f = symbolic.pa_reward(T, key.n_objects, key.estimator, key.points)
        expr = f(x0=syms["x0"], U=U, mean=syms["mean"], variance=syms["variance"], goal=syms["goal"],
                 **{s: syms[s] for s in _SCALARS_PA})["reward"]
    else:
        expr = _escort_expr(key, syms, U)
    grad = ca.gradient(expr, U)
    hess = ca.jacobian(grad, U)
    return ParametrisedReward(
        key=key, U=U, p=p, expr=expr, layout=layout,
        reward=ca.Function("reward", [U, p], [expr], ["U", "p"], ["reward"]),
        gradient=ca.Function("reward_gradient", [U, p], [expr, grad], ["U", "p"], ["reward", "gradient"]),
        hessian=ca.Function("reward_hessian", [U, p], [hess], ["U", "p"], ["hessian"]))


def _escort_expr(key: RewardKey, s: dict[str, ca.SX], U: ca.SX) -> ca.SX:
    """``symbolic.{mi_ucb,si,se}_reward(T, N, B, 'smooth')`` with this escort's controls as
    column 0 of U_E; SI and SE summed over the active PAs."""
    T, N, B = key.horizon, key.n_objects, key.n_escorts
    common = dict(x0_E=s["x0_E"], U_E=ca.horzcat(U, s["U_mates"]), mean=s["mean"], info=s["info"],
                  sharpness=s["sharpness"], **{name: s[name] for name in _SCALARS_EA})
    if key.method == "mi-ucb":
        return symbolic.mi_ucb_reward(T, N, B, "smooth")(**common)["reward"]
    f = (symbolic.si_reward if key.method == "si" else symbolic.se_reward)(T, N, B, "smooth")
    expr = ca.SX(0)
    for a in range(key.n_principals):  # the sum over the active PAs
        expr += f(X_A=s["X_A"][:, a * T:(a + 1) * T], P_O=s["P_O"], r_O=s["r_O"], **common)["reward"]
    # the escorts' predicted information is the same in every PA's term: share it
    return ca.cse(expr) if key.n_principals > 1 else expr


def reward_key(ctx: PlanningContext, robot: int) -> RewardKey:
    """The size of robot ``robot``'s reward in this planning problem."""
    cfg, team = ctx.config, ctx.team
    T, N = cfg.planner.horizon, len(ctx.belief_of(robot).info)
    if team.roles[robot] == PA:
        return RewardKey("pa", T, N, estimator=cfg.planner.estimator, points=cfg.planner.quadrature_points)
    A = len(_active_principals(ctx)) if cfg.method in ("si", "se") else 0
    return RewardKey(cfg.method, T, N, n_escorts=len(team.escorts), n_principals=A)


def _active_principals(ctx: PlanningContext) -> list[int]:
    return [r for r in ctx.team.principals if ctx.active[r]]


def _mates(ctx: PlanningContext, robot: int) -> list[int]:
    return [e for e in ctx.team.escorts if e != robot]


def reward_values(ctx: PlanningContext, robot: int, others: Mapping[int, tuple[np.ndarray, np.ndarray]],
                  sharpness: float) -> dict[str, np.ndarray | float]:
    """The numbers of every parameter block of robot ``robot``'s reward.

    others: teammate -> broadcast (mean (T,), std (T,)); only the means are used (a
    teammate's plan is taken to be its mean).  Returns block name -> value in the shape of
    :func:`parametrised_reward`'s layout.
    """
    cfg, team = ctx.config, ctx.team
    dyn, task, sensor = cfg.dynamics, cfg.task, cfg.sensor
    T = cfg.planner.horizon
    belief = ctx.belief_of(robot)
    mean_cols = belief.mean.T  # (2, N)
    if team.roles[robot] == PA:
        goal = team.goals[team.principals.index(robot)]
        return dict(x0=ctx.states[robot], mean=mean_cols, variance=belief.variance, goal=goal,
                    speed=team.speeds[robot], dt=dyn.dt, u_max=dyn.u_max, P_O=task.p_obstacle,
                    r_O=task.object_radius, r_D=task.reach_scale)
    mates = _mates(ctx, robot)
    values: dict[str, np.ndarray | float] = dict(
        x0_E=np.stack([ctx.states[e] for e in [robot, *mates]], axis=1),  # (3, B), own column first
        U_mates=np.stack([np.asarray(others[e][0], float) for e in mates], axis=1) if mates else np.zeros((T, 0)),
        mean=mean_cols, info=belief.info, speed=team.speeds[robot], dt=dyn.dt, u_max=dyn.u_max,
        R_S=sensor.range, sigma=sensor.noise_std, sharpness=sharpness)
    if cfg.method in ("si", "se"):
        pas = _active_principals(ctx)
        X = [ctx.positions(a, np.asarray(others[a][0], float)[None])[0].T for a in pas]  # each (2, T)
        values.update(X_A=np.concatenate(X, axis=1) if X else np.zeros((2, 0)),
                      P_O=task.p_obstacle, r_O=task.object_radius)
    return values


def reference_reward(ctx: PlanningContext, robot: int, others: Mapping[int, tuple[np.ndarray, np.ndarray]],
                     U: np.ndarray) -> float:
    """The numpy reference objective (hard indicator, ``planner.estimator``) at U (T,),
    with each teammate at its broadcast mean: the value every solver is scored on."""
    objective = ctx.objective(robot)
    fixed = {o: np.asarray(others[o][0], float)[None] for o in objective.others}
    return float(objective.condition(fixed)(np.asarray(U, float)[None])[0])
