"""A centralised baseline: every robot's controls in one IPOPT problem.

The decentralised team (:class:`~solvers.team.DecentralisedTeam`) lets each robot
optimise its own reward against its teammates' broadcast plans.  :class:`CentralisedIpopt`
instead solves, at every step, one NLP over all active robots' turn rates ``U`` (T, R):

    maximise   sum over active PAs a of R_A(U_a)  +  R_E(U_E; X_A(U_A))

with ``R_A`` the PA reward and ``R_E`` the escorts' reward (``method``: SI / SE summed over
the active PAs, evaluated on their planned trajectories ``X_A``, or MI-UCB), both built
from :mod:`escortopt.symbolic` with the smooth range indicator.  Every escort's reward in
the decentralised problem is this same function of all escorts' controls, so ``R_E`` is
counted once.  Unlike in the decentralised team, a PA's plan here also answers to the
escorts' reward (through ``X_A``): the centralised planner may route a PA where its
escorts learn more.  It plans on the fused belief (``context.belief``) and ignores the
communication channel -- it is the all-knowing, all-talking reference.

Per step the NLP is warm-started from every robot's previous plan shifted by one step
(and, for IPOPT's ``warm_start_init_point``, the bound multipliers shifted alike); it is
built once per problem size (method, T, N, active PAs, escorts, estimator) and cached.
A solve that IPOPT does not report as successful, or a non-finite solution, falls back to
the shifted previous plans and is recorded in every robot's statistics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from escortopt import symbolic
from escortopt.comms import Channel
from escortopt.params import Config
from escortopt.problem import PlanningContext, Team
from escortopt.simulation import TeamPlan

from .base import shifted


@dataclass(frozen=True)
class JointKey:
    """The size of a joint problem: escort method ('blind' with no escorts), horizon,
    objects, active PAs, escorts, the PAs' avoid estimator."""

    method: str
    horizon: int
    n_objects: int
    n_principals: int
    n_escorts: int
    estimator: str = "closed"
    points: int = 6


_PARAMS = ("x0", "mean", "variance", "goal", "pa_speed", "ea_speed", "dt", "u_max", "P_O", "r_O", "r_D", "R_S",
           "sigma", "sharpness")


def joint_reward(key: JointKey) -> tuple[ca.SX, ca.SX, ca.SX, dict[str, ca.SX]]:
    """(U (T*R), p, reward expression, parameter symbols by name) of the joint problem;
    U stacks the robots' control columns, active PAs first, then the escorts."""
    T, N, A, B = key.horizon, key.n_objects, key.n_principals, key.n_escorts
    R = A + B
    s = {"x0": ca.SX.sym("x0", 3, R), "mean": ca.SX.sym("mean", 2, N), "variance": ca.SX.sym("variance", N),
         "goal": ca.SX.sym("goal", 2, A)}
    s.update({name: ca.SX.sym(name) for name in _PARAMS[4:]})
    U = ca.SX.sym("U", T, R)
    pa = symbolic.pa_reward(T, N, key.estimator, key.points)
    roll = symbolic.rollout(T)
    expr, X_A = ca.SX(0), []
    for a in range(A):
        expr += pa(x0=s["x0"][:, a], U=U[:, a], mean=s["mean"], variance=s["variance"], goal=s["goal"][:, a],
                   speed=s["pa_speed"], dt=s["dt"], u_max=s["u_max"], P_O=s["P_O"], r_O=s["r_O"],
                   r_D=s["r_D"])["reward"]
        X_A.append(roll(x0=s["x0"][:, a], U=U[:, a], speed=s["pa_speed"], dt=s["dt"], u_max=s["u_max"])["X"][:2, 1:])
    if B:
        escorts = dict(x0_E=s["x0"][:, A:], U_E=U[:, A:], mean=s["mean"], info=1.0 / s["variance"],
                       speed=s["ea_speed"], dt=s["dt"], u_max=s["u_max"], R_S=s["R_S"], sigma=s["sigma"],
                       sharpness=s["sharpness"])
        if key.method == "mi-ucb":
            expr += symbolic.mi_ucb_reward(T, N, B, "smooth")(**escorts)["reward"]
        elif key.method in ("si", "se"):
            f = (symbolic.si_reward if key.method == "si" else symbolic.se_reward)(T, N, B, "smooth")
            for X in X_A:
                expr += f(X_A=X, P_O=s["P_O"], r_O=s["r_O"], **escorts)["reward"]
        else:
            raise ValueError(f"escort method must be 'mi-ucb', 'si' or 'se', got {key.method!r}")
    p = ca.vertcat(*[ca.vec(s[name]) for name in _PARAMS])
    return ca.vec(U), p, expr, s


_NLPSOLS: dict[tuple, ca.Function] = {}


def joint_solver(key: JointKey, options: tuple[tuple[str, Any], ...]) -> ca.Function:
    """The cached ``nlpsol`` minimising -joint reward (IPOPT, expanded SX, exact Hessian)."""
    if (key, options) not in _NLPSOLS:
        U, p, expr, _ = joint_reward(key)
        opts = {"expand": True, "print_time": False, "error_on_fail": False, "ipopt": dict(options)}
        _NLPSOLS[key, options] = ca.nlpsol("ipopt_joint", "ipopt", {"x": U, "p": p, "f": -expr}, opts)
    return _NLPSOLS[key, options]


class CentralisedIpopt:
    """Team planner (a :class:`escortopt.TeamPlanner`) solving one joint IPOPT problem per
    step; see the module docstring.  Options as :class:`~solvers.ipopt_mpc.IpoptSolver`'s."""

    name = "centralised-ipopt"

    def __init__(self, *, max_iter: int = 200, sharpness: float = 2.0, tol: float = 1e-8,
                 ipopt_options: dict[str, Any] | None = None):
        if not (isinstance(max_iter, int) and max_iter >= 0):
            raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
        if not sharpness > 0:
            raise ValueError(f"sharpness must be > 0, got {sharpness!r}")
        self.sharpness = float(sharpness)
        opts = {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": float(tol), "bound_relax_factor": 0.0}
        opts.update(ipopt_options or {})
        self.options = tuple(sorted(opts.items()))

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence, channel: Channel | None = None) -> None:
        """A new episode (the planner is deterministic: the seed and channel are unused)."""
        self.team, self.config = team, config
        self.previous = np.zeros((len(team), config.planner.horizon))
        self.multipliers = np.zeros((len(team), config.planner.horizon))  # of the bounds, for a warm start

    def problem(self, ctx: PlanningContext) -> tuple[JointKey, list[int], np.ndarray]:
        """The step's problem size, the robots it plans (active PAs, then escorts) and its
        parameter vector."""
        cfg, team = self.config, self.team
        pas = [r for r in team.principals if ctx.active[r]]
        robots = pas + list(team.escorts)
        key = JointKey(cfg.method if team.escorts else "blind", cfg.planner.horizon, len(ctx.belief.info), len(pas),
                       len(team.escorts), cfg.planner.estimator, cfg.planner.quadrature_points)
        dyn, task = cfg.dynamics, cfg.task
        goals = team.goals[[team.principals.index(r) for r in pas]].T if pas else np.zeros((2, 0))
        values = [ctx.states[robots].T, ctx.belief.mean.T, ctx.belief.variance, goals, dyn.pa_speed, dyn.ea_speed,
                  dyn.dt, dyn.u_max, task.p_obstacle, task.object_radius, task.reach_scale, cfg.sensor.range,
                  cfg.sensor.noise_std, self.sharpness]
        p = np.concatenate([np.asarray(v, dtype=float).ravel(order="F") for v in values])
        return key, robots, p

    def plan(self, ctx: PlanningContext) -> TeamPlan:
        T, R = self.config.planner.horizon, len(self.team)
        u_max = self.config.dynamics.u_max
        key, robots, p = self.problem(ctx)
        start = np.stack([shifted(self.previous[r], T) for r in robots], axis=1)  # (T, R_active)
        lam = np.stack([shifted(self.multipliers[r], T) for r in robots], axis=1)
        t0 = time.perf_counter()
        status, success, iterations = "no active robot", True, 0
        U = start
        if robots:
            solver = joint_solver(key, self.options)
            sol = solver(x0=start.ravel(order="F"), lam_x0=lam.ravel(order="F"), p=p, lbx=-u_max, ubx=u_max)
            st = solver.stats()
            status, success = str(st.get("return_status", "unknown")), bool(st.get("success", False))
            iterations = int(st.get("iter_count", 0))
            U = np.asarray(sol["x"], dtype=float).reshape((T, len(robots)), order="F")
            lam = np.asarray(sol["lam_x"], dtype=float).reshape((T, len(robots)), order="F")
            if not np.all(np.isfinite(U)):
                status, success = f"non-finite solution ({status})", False
            reward = -float(sol["f"])
        elapsed = time.perf_counter() - t0
        controls, first, stats = np.zeros((R, T)), np.zeros(R), []
        for j, r in enumerate(robots):
            controls[r] = np.clip(U[:, j], -u_max, u_max) if success else start[:, j]
            self.multipliers[r] = lam[:, j] if success else 0.0
        for r in range(R):
            if r not in robots:
                stats.append({"solver": self.name, "success": True, "status": "inactive", "iterations": 0,
                              "time_s": 0.0, "reward": None})
                continue
            st = {"solver": self.name, "success": success, "status": status, "iterations": iterations,
                  "time_s": elapsed, "reward": reward if success and np.isfinite(reward) else None}
            if not success:
                st["fallback"] = "previous plan shifted"
            stats.append(st)
        first = controls[:, 0].copy()
        self.previous = controls.copy()
        return TeamPlan(controls=controls, first=first, stats=stats)
