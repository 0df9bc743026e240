"""Moving objects (docs/model.md, Moving objects): the twins of :mod:`escortopt.motion`.

The ``_moving`` functions take a motion-aware belief: ``mean_t`` (2, N*T) holds the
predicted means at steps 1..T ahead (step t's in columns (t-1)*N .. t*N - 1), ``var_t``
(N, T) the position variances (column t-1 step t's; motion.track's (T, N, 2) and (T, N)),
:func:`track_values` turns a :class:`escortopt.motion.Track` into them, and ``C`` (3, N) is
each object's (c_pp, c_pv, c_vv) now.  The PA's avoid term is the closed form indexed by
time; the escorts' looks compare each escort's pose at step t with the mean at step t (the
same indicator as the static rewards), and their predicted variance is
:func:`smoothed_variance_expr`, the forward Kalman filter and backward RTS pass on C
written out.  MI-UCB's gain is the log ratio at the horizon's end.  The expression
builders :func:`pa_reward_moving_expr` and :func:`moving_escort_reward_expr` compose with
any robot model's rollout (tests/test_moving_symbolic.py: numpy = CasADi to 1e-9).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from ..methods import MI_UCB, SE, SI, escort_method, not_implemented
from ..motion import OU_SERIES_BELOW
from ._common import SX, _indicator, _log_reach_expr, _rollout_expr
from ._methods import _INFORMATION_EXPRS, _check_method, _satisfaction_expr


def track_values(tr) -> tuple[np.ndarray, np.ndarray]:
    """An :class:`escortopt.motion.Track` as the moving functions' ``mean_t`` (2, N*T) and
    ``var_t`` (N, T)."""
    T, N = tr.var.shape
    return np.asarray(tr.mean, dtype=float).reshape(T * N, 2).T, np.asarray(tr.var, dtype=float).T


def track_expr(mean, velocity, C, T, dt, q, a=0):
    """:func:`escortopt.motion.track`: mean, velocity (2, N), C (3, N) -> mean_t (2, N*T),
    var_t (N, T) at steps 1..T ahead (``a`` > 0: the integrated Ornstein-Uhlenbeck model,
    each t-step prediction one exact step of t dt)."""
    N = mean.shape[1]
    means, var = [], []
    for t in range(1, T + 1):
        tt = dt * t
        if _is_zero(a):
            means.append(mean + tt * velocity)
            var.append((C[0, :] + 2 * tt * C[1, :] + tt * tt * C[2, :] + q * tt**3 / 3).T)
            continue
        f01, _, q00, _, _ = transition_expr(tt, q, a)
        means.append(mean + f01 * velocity)
        var.append((C[0, :] + 2 * f01 * C[1, :] + f01 * f01 * C[2, :] + q00).T)
    return ca.horzcat(*means) if N else SX(2, 0), ca.horzcat(*var) if N else SX(0, T)


def _is_zero(a) -> bool:
    """Whether ``a`` is the number 0 (the constant-velocity model's own expressions)."""
    return isinstance(a, (int, float)) and a == 0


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
    """R_A of PA positions X (2, T) on a moving belief (closed form; docs/model.md, Moving objects): the time-indexed
    log P_avoid + log P_reach (:func:`escortopt.motion.pa_reward_moving`)."""
    return _log_avoid_moving_expr(X, mean_t, var_t, P_O, r_O) + _log_reach_expr(X, goal, r_D)


def smoothed_variance_expr(C0, counts, dt, q, noise_var, a=0):
    """:func:`escortopt.motion.smoothed_variance` of one object: C0 its (c_pp, c_pv, c_vv)
    now (3 expressions), counts its T looks per step (a list; fractional with the smooth
    indicator) -> the T smoothed position variances (a list): a forward Kalman filter on C
    and a backward Rauch-Tung-Striebel pass.  The gain is written ``n c_pp / (n c_pp +
    sigma^2)``, the numpy form ``c_pp / (c_pp + sigma^2 / n)`` without the division by n,
    so that a count of 0 is no measurement and the expression is smooth through it.  ``a``:
    the integrated Ornstein-Uhlenbeck model (:func:`transition_expr`), 0 the constant-velocity one."""
    pp, pv, vv = C0[0], C0[1], C0[2]
    qa, qb, qc = q * dt**3 / 3, q * dt * dt / 2, q * dt
    ou = not _is_zero(a)
    step = transition_expr(dt, q, a)
    f01, f11 = step[0], step[1]
    pred, filt = [], []
    for n in counts:
        if ou:
            pp, pv, vv = _predict((pp, pv, vv), step)
        else:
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
        if ou:
            a00, a01, a10, a11 = fpp + f01 * fpv, f11 * fpv, fpv + f01 * fvv, f11 * fvv  # C F1'
        else:
            a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv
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


def moving_predicted_variance_expr(looks, C, dt, q, sigma, a=0):
    """The escorts' predicted position variance (N, T) of a moving belief given the planned
    looks (N, T) (:func:`moving_looks_expr`): :func:`smoothed_variance_expr` per object
    (:func:`escortopt.motion.predicted_variance`)."""
    N, T = looks.shape
    rows = [ca.horzcat(*smoothed_variance_expr([C[0, i], C[1, i], C[2, i]], [looks[i, t] for t in range(T)], dt, q,
                                               sigma**2, a)) for i in range(N)]
    return ca.vertcat(*rows) if rows else SX(0, T)


def transition_expr(dt, q, a=0):
    """The exact one-step transition (f01, f11, q00, q01, q11) of the per-axis model
    (:func:`escortopt.motion.ou_transition`): constant velocity for ``a`` the number 0; else
    the integrated Ornstein-Uhlenbeck step, with the constant-velocity one where a = 0 and
    q00's series where a dt < OU_SERIES_BELOW (both branches finite for every a >= 0)."""
    cv = (dt, 1, q * dt**3 / 3, q * dt * dt / 2, q * dt)
    if _is_zero(a):
        return cv
    zero = a == 0
    a_s = ca.if_else(zero, 1, a)  # a safe divisor (the branch is not taken at a = 0)
    x = a_s * dt
    u, w = -ca.expm1(-x), -ca.expm1(-2 * x)
    series = q * dt**3 * (1 / 3 - x / 4 + 7 * x * x / 60 - x**3 / 24 + 31 * x**4 / 2520)
    closed = q * (dt - 2 * u / a_s + w / (2 * a_s)) / (a_s * a_s)
    ou = (u / a_s, ca.exp(-x), ca.if_else(x < OU_SERIES_BELOW, series, closed), q * u * u / (2 * a_s * a_s),
          q * w / (2 * a_s))
    return tuple(ca.if_else(zero, c, o) for c, o in zip(cv, ou, strict=True))


def _predict(c, f):
    f01, f11, q00, q01, q11 = f
    pp, pv, vv = c
    return pp + 2 * f01 * pv + f01 * f01 * vv + q00, f11 * pv + f01 * f11 * vv + q01, f11 * f11 * vv + q11


def causal_variance_expr(C0, counts, dt, q, noise_var, lead=0, a=0):
    """:func:`escortopt.credit.causal_variance` of one object: C0 (3 expressions) now, counts
    its T looks per step (a list) -> the T causal position variances (a list): the filter
    over the looks, its C at step t - lead predicted lead steps on (the gain written as in
    :func:`smoothed_variance_expr`, smooth through a count of 0)."""
    T = len(counts)
    step, ahead = transition_expr(dt, q, a), transition_expr(lead * dt, q, a)
    c, filt = tuple(C0), []
    for n in counts[: T - lead]:
        pp, pv, vv = _predict(c, step)
        S = n * pp + noise_var
        kp, kv = n * pp / S, n * pv / S
        c = (pp - kp * pp, pv - kp * pv, vv - kv * pv)
        filt.append(c)
    return [_predict(tuple(C0), transition_expr((t + 1) * dt, q, a))[0] if t < lead
            else (_predict(filt[t - lead], ahead) if lead else filt[t])[0] for t in range(T)]


def moving_causal_variance_expr(looks, C, dt, q, sigma, lead=0, a=0):
    """The causal position variance (N, T) given the planned looks (N, T):
    :func:`causal_variance_expr` per object."""
    N, T = looks.shape
    rows = [ca.horzcat(*causal_variance_expr([C[0, i], C[1, i], C[2, i]], [looks[i, t] for t in range(T)], dt, q,
                                             sigma**2, lead, a)) for i in range(N)]
    return ca.vertcat(*rows) if rows else SX(0, T)


def moving_escort_reward_expr(method: str, P_E, X_A, mean_t, var_t, C, dt, q, R_S, sigma, P_O, r_O, sharpness,
                              indicator="smooth", credit="smoothed", lead=0, a=0):
    """An escort reward on a moving belief (docs/model.md; :class:`escortopt.rewards.MovingEscortScorer`):
    the looks of every escort's planned poses against the moving means (P_E a list of
    (2, T) per escort, or (2, B*T)), the forward-backward predicted variance of each
    object, then SI / SE summed over the PAs' trajectories ``X_A`` (a list of (2, T)), the
    time-indexed avoid term under it against the track's ``var_t``; or MI-UCB, the log
    ratio of the position variance at the horizon's end, sum_i log(var_t[i, T] / var'_T,i).
    ``credit = 'causal'``: the causal variance with ``lead`` (:func:`moving_causal_variance_expr`)
    in place of the smoothed one; ``a``: the belief's Ornstein-Uhlenbeck rate (0: constant velocity)."""
    _check_method(method)
    N, T = var_t.shape
    looks = moving_looks_expr(P_E, mean_t, T, R_S, sharpness, indicator)
    if credit == "causal":
        var_pred = moving_causal_variance_expr(looks, C, dt, q, sigma, lead, a)
    else:
        var_pred = moving_predicted_variance_expr(looks, C, dt, q, sigma, a)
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
    """A motion-aware belief predicted 1..T steps ahead with no look: mean_t (2, N*T), var_t (N, T)
    (``a``: the Ornstein-Uhlenbeck rate, 0 for constant velocity)."""
    mu, vel, C, dt, q = SX.sym("mean", 2, N), SX.sym("velocity", 2, N), SX.sym("C", 3, N), SX.sym("dt"), SX.sym("q")
    a = SX.sym("a")
    mean_t, var_t = track_expr(mu, vel, C, T, dt, q, a)
    return ca.Function("track", [mu, vel, C, dt, q, a], [mean_t, var_t], ["mean", "velocity", "C", "dt", "q", "a"],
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
    a = SX.sym("a")
    out = smoothed_variance_expr([C[0], C[1], C[2]], [n[t] for t in range(T)], dt, q, sigma**2, a)
    return ca.Function("smoothed_variance", [C, n, dt, q, sigma, a], [ca.vertcat(*out)],
                       ["C", "counts", "dt", "q", "sigma", "a"], ["variance"])


@cache
def causal_variance(T: int, lead: int = 0) -> ca.Function:
    """One object's causal position variance at steps 1..T given its looks, with ``lead``
    (:func:`causal_variance_expr`)."""
    C, n, dt, q, sigma = SX.sym("C", 3), SX.sym("counts", T), SX.sym("dt"), SX.sym("q"), SX.sym("sigma")
    a = SX.sym("a")
    out = causal_variance_expr([C[0], C[1], C[2]], [n[t] for t in range(T)], dt, q, sigma**2, lead, a)
    return ca.Function("causal_variance", [C, n, dt, q, sigma, a], [ca.vertcat(*out)],
                       ["C", "counts", "dt", "q", "sigma", "a"], ["variance"])


@cache
def counted_variance(T: int, N: int, B: int, lead: int = 0) -> ca.Function:
    """var_t (N, T) of a PA that counts on B unicycle escorts: the causal variance (with
    ``lead``) of their planned looks (smooth indicator), for pa_reward_moving's var_t."""
    s = _moving_escort_syms(T, N, B)
    k, a = SX.sym("sharpness"), SX.sym("a")
    P = [_rollout_expr(s["x0_E"][:, b], s["U_E"][:, b], s["speed"], s["dt"], s["u_max"])[:2, 1:] for b in range(B)]
    looks = moving_looks_expr(P, s["mean_t"], T, s["R_S"], k)
    var = moving_causal_variance_expr(looks, s["C"], s["dt"], s["q"], s["sigma"], lead, a)
    names = ["x0_E", "U_E", "mean_t", "C", "speed", "dt", "u_max", "q", "R_S", "sigma"]
    syms = {**{n: s[n] for n in names}, "sharpness": k, "a": a}
    return ca.Function("counted_variance", list(syms.values()), [var], list(syms), ["var_t"])


def _moving_escort_syms(T, N, B):
    return dict(x0_E=SX.sym("x0_E", 3, B), U_E=SX.sym("U_E", T, B), mean_t=SX.sym("mean_t", 2, N * T),
                var_t=SX.sym("var_t", N, T), C=SX.sym("C", 3, N), speed=SX.sym("speed"), dt=SX.sym("dt"),
                u_max=SX.sym("u_max"), q=SX.sym("q"), R_S=SX.sym("R_S"), sigma=SX.sym("sigma"))


def _suffix(credit: str) -> str:
    """A causal-credit reward function's name suffix."""
    return "_causal" if credit == "causal" else ""


def _moving_escort_reward(name, method, T, N, B, indicator, satisfaction, credit="smoothed", lead=0):
    s = _moving_escort_syms(T, N, B)
    k, a = SX.sym("sharpness"), SX.sym("a")
    P = [_rollout_expr(s["x0_E"][:, b], s["U_E"][:, b], s["speed"], s["dt"], s["u_max"])[:2, 1:] for b in range(B)]
    head, tail = {}, {}
    if satisfaction:
        head, tail = {"X_A": SX.sym("X_A", 2, T)}, {"P_O": SX.sym("P_O"), "r_O": SX.sym("r_O")}
    reward = moving_escort_reward_expr(method, P, list(head.values()), s["mean_t"], s["var_t"], s["C"], s["dt"],
                                       s["q"], s["R_S"], s["sigma"], tail.get("P_O"), tail.get("r_O"), k, indicator,
                                       credit, lead, a)
    syms = {**head, **s, **tail, "sharpness": k, "a": a}
    return ca.Function(name, list(syms.values()), [reward], list(syms), ["reward"])


@cache
def mi_ucb_reward_moving(T: int, N: int, B: int, indicator: str = "hard", credit: str = "smoothed",
                     lead: int = 0) -> ca.Function:
    """MI-UCB on a moving belief: sum_i log(var_t[i, T] / var'_T,i) of the escorts' joint plan."""
    return _moving_escort_reward("mi_ucb_reward_moving" + _suffix(credit), MI_UCB, T, N, B, indicator, False, credit,
                                 lead)


@cache
def si_reward_moving(T: int, N: int, B: int, indicator: str = "hard", credit: str = "smoothed",
                     lead: int = 0) -> ca.Function:
    """SI on a moving belief for one PA trajectory X_A (2, T)."""
    return _moving_escort_reward("si_reward_moving" + _suffix(credit), SI, T, N, B, indicator, True, credit, lead)


@cache
def se_reward_moving(T: int, N: int, B: int, indicator: str = "hard", credit: str = "smoothed",
                     lead: int = 0) -> ca.Function:
    """SE on a moving belief for one PA trajectory X_A (2, T)."""
    return _moving_escort_reward("se_reward_moving" + _suffix(credit), SE, T, N, B, indicator, True, credit, lead)
