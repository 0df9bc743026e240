"""Control-limited iLQR / DDP for one robot (Tassa, Mansard and Todorov 2014, "Control-limited
differential dynamic programming"; crocoddyl's BoxDDP), built from :mod:`escortopt.symbolic`.

The core, :func:`ilqr`, minimises a cost ``J(X, U)`` of a trajectory ``X`` (T+1, nx) that
obeys ``x_{t+1} = f(x_t, u_t)`` from a fixed ``x_0``, over controls ``U`` (T, nu) in a box.  It
sees the problem only through an :class:`IlqrProblem` (a rollout with feedback, the
derivatives, optionally the dynamics' second derivatives), so it runs as well on a
linear-quadratic or toy problem (:class:`CallableProblem`, tests/test_ilqr.py) as on a
robot's reward (:class:`RewardProblem`).  One iteration:

1. the derivatives at the current trajectory: the step's Jacobians ``f_x``, ``f_u`` and a
   stage-wise quadratic model of the cost, ``l_x``, ``l_xx`` per node (and ``l_u``, ``l_uu``,
   ``l_ux`` per control);
2. the backward pass (Riccati recursion) with ``Q_uu + mu I``; at each time step the box QP
   ``min_du 1/2 du' Q_uu du + Q_u' du, lower - u_t <= du <= upper - u_t`` by projected Newton
   (Tassa 2014's boxQP), warm-started from the last iteration's ``k_t``; the feedback gain
   ``K_t`` is ``-Q_uu,ff^-1 Q_ux,f`` on the free controls and zero on the clamped ones;
   with ``ddp`` the dynamics' second-order terms ``lambda . f_xx`` (and ``f_uu``, ``f_ux``)
   are added, lambda the costate (exact gradient of the cost-to-go): unregularised and
   unclamped, the step propagated through the linearised dynamics is then exactly Newton's
   step on J(U) (Murray and Yakowitz 1984); without them it is the Gauss-Newton step;
3. the forward pass: ``u_t = clamp(u_t + alpha k_t + K_t (x_new_t - x_t))`` on the true
   dynamics, alpha from 1 down to ``alpha_min``; a step is accepted when the cost falls by
   at least ``armijo`` x the fall the model predicts;
4. Levenberg-Marquardt style regularisation (Tassa 2012): a failed backward pass (Q_uu not
   positive definite on the free set) or line search raises mu (its growth factor by
   ``mu_factor``), an accepted step lowers it (to 0 below ``mu_min``).

It stops, converged, when the projected gradient of the true cost in the controls (each
scaled by its ``scale``: the half-range; zero where a bound blocks descent) is below
``tol x (1 + |J|)``, or when the line search fails although the predicted fall is at
rounding level; at ``max_iter`` iterations, or mu above ``mu_max``, it stops unconverged.
The gradient is exact (an adjoint pass with the exact ``l_x``), whatever the Hessian model.

The robot's problem (:class:`RewardProblem`): the cost is ``-reward`` (the only place the
reward is negated) of the same reward as IPOPT's and SCP's (:mod:`solvers.symbolic_reward`,
same parameters, the escorts' smooth indicator), written as a function of the robot's own
node states ``X[1:]`` (:func:`~solvers.symbolic_reward.state_reward`).  None of the rewards is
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
:class:`~solvers.symbolic_reward.RewardKey`; kept in a bounded cache shared by every
solver): the step's Jacobians mapped over the horizon, the cost's gradient and diagonal
Hessian blocks, the rollout with feedback (and its cost) and, for ``ddp``, the Hessian of
``lambda' f`` per step.  The rollout and the model at its end are one Function of one
vector (the line search's first trial, which a warm re-solve nearly always accepts, costs
one call; a later trial calls the rollout alone), called through CasADi's buffer API
without converting arguments.  The backward pass, its box QP and the adjoint gradient run
compiled (:mod:`solvers.ilqr_kernels`, numba); the numpy functions here
(:func:`backward_pass`, :func:`box_qp`, :func:`reduced_gradient`) are their reference.

The solver (``@register("ilqr")``) follows :class:`~solvers.scp.SCPSolver`'s protocol:
``start`` warm-starts from the previous plan shifted by one step (the neutral plan when
there is none); each ``improve`` round runs from where the last one stopped with that
round's messages (a round whose parameters equal those of the last converged round is
skipped); it broadcasts its plan with the std ``max(solvers.ilqr.broadcast_std,
solvers.cem.min_std)`` x half-range.  Statistics: ``success``, ``status``, ``iterations``
(summed over the rounds), ``accepted`` steps, ``mu`` (the final regularisation),
``converged``, ``al_updates``, ``max_violation``, ``solve_time_s``, and as IPOPT's:
``improvement``, ``start_gradient``, ``hard_reward``.  Settings: ``[solvers.ilqr]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import casadi as ca
import numpy as np

from escortopt.params import Config, Ilqr
from escortopt.problem import PlanningContext

from . import ilqr_kernels as kernels
from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted
from .symbolic_reward import (
    BoundedCache,
    RewardKey,
    StateReward,
    reference_reward,
    reward_key,
    reward_values,
    state_reward,
)

# ------------------------------------------------------------------------------ the core


class Derivatives(NamedTuple):
    """The linear-quadratic model at a trajectory (the cost minimised).

    fx: (T, nx, nx), fu: (T, nx, nu) the step's Jacobians; lx: (T+1, nx), lxx: (T+1, nx, nx)
    the cost's gradient and Hessian blocks in each node state; lu: (T, nu), luu: (T, nu, nu),
    lux: (T, nu, nx) its control terms; f2: (T, nx, nx+nu, nx+nu) the step's Hessians, each
    component's in z = (x, u) (full DDP only; else None)."""

    fx: np.ndarray
    fu: np.ndarray
    lx: np.ndarray
    lxx: np.ndarray
    lu: np.ndarray
    luu: np.ndarray
    lux: np.ndarray
    f2: np.ndarray | None = None


class IlqrProblem(Protocol):
    """What :func:`ilqr` needs of a problem.  ``lower`` / ``upper`` (T, nu) bound the
    controls (+-inf: none); ``scale`` (nu,) the units of the convergence test."""

    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray

    def forward(self, X: np.ndarray, U: np.ndarray, k: np.ndarray, K: np.ndarray,
                alpha: float) -> tuple[np.ndarray, np.ndarray, float]:
        """The rollout from the fixed x0 with ``u_t = clamp(U[t] + alpha k[t] + K[t] (x_t -
        X[t]))``: new states (T+1, nx), controls (T, nu) and cost.  k (T, nu), K (T, nu, nx)."""
        ...

    def derivatives(self, X: np.ndarray, U: np.ndarray, second: bool) -> Derivatives:
        """The model at (X, U); with ``second`` the step's Hessians ``f2`` too (full DDP)."""
        ...

    def forward_derivatives(self, X: np.ndarray, U: np.ndarray, k: np.ndarray, K: np.ndarray, alpha: float,
                            second: bool) -> tuple[np.ndarray, np.ndarray, float, Derivatives]:
        """:meth:`forward` and the model at the new trajectory in one go (the line search's
        first trial, which a warm re-solve nearly always accepts, and the start)."""
        ...


@dataclass
class IlqrResult:
    """U (T, nu), X (T+1, nx), cost J; iterations and accepted steps; mu at the end;
    converged / status; gradient: the projected gradient's scaled inf-norm at the end,
    start_gradient: the cost gradient's inf-norm in U at the start (unscaled); the last
    feed-forward k (T, nu) (the next solve's box-QP warm start)."""

    U: np.ndarray
    X: np.ndarray
    cost: float
    iterations: int
    accepted: int
    mu: float
    converged: bool
    status: str
    gradient: float
    start_gradient: float
    k: np.ndarray


class BoxQP(NamedTuple):
    """x (n,) the minimiser; free (n,) bool, the controls not clamped; chol the Cholesky factor
    of H on the free set (None if none is free)."""

    x: np.ndarray
    free: np.ndarray
    chol: np.ndarray | None


def box_qp(H: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray | None = None,
           max_iter: int = 100, min_grad: float = 1e-13, armijo: float = 0.1, step_factor: float = 0.6,
           min_step: float = 1e-22) -> BoxQP | None:
    """min 1/2 x'Hx + g'x subject to lower <= x <= upper, by projected Newton (Tassa 2014,
    Algorithm 1): Newton steps on the free set (the controls not held at a bound by a
    gradient pointing outwards) with a projected Armijo line search.  None when H is not
    positive definite on a free set (the backward pass then raises its regularisation)."""
    n = len(g)
    if n == 1:  # one control (the unicycle): the clipped Newton step is the answer
        h = float(H[0, 0])
        if not h > 0:
            return None
        x1 = min(max(-float(g[0]) / h, float(lower[0])), float(upper[0]))
        grad1 = float(g[0]) + h * x1
        clamped1 = (x1 <= lower[0] and grad1 > 0) or (x1 >= upper[0] and grad1 < 0)
        return BoxQP(np.array([x1]), np.array([not clamped1]), np.array([[np.sqrt(h)]]))
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, float), lower, upper)
    value = float(x @ g + 0.5 * x @ H @ x)
    free = np.ones(n, bool)
    chol: np.ndarray | None = None
    old_free: np.ndarray | None = None
    for _ in range(max_iter):
        grad = g + H @ x
        clamped = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~clamped
        if not free.any():
            return BoxQP(x, free, None)
        if old_free is None or np.any(free != old_free):
            try:
                chol = np.linalg.cholesky(H[np.ix_(free, free)])
            except np.linalg.LinAlgError:
                return None
        old_free = free
        assert chol is not None
        if np.linalg.norm(grad[free]) < min_grad:
            break
        # the Newton step on the free set, the clamped controls held
        g_free = (g + H[:, clamped] @ x[clamped])[free]
        search = np.zeros(n)
        search[free] = -_cho_solve(chol, g_free) - x[free]
        slope = float(search @ grad)
        if slope >= 0:  # no descent left (rounding)
            break
        step = 1.0
        while True:
            trial = np.clip(x + step * search, lower, upper)
            v = float(trial @ g + 0.5 * trial @ H @ trial)
            if (v - value) / (step * slope) >= armijo:
                break
            step *= step_factor
            if step < min_step:
                return BoxQP(x, free, chol)
        if value - v <= 1e-15 * (1 + abs(value)):
            x, value = trial, v
            break
        x, value = trial, v
    return BoxQP(x, free, chol)


def _cho_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(L L')^-1 b for a lower-triangular L; b (n,) or (n, m)."""
    return np.linalg.solve(L.T, np.linalg.solve(L, b))


class _Backward(NamedTuple):
    k: np.ndarray  # (T, nu)
    K: np.ndarray  # (T, nu, nx)
    dV: tuple[float, float]  # the model's change sum k'Q_u, sum 1/2 k'Q_uu k


def backward_pass(d: Derivatives, X: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray, mu: float,
                  k_warm: np.ndarray) -> _Backward | None:
    """The Riccati recursion with the box QP per time step (see the module docstring), with
    DDP's second-order terms lambda . f_zz when ``d.f2`` is given (lambda the costate, the
    exact gradient of the cost-to-go: the step is then Newton's, Murray and Yakowitz 1984;
    classical DDP contracts with V_x, which differs at second order); None if Q_uu + mu I is
    not positive definite on a free set."""
    T, nu = U.shape
    nx = X.shape[1]
    k, K = np.zeros((T, nu)), np.zeros((T, nu, nx))
    Vx, Vxx = d.lx[T].copy(), d.lxx[T].copy()
    lam = d.lx[T]  # the costate: the exact gradient of the cost-to-go at the current policy
    dV1 = dV2 = 0.0
    eye = np.eye(nu)
    for t in range(T - 1, -1, -1):
        fx, fu = d.fx[t], d.fu[t]
        VF, VU = Vxx @ fx, Vxx @ fu
        Qx = d.lx[t] + fx.T @ Vx
        Qu = d.lu[t] + fu.T @ Vx
        Qxx = d.lxx[t] + fx.T @ VF
        Quu = d.luu[t] + fu.T @ VU
        Qux = d.lux[t] + fu.T @ VF
        if d.f2 is not None:
            h = (lam @ d.f2[t].reshape(nx, -1)).reshape(nx + nu, nx + nu)  # the Hessian of lambda . f in (x, u)
            Qxx, Quu, Qux = Qxx + h[:nx, :nx], Quu + h[nx:, nx:], Qux + h[nx:, :nx]
            lam = d.lx[t] + fx.T @ lam
        Quu = 0.5 * (Quu + Quu.T)
        qp = box_qp(Quu + mu * eye, Qu, lower[t] - U[t], upper[t] - U[t], k_warm[t])
        if qp is None or not np.isfinite(qp.x).all():
            return None
        kt, Kt = qp.x, np.zeros((nu, nx))
        if nu == 1:
            if qp.free[0]:
                Kt = -Qux / (Quu[0, 0] + mu)
        elif qp.chol is not None and qp.free.any():
            Kt[qp.free] = -_cho_solve(qp.chol, Qux[qp.free])
        k[t], K[t] = kt, Kt
        Quu_k = Quu @ kt
        dV1 += float(kt @ Qu)
        dV2 += 0.5 * float(kt @ Quu_k)
        KtT = Kt.T
        Vx = Qx + KtT @ (Quu_k + Qu) + Qux.T @ kt
        cross = KtT @ Qux
        Vxx = Qxx + KtT @ Quu @ Kt + cross + cross.T
        Vxx = 0.5 * (Vxx + Vxx.T)
    return _Backward(k, K, (dV1, dV2))


def reduced_gradient(d: Derivatives) -> np.ndarray:
    """dJ/dU (T, nu), exact: the adjoint recursion lambda_t = l_x,t + f_x' lambda_{t+1}."""
    T, nu = d.lu.shape
    g = np.empty((T, nu))
    lam = d.lx[T]
    for t in range(T - 1, -1, -1):
        g[t] = d.lu[t] + d.fu[t].T @ lam
        lam = d.lx[t] + d.fx[t].T @ lam
    return g


def projected(g: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The gradient with the components a bound blocks (descent -g leaving the box) zeroed."""
    blocked = ((U <= lower) & (g > 0)) | ((U >= upper) & (g < 0))
    return np.where(blocked, 0.0, g)


_EMPTY_F2: dict[tuple[int, int], np.ndarray] = {}


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def backward_pass_compiled(d: Derivatives, X: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                           mu: float, k_warm: np.ndarray) -> _Backward | None:
    """:func:`backward_pass` by its compiled twin (:func:`solvers.ilqr_kernels.backward`)."""
    T, nu = U.shape
    nx = d.fx.shape[1]
    f2 = d.f2
    if f2 is None:
        f2 = _EMPTY_F2.get((nx, nu))
        if f2 is None:
            f2 = _EMPTY_F2[(nx, nu)] = np.zeros((0, nx, nx + nu, nx + nu))
    k, K = np.empty((T, nu)), np.empty((T, nu, nx))
    ok, dV1, dV2 = kernels.backward(_c(d.fx), _c(d.fu), _c(d.lx), _c(d.lxx), _c(d.lu), _c(d.luu), _c(d.lux), _c(f2),
                                    _c(U), _c(lower), _c(upper), float(mu), _c(k_warm), k, K)
    return _Backward(k, K, (dV1, dV2)) if ok else None


def reduced_gradient_compiled(d: Derivatives) -> np.ndarray:
    """:func:`reduced_gradient` by its compiled twin."""
    g = np.empty(d.lu.shape)
    kernels.reduced_gradient(_c(d.fx), _c(d.fu), _c(d.lx), _c(d.lu), g)
    return g


def ilqr(problem: IlqrProblem, U0: np.ndarray, settings: Ilqr, max_iter: int | None = None,
         k_warm: np.ndarray | None = None, trace: list | None = None) -> IlqrResult:
    """Minimise the problem's cost from U0 (T, nu) (clipped into the box); see the module
    docstring.  settings: the [solvers.ilqr] numbers (tol, mu_*, line search, ddp);
    max_iter: the iteration budget (default settings.max_iter); trace: if given, one tuple
    per iteration is appended (cost, projected gradient, mu, accepted alpha or 0)."""
    lower, upper, scale = problem.lower, problem.upper, np.asarray(problem.scale, float)
    U = np.clip(np.asarray(U0, float), lower, upper)
    T, nu = U.shape
    second = bool(settings.ddp)
    X, _, J, d = problem.forward_derivatives(np.zeros((T + 1, 0)), U, np.zeros((T, nu)), np.zeros((T, nu, 0)), 0.0,
                                             second)
    k = np.zeros((T, nu)) if k_warm is None else np.asarray(k_warm, float).copy()
    mu, dmu = float(settings.mu_init), 1.0
    factor, alphas = float(settings.mu_factor), settings.alphas()
    budget = settings.max_iter if max_iter is None else max_iter
    iterations = accepted = 0
    status, converged, gnorm, start_gradient = "max_iter", False, np.inf, np.nan
    if not np.isfinite(J):
        return IlqrResult(U, X, J, 0, 0, mu, False, "non-finite cost at the start", np.inf, np.inf, k)

    def raise_mu() -> bool:
        nonlocal mu, dmu
        dmu = max(factor, dmu * factor)
        mu = max(settings.mu_min, mu * dmu)
        return mu <= settings.mu_max

    while True:
        g = reduced_gradient_compiled(d)
        if not np.all(np.isfinite(g)):
            status = "non-finite gradient"
            break
        if iterations == 0:
            start_gradient = float(np.abs(g).max(initial=0.0))
        gnorm = float(np.abs(projected(g, U, lower, upper) * scale).max(initial=0.0))
        if gnorm <= settings.tol * (1 + abs(J)):
            status, converged = "converged: projected gradient", True
            break
        if iterations >= budget:
            break
        iterations += 1
        bp = None
        while bp is None:
            bp = backward_pass_compiled(d, X, U, lower, upper, mu, k)
            if bp is None and not raise_mu():
                break
        if bp is None:
            status = "regularisation above mu_max (backward pass)"
            break
        k = bp.k
        step, d_new = None, None
        for i, alpha in enumerate(alphas):
            expected = -(alpha * bp.dV[0] + alpha * alpha * bp.dV[1])  # the model's predicted fall, >= 0
            if i == 0:  # the first trial with the model at its end (a warm re-solve takes it)
                Xn, Un, Jn, d_new = problem.forward_derivatives(X, U, bp.k, bp.K, alpha, second)
            else:
                Xn, Un, Jn = problem.forward(X, U, bp.k, bp.K, alpha)
            if np.isfinite(Jn) and J - Jn > 0 and J - Jn >= settings.armijo * expected:
                step = (Xn, Un, Jn)
                break
            d_new = None
        if trace is not None:
            trace.append((J, gnorm, mu, alpha if step is not None else 0.0))
        if step is None:
            if -(bp.dV[0] + bp.dV[1]) <= 1e-13 * (1 + abs(J)):
                status, converged = "converged: predicted fall at rounding level", True
                break
            if not raise_mu():
                status = "regularisation above mu_max (line search)"
                break
            continue
        X, U, J = step
        accepted += 1
        dmu = min(1 / factor, dmu / factor)
        mu = mu * dmu if mu * dmu > settings.mu_min else 0.0
        d = d_new if d_new is not None else problem.derivatives(X, U, second)
    return IlqrResult(U, X, J, iterations, accepted, mu, converged, status, gnorm, start_gradient, k)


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
    in :func:`ilqr`): the fused Function from U with no feedback and alpha = 0."""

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

# ------------------------------------------------------------------------------ the solver


@register("ilqr")
class IlqrSolver(RobotSolver):
    """One robot's control-limited iLQR MPC; see the module docstring."""

    def __init__(self, config: Config, rng: np.random.Generator):
        super().__init__(config, rng)
        self.settings = config.solvers.ilqr
        self.T = config.planner.horizon
        self.sharpness = float(self.settings.sharpness)
        self.broadcast_std = max(float(self.settings.broadcast_std), config.solvers.cem.min_std)
        self.multipliers: np.ndarray | None = None  # of the state bounds at the last solution (2 nb, T)
        self.guess: np.ndarray | None = None
        self.evaluators: Evaluators | None = None  # this solver's buffers of the Functions it uses

    def set_initial_guess(self, U: np.ndarray) -> None:
        """Start the next ``improve`` from U (T, nu) instead of the shifted previous plan."""
        self.guess = np.asarray(U, dtype=float)

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.model = model = ctx.team.models[robot]
        self.key = reward_key(ctx, robot)
        self.built = built_functions(self.key)
        if self.evaluators is None or self.evaluators.built is not self.built:
            self.evaluators = evaluators(self.built)
        self.U = model.clip(shifted(previous, self.T, model))
        self.U_start = self.U.copy()
        nb = len(self.built.bounded)
        lam = self.multipliers if previous is not None and self.multipliers is not None else None
        self.lam = np.zeros((2 * nb, self.T)) if lam is None else np.concatenate([lam[:, 1:], lam[:, -1:]], axis=1)
        self.k_warm: np.ndarray | None = None
        self.others: dict | None = None
        self.p: np.ndarray | None = None
        self.converged_p: np.ndarray | None = None
        self.iterations = self.accepted = self.al_updates = 0
        self.solve_time, self.mu, self.violation = 0.0, float(self.settings.mu_init), 0.0
        self.start_gradient: float | None = None
        self.status, self.success = "not solved", False

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        if self.guess is not None:
            self.U = self.model.clip(self.guess).reshape(self.T, self.model.nu)
            self.U_start = self.U.copy()
            self.guess, self.converged_p, self.k_warm = None, None, None
        self.others = others
        self.p = p = self.built.reward.pack(reward_values(self.ctx, self.robot, others, self.sharpness))
        if not (self.converged_p is not None and np.array_equal(p, self.converged_p)):
            t0 = time.perf_counter()
            try:
                self._solve(p)
            except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:  # a CasADi evaluation error
                self.status, self.success = f"failed: {exc}", False
            self.solve_time += time.perf_counter() - t0
            self.converged_p = p.copy() if self.success else None
        std = np.repeat((self.broadcast_std * self.model.half_range)[None], self.T, axis=0)
        return self.U.copy(), std

    def _solve(self, p: np.ndarray) -> None:
        st, m = self.settings, self.model
        budget = st.max_iter
        U, k = self.U, self.k_warm
        while True:
            assert self.evaluators is not None
            problem = RewardProblem(self.evaluators, p, self.lam, st.state_penalty, m.lower, m.upper, m.half_range)
            result = ilqr(problem, U, st, max_iter=budget, k_warm=k)
            if self.start_gradient is None:
                self.start_gradient = result.start_gradient
            self.iterations += result.iterations
            self.accepted += result.accepted
            budget -= result.iterations
            self.mu, self.status, self.success = result.mu, result.status, result.converged
            if np.all(np.isfinite(result.U)):
                U, k = result.U, result.k
                self.U, self.k_warm = m.clip(U), k
            c = problem.violation(result.X)
            self.violation = float(np.max(c, initial=0.0))
            if not result.converged or self.violation <= st.constraint_tol:
                break
            if budget <= 0:
                self.status, self.success = "max_iter (state bounds violated)", False
                break
            self.lam = np.maximum(0.0, self.lam + st.state_penalty * c)
            self.multipliers = self.lam
            self.al_updates += 1
        self.multipliers = self.lam

    def finish(self) -> RobotPlan:
        if self.p is None or self.others is None:
            raise RuntimeError("finish() before any improve() round")
        reward = self._reward(self.U)
        start_reward = self._reward(self.U_start)
        hard = reference_reward(self.ctx, self.robot, self.others, self.U)
        stats = PlanStats(self.success, self.status, self.iterations, {
            "accepted": self.accepted, "mu": self.mu, "converged": self.success, "al_updates": self.al_updates,
            "max_violation": self.violation, "solve_time_s": self.solve_time,
            "improvement": reward - start_reward,
            "start_gradient": float(self.start_gradient) if self.start_gradient is not None else float("nan"),
            "hard_reward": hard})
        return RobotPlan(controls=self.U.copy(), first=self.U[0].copy(), reward=reward, stats=stats)

    def _reward(self, U: np.ndarray) -> float:
        """The smooth reward (the one iLQR maximises, without the bounds' term) of U (T, nu)."""
        assert self.p is not None and self.evaluators is not None
        X, _, _ = RewardProblem(self.evaluators, self.p, np.zeros_like(self.lam), 1.0, self.model.lower,
                                self.model.upper, self.model.half_range).forward(
            np.zeros((self.T + 1, 0)), U, np.zeros_like(U), np.zeros((self.T, self.model.nu, 0)), 0.0)
        return float(self.built.reward_of(X[1:].T, self.p))

