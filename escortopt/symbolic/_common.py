"""The expression pieces more than one part of :mod:`escortopt.symbolic` builds on: the
unicycle's step and rollout, the bicycle the unclipped functions roll out, the closed-form
avoid and reach terms, the binary entropy and the escorts' range indicator.
"""

from __future__ import annotations

import casadi as ca

SX = ca.SX


def _sinc(a):
    return ca.if_else(ca.fabs(a) < 1e-4, 1 - a**2 / 6 + a**4 / 120, ca.sin(a) / a)


def _step_expr(state, u, v, dt):
    a = 0.5 * u * dt
    s = v * dt * _sinc(a)
    return ca.vertcat(state[0] + s * ca.cos(state[2] + a), state[1] + s * ca.sin(state[2] + a), state[2] + u * dt)


def _rollout_expr(x0, U, v, dt, u_max):
    cols, x = [x0], x0
    for t in range(U.shape[0]):
        x = _step_expr(x, ca.fmax(ca.fmin(U[t], u_max), -u_max), v, dt)
        cols.append(x)
    return ca.horzcat(*cols)


def _solvers_bicycle():
    from ..robots import Bicycle

    return Bicycle(0.8, 0.8, 0.46, -3.0, 2.0, 2.0, 2.0)  # sym_rollout reads only l_f, l_r, given as inputs


def _log_avoid_expr(X, mu, var, p_o, r_o):
    total = 0
    for i in range(mu.shape[1]):
        b = r_o**2 + var[i]
        amp = p_o * r_o**2 / b
        for t in range(X.shape[1]):
            total += ca.log1p(-amp * ca.exp(-ca.sumsqr(X[:, t] - mu[:, i]) / (2 * b)))
    return total


def _log_reach_expr(X, goal, r_d):
    return -ca.sumsqr(X - ca.repmat(goal, 1, X.shape[1])) / (2 * r_d**2)


def _entropy_expr(log_p):
    p = ca.exp(log_p)
    small = p < 0.5  # log(1-p): log1p(-p) for small p, log(-expm1(log p)) near 1
    q = ca.if_else(small, 1 - p, -ca.expm1(log_p))
    log_q = ca.if_else(small, ca.log1p(-p), ca.log(q))
    return -(ca.if_else(p > 0, p * log_p, 0) + ca.if_else(q > 0, q * log_q, 0))


def _indicator(d2, r_s, sharpness, indicator):
    if indicator == "hard":
        return ca.if_else(d2 < r_s**2, 1, 0)
    if indicator == "smooth":
        # logistic(x) written as (1 + tanh(x/2)) / 2: the same value, but its derivative
        # stays finite far from the range edge (1/(1+exp(-x)) gives inf/inf = NaN there)
        return 0.5 * (1 + ca.tanh(0.25 * sharpness * (r_s**2 - d2) / r_s))
    raise ValueError(f"indicator must be 'hard' or 'smooth', got {indicator!r}")
