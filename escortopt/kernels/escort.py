"""The escort rewards, compiled: :class:`EscortKernel` (the paper's prediction) and
:class:`DetectionKernel` (the detection-aware one), the fast path of
:class:`escortopt.rewards.EscortScorer`, and the per-method reductions they end in.

The fixed part (everything the own controls cannot change) is computed once per set of
joint samples; a call composes compiled steps of :mod:`.avoid` (visit counts, the pairs'
terms), :mod:`.looks` (the detection-aware terms) and this file (the method's reduction)
from Python, so that each compiled file stays self-contained (numba's cache checks a
function against its own file only) at the cost of a few dispatches per call."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import prediction
from ..methods import escort_method, not_implemented
from . import avoid, looks
from .layout import _planes

MI_UCB_CODE, SI_CODE, SE_CODE = 0, 1, 2
"""The kernel codes of the methods the compiled rewards implement: literals here, not read
from :mod:`escortopt.methods` (numba's cache would not see a change there); a test checks
them against the methods' codes.  Every fused kernel branches on each and raises for any
other code."""


KERNEL_CODES = {"mi-ucb": MI_UCB_CODE, "si": SI_CODE, "se": SE_CODE}
"""The escort methods the compiled rewards implement, with their codes."""


def kernel_code(method: str) -> int:
    """The kernel code of escort method ``method``; a ValueError for a method the compiled
    rewards do not implement."""
    m = escort_method(method)
    if KERNEL_CODES.get(m.name) != m.code:
        raise not_implemented(m.name, "compiled", KERNEL_CODES)
    return m.code


@njit(cache=True)
def _entropy_from_log(lp):
    """h(p) from log p, as :func:`escortopt.rewards.binary_entropy_from_log` (nats)."""
    lp = min(lp, 0.0)
    p = math.exp(lp)
    if p < 0.5:
        q, lq = 1.0 - p, math.log1p(-p)
    else:
        q = -math.expm1(lp)
        lq = math.log(q) if q > 0 else 0.0
    return -((p * lp if p > 0 else 0.0) + (q * lq if q > 0 else 0.0))


@njit(cache=True)
def _method_reward(method, lp, lp_cur):
    """SI (SI_CODE) or SE (SE_CODE) per sample (K,) from the PA samples' predicted and
    current log avoid (A, K), summed over the PAs; any other code raises."""
    K = lp.shape[1]
    out = np.zeros(K)
    if method == SI_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += math.exp(lp[a, k]) - math.exp(lp_cur[a, k])
    elif method == SE_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += _entropy_from_log(lp_cur[a, k]) - _entropy_from_log(lp[a, k])
    else:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    return out


@njit(cache=True)
def _current_terms(method, lp_cur):
    """The method's terms (A, K) of the PA samples' current log avoid, fixed with the joint
    samples: exp (SI) or the binary entropy (SE); any other code raises."""
    out = np.empty(lp_cur.shape)
    if method == SI_CODE:
        for a in range(lp_cur.shape[0]):
            for k in range(lp_cur.shape[1]):
                out[a, k] = math.exp(lp_cur[a, k])
    elif method == SE_CODE:
        for a in range(lp_cur.shape[0]):
            for k in range(lp_cur.shape[1]):
                out[a, k] = _entropy_from_log(lp_cur[a, k])
    else:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    return out


@njit(cache=True)
def _method_reward_from(method, lp, cur):
    """:func:`_method_reward` with the current terms already taken (:func:`_current_terms`,
    once per set of joint samples, not once per call): the same numbers."""
    K = lp.shape[1]
    out = np.zeros(K)
    if method == SI_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += math.exp(lp[a, k]) - cur[a, k]
    elif method == SE_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += cur[a, k] - _entropy_from_log(lp[a, k])
    else:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    return out


def _check_code(code: int) -> None:
    if code not in KERNEL_CODES.values():
        raise ValueError(f"unknown escort method code {code} (escortopt.kernels.KERNEL_CODES: {KERNEL_CODES})")


@njit(cache=True)
def _near_far(mean, info, counts, w, near):
    """The near objects' (near[i]) and the far ones' means (n, 2), information (n,) and
    information after the others' counts (N, K), info + w counts (n, K): what numpy's
    ``mean[near]``, ``info[near]``, ``info[near][:, None] + w * counts[near]`` give (and
    likewise for the far ones), in one call."""
    N, K = counts.shape
    n_near = 0
    for i in range(N):
        n_near += near[i]
    sel = (np.empty(n_near, np.int64), np.empty(N - n_near, np.int64))
    a = b = 0
    for i in range(N):
        if near[i]:
            sel[0][a] = i
            a += 1
        else:
            sel[1][b] = i
            b += 1
    out = []
    for idx in sel:
        m, inf, base = np.empty((idx.shape[0], 2)), np.empty(idx.shape[0]), np.empty((idx.shape[0], K))
        for r in range(idx.shape[0]):
            i = idx[r]
            m[r, 0], m[r, 1], inf[r] = mean[i, 0], mean[i, 1], info[i]
            for k in range(K):
                base[r, k] = info[i] + w * counts[i, k]
        out.append((m, inf, base))
    return out[0], out[1]


@njit(cache=True)
def _gain_counts(lp0, counts, w, base_info):
    """MI-UCB (K,): lp0 (K,) the others' information gain, plus that of the own poses'
    counts (N, K) on top of base_info (N, K)."""
    K = lp0.shape[0]
    out = lp0.copy()
    for i in range(counts.shape[0]):
        for k in range(K):
            if counts[i, k] > 0:
                out[k] += math.log1p(w * counts[i, k] / base_info[i, k])
    return out


@njit(cache=True)
def _gain_pairs(lp0, pi, pk, info_new, base_info):
    """MI-UCB (K,) with the detection-aware prediction: lp0 (K,) plus the gain of the
    pairs (pi[m], pk[m]) whose information became info_new[m]."""
    out = lp0.copy()
    for m in range(pi.shape[0]):
        out[pk[m]] += math.log(info_new[m] / base_info[pi[m], pk[m]])
    return out


class EscortKernel:
    """The compiled escort reward against fixed PA samples and others' counts: the fast
    path of :class:`escortopt.rewards.EscortScorer` (closed-form estimator).

    Everything the own controls cannot change is computed here, once per set of joint
    samples: the current log avoid of the PA samples, and their log avoid under the
    information the others' samples predict (``base``).  A call then re-evaluates only
    the (sample, object) pairs the own poses see -- a third of them in the bench setting.

    ``reach = (x, y, radius)``, when given, bounds where the escort's own poses can be
    (its position and its speed times the horizon); objects farther than that plus the
    sensing range are never seen by it, so only their base terms enter, here.

    belief: its ``mean`` (N, 2) and ``info`` (N,); other_counts (K, N): the others'
    in-range counts; model: an :class:`escortopt.rewards.EscortModel` (its
    ``sensing_range``, ``noise_std``, ``p_obstacle`` and ``r_obj``).
    """

    def __init__(self, method, belief, pa_P, other_counts, model, reach=None):
        self.method = kernel_code(method)
        mean, info = np.asarray(belief.mean, dtype=float), np.asarray(belief.info, dtype=float)
        self.range, self.w = float(model.sensing_range), float(model.noise_std) ** -2
        K = pa_P.shape[0]
        self.blocks, self.avoid_model = avoid._blocks(K), avoid.avoid_model(model.p_obstacle, model.r_obj)
        if reach is None:
            near = np.ones(len(info), dtype=bool)
        else:
            limit = (reach[2] + self.range) * (1 + 1e-9) + 1e-9  # (a margin for rounding)
            near = np.hypot(mean[:, 0] - reach[0], mean[:, 1] - reach[1]) < limit
        far = ~near
        counts = np.asarray(other_counts, dtype=float).T  # (N, K); no copy for the problem's view
        if far.any():
            (self.mean, self.info, self.base_info), (_, _, base_far) = _near_far(mean, info, counts, self.w, near)
        else:  # every object near (the same arrays, without the copies of selecting them)
            self.mean, self.info = np.ascontiguousarray(mean), info
            self.base_info = np.ascontiguousarray(self.info[:, None] + self.w * counts)
            base_far = np.zeros((0, counts.shape[1]))
        self._fix_pa_samples(pa_P, mean, info, far, base_far)

    def _fix_pa_samples(self, pa_P, mean, info, far, base_far) -> None:
        """Everything the own controls cannot change, from the near objects (self.mean,
        self.info, self.base_info (N_near, K)) and the far ones (mean[far], info[far],
        base_far): the PA samples' planes and boxes, their current log avoid and their log
        avoid under base_info (for MI-UCB, the information gain the others bring)."""
        self.planes = _planes(pa_P)
        self.pa = avoid.pa_samples(pa_P)
        self.far = (np.ascontiguousarray(mean[far]), info[far], base_far) if far.any() else None
        if self.method == MI_UCB_CODE:
            self._fix_gain()
            return
        PX, PY = self.planes
        p_o, r_o, chunk = self.avoid_model
        self.terms_cur = avoid._log_avoid_terms(PX, PY, self.mean, self.info, self.info[:, None], p_o, r_o, chunk,
                                                self.blocks)
        self.terms_base = avoid._base_terms(self.pa, self.mean, self.info, self.base_info, self.terms_cur,
                                            self.avoid_model)
        self._fix_sums()

    def _fix_gain(self) -> None:
        """MI-UCB's fixed part: the information gain the others bring (lp_base (1, K))."""
        self.terms_cur = self.terms_base = np.zeros((0, 0, 0))
        self.lp_cur = np.zeros((0, 0))
        gain = np.log(self.base_info / self.info[:, None]).sum(0)
        if self.far is None:  # (no far objects: their gain, a sum of none, is zeros)
            gain = gain + 0.0
        else:
            _, info_far, base_far = self.far
            gain = gain + np.log(base_far / info_far[:, None]).sum(0)
        self.lp_base = gain[None, :]

    def _fix_sums(self) -> None:
        """SI and SE: the PA samples' log avoid (A, K), current (lp_cur) and under the
        others' information (lp_base), from the near objects' terms (terms_cur, terms_base)
        and the far objects' products."""
        if self.far is None:  # no far objects: their sums are zeros (+ 0.0 as adding them did, for a -0.0)
            self.lp_cur = self.terms_cur.sum(1) + 0.0
            self.lp_base = self.terms_base.sum(1) + 0.0
        else:
            PX, PY = self.planes
            mean_far, info_far, base_far = self.far
            p_o, r_o, chunk = self.avoid_model
            far_cur, far_base = avoid._log_avoid_summed_two(PX, PY, mean_far, info_far, base_far, p_o, r_o, chunk,
                                                            self.blocks)
            self.lp_cur = self.terms_cur.sum(1) + far_cur
            self.lp_base = self.terms_base.sum(1) + far_base
        self.cur_terms = _current_terms(self.method, self.lp_cur)

    def first(self, k: int) -> EscortKernel | None:
        """This kernel for the first ``k`` of its joint samples, without building it again:
        bit for bit the kernel built from those samples.  Every per-(object, sample) term
        and count is the sample's own, so it is sliced; the sums over the objects are taken
        again on the slices, as a build takes them (numpy's order of adding depends on the
        shape), and the far objects' products are computed again (where their flushes fall
        depends on the blocks).  None for a subclass, whose fixed part is its own."""
        if type(self) is not EscortKernel:
            return None
        K = self.base_info.shape[1]
        if not 0 < k <= K:
            raise ValueError(f"the first k of {K} joint samples: k must be in 1..{K}, got {k}")
        new = object.__new__(EscortKernel)
        new.method, new.range, new.w, new.avoid_model = self.method, self.range, self.w, self.avoid_model
        new.blocks, new.mean, new.info = avoid._blocks(k), self.mean, self.info
        new.base_info = np.ascontiguousarray(self.base_info[:, :k])
        PX, PY = self.planes
        new.planes = np.ascontiguousarray(PX[..., :k]), np.ascontiguousarray(PY[..., :k])
        new.pa = avoid.PaSamples(*(np.ascontiguousarray(a[:, :k]) for a in self.pa))
        if self.far is not None:
            mean_far, info_far, base_far = self.far
            new.far = mean_far, info_far, np.ascontiguousarray(base_far[:, :k])
        else:
            new.far = None
        if self.method == MI_UCB_CODE:
            new._fix_gain()
        else:
            new.terms_cur = np.ascontiguousarray(self.terms_cur[..., :k])
            new.terms_base = np.ascontiguousarray(self.terms_base[..., :k])
            new._fix_sums()
        return new

    def __call__(self, own_P) -> np.ndarray:
        """The reward (K,) of own positions (K, T, 2): the own poses' visit counts, then
        the information gain (MI-UCB) or the changed pairs' terms and the method's
        reduction (SI, SE)."""
        _check_code(self.method)
        OX, OY = _planes(own_P)
        counts = avoid._visit_counts(OX, OY, self.mean, self.range, self.blocks)
        if self.method == MI_UCB_CODE:
            return _gain_counts(self.lp_base[0], counts, self.w, self.base_info)
        lp = self.lp_base.copy()
        avoid._own_pairs_delta(self.pa, self.mean, self.base_info, counts, self.w, self.terms_base, self.avoid_model,
                               lp)
        return _method_reward_from(self.method, lp, self.cur_terms)


class DetectionKernel(EscortKernel):
    """:class:`EscortKernel` (whose fixed part it shares) with the detection-aware prediction (planner.prediction =
    'detection', :mod:`escortopt.prediction`): the others' per-(object, sample) sums
    ``log_miss``, ``detections`` (N, K) are fixed here, with the PA samples' terms under
    the information they alone predict; a call adds the own plan's terms and recomputes
    the pairs it sees.  others: the others' (log_miss, detections), (K, N) each; model
    as for EscortKernel, with its ``detection_probability`` and ``max_looks`` (every escort
    pose planned); the belief enters through its isotropic-equivalent std
    ``sqrt(1 / info)``.  ``reach`` as for EscortKernel: objects farther than
    reach + R + CUT_STD std are never seen by the own plan."""

    def __init__(self, method, belief, pa_P, others, model, reach=None):
        self.method = kernel_code(method)
        mean, info = np.asarray(belief.mean, dtype=float), np.asarray(belief.info, dtype=float)
        std = np.sqrt(1.0 / info)
        self.range, self.w = float(model.sensing_range), float(model.noise_std) ** -2
        self.noise_std = float(model.noise_std)
        self.p_D, self.max_looks = float(model.detection_probability), float(model.max_looks)
        self.rule = prediction.look_rule()
        K = pa_P.shape[0]
        self.blocks, self.avoid_model = avoid._blocks(K), avoid.avoid_model(model.p_obstacle, model.r_obj)
        if reach is None:
            near = np.ones(len(info), dtype=bool)
        else:
            limit = (reach[2] + self.range + self.rule.cut_std * std) * (1 + 1e-9) + 1e-9
            near = np.hypot(mean[:, 0] - reach[0], mean[:, 1] - reach[1]) < limit
        far = ~near
        lm, det = (np.asarray(x, dtype=float).T for x in others)  # (N, K)
        base_all = prediction.predicted_info(info, lm.T, det.T, self.noise_std, self.max_looks).T  # (N, K)
        self.mean, self.info, self.std = np.ascontiguousarray(mean[near]), info[near], std[near]
        self.base_lm, self.base_det = np.ascontiguousarray(lm[near]), np.ascontiguousarray(det[near])
        self.base_info = np.ascontiguousarray(base_all[near])
        base_far = np.ascontiguousarray(base_all[far])
        self._fix_pa_samples(pa_P, mean, info, far, base_far)

    def __call__(self, own_P) -> np.ndarray:
        """The reward (K,) of own positions (K, T, 2): the own plan's detection-aware terms
        added to the others', the information of the pairs it sees, then the information
        gain (MI-UCB) or those pairs' terms and the method's reduction (SI, SE)."""
        _check_code(self.method)
        OX, OY = _planes(own_P)
        lm, det = self.base_lm.copy(), self.base_det.copy()
        seen = np.zeros(lm.shape, np.bool_)
        looks._escort_looks_k(OX, OY, self.mean, self.std, self.range, self.p_D, self.rule, lm, det, seen)
        pi, pk = avoid._pairs_where(seen)
        info_new = looks._pairs_info(self.info, lm, det, pi, pk, self.w, self.max_looks)
        if self.method == MI_UCB_CODE:
            return _gain_pairs(self.lp_base[0], pi, pk, info_new, self.base_info)
        lp = self.lp_base.copy()
        avoid._pairs_delta(self.pa, self.mean, pi, pk, info_new, self.terms_base, self.avoid_model, lp)
        return _method_reward(self.method, lp, self.lp_cur)
