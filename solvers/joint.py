"""A centralised baseline: every robot's controls in one IPOPT problem.

The decentralised team (:class:`~escortopt.solvers.team.DecentralisedTeam`) lets each robot
optimise its own reward against its teammates' broadcast plans.  :class:`CentralisedIpopt`
instead solves, at every step, one NLP over all active robots' controls (each (T, nu) of
its model, the models' state bounds at the nodes as constraints):

    maximise   sum over active PAs a of R_A(U_a)  +  R_E(U_E; X_A(U_A))

with ``R_A`` the PA reward and ``R_E`` the escorts' reward (``method``: SI / SE summed over
the active PAs, evaluated on their planned trajectories ``X_A``, or MI-UCB), both built
from :mod:`escortopt.symbolic` with the smooth range indicator.  Every escort's reward in
the decentralised problem is this same function of all escorts' controls, so ``R_E`` is
counted once.  As there, ``planner.prediction = 'detection'`` predicts the escorts'
information with :func:`escortopt.symbolic.detection_info_expr` (two more parameters,
``p_D`` and ``max_looks`` = escorts x horizon), and on a full-covariance belief
(``belief.negative_information``) the PAs' rewards are the closed form on the full
covariances (parameter ``covariance`` (3, N) in place of ``variance``; whatever
``planner.estimator`` says) while the escorts' use the isotropic equivalent ``info``
(a parameter then); the prediction is written in its ``'smooth'`` form
(:data:`escortopt.symbolic.FORMS`, as in :class:`~escortopt.solvers.symbolic_reward.RewardKey`).
On a motion-aware belief (docs/model.md, Moving objects; ``belief.moving``) the PAs' rewards are
:func:`escortopt.symbolic.pa_reward_moving_expr` and the escorts'
:func:`escortopt.symbolic.moving_escort_reward_expr`, with the parameters ``mean_t``
(2, N*T), ``var_t`` (N, T), ``C`` (3, N) and ``q`` in place of ``mean`` and ``variance``
(the belief's track, as in :mod:`escortopt.solvers.symbolic_reward`).
Unlike in the decentralised team, a PA's plan here also answers to the escorts' reward
(through ``X_A``): the centralised planner may route a PA where its escorts learn more.
It plans on the fused belief (``context.belief``) and ignores the communication channel
-- it is the all-knowing, all-talking reference.

Per step the NLP is warm-started from every robot's previous plan shifted by one step
(and, for IPOPT's ``warm_start_init_point``, the bound multipliers shifted alike); it is
built once per problem size (method, T, N, active PAs, escorts, estimator) and cached.
A solve that IPOPT does not report as successful, or a non-finite solution, falls back to
the shifted previous plans and is recorded in every robot's statistics.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from escortopt import symbolic
from escortopt.comms import Channel
from escortopt.methods import BLIND
from escortopt.params import Config
from escortopt.problem import PlanningContext, Team
from escortopt.robots import RobotModel, Unicycle, robot_model
from escortopt.simulation import TeamPlan

from .base import shifted
from .ipopt_mpc import _shift_multipliers
from .symbolic_reward import BoundedCache, covariance_rows, model_key, unvec, vec


@dataclass(frozen=True)
class JointKey:
    """The size of a joint problem: escort method ('blind' with no escorts), horizon,
    objects, active PAs, escorts, the PAs' avoid estimator, the two roles' models
    (their :func:`~escortopt.solvers.symbolic_reward.model_key`; the models themselves ride along),
    the escorts' prediction ('mean' | 'detection'), whether the belief has full
    covariances and whether it is motion-aware (docs/model.md, Moving objects)."""

    method: str
    horizon: int
    n_objects: int
    n_principals: int
    n_escorts: int
    estimator: str = "closed"
    points: int = 6
    pa_key: str = ""
    ea_key: str = ""
    pa_model: RobotModel = field(default_factory=lambda: Unicycle(2.0, 0.6), compare=False)
    ea_model: RobotModel = field(default_factory=lambda: Unicycle(4.0, 0.6), compare=False)
    prediction: str = "mean"
    full_covariance: bool = False
    detection_form: str = "smooth"
    """How the detection-aware prediction is written (as RewardKey.detection_form)."""
    moving: bool = False
    credit: str = "smoothed"
    """The escorts' look credit (planner.look_credit) and its lead."""
    lead: int = 0
    counting: bool = False
    """The PAs count on the escorts' looks (planner.pa_counts_on_escorts): their var_t is the
    causal variance the escorts' planned looks leave (no hedge: one joint plan)."""


_PARAMS = ("x0_A", "x0_E", "mean", "variance", "goal", "dt", "pa_model", "ea_model", "P_O", "r_O", "r_D", "R_S",
           "sigma", "sharpness")
"""The parameter blocks of the paper's problem (mean prediction, isotropic belief), in order."""


def joint_params(key: JointKey) -> tuple[str, ...]:
    """The parameter blocks of the joint problem, in order: :data:`_PARAMS`, with
    ``covariance`` (3, N) and ``info`` (N) in place of ``variance`` on a full-covariance
    belief, ``mean_t``, ``var_t``, ``C``, ``q`` in place of ``mean`` and ``variance`` on a
    motion-aware one, and ``p_D``, ``max_looks`` appended with the detection-aware
    prediction."""
    names = list(_PARAMS)
    if key.moving:
        i = names.index("mean")
        names[i:i + 2] = ["mean_t", "var_t", "C", "q", "a"]
    if key.full_covariance:
        i = names.index("variance")
        names[i:i + 1] = ["covariance", "info"]
    if key.prediction == "detection":
        names += ["p_D", "max_looks"]
    return tuple(names)


@dataclass(frozen=True)
class JointProblem:
    """The joint NLP: decision x (every planned robot's vec'd (T, nu) controls, active PAs
    first), parameters p, reward, node constraints lbg <= g <= ubg, and x's box."""

    x: ca.SX
    p: ca.SX
    expr: ca.SX
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def _node_bounds(model: RobotModel, X: ca.SX, T: int):
    """The model's state bounds on its rollout's nodes: (g, lbg, ubg) pieces."""
    lo, hi = model.state_lower, model.state_upper
    rows = [j for j in range(model.nx) if np.isfinite(lo[j]) or np.isfinite(hi[j])]
    return ([X[j, 1:].T for j in rows], [np.full(T, lo[j]) for j in rows], [np.full(T, hi[j]) for j in rows])


def joint_reward(key: JointKey) -> JointProblem:
    """The joint problem of :class:`JointKey`."""
    T, N, A, B = key.horizon, key.n_objects, key.n_principals, key.n_escorts
    ma, me = key.pa_model, key.ea_model
    s = {"x0_A": ca.SX.sym("x0_A", ma.nx, A), "x0_E": ca.SX.sym("x0_E", me.nx, B),
         "mean": ca.SX.sym("mean", 2, N), "variance": ca.SX.sym("variance", N), "goal": ca.SX.sym("goal", 2, A),
         "dt": ca.SX.sym("dt"), "pa_model": ca.SX.sym("pa_model", len(ma.param_names)),
         "ea_model": ca.SX.sym("ea_model", len(me.param_names))}
    s.update({name: ca.SX.sym(name) for name in _PARAMS[8:]})
    names = joint_params(key)
    if key.full_covariance:
        del s["variance"]
        s.update(covariance=ca.SX.sym("covariance", 3, N), info=ca.SX.sym("info", N))
    if key.prediction == "detection":
        s.update(p_D=ca.SX.sym("p_D"), max_looks=ca.SX.sym("max_looks"))
    if key.moving:
        del s["mean"], s["variance"]
        s.update(mean_t=ca.SX.sym("mean_t", 2, N * T), var_t=ca.SX.sym("var_t", N, T), C=ca.SX.sym("C", 3, N),
                 q=ca.SX.sym("q"), a=ca.SX.sym("a"))
    # one decision vector, each robot's (T, nu) controls a column-major block of it
    sizes = [T * ma.nu] * A + [T * me.nu] * B
    x = ca.SX.sym("U", sum(sizes))
    offsets = np.cumsum([0, *sizes])
    blocks = [ca.reshape(x[int(o):int(o) + n], T, n // T) for o, n in zip(offsets[:-1], sizes, strict=True)]
    U_A, U_E = blocks[:A], blocks[A:]
    expr, X_A = ca.SX(0), []
    g: list[ca.SX] = []
    lbg: list[np.ndarray] = []
    ubg: list[np.ndarray] = []
    P = []
    for b in range(B):
        X = me.sym_rollout(s["x0_E"][:, b], U_E[b], s["dt"], s["ea_model"])
        P.append(X[:2, 1:])
        for part, dest in zip(_node_bounds(me, X, T), (g, lbg, ubg), strict=True):
            dest += part
    var_pa = s.get("var_t")
    if key.moving and key.counting and B:
        looks = symbolic.moving_looks_expr(P, s["mean_t"], T, s["R_S"], s["sharpness"])
        var_pa = symbolic.moving_causal_variance_expr(looks, s["C"], s["dt"], s["q"], s["sigma"], key.lead, s["a"])
    pa_g: tuple[list, list, list] = ([], [], [])
    for a in range(A):
        X = ma.sym_rollout(s["x0_A"][:, a], U_A[a], s["dt"], s["pa_model"])
        if key.moving:
            expr += symbolic.pa_reward_moving_expr(X[:2, 1:], s["mean_t"], var_pa, s["goal"][:, a], s["P_O"],
                                                   s["r_O"], s["r_D"])
        elif key.full_covariance:
            expr += symbolic.pa_reward_full_expr(X[:2, 1:], s["mean"], s["covariance"], s["goal"][:, a], s["P_O"],
                                                 s["r_O"], s["r_D"])
        else:
            expr += symbolic.pa_reward_expr(X[:2, 1:], s["mean"], s["variance"], s["goal"][:, a], s["P_O"],
                                            s["r_O"], s["r_D"], key.estimator, key.points)
        X_A.append(X[:2, 1:])
        for part, dest in zip(_node_bounds(ma, X, T), pa_g, strict=True):
            dest += part
    g, lbg, ubg = pa_g[0] + g, pa_g[1] + lbg, pa_g[2] + ubg  # the PAs' node constraints first, as the variables
    if B:
        if key.moving:
            expr += symbolic.moving_escort_reward_expr(key.method, P, X_A, s["mean_t"], s["var_t"], s["C"], s["dt"],
                                                       s["q"], s["R_S"], s["sigma"], s["P_O"], s["r_O"],
                                                       s["sharpness"], credit=key.credit, lead=key.lead, a=s["a"])
        elif key.prediction == "detection":
            info = s["info"] if key.full_covariance else 1.0 / s["variance"]
            expr += symbolic.escort_reward_expr(key.method, P, X_A, s["mean"], info, s["R_S"], s["sigma"], s["P_O"],
                                                s["r_O"], s["sharpness"], prediction="detection", p_D=s["p_D"],
                                                max_looks=s["max_looks"], form=key.detection_form)
        else:
            info = s["info"] if key.full_covariance else 1.0 / s["variance"]
            expr += symbolic.escort_reward_expr(key.method, ca.horzcat(*P), X_A, s["mean"], info, s["R_S"],
                                                s["sigma"], s["P_O"], s["r_O"], s["sharpness"])
    p = ca.vertcat(*[ca.vec(s[name]) for name in names])
    lower = np.concatenate([np.repeat(ma.lower, T)] * A + [np.repeat(me.lower, T)] * B) if A + B else np.zeros(0)
    upper = np.concatenate([np.repeat(ma.upper, T)] * A + [np.repeat(me.upper, T)] * B) if A + B else np.zeros(0)
    return JointProblem(x, p, expr, ca.vertcat(*g) if g else ca.SX.zeros(0, 1),
                        np.concatenate(lbg) if lbg else np.zeros(0), np.concatenate(ubg) if ubg else np.zeros(0),
                        lower, upper)


_NLPSOLS: BoundedCache = BoundedCache()
"""Built joint IPOPT solvers by (JointKey, options)."""


def joint_solver(key: JointKey, options: tuple[tuple[str, Any], ...]) -> tuple[ca.Function, JointProblem]:
    """The cached ``nlpsol`` minimising -joint reward (IPOPT, expanded SX, exact Hessian)."""
    def build() -> tuple[ca.Function, JointProblem]:
        jp = joint_reward(key)
        nlp = {"x": jp.x, "p": jp.p, "f": -jp.expr}
        if jp.g.numel():
            nlp["g"] = jp.g
        opts: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False, "ipopt": dict(options)}
        return ca.nlpsol("ipopt_joint", "ipopt", nlp, opts), jp
    return _NLPSOLS.get_or_build((key, options), build)


class CentralisedIpopt:
    """Team planner (a :class:`escortopt.TeamPlanner`) solving one joint IPOPT problem per
    step; see the module docstring.  Settings: ``[solvers.ipopt]`` (``centralised_max_iter``
    as its iteration limit); ``ipopt_options`` adds raw IPOPT options."""

    name = "centralised-ipopt"

    def __init__(self, *, ipopt_options: dict[str, Any] | None = None):
        self.extra = dict(ipopt_options or {})

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence, channel: Channel | None = None) -> None:
        """A new episode (the planner is deterministic: the seed and channel are unused)."""
        self.team, self.config = team, config
        st = config.solvers.ipopt
        self.sharpness = float(st.sharpness)
        opts = st.options(max_iter=st.centralised_max_iter)
        opts.update(self.extra)
        self.options = tuple(sorted(opts.items()))
        T = config.planner.horizon
        self.previous = [shifted(None, T, m) for m in team.models]
        self.multipliers = [np.zeros(T * m.nu) for m in team.models]  # of the bounds, for a warm start
        self.guess: tuple | None = None

    def set_initial_guess(self, controls: list[np.ndarray], multipliers: list[np.ndarray] | None = None) -> None:
        """Start the next ``plan`` from these controls (each robot's (T, nu)) and bound
        multipliers (each (T*nu,)) instead of the shifted previous ones."""
        self.guess = ([np.asarray(c, float) for c in controls],
                      None if multipliers is None else [np.asarray(m, float) for m in multipliers])

    def problem(self, ctx: PlanningContext) -> tuple[JointKey, list[int], np.ndarray]:
        """The step's problem size, the robots it plans (active PAs, then escorts) and its
        parameter vector."""
        cfg, team = self.config, self.team
        pas = list(ctx.active_principals)
        robots = pas + list(team.escorts)
        ma, me = team.models[team.principals[0]], team.models[team.escorts[0]] if team.escorts else \
            robot_model(cfg.robots.ea)
        belief = ctx.belief
        cov = belief.cov
        full = cov is not None
        prediction = cfg.planner.prediction if team.escorts else "mean"
        key = JointKey(cfg.method if team.escorts else BLIND, cfg.planner.horizon, len(belief.info), len(pas),
                       len(team.escorts), "closed" if full else cfg.planner.estimator, cfg.planner.quadrature_points,
                       model_key(ma), model_key(me), ma, me, prediction=prediction, full_covariance=full,
                       moving=ctx.tracked(belief), credit=cfg.planner.look_credit, lead=cfg.planner.look_lead,
                       counting=cfg.planner.pa_counts_on_escorts)
        task = cfg.task
        goals = team.goals[[team.principals.index(r) for r in pas]].T if pas else np.zeros((2, 0))
        x0_A = np.stack([ctx.states[r] for r in pas], axis=1) if pas else np.zeros((ma.nx, 0))
        x0_E = np.stack([ctx.states[r] for r in team.escorts], axis=1) if team.escorts else np.zeros((me.nx, 0))
        values: dict[str, Any] = dict(
            x0_A=x0_A, x0_E=x0_E, mean=belief.mean.T, goal=goals, dt=cfg.dynamics.dt, pa_model=ma.param_values(),
            ea_model=me.param_values(), P_O=task.p_obstacle, r_O=task.object_radius, r_D=task.reach_scale,
            R_S=cfg.sensor.range, sigma=cfg.sensor.noise_std, sharpness=self.sharpness,
            p_D=cfg.sensor.detection_probability, max_looks=float(len(team.escorts) * cfg.planner.horizon))
        if ctx.tracked(belief):
            tr = ctx.track(belief)
            mean_t, var_t = symbolic.track_values(tr)
            values.update(mean_t=mean_t, var_t=var_t, C=tr.C.T, q=tr.q, a=tr.a)
        elif cov is not None:
            values.update(covariance=covariance_rows(cov), info=belief.info)
        else:
            values.update(variance=belief.variance)
        p = np.concatenate([np.asarray(values[name], dtype=float).ravel(order="F") for name in joint_params(key)])
        return key, robots, p

    def plan(self, ctx: PlanningContext) -> TeamPlan:
        T, R = self.config.planner.horizon, len(self.team)
        models = self.team.models
        key, robots, p = self.problem(ctx)
        guess, self.guess = self.guess, None
        start = [guess[0][r] if guess else shifted(self.previous[r], T, models[r]) for r in robots]
        lam = [guess[1][r] if guess and guess[1] is not None else _shift_multipliers(self.multipliers[r], T,
                                                                                      models[r].nu)
               for r in robots]
        t0 = time.perf_counter()
        status, success, iterations, reward = "no active robot", True, 0, float("nan")
        U = start
        if robots:
            solver, jp = joint_solver(key, self.options)
            args = dict(x0=np.concatenate([vec(u) for u in start]), lam_x0=np.concatenate(lam), p=p, lbx=jp.lower,
                        ubx=jp.upper)
            if jp.g.numel():
                args.update(lbg=jp.lbg, ubg=jp.ubg)
            sol = solver(**args)
            st = solver.stats()
            status, success = str(st.get("return_status", "unknown")), bool(st.get("success", False))
            iterations = int(st.get("iter_count", 0))
            x = np.asarray(sol["x"], dtype=float).ravel()
            lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
            sizes = np.cumsum([0] + [T * models[r].nu for r in robots])
            U = [unvec(x[a:b], models[r].nu) for r, a, b in zip(robots, sizes[:-1], sizes[1:], strict=True)]
            lam = [lam_x[a:b] for a, b in itertools.pairwise(sizes)]
            if not np.all(np.isfinite(x)):
                status, success = f"non-finite solution ({status})", False
            reward = -float(sol["f"])
        elapsed = time.perf_counter() - t0
        controls = [shifted(None, T, m) for m in models]
        stats = []
        for j, r in enumerate(robots):
            controls[r] = models[r].clip(U[j]) if success else start[j]
            self.multipliers[r] = lam[j] if success else np.zeros(T * models[r].nu)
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
        self.previous = [c.copy() for c in controls]
        return TeamPlan(controls=controls, first=[c[0].copy() for c in controls], stats=stats)
