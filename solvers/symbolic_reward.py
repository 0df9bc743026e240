"""One robot's reward as CasADi functions of its own controls and one parameter vector.

Shared by the gradient solvers (:mod:`escortopt.solvers.ipopt_mpc`, :mod:`escortopt.solvers.scp`).  The
reward is built from :mod:`escortopt.symbolic` -- nothing here re-states a model -- with
every input that is not the robot's own controls ``U`` (T,) gathered into one flat
parameter vector ``p``.  A solver is therefore built once per problem *size*
(:class:`RewardKey`) and re-used at every step with new numbers in ``p``.

Roles (rewards maximised):

* PA: ``symbolic.pa_reward_expr`` of the PA model's symbolic rollout; parameters are the
  PA's state, the current belief (mean (2, N), variance (N)), its goal, dt, the model's
  parameters and the task scalars.  On a full-covariance belief (``belief.cov`` set:
  ``belief.negative_information``) it is ``symbolic.pa_reward_full_expr`` with the
  parameter ``covariance`` (3, N) = (s_xx, s_xy, s_yy) in place of ``variance`` (the
  closed form, whatever ``planner.estimator`` says, as for the escorts).
* EA: ``symbolic.escort_reward_expr`` (MI-UCB / SI / SE, smooth indicator) of every
  escort's planned positions: this escort's from its own controls, the teammates' from
  their broadcast means (parameters ``U_mates``, one vec'd (T, nu) plan per column), each
  escort's state a column of ``x0_E``.  SI and SE are summed over the active PAs; each PA's
  trajectory ``X_A`` (2, T) is the rollout of its broadcast mean from its current state
  (certainty-equivalent: one PA trajectory, not samples).  The symbolic escort rewards use
  the closed-form avoid probability whatever ``planner.estimator`` says, and on a
  full-covariance belief its isotropic equivalent ``info`` (as the samplers do).  With
  ``planner.prediction = 'detection'`` the predicted information is
  ``symbolic.detection_info_expr`` of each escort's own positions (the mates' first, then
  this escort's, the order the samplers add them in), with two more parameters: ``p_D``
  (``sensor.detection_probability``) and ``max_looks`` (every escort pose planned:
  escorts x horizon).  It is written in the ``'smooth'`` form
  (``RewardKey.detection_form``, :data:`escortopt.symbolic.FORMS`): the normal cdf an erf
  (within 5e-7 of the samplers' table) and the closest segment's ties kept to the
  earlier one; the exact twin of the samplers' (``'twin'``) jumps at rounding level and
  has a cdf whose slope jumps at every table node, and IPOPT does not converge on it.
* Moving objects (a motion-aware belief, ``belief.moving``; docs/model.md, Moving objects; ``RewardKey.moving``):
  the PA's reward is ``symbolic.pa_reward_moving_expr`` with the parameters ``mean_t``
  (2, N*T) and ``var_t`` (N, T), the belief's track over the horizon
  (:meth:`escortopt.problem.PlanningContext.track`, :func:`escortopt.symbolic.track_values`)
  in place of ``mean`` and ``variance``; an escort's is
  ``symbolic.moving_escort_reward_expr`` (looks against the moving means, the
  forward-backward predicted variance) with ``mean_t``, ``var_t``, ``C`` (3, N) and ``q``
  in place of ``mean`` and ``info``.  The config refuses the detection-aware prediction,
  full covariances and the exact estimator with a moving belief, so none of them meets it.

The decision variable is the robot's own controls ``U`` (T, nu), vec'd column by column
(``U[:, 0]`` first) into the NLP's x; their box is the model's ``lower`` / ``upper``.
Where the model bounds a state at the nodes (the bicycle's speed in ``[0, v_max]``), the
own rollout's states are the constraints ``g`` with bounds ``lbg`` / ``ubg``.  The
smooth indicator's ``sharpness`` (1/m) is a parameter.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from escortopt import credit, symbolic
from escortopt.methods import ESCORT_METHODS, PA, needs_principals
from escortopt.problem import PlanningContext
from escortopt.robots import CasadiRobot, RobotModel, Unicycle

Layout = tuple[tuple[str, tuple[int, int]], ...]


@dataclass(frozen=True)
class RewardKey:
    """Everything that fixes the SIZE of a robot's reward graph (not its numbers).

    method: 'pa' for a principal, else the escort method 'mi-ucb' | 'si' | 'se'; the
    robot's model (and, for an escort, the escorts' model, every escort has it);
    horizon T; n_objects N; n_escorts B (escorts only, else 0); n_principals A (the active
    PAs in an SI/SE reward, else 0); estimator and points (the PA's avoid estimator);
    prediction (an escort's: 'mean' | 'detection'); full_covariance (a PA's belief has
    full covariances); moving (the belief is motion-aware); detection_form (how the
    detection-aware prediction is written, :data:`escortopt.symbolic.FORMS`: 'smooth' by
    default; 'twin' is the exact twin of the samplers', on which IPOPT runs to its
    iteration limit).
    """

    method: str
    horizon: int
    n_objects: int
    n_escorts: int = 0
    n_principals: int = 0
    estimator: str = "closed"
    points: int = 6
    prediction: str = "mean"
    full_covariance: bool = False
    detection_form: str = "smooth"
    moving: bool = False
    """A time-indexed belief (a motion-aware one, docs/model.md, Moving objects, or any under
    causal credit): the time-indexed parameters."""
    credit: str = "smoothed"
    """An escort's look credit ('smoothed' | 'causal', planner.look_credit) and its lead."""
    lead: int = 0
    model: RobotModel = field(default_factory=lambda: Unicycle(2.0, 0.6), compare=False)
    model_key: str = ""
    """The model's name and sizes: what of it fixes the graph (its numbers are parameters)."""


def model_key(model: RobotModel) -> str:
    """What of a model fixes a reward graph (its parameters are numbers in p): name, sizes,
    bounds, and for a CasADi robot its function."""
    fn = id(model.fn) if isinstance(model, CasadiRobot) else ""
    bounds = [model.lower, model.upper, model.state_lower, model.state_upper]
    return f"{model.name}/{model.nx}/{model.nu}/{fn}/" + "/".join(",".join(map(repr, b.tolist())) for b in bounds)


@dataclass(frozen=True)
class ParametrisedReward:
    """reward(U (T*nu), p (n_p)) -> scalar, its gradient and Hessian in U, the layout of
    p, and the node constraints lbg <= g(U, p) <= ubg (the model's state bounds; maybe none).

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
    gradient: ca.Function  # (U, p) -> (reward, gradient (T*nu))
    hessian: ca.Function  # (U, p) -> hessian (T*nu, T*nu)
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray
    constraints: ca.Function  # (U, p) -> (g, jacobian of g in U)
    lower: np.ndarray
    upper: np.ndarray
    """Bounds of the vec'd controls (T*nu,)."""

    @property
    def n_params(self) -> int:
        return int(self.p.numel())

    def pack(self, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """The flat parameter vector (n_p,) from one value per layout block."""
        return pack(self.layout, values)

    def value(self, U: np.ndarray, p: np.ndarray) -> float:
        """reward at the vec'd controls U (T*nu,) with parameters p (n_p,)."""
        return float(self.reward(U, p))


def pack(layout: Layout, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """The flat parameter vector (n_p,) from one value per block of ``layout``."""
    parts = []
    for name, shape in layout:
        v = np.asarray(values[name], dtype=float)
        if v.size != shape[0] * shape[1]:
            raise ValueError(f"parameter {name!r} must have {shape[0]}x{shape[1]} entries, got shape {v.shape}")
        parts.append(v.reshape(shape).ravel(order="F"))
    return np.concatenate(parts) if parts else np.zeros(0)


def vec(U: np.ndarray) -> np.ndarray:
    """Controls (T, nu) as the NLP's decision vector (column by column)."""
    return np.asarray(U, dtype=float).ravel(order="F")


def unvec(x: np.ndarray, nu: int) -> np.ndarray:
    """The NLP's decision vector back to controls (T, nu)."""
    return np.asarray(x, dtype=float).reshape((-1, nu), order="F")


def _layout(key: RewardKey, escort_model: RobotModel | None) -> Layout:
    T, N, B, A = key.horizon, key.n_objects, key.n_escorts, key.n_principals
    m = key.model
    belief: tuple[tuple[str, tuple[int, int]], ...] = (("mean", (2, N)), ("variance", (N, 1)))
    if key.moving:
        belief = (("mean_t", (2, N * T)), ("var_t", (N, T)))
    elif key.full_covariance:
        belief = (("mean", (2, N)), ("covariance", (3, N)))
    if key.method == PA:
        return (("x0", (m.nx, 1)), *belief, ("goal", (2, 1)), ("dt", (1, 1)),
                ("model", (len(m.param_names), 1)), ("P_O", (1, 1)), ("r_O", (1, 1)), ("r_D", (1, 1)))
    belief = (*belief, ("C", (3, N)), ("q", (1, 1)), ("a", (1, 1))) if key.moving else \
        (("mean", (2, N)), ("info", (N, 1)))
    blocks: list[tuple[str, tuple[int, int]]] = []
    if needs_principals(key.method):
        blocks.append(("X_A", (2, T * A)))
    blocks += [("x0_E", (m.nx, B)), ("U_mates", (T * m.nu, B - 1)), *belief, ("dt", (1, 1)),
               ("model", (len(m.param_names), 1)), ("R_S", (1, 1)), ("sigma", (1, 1))]
    if needs_principals(key.method):
        blocks += [("P_O", (1, 1)), ("r_O", (1, 1))]
    blocks.append(("sharpness", (1, 1)))
    if key.prediction == "detection":
        blocks += [("p_D", (1, 1)), ("max_looks", (1, 1))]
    return tuple(blocks)


CACHE_SIZE = 32
"""Built graphs kept per cache (rewards here, IPOPT solvers in escortopt.solvers.ipopt_mpc and
escortopt.solvers.joint): a study of many problem sizes rebuilds the least recently used ones."""


class BoundedCache(OrderedDict):
    """A dict that keeps the ``size`` most recently used entries."""

    def __init__(self, size: int = CACHE_SIZE):
        super().__init__()
        self.size = size

    def get_or_build(self, key, build):
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = self[key] = build()
        while len(self) > self.size:
            self.popitem(last=False)
        return value


_REWARDS: BoundedCache = BoundedCache()
"""Built reward graphs by key (one per problem size and model)."""


def parametrised_reward(key: RewardKey) -> ParametrisedReward:
    """Build (once per key, kept in a bounded cache) the robot's reward as SX functions of (U, p)."""
    return _REWARDS.get_or_build(key, lambda: _build_reward(key))


def _check_key(key: RewardKey) -> None:
    if key.method != PA and key.method not in ESCORT_METHODS:
        raise ValueError(f"method must be {PA!r} or one of {tuple(ESCORT_METHODS)}, got {key.method!r}")
    if key.method != PA and key.n_escorts < 1:
        raise ValueError(f"an escort reward needs n_escorts >= 1, got {key.n_escorts}")
    if key.prediction not in ("mean", "detection"):
        raise ValueError(f"prediction must be 'mean' or 'detection', got {key.prediction!r}")
    if key.detection_form not in symbolic.FORMS:
        raise ValueError(f"detection_form must be one of {tuple(symbolic.FORMS)}, got {key.detection_form!r}")
    if key.moving and (key.prediction != "mean" or key.full_covariance or key.estimator != "closed"):
        raise ValueError("a moving belief's reward has the mean prediction, isotropic beliefs and the closed form "
                         f"only, got prediction {key.prediction!r}, full_covariance {key.full_covariance}, "
                         f"estimator {key.estimator!r}")


def _own_start(key: RewardKey, syms: Mapping[str, ca.SX]) -> ca.SX:
    """The robot's own current state (nx) among the parameter symbols."""
    return syms["x0"] if key.method == PA else syms["x0_E"][:, 0]


def _reward_expr(key: RewardKey, syms: Mapping[str, ca.SX], X_own: ca.SX) -> ca.SX:
    """The reward of the robot's own states X_own (nx, T+1) (column 0 its current state)."""
    if key.method == PA and key.moving:
        return symbolic.pa_reward_moving_expr(X_own[:2, 1:], syms["mean_t"], syms["var_t"], syms["goal"],
                                              syms["P_O"], syms["r_O"], syms["r_D"])
    if key.method == PA and key.full_covariance:
        return symbolic.pa_reward_full_expr(X_own[:2, 1:], syms["mean"], syms["covariance"], syms["goal"],
                                            syms["P_O"], syms["r_O"], syms["r_D"])
    if key.method == PA:
        return symbolic.pa_reward_expr(X_own[:2, 1:], syms["mean"], syms["variance"], syms["goal"], syms["P_O"],
                                       syms["r_O"], syms["r_D"], key.estimator, key.points)
    return _escort_expr(key, dict(syms), X_own)


def _build_reward(key: RewardKey) -> ParametrisedReward:
    _check_key(key)
    T, m = key.horizon, key.model
    layout = _layout(key, m)
    Umat = ca.SX.sym("U", T, m.nu)
    U = ca.vec(Umat)
    syms = {name: ca.SX.sym(name, *shape) for name, shape in layout}
    p = ca.vertcat(*[ca.vec(s) for s in syms.values()]) if syms else ca.SX(0, 1)
    X_own = m.sym_rollout(_own_start(key, syms), Umat, syms["dt"], syms["model"])
    expr = _reward_expr(key, syms, X_own)
    lo, hi = m.state_lower, m.state_upper
    bounded = [j for j in range(m.nx) if np.isfinite(lo[j]) or np.isfinite(hi[j])]
    g = ca.vertcat(*[X_own[j, 1:].T for j in bounded]) if bounded else ca.SX(0, 1)
    lbg = np.concatenate([np.full(T, lo[j]) for j in bounded]) if bounded else np.zeros(0)
    ubg = np.concatenate([np.full(T, hi[j]) for j in bounded]) if bounded else np.zeros(0)
    grad = ca.gradient(expr, U)
    hess = ca.jacobian(grad, U)
    built = ParametrisedReward(
        key=key, U=U, p=p, expr=expr, layout=layout,
        reward=ca.Function("reward", [U, p], [expr], ["U", "p"], ["reward"]),
        gradient=ca.Function("reward_gradient", [U, p], [expr, grad], ["U", "p"], ["reward", "gradient"]),
        hessian=ca.Function("reward_hessian", [U, p], [hess], ["U", "p"], ["hessian"]),
        g=g, lbg=lbg, ubg=ubg,
        constraints=ca.Function("node_constraints", [U, p], [g, ca.jacobian(g, U)], ["U", "p"], ["g", "jacobian"]),
        lower=np.repeat(m.lower, T), upper=np.repeat(m.upper, T))
    return built


@dataclass(frozen=True)
class StateReward:
    """The same reward as :func:`parametrised_reward`'s, as an SX expression of the robot's
    own planned states ``X`` (nx, T) (the nodes after each control; the current state is
    ``x0``, inside ``p``) and the same parameter vector ``p`` (same layout, same
    :meth:`pack`): for a solver that keeps the states as variables (:mod:`escortopt.solvers.ilqr`).

    ``x0``, ``dt`` and ``model`` are the SX blocks of ``p`` a solver needs to write the
    robot's step ``model.sym_step(x, u, dt, model)`` itself."""

    key: RewardKey
    X: ca.SX
    p: ca.SX
    expr: ca.SX
    layout: Layout
    x0: ca.SX
    dt: ca.SX
    model: ca.SX

    def pack(self, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """The flat parameter vector (n_p,) from one value per layout block."""
        return pack(self.layout, values)


_STATE_REWARDS: BoundedCache = BoundedCache()
"""Built state-reward expressions by key."""


def state_reward(key: RewardKey) -> StateReward:
    """Build (once per key, kept in a bounded cache) the robot's reward as an SX expression of
    its own states X (nx, T) and the parameters p."""
    def build() -> StateReward:
        _check_key(key)
        m = key.model
        layout = _layout(key, m)
        syms = {name: ca.SX.sym(name, *shape) for name, shape in layout}
        p = ca.vertcat(*[ca.vec(s) for s in syms.values()]) if syms else ca.SX(0, 1)
        X = ca.SX.sym("X", m.nx, key.horizon)
        x0 = _own_start(key, syms)
        expr = _reward_expr(key, syms, ca.horzcat(x0, X))
        return StateReward(key=key, X=X, p=p, expr=expr, layout=layout, x0=x0, dt=syms["dt"], model=syms["model"])
    return _STATE_REWARDS.get_or_build(key, build)


def _escort_expr(key: RewardKey, s: dict[str, ca.SX], X_own: ca.SX) -> ca.SX:
    """``symbolic.escort_reward_expr`` with this escort's positions first, the mates' from
    their broadcast plans; SI and SE summed over the active PAs."""
    T, B, m = key.horizon, key.n_escorts, key.model
    P = [X_own[:2, 1:]]
    for b in range(1, B):
        Ub = ca.reshape(s["U_mates"][:, b - 1], T, m.nu)
        P.append(m.sym_rollout(s["x0_E"][:, b], Ub, s["dt"], s["model"])[:2, 1:])
    X_A = [s["X_A"][:, a * T:(a + 1) * T] for a in range(key.n_principals)]
    if key.moving:
        expr = symbolic.moving_escort_reward_expr(key.method, P, X_A, s["mean_t"], s["var_t"], s["C"], s["dt"],
                                                  s["q"], s["R_S"], s["sigma"], s.get("P_O"), s.get("r_O"),
                                                  s["sharpness"], credit=key.credit, lead=key.lead, a=s["a"])
    elif key.prediction == "detection":  # the mates' terms first, then the own: the samplers' order of the sums
        expr = symbolic.escort_reward_expr(key.method, [*P[1:], P[0]], X_A, s["mean"], s["info"], s["R_S"],
                                           s["sigma"], s.get("P_O"), s.get("r_O"), s["sharpness"],
                                           prediction="detection", p_D=s["p_D"], max_looks=s["max_looks"],
                                           form=key.detection_form)
    else:
        expr = symbolic.escort_reward_expr(key.method, ca.horzcat(*P), X_A, s["mean"], s["info"], s["R_S"],
                                           s["sigma"], s.get("P_O"), s.get("r_O"), s["sharpness"])
    # the escorts' predicted information is the same in every PA's term: share it
    return ca.cse(expr) if key.n_principals > 1 else expr


def reward_key(ctx: PlanningContext, robot: int) -> RewardKey:
    """The size of robot ``robot``'s reward in this planning problem."""
    cfg, problem = ctx.config, ctx.problem(robot)
    T, N = cfg.planner.horizon, len(problem.belief.info)
    model = ctx.team.models[robot]
    if ctx.tracked(problem.belief):  # (the config allows neither full covariances nor the exact estimator here)
        if problem.role == PA:
            return RewardKey("pa", T, N, moving=True, model=model, model_key=model_key(model))
        return RewardKey(cfg.method, T, N, n_escorts=len(problem.mates) + 1, n_principals=len(problem.principals),
                         moving=True, model=model, model_key=model_key(model), credit=cfg.planner.look_credit,
                         lead=cfg.planner.look_lead)
    if problem.role == PA:
        if problem.belief.cov is not None:  # the closed form on full covariances, whatever the estimator
            return RewardKey("pa", T, N, full_covariance=True, model=model, model_key=model_key(model))
        return RewardKey("pa", T, N, estimator=cfg.planner.estimator, points=cfg.planner.quadrature_points,
                         model=model, model_key=model_key(model))
    return RewardKey(cfg.method, T, N, n_escorts=len(problem.mates) + 1, n_principals=len(problem.principals),
                     prediction=cfg.planner.prediction, model=model, model_key=model_key(model))


def reward_values(ctx: PlanningContext, robot: int, others: Mapping[int, tuple[np.ndarray, np.ndarray]],
                  sharpness: float) -> dict[str, np.ndarray | float]:
    """The numbers of every parameter block of robot ``robot``'s reward.

    others: teammate -> broadcast (mean (T, nu), std (T, nu)); only the means are used (a
    teammate's plan is taken to be its mean).  Returns block name -> value in the shape of
    :func:`parametrised_reward`'s layout.
    """
    cfg, problem = ctx.config, ctx.problem(robot)
    task, sensor, model = cfg.task, cfg.sensor, ctx.team.models[robot]
    T = cfg.planner.horizon
    belief = problem.belief
    common: dict[str, np.ndarray | float] = dict(dt=cfg.dynamics.dt, model=model.param_values())
    tracked = ctx.tracked(belief)
    if tracked:
        tr = ctx.track(belief)
        mean_t, var_t = symbolic.track_values(tr)
        common.update(mean_t=mean_t, var_t=var_t)
    else:
        common.update(mean=belief.mean.T)
    if problem.role == PA:
        assert problem.goal is not None, "a principal has a goal"
        if problem.mates:  # counting on the escorts' broadcast plans (docs/model.md, When information arrives)
            common.update(var_t=counted_var_t(ctx, problem, others))
        spread = {} if tracked else dict(variance=belief.variance) if belief.cov is None else \
            dict(covariance=covariance_rows(belief.cov))
        return dict(x0=ctx.states[robot], goal=problem.goal, P_O=task.p_obstacle, r_O=task.object_radius,
                    r_D=task.reach_scale, **spread, **common)
    mates = problem.mates
    belief_values: dict[str, np.ndarray | float] = dict(C=tr.C.T, q=tr.q, a=tr.a) if tracked else \
        dict(info=belief.info)
    values: dict[str, np.ndarray | float] = dict(
        x0_E=np.stack([ctx.states[e] for e in [robot, *mates]], axis=1),  # (nx, B), own column first
        U_mates=np.stack([vec(others[e][0]) for e in mates], axis=1) if mates else np.zeros((T * model.nu, 0)),
        R_S=sensor.range, sigma=sensor.noise_std, sharpness=sharpness, **belief_values, **common)
    if needs_principals(cfg.method):
        X = [ctx.positions(a, np.asarray(others[a][0], float)[None])[0].T for a in problem.principals]  # (2, T)
        values.update(X_A=np.concatenate(X, axis=1) if X else np.zeros((2, 0)),
                      P_O=task.p_obstacle, r_O=task.object_radius)
    if cfg.planner.prediction == "detection":
        values.update(p_D=sensor.detection_probability, max_looks=float((len(mates) + 1) * T))
    return values


def counted_var_t(ctx: PlanningContext, problem, others: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The var_t (N, T) of a PA that counts on its escorts: the causal variance of their
    broadcast means' looks, hedged over HEDGE_DRAWS fixed draws of each broadcast
    distribution (:meth:`escortopt.problem.PlanningContext.counted_variance`)."""
    plans = {e: np.asarray(others[e][0], float)[None] for e in problem.mates}
    draws = None
    if ctx.config.planner.look_hedge > 0:
        rng = np.random.default_rng(credit.HEDGE_SEED)
        draws = {e: plans[e] + rng.standard_normal((credit.HEDGE_DRAWS, *plans[e].shape[1:]))
                 * np.asarray(others[e][1], float)[None] for e in problem.mates}
    return ctx.counted_variance(problem, plans, draws)[0].T


def covariance_rows(cov: np.ndarray) -> np.ndarray:
    """(N, 2, 2) covariances as the symbolic functions' ``covariance`` (3, N) = (s_xx, s_xy, s_yy)."""
    cov = np.asarray(cov, dtype=float)
    return np.stack([cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]])


def reference_reward(ctx: PlanningContext, robot: int, others: Mapping[int, tuple[np.ndarray, np.ndarray]],
                     U: np.ndarray) -> float:
    """The numpy reference objective (hard indicator, ``planner.estimator``) at U (T, nu),
    with each teammate at its broadcast mean: the value every solver is scored on."""
    objective = ctx.objective(robot)
    fixed = {o: np.asarray(others[o][0], float)[None] for o in objective.others}
    return float(objective.condition(fixed)(np.asarray(U, float)[None])[0])
