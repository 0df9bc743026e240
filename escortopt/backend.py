"""The one seam between the numpy reference and the compiled kernels (``planner.backend``).

A :class:`Backend` provides everything the planning problem computes on one backend or
the other, each with one axis order (samples first):

* :meth:`Backend.pa_reward` -- the PA's reward ``f(P (K, T, 2)) -> (K,)`` on a belief
  (isotropic or full covariance), with the estimator (closed form or exact) of the
  planner settings;
* :meth:`Backend.visit_counts` -- in-range counts ``(K, N)`` of planned poses;
* :meth:`Backend.looks` -- one escort's detection-aware terms ``(log_miss, detections)``,
  ``(K, N)`` each (:func:`escortopt.prediction.escort_looks`);
* :meth:`Backend.escort_kernel` -- the fused escort reward, where the backend has one
  (compiled, closed form), else None;
* :meth:`Backend.avoid` -- the PA samples' log avoid estimator an escort reward without a
  fused kernel asks (:class:`Avoid`).

:func:`backend` picks one by name, once per planning problem
(:attr:`escortopt.problem.PlanningContext.backend`) and once per escort scorer.  The
numpy backend is the reference: the compiled one agrees with it to 1e-9
(``tests/test_kernels.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import credit, kernels, motion, prediction
from . import satisfaction as sat
from .belief import Belief
from .belief import visit_counts as _visit_counts_numpy
from .detection import log_avoid_closed_full
from .escort_model import EscortModel

Scorer = Callable[[np.ndarray], np.ndarray]


# --- the PA samples' log avoid, for the escort rewards without a fused kernel -------------

class Avoid:
    """The PA samples' log avoid under the current belief and under predicted information:
    one estimator on one backend (chosen once, by :meth:`Backend.avoid`)."""

    lp_cur: np.ndarray  # (K, A)

    def predicted(self, info_pred: np.ndarray) -> np.ndarray:
        """log P_avoid (K, A) of every PA sample under info_pred (K, N)."""
        raise NotImplementedError


class ClosedNumpy(Avoid):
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


class ExactNumpy(Avoid):
    """Gauss-Hermite over each object's position, numpy."""

    def __init__(self, pa_P, belief, p_obstacle, r_obj, points):
        self.args = (pa_P, belief.mean, p_obstacle, r_obj)
        self.points = points
        self.lp_cur = sat.log_avoid_exact(pa_P, belief.mean, belief.variance, p_obstacle, r_obj, points)

    def predicted(self, info_pred):
        pa_P, mean, p_obstacle, r_obj = self.args
        return sat.log_avoid_exact(pa_P, mean, 1.0 / info_pred[:, None, :], p_obstacle, r_obj, self.points)


class ExactKernel(Avoid):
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


# --- the backends ---------------------------------------------------------------------------

class Backend:
    """The computations a planning problem runs on one backend (see the module docstring).

    ``name`` is the ``planner.backend`` value; ``compiled`` whether it runs the numba
    kernels (the robots' rollouts then too)."""

    name: str
    compiled: bool

    def pa_reward(self, belief: Belief, goal, p_obstacle: float, r_obj: float, r_goal: float,
                  estimator: str = "closed", points: int = 6) -> Scorer:
        """The PA's reward ``f(P (K, T, 2)) -> (K,)``: log P_avoid (``estimator``; a belief
        with ``cov`` set uses its full covariances) + log P_reach."""
        raise NotImplementedError

    def visit_counts(self, P: np.ndarray, mean: np.ndarray, sensing_range: float) -> np.ndarray:
        """In-range count per object of the poses of each row: (K, P, 2), (N, 2) -> (K, N)."""
        raise NotImplementedError

    def looks(self, P: np.ndarray, mean: np.ndarray, std: np.ndarray, sensing_range: float,
              p_D: float) -> tuple[np.ndarray, np.ndarray]:
        """One escort's detection-aware terms (log_miss, detections), (K, N) each."""
        raise NotImplementedError

    def escort_kernel(self, method: str, belief: Belief, pa_P: np.ndarray, others, model: EscortModel,
                      reach=None) -> Scorer | None:
        """The fused escort reward ``f(own_P (K, T, 2)) -> (K,)``, or None where this
        backend has none for ``model.estimator`` (the scorer then predicts the information
        and asks :meth:`avoid`).  ``others``: the others' visit counts (K, N), or with the
        detection-aware prediction their summed (log_miss, detections), (K, N) each."""
        return None

    def avoid(self, pa_P: np.ndarray, belief: Belief, model: EscortModel) -> Avoid:
        """The PA samples' log avoid estimator (:class:`Avoid`) of ``model.estimator``."""
        raise NotImplementedError

    # moving objects (docs/model.md, Moving objects; a motion-aware belief's :class:`escortopt.motion.Track`)

    def pa_reward_moving(self, track: motion.Track, goal, p_obstacle: float, r_obj: float, r_goal: float) -> Scorer:
        """The PA's reward ``f(P (K, T, 2)) -> (K,)`` on a moving belief (closed form)."""
        raise NotImplementedError

    def look_counts(self, P: np.ndarray, track: motion.Track, sensing_range: float) -> np.ndarray:
        """Planned looks of positions P (K, T, 2) against the moving means, in this
        backend's layout (numpy (K, T, N) floats, compiled (N, T, K) of
        ``kernels.LOOKS_DTYPE``); sums of them are what
        :meth:`moving_base` and :meth:`moving_escort` take as the mates' looks."""
        raise NotImplementedError

    def moving_base(self, mates, pa_P: np.ndarray, track: motion.Track, model: EscortModel,
                    want_avoid: bool = True):
        """What an escort's own controls cannot change on a moving belief, from the mates'
        looks (:meth:`look_counts` summed; None: no mates): the PA samples' log avoid under
        the track (K, A) and under the mates' looks alone (K, A), those looks' information
        gain (K,), and the state :meth:`moving_escort` takes.  want_avoid: the method is SI
        or SE (True) or MI-UCB; a backend may leave what the method does not use (the
        gain, or the two log avoids) at zero."""
        raise NotImplementedError

    def moving_escort(self, own_P: np.ndarray, pa_P: np.ndarray, track: motion.Track, model: EscortModel,
                      state, want_avoid: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """What the own positions (K, T, 2) add to the mates' looks (held in ``state``, from
        :meth:`moving_base`): the change against it of the PA samples' log avoid (K, A) and
        of the information gain (K,).  want_avoid as for :meth:`moving_base`: without it
        the log avoid's change is zero, with it a backend may leave the gain's at zero."""
        raise NotImplementedError


class NumpyBackend(Backend):
    """The numpy reference."""

    name, compiled = "numpy", False

    def pa_reward(self, belief, goal, p_obstacle, r_obj, r_goal, estimator="closed", points=6):
        if belief.cov is None:
            mean, var = belief.mean, belief.variance
            return lambda P: (sat.log_avoid(P, mean, var, p_obstacle, r_obj, estimator, points)
                              + sat.log_reach(P, goal, r_goal))
        mean, cov = belief.mean, belief.covariance
        if estimator == "exact":
            Z, logw = sat.gauss_hermite_2d(points)
            nodes = sat.exact_nodes(mean, cov, Z)
            return lambda P: (sat.log_avoid_at_nodes(P, nodes, logw, p_obstacle, r_obj)
                              + sat.log_reach(P, goal, r_goal))
        return lambda P: log_avoid_closed_full(P, mean, cov, p_obstacle, r_obj) + sat.log_reach(P, goal, r_goal)

    def visit_counts(self, P, mean, sensing_range):
        return _visit_counts_numpy(P, mean, sensing_range)

    def looks(self, P, mean, std, sensing_range, p_D):
        return prediction.escort_looks(P, mean, std, sensing_range, p_D)

    def avoid(self, pa_P, belief, model):
        if model.estimator == "closed":
            return ClosedNumpy(pa_P, belief, model.p_obstacle, model.r_obj)
        return ExactNumpy(pa_P, belief, model.p_obstacle, model.r_obj, model.points)

    def pa_reward_moving(self, track, goal, p_obstacle, r_obj, r_goal):
        return lambda P: motion.pa_reward_moving(P, track, goal, p_obstacle, r_obj, r_goal)

    def look_counts(self, P, track, sensing_range):
        return motion.look_counts(P, track.mean, sensing_range)

    def moving_base(self, mates, pa_P, track, model, want_avoid=True):
        if mates is None:
            mates = np.zeros((pa_P.shape[0], track.horizon, track.mean.shape[1]))
        cur = motion.moving_avoid_terms(pa_P, track.mean, track.var, model.p_obstacle, model.r_obj)
        var = _predicted_variance(track, mates, model)
        base = motion.moving_avoid_terms(pa_P, track.mean, var[:, None], model.p_obstacle, model.r_obj)
        gain = motion.gain_at_end(track, var)
        return cur.sum(-1), base.sum(-1), gain, (mates, base.sum(-1), gain)

    def moving_escort(self, own_P, pa_P, track, model, state, want_avoid=True):
        mates, lp_base, gain_base = state
        counts = mates + motion.look_counts(own_P, track.mean, model.sensing_range)
        var = _predicted_variance(track, counts, model)
        gain = motion.gain_at_end(track, var) - gain_base
        if not want_avoid:
            return np.zeros(pa_P.shape[:2]), gain
        lp = motion.moving_avoid_terms(pa_P, track.mean, var[:, None], model.p_obstacle, model.r_obj).sum(-1)
        return lp - lp_base, gain


def _predicted_variance(track: motion.Track, counts: np.ndarray, model: EscortModel) -> np.ndarray:
    """The variance (..., T, N) the escorts' rewards credit the looks counts (..., T, N) with
    (model.credit: the smoothed or the causal one)."""
    if model.credit == "causal":
        return credit.predicted_variance(track, counts, model.noise_std**2, model.lead)
    return motion.predicted_variance(track, counts, model.noise_std**2)


class NumbaBackend(Backend):
    """The compiled kernels (:mod:`escortopt.kernels`)."""

    name, compiled = "numba", True

    def pa_reward(self, belief, goal, p_obstacle, r_obj, r_goal, estimator="closed", points=6):
        if belief.cov is None:
            mean, var = belief.mean, belief.variance
            if estimator == "closed":
                return lambda P: kernels.pa_reward(P, mean, var, goal, p_obstacle, r_obj, r_goal)
            Z, logw = sat.gauss_hermite_2d(points)
            return lambda P: (kernels.log_avoid_exact_terms(P[:, None], mean, var, Z, logw, p_obstacle,
                                                            r_obj)[:, 0].sum(-1)
                              + sat.log_reach(P, goal, r_goal))
        mean, cov = belief.mean, belief.covariance
        if estimator == "exact":
            Z, logw = sat.gauss_hermite_2d(points)
            nodes = sat.exact_nodes(mean, cov, Z)
            return lambda P: (kernels.log_avoid_nodes(P, nodes, logw, p_obstacle, r_obj)
                              + sat.log_reach(P, goal, r_goal))
        return lambda P: kernels.pa_reward_full(P, mean, cov, goal, p_obstacle, r_obj, r_goal)

    def visit_counts(self, P, mean, sensing_range):
        return kernels.visit_counts(P, mean, sensing_range)  # a (K, N) view of the kernel's (N, K)

    def looks(self, P, mean, std, sensing_range, p_D):
        lm, det = kernels.looks_kernel(P, mean, std, sensing_range, p_D)  # (N, K) each
        return lm.T, det.T

    def escort_kernel(self, method, belief, pa_P, others, model, reach=None):
        if model.estimator != "closed":
            return None
        if model.detection:
            return kernels.DetectionKernel(method, belief, pa_P, others, model, reach)
        return kernels.EscortKernel(method, belief, pa_P, others, model, reach)

    def pa_reward_moving(self, track, goal, p_obstacle, r_obj, r_goal):
        return lambda P: kernels.pa_reward_moving(P, track, goal, p_obstacle, r_obj, r_goal)

    def look_counts(self, P, track, sensing_range):
        return kernels.look_counts_moving(P, track.mean, sensing_range)

    def moving_base(self, mates, pa_P, track, model, want_avoid=True):
        if mates is None:
            mates = np.zeros((track.mean.shape[1], track.horizon, pa_P.shape[0]), kernels.LOOKS_DTYPE)
        pa_xy = kernels.moving_pa_positions(pa_P)
        cur, base, gain = kernels.moving_base(mates, pa_P, track, model.noise_std**2, model.p_obstacle, model.r_obj,
                                              want_avoid, not want_avoid, pa_xy, model.credit, model.lead)
        return cur.sum(1).T, base.sum(1).T, gain.sum(0), (mates, base, gain, pa_xy)

    def moving_escort(self, own_P, pa_P, track, model, state, want_avoid=True):
        mates, base, gain, pa_xy = state
        d_lp, d_gain = kernels.escort_moving(own_P, mates, pa_P, track, model.noise_std**2, model.sensing_range,
                                             model.p_obstacle, model.r_obj, base, gain, want_avoid, not want_avoid,
                                             pa_xy, model.credit, model.lead)
        return d_lp.T, d_gain

    def avoid(self, pa_P, belief, model):
        if model.estimator == "closed":  # (the fused kernel is the closed form's compiled path)
            return ClosedNumpy(pa_P, belief, model.p_obstacle, model.r_obj)
        return ExactKernel(pa_P, belief, model.p_obstacle, model.r_obj, model.points)


BACKENDS: dict[str, Backend] = {b.name: b for b in (NumbaBackend(), NumpyBackend())}
"""The backends by ``planner.backend`` name."""


def backend(name: str | Backend) -> Backend:
    """The backend called ``name`` (a Backend is returned as it is); a ValueError naming
    the allowed ones otherwise."""
    if isinstance(name, Backend):
        return name
    try:
        return BACKENDS[name]
    except KeyError:
        raise ValueError(f"backend must be one of {tuple(BACKENDS)}, got {name!r}") from None
