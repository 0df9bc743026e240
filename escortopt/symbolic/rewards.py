"""The escorts' rewards (MI-UCB, SI, SE) of a static belief, their in-range prediction of
the information, and the binary entropy SE is built on.

``indicator`` is ``'hard'`` (the reference: 1 if the distance to the mean is below R_S)
or ``'smooth'`` for gradient solvers: ``logistic(sharpness * (R_S^2 - d^2) / (2 R_S))``,
which is ``logistic(sharpness * (R_S - d))`` to first order at the range edge
(``sharpness`` in 1/m; the hard functions ignore it).  :func:`escort_reward_expr` composes
with any robot model's rollout and takes either prediction: the in-range count at the
belief mean, or the detection-aware one of :mod:`escortopt.symbolic.detection`.  The numpy
twins are in :mod:`escortopt.belief` and :mod:`escortopt.rewards`.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from ..methods import MI_UCB, SE, SI, escort_method
from ._common import SX, _entropy_expr, _indicator, _log_avoid_expr, _rollout_expr
from ._methods import _check_method, _information_expr, _satisfaction_expr
from .detection import detection_info_expr


def _make_binary_entropy() -> ca.Function:
    lp = SX.sym("log_p")
    return ca.Function("binary_entropy", [lp], [_entropy_expr(lp)], ["log_p"], ["h"])


binary_entropy = _make_binary_entropy()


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
    MI-UCB).  Any robot model's rollout composes with it (:mod:`escortopt.solvers.symbolic_reward`);
    the ``*_reward`` functions below are it composed with the unicycle's.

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
