"""The problems :func:`~escortopt.solvers.ilqr.algorithm.ilqr` solves: plain callables
(:class:`CallableProblem`: tests, toy problems) and one robot's reward built from
:mod:`escortopt.symbolic` (:class:`RewardProblem`).

The robot's problem (:class:`RewardProblem`): the cost is ``-reward`` (the only place the
reward is negated) of the same reward as IPOPT's and SCP's (:mod:`escortopt.solvers.symbolic_reward`,
same parameters, the escorts' smooth indicator), written as a function of the robot's own
node states ``X[1:]`` (:func:`~escortopt.solvers.symbolic_reward.state_reward`).  None of the rewards is
a sum of per-step stage costs in general (the PA's avoid term with the 'exact' estimator
couples the steps through each object's quadrature; an escort's reward is a function of its
whole predicted information), so the stage-wise model is:

* ``l_x``: the exact gradient of the whole-trajectory reward in each node state x_t;
* ``l_xx``: the block-diagonal (per-time) part of its Hessian in the states, ``d^2 J /
  dx_t^2``: exact for a stage-wise reward (the PA's with the closed-form avoid term: a sum
  over time of log-expectations), an approximation otherwise (the cross-time blocks, e.g.
  an escort's rank-N coupling through its information, are dropped);
* no control terms (the rewards depend on the controls only through the states).

With an exact gradient and a model that is positive definite after regularisation, every
accepted step is a descent step and the fixed points are the reward's KKT points (the box
ones): iLQR reaches IPOPT's optimum (tests/test_ilqr.py); the dropped blocks cost only the
rate (linear instead of quadratic convergence) on the escorts' rewards.

A model's state bounds at the nodes (the bicycle's speed in [0, v_max], which IPOPT imposes
as constraints) are an augmented-Lagrangian term per node (PHR form, weight
``state_penalty``): after an inner solve converges with a violation above
``constraint_tol``, the multipliers ``lambda <- max(0, lambda + w c)`` are updated and the
iterations go on.  The multipliers are shifted with the plan to the next step.

All numbers come from CasADi Functions built ONCE per problem structure (the
:class:`~escortopt.solvers.symbolic_reward.RewardKey`; kept in a bounded cache shared by every
solver): the step's Jacobians mapped over the horizon, the cost's gradient and diagonal
Hessian blocks, the rollout with feedback (and its cost) and, for ``ddp``, the Hessian of
``lambda' f`` per step.  The rollout and the model at its end are one Function of one
vector (the line search's first trial, which a warm re-solve nearly always accepts, costs
one call; a later trial calls the rollout alone), called through CasADi's buffer API
without converting arguments (:class:`_Built` lists their inputs and outputs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from ..symbolic_reward import BoundedCache, RewardKey, StateReward, state_reward
from .algorithm import Derivatives

# ------------------------------------------------------------------------------ problems from callables


class CallableProblem:
    """An :class:`IlqrProblem` from plain callables (tests, toy problems).

    step(x, u, t) -> next state; jacobians(x, u, t) -> (f_x, f_u); cost(X, U) -> J;
    quadratic(X, U) -> (lx, lxx, lu, luu, lux) as in :class:`Derivatives`; second(x, u, t)
    -> (nx, nx+nu, nx+nu) the step's Hessians (full DDP; optional)."""

    def __init__(self, x0, step, jacobians, cost, quadratic, lower, upper, scale=None, second=None):
        self.x0, self.step, self.jacobians, self.cost, self.quadratic = np.asarray(x0, float), step, jacobians, \
            cost, quadratic
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.scale = np.ones(self.lower.shape[1]) if scale is None else np.asarray(scale, float)
        self.second = second

    def forward(self, X, U, k, K, alpha):
        T = U.shape[0]
        Xn, Un = np.empty((T + 1, len(self.x0))), np.empty_like(U)
        Xn[0] = self.x0
        for t in range(T):
            u = U[t] + alpha * k[t] + (K[t] @ (Xn[t] - X[t]) if K.shape[2] else 0.0)
            Un[t] = np.clip(u, self.lower[t], self.upper[t])
            Xn[t + 1] = self.step(Xn[t], Un[t], t)
        return Xn, Un, float(self.cost(Xn, Un))

    def derivatives(self, X, U, second):
        T = U.shape[0]
        jac = [self.jacobians(X[t], U[t], t) for t in range(T)]
        lx, lxx, lu, luu, lux = self.quadratic(X, U)
        f2 = None
        if second:
            if self.second is None:
                raise ValueError("this problem has no second derivatives of its dynamics (ddp)")
            f2 = np.array([self.second(X[t], U[t], t) for t in range(T)])
        return Derivatives(np.array([j[0] for j in jac]), np.array([j[1] for j in jac]), lx, lxx, lu, luu, lux, f2)

    def forward_derivatives(self, X, U, k, K, alpha, second):
        Xn, Un, Jn = self.forward(X, U, k, K, alpha)
        return Xn, Un, Jn, self.derivatives(Xn, Un, second)


# ------------------------------------------------------------------------------ the robot's problem


@dataclass(frozen=True)
class _Built:
    """The CasADi Functions of one problem structure (see :func:`built_functions`).

    The three used per iteration take one dense vector, ``(Xr (nx, T+1), Ur (nu, T), k (nu,
    T), K (nu, nx*T), alpha)`` then the problem's constants ``(lo (nu), hi (nu), p, lam (2 nb,
    T), w)``, each column-major, and give one dense vector: the rollout with feedback ``X
    (nx, T+1), U (nu, T), J``, and for ``fused`` (``fused_ddp``) the model at the new
    trajectory, ``f_x (nx, nx*T), f_u (nx, nu*T), grad (nx, T), blocks (nx, nx*T)`` (and the
    step's Hessians ``(nz, nz*nx*T)``).  They are called through CasADi's buffer API
    (:class:`_Flat`), without converting arguments."""

    reward: StateReward
    forward: ca.Function  # the rollout with feedback and its cost (see above)
    fused: ca.Function  # the same and the model at the new trajectory
    fused_ddp: ca.Function  # the same and the step's Hessians
    violation: ca.Function  # (X (nx, T)) -> c (2 nb, T): the state bounds' c <= 0 (upper rows, then lower)
    reward_of: ca.Function  # (X (nx, T), p) -> reward
    bounded: tuple[int, ...]
    n_varying: int  # the length of the inputs' first part (Xr, Ur, k, K, alpha)


_BUILT: BoundedCache = BoundedCache()
"""Built iLQR Functions by RewardKey, shared by every IlqrSolver."""


def built_functions(key: RewardKey) -> _Built:
    """The iLQR Functions of one problem structure, built once (bounded cache)."""
    return _BUILT.get_or_build(key, lambda: _build(key))


def _build(key: RewardKey) -> _Built:
    sr = state_reward(key)
    m, T = key.model, key.horizon
    nx, nu = m.nx, m.nu
    p, X = sr.p, sr.X
    bounded = tuple(j for j in range(nx) if np.isfinite(m.state_lower[j]) or np.isfinite(m.state_upper[j]))
    nb = len(bounded)

    def step(x, u):
        return m.sym_step(x, u, sr.dt, sr.model)

    def bound_rows(Xn):
        """The state bounds as c <= 0: the upper rows, then the lower ones (an infinite bound: -1)."""
        rows = []
        for j in bounded:
            hi = m.state_upper[j]
            rows.append(Xn[j, :] - hi if np.isfinite(hi) else -ca.DM.ones(1, Xn.shape[1]))
        for j in bounded:
            lo = m.state_lower[j]
            rows.append(lo - Xn[j, :] if np.isfinite(lo) else -ca.DM.ones(1, Xn.shape[1]))
        return ca.vertcat(*rows) if rows else ca.SX(0, Xn.shape[1])

    lam, w = ca.SX.sym("lam", 2 * nb, T), ca.SX.sym("w")

    def cost(Xn, reward_expr):
        """-reward + the PHR augmented-Lagrangian term of the state bounds."""
        if not nb:
            return -reward_expr
        c = bound_rows(Xn)
        return -reward_expr + ca.sum1(ca.sum2((ca.fmax(0, lam + w * c) ** 2 - lam**2) / (2 * w)))

    J = cost(X, sr.expr)
    grad = ca.gradient(J, X)  # (nx, T)
    blocks = ca.horzcat(*[ca.jacobian(grad[:, t], X[:, t]) for t in range(T)])  # the per-time Hessian blocks

    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    z = ca.vertcat(x, u)
    xn = step(z[:nx], z[nx:])
    f2 = ca.horzcat(*[ca.hessian(xn[i], z)[0] for i in range(nx)])  # (nz, nz*nx)
    per_step = ca.Function("ilqr_step_derivatives", [z, p], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
    per_step2 = ca.Function("ilqr_step_hessians", [z, p], [f2])
    Xf, Uf = ca.SX.sym("X", nx, T + 1), ca.SX.sym("U", nu, T)
    Z = ca.vertcat(Xf[:, :T], Uf)
    fx, fu = per_step.map(T, [False, True], [False, False])(Z, p)
    hess2 = per_step2.map(T, [False, True], [False])(Z, p)
    J_f = ca.substitute([J, grad, blocks], [X], [Xf[:, 1:]])
    model_at = ca.Function("ilqr_model", [Xf, Uf, p, lam, w], [fx, fu, J_f[1], J_f[2], hess2])

    Xr, Ur, kk, KK = ca.SX.sym("Xr", nx, T + 1), ca.SX.sym("Ur", nu, T), ca.SX.sym("k", nu, T), \
        ca.SX.sym("K", nu, nx * T)
    alpha, lo, hi = ca.SX.sym("alpha"), ca.SX.sym("lo", nu), ca.SX.sym("hi", nu)
    xs, us, xt = [], [], sr.x0
    for t in range(T):
        ut = Ur[:, t] + alpha * kk[:, t] + ca.mtimes(KK[:, t * nx:(t + 1) * nx], xt - Xr[:, t])
        ut = ca.fmin(ca.fmax(ut, lo), hi)
        xt = step(xt, ut)
        us.append(ut)
        xs.append(xt)
    Xnew, Unew = ca.horzcat(sr.x0, *xs), ca.horzcat(*us)
    Jnew = cost(Xnew[:, 1:], ca.substitute(sr.expr, X, Xnew[:, 1:]))
    varying = ca.vertcat(ca.vec(Xr), ca.vec(Ur), ca.vec(kk), ca.vec(KK), alpha)
    flat_in = ca.vertcat(varying, lo, hi, p, ca.vec(lam), w)
    rollout = [ca.vec(Xnew), ca.vec(Unew), Jnew]
    at_new = model_at(Xnew, Unew, p, lam, w)  # SX: inlined

    def flat(name, outs):
        return ca.Function(name, [flat_in], [ca.densify(ca.vertcat(*[ca.vec(o) for o in outs]))])
    return _Built(sr, flat("ilqr_forward", rollout), flat("ilqr_fused", [*rollout, *at_new[:4]]),
                  flat("ilqr_fused_ddp", [*rollout, *at_new]),
                  ca.Function("ilqr_violation", [X], [bound_rows(X)]),
                  ca.Function("ilqr_reward", [X, p], [sr.expr], ["X", "p"], ["reward"]), bounded,
                  int(varying.numel()))


class _Flat:
    """One of :class:`_Built`'s flat Functions with its own input and output vectors, called
    through CasADi's buffer API (no argument conversion): write ``inp``, call, read ``out``.
    Each solver has its own (:func:`evaluators`)."""

    def __init__(self, f: ca.Function):
        self.inp, self.out = np.zeros(f.size1_in(0)), np.zeros(f.size1_out(0))
        self._buffer, self._eval = f.buffer()
        # the stubs give a size argument the binding does not take (it reads the buffer's own)
        self._buffer.set_arg(0, memoryview(self.inp))  # type: ignore[call-arg, arg-type]
        self._buffer.set_res(0, memoryview(self.out))  # type: ignore[call-arg, arg-type]

    def __call__(self) -> np.ndarray:
        self._eval()
        return self.out


class Evaluators(NamedTuple):
    """A solver's own buffers of one :class:`_Built`'s flat Functions."""

    built: _Built
    forward: _Flat
    fused: _Flat
    fused_ddp: _Flat


def evaluators(built: _Built) -> Evaluators:
    return Evaluators(built, _Flat(built.forward), _Flat(built.fused), _Flat(built.fused_ddp))


class RewardProblem:
    """One robot's reward as an :class:`IlqrProblem` (cost = -reward + the state bounds'
    augmented-Lagrangian term), with the numbers p and the multipliers lam (2 nb, T).
    ``derivatives(X, U)`` is the model at the rollout of U (X must be that rollout, as it is
    in :func:`~escortopt.solvers.ilqr.algorithm.ilqr`): the fused Function from U with no feedback and alpha = 0."""

    def __init__(self, ev: Evaluators, p: np.ndarray, lam: np.ndarray, w: float, lower: np.ndarray,
                 upper: np.ndarray, scale: np.ndarray):
        self.ev, self.b = ev, ev.built
        self.p, self.lam, self.w = p, lam, float(w)
        T = self.b.reward.key.horizon
        self.lower, self.upper = np.tile(lower, (T, 1)), np.tile(upper, (T, 1))
        self.scale = scale
        self.nx = self.b.reward.key.model.nx
        nu = len(lower)
        self.constants = np.concatenate([np.asarray(lower, float), np.asarray(upper, float), np.asarray(p, float),
                                         np.asarray(lam, float).ravel(order="F"), [self.w]])
        self.zero_u, self.zero_uu, self.zero_ux = np.zeros((T, nu)), np.zeros((T, nu, nu)), np.zeros((T, nu, self.nx))

    def _call(self, f: _Flat, X, U, k, K, alpha) -> np.ndarray:
        T, nu = U.shape
        nx, n = self.nx, self.b.n_varying
        inp = f.inp
        o = nx * (T + 1)
        if X.shape[1] == nx:
            inp[:o] = X.ravel()
        else:
            inp[:o] = 0.0
        inp[o:o + nu * T] = U.ravel()
        o += nu * T
        inp[o:o + nu * T] = k.ravel()
        o += nu * T
        if K.shape[2] == nx:
            inp[o:o + nu * nx * T] = K.transpose(0, 2, 1).ravel()
        else:
            inp[o:o + nu * nx * T] = 0.0
        inp[n - 1] = alpha
        inp[n:] = self.constants
        return f()

    def _rollout(self, out: np.ndarray, T: int, nu: int) -> tuple[np.ndarray, np.ndarray, float]:
        nx = self.nx
        o = nx * (T + 1)
        return out[:o].reshape(T + 1, nx).copy(), out[o:o + nu * T].reshape(T, nu).copy(), float(out[o + nu * T])

    def forward(self, X, U, k, K, alpha):
        T, nu = U.shape
        return self._rollout(self._call(self.ev.forward, X, U, k, K, alpha), T, nu)

    def forward_derivatives(self, X, U, k, K, alpha, second):
        T, nu = U.shape
        out = self._call(self.ev.fused_ddp if second else self.ev.fused, X, U, k, K, alpha)
        Xn, Un, Jn = self._rollout(out, T, nu)
        return Xn, Un, Jn, self._model(out[(self.nx + nu) * T + self.nx + 1:], T, nu, second)

    def derivatives(self, X, U, second):
        return self.forward_derivatives(X, U, np.zeros_like(U), np.zeros((*U.shape, 0)), 0.0, second)[3]

    def _model(self, out: np.ndarray, T: int, nu: int, second: bool) -> Derivatives:
        """The model from the fused output's part after the rollout (copies: the buffer is reused)."""
        nx, nz = self.nx, self.nx + nu
        o = 0

        def take(n):
            nonlocal o
            o += n
            return out[o - n:o]
        fx = take(nx * nx * T).reshape(T, nx, nx).transpose(0, 2, 1).copy()
        fu = take(nx * nu * T).reshape(T, nu, nx).transpose(0, 2, 1).copy()
        lx = np.zeros((T + 1, nx))
        lx[1:] = take(nx * T).reshape(T, nx)
        lxx = np.zeros((T + 1, nx, nx))
        lxx[1:] = take(nx * nx * T).reshape(T, nx, nx).transpose(0, 2, 1)
        f2 = take(nz * nz * nx * T).reshape(T, nx, nz, nz).transpose(0, 1, 3, 2).copy() if second else None
        return Derivatives(fx, fu, lx, lxx, self.zero_u, self.zero_uu, self.zero_ux, f2)

    def violation(self, X: np.ndarray) -> np.ndarray:
        """The state bounds' c (2 nb, T) at the node states X (T+1, nx)."""
        if not self.b.bounded:
            return np.zeros((0, X.shape[0] - 1))
        return np.asarray(self.b.violation(X[1:].T), float)
