"""The iLQR / DDP iteration, :func:`ilqr`: it minimises a cost ``J(X, U)`` of a trajectory ``X``
(T+1, nx) that obeys ``x_{t+1} = f(x_t, u_t)`` from a fixed ``x_0``, over controls ``U`` (T, nu)
in a box.  It sees the problem only through an :class:`IlqrProblem` (a rollout with feedback,
the derivatives, optionally the dynamics' second derivatives), so it runs as well on a
linear-quadratic or toy problem (:class:`~escortopt.solvers.ilqr.problem.CallableProblem`,
tests/test_ilqr.py) as on a robot's reward (:class:`~escortopt.solvers.ilqr.problem.RewardProblem`).
One iteration:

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

The backward pass, its box QP and the adjoint gradient run compiled
(:mod:`escortopt.solvers.ilqr.kernels`, numba); their numpy reference, which the tests check them
against, is :mod:`tests.oracles.ilqr`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from escortopt.solvers.ilqr.settings import Ilqr

from . import kernels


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


class _Backward(NamedTuple):
    k: np.ndarray  # (T, nu)
    K: np.ndarray  # (T, nu, nx)
    dV: tuple[float, float]  # the model's change sum k'Q_u, sum 1/2 k'Q_uu k


def projected(g: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The gradient with the components a bound blocks (descent -g leaving the box) zeroed."""
    blocked = ((U <= lower) & (g > 0)) | ((U >= upper) & (g < 0))
    return np.where(blocked, 0.0, g)


_EMPTY_F2: dict[tuple[int, int], np.ndarray] = {}


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def backward_pass_compiled(d: Derivatives, X: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                           mu: float, k_warm: np.ndarray) -> _Backward | None:
    """The backward pass (see the module docstring) by :func:`escortopt.solvers.ilqr.kernels.backward`;
    None if Q_uu + mu I is not positive definite on a free set."""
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
    """dJ/dU (T, nu), exact: the adjoint recursion lambda_t = l_x,t + f_x' lambda_{t+1}
    (:func:`escortopt.solvers.ilqr.kernels.reduced_gradient`)."""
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
