"""The PA's terms: the avoid probability (closed form, Gauss-Hermite, full covariance), the
reach term and the PA rewards R_A = log P_avoid + log P_reach of a unicycle or bicycle PA.

``covariance`` holds the three distinct entries of each object's 2x2 covariance S_i as a
column ``(s_xx, s_xy, s_yy)`` (so (3, N)); the ``_full`` functions are the closed-form
avoid term of :func:`escortopt.detection.log_avoid_closed_full` and equal the isotropic
ones for ``(var, 0, var)``.  The expression builders :func:`pa_reward_expr` and
:func:`pa_reward_full_expr` compose with any robot model's rollout.  The numpy twins are in
:mod:`escortopt.satisfaction` and :mod:`escortopt.rewards`.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from ..satisfaction import gauss_hermite_2d
from ._common import SX, _log_avoid_expr, _log_reach_expr, _rollout_expr, _solvers_bicycle
from .dynamics import BICYCLE_PARAMS, bicycle_rollout


def _expected_avoid_expr(x, mu, var, p_o, r_o):
    b = r_o**2 + var
    d2 = ca.sumsqr(x - mu)
    return 1 - p_o * r_o**2 / b * ca.exp(-d2 / (2 * b))


def _make_expected_avoid() -> ca.Function:
    x, mu, var = SX.sym("position", 2), SX.sym("object_mean", 2), SX.sym("object_variance")
    p_o, r_o = SX.sym("P_O"), SX.sym("r_O")
    return ca.Function("expected_avoid", [x, mu, var, p_o, r_o], [_expected_avoid_expr(x, mu, var, p_o, r_o)],
                       ["position", "object_mean", "object_variance", "P_O", "r_O"], ["p_avoid"])


expected_avoid = _make_expected_avoid()


def _log_avoid_exact_expr(X, mu, var, p_o, r_o, points):
    Z, logw = gauss_hermite_2d(points)
    total = 0
    for i in range(mu.shape[1]):
        s = ca.sqrt(var[i])
        vals = []
        for j in range(len(logw)):
            o = mu[:, i] + s * ca.DM(Z[j])
            lf = 0
            for t in range(X.shape[1]):
                lf += ca.log1p(-p_o * ca.exp(-ca.sumsqr(X[:, t] - o) / (2 * r_o**2)))
            vals.append(lf + float(logw[j]))
        v = ca.vertcat(*vals)
        m = ca.mmax(v)
        total += m + ca.log(ca.sum1(ca.exp(v - m)))
    return total


@cache
def log_avoid(T: int, N: int) -> ca.Function:
    """Closed-form log P_avoid(X | belief) (product of per-step expectations)."""
    X, mu, var, p_o, r_o = SX.sym("X", 2, T), SX.sym("mean", 2, N), SX.sym("variance", N), SX.sym("P_O"), SX.sym("r_O")
    return ca.Function("log_avoid", [X, mu, var, p_o, r_o], [_log_avoid_expr(X, mu, var, p_o, r_o)],
                       ["X", "mean", "variance", "P_O", "r_O"], ["log_p_avoid"])


@cache
def log_avoid_exact(T: int, N: int, points: int = 6) -> ca.Function:
    """log E_O[prod_tau prod_i P_avoid] with each object's product over time integrated
    jointly by ``points`` x ``points`` Gauss-Hermite quadrature (exact in the limit)."""
    X, mu, var, p_o, r_o = SX.sym("X", 2, T), SX.sym("mean", 2, N), SX.sym("variance", N), SX.sym("P_O"), SX.sym("r_O")
    return ca.Function("log_avoid_exact", [X, mu, var, p_o, r_o],
                       [_log_avoid_exact_expr(X, mu, var, p_o, r_o, points)],
                       ["X", "mean", "variance", "P_O", "r_O"], ["log_p_avoid"])


def _log_avoid_full_expr(X, mu, cov, p_o, r_o):
    """Closed-form log avoid with full covariances, cov (3, N) = (s_xx, s_xy, s_yy) per
    object: sum over t, i of log(1 - P_O r_O^2/sqrt(det B) exp(-e' B^-1 e / 2)), B = r_O^2 I + S_i."""
    total = 0
    r2 = r_o**2
    for i in range(mu.shape[1]):
        bxx, bxy, byy = cov[0, i] + r2, cov[1, i], cov[2, i] + r2
        det = bxx * byy - bxy**2
        amp = p_o * r2 / ca.sqrt(det)
        for t in range(X.shape[1]):
            dx, dy = X[0, t] - mu[0, i], X[1, t] - mu[1, i]
            quad = (byy * dx**2 - 2 * bxy * dx * dy + bxx * dy**2) / det
            total += ca.log1p(-amp * ca.exp(-quad / 2))
    return total


@cache
def log_avoid_full(T: int, N: int) -> ca.Function:
    """Closed-form log P_avoid(X | belief) with full covariances: ``covariance`` (3, N) is
    (s_xx, s_xy, s_yy) per object (the twin of :func:`escortopt.detection.log_avoid_closed_full`)."""
    X, mu, cov = SX.sym("X", 2, T), SX.sym("mean", 2, N), SX.sym("covariance", 3, N)
    p_o, r_o = SX.sym("P_O"), SX.sym("r_O")
    return ca.Function("log_avoid_full", [X, mu, cov, p_o, r_o], [_log_avoid_full_expr(X, mu, cov, p_o, r_o)],
                       ["X", "mean", "covariance", "P_O", "r_O"], ["log_p_avoid"])


@cache
def log_reach(T: int) -> ca.Function:
    """log P_reach(X) = -sum_tau |x_tau - goal|^2 / (2 r_D^2) (unnormalised)."""
    X, goal, r_d = SX.sym("X", 2, T), SX.sym("goal", 2), SX.sym("r_D")
    return ca.Function("log_reach", [X, goal, r_d], [_log_reach_expr(X, goal, r_d)],
                       ["X", "goal", "r_D"], ["log_p_reach"])


@cache
def pa_reward(T: int, N: int, estimator: str = "closed", points: int = 6) -> ca.Function:
    """R_A = log P_avoid + log P_reach of the PA's rollout from x0 under U (T)."""
    x0, U, mu, var = SX.sym("x0", 3), SX.sym("U", T), SX.sym("mean", 2, N), SX.sym("variance", N)
    goal = SX.sym("goal", 2)
    v, dt, u_max, p_o, r_o, r_d = (SX.sym(n) for n in ("speed", "dt", "u_max", "P_O", "r_O", "r_D"))
    X = _rollout_expr(x0, U, v, dt, u_max)[:2, 1:]
    la = _log_avoid_expr(X, mu, var, p_o, r_o) if estimator == "closed" else \
        _log_avoid_exact_expr(X, mu, var, p_o, r_o, points)
    return ca.Function("pa_reward", [x0, U, mu, var, goal, v, dt, u_max, p_o, r_o, r_d],
                       [la + _log_reach_expr(X, goal, r_d)],
                       ["x0", "U", "mean", "variance", "goal", "speed", "dt", "u_max", "P_O", "r_O", "r_D"],
                       ["reward"])


@cache
def pa_reward_full(T: int, N: int) -> ca.Function:
    """:func:`pa_reward` (closed form) with full covariances: ``covariance`` (3, N) is
    (s_xx, s_xy, s_yy) per object, in place of ``variance``."""
    x0, U, mu, cov = SX.sym("x0", 3), SX.sym("U", T), SX.sym("mean", 2, N), SX.sym("covariance", 3, N)
    goal = SX.sym("goal", 2)
    v, dt, u_max, p_o, r_o, r_d = (SX.sym(n) for n in ("speed", "dt", "u_max", "P_O", "r_O", "r_D"))
    X = _rollout_expr(x0, U, v, dt, u_max)[:2, 1:]
    return ca.Function("pa_reward_full", [x0, U, mu, cov, goal, v, dt, u_max, p_o, r_o, r_d],
                       [pa_reward_full_expr(X, mu, cov, goal, p_o, r_o, r_d)],
                       ["x0", "U", "mean", "covariance", "goal", "speed", "dt", "u_max", "P_O", "r_O", "r_D"],
                       ["reward"])


def pa_reward_expr(X, mean, variance, goal, P_O, r_O, r_D, estimator="closed", points=6):
    """R_A of PA positions X (2, T): log P_avoid (``estimator``) + log P_reach.  Composes
    with any robot model's rollout; :func:`pa_reward` is it composed with the unicycle's."""
    la = _log_avoid_expr(X, mean, variance, P_O, r_O) if estimator == "closed" else \
        _log_avoid_exact_expr(X, mean, variance, P_O, r_O, points)
    return la + _log_reach_expr(X, goal, r_D)


def pa_reward_full_expr(X, mean, covariance, goal, P_O, r_O, r_D):
    """R_A of PA positions X (2, T) with full covariances (closed form): log P_avoid +
    log P_reach, ``covariance`` (3, N) = (s_xx, s_xy, s_yy) per object.  Composes with any
    robot model's rollout, as :func:`pa_reward_expr`."""
    return _log_avoid_full_expr(X, mean, covariance, P_O, r_O) + _log_reach_expr(X, goal, r_D)


@cache
def bicycle_pa_reward(T: int, N: int, estimator: str = "closed", points: int = 6) -> ca.Function:
    """R_A of a bicycle PA: :func:`pa_reward` with the rollout of :func:`bicycle_rollout`."""
    x0, U, mu, var, goal = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("mean", 2, N), SX.sym("variance", N), \
        SX.sym("goal", 2)
    dt, p_o, r_o, r_d = (SX.sym(n) for n in ("dt", "P_O", "r_O", "r_D"))
    p = [SX.sym(n) for n in BICYCLE_PARAMS]
    X = bicycle_rollout(T)(x0, U, dt, *p)[:2, 1:]
    return ca.Function("bicycle_pa_reward", [x0, U, mu, var, goal, dt, *p, p_o, r_o, r_d],
                       [pa_reward_expr(X, mu, var, goal, p_o, r_o, r_d, estimator, points)],
                       ["x0", "U", "mean", "variance", "goal", "dt", *BICYCLE_PARAMS, "P_O", "r_O", "r_D"],
                       ["reward"])


@cache
def bicycle_pa_reward_unclipped(T: int, N: int) -> ca.Function:
    """R_A of a bicycle PA on :func:`bicycle_rollout_unclipped` (closed-form avoid term):
    the reward the gradient solvers plan a bicycle PA on."""
    x0, U, mu, var, goal = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("mean", 2, N), SX.sym("variance", N), \
        SX.sym("goal", 2)
    dt, l_f, l_r, p_o, r_o, r_d = (SX.sym(n) for n in ("dt", "l_f", "l_r", "P_O", "r_O", "r_D"))
    X = _solvers_bicycle().sym_rollout(x0, U, dt, ca.vertcat(l_f, l_r))[:2, 1:]
    return ca.Function("bicycle_pa_reward_unclipped", [x0, U, mu, var, goal, dt, l_f, l_r, p_o, r_o, r_d],
                       [pa_reward_expr(X, mu, var, goal, p_o, r_o, r_d)],
                       ["x0", "U", "mean", "variance", "goal", "dt", "l_f", "l_r", "P_O", "r_O", "r_D"], ["reward"])
