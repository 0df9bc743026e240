"""The numpy reference of :mod:`escortopt.solvers.ilqr`'s compiled kernels (:mod:`escortopt.solvers.ilqr.kernels`):
the backward pass with its box QP per time step, and the adjoint gradient.  The tests
(``tests/test_ilqr.py``) check the compiled twins against these, and these against
Newton's step on small problems."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from escortopt.solvers.ilqr import Derivatives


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


class Backward(NamedTuple):
    k: np.ndarray  # (T, nu)
    K: np.ndarray  # (T, nu, nx)
    dV: tuple[float, float]  # the model's change sum k'Q_u, sum 1/2 k'Q_uu k


def backward_pass(d: Derivatives, X: np.ndarray, U: np.ndarray, lower: np.ndarray, upper: np.ndarray, mu: float,
                  k_warm: np.ndarray) -> Backward | None:
    """The Riccati recursion with the box QP per time step (:mod:`escortopt.solvers.ilqr.algorithm`'s docstring), with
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
    return Backward(k, K, (dV1, dV2))


def reduced_gradient(d: Derivatives) -> np.ndarray:
    """dJ/dU (T, nu), exact: the adjoint recursion lambda_t = l_x,t + f_x' lambda_{t+1}."""
    T, nu = d.lu.shape
    g = np.empty((T, nu))
    lam = d.lx[T]
    for t in range(T - 1, -1, -1):
        g[t] = d.lu[t] + d.fu[t].T @ lam
        lam = d.lx[t] + d.fx[t].T @ lam
    return g
