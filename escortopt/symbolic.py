"""The models and rewards as named CasADi ``Function`` objects, for any controller.

Size-free functions are module attributes; functions over a horizon ``T``, ``N`` objects
or ``B`` escorts are built (and cached) by factories.  Every function has named inputs and
outputs, so it can be called with keywords (``f(x0=..., U=...)``) and dropped into an
``Opti`` or ``nlpsol`` problem.  Positions are columns: a trajectory is ``(2, T)``, the
object means ``(2, N)``.  Units: metres, seconds, radians; rewards are maximised.

=========================  ====================================================================
``unicycle_step``          state (3), turn_rate, speed, dt -> next_state (3)
``bicycle_step``           state (4) = (x, y, psi, v), control (2) = (a, delta), dt, l_f, l_r, delta_max,
                           a_min, a_max, v_max -> next_state (4)
``bicycle_rollout(T)``     x0 (4), U (T, 2), dt, l_f, l_r, delta_max, a_min, a_max, v_max -> X (4, T+1)
``bicycle_pa_reward(T,N)`` x0 (4), U (T, 2), mean, variance, goal, dt, l_f, ..., v_max, P_O, r_O, r_D -> reward
``expected_avoid``         position (2), object_mean (2), object_variance, P_O, r_O -> p_avoid
``binary_entropy``         log_p -> h  (nats; h(p) = -p log p - (1-p) log(1-p))
``rollout(T)``             x0 (3), U (T), speed, dt, u_max -> X (3, T+1)
``log_avoid(T, N)``        X (2, T), mean (2, N), variance (N), P_O, r_O -> log_p_avoid
``log_avoid_exact(T,N,n)`` same, Gauss-Hermite over each object (n x n points) -> log_p_avoid
``log_avoid_full(T, N)``   X (2, T), mean (2, N), covariance (3, N), P_O, r_O -> log_p_avoid
``log_reach(T)``           X (2, T), goal (2), r_D -> log_p_reach
``pa_reward(T, N)``        x0, U, mean, variance, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``pa_reward_full(T, N)``   x0, U, mean, covariance, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``predicted_information``  (P, N, indicator) P_E (2, P), mean, info (N), R_S, sigma, sharpness -> info_pred (N)
``mi_ucb_reward(T,N,B)``   x0_E (3, B), U_E (T, B), mean, info, speed, dt, u_max, R_S, sigma, sharpness -> reward
``si_reward(T,N,B)``       X_A (2, T), x0_E, U_E, mean, info, speed, dt, u_max, R_S, sigma, P_O, r_O, sharpness
                           -> reward
``se_reward(T,N,B)``       same inputs as si_reward -> reward
``detection_information``  (T, N, B) P_E (2, B*T), mean, info (N), R_S, sigma, p_D, max_looks -> info_pred (N)
``track(T, N)``            mean (2, N), velocity (2, N), C (3, N), dt, q -> mean_t (2, N*T), var_t (N, T)
``log_avoid_moving(T,N)``  X (2, T), mean_t, var_t, P_O, r_O -> log_p_avoid
``pa_reward_moving(T,N)``  x0, U, mean_t, var_t, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``smoothed_variance(T)``   C (3), counts (T), dt, q, sigma -> variance (T)
``mi_ucb_reward_moving``   (T, N, B) x0_E, U_E, mean_t, var_t, C, speed, dt, u_max, q, R_S, sigma, sharpness
                           -> reward
``si_reward_moving``       (T, N, B) X_A, x0_E, ..., sigma (as mi_ucb_reward_moving), P_O, r_O, sharpness -> reward
``se_reward_moving``       same inputs as si_reward_moving -> reward
=========================  ====================================================================

The ``_moving`` functions are the twins of :mod:`escortopt.motion` (SPEC 8, a
motion-aware belief): ``mean_t`` (2, N*T) holds the predicted means at steps 1..T ahead
(step t's in columns (t-1)*N .. t*N - 1), ``var_t`` (N, T) the position variances (column
t-1 step t's), :func:`track_values` turns a :class:`escortopt.motion.Track` into them, and
``C`` (3, N) is each object's (c_pp, c_pv, c_vv) now.  The PA's avoid term is the closed
form indexed by time; the escorts' looks compare each escort's pose at step t with the
mean at step t (the same indicator as the static rewards), and their predicted variance is
:func:`smoothed_variance_expr`, the forward Kalman filter and backward RTS pass on C
written out.  MI-UCB's gain is the log ratio at the horizon's end.  The expression
builders :func:`pa_reward_moving_expr` and :func:`moving_escort_reward_expr` compose with
any robot model's rollout (tests/test_moving_symbolic.py: numpy = CasADi to 1e-9).

The bicycle's ``bicycle_step`` is :meth:`escortopt.robots.Bicycle.step` itself (the
controls clipped to their bounds, the speed clipped piecewise to ``[0, v_max]`` inside the
step: :func:`escortopt.robots.bicycle_step_expr`), and ``bicycle_rollout`` /
``bicycle_pa_reward`` roll it out.  ``bicycle_rollout_unclipped(T)`` (x0, U, dt, l_f,
l_r -> X) and ``bicycle_pa_reward_unclipped(T, N)`` (x0, U, mean, variance, goal, dt, l_f,
l_r, P_O, r_O, r_D -> reward) are the twin the gradient solvers plan on
(:meth:`~escortopt.robots.Bicycle.sym_rollout`: the speed affine in the accelerations):
smooth, and the same motion where U is within its bounds and the speed X[3, 1:] within
[0, v_max], which a planner keeps as constraints.

``detection_information`` is the detection-aware prediction (``planner.prediction =
'detection'``, :mod:`escortopt.prediction`) of B escorts' plans, each its own corridor;
its expression builders :func:`detection_info_expr` (a list of per-escort (2, T) plans)
and :func:`escort_looks_expr` (one escort's additive terms) agree with the numpy
reference to 1e-14 (tests/test_symbolic_detection.py), cuts, closest segment and all.
Its normal cdf is the same table interpolated linearly (an ``interpolant`` call node):
the first derivative is the table's slope, the second zero.  ``form='smooth'`` is the
variant the gradient solvers plan on (:data:`FORMS`).

``covariance`` holds the three distinct entries of each object's 2x2 covariance S_i as a
column ``(s_xx, s_xy, s_yy)`` (so (3, N)); the ``_full`` functions are the closed-form
avoid term of :func:`escortopt.detection.log_avoid_closed_full` and equal the isotropic
ones for ``(var, 0, var)``.

``indicator`` is ``'hard'`` (the reference: 1 if the distance to the mean is below R_S)
or ``'smooth'`` for gradient solvers: ``logistic(sharpness * (R_S^2 - d^2) / (2 R_S))``,
which is ``logistic(sharpness * (R_S - d))`` to first order at the range edge
(``sharpness`` in 1/m; the hard functions ignore it).  The numpy twins are in
:mod:`escortopt.dynamics`, :mod:`escortopt.satisfaction`, :mod:`escortopt.belief` and
:mod:`escortopt.rewards`; tests check they agree to 1e-9.
"""

from __future__ import annotations

import math
from functools import cache

import casadi as ca
import numpy as np

from . import prediction as _pred
from .methods import MI_UCB, SE, SI, escort_method, not_implemented
from .satisfaction import gauss_hermite_2d

__all__ = [
    "bicycle_pa_reward",
    "bicycle_pa_reward_unclipped",
    "bicycle_rollout",
    "bicycle_rollout_unclipped",
    "bicycle_step",
    "binary_entropy",
    "detection_info_expr",
    "detection_information",
    "escort_looks_expr",
    "escort_reward_expr",
    "expected_avoid",
    "log_avoid",
    "log_avoid_exact",
    "log_avoid_full",
    "log_avoid_moving",
    "log_reach",
    "mi_ucb_reward",
    "mi_ucb_reward_moving",
    "moving_escort_reward_expr",
    "moving_looks_expr",
    "moving_predicted_variance_expr",
    "pa_reward",
    "pa_reward_expr",
    "pa_reward_full",
    "pa_reward_full_expr",
    "pa_reward_moving",
    "pa_reward_moving_expr",
    "predicted_information",
    "rollout",
    "se_reward",
    "se_reward_moving",
    "si_reward",
    "si_reward_moving",
    "smoothed_variance",
    "smoothed_variance_expr",
    "track",
    "track_expr",
    "track_values",
    "unicycle_step",
]

SX = ca.SX


def _sinc(a):
    return ca.if_else(ca.fabs(a) < 1e-4, 1 - a**2 / 6 + a**4 / 120, ca.sin(a) / a)


def _step_expr(state, u, v, dt):
    a = 0.5 * u * dt
    s = v * dt * _sinc(a)
    return ca.vertcat(state[0] + s * ca.cos(state[2] + a), state[1] + s * ca.sin(state[2] + a), state[2] + u * dt)


def _make_unicycle_step() -> ca.Function:
    state, u, v, dt = SX.sym("state", 3), SX.sym("turn_rate"), SX.sym("speed"), SX.sym("dt")
    return ca.Function("unicycle_step", [state, u, v, dt], [_step_expr(state, u, v, dt)],
                       ["state", "turn_rate", "speed", "dt"], ["next_state"])


def _expected_avoid_expr(x, mu, var, p_o, r_o):
    b = r_o**2 + var
    d2 = ca.sumsqr(x - mu)
    return 1 - p_o * r_o**2 / b * ca.exp(-d2 / (2 * b))


def _make_expected_avoid() -> ca.Function:
    x, mu, var = SX.sym("position", 2), SX.sym("object_mean", 2), SX.sym("object_variance")
    p_o, r_o = SX.sym("P_O"), SX.sym("r_O")
    return ca.Function("expected_avoid", [x, mu, var, p_o, r_o], [_expected_avoid_expr(x, mu, var, p_o, r_o)],
                       ["position", "object_mean", "object_variance", "P_O", "r_O"], ["p_avoid"])


def _entropy_expr(log_p):
    p = ca.exp(log_p)
    small = p < 0.5  # log(1-p): log1p(-p) for small p, log(-expm1(log p)) near 1
    q = ca.if_else(small, 1 - p, -ca.expm1(log_p))
    log_q = ca.if_else(small, ca.log1p(-p), ca.log(q))
    return -(ca.if_else(p > 0, p * log_p, 0) + ca.if_else(q > 0, q * log_q, 0))


def _make_binary_entropy() -> ca.Function:
    lp = SX.sym("log_p")
    return ca.Function("binary_entropy", [lp], [_entropy_expr(lp)], ["log_p"], ["h"])


unicycle_step = _make_unicycle_step()


BICYCLE_PARAMS = ("l_f", "l_r", "delta_max", "a_min", "a_max", "v_max")
"""The bicycle functions' parameter inputs after ``dt``, in order (``escortopt.params.Robot``'s fields)."""


def _make_bicycle_step() -> ca.Function:
    from .robots import bicycle_step_expr

    x, u, dt = SX.sym("state", 4), SX.sym("control", 2), SX.sym("dt")
    p = [SX.sym(n) for n in BICYCLE_PARAMS]
    return ca.Function("bicycle_step", [x, u, dt, *p], [bicycle_step_expr(x, u, dt, *p)],
                       ["state", "control", "dt", *BICYCLE_PARAMS], ["next_state"])


bicycle_step = _make_bicycle_step()
expected_avoid = _make_expected_avoid()
binary_entropy = _make_binary_entropy()


def _rollout_expr(x0, U, v, dt, u_max):
    cols, x = [x0], x0
    for t in range(U.shape[0]):
        x = _step_expr(x, ca.fmax(ca.fmin(U[t], u_max), -u_max), v, dt)
        cols.append(x)
    return ca.horzcat(*cols)


@cache
def rollout(T: int) -> ca.Function:
    """X (3, T+1) of a unicycle from x0 under T turn rates (clipped to +-u_max)."""
    x0, U, v, dt, u_max = SX.sym("x0", 3), SX.sym("U", T), SX.sym("speed"), SX.sym("dt"), SX.sym("u_max")
    return ca.Function("rollout", [x0, U, v, dt, u_max], [_rollout_expr(x0, U, v, dt, u_max)],
                       ["x0", "U", "speed", "dt", "u_max"], ["X"])


@cache
def bicycle_rollout(T: int) -> ca.Function:
    """X (4, T+1) of a kinematic bicycle from x0 = (x, y, psi, v) under U (T, 2) =
    (acceleration, steering angle): T steps of :data:`bicycle_step` (the library's exact
    step: the controls clipped to their bounds, the speed piecewise to [0, v_max])."""
    x0, U, dt = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("dt")
    p = [SX.sym(n) for n in BICYCLE_PARAMS]
    cols, x = [x0], x0
    for t in range(T):
        x = bicycle_step(x, U[t, :].T, dt, *p)
        cols.append(x)
    return ca.Function("bicycle_rollout", [x0, U, dt, *p], [ca.horzcat(*cols)],
                       ["x0", "U", "dt", *BICYCLE_PARAMS], ["X"])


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


def _solvers_bicycle():
    from .robots import Bicycle

    return Bicycle(0.8, 0.8, 0.46, -3.0, 2.0, 2.0, 2.0)  # sym_rollout reads only l_f, l_r, given as inputs


@cache
def bicycle_rollout_unclipped(T: int) -> ca.Function:
    """X (4, T+1) of the bicycle's unclipped closed form (the speed affine in the
    accelerations, the controls not clipped): :meth:`escortopt.robots.Bicycle.sym_rollout`,
    what the gradient solvers plan on, keeping U within its bounds and the speed X[3, 1:]
    within [0, v_max] as constraints; there it equals :func:`bicycle_rollout`."""
    x0, U, dt, l_f, l_r = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("dt"), SX.sym("l_f"), SX.sym("l_r")
    X = _solvers_bicycle().sym_rollout(x0, U, dt, ca.vertcat(l_f, l_r))
    return ca.Function("bicycle_rollout_unclipped", [x0, U, dt, l_f, l_r], [X], ["x0", "U", "dt", "l_f", "l_r"],
                       ["X"])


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


def _log_avoid_expr(X, mu, var, p_o, r_o):
    total = 0
    for i in range(mu.shape[1]):
        b = r_o**2 + var[i]
        amp = p_o * r_o**2 / b
        for t in range(X.shape[1]):
            total += ca.log1p(-amp * ca.exp(-ca.sumsqr(X[:, t] - mu[:, i]) / (2 * b)))
    return total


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


def _log_reach_expr(X, goal, r_d):
    return -ca.sumsqr(X - ca.repmat(goal, 1, X.shape[1])) / (2 * r_d**2)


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


def _indicator(d2, r_s, sharpness, indicator):
    if indicator == "hard":
        return ca.if_else(d2 < r_s**2, 1, 0)
    if indicator == "smooth":
        # logistic(x) written as (1 + tanh(x/2)) / 2: the same value, but its derivative
        # stays finite far from the range edge (1/(1+exp(-x)) gives inf/inf = NaN there)
        return 0.5 * (1 + ca.tanh(0.25 * sharpness * (r_s**2 - d2) / r_s))
    raise ValueError(f"indicator must be 'hard' or 'smooth', got {indicator!r}")


def _predicted_info_expr(P, mu, info, r_s, sigma, sharpness, indicator):
    rows = []
    for i in range(mu.shape[1]):
        c = 0
        for t in range(P.shape[1]):
            c += _indicator(ca.sumsqr(P[:, t] - mu[:, i]), r_s, sharpness, indicator)
        rows.append(info[i] + c / sigma**2)
    return ca.vertcat(*rows)


@cache
def predicted_information(P: int, N: int, indicator: str = "hard") -> ca.Function:
    """info' = info + sigma^-2 * (in-range count of the P planned escort poses, per object)."""
    PE, mu, info = SX.sym("P_E", 2, P), SX.sym("mean", 2, N), SX.sym("info", N)
    r_s, sigma, k = SX.sym("R_S"), SX.sym("sigma"), SX.sym("sharpness")
    return ca.Function("predicted_information", [PE, mu, info, r_s, sigma, k],
                       [_predicted_info_expr(PE, mu, info, r_s, sigma, k, indicator)],
                       ["P_E", "mean", "info", "R_S", "sigma", "sharpness"], ["info_pred"])


# ------------------------------------------------ the detection-aware prediction (issue 13)
#
# The twin of escortopt.prediction.escort_looks + predicted_info: the same formulas in
# the same order of operations, so that the choice of the closest segment is numpy's even
# where it is decided by rounding (a mean on the outer side of a turn is closest to the
# shared vertex, at the same distance from both segments), and the normal cdf the same
# linear interpolation in the same table.  The 'smooth' form is for gradient solvers.

_PHI = ca.interpolant("phi", "linear", [np.arange(len(_pred.PHI_TABLE)) / _pred.PHI_SCALE + _pred.PHI_LO],
                      _pred.PHI_TABLE)
"""Linear interpolation in :data:`escortopt.prediction.PHI_TABLE` on its grid (a call node in
an SX graph; its Hessian is zero, as the numpy function's)."""
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def _phi_table(x):
    """:func:`escortopt.prediction._phi`: clamped to the table's range (the interpolant
    would extrapolate), then interpolated."""
    return _PHI(ca.fmin(ca.fmax(x, _pred.PHI_LO), -_pred.PHI_LO))


def _phi_erf(x):
    """The normal cdf itself, smooth (within 5e-7 of the table)."""
    return 0.5 * (1.0 + ca.erf(x * _pred._SQRT1_2))


TIE_RTOL = 1e-9
"""The 'smooth' form's closest segment: a later segment replaces an earlier one only if
closer by this fraction of the squared distance."""

FORMS = {"twin": (_phi_table, 0.0), "smooth": (_phi_erf, TIE_RTOL)}
"""How the detection-aware prediction is written: (normal cdf, tie tolerance of the closest
segment).

* ``'twin'``: numpy's operations (:mod:`escortopt.prediction`), agreeing with it to 1e-14
  on the same positions.  Two of them do not suit a gradient solver: the table's
  piecewise-linear cdf, whose slope jumps by ~1e-3 at every node (IPOPT's dual
  infeasibility stalls near 1e-4 and every solve runs to its iteration limit), and the
  exact comparison of the segments' distances, which on the outer side of a turn (both
  distances the distance to the shared vertex) is decided by rounding -- and a symbolic
  rollout rounds the segment vectors differently from numpy (SX simplifies
  ``(x + d) - x`` to ``d``), so there the choice flips from one evaluation to the next
  and the reward jumps.
* ``'smooth'``: the cdf ``(1 + erf(x / sqrt 2)) / 2`` (within 5e-7 of the table) and the
  earlier segment kept unless a later one is closer by :data:`TIE_RTOL` (what numpy's
  exact ties give).  What the gradient solvers use."""


def _mass_expr(lo, hi, phi):
    return phi(hi) - phi(lo)


def _half_disc_expr(a, p, s, R, sign, phi):
    """:func:`escortopt.prediction._half_disc` (6-node Gauss-Legendre, summed in order)."""
    total = 0
    for x, w in zip(_pred._GL_X, _pred._GL_W, strict=True):
        al = (float(x) + 1.0) * (0.5 * R)
        half = ca.sqrt(R * R - al * al)
        z = (sign * al - a) / s
        dens = ca.exp(-0.5 * z * z) / (_SQRT_2PI * s)
        total += float(w) * (0.5 * R) * dens * _mass_expr((-half - p) / s, (half - p) / s, phi)
    return total


def _chord_mean_expr(p, s, R):
    """:func:`escortopt.prediction._chord_mean`."""
    total = 0
    for x, w in zip(_pred._GL_X, _pred._GL_W, strict=True):
        xc = float(x) * R
        z = (xc - p) / s
        dens = ca.exp(-0.5 * z * z) / (_SQRT_2PI * s)
        total += float(w) * R * dens * 2.0 * ca.sqrt(R * R - xc * xc)
    return total


def _segments_expr(P):
    """Per segment of one escort's planned poses P (2, T): unit vector (ux, uy), length,
    and the arclength of its start pose (lists of T-1).  A zero-length segment has length
    exactly 0 and u = (1, 0), as in numpy; its length's derivative is taken as 0 (hypot's
    is NaN at the origin)."""
    ux, uy, ln, start = [], [], [], []
    arc = 0
    for j in range(P.shape[1] - 1):
        sx, sy = P[0, j + 1] - P[0, j], P[1, j + 1] - P[1, j]
        moved = ca.logic_or(sx != 0, sy != 0)
        length = ca.if_else(moved, ca.hypot(ca.if_else(moved, sx, 1), sy), 0)
        big = length > 1e-12
        ux.append(ca.if_else(big, sx / ca.fmax(length, 1e-12), 1.0))
        uy.append(ca.if_else(big, sy / ca.fmax(length, 1e-12), 0.0))
        ln.append(length)
        start.append(arc)
        arc = arc + length
    return ux, uy, ln, start, arc


def _corridor_expr(P, seg, mx, my, s, R, form):
    """(P_geom, looks) of one object (mean (mx, my), std s) along one escort's poses P (2, T):
    :func:`escortopt.prediction.corridor` for one (sample, object), in ``form`` (:data:`FORMS`)."""
    phi, tie_rtol = FORMS[form]
    T = P.shape[1]
    ex0, ey0 = mx - P[0, 0], my - P[1, 0]
    if T > 1:
        ux, uy, ln, start, L = seg
        best = a = p = vertex = a_vertex = None
        for j in range(T - 1):
            ex, ey = mx - P[0, j], my - P[1, j]
            along = ex * ux[j] + ey * uy[j]
            t = ca.fmin(ca.fmax(along, 0.0), ln[j])
            dx, dy = ex - t * ux[j], ey - t * uy[j]
            d2 = dx * dx + dy * dy
            aj = start[j] + (ex * ux[j] + ey * uy[j])
            pj = ex * uy[j] - ey * ux[j]
            # nearest an interior vertex: the path straightened there (prediction.corridor)
            conds = ([t >= ln[j]] if j < T - 2 else []) + ([t <= 0.0] if j > 0 else [])
            vj = conds[0] if len(conds) == 1 else ca.logic_or(*conds) if conds else 0.0
            avj = start[j] + t
            if best is None:
                best, a, p, vertex, a_vertex = d2, aj, pj, vj, avj
            else:  # the first minimum, as numpy's argmin
                closer = d2 < best * (1.0 - tie_rtol) if tie_rtol else d2 < best
                best, a, p = ca.if_else(closer, d2, best), ca.if_else(closer, aj, a), ca.if_else(closer, pj, p)
                vertex, a_vertex = ca.if_else(closer, vj, vertex), ca.if_else(closer, avj, a_vertex)
        dist = ca.sqrt(best)
        # the same value; a finite gradient where the mean sits on a pose (sqrt'(0) = inf)
        safe = ca.if_else(best > 0, ca.sqrt(ca.if_else(best > 0, best, 1.0)), 0.0)
        a, p = ca.if_else(vertex, a_vertex, a), ca.if_else(vertex, safe, p)
        spacing = L / (T - 1)
    else:
        a, p = ex0, -ey0
        dist = ca.hypot(a, p)
        L = spacing = 0
    across = _mass_expr((-R - p) / s, (R - p) / s, phi)
    along_mass = _mass_expr(-a / s, (L - a) / s, phi)
    cut = R + _pred.CUT_STD * s
    exT, eyT = mx - P[0, T - 1], my - P[1, T - 1]
    near0 = ca.logic_and(ca.hypot(ex0, ey0) <= cut, a < _pred.CAP_STD * s)
    near1 = ca.logic_and(ca.hypot(exT, eyT) <= cut, a - L > -_pred.CAP_STD * s)
    pg = (along_mass * across + ca.if_else(near0, _half_disc_expr(a, p, s, R, -1.0, phi), 0.0)
          + ca.if_else(near1, _half_disc_expr(a - L, p, s, R, 1.0, phi), 0.0))
    pg = ca.fmin(pg, 1.0)
    if T > 1:
        looks_rect = ca.if_else(spacing > 0, along_mass * _chord_mean_expr(p, s, R) / ca.if_else(spacing > 0, spacing,
                                                                                                  1.0), 0.0)
    else:
        looks_rect = 0.0
    looks = ca.fmin(ca.fmax(looks_rect, pg), T * pg)
    far = dist > cut
    return ca.if_else(far, 0.0, pg), ca.if_else(far, 0.0, looks)


def escort_looks_expr(P, mean, info, R_S, p_D, form="twin"):
    """One escort's additive terms per object, :func:`escortopt.prediction.escort_looks`:
    ``log(1 - P_e)`` and ``p_D n_e``, two (N,) columns.  P: (2, T) its planned positions;
    mean (2, N); info (N) (the isotropic std is ``sqrt(1 / info)``); ``p_D`` may be a
    symbol (``p_D < 1`` is then an ``if_else``); ``form`` one of :data:`FORMS`."""
    if form not in FORMS:
        raise ValueError(f"form must be one of {tuple(FORMS)}, got {form!r}")
    seg = _segments_expr(P) if P.shape[1] > 1 else None
    pd_lt1 = p_D < 1
    lq = ca.log1p(-ca.if_else(pd_lt1, p_D, 0.0))  # finite (and its branch unused) at p_D = 1
    log_miss, det = [], []
    for i in range(mean.shape[1]):
        s = ca.sqrt(1 / info[i])
        pg, looks = _corridor_expr(P, seg, mean[0, i], mean[1, i], s, R_S, form)
        seen = pg > 0
        c = ca.if_else(seen, looks / ca.if_else(seen, pg, 1.0), 1.0)
        pe = ca.if_else(pd_lt1, pg * -ca.expm1(c * lq), pg)
        log_miss.append(ca.log1p(-ca.fmin(pe, 1.0 - 1e-15)))
        det.append(p_D * looks)
    return ca.vertcat(*log_miss), ca.vertcat(*det)


def _detection_info_from_sums(info, log_miss, detections, sigma, max_looks):
    """:func:`escortopt.prediction.predicted_info` for (N,) columns."""
    P = -ca.expm1(log_miss)
    seen = P > 0
    c = ca.fmin(ca.fmax(ca.if_else(seen, detections / ca.if_else(seen, P, 1.0), 1.0), 1.0), max_looks)
    v = 1.0 / info
    ev = (1.0 - P) * v + P / (info + c * sigma**-2)
    return ca.if_else(log_miss == 0.0, info, 1.0 / ev)


def detection_info_expr(P_list, mean, info, R_S, sigma, p_D, max_looks=None, form="twin"):
    """The detection-aware predicted information (N,) after every escort's planned poses:
    P_list one (2, T) position matrix per escort (each its own corridor; their
    ``log(1 - P_e)`` and detections add in list order), mean (2, N), info (N), range R_S,
    noise std sigma, detection probability p_D, and max_looks (the cap on the looks given
    a detection: every escort pose planned; default the number of poses in P_list).  The
    twin of :func:`escortopt.prediction.escort_looks` summed over the escorts, then
    :func:`escortopt.prediction.predicted_info` (``form='twin'``; ``'smooth'`` is its variant
    for gradient solvers, :data:`FORMS`)."""
    if not isinstance(P_list, (list, tuple)) or not P_list:
        raise TypeError("P_list must be a non-empty list of per-escort (2, T) position matrices")
    if max_looks is None:
        max_looks = float(sum(P.shape[1] for P in P_list))
    lm = det = 0
    for P in P_list:
        a, b = escort_looks_expr(P, mean, info, R_S, p_D, form)
        lm, det = lm + a, det + b
    return _detection_info_from_sums(info, lm, det, sigma, max_looks)


@cache
def detection_information(T: int, N: int, B: int, form: str = "twin") -> ca.Function:
    """The detection-aware info' (N) of B escorts' plans: ``P_E`` (2, B*T) (escort b's T
    poses are columns b*T .. b*T+T-1), mean, info (N), R_S, sigma, p_D, max_looks."""
    PE, mu, info = SX.sym("P_E", 2, B * T), SX.sym("mean", 2, N), SX.sym("info", N)
    r_s, sigma, p_d, ml = SX.sym("R_S"), SX.sym("sigma"), SX.sym("p_D"), SX.sym("max_looks")
    P_list = [PE[:, b * T:(b + 1) * T] for b in range(B)]
    return ca.Function("detection_information", [PE, mu, info, r_s, sigma, p_d, ml],
                       [detection_info_expr(P_list, mu, info, r_s, sigma, p_d, ml, form)],
                       ["P_E", "mean", "info", "R_S", "sigma", "p_D", "max_looks"], ["info_pred"])


def _escort_syms(T, N, B):
    return dict(x0_E=SX.sym("x0_E", 3, B), U_E=SX.sym("U_E", T, B), mean=SX.sym("mean", 2, N),
                info=SX.sym("info", N), speed=SX.sym("speed"), dt=SX.sym("dt"), u_max=SX.sym("u_max"),
                R_S=SX.sym("R_S"), sigma=SX.sym("sigma"))


def _escort_info_pred(s, T, B, indicator, sharpness):
    P = ca.horzcat(*[_rollout_expr(s["x0_E"][:, b], s["U_E"][:, b], s["speed"], s["dt"], s["u_max"])[:2, 1:]
                     for b in range(B)])
    return _predicted_info_expr(P, s["mean"], s["info"], s["R_S"], s["sigma"], sharpness, indicator)


def escort_reward_expr(method: str, P_E, X_A, mean, info, R_S, sigma, P_O, r_O, sharpness, indicator="smooth", *,
                       prediction="mean", p_D=1.0, max_looks=None, form="twin"):
    """An escort reward from positions: ``P_E`` every escort's planned poses, ``X_A`` a
    list of the PAs' planned trajectories (2, T) (SI / SE sum over them; unused by
    MI-UCB).  Any robot model's rollout composes with it (:mod:`solvers.symbolic_reward`);
    the ``*_reward`` functions above are it composed with the unicycle's.

    ``prediction``: ``'mean'`` (the paper's in-range count at the belief mean, with
    ``indicator`` and ``sharpness``; ``P_E`` (2, P) all poses, or a list of per-escort
    (2, T) matrices, concatenated) or ``'detection'`` (:func:`detection_info_expr`: ``P_E``
    must be the list of per-escort matrices, each escort its own corridor; ``p_D``,
    ``max_looks`` and ``form`` as there; indicator and sharpness unused)."""
    _check_method(method)
    if prediction == "detection":
        info_pred = detection_info_expr(P_E, mean, info, R_S, sigma, p_D, max_looks, form)
    elif prediction == "mean":
        if isinstance(P_E, (list, tuple)):
            P_E = ca.horzcat(*P_E)
        info_pred = _predicted_info_expr(P_E, mean, info, R_S, sigma, sharpness, indicator)
    else:
        raise ValueError(f"prediction must be 'mean' or 'detection', got {prediction!r}")
    if not escort_method(method).satisfaction:
        return _information_expr(method, info, info_pred)
    total = ca.SX(0)
    for X in X_A:
        lp_cur = _log_avoid_expr(X, mean, 1 / info, P_O, r_O)
        lp_pred = _log_avoid_expr(X, mean, 1 / info_pred, P_O, r_O)
        total += _satisfaction_expr(method, lp_cur, lp_pred)
    return total


def _mi_ucb_expr(info, info_pred):
    return ca.sum1(ca.log(info_pred / info))


def _si_expr(lp_cur, lp_pred):
    return ca.exp(lp_pred) - ca.exp(lp_cur)


def _se_expr(lp_cur, lp_pred):
    return _entropy_expr(lp_cur) - _entropy_expr(lp_pred)


_INFORMATION_EXPRS = {MI_UCB: _mi_ucb_expr}
"""The CasADi information rewards (no PAs): ``f(info, info_pred)``."""

_SATISFACTION_EXPRS = {SI: _si_expr, SE: _se_expr}
"""The CasADi satisfaction rewards: one PA's ``f(log P_avoid | current, log P_avoid | predicted)``."""


def _check_method(method: str) -> None:
    """A ValueError, before any graph is built, for a method with no CasADi reward."""
    name = escort_method(method).name
    if name not in _INFORMATION_EXPRS and name not in _SATISFACTION_EXPRS:
        raise not_implemented(name, "CasADi", (*_INFORMATION_EXPRS, *_SATISFACTION_EXPRS))


def _information_expr(method, info, info_pred):
    """The reward of an information method (no PAs): MI-UCB, sum_i log(info'_i / info_i)."""
    if method not in _INFORMATION_EXPRS:
        raise not_implemented(method, "CasADi information", _INFORMATION_EXPRS)
    return _INFORMATION_EXPRS[method](info, info_pred)


def _satisfaction_expr(method, lp_cur, lp_pred):
    """One PA's satisfaction reward from its current and predicted log P_avoid: SI or SE."""
    if method not in _SATISFACTION_EXPRS:
        raise not_implemented(method, "CasADi satisfaction", _SATISFACTION_EXPRS)
    return _SATISFACTION_EXPRS[method](lp_cur, lp_pred)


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
def mi_ucb_reward(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """MI-UCB: sum_i log(info'_i / info_i) of the escorts' joint plan U_E (T, B)."""
    s = _escort_syms(T, N, B)
    k = SX.sym("sharpness")
    info_pred = _escort_info_pred(s, T, B, indicator, k)
    reward = _information_expr(MI_UCB, s["info"], info_pred)
    names = [*list(s), "sharpness"]
    return ca.Function("mi_ucb_reward", [*s.values(), k], [reward], names, ["reward"])


def _satisfaction_reward(name, T, N, B, indicator):
    s = _escort_syms(T, N, B)
    XA, p_o, r_o, k = SX.sym("X_A", 2, T), SX.sym("P_O"), SX.sym("r_O"), SX.sym("sharpness")
    info_pred = _escort_info_pred(s, T, B, indicator, k)
    lp_cur = _log_avoid_expr(XA, s["mean"], 1 / s["info"], p_o, r_o)
    lp_pred = _log_avoid_expr(XA, s["mean"], 1 / info_pred, p_o, r_o)
    reward = _satisfaction_expr({"si_reward": SI, "se_reward": SE}[name], lp_cur, lp_pred)
    names = ["X_A", *s, "P_O", "r_O", "sharpness"]
    return ca.Function(name, [XA, *s.values(), p_o, r_o, k], [reward], names, ["reward"])


@cache
def si_reward(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """SI for one PA trajectory X_A (2, T): P_avoid(X_A | predicted) - P_avoid(X_A | current)."""
    return _satisfaction_reward("si_reward", T, N, B, indicator)


@cache
def se_reward(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """SE for one PA trajectory X_A (2, T): h(P_avoid | current) - h(P_avoid | predicted)."""
    return _satisfaction_reward("se_reward", T, N, B, indicator)


# ------------------------------------------------ moving objects (SPEC 8)
#
# The twins of escortopt.motion.  A motion-aware belief's prediction over the horizon is
# ``mean_t`` (2, N*T): step t's means (t = 1..T ahead) in columns (t-1)*N .. t*N - 1, and
# ``var_t`` (N, T): step t's position variances in column t-1 (motion.track's (T, N, 2) and
# (T, N), see :func:`track_values`); ``C`` (3, N) each object's (c_pp, c_pv, c_vv) now.


def track_values(tr) -> tuple[np.ndarray, np.ndarray]:
    """An :class:`escortopt.motion.Track` as the moving functions' ``mean_t`` (2, N*T) and
    ``var_t`` (N, T)."""
    T, N = tr.var.shape
    return np.asarray(tr.mean, dtype=float).reshape(T * N, 2).T, np.asarray(tr.var, dtype=float).T


def track_expr(mean, velocity, C, T, dt, q):
    """:func:`escortopt.motion.track`: mean, velocity (2, N), C (3, N) -> mean_t (2, N*T),
    var_t (N, T) at steps 1..T ahead."""
    N = mean.shape[1]
    means, var = [], []
    for t in range(1, T + 1):
        tt = dt * t
        means.append(mean + tt * velocity)
        var.append((C[0, :] + 2 * tt * C[1, :] + tt * tt * C[2, :] + q * tt**3 / 3).T)
    return ca.horzcat(*means) if N else SX(2, 0), ca.horzcat(*var) if N else SX(0, T)


def _log_avoid_moving_expr(X, mean_t, var_t, p_o, r_o):
    """sum_i sum_t log E[P_avoid(x_t, o_i(t))], o_i(t) ~ N(mean_t, var_t I)
    (:func:`escortopt.motion.moving_avoid_terms` summed)."""
    N, T = var_t.shape
    r2 = r_o**2
    total = 0
    for i in range(N):
        for t in range(T):
            b = r2 + var_t[i, t]
            total += ca.log1p(-p_o * (r2 / b) * ca.exp(-0.5 * ca.sumsqr(X[:, t] - mean_t[:, t * N + i]) / b))
    return total


def pa_reward_moving_expr(X, mean_t, var_t, goal, P_O, r_O, r_D):
    """R_A of PA positions X (2, T) on a moving belief (closed form; SPEC 8): the time-indexed
    log P_avoid + log P_reach (:func:`escortopt.motion.pa_reward_moving`)."""
    return _log_avoid_moving_expr(X, mean_t, var_t, P_O, r_O) + _log_reach_expr(X, goal, r_D)


def smoothed_variance_expr(C0, counts, dt, q, noise_var):
    """:func:`escortopt.motion.smoothed_variance` of one object: C0 its (c_pp, c_pv, c_vv)
    now (3 expressions), counts its T looks per step (a list; fractional with the smooth
    indicator) -> the T smoothed position variances (a list): a forward Kalman filter on C
    and a backward Rauch-Tung-Striebel pass.  The gain is written ``n c_pp / (n c_pp +
    sigma^2)``, the numpy form ``c_pp / (c_pp + sigma^2 / n)`` without the division by n,
    so that a count of 0 is no measurement and the expression is smooth through it."""
    pp, pv, vv = C0[0], C0[1], C0[2]
    qa, qb, qc = q * dt**3 / 3, q * dt * dt / 2, q * dt
    pred, filt = [], []
    for n in counts:
        pp, pv, vv = pp + 2 * dt * pv + dt * dt * vv + qa, pv + dt * vv + qb, vv + qc
        pred.append((pp, pv, vv))
        S = n * pp + noise_var
        kp, kv = n * pp / S, n * pv / S
        pp, pv, vv = pp - kp * pp, pv - kp * pv, vv - kv * pv
        filt.append((pp, pv, vv))
    T = len(counts)
    out = [None] * T
    spp, spv, svv = filt[-1]
    out[-1] = spp
    for t in range(T - 2, -1, -1):
        (fpp, fpv, fvv), (ppp, ppv, pvv) = filt[t], pred[t + 1]
        det = ppp * pvv - ppv * ppv
        a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv  # C F1'
        g00 = (a00 * pvv - a01 * ppv) / det
        g01 = (a01 * ppp - a00 * ppv) / det
        g10 = (a10 * pvv - a11 * ppv) / det
        g11 = (a11 * ppp - a10 * ppv) / det
        d00, d01, d11 = spp - ppp, spv - ppv, svv - pvv
        h00, h01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
        h10, h11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
        spp, spv, svv = fpp + h00 * g00 + h01 * g01, fpv + h00 * g10 + h01 * g11, fvv + h10 * g10 + h11 * g11
        out[t] = spp
    return out


def _escort_blocks(P_E, T):
    """Every escort's (2, T) positions: a list as given, or the blocks of a (2, B*T) matrix."""
    if isinstance(P_E, (list, tuple)):
        return list(P_E)
    if P_E.shape[1] % T:
        raise ValueError(f"P_E must have B*T columns (T = {T}), got {P_E.shape[1]}")
    return [P_E[:, b * T:(b + 1) * T] for b in range(P_E.shape[1] // T)]


def moving_looks_expr(P_E, mean_t, T, R_S, sharpness, indicator="smooth"):
    """The planned looks (N, T) of every escort's poses against the moving means: look
    (i, t) sums the range indicator of each escort's pose at step t against object i's
    mean at step t (:func:`escortopt.motion.look_counts`, summed over the escorts).  P_E: a
    list of (2, T) per escort, or (2, B*T); mean_t (2, N*T)."""
    N = mean_t.shape[1] // T
    blocks = _escort_blocks(P_E, T)
    rows = []
    for i in range(N):
        row = []
        for t in range(T):
            c = 0
            for P in blocks:
                c += _indicator(ca.sumsqr(P[:, t] - mean_t[:, t * N + i]), R_S, sharpness, indicator)
            row.append(c)
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows) if rows else SX(0, T)


def moving_predicted_variance_expr(looks, C, dt, q, sigma):
    """The escorts' predicted position variance (N, T) of a moving belief given the planned
    looks (N, T) (:func:`moving_looks_expr`): :func:`smoothed_variance_expr` per object
    (:func:`escortopt.motion.predicted_variance`)."""
    N, T = looks.shape
    rows = [ca.horzcat(*smoothed_variance_expr([C[0, i], C[1, i], C[2, i]], [looks[i, t] for t in range(T)], dt, q,
                                               sigma**2)) for i in range(N)]
    return ca.vertcat(*rows) if rows else SX(0, T)


def moving_escort_reward_expr(method: str, P_E, X_A, mean_t, var_t, C, dt, q, R_S, sigma, P_O, r_O, sharpness,
                              indicator="smooth"):
    """An escort reward on a moving belief (SPEC 8; :class:`escortopt.rewards.MovingEscortScorer`):
    the looks of every escort's planned poses against the moving means (P_E a list of
    (2, T) per escort, or (2, B*T)), the forward-backward predicted variance of each
    object, then SI / SE summed over the PAs' trajectories ``X_A`` (a list of (2, T)), the
    time-indexed avoid term under it against the track's ``var_t``; or MI-UCB, the log
    ratio of the position variance at the horizon's end, sum_i log(var_t[i, T] / var'_T,i)."""
    _check_method(method)
    N, T = var_t.shape
    looks = moving_looks_expr(P_E, mean_t, T, R_S, sharpness, indicator)
    var_pred = moving_predicted_variance_expr(looks, C, dt, q, sigma)
    if not escort_method(method).satisfaction:
        if method not in _INFORMATION_EXPRS:
            raise not_implemented(method, "CasADi information", _INFORMATION_EXPRS)
        return ca.sum1(ca.log(var_t[:, T - 1] / var_pred[:, T - 1])) if N else SX(0)
    total = ca.SX(0)
    for X in X_A:
        lp_cur = _log_avoid_moving_expr(X, mean_t, var_t, P_O, r_O)
        lp_pred = _log_avoid_moving_expr(X, mean_t, var_pred, P_O, r_O)
        total += _satisfaction_expr(method, lp_cur, lp_pred)
    return total


@cache
def track(T: int, N: int) -> ca.Function:
    """A motion-aware belief predicted 1..T steps ahead with no look: mean_t (2, N*T), var_t (N, T)."""
    mu, vel, C, dt, q = SX.sym("mean", 2, N), SX.sym("velocity", 2, N), SX.sym("C", 3, N), SX.sym("dt"), SX.sym("q")
    mean_t, var_t = track_expr(mu, vel, C, T, dt, q)
    return ca.Function("track", [mu, vel, C, dt, q], [mean_t, var_t], ["mean", "velocity", "C", "dt", "q"],
                       ["mean_t", "var_t"])


@cache
def log_avoid_moving(T: int, N: int) -> ca.Function:
    """Closed-form log P_avoid(X | moving belief): the time-indexed means and variances."""
    X, mt, vt, p_o, r_o = SX.sym("X", 2, T), SX.sym("mean_t", 2, N * T), SX.sym("var_t", N, T), SX.sym("P_O"), \
        SX.sym("r_O")
    return ca.Function("log_avoid_moving", [X, mt, vt, p_o, r_o], [_log_avoid_moving_expr(X, mt, vt, p_o, r_o)],
                       ["X", "mean_t", "var_t", "P_O", "r_O"], ["log_p_avoid"])


@cache
def pa_reward_moving(T: int, N: int) -> ca.Function:
    """R_A of a unicycle PA on a moving belief (closed form): :func:`pa_reward` with the
    time-indexed ``mean_t``, ``var_t`` in place of ``mean``, ``variance``."""
    x0, U, mt, vt, goal = SX.sym("x0", 3), SX.sym("U", T), SX.sym("mean_t", 2, N * T), SX.sym("var_t", N, T), \
        SX.sym("goal", 2)
    v, dt, u_max, p_o, r_o, r_d = (SX.sym(n) for n in ("speed", "dt", "u_max", "P_O", "r_O", "r_D"))
    X = _rollout_expr(x0, U, v, dt, u_max)[:2, 1:]
    return ca.Function("pa_reward_moving", [x0, U, mt, vt, goal, v, dt, u_max, p_o, r_o, r_d],
                       [pa_reward_moving_expr(X, mt, vt, goal, p_o, r_o, r_d)],
                       ["x0", "U", "mean_t", "var_t", "goal", "speed", "dt", "u_max", "P_O", "r_O", "r_D"],
                       ["reward"])


@cache
def smoothed_variance(T: int) -> ca.Function:
    """One object's position variance at steps 1..T given its looks per step: the forward
    Kalman filter and backward RTS pass on its C (:func:`smoothed_variance_expr`)."""
    C, n, dt, q, sigma = SX.sym("C", 3), SX.sym("counts", T), SX.sym("dt"), SX.sym("q"), SX.sym("sigma")
    out = smoothed_variance_expr([C[0], C[1], C[2]], [n[t] for t in range(T)], dt, q, sigma**2)
    return ca.Function("smoothed_variance", [C, n, dt, q, sigma], [ca.vertcat(*out)],
                       ["C", "counts", "dt", "q", "sigma"], ["variance"])


def _moving_escort_syms(T, N, B):
    return dict(x0_E=SX.sym("x0_E", 3, B), U_E=SX.sym("U_E", T, B), mean_t=SX.sym("mean_t", 2, N * T),
                var_t=SX.sym("var_t", N, T), C=SX.sym("C", 3, N), speed=SX.sym("speed"), dt=SX.sym("dt"),
                u_max=SX.sym("u_max"), q=SX.sym("q"), R_S=SX.sym("R_S"), sigma=SX.sym("sigma"))


def _moving_escort_reward(name, method, T, N, B, indicator, satisfaction):
    s = _moving_escort_syms(T, N, B)
    k = SX.sym("sharpness")
    P = [_rollout_expr(s["x0_E"][:, b], s["U_E"][:, b], s["speed"], s["dt"], s["u_max"])[:2, 1:] for b in range(B)]
    head, tail = {}, {}
    if satisfaction:
        head, tail = {"X_A": SX.sym("X_A", 2, T)}, {"P_O": SX.sym("P_O"), "r_O": SX.sym("r_O")}
    reward = moving_escort_reward_expr(method, P, list(head.values()), s["mean_t"], s["var_t"], s["C"], s["dt"],
                                       s["q"], s["R_S"], s["sigma"], tail.get("P_O"), tail.get("r_O"), k, indicator)
    syms = {**head, **s, **tail, "sharpness": k}
    return ca.Function(name, list(syms.values()), [reward], list(syms), ["reward"])


@cache
def mi_ucb_reward_moving(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """MI-UCB on a moving belief: sum_i log(var_t[i, T] / var'_T,i) of the escorts' joint plan."""
    return _moving_escort_reward("mi_ucb_reward_moving", MI_UCB, T, N, B, indicator, False)


@cache
def si_reward_moving(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """SI on a moving belief for one PA trajectory X_A (2, T)."""
    return _moving_escort_reward("si_reward_moving", SI, T, N, B, indicator, True)


@cache
def se_reward_moving(T: int, N: int, B: int, indicator: str = "hard") -> ca.Function:
    """SE on a moving belief for one PA trajectory X_A (2, T)."""
    return _moving_escort_reward("se_reward_moving", SE, T, N, B, indicator, True)
