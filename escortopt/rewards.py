"""Rewards of the coordinated escort problem (maximised everywhere), batched in numpy.

* PA:      R_A = log P_avoid(X_A | belief) + log P_reach(X_A)
* SI:      sum over PAs of P_avoid(X_A | predicted) - P_avoid(X_A | current)
* SE:      sum over PAs of h(P_avoid(X_A | current)) - h(P_avoid(X_A | predicted))
* MI-UCB:  sum_i log(info'_i / info_i)  (= 1/2 log det Lambda' - 1/2 log det Lambda)

``predicted`` is the belief after the planned escort trajectories: same mean, info
raised by sigma^-2 per planned pose within range of the MEAN.  The batched forms take K
samples at once: a PA trajectory sample, and the escorts' joint sample, per row.

:class:`EscortScorer` is the sampler's hot path: everything that does not depend on the
escort's own controls (the PA samples' distances to the means, their current avoid
terms, the other escorts' visit counts) is computed once when it is built; a call
then costs one visit count and one avoid evaluation of the K pairs.
"""

from __future__ import annotations

import numpy as np

from . import kernels, prediction
from . import satisfaction as sat
from .belief import Belief, visit_counts
from .methods import MI_UCB, SE, SI, escort_method, not_implemented


def binary_entropy_from_log(log_p: np.ndarray) -> np.ndarray:
    """h(p) = -p log p - (1-p) log(1-p) from log p, accurate at p -> 0 and p -> 1 (nats).

    ``log(1-p)`` is ``log1p(-p)`` for p < 1/2 (no rounding of 1-p to 1 for tiny p) and
    ``log(-expm1(log p))`` above (no cancellation in 1-p for p near 1).
    """
    log_p = np.minimum(np.asarray(log_p, dtype=float), 0.0)
    p = np.exp(log_p)
    small = p < 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(small, 1.0 - p, -np.expm1(log_p))
        log_q = np.where(small, np.log1p(-p), np.log(q))
        a = np.where(p > 0, p * log_p, 0.0)
        b = np.where(q > 0, q * log_q, 0.0)
    return -(a + b)


def pa_reward(P: np.ndarray, belief: Belief, goal, p_obstacle: float, r_obj: float, r_goal: float,
              estimator: str = "closed", points: int = 6) -> np.ndarray:
    """R_A for trajectory positions P: (..., T, 2) -> (...)."""
    return (sat.log_avoid(P, belief.mean, belief.variance, p_obstacle, r_obj, estimator, points)
            + sat.log_reach(P, goal, r_goal))


def escort_reward(method: str, pa_P: np.ndarray, belief: Belief, info_pred: np.ndarray,
                  p_obstacle: float, r_obj: float, estimator: str = "closed",
                  points: int = 6) -> np.ndarray:
    """Reference (un-optimised) escort reward.

    pa_P: (K, A, T, 2) PA trajectory samples (A principals); info_pred: (K, N) predicted
    information.  Returns (K,).
    """
    if not escort_method(method).satisfaction:
        return information_reward(method)(belief.info, info_pred)
    term = satisfaction_term(method)
    lp_cur = sat.log_avoid(pa_P, belief.mean, belief.variance, p_obstacle, r_obj, estimator, points)
    lp_pred = sat.log_avoid(pa_P, belief.mean, 1.0 / info_pred[:, None, :], p_obstacle, r_obj,
                            estimator, points)
    return (term(lp_pred) - term(lp_cur)).sum(-1)


def _neg_entropy(log_p: np.ndarray) -> np.ndarray:
    return -binary_entropy_from_log(log_p)


_SATISFACTION_TERMS = {SI: np.exp, SE: _neg_entropy}
"""The numpy satisfaction rewards: a method's reward is the sum over the PAs of
``term(log P_avoid | predicted) - term(log P_avoid | current)`` (SI: P_avoid; SE: minus the
binary entropy h(P_avoid))."""


def satisfaction_term(method: str):
    """The per-PA term (log P_avoid (...) -> (...)) of satisfaction method ``method``; a
    ValueError for a method with no numpy satisfaction reward."""
    name = escort_method(method).name
    if name not in _SATISFACTION_TERMS:
        raise not_implemented(name, "numpy satisfaction", _SATISFACTION_TERMS)
    return _SATISFACTION_TERMS[name]


def _mi_ucb(info: np.ndarray, info_pred: np.ndarray) -> np.ndarray:
    return np.log(info_pred / info).sum(-1)


_INFORMATION_REWARDS = {MI_UCB: _mi_ucb}
"""The numpy information rewards (no PAs): ``f(info (N,), info_pred (..., N)) -> (...)``
(MI-UCB: ``sum_i log(info'_i / info_i)``)."""


def information_reward(method: str):
    """The reward ``f(info, info_pred)`` of information method ``method``; a ValueError for
    a method with no numpy information reward."""
    name = escort_method(method).name
    if name not in _INFORMATION_REWARDS:
        raise not_implemented(name, "numpy information", _INFORMATION_REWARDS)
    return _INFORMATION_REWARDS[name]


class _Avoid:
    """The PA samples' log avoid under the current belief and under predicted information:
    one estimator on one backend (chosen once, by :class:`EscortScorer`)."""

    lp_cur: np.ndarray  # (K, A)

    def predicted(self, info_pred: np.ndarray) -> np.ndarray:
        """log P_avoid (K, A) of every PA sample under info_pred (K, N)."""
        raise NotImplementedError


class _ClosedNumpy(_Avoid):
    """Closed form, numpy: only the (sample, object) pairs whose information changed are
    recomputed; every other pair keeps its current term exactly."""

    def __init__(self, pa_P, belief, p_obstacle, r_obj):
        self.belief, self.p_obstacle, self.r_obj = belief, p_obstacle, r_obj
        d2 = sat.sq_dist(pa_P, belief.mean)  # (K, A, T, N)
        self.terms_cur = sat.log_avoid_terms(d2, belief.variance, p_obstacle, r_obj)  # (K, A, N)
        self.lp_cur = self.terms_cur.sum(-1)
        # (K, N, A, T): one contiguous row of PA distances per (sample, object) pair,
        # so the pairs whose variance changes can be gathered cheaply
        self.d2 = np.ascontiguousarray(d2.transpose(0, 3, 1, 2))

    def predicted(self, info_pred):
        k_idx, i_idx = np.nonzero(info_pred != self.belief.info)
        lp = self.lp_cur.copy()
        if len(k_idx) == 0:
            return lp
        b = self.r_obj**2 + 1.0 / info_pred[k_idx, i_idx]
        t = self.d2[k_idx, i_idx]  # (M, A, T) gathered copy
        t *= (-0.5 / b)[:, None, None]
        np.exp(t, out=t)
        t *= ((-self.p_obstacle * self.r_obj**2) / b)[:, None, None]
        np.log1p(t, out=t)
        delta = t.sum(-1) - self.terms_cur[k_idx, :, i_idx]  # (M, A)
        K = lp.shape[0]
        for a in range(lp.shape[1]):
            lp[:, a] += np.bincount(k_idx, weights=delta[:, a], minlength=K)
        return lp


class _ExactNumpy(_Avoid):
    """Gauss-Hermite over each object's position, numpy."""

    def __init__(self, pa_P, belief, p_obstacle, r_obj, points):
        self.args = (pa_P, belief.mean, p_obstacle, r_obj)
        self.points = points
        self.lp_cur = sat.log_avoid_exact(pa_P, belief.mean, belief.variance, p_obstacle, r_obj, points)

    def predicted(self, info_pred):
        pa_P, mean, p_obstacle, r_obj = self.args
        return sat.log_avoid_exact(pa_P, mean, 1.0 / info_pred[:, None, :], p_obstacle, r_obj, self.points)


class _ExactKernel(_Avoid):
    """Gauss-Hermite, compiled: unchanged pairs reuse their current terms."""

    def __init__(self, pa_P, belief, p_obstacle, r_obj, points):
        self.pa_P, self.belief, self.p_obstacle, self.r_obj = pa_P, belief, p_obstacle, r_obj
        self.Z, self.logw = sat.gauss_hermite_2d(points)
        self.terms_cur = kernels.log_avoid_exact_terms(pa_P, belief.mean, belief.variance, self.Z, self.logw,
                                                       p_obstacle, r_obj)
        self.lp_cur = self.terms_cur.sum(-1)

    def predicted(self, info_pred):
        return kernels.log_avoid_exact_predicted(self.pa_P, self.belief.mean, self.belief.info, info_pred,
                                                 self.terms_cur, self.Z, self.logw, self.p_obstacle, self.r_obj)


class EscortScorer:
    """Escort reward of K own trajectories against K fixed joint samples of the others.

    pa_P: (K, A, T, 2) PA samples; other_counts: (K, N) planned in-range counts of the
    other escorts' samples (zeros if none) -- with ``prediction = 'detection'`` the pair
    (log_miss, detections) (K, N) of their summed :func:`escortopt.prediction.escort_looks`.
    Calling with own positions (K, T, 2) returns the reward (K,); it equals :func:`escort_reward` on the same inputs.
    ``reach = (x, y, radius)``: a disk that contains every own position the scorer will
    be called with (the compiled backend then never visits the objects out of sensing
    range of it; see :class:`~escortopt.kernels.EscortKernel`).

    The strategy is chosen once, here: the compiled closed-form path is one fused kernel
    (counts, prediction and reward in one call); every other path predicts the
    information and asks its avoid estimator (:class:`_Avoid`: closed or exact, numpy or
    compiled) for the PA samples' log avoid under it; MI-UCB needs no avoid estimator.
    """

    def __init__(self, method: str, belief: Belief, pa_P: np.ndarray, other_counts,
                 sensing_range: float, noise_std: float, p_obstacle: float, r_obj: float,
                 estimator: str = "closed", points: int = 6, backend: str = "numpy", reach=None,
                 prediction: str = "mean", detection_probability: float = 1.0, max_looks: float | None = None):
        satisfaction = escort_method(method).satisfaction
        # the method's numpy formula, looked up once (a ValueError for one it has none for)
        self.term = satisfaction_term(method) if satisfaction else None
        self.information = None if satisfaction else information_reward(method)
        self.method, self.belief = method, belief
        self.range, self.w, self.noise_std = sensing_range, noise_std**-2, noise_std
        fast = backend == "numba"
        self._counts = kernels.visit_counts if fast else visit_counts
        self.other_counts = other_counts
        self.detection = prediction == "detection"
        if self.detection:  # other_counts: the others' (log_miss, detections), (K, N) each
            if max_looks is None:
                raise ValueError("prediction 'detection' needs max_looks: every escort pose planned")
            self.p_D, self.std = detection_probability, np.sqrt(1.0 / belief.info)
            self.max_looks = float(max_looks)
        self.kernel: kernels.EscortKernel | kernels.DetectionKernel | None = None
        self.avoid = None
        if fast and estimator == "closed" and self.detection:
            lm, det = other_counts
            self.kernel = kernels.DetectionKernel(method, belief.mean, belief.info, self.std, pa_P, lm.T, det.T,
                                                  sensing_range, noise_std, detection_probability, self.max_looks,
                                                  p_obstacle, r_obj, reach)
        elif fast and estimator == "closed":
            self.kernel = kernels.EscortKernel(method, belief.mean, belief.info, pa_P, other_counts, sensing_range,
                                               noise_std, p_obstacle, r_obj, reach)
        elif satisfaction:
            self.avoid = (_ClosedNumpy(pa_P, belief, p_obstacle, r_obj) if estimator == "closed"
                          else (_ExactKernel if fast else _ExactNumpy)(pa_P, belief, p_obstacle, r_obj, points))
            self.term_cur = self.term(self.avoid.lp_cur)

    def predicted_info(self, own_P: np.ndarray) -> np.ndarray:
        """(K, N) information after the others' and these own planned poses."""
        if self.detection:
            lm, det = prediction.escort_looks(own_P, self.belief.mean, self.std, self.range, self.p_D)
            lm_o, det_o = self.other_counts
            return prediction.predicted_info(self.belief.info, lm_o + lm, det_o + det, self.noise_std,
                                             self.max_looks)
        return self.belief.info + self.w * (self.other_counts + self._counts(own_P, self.belief.mean, self.range))

    def __call__(self, own_P: np.ndarray) -> np.ndarray:
        if self.kernel is not None:
            return self.kernel(own_P)
        info_pred = self.predicted_info(own_P)
        if self.avoid is None:
            return self.information(self.belief.info, info_pred)
        return (self.term(self.avoid.predicted(info_pred)) - self.term_cur).sum(-1)
