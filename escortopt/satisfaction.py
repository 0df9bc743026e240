"""Probability of satisfying the reach-avoid task (docs/model.md), batched in numpy.

For a PA trajectory ``X = (x_1..x_T)`` and KNOWN objects::

    P_avoid(x, o) = 1 - P_O exp(-|x - o|^2 / (2 r_O^2))
    P_reach(x)    = exp(-|x - d|^2 / (2 r_D^2))          (unnormalised)

Under the belief ``o_i ~ N(mu_i, s_i^2 I)`` one avoid term has the closed form
(:func:`expected_avoid`)::

    E[P_avoid(x, o_i)] = 1 - P_O r_O^2/(r_O^2 + s_i^2) exp(-|x - mu_i|^2 / (2 (r_O^2 + s_i^2)))

The *closed-form* trajectory estimate multiplies these over tau and i (the paper); it
treats one object's factors at different times as independent, which they are not.
The *exact* estimator (:func:`log_avoid_exact`) integrates each object's product over
tau jointly with tensor Gauss-Hermite quadrature over ``o_i``: exact as the number of
points grows.  All functions return LOG probabilities summed over time and objects.

Shapes: ``P``: (..., T, 2) trajectory positions; ``mean``: (N, 2); ``var``: (N,) or
broadcastable to (..., N).  The CasADi twins are in :mod:`escortopt.symbolic`.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from scipy.special import logsumexp


def expected_avoid(x: np.ndarray, mean: np.ndarray, var, p_obstacle: float, r_obj: float):
    """E over o ~ N(mean, var I) of P_avoid(x, o). x, mean: (..., 2); var: (...)."""
    b = r_obj**2 + np.asarray(var, dtype=float)
    d2 = ((np.asarray(x) - np.asarray(mean)) ** 2).sum(-1)
    return 1.0 - p_obstacle * (r_obj**2 / b) * np.exp(-0.5 * d2 / b)


def avoid_known(x: np.ndarray, obj: np.ndarray, p_obstacle: float, r_obj: float):
    """P_avoid(x, o) for a known object. x, obj: (..., 2)."""
    d2 = ((np.asarray(x) - np.asarray(obj)) ** 2).sum(-1)
    return 1.0 - p_obstacle * np.exp(-0.5 * d2 / r_obj**2)


def sq_dist(P: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Squared distances from every trajectory point to every mean. (..., T, 2), (N, 2) -> (..., T, N)."""
    d2 = P[..., :, None, 0] - mean[:, 0]
    d2 *= d2
    dy = P[..., :, None, 1] - mean[:, 1]
    dy *= dy
    d2 += dy
    return d2


def log_avoid_terms(d2: np.ndarray, var, p_obstacle: float, r_obj: float, *, overwrite: bool = False) -> np.ndarray:
    """Per-object closed-form log avoid summed over time: (..., T, N), var (..., N) -> (..., N).

    With ``overwrite`` the work is done in place in ``d2`` (no temporary arrays).
    """
    b = r_obj**2 + np.asarray(var, dtype=float)
    amp = (-p_obstacle * r_obj**2) / b
    inv = -0.5 / b
    t = d2 if overwrite else d2.copy()
    t *= inv[..., None, :]
    np.exp(t, out=t)
    t *= amp[..., None, :]
    np.log1p(t, out=t)
    return t.sum(-2)


def log_avoid_closed(P: np.ndarray, mean: np.ndarray, var, p_obstacle: float, r_obj: float) -> np.ndarray:
    """Closed-form log P_avoid(X | belief) = sum_tau sum_i log E[P_avoid]. -> (...)."""
    if len(mean) == 0:
        return np.zeros(P.shape[:-2])
    var = np.broadcast_to(np.asarray(var, dtype=float), (*P.shape[:-2], len(mean)))
    return log_avoid_terms(sq_dist(P, mean), var, p_obstacle, r_obj, overwrite=True).sum(-1)


@cache
def gauss_hermite_2d(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (n*n, 2) and log weights (n*n,) for E over z ~ N(0, I_2) of f(z)."""
    z, w = np.polynomial.hermite_e.hermegauss(n)  # probabilists': weight exp(-z^2/2)
    w = w / w.sum()
    Z = np.stack(np.meshgrid(z, z, indexing="ij"), -1).reshape(-1, 2)
    W = np.outer(w, w).reshape(-1)
    return Z, np.log(W)


def log_avoid_exact(P: np.ndarray, mean: np.ndarray, var, p_obstacle: float, r_obj: float,
                    points: int = 6) -> np.ndarray:
    """log E_O[prod_tau prod_i P_avoid(x_tau, o_i)] with o_i ~ N(mean_i, var_i I) independent.

    Each object's product over time is integrated jointly (Gauss-Hermite, ``points`` per
    axis), so the result is exact in the limit of many points.  P: (..., T, 2) -> (...).
    """
    if len(mean) == 0:
        return np.zeros(P.shape[:-2])
    Z, logw = gauss_hermite_2d(points)
    std = np.sqrt(np.broadcast_to(np.asarray(var, dtype=float), (*P.shape[:-2], len(mean))))
    nodes = mean[:, None, :] + std[..., None, None] * Z  # (..., N, J, 2)
    dx = P[..., :, None, None, 0] - nodes[..., None, :, :, 0]  # (..., T, N, J)
    dy = P[..., :, None, None, 1] - nodes[..., None, :, :, 1]
    log_f = np.log1p(-p_obstacle * np.exp(-0.5 * (dx * dx + dy * dy) / r_obj**2)).sum(-3)
    return logsumexp(log_f + logw, axis=-1).sum(-1)


def exact_nodes(mean: np.ndarray, cov: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Gauss-Hermite nodes (N, J, 2) of full-covariance beliefs: mean_i + L_i z_j with
    L_i the Cholesky factor of cov_i (N, 2, 2) and Z (J, 2) the standard nodes."""
    cov = np.asarray(cov, dtype=float)
    l11 = np.sqrt(np.maximum(cov[:, 0, 0], 0.0))
    l21 = np.where(l11 > 0, cov[:, 1, 0] / np.where(l11 > 0, l11, 1.0), 0.0)
    l22 = np.sqrt(np.maximum(cov[:, 1, 1] - l21 * l21, 0.0))
    x = mean[:, None, 0] + l11[:, None] * Z[None, :, 0]
    y = mean[:, None, 1] + l21[:, None] * Z[None, :, 0] + l22[:, None] * Z[None, :, 1]
    return np.stack([x, y], -1)


def log_avoid_at_nodes(P: np.ndarray, nodes: np.ndarray, logw: np.ndarray, p_obstacle: float,
                       r_obj: float) -> np.ndarray:
    """The exact estimator on given per-object nodes (N, J, 2) (:func:`exact_nodes`): for
    a full-covariance belief what :func:`log_avoid_exact` is for an isotropic one, and
    equal to it for cov = var I.  P: (..., T, 2) -> (...)."""
    if len(nodes) == 0:
        return np.zeros(P.shape[:-2])
    dx = P[..., :, None, None, 0] - nodes[..., 0]  # (..., T, N, J)
    dy = P[..., :, None, None, 1] - nodes[..., 1]
    log_f = np.log1p(-p_obstacle * np.exp(-0.5 * (dx * dx + dy * dy) / r_obj**2)).sum(-3)
    return logsumexp(log_f + logw, axis=-1).sum(-1)


def log_avoid_known(P: np.ndarray, objects: np.ndarray, p_obstacle: float, r_obj: float) -> np.ndarray:
    """log P_avoid(X | O) for known objects: the task model's own value. -> (...)."""
    if len(objects) == 0:
        return np.zeros(P.shape[:-2])
    return np.log1p(-p_obstacle * np.exp(-0.5 * sq_dist(P, objects) / r_obj**2)).sum((-1, -2))


def log_reach(P: np.ndarray, goal, r_goal: float) -> np.ndarray:
    """log P_reach(X) = -sum_tau |x_tau - d|^2 / (2 r_D^2). (..., T, 2) -> (...)."""
    return -0.5 * ((P - np.asarray(goal)) ** 2).sum((-1, -2)) / r_goal**2


def log_avoid(P: np.ndarray, mean: np.ndarray, var, p_obstacle: float, r_obj: float,
              estimator: str = "closed", points: int = 6) -> np.ndarray:
    """Dispatch on the estimator name: 'closed' or 'exact'."""
    if estimator == "closed":
        return log_avoid_closed(P, mean, var, p_obstacle, r_obj)
    if estimator == "exact":
        return log_avoid_exact(P, mean, var, p_obstacle, r_obj, points)
    raise ValueError(f"estimator must be 'closed' or 'exact', got {estimator!r}")
