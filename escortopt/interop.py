"""The PA's planning problem built for other controllers: a do-mpc ``Model`` + ``MPC`` and a
rockit ``Ocp`` (the optional extra ``interop``: ``pip install escortopt[interop]``; docs/interop.md).

Both are made from :mod:`escortopt.symbolic`, the expressions the project's IPOPT PA plans
on (:mod:`escortopt.solvers.ipopt_mpc`):

* dynamics: the smooth one-step model, ``unicycle_step_unclipped`` (state (x, y, theta),
  control the turn rate, the speed a config number) or ``bicycle_step_unclipped`` (state
  (x, y, psi, v), controls (a, delta)), as a discrete-time update; the controls boxed to the
  model's bounds, the bicycle's speed kept within ``[0, v_max]`` at the nodes 1..T;
* cost: minus the PA reward ``pa_reward_expr`` (closed-form log avoid + log reach), one
  stage per node: the stage term of the state after control k uses the objects' means and
  variances of step k (the time-varying, per-stage parameters ``mean`` (2, N), ``variance``
  (N) and ``goal`` (2)), and a per-stage ``weight`` (0 at the current state, 1 after)
  drops the constant term of the current state, so the optimal cost is -reward.  On a
  moving belief each stage's term is ``pa_reward_moving_expr`` of that step's mean and
  variance of the track (:func:`escortopt.motion.track`); on a static one every stage has
  the belief's.

do-mpc and rockit are imported inside the builders only: importing escortopt does not
import them.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from . import symbolic
from .motion import Track
from .params import Config
from .robots import Bicycle, RobotModel, Unicycle, robot_model

EXTRA_HINT = "pip install escortopt[interop]"


@contextmanager
def _quiet():
    """Within it, do-mpc's calls of numpy functions on CasADi values (CasADi's FutureWarning)
    and do-mpc's notes on its optional features are not shown."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning, message=r"\s*casadi: a numpy function")
        warnings.filterwarnings("ignore", category=UserWarning, module=r"do_mpc")
        yield


def _require(module: str, package: str):
    try:
        with _quiet():
            return __import__(module)
    except ImportError as exc:
        raise ImportError(f"{package} is not installed: it comes with the optional extra 'interop' "
                          f"({EXTRA_HINT})") from exc


@dataclass(frozen=True)
class PaSpec:
    """What fixes the PA's problem: its model, the horizon T, dt, the number of objects N, the
    task's numbers and IPOPT's options (the config's ``[solvers.ipopt]``)."""

    model: RobotModel
    horizon: int
    dt: float
    n_objects: int
    P_O: float
    r_O: float
    r_D: float
    ipopt: dict[str, Any]

    @classmethod
    def from_config(cls, cfg: Config, n_objects: int, ipopt_options: dict[str, Any] | None = None) -> PaSpec:
        model = robot_model(cfg.robots.pa)
        if not isinstance(model, Unicycle | Bicycle):
            raise ValueError(f"the interop builders know the unicycle and the bicycle, not {model.name!r}")
        opts = cfg.solvers.ipopt.options()
        opts.update(ipopt_options or {})
        task = cfg.task
        return cls(model, cfg.planner.horizon, float(cfg.dynamics.dt), int(n_objects), float(task.p_obstacle),
                   float(task.object_radius), float(task.reach_scale), opts)

    def step(self, x, u):
        """The smooth one-step model x+ (nx) of state x and control u (symbols or numbers)."""
        m = self.model
        if isinstance(m, Unicycle):
            return symbolic.unicycle_step_unclipped(x, u[0], m.v, self.dt)
        assert isinstance(m, Bicycle)
        return symbolic.bicycle_step_unclipped(x, u, self.dt, m.l_f, m.l_r)

    def stage(self, x, mean, variance, goal):
        """The PA reward's term of one node: state x (nx), the objects' mean (2, N) and
        variance (N) at that node's step, the goal (2)."""
        return symbolic.pa_reward_expr(x[:2], mean, variance, goal, self.P_O, self.r_O, self.r_D)

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (T+1, nx) of the smooth model from x0 under U (T, nu)."""
        X = [np.asarray(x0, dtype=float)]
        for u in np.asarray(U, dtype=float).reshape(self.horizon, -1):
            X.append(np.asarray(self.step(X[-1], u), dtype=float).ravel())
        return np.array(X)


def _stages(spec: PaSpec, mean=None, variance=None, track: Track | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-node means (T+1, N, 2) and variances (T+1, N): node k >= 1 is step k (the track's
    step k on a moving belief, the belief itself on a static one); node 0 has weight 0."""
    T, N = spec.horizon, spec.n_objects
    if track is not None:
        m, v = np.asarray(track.mean, dtype=float), np.asarray(track.var, dtype=float)
        if m.shape != (T, N, 2) or v.shape != (T, N):
            raise ValueError(f"track must have mean (T, N, 2) = {(T, N, 2)} and var (T, N), got {m.shape}, {v.shape}")
        return np.concatenate([m[:1], m]), np.concatenate([v[:1], v])
    m, v = np.asarray(mean, dtype=float).reshape(N, 2), np.asarray(variance, dtype=float).reshape(N)
    return np.repeat(m[None], T + 1, axis=0), np.repeat(v[None], T + 1, axis=0)


def _state_bounds(model: RobotModel) -> list[tuple[int, float, float]]:
    lo, hi = model.state_lower, model.state_upper
    return [(j, float(lo[j]), float(hi[j])) for j in range(model.nx) if np.isfinite(lo[j]) or np.isfinite(hi[j])]


class _PaMpc:
    """What the two builders share: the belief or track set per stage (each builder's
    ``_set_stages``) and the next solve's start, the last plan shifted by one step."""

    spec: PaSpec
    plan: np.ndarray | None

    def _set_stages(self, means: np.ndarray, variances: np.ndarray) -> None:
        raise NotImplementedError

    def set_belief(self, mean: np.ndarray, variance: np.ndarray) -> None:
        """A static belief: the objects' means (N, 2) and variances (N,) at every stage."""
        self._set_stages(*_stages(self.spec, mean, variance))

    def set_track(self, track: Track) -> None:
        """A moving belief: stage k has the track's step k (means (T, N, 2), variances (T, N))."""
        self._set_stages(*_stages(self.spec, track=track))

    def _guess(self) -> np.ndarray:
        """The last plan shifted by one step, padded with zeros (zeros the first time)."""
        s = self.spec
        if self.plan is None:
            return np.zeros((s.horizon, s.model.nu))
        return np.concatenate([self.plan[1:], np.zeros((1, s.model.nu))])


class DoMpcPA(_PaMpc):
    """The PA's MPC in do-mpc: ``model`` (a discrete ``do_mpc.model.Model``: states ``x``,
    controls ``u``, time-varying parameters ``mean``, ``variance``, ``goal``, ``weight``) and
    ``mpc`` (its ``do_mpc.controller.MPC``, the cost as in the module docstring).
    :meth:`set_belief` / :meth:`set_track` / :meth:`set_goal` change the numbers,
    :meth:`solve` plans from a state."""

    def __init__(self, spec: PaSpec, mean=None, variance=None, goal=None, track: Track | None = None):
        do_mpc = _require("do_mpc", "do-mpc")
        self.spec = s = spec
        m, N, T = s.model, s.n_objects, s.horizon
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", (m.nx, 1))
        u = model.set_variable("_u", "u", (m.nu, 1))
        mean_p = model.set_variable("_tvp", "mean", (2, N))
        var_p = model.set_variable("_tvp", "variance", (N, 1))
        goal_p = model.set_variable("_tvp", "goal", (2, 1))
        w = model.set_variable("_tvp", "weight", (1, 1))
        model.set_rhs("x", s.step(x, u))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        opts = {"print_time": False, **{f"ipopt.{k}": v for k, v in s.ipopt.items()}}
        mpc.settings.n_horizon = T
        mpc.settings.t_step = s.dt
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = opts
        cost = -w * s.stage(x, mean_p, var_p, goal_p)
        mpc.set_objective(lterm=cost, mterm=cost)
        mpc.set_rterm(u=np.zeros((m.nu, 1)))
        mpc.bounds["lower", "_u", "u"] = m.lower.reshape(-1, 1)
        mpc.bounds["upper", "_u", "u"] = m.upper.reshape(-1, 1)
        if _state_bounds(m):
            lo, hi = m.state_lower, m.state_upper
            for side, b in (("lower", lo), ("upper", hi)):  # nodes 0..T-1, and the last (do-mpc's terminal bounds)
                mpc.bounds[side, "_x", "x"] = b.reshape(-1, 1)
                mpc.terminal_bounds[side, "x"] = b.reshape(-1, 1)
        self._tvp = mpc.get_tvp_template()
        for k in range(T + 1):
            self._tvp["_tvp", k, "weight"] = 0.0 if k == 0 else 1.0
        mpc.set_tvp_fun(lambda t_now: self._tvp)
        with _quiet():
            mpc.setup()
        self.model, self.mpc = model, mpc
        self.set_goal(goal if goal is not None else np.zeros(2))
        if track is not None or mean is not None:
            self._set_stages(*_stages(s, mean, variance, track))
        self.plan: np.ndarray | None = None
        self.success, self.status = False, "not solved"

    def _set_stages(self, means: np.ndarray, variances: np.ndarray) -> None:
        for k in range(self.spec.horizon + 1):
            self._tvp["_tvp", k, "mean"] = means[k].T
            self._tvp["_tvp", k, "variance"] = variances[k].reshape(-1, 1)

    def set_goal(self, goal: np.ndarray) -> None:
        for k in range(self.spec.horizon + 1):
            self._tvp["_tvp", k, "goal"] = np.asarray(goal, dtype=float).reshape(2, 1)

    def warm_start(self, state: np.ndarray, U: np.ndarray) -> None:
        """Start the next solve from controls U (T, nu) and the smooth model's states under them."""
        s, mpc = self.spec, self.mpc
        U = np.asarray(U, dtype=float).reshape(s.horizon, s.model.nu)
        X = s.rollout(state, U)
        for k in range(s.horizon):
            mpc.opt_x_num["_u", k, 0] = U[k].reshape(-1, 1)
        for k in range(s.horizon + 1):
            mpc.opt_x_num["_x", k, 0, -1] = X[k].reshape(-1, 1)
        mpc.x0 = np.asarray(state, dtype=float).reshape(-1, 1)
        mpc.flags["set_initial_guess"] = True  # (the guess is opt_x_num itself)

    def solve(self, state: np.ndarray, U0: np.ndarray | None = None) -> np.ndarray:
        """The plan (T, nu) from ``state``, warm-started from U0 (T, nu) if given, else from the
        last plan shifted by one step (zeros the first time)."""
        s = self.spec
        U0 = self._guess() if U0 is None else U0
        self.warm_start(state, U0)
        with _quiet():
            self.mpc.make_step(np.asarray(state, dtype=float).reshape(-1, 1))
        stats = self.mpc.solver_stats
        self.success, self.status = bool(stats.get("success", False)), str(stats.get("return_status", "unknown"))
        self.plan = np.array([np.asarray(self.mpc.opt_x_num["_u", k, 0], dtype=float).ravel()
                              for k in range(s.horizon)])
        return self.plan.copy()


class RockitPA(_PaMpc):
    """The PA's problem as a rockit ``Ocp`` (``ocp``; multiple shooting on the discrete-time
    update ``set_next``, one control interval a step): states ``x``, controls ``u``, the
    current state the parameter ``x0`` and the per-stage parameters ``mean`` (2N: the means
    stacked object by object), ``variance`` (N), ``goal`` (2) and ``weight``, the cost as in
    the module docstring.  :meth:`set_belief` / :meth:`set_track` / :meth:`set_goal` change the
    numbers, :meth:`solve` plans from a state."""

    def __init__(self, spec: PaSpec, mean=None, variance=None, goal=None, track: Track | None = None):
        rockit = _require("rockit", "rockit (rockit-meco)")
        self.spec = s = spec
        m, N, T = s.model, s.n_objects, s.horizon
        ocp = rockit.Ocp(T=T * s.dt)
        x, u = ocp.state(m.nx), ocp.control(m.nu)
        x0 = ocp.parameter(m.nx)
        mean_p = ocp.parameter(2 * N, grid="control", include_last=True)
        var_p = ocp.parameter(max(N, 1), grid="control", include_last=True)
        goal_p = ocp.parameter(2, grid="control", include_last=True)
        w = ocp.parameter(1, grid="control", include_last=True)
        ocp.set_next(x, s.step(x, u))
        # the stage term as one SX function, called on rockit's MX symbols
        xs, ms, vs, gs = ca.SX.sym("x", m.nx), ca.SX.sym("mean", 2 * N), ca.SX.sym("variance", max(N, 1)), \
            ca.SX.sym("goal", 2)
        stage = ca.Function("pa_stage", [xs, ms, vs, gs],
                            [s.stage(xs, ca.reshape(ms, 2, N), vs[:N], gs)], ["x", "mean", "variance", "goal"],
                            ["reward"])
        ocp.add_objective(-ocp.sum(w * stage(x, mean_p, var_p, goal_p), include_last=True))
        ocp.subject_to(ocp.at_t0(x) == x0)
        ocp.subject_to(m.lower <= (u <= m.upper))
        for j, lo, hi in _state_bounds(m):
            if np.isfinite(lo):
                ocp.subject_to(x[j] >= lo, include_first=False)
            if np.isfinite(hi):
                ocp.subject_to(x[j] <= hi, include_first=False)
        ocp.solver("ipopt", {"print_time": False, "expand": True, "ipopt": dict(s.ipopt)})
        ocp.method(rockit.MultipleShooting(N=T))
        self.ocp, self.x, self.u, self.x0 = ocp, x, u, x0
        self.mean, self.variance, self.goal, self.weight = mean_p, var_p, goal_p, w
        ocp.set_value(w, np.r_[0.0, np.ones(T)].reshape(1, -1))
        ocp.set_value(x0, np.zeros(m.nx))
        self.set_goal(goal if goal is not None else np.zeros(2))
        means, variances = _stages(s, mean, variance, track) if (track is not None or mean is not None) else \
            (np.zeros((T + 1, N, 2)), np.ones((T + 1, N)))
        self._set_stages(means, variances)
        self.plan: np.ndarray | None = None
        self.success, self.status = False, "not solved"

    def _set_stages(self, means: np.ndarray, variances: np.ndarray) -> None:
        T, N = self.spec.horizon, self.spec.n_objects
        self.ocp.set_value(self.mean, means.reshape(T + 1, 2 * N).T)
        self.ocp.set_value(self.variance, (variances if N else np.ones((T + 1, 1))).T)

    def set_goal(self, goal: np.ndarray) -> None:
        self.ocp.set_value(self.goal, np.repeat(np.asarray(goal, dtype=float).reshape(2, 1), self.spec.horizon + 1, 1))

    def warm_start(self, state: np.ndarray, U: np.ndarray) -> None:
        """Start the next solve from controls U (T, nu) and the smooth model's states under them."""
        s = self.spec
        U = np.asarray(U, dtype=float).reshape(s.horizon, s.model.nu)
        self.ocp.set_initial(self.u, U.T)
        self.ocp.set_initial(self.x, s.rollout(state, U).T)

    def solve(self, state: np.ndarray, U0: np.ndarray | None = None) -> np.ndarray:
        """The plan (T, nu) from ``state``, warm-started from U0 (T, nu) if given, else from the
        last plan shifted by one step (zeros the first time)."""
        s = self.spec
        U0 = self._guess() if U0 is None else U0
        self.ocp.set_value(self.x0, np.asarray(state, dtype=float))
        self.warm_start(state, U0)
        sol = self.ocp.solve_limited()
        stats = sol.stats
        self.success, self.status = bool(stats.get("success", False)), str(stats.get("return_status", "unknown"))
        _, U = sol.sample(self.u, grid="control")
        self.plan = np.asarray(U, dtype=float).reshape(s.horizon + 1, s.model.nu)[: s.horizon]
        return self.plan.copy()


def do_mpc_pa(cfg: Config, mean: np.ndarray | None = None, variance: np.ndarray | None = None,
              goal: np.ndarray | None = None, *, track: Track | None = None, n_objects: int | None = None,
              ipopt_options: dict[str, Any] | None = None) -> DoMpcPA:
    """The PA's MPC of ``cfg`` (its ``robots.pa`` model, horizon, dt, task and IPOPT options) in
    do-mpc, on a static belief (the objects' means (N, 2) and variances (N,)) or a moving one
    (``track``, :func:`escortopt.motion.track`), towards ``goal`` (2,; the scenario's if not given)."""
    N = _n_objects(mean, track, n_objects)
    return DoMpcPA(PaSpec.from_config(cfg, N, ipopt_options), mean, variance,
                   cfg.scenario.goal if goal is None else goal, track)


def rockit_pa(cfg: Config, mean: np.ndarray | None = None, variance: np.ndarray | None = None,
              goal: np.ndarray | None = None, *, track: Track | None = None, n_objects: int | None = None,
              ipopt_options: dict[str, Any] | None = None) -> RockitPA:
    """The PA's problem of ``cfg`` as a rockit ``Ocp``; the arguments are :func:`do_mpc_pa`'s."""
    N = _n_objects(mean, track, n_objects)
    return RockitPA(PaSpec.from_config(cfg, N, ipopt_options), mean, variance,
                    cfg.scenario.goal if goal is None else goal, track)


def _n_objects(mean, track: Track | None, n_objects: int | None) -> int:
    if track is not None:
        return int(np.asarray(track.var).shape[1])
    if mean is not None:
        return int(np.asarray(mean).reshape(-1, 2).shape[0])
    if n_objects is None:
        raise ValueError("give the belief (mean and variance, or track) or n_objects")
    return int(n_objects)
