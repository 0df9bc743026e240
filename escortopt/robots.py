"""Robot models: the one seam between a robot's motion and everything that plans with it.

A :class:`RobotModel` is what the planners, the simulator, the figures and the symbolic
rewards know of a robot.  Its state starts with the pose ``(x, y, heading)`` (further
components follow: the bicycle's speed); its controls are a vector of ``nu`` entries
held over one period ``dt``, bounded by the arrays ``lower`` and ``upper``.  A control
sequence over a horizon is ``(T, nu)``, a batch of them ``(K, T, nu)``.  Each model gives:

* ``step(state, u, dt)`` -- the exact one-step map (numpy);
* ``rollout(x0, U, dt)`` -- the batched states ``(K, T+1, nx)`` (numpy reference) and
  ``positions(x0, U, dt, fast)`` -- the positions ``(K, T, 2)`` after each control, on
  the compiled fast path of :mod:`escortopt.kernels` when ``fast``;
* ``sym_step`` / ``sym_rollout`` -- the CasADi twin, with the model's parameters as a
  symbolic vector (``param_names``; numbers from ``param_values``) so that one built graph
  serves any parameter values; ``state_lower`` / ``state_upper`` are bounds a gradient
  solver imposes on the states at the nodes (the bicycle's speed);
* ``clearance(state, u, dt, points)`` -- the exact minimum distance from the path swept in
  one step to each point (the collision and goal checks);
* ``reach(state, T, dt)`` -- the farthest the robot can get from where it is within ``T``
  steps (the compiled kernels cull objects beyond it).

Built in: :class:`Unicycle` (the paper's: fixed speed, turn rate), :class:`Bicycle` (the
kinematic bicycle, centre-of-gravity form, docs/robots.md) and :class:`CasadiRobot` (any
robot given as a CasADi step function, saved to a file; see ``examples/custom_robot.py``).
:func:`robot_model` builds the model a :class:`~escortopt.params.Robot` config section
names.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from . import codegen, dynamics, kernels
from .params import step_file_sha256

SX = ca.SX


def _sym_sinc(h):
    """sin(h)/h, smooth through 0 (CasADi has no sinc): a Taylor polynomial near 0."""
    return ca.if_else(ca.fabs(h) < 1e-4, 1 - h**2 / 6 + h**4 / 120, ca.sin(h) / h)


class RobotModel(ABC):
    """One robot's motion model; see the module docstring."""

    name: str = "robot"
    state_names: tuple[str, ...] = ("x", "y", "heading")
    control_names: tuple[str, ...] = ()
    param_names: tuple[str, ...] = ()

    lower: np.ndarray
    upper: np.ndarray

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @property
    def half_range(self) -> np.ndarray:
        """(nu,) half the width of each control's bound: the samplers' scale."""
        return 0.5 * (self.upper - self.lower)

    @property
    def neutral(self) -> np.ndarray:
        """(nu,) the control a plan is padded with and a sampler is centred on (zero,
        moved into the bounds)."""
        return np.clip(np.zeros(self.nu), self.lower, self.upper)

    @property
    def state_lower(self) -> np.ndarray:
        """(nx,) bounds on the states at the nodes, for the gradient solvers (-inf: none)."""
        return np.full(self.nx, -np.inf)

    @property
    def state_upper(self) -> np.ndarray:
        return np.full(self.nx, np.inf)

    def clip(self, U: np.ndarray) -> np.ndarray:
        """Controls (..., nu) clipped to the bounds."""
        return np.clip(np.asarray(U, dtype=float), self.lower, self.upper)

    def batch(self, U: np.ndarray) -> np.ndarray:
        """U as a control batch (K, T, nu), checked: a clear error for any other shape."""
        U = np.asarray(U, dtype=float)
        if U.ndim != 3 or U.shape[2] != self.nu:
            raise ValueError(f"{self.name} controls must be a batch (K, T, {self.nu}) of "
                             f"({', '.join(self.control_names)}), got shape {U.shape}")
        return U

    @abstractmethod
    def start(self, x: float, y: float, heading: float) -> np.ndarray:
        """The start state (nx,) at the pose (x, y, heading); the other components are the
        model's start values (the bicycle's ``v_start``)."""

    def speed(self, state: np.ndarray) -> float:
        """The robot's speed in this state, m/s."""
        return float(state[3])

    @abstractmethod
    def step(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The exact next state (nx,) after control u (nu,) held for dt (clipped first)."""

    def rollout(self, x0: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
        """States (K, T+1, nx) of the control batch U (K, T, nu) from x0 (nx,)."""
        U = np.asarray(U, dtype=float)
        K, T = U.shape[:2]
        X = np.empty((K, T + 1, self.nx))
        X[:, 0] = x0
        for k in range(K):
            for t in range(T):
                X[k, t + 1] = self.step(X[k, t], U[k, t], dt)
        return X

    def positions(self, x0: np.ndarray, U: np.ndarray, dt: float, fast: bool = False) -> np.ndarray:
        """Positions (K, T, 2) after each control of the batch U (K, T, nu), now excluded."""
        return self.rollout(x0, U, dt)[:, 1:, :2]

    @abstractmethod
    def sym_step(self, x, u, dt, p):
        """CasADi next state (nx) of state x (nx), control u (nu), dt and parameters p."""

    def sym_rollout(self, x0, U, dt, p):
        """CasADi states (nx, T+1) under the controls U (T, nu), from x0 (nx)."""
        cols, x = [x0], x0
        for t in range(U.shape[0]):
            x = self.sym_step(x, U[t, :].T, dt, p)
            cols.append(x)
        return ca.horzcat(*cols)

    def param_values(self) -> np.ndarray:
        """The numbers of ``param_names``, in order."""
        return np.array([float(getattr(self, n)) for n in self.param_names])

    @abstractmethod
    def clearance(self, state: np.ndarray, u: np.ndarray, dt: float, points: np.ndarray) -> np.ndarray:
        """Exact minimum distance (N,) from the path of one step to each point (N, 2)."""

    @abstractmethod
    def reach(self, state: np.ndarray, T: int, dt: float) -> float:
        """An upper bound on the distance from the robot's position to any position it
        can reach within T steps (the path length at the fastest it can go)."""

    def step_function(self) -> ca.Function:
        """The one-step map as a named CasADi Function (for export and outside use)."""
        x, u, dt = SX.sym("state", self.nx), SX.sym("control", self.nu), SX.sym("dt")
        p = [SX.sym(n) for n in self.param_names]
        return ca.Function(f"{self.name}_step", [x, u, dt, *p], [self.sym_step(x, u, dt, ca.vertcat(*p))],
                           ["state", "control", "dt", *self.param_names], ["next_state"])

    def describe(self) -> dict[str, Any]:
        """Name, sizes, bounds and parameters, for records and printing."""
        return {"model": self.name, "state": list(self.state_names), "controls": list(self.control_names),
                "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "params": dict(zip(self.param_names, self.param_values().tolist(), strict=True))}


# ------------------------------------------------------------------------------ unicycle


class Unicycle(RobotModel):
    """The paper's robot: fixed forward speed, one control, the turn rate in
    ``[-u_max, u_max]``; state ``(x, y, theta)``.  Exact for a turn rate held over a step
    (:mod:`escortopt.dynamics`; compiled rollout :func:`escortopt.kernels.rollout_positions`)."""

    name = "unicycle"
    state_names = ("x", "y", "theta")
    control_names = ("turn_rate",)
    param_names = ("speed", "u_max")

    def __init__(self, speed: float, u_max: float):
        self.v, self.u_max = float(speed), float(u_max)
        self.lower, self.upper = np.array([-self.u_max]), np.array([self.u_max])

    def param_values(self) -> np.ndarray:
        return np.array([self.v, self.u_max])

    def start(self, x, y, heading):
        return np.array([x, y, heading], dtype=float)

    def speed(self, state):
        return self.v

    def step(self, state, u, dt):
        return dynamics.step(state, np.asarray(u, float).reshape(-1)[0], self.v, dt, self.u_max)

    def rollout(self, x0, U, dt):
        return dynamics.rollout(x0, self.batch(U)[..., 0], self.v, dt, self.u_max)

    def positions(self, x0, U, dt, fast=False):
        U = self.batch(U)[..., 0]
        if fast:
            return kernels.rollout_positions(x0, U, self.v, dt, self.u_max)
        return dynamics.rollout(x0, U, self.v, dt, self.u_max)[:, 1:, :2]

    def sym_step(self, x, u, dt, p):
        a = 0.5 * u[0] * dt
        s = p[0] * dt * _sym_sinc(a)
        return ca.vertcat(x[0] + s * ca.cos(x[2] + a), x[1] + s * ca.sin(x[2] + a), x[2] + u[0] * dt)

    def sym_rollout(self, x0, U, dt, p):
        # the turn rate clipped to +-u_max, as the numpy rollout does (gradient solvers
        # bound U to the same box, so the clip is inactive where they evaluate)
        cols, x = [x0], x0
        for t in range(U.shape[0]):
            x = self.sym_step(x, ca.fmax(ca.fmin(U[t, 0], p[1]), -p[1]), dt, p)
            cols.append(x)
        return ca.horzcat(*cols)

    def clearance(self, state, u, dt, points):
        return dynamics.min_distance_along_step(state, float(np.asarray(u).reshape(-1)[0]), self.v, dt, self.u_max,
                                                points)

    def reach(self, state, T, dt):
        return self.v * dt * T


# ------------------------------------------------------------------------------ bicycle


def bicycle_arc(v0, a, dt, v_max):
    """Arc length s and end speed of one step of a speed v0 in [0, v_max] under the
    acceleration a held for dt, the speed clipped to [0, v_max] inside the step
    (piecewise: it stops at t* = -v0/a, or saturates at t* = (v_max - v0)/a).  numpy,
    broadcasting."""
    v0, a = np.asarray(v0, dtype=float), np.asarray(a, dtype=float)
    v1 = v0 + a * dt
    s = v0 * dt + 0.5 * a * dt * dt
    with np.errstate(divide="ignore", invalid="ignore"):
        stop = (a < 0) & (v1 < 0)
        s = np.where(stop, v0 * v0 / (2 * np.abs(a)), s)
        sat = (a > 0) & (v1 > v_max)
        ts = (v_max - v0) / a
        s = np.where(sat, v0 * ts + 0.5 * a * ts * ts + v_max * (dt - ts), s)
    return s, np.clip(v1, 0.0, v_max)


def bicycle_arc_expr(v0, a, dt, v_max):
    """CasADi form of :func:`bicycle_arc`: (s, end speed) for a speed v0 in [0, v_max]
    under the acceleration a held for dt, the speed clipped piecewise inside the step.
    The divisions are guarded, so the branch not taken is finite (and so is its
    derivative)."""
    v1 = v0 + a * dt
    s = v0 * dt + 0.5 * a * dt * dt
    stop = ca.logic_and(a < 0, v1 < 0)
    s = ca.if_else(stop, v0 * v0 / (2 * ca.fabs(ca.if_else(stop, a, -1.0))), s)
    sat = ca.logic_and(a > 0, v1 > v_max)
    ts = (v_max - v0) / ca.if_else(sat, a, 1.0)
    s = ca.if_else(sat, v0 * ts + 0.5 * a * ts * ts + v_max * (dt - ts), s)
    return s, ca.fmin(ca.fmax(v1, 0.0), v_max)


def bicycle_step_expr(x, u, dt, l_f, l_r, delta_max, a_min, a_max, v_max):
    """CasADi form of :meth:`Bicycle.step`, the motion the simulator steps: the controls
    u = (a, delta) clipped to ``[a_min, a_max] x [-delta_max, delta_max]``, the start speed
    x[3] to ``[0, v_max]``, and the speed clipped piecewise to ``[0, v_max]`` inside the
    step (:func:`bicycle_arc_expr`).  Every parameter may be a symbol.  Piecewise smooth
    (``if_else``, ``fmin`` / ``fmax``); with the controls inside their bounds and the speed
    inside ``[0, v_max]`` over the step it is :meth:`Bicycle.sym_step`, the unclipped
    form the gradient solvers use."""
    a = ca.fmin(ca.fmax(u[0], a_min), a_max)
    delta = ca.fmin(ca.fmax(u[1], -delta_max), delta_max)
    beta = ca.atan(l_r / (l_f + l_r) * ca.tan(delta))
    k = ca.sin(beta) / l_r
    s, v1 = bicycle_arc_expr(ca.fmin(ca.fmax(x[3], 0.0), v_max), a, dt, v_max)
    h = 0.5 * k * s
    c = s * _sym_sinc(h)
    th = x[2] + beta + h
    return ca.vertcat(x[0] + c * ca.cos(th), x[1] + c * ca.sin(th), x[2] + k * s, v1)


class Bicycle(RobotModel):
    """The kinematic bicycle in centre-of-gravity form (Kong et al. 2015; docs/robots.md).

    State ``(x, y, psi, v)``, controls ``(a, delta)``: acceleration in ``[a_min, a_max]``
    and front steering angle in ``[-delta_max, delta_max]``::

        beta = atan(l_r / (l_f + l_r) tan delta)
        x' = v cos(psi + beta),  y' = v sin(psi + beta),  psi' = (v / l_r) sin beta,  v' = a

    With ``(a, delta)`` held over a step the curvature ``k = sin(beta) / l_r`` is constant,
    so the path is a circular arc of length ``s`` whatever the speed does; the step is
    exact in closed form, with the speed clipped to ``[0, v_max]`` piecewise inside the
    step (:func:`bicycle_arc`).  The symbolic twin the gradient solvers plan on
    (``sym_step``) is the unclipped closed form (speed affine in the accelerations): they
    bound ``v`` at the nodes instead (``state_lower`` / ``state_upper``), and where the
    speed stays in its bounds the two agree.  :func:`bicycle_step_expr` is the clipped
    step itself in CasADi (what ``escortopt export`` writes as ``bicycle_step``).
    """

    name = "bicycle"
    state_names = ("x", "y", "psi", "v")
    control_names = ("a", "delta")
    param_names = ("l_f", "l_r")

    def __init__(self, l_f: float, l_r: float, delta_max: float, a_min: float, a_max: float, v_max: float,
                 v_start: float):
        self.l_f, self.l_r, self.delta_max = float(l_f), float(l_r), float(delta_max)
        self.a_min, self.a_max, self.v_max, self.v_start = float(a_min), float(a_max), float(v_max), float(v_start)
        self.lower = np.array([self.a_min, -self.delta_max])
        self.upper = np.array([self.a_max, self.delta_max])

    @property
    def state_lower(self):
        return np.array([-np.inf, -np.inf, -np.inf, 0.0])

    @property
    def state_upper(self):
        return np.array([np.inf, np.inf, np.inf, self.v_max])

    @property
    def turning_radius(self) -> float:
        """The tightest turning radius of the centre of gravity, m."""
        return self.l_r / math.sin(math.atan(self.l_r / (self.l_f + self.l_r) * math.tan(self.delta_max)))

    def start(self, x, y, heading):
        return np.array([x, y, heading, self.v_start], dtype=float)

    def _beta_k(self, delta):
        beta = np.arctan(self.l_r / (self.l_f + self.l_r) * np.tan(delta))
        return beta, np.sin(beta) / self.l_r

    def step(self, state, u, dt):
        state = np.asarray(state, dtype=float)
        a, delta = self.clip(np.asarray(u, float).reshape(2))
        beta, k = self._beta_k(delta)
        s, v1 = bicycle_arc(min(max(state[3], 0.0), self.v_max), a, dt, self.v_max)
        h = 0.5 * k * s
        th = state[2] + beta + h
        c = s * dynamics.sinc(h)
        return np.array([state[0] + c * np.cos(th), state[1] + c * np.sin(th), state[2] + k * s, v1])

    def rollout(self, x0, U, dt):
        U = self.clip(self.batch(U))
        K, T = U.shape[:2]
        X = np.empty((K, T + 1, 4))
        X[:, 0] = x0
        beta, k = self._beta_k(U[..., 1])
        for t in range(T):
            x = X[:, t]
            s, v1 = bicycle_arc(np.clip(x[:, 3], 0.0, self.v_max), U[:, t, 0], dt, self.v_max)
            h = 0.5 * k[:, t] * s
            th = x[:, 2] + beta[:, t] + h
            c = s * dynamics.sinc(h)
            X[:, t + 1, 0] = x[:, 0] + c * np.cos(th)
            X[:, t + 1, 1] = x[:, 1] + c * np.sin(th)
            X[:, t + 1, 2] = x[:, 2] + k[:, t] * s
            X[:, t + 1, 3] = v1
        return X

    def positions(self, x0, U, dt, fast=False):
        if fast:
            return kernels.bicycle_positions(x0, self.batch(U), dt, self.l_f, self.l_r, self.delta_max, self.a_min,
                                             self.a_max, self.v_max)
        return self.rollout(x0, U, dt)[:, 1:, :2]

    def sym_step(self, x, u, dt, p):
        l_f, l_r = p[0], p[1]
        beta = ca.atan(l_r / (l_f + l_r) * ca.tan(u[1]))
        k = ca.sin(beta) / l_r
        s = x[3] * dt + 0.5 * u[0] * dt**2
        h = 0.5 * k * s
        c = s * _sym_sinc(h)
        th = x[2] + beta + h
        return ca.vertcat(x[0] + c * ca.cos(th), x[1] + c * ca.sin(th), x[2] + k * s, x[3] + u[0] * dt)

    def clearance(self, state, u, dt, points):
        a, delta = self.clip(np.asarray(u, float).reshape(2))
        beta, k = self._beta_k(delta)
        s, _ = bicycle_arc(min(max(float(state[3]), 0.0), self.v_max), a, dt, self.v_max)
        return arc_clearance(state[:2], float(state[2] + beta), float(k), float(s), points)

    def reach(self, state, T, dt):
        # the path length at full acceleration: the speed rises at a_max to v_max
        v0 = min(max(float(state[3]), 0.0), self.v_max)
        total, v = 0.0, v0
        for _ in range(T):
            s, v = bicycle_arc(v, self.a_max, dt, self.v_max)
            total += float(s)
        return total


def arc_clearance(p0, heading: float, curvature: float, length: float, points: np.ndarray) -> np.ndarray:
    """Exact minimum distance (N,) from the arc that starts at p0 (2,) in direction
    ``heading`` with signed ``curvature`` (1/m, left positive) and ``length`` (m) to each
    point (N, 2); a segment when the curvature is (nearly) zero."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if points.shape[0] == 0:
        return np.zeros(0)
    p0 = np.asarray(p0, dtype=float)
    sweep = curvature * length
    h = 0.5 * sweep
    end = p0 + length * float(dynamics.sinc(h)) * np.array([math.cos(heading + h), math.sin(heading + h)])
    if abs(sweep) < 1e-9:
        return dynamics.arc_distance(points, p0, end, None, 0.0, sweep)
    rho = 1.0 / curvature
    centre = p0 + rho * np.array([-math.sin(heading), math.cos(heading)])
    return dynamics.arc_distance(points, p0, end, centre, abs(rho), sweep)


# ------------------------------------------------------------------------------ your own


class CasadiRobot(RobotModel):
    """A robot given only as a CasADi step function ``(state, control, dt[, params]) ->
    next_state``, its control bounds and (optionally) its parameter values.

    The state starts with ``(x, y, heading)``.  The samplers roll it out over all samples
    at once: where the system's C compiler can build it, the step compiled as a loop over
    the samples' vector lanes (:func:`escortopt.codegen.lanes`: CasADi's arithmetic, with
    glibc's vector sin / cos / exp; the states agree with CasADi's to about 1e-15
    relative); else CasADi's graph of the horizon mapped over the samples (compiled with
    :func:`escortopt.codegen.compiled`, bit for bit CasADi's virtual machine, or that
    machine itself).  The gradient solvers use the expression directly.  Its one-step clearance is checked by
    sub-stepping (``substeps`` points along the step, with the model's own step at
    ``dt / substeps``), which is exact only to the distance travelled between two
    sub-steps; ``max_speed`` (m/s) bounds the reach for the object culling (None: no
    culling) and is the speed reported when the state has no speed component
    (``speed_index``).
    """

    name = "casadi"

    def __init__(self, step: ca.Function, lower, upper, params=(), start_extra=(), max_speed: float | None = None,
                 substeps: int = 20, speed_index: int | None = None, state_lower=None, state_upper=None,
                 name: str | None = None):
        if step.n_in() not in (3, 4) or step.n_out() != 1:
            raise ValueError(f"a robot's step function takes (state, control, dt[, params]) and returns the next "
                             f"state; {step.name()!r} has {step.n_in()} inputs and {step.n_out()} outputs")
        self.fn = step.expand() if step.is_a("MXFunction") else step  # SX: inlined in the samplers' graphs
        nx, nu = step.size1_in(0), step.size1_in(1)
        if nx < 3 or step.size1_out(0) != nx:
            raise ValueError(f"a robot's state starts with (x, y, heading) and its step keeps its size: "
                             f"{step.name()!r} maps {nx} states to {step.size1_out(0)}")
        self.state_names = tuple(step.name_in(0) + f"[{i}]" for i in range(nx))
        self.control_names = tuple(step.name_in(1) + f"[{i}]" for i in range(nu))
        self.lower, self.upper = np.asarray(lower, dtype=float).reshape(nu), np.asarray(upper, dtype=float).reshape(nu)
        self.params = np.asarray(params, dtype=float).reshape(-1)
        n_p = step.size1_in(3) if step.n_in() == 4 else 0
        if len(self.params) != n_p:
            raise ValueError(f"{step.name()!r} takes {n_p} parameters, got {len(self.params)}")
        self.param_names = tuple(f"p[{i}]" for i in range(n_p))
        self.start_extra = np.asarray(start_extra, dtype=float).reshape(-1)
        if len(self.start_extra) != nx - 3:
            raise ValueError(f"{step.name()!r}'s state has {nx - 3} components after (x, y, heading): "
                             f"start_extra needs {nx - 3} values, got {len(self.start_extra)}")
        self.max_speed, self.substeps, self.speed_index = max_speed, int(substeps), speed_index
        self._state_lower = np.full(nx, -np.inf) if state_lower is None else np.asarray(state_lower, float)
        self._state_upper = np.full(nx, np.inf) if state_upper is None else np.asarray(state_upper, float)
        if name:
            self.name = name
        self._batched: dict[tuple[int, int], ca.Function] = {}
        self._lanes: codegen.Lanes | bool | None = False  # False: not built yet

    step_file_sha256: str | None = None
    """The SHA-256 of the file the step was loaded from (:func:`robot_model`; None: not from a file)."""

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        if self.step_file_sha256 is not None:
            out["step_file_sha256"] = self.step_file_sha256
        return out

    @classmethod
    def load(cls, path: str, **kwargs) -> CasadiRobot:
        """A robot whose step function was saved with ``casadi.Function.save``."""
        return cls(ca.Function.load(str(path)), **kwargs)

    @property
    def state_lower(self):
        return self._state_lower

    @property
    def state_upper(self):
        return self._state_upper

    def param_values(self):
        return self.params.copy()

    def start(self, x, y, heading):
        return np.concatenate([[x, y, heading], self.start_extra])

    def speed(self, state):
        if self.speed_index is not None:
            return float(state[self.speed_index])
        return float("nan") if self.max_speed is None else float(self.max_speed)

    def _call(self, x, u, dt, p=None):
        args = [x, u, dt] + ([self.params if p is None else p] if len(self.param_names) else [])
        return self.fn(*args)

    def step(self, state, u, dt):
        return np.asarray(self._call(state, self.clip(np.asarray(u, float).reshape(self.nu)), dt), float).ravel()

    def horizon_graph(self, T: int, K: int) -> ca.Function:
        """(x0 (nx), U (nu, T*K), dt, p) -> states (nx, T*K): the horizon unrolled in one
        SX graph, mapped over the K samples (column k*T + t), in CasADi's virtual machine."""
        x0, U, dt = SX.sym("x0", self.nx), SX.sym("U", self.nu, T), SX.sym("dt")
        p = SX.sym("p", len(self.param_names))
        cols, x = [], x0
        for t in range(T):
            x = self._call(x, U[:, t], dt, p)
            cols.append(x)
        horizon = ca.Function("horizon", [x0, U, dt, p], [ca.horzcat(*cols)])
        return horizon.map(K, [True, False, True, True], [False])

    def _rollout_fn(self, T: int, K: int) -> ca.Function:
        """:meth:`horizon_graph`, compiled with the system's C compiler where there is one: the
        same results, bit for bit, about 2.8x faster (escortopt.codegen); else CasADi's
        virtual machine.  Built once for each (T, K)."""
        key = (T, K)
        if key not in self._batched:
            mapped = self.horizon_graph(T, K)
            self._batched[key] = codegen.compiled(mapped) or mapped
        return self._batched[key]

    def lanes(self) -> codegen.Lanes | None:
        """The step compiled as a loop over the samples (:func:`escortopt.codegen.lanes`,
        built on first use), or None where it cannot be (the rollout then goes through
        :meth:`_rollout_fn`)."""
        if self._lanes is False:
            self._lanes = codegen.lanes(self.fn)
        return self._lanes if isinstance(self._lanes, codegen.Lanes) else None

    def rollout(self, x0, U, dt):
        U = self.clip(self.batch(U))
        K, T = U.shape[:2]
        x0 = np.asarray(x0, float).reshape(self.nx)
        X = np.empty((K, T + 1, self.nx))
        X[:, 0] = x0
        fast = self.lanes()
        if fast is not None:  # vectorised over the samples, to rounding CasADi's own results
            out = fast(np.repeat(x0[:, None], K, 1), U.transpose(1, 2, 0), dt, self.params)  # (T, nx, K)
            X[:, 1:] = out.transpose(2, 0, 1)
            return X
        Ucols = U.transpose(2, 0, 1).reshape(self.nu, K * T)  # column k*T + t
        out = np.asarray(self._rollout_fn(T, K)(x0, Ucols, dt, self.params), dtype=float)
        X[:, 1:] = out.reshape(self.nx, K, T).transpose(1, 2, 0)
        return X

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_batched"], state["_lanes"] = {}, False  # compiled code is rebuilt (from the cache) where it is used
        return state

    def sym_step(self, x, u, dt, p):
        return self._call(x, u, dt, p)

    def clearance(self, state, u, dt, points):
        points = np.atleast_2d(np.asarray(points, dtype=float))
        if points.shape[0] == 0:
            return np.zeros(0)
        n = self.substeps
        U = np.broadcast_to(self.clip(np.asarray(u, float).reshape(self.nu)), (1, n, self.nu))
        X = self.rollout(np.asarray(state, float), U, dt / n)[0, :, :2]  # (n+1, 2)
        # the segments between the sub-step points, each checked exactly
        a, b = X[:-1], X[1:]
        seg = b - a
        L2 = np.maximum((seg * seg).sum(-1), 1e-300)
        t = np.clip(((points[:, None, :] - a) * seg).sum(-1) / L2, 0.0, 1.0)
        d = np.linalg.norm(points[:, None, :] - (a + t[..., None] * seg), axis=-1)
        return d.min(axis=1)

    def reach(self, state, T, dt):
        return math.inf if self.max_speed is None else float(self.max_speed) * dt * T


# ------------------------------------------------------------------------------ from config


@lru_cache(maxsize=64)
def _casadi_robot(path: str, sha256: str, lower, upper, params, start_extra, max_speed, substeps, speed_index,
                  state_lower, state_upper) -> CasadiRobot:
    """The robot of the step file at ``path`` whose content has the hash ``sha256`` (the
    cache's key: an edited file is loaded again)."""
    robot = CasadiRobot.load(path, lower=lower, upper=upper, params=params, start_extra=start_extra,
                             max_speed=max_speed, substeps=substeps, speed_index=speed_index,
                             state_lower=state_lower, state_upper=state_upper)
    robot.step_file_sha256 = sha256
    return robot


def robot_model(spec) -> RobotModel:
    """The model a :class:`~escortopt.params.Robot` config section describes."""
    if spec.model == "unicycle":
        return Unicycle(spec.speed, spec.u_max)
    if spec.model == "bicycle":
        return Bicycle(spec.l_f, spec.l_r, spec.delta_max, spec.a_min, spec.a_max, spec.v_max, spec.v_start)
    if spec.model == "casadi":
        def opt(v):
            return None if v is None else tuple(v)
        return _casadi_robot(spec.step_file, step_file_sha256(spec.step_file), tuple(spec.control_lower),
                             tuple(spec.control_upper),
                             tuple(spec.parameters), tuple(spec.start_extra), spec.max_speed, spec.substeps,
                             spec.speed_index, opt(spec.state_lower), opt(spec.state_upper))
    raise ValueError(f"robot model must be 'unicycle', 'bicycle' or 'casadi', got {spec.model!r}")
