"""A real peer for :mod:`escortopt.solvers.ilqr`: crocoddyl's box-constrained feasibility-driven DDP
(``crocoddyl.SolverBoxFDDP``; Mastalli et al. 2020, "Crocoddyl: an efficient and versatile
framework for multi-contact optimal control", and 2022, "A feasibility-driven approach to
control-limited DDP") on the same PA problems, with an action model built from the same
CasADi pieces iLQR's problem is built from.

crocoddyl is an optional extra (``pip install 'escortopt[peer]'``, best in a venv of its
own: docs/ilqr.md, "The crocoddyl peer"); it is imported only when a peer is built, and
its absence is one line (:class:`PeerMissing`, a ConfigError: ``escortopt peer`` exits 2).

**The action model.** crocoddyl's problems are sums of stage costs ``l_t(x_t, u_t)`` and a
terminal cost; the PA's reward with the closed-form avoid term is one (a sum over its nodes
of log-expectations and the reach term), so the stage cost of node t is ``-r(x_t)``, ``r``
the PA's reward of a one-node plan: :func:`~escortopt.solvers.symbolic_reward.state_reward` at
horizon 1, the same parameter vector ``p`` (the PA's layout does not depend on the
horizon).  The total is then exactly iLQR's cost ``-R(X)`` (checked at every start,
:class:`PeerError` if not: the 'exact' estimator and the escorts' rewards are not
stage-wise).  Node 0's state is the fixed current state (no cost), nodes 1 .. T-1 are
running models (the step ``model.sym_step`` and its Jacobians, the cost's gradient and
Hessian in x; none in u), node T the terminal model.  Each node evaluates one flat CasADi
Function per ``calc`` (the step, the cost and their derivatives, through CasADi's buffer
API) and ``calcDiff`` copies the derivatives of its last ``calc`` when the point is the
same (crocoddyl's solvers call ``calcDiff`` after ``calc`` at the same point).  crocoddyl's
DDP is Gauss-Newton in the dynamics (no ``f_xx`` terms): that is its algorithm, as
published, and the difference from iLQR's default full DDP.

The controls' box is the model's (``u_lb``, ``u_ub``); a model with state bounds (the
bicycle's speed) is refused (:class:`PeerError`): crocoddyl's box solvers bound only the
controls.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from escortopt.params import ConfigError

from .ilqr import _Flat
from .symbolic_reward import BoundedCache, RewardKey, state_reward

INSTALL = ("the optional extra 'peer' (crocoddyl==3.2.1, best in a venv of its own: docs/solvers.md, "
           "'The crocoddyl peer')")
"""How to get the peer, for the one-line error."""


class PeerMissing(ConfigError):
    """crocoddyl is not installed."""


class PeerError(ConfigError):
    """A problem the peer cannot pose (not stage-wise, or with state bounds)."""


def import_crocoddyl() -> Any:
    """The crocoddyl module, or :class:`PeerMissing` (one line, with how to install it)."""
    try:
        import crocoddyl
    except ImportError:
        raise PeerMissing(f"crocoddyl is not installed: the peer is {INSTALL}") from None
    return crocoddyl


@dataclass(frozen=True)
class _StageFunctions:
    running: ca.Function  # [x; u; p] -> [x_next; cost; f_x (col-major); f_u; l_x; l_xx]
    terminal: ca.Function  # [x; p] -> [cost; l_x; l_xx]


_STAGES: BoundedCache = BoundedCache()


def stage_functions(key: RewardKey) -> _StageFunctions:
    """The node functions of one PA problem structure, built once (bounded cache)."""
    return _STAGES.get_or_build(key, lambda: _build_stages(key))


def check_key(key: RewardKey) -> None:
    """:class:`PeerError` unless the peer can pose this problem."""
    m = key.model
    if key.method != "pa":
        raise PeerError(f"the crocoddyl peer solves PA problems only, got a {key.method!r} escort's")
    if not (key.full_covariance or key.estimator == "closed"):
        raise PeerError(f"the crocoddyl peer needs a stage-wise reward (planner.estimator = 'closed'), got "
                        f"{key.estimator!r}")
    if np.isfinite(m.state_lower).any() or np.isfinite(m.state_upper).any():
        raise PeerError(f"the crocoddyl peer bounds controls only; the {m.name} model has state bounds")


def _build_stages(key: RewardKey) -> _StageFunctions:
    check_key(key)
    sr = state_reward(replace(key, horizon=1))
    m = key.model
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    cost = -ca.substitute(sr.expr, sr.X, x)
    xn = m.sym_step(x, u, sr.dt, sr.model)
    lx, lxx = ca.gradient(cost, x), ca.hessian(cost, x)[0]
    running = ca.Function("crocoddyl_running", [ca.vertcat(x, u, sr.p)], [ca.densify(ca.vertcat(
        xn, cost, ca.vec(ca.jacobian(xn, x)), ca.vec(ca.jacobian(xn, u)), lx, ca.vec(lxx)))])
    terminal = ca.Function("crocoddyl_terminal", [ca.vertcat(x, sr.p)],
                           [ca.densify(ca.vertcat(cost, lx, ca.vec(lxx)))])
    return _StageFunctions(running, terminal)


def _node_class(croc: Any) -> type:
    """crocoddyl.ActionModelAbstract's subclass for one node (made once crocoddyl is imported)."""

    class Node(croc.ActionModelAbstract):
        """One node: a running model (``running`` given) or the terminal one; ``weight`` 0 for
        node 0 (its state is the fixed current state)."""

        def __init__(self, fns: _StageFunctions, nx: int, nu: int, lower: np.ndarray, upper: np.ndarray,
                     weight: float, terminal: bool):
            croc.ActionModelAbstract.__init__(self, croc.StateVector(nx), nu, 1)
            self.u_lb, self.u_ub = np.asarray(lower, float), np.asarray(upper, float)
            self.nx_, self.nu_, self.weight, self.terminal = nx, nu, float(weight), terminal
            self.flat = _Flat(fns.terminal if terminal else fns.running)
            self.n_point = nx if terminal else nx + nu
            self.point = np.full(self.n_point, np.nan)  # where ``out`` was evaluated
            self.out = np.zeros_like(self.flat.out)

        def set_p(self, p: np.ndarray) -> None:
            self.flat.inp[self.n_point:] = p
            self.point[:] = np.nan

        def _eval(self, x, u) -> np.ndarray:
            inp, nx = self.flat.inp, self.nx_
            inp[:nx] = x
            if not self.terminal:
                inp[nx:self.n_point] = u
            if not np.array_equal(inp[:self.n_point], self.point):
                self.out[:] = self.flat()
                self.point[:] = inp[:self.n_point]
            return self.out

        def calc(self, data, x, u=None):
            nx = self.nx_
            if self.terminal or u is None:
                if self.terminal:
                    out = self._eval(x, None)
                    data.cost = self.weight * out[0]
                else:  # a running node asked for its state cost alone
                    out = self._eval(x, np.zeros(self.nu_))
                    data.cost = self.weight * out[nx]
                return
            out = self._eval(x, u)
            data.xnext[:] = out[:nx]
            data.cost = self.weight * out[nx]

        def calcDiff(self, data, x, u=None):
            nx, nu, w = self.nx_, self.nu_, self.weight
            if self.terminal:
                out = self._eval(x, None)
                data.Lx[:] = w * out[1:1 + nx]
                data.Lxx[:, :] = w * out[1 + nx:1 + nx + nx * nx].reshape(nx, nx, order="F")
                return
            out = self._eval(x, np.zeros(nu) if u is None else u)
            o = nx + 1
            data.Fx[:, :] = out[o:o + nx * nx].reshape(nx, nx, order="F")
            o += nx * nx
            Fu = data.Fu  # (nx, nu); eigenpy gives an (nx, 1) matrix as a vector
            Fu[...] = out[o:o + nx * nu].reshape(nx, nu, order="F").reshape(Fu.shape)
            o += nx * nu
            data.Lx[:] = w * out[o:o + nx]
            o += nx
            data.Lxx[:, :] = w * out[o:o + nx * nx].reshape(nx, nx, order="F")

    return Node


@dataclass
class PeerResult:
    """U (T, nu) the controls; converged: crocoddyl's own test (``th_stop``); iterations;
    cost: crocoddyl's total cost at the end (-reward)."""

    U: np.ndarray
    converged: bool
    iterations: int
    cost: float


class CrocoddylPA:
    """crocoddyl's SolverBoxFDDP on one PA problem structure (``key``); :meth:`solve` poses
    it at a state and parameters and solves it from a control plan.  ``th_stop``: crocoddyl's
    stopping threshold (its default 1e-9, on the squared gradient of the cost-to-go in the
    controls summed over the horizon); ``max_iter`` as iLQR's."""

    def __init__(self, key: RewardKey, max_iter: int = 100, th_stop: float = 1e-9, init_reg: float = 1e-9):
        croc = import_crocoddyl()
        check_key(key)
        self.key, self.max_iter, self.init_reg = key, int(max_iter), float(init_reg)
        m, T = key.model, key.horizon
        fns = stage_functions(key)
        Node = _node_class(croc)
        self.nodes = [Node(fns, m.nx, m.nu, m.lower, m.upper, 0.0 if t == 0 else 1.0, False) for t in range(T)]
        self.terminal = Node(fns, m.nx, m.nu, m.lower, m.upper, 1.0, True)
        self.problem = croc.ShootingProblem(np.zeros(m.nx), self.nodes, self.terminal)
        self.solver = croc.SolverBoxFDDP(self.problem)
        self.solver.th_stop = float(th_stop)

    def solve(self, x0: np.ndarray, p: np.ndarray, U0: np.ndarray) -> PeerResult:
        """From the plan U0 (T, nu) (clipped into the box; its rollout the feasible start)."""
        p = np.asarray(p, float)
        for node in (*self.nodes, self.terminal):
            node.set_p(p)
        self.problem.x0 = np.asarray(x0, float)
        m = self.key.model
        us = list(np.clip(np.asarray(U0, float).reshape(self.key.horizon, m.nu), m.lower, m.upper))
        xs = self.problem.rollout(us)
        converged = bool(self.solver.solve(xs, us, self.max_iter, True, self.init_reg))
        return PeerResult(np.array(self.solver.us, dtype=float).reshape(self.key.horizon, m.nu), converged,
                          int(self.solver.iter), float(self.solver.cost))

    def check_stagewise(self, x0: np.ndarray, p: np.ndarray, U: np.ndarray, reward: float) -> float:
        """The nodes' total cost at the rollout of U (T, nu) from x0 with parameters p, which
        must be -reward (the whole-trajectory reward there, e.g. IPOPT's evaluation):
        :class:`PeerError` if it is not (to 1e-9 relative).  Returns the total."""
        p = np.asarray(p, float)
        for node in (*self.nodes, self.terminal):
            node.set_p(p)
        self.problem.x0 = np.asarray(x0, float)
        us = list(np.asarray(U, float).reshape(self.key.horizon, self.key.model.nu))
        total = float(self.problem.calc(self.problem.rollout(us), us))
        if not abs(total + reward) <= 1e-9 * (1 + abs(reward)):
            raise PeerError(f"the nodes' total cost {total!r} is not -reward ({-reward!r}): the reward is not "
                            "stage-wise")
        return total
