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

import copy

import numpy as np

from . import motion, prediction
from . import satisfaction as sat
from .backend import Avoid, Backend
from .backend import backend as get_backend
from .belief import Belief
from .escort_model import EscortModel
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


class EscortScorer:
    """Escort reward of K own trajectories against K fixed joint samples of the others.

    pa_P: (K, A, T, 2) PA samples; other_counts: (K, N) planned in-range counts of the
    other escorts' samples (zeros if none) -- with ``model.prediction = 'detection'`` the
    pair (log_miss, detections) (K, N) of their summed :func:`escortopt.prediction.escort_looks`;
    model: the :class:`EscortModel`.
    Calling with own positions (K, T, 2) returns the reward (K,); it equals :func:`escort_reward` on the same inputs.
    ``reach = (x, y, radius)``: a disk that contains every own position the scorer will
    be called with (the compiled backend then never visits the objects out of sensing
    range of it; see :class:`~escortopt.kernels.EscortKernel`).  ``backend``: a name of
    :data:`escortopt.backend.BACKENDS` or a :class:`~escortopt.backend.Backend`.

    The strategy is chosen once, here: where the backend has a fused kernel (compiled,
    closed form) a call is that kernel; every other path predicts the information and asks
    the backend's avoid estimator (:class:`escortopt.backend.Avoid`) for the PA samples'
    log avoid under it; MI-UCB needs no avoid estimator.
    """

    def __init__(self, method: str, belief: Belief, pa_P: np.ndarray, other_counts, model: EscortModel,
                 backend: str | Backend = "numpy", reach=None):
        satisfaction = escort_method(method).satisfaction
        # the method's numpy formula, looked up once (a ValueError for one it has none for)
        self.term = satisfaction_term(method) if satisfaction else None
        self.information = None if satisfaction else information_reward(method)
        self.method, self.belief, self.model, self.backend = method, belief, model, get_backend(backend)
        self.range, self.w, self.noise_std = model.sensing_range, model.noise_std**-2, model.noise_std
        self.other_counts = other_counts
        self.detection = model.detection
        if self.detection:  # other_counts: the others' (log_miss, detections), (K, N) each
            self.p_D, self.std = model.detection_probability, np.sqrt(1.0 / belief.info)
            self.max_looks = float(model.max_looks)  # type: ignore[arg-type]  # (set: EscortModel checks it)
        self.kernel = self.backend.escort_kernel(method, belief, pa_P, other_counts, model, reach)
        self.avoid: Avoid | None = None
        if self.kernel is None and self.term is not None:
            self.avoid = self.backend.avoid(pa_P, belief, model)
            self.term_cur = self.term(self.avoid.lp_cur)

    def first(self, k: int) -> EscortScorer | None:
        """This scorer against the first ``k`` of its joint samples, bit for bit the scorer
        built from them, without building it (:meth:`escortopt.kernels.EscortKernel.first`);
        None where there is no such shortcut (no fused kernel, or the detection-aware one)."""
        first = getattr(self.kernel, "first", None)  # (EscortKernel's; a backend's other kernels have none)
        kernel = first(k) if first is not None else None
        if kernel is None:
            return None
        new = copy.copy(self)
        new.kernel, new.other_counts = kernel, self.other_counts[:k]
        return new

    def predicted_info(self, own_P: np.ndarray) -> np.ndarray:
        """(K, N) information after the others' and these own planned poses."""
        if self.detection:
            # the own looks by the numpy reference on either backend, as before the backend
            # seam (the compiled twin agrees to 1e-12, not bit for bit)
            lm, det = prediction.escort_looks(own_P, self.belief.mean, self.std, self.range, self.p_D)
            lm_o, det_o = self.other_counts
            return prediction.predicted_info(self.belief.info, lm_o + lm, det_o + det, self.noise_std,
                                             self.max_looks)
        counts = self.backend.visit_counts(own_P, self.belief.mean, self.range)
        return self.belief.info + self.w * (self.other_counts + counts)

    def __call__(self, own_P: np.ndarray) -> np.ndarray:
        if self.kernel is not None:
            return self.kernel(own_P)
        info_pred = self.predicted_info(own_P)
        if self.information is not None:
            return self.information(self.belief.info, info_pred)
        assert self.avoid is not None and self.term is not None
        return (self.term(self.avoid.predicted(info_pred)) - self.term_cur).sum(-1)


class MovingEscortScorer:
    """The escort reward on a motion-aware belief (docs/model.md, Moving objects): :class:`EscortScorer`'s
    counterpart, the same call.  A planned pose looks at an object when it is within range
    of the object's moving mean at that step; the predicted belief is the smoothed position
    variance at every PA step given all the horizon's looks (own and mates'); SI and SE
    compare the PA samples' time-indexed closed-form avoid under it with the track's, and
    MI-UCB is the log-det gain at the horizon's end.

    track: the belief's :class:`escortopt.motion.Track`; pa_P (K, A, T, 2); mates_counts:
    the mates' planned looks summed (:meth:`escortopt.backend.Backend.look_counts`, in that
    backend's layout), or None without mates."""

    def __init__(self, method: str, track: motion.Track, pa_P: np.ndarray, mates_counts: np.ndarray | None,
                 model: EscortModel, backend: str | Backend = "numpy"):
        satisfaction = escort_method(method).satisfaction
        self.term = satisfaction_term(method) if satisfaction else None
        if not satisfaction:
            information_reward(method)  # a ValueError for a method with no information reward
        self.method, self.track, self.model, self.backend = method, track, model, get_backend(backend)
        self.pa_P = pa_P
        self.lp_cur, self.lp_base, self.gain_base, self.state = self.backend.moving_base(
            mates_counts, pa_P, track, model, self.term is not None)
        if self.term is not None:
            self.term_cur = self.term(self.lp_cur)

    def __call__(self, own_P: np.ndarray) -> np.ndarray:
        d_lp, d_gain = self.backend.moving_escort(own_P, self.pa_P, self.track, self.model, self.state,
                                                  self.term is not None)
        if self.term is None:
            return self.gain_base + d_gain
        return (self.term(self.lp_base + d_lp) - self.term_cur).sum(-1)
