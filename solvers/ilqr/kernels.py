"""Compiled (numba) backward pass, box QP and adjoint gradient of :mod:`escortopt.solvers.ilqr.algorithm`; the
numpy functions of :mod:`tests.oracles.ilqr` (``backward_pass``, ``box_qp``,
``reduced_gradient``) are their reference (tests/test_ilqr.py checks the two agree to
rounding).  The same algorithm, step by step, with explicit loops over the (small) state
and control dimensions: no allocation per time step and no Python in the recursion.
Self-contained (numba's cache checks a function against its own file only; the cache is
made under the module's name, ``escortopt.solvers.ilqr.kernels``).

Array layouts (all float64, C-contiguous): fx (T, nx, nx), fu (T, nx, nu), lx (T+1, nx),
lxx (T+1, nx, nx), lu (T, nu), luu (T, nu, nu), lux (T, nu, nx), f2 (T, nx, nz, nz) with
nz = nx + nu (full DDP) or (0, nx, nz, nz) (none); U, lower, upper, k_warm (T, nu).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _chol_free(H, free, L, idx):
    """The Cholesky factor of H[free, free] into L[:m, :m] and the free indices into idx[:m];
    m, or -1 if H is not positive definite there."""
    n = H.shape[0]
    m = 0
    for i in range(n):
        if free[i]:
            idx[m] = i
            m += 1
    for j in range(m):
        s = H[idx[j], idx[j]]
        for q in range(j):
            s -= L[j, q] * L[j, q]
        if not s > 0.0:
            return -1
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            s = H[idx[i], idx[j]]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            L[i, j] = s / d
    return m


@njit(cache=True)
def _chol_solve(L, m, b, out):
    """out[:m] = (L L')^-1 b[:m], L lower-triangular (m, m)."""
    for i in range(m):
        s = b[i]
        for q in range(i):
            s -= L[i, q] * out[q]
        out[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = out[i]
        for q in range(i + 1, m):
            s -= L[q, i] * out[q]
        out[i] = s / L[i, i]


@njit(cache=True)
def _quad_value(H, g, x):
    """x'g + 1/2 x'Hx."""
    n = g.shape[0]
    v = 0.0
    for i in range(n):
        hx = 0.0
        for j in range(n):
            hx += H[i, j] * x[j]
        v += x[i] * g[i] + 0.5 * x[i] * hx
    return v


@njit(cache=True)
def box_qp(H, g, lower, upper, x0, x, free, L, idx):
    """min 1/2 x'Hx + g'x on lower <= x <= upper by projected Newton (as
    ``tests.oracles.ilqr.box_qp``, its defaults: 100 iterations, min_grad 1e-13, Armijo 0.1,
    step factor 0.6, min_step 1e-22), from x0.  Writes x, free and (the free set's Cholesky
    factor) L[:m, :m], the free indices idx[:m]; returns m (the free count, its factor valid),
    0 when every control is clamped (no factor), -1 when H is not positive definite on a
    free set."""
    n = g.shape[0]
    if n == 1:  # one control: the clipped Newton step
        h = H[0, 0]
        if not h > 0.0:
            return -1
        x1 = min(max(-g[0] / h, lower[0]), upper[0])
        grad1 = g[0] + h * x1
        clamped1 = (x1 <= lower[0] and grad1 > 0.0) or (x1 >= upper[0] and grad1 < 0.0)
        x[0] = x1
        free[0] = not clamped1
        L[0, 0] = np.sqrt(h)
        idx[0] = 0
        return 1
    for i in range(n):
        x[i] = min(max(x0[i], lower[i]), upper[i])
    value = _quad_value(H, g, x)
    grad = np.empty(n)
    search = np.empty(n)
    trial = np.empty(n)
    rhs = np.empty(n)
    sol = np.empty(n)
    old_free = np.empty(n, np.bool_)
    have_old = False
    m = 0
    for _ in range(100):
        for i in range(n):
            s = g[i]
            for j in range(n):
                s += H[i, j] * x[j]
            grad[i] = s
        nfree = 0
        for i in range(n):
            clamped = (x[i] <= lower[i] and grad[i] > 0.0) or (x[i] >= upper[i] and grad[i] < 0.0)
            free[i] = not clamped
            if free[i]:
                nfree += 1
        if nfree == 0:
            return 0
        changed = not have_old
        if have_old:
            for i in range(n):
                if free[i] != old_free[i]:
                    changed = True
        if changed:
            m = _chol_free(H, free, L, idx)
            if m < 0:
                return -1
        for i in range(n):
            old_free[i] = free[i]
        have_old = True
        gn = 0.0
        for i in range(n):
            if free[i]:
                gn += grad[i] * grad[i]
        if np.sqrt(gn) < 1e-13:
            break
        # the Newton step on the free set, the clamped controls held
        for c in range(m):
            i = idx[c]
            s = g[i]
            for j in range(n):
                if not free[j]:
                    s += H[i, j] * x[j]
            rhs[c] = s
        _chol_solve(L, m, rhs, sol)
        for i in range(n):
            search[i] = 0.0
        for c in range(m):
            search[idx[c]] = -sol[c] - x[idx[c]]
        slope = 0.0
        for i in range(n):
            slope += search[i] * grad[i]
        if slope >= 0.0:  # no descent left (rounding)
            break
        step = 1.0
        v = value
        while True:
            for i in range(n):
                trial[i] = min(max(x[i] + step * search[i], lower[i]), upper[i])
            v = _quad_value(H, g, trial)
            if (v - value) / (step * slope) >= 0.1:
                break
            step *= 0.6
            if step < 1e-22:
                return m
        done = value - v <= 1e-15 * (1.0 + abs(value))
        for i in range(n):
            x[i] = trial[i]
        value = v
        if done:
            break
    return m


@njit(cache=True)
def _add_at_v(c, A, v, out):
    """out = c + A' v, each entry summed in the order of A's rows (c, out (m,); A (n, m); v (n,))."""
    for i in range(out.shape[0]):
        s = c[i]
        for q in range(A.shape[0]):
            s += A[q, i] * v[q]
        out[i] = s


@njit(cache=True)
def _add_at_m(C, A, M, out):
    """out = C + A' M, each entry summed in the order of A's rows (C, out (m, p); A (n, m); M (n, p))."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            s = C[i, j]
            for q in range(A.shape[0]):
                s += A[q, i] * M[q, j]
            out[i, j] = s


@njit(cache=True)
def backward(fx, fu, lx, lxx, lu, luu, lux, f2, U, lower, upper, mu, k_warm, k, K):
    """The Riccati recursion with the box QP per step (``tests.oracles.ilqr.backward_pass``),
    writing k (T, nu) and K (T, nu, nx); returns (ok, dV1, dV2): ok False when Q_uu + mu I
    is not positive definite on a free set or the step is not finite."""
    T, nu = U.shape
    nx = fx.shape[1]
    ddp = f2.shape[0] > 0
    Vx = lx[T].copy()
    Vxx = lxx[T].copy()
    lam = lx[T].copy()
    lam_new = np.empty(nx)
    VF = np.empty((nx, nx))
    VU = np.empty((nx, nu))
    Qx = np.empty(nx)
    Qu = np.empty(nu)
    Qxx = np.empty((nx, nx))
    Quu = np.empty((nu, nu))
    Qux = np.empty((nu, nx))
    H = np.empty((nu, nu))
    lo = np.empty(nu)
    hi = np.empty(nu)
    x = np.empty(nu)
    free = np.empty(nu, np.bool_)
    L = np.zeros((nu, nu))
    idx = np.empty(nu, np.int64)
    col = np.empty(nu)
    sol = np.empty(nu)
    Quu_k = np.empty(nu)
    w = np.empty(nu)
    KQ = np.empty((nx, nu))
    cross = np.empty((nx, nx))
    dV1 = 0.0
    dV2 = 0.0
    for t in range(T - 1, -1, -1):
        A, B = fx[t], fu[t]
        for i in range(nx):
            for j in range(nx):
                s = 0.0
                for q in range(nx):
                    s += Vxx[i, q] * A[q, j]
                VF[i, j] = s
            for j in range(nu):
                s = 0.0
                for q in range(nx):
                    s += Vxx[i, q] * B[q, j]
                VU[i, j] = s
        _add_at_v(lx[t], A, Vx, Qx)
        _add_at_m(lxx[t], A, VF, Qxx)
        _add_at_v(lu[t], B, Vx, Qu)
        _add_at_m(luu[t], B, VU, Quu)
        _add_at_m(lux[t], B, VF, Qux)
        if ddp:  # the Hessian of lambda . f in (x, u), then the costate one step back
            for a in range(nx + nu):
                for b in range(nx + nu):
                    s = 0.0
                    for i in range(nx):
                        s += lam[i] * f2[t, i, a, b]
                    if a < nx and b < nx:
                        Qxx[a, b] += s
                    elif a >= nx and b >= nx:
                        Quu[a - nx, b - nx] += s
                    elif a >= nx:
                        Qux[a - nx, b] += s
            _add_at_v(lx[t], A, lam, lam_new)
            for i in range(nx):
                lam[i] = lam_new[i]
        for i in range(nu):
            for j in range(i + 1, nu):
                s = 0.5 * (Quu[i, j] + Quu[j, i])
                Quu[i, j] = s
                Quu[j, i] = s
        for i in range(nu):
            for j in range(nu):
                H[i, j] = Quu[i, j] + (mu if i == j else 0.0)
            lo[i] = lower[t, i] - U[t, i]
            hi[i] = upper[t, i] - U[t, i]
        m = box_qp(H, Qu, lo, hi, k_warm[t], x, free, L, idx)
        if m < 0:
            return False, 0.0, 0.0
        for i in range(nu):
            if not np.isfinite(x[i]):
                return False, 0.0, 0.0
            k[t, i] = x[i]
            for j in range(nx):
                K[t, i, j] = 0.0
        if nu == 1:
            if free[0]:
                for j in range(nx):
                    K[t, 0, j] = -Qux[0, j] / (Quu[0, 0] + mu)
        elif m > 0:
            for j in range(nx):
                for c in range(m):
                    col[c] = Qux[idx[c], j]
                _chol_solve(L, m, col, sol)
                for c in range(m):
                    K[t, idx[c], j] = -sol[c]
        Kt = K[t]
        for i in range(nu):
            s = 0.0
            for j in range(nu):
                s += Quu[i, j] * x[j]
            Quu_k[i] = s
        s1 = 0.0
        s2 = 0.0
        for i in range(nu):
            s1 += x[i] * Qu[i]
            s2 += x[i] * Quu_k[i]
        dV1 += s1
        dV2 += 0.5 * s2
        for i in range(nu):
            w[i] = Quu_k[i] + Qu[i]
        for i in range(nx):
            s = Qx[i]
            for q in range(nu):
                s += Kt[q, i] * w[q] + Qux[q, i] * x[q]
            Vx[i] = s
        for i in range(nx):  # K' Quu (nx, nu) and K' Qux (nx, nx)
            for j in range(nu):
                s = 0.0
                for q in range(nu):
                    s += Kt[q, i] * Quu[q, j]
                KQ[i, j] = s
            for j in range(nx):
                s = 0.0
                for q in range(nu):
                    s += Kt[q, i] * Qux[q, j]
                cross[i, j] = s
        for i in range(nx):
            for j in range(nx):
                s = 0.0
                for q in range(nu):
                    s += KQ[i, q] * Kt[q, j]
                Vxx[i, j] = Qxx[i, j] + s + cross[i, j] + cross[j, i]
        for i in range(nx):
            for j in range(i + 1, nx):
                s = 0.5 * (Vxx[i, j] + Vxx[j, i])
                Vxx[i, j] = s
                Vxx[j, i] = s
    return True, dV1, dV2


@njit(cache=True)
def reduced_gradient(fx, fu, lx, lu, g):
    """dJ/dU into g (T, nu) by the adjoint recursion lambda_t = l_x,t + f_x' lambda_{t+1}
    (``tests.oracles.ilqr.reduced_gradient``)."""
    T, nu = lu.shape
    nx = fx.shape[1]
    lam = lx[T].copy()
    new = np.empty(nx)
    for t in range(T - 1, -1, -1):
        for i in range(nu):
            s = lu[t, i]
            for q in range(nx):
                s += fu[t, q, i] * lam[q]
            g[t, i] = s
        for i in range(nx):
            s = lx[t, i]
            for q in range(nx):
                s += fx[t, q, i] * lam[q]
            new[i] = s
        for i in range(nx):
            lam[i] = new[i]
