"""When a look counts (docs/model.md, When information arrives): causal credit for the
escorts' planned looks, and the variance a PA that counts on its escorts plans with, in
numpy (the reference; the compiled twins are in :mod:`escortopt.kernels.moving` (the
escorts' rewards) and :mod:`escortopt.kernels.counted` (the counting PA), the CasADi one
:func:`escortopt.symbolic.causal_variance_expr`).

**Causal credit** (``planner.look_credit = 'causal'``, lead ``l = planner.look_lead``).  The
variance credited at PA step t (1..T ahead) is the filtered position variance at t given
the planned looks at steps <= t - l only: the filter runs forward over the looks, and its
C at step t - l is predicted l steps on without a look.  Steps t <= l keep the track's
variance.  The paper's 'smoothed' credit uses every look of the horizon instead
(:func:`escortopt.motion.predicted_variance`).  A static belief plans this way as a track
of its own (:func:`static_track`: the mean held, c_pv = c_vv = 0, no process noise), on
which the filter is the information update ``1 / (lambda + n_{<= t-l} / sigma^2)``: a
prefix count.

**A PA that counts on its escorts** (``planner.pa_counts_on_escorts``): its avoid term at
step t uses the causal variance its escorts' planned looks leave by then
(:func:`counted_variance`), with the hedge ``planner.look_hedge``: a look at (t, i) counts
only where at least that share of the escort's plans make it.
"""

from __future__ import annotations

import numpy as np

from . import motion

HEDGE_DRAWS = 64
"""Plans drawn from a gradient solver's broadcast distribution to measure a look's share."""
HEDGE_SEED = 0
"""The seed of those draws (common random numbers: the same draws at every step)."""


def transition(dt: float, q: float, a: float = 0.0) -> tuple[float, float, float, float, float]:
    """The exact one-step transition of the per-axis (p, v) model as ``(f01, f11, q00, q01, q11)``:
    F1 = [[1, f01], [0, f11]], Q1 = [[q00, q01], [q01, q11]]; a = 0 is the constant-velocity
    model (an integrated Ornstein-Uhlenbeck one otherwise, :func:`escortopt.motion.ou_transition`)."""
    if a == 0.0:
        return float(dt), 1.0, q * dt**3 / 3, q * dt * dt / 2, q * dt
    return tuple(float(v) for v in motion.ou_transition(dt, q, a))  # type: ignore[return-value]


def predict_with(C: np.ndarray, f: tuple[float, float, float, float, float]) -> np.ndarray:
    """C <- F1 C F1' + Q1 for the transition ``f`` (:func:`transition`); C (..., 3)."""
    f01, f11, q00, q01, q11 = f
    pp, pv, vv = C[..., 0], C[..., 1], C[..., 2]
    return np.stack([pp + 2 * f01 * pv + f01 * f01 * vv + q00,
                     f11 * pv + f01 * f11 * vv + q01,
                     f11 * f11 * vv + q11], -1)


def causal_variance(C0: np.ndarray, counts: np.ndarray, dt: float, q: float, noise_var: float, lead: int = 0,
                    a: float = 0.0) -> np.ndarray:
    """The causal position variance at steps 1..T: C0 (..., 3) now, counts (..., T) looks
    per step (each a measurement of noise variance ``noise_var``) -> (..., T)."""
    counts = np.asarray(counts, dtype=float)
    T = counts.shape[-1]
    step, ahead = transition(dt, q, a), transition(lead * dt, q, a)
    with np.errstate(divide="ignore"):
        r = np.where(counts > 0, noise_var / np.maximum(counts, 1e-300), np.inf)
    c0 = np.broadcast_to(np.asarray(C0, dtype=float), (*counts.shape[:-1], 3))
    out = np.empty(counts.shape)
    c, filt = c0, []
    for t in range(T - lead):
        c, _ = motion.update_C(predict_with(c, step), r[..., t])
        filt.append(c)
    for t in range(T):
        if t < lead:  # no look comes l steps before: the prediction from now
            out[..., t] = predict_with(c0, transition((t + 1) * dt, q, a))[..., 0]
        else:
            out[..., t] = (predict_with(filt[t - lead], ahead) if lead else filt[t])[..., 0]
    return out


def predicted_variance(tr: motion.Track, counts: np.ndarray, noise_var: float, lead: int = 0,
                       pairs=None) -> np.ndarray:
    """(..., T, N): the causal variance of every (row, object) given its planned looks
    counts (..., T, N); pairs without a credited look keep the track's variance exactly.
    ``pairs``: the solver of the pairs that look, ``f(C (M, 3), counts (M, T), step, ahead,
    noise_var, lead, track_var (M, T)) -> (M, T)`` (default: :func:`causal_variance`; the
    compiled :func:`escortopt.kernels.causal_pairs` takes the same)."""
    counts = np.asarray(counts, dtype=float)
    var = np.broadcast_to(tr.var, counts.shape).copy()
    T = counts.shape[-2]
    seen = counts[..., : T - lead, :].sum(-2) > 0  # (..., N): a look that some step is credited with
    if seen.any():
        idx = np.nonzero(seen)
        n = np.moveaxis(counts, -2, -1)[idx]  # (M, T)
        if pairs is None:
            s = causal_variance(tr.C[idx[-1]], n, tr.dt, tr.q, noise_var, lead, tr.a)
        else:
            s = pairs(tr.C[idx[-1]], n, transition(tr.dt, tr.q, tr.a), transition(lead * tr.dt, tr.q, tr.a),
                      noise_var, lead, tr.var[:, idx[-1]].T)
        s[:, :lead] = tr.var[:lead, idx[-1]].T  # the track's own (no look comes lead steps before)
        moved = np.moveaxis(var, -2, -1)
        moved[idx] = s
    return var


def static_track(mean: np.ndarray, info: np.ndarray, T: int, dt: float) -> motion.Track:
    """A static belief as a track: the mean at every step, the variance 1 / info, C = (1 / info, 0, 0)
    and no process noise (causal credit's prefix count, :func:`causal_variance`)."""
    var = 1.0 / np.asarray(info, dtype=float)
    N = len(var)
    C = np.zeros((N, 3))
    C[:, 0] = var
    return motion.Track(mean=np.broadcast_to(np.asarray(mean, float), (T, N, 2)).copy(),
                        var=np.broadcast_to(var, (T, N)).copy(), C=C, dt=float(dt), q=0.0)


def hedged(counts: np.ndarray, share: float, looks: np.ndarray | None = None) -> np.ndarray:
    """The looks the PA counts on: counts (..., T, N) where at least ``share`` of the plans
    ``looks`` (M, T, N) (default: the rows of counts themselves) look at (t, i); share 0
    returns counts."""
    if share <= 0:
        return counts
    plans = counts if looks is None else looks
    made = (np.asarray(plans) > 0).reshape(-1, *plans.shape[-2:]).mean(0)  # (T, N)
    return np.where(made >= share, counts, 0.0)


def counted_variance(tr: motion.Track, counts: np.ndarray, noise_var: float, lead: int, share: float = 0.0,
                     plans: np.ndarray | None = None, pairs=None) -> np.ndarray:
    """The variance (..., T, N) a PA that counts on its escorts plans with: the causal
    variance of the escorts' summed looks counts (..., T, N), hedged by ``share`` over
    ``plans`` (:func:`hedged`); ``pairs`` as for :func:`predicted_variance`."""
    return predicted_variance(tr, hedged(counts, share, plans), noise_var, lead, pairs)
