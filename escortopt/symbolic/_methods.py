"""Each escort method's CasADi formula, the tables the escort rewards read.

:data:`_INFORMATION_EXPRS` holds the information methods (no PAs: ``f(info, info_pred)``),
:data:`_SATISFACTION_EXPRS` the satisfaction ones (one PA: ``f(log P_avoid | current,
log P_avoid | predicted)``); a new method enters here (docs/extending.md).
"""

from __future__ import annotations

import casadi as ca

from ..methods import MI_UCB, SE, SI, escort_method, not_implemented
from ._common import _entropy_expr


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
