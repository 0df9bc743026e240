"""Moving objects (docs/model.md, Moving objects; the paper's stated future work): the truth, the per-object
constant-velocity (or integrated Ornstein-Uhlenbeck) Kalman filter, its prediction over
the horizon and the escorts' predicted variance through a forward-backward pass, all in
numpy (the reference; the compiled twins are in :mod:`escortopt.kernels.moving`, the
CasADi ones :mod:`escortopt.symbolic`).

**The filter stays 2 x 2.**  Per object the state is ``(p, v)`` in R^4 with
``F = [[I, dt I], [0, I]]``, ``Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]`` and the
measurement ``y = p + eps``.  F, Q, H and the noise are all (2 x 2 block) x I_2, so an
isotropic prior stays isotropic: the 4 x 4 covariance is ``C (x) I_2`` with
``C = [[c_pp, c_pv], [c_pv, c_vv]]``, stored as the rows ``(c_pp, c_pv, c_vv)``
(``(N, 3)``), and the Kalman filter runs on C alone.  ``n`` measurements of one object at
one step are one measurement of their mean with noise ``sigma^2 / n`` (exact for a linear
Gaussian model).  **Objects that keep a speed**: per axis dv = -a v dt + sqrt(q) dW,
dp = v dt (a = 1 / tau), whose exact step :func:`ou_transition` gives; every function
here takes ``a`` (default 0, the constant-velocity model's own code path).

**Prediction.**  ``mu_t = mu + t dt v`` and, with no look,
``s_t^2 = c_pp + 2 t dt c_pv + (t dt)^2 c_vv + q (t dt)^3 / 3``
(:func:`track`); the PA's avoid term at step t is the section-2 closed form with
``(mu_t, s_t^2)``.  **The escorts' predicted variance** at each PA step t given every
predicted look of the horizon (a look at step tau when the planned pose is within range
of the moving mean ``mu_tau``) is the Rauch-Tung-Striebel smoothed position variance
(:func:`smoothed_variance`); for static objects (``v = 0``, ``q = 0``) it is the paper's
``1 / (lambda + n / sigma^2)``.  MI-UCB's gain is the log-det ratio of the position
covariance at the horizon's end (smoothed = filtered there).

**Truth** (:class:`ObjectMotion`).  'cv' objects move by the filter's own model (exact
discretisation of white acceleration: a matched model); 'ou' objects start from the
stationary velocity and move by the exact integrated Ornstein-Uhlenbeck step; pursuers
head for the nearest active PA at ``v_p`` (a model the filter does not know).  At the
map's edge an object is reflected (:func:`reflect`; the filter too with
``belief.edge_reflection``, :meth:`escortopt.belief.Belief.predict`).  **Collisions**
against a moving object: :func:`moving_clearance`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import satisfaction as sat

# --- the filter on C ---------------------------------------------------------------------

OU_SERIES_BELOW = 1e-2
"""Below this a dt, :func:`ou_transition` takes Q1[0,0] from its series (the closed form
cancels): q dt^3 (1/3 - x/4 + 7 x^2/60 - x^3/24 + 31 x^4/2520) with x = a dt."""


def ou_transition(dt: float | np.ndarray, q: float, a: float) -> tuple[Any, Any, Any, Any, Any]:
    """The exact one-step transition of the integrated Ornstein-Uhlenbeck model per axis,
    dv = -a v dt + sqrt(q) dW, dp = v dt, as ``(f01, f11, q00, q01, q11)``:
    F1 = [[1, f01], [0, f11]], Q1 = [[q00, q01], [q01, q11]] with E = exp(-a dt),
    f01 = (1 - E) / a, f11 = E, q01 = q (1 - E)^2 / (2 a^2), q11 = q (1 - E^2) / (2 a),
    q00 = q (dt - 2 (1 - E) / a + (1 - E^2) / (2 a)) / a^2, or its series
    q dt^3 (1/3 - x/4 + 7 x^2/60 - x^3/24 + 31 x^4/2520), x = a dt, where x <
    :data:`OU_SERIES_BELOW` (there the series is within 1e-12 relative of the exact value,
    the closed form within 1e-11).
    1 - E and 1 - E^2 are computed with expm1.  ``a = 0`` gives the constant-velocity
    model's ``(dt, 1, q dt^3/3, q dt^2/2, q dt)``.  ``dt`` a number (the five are floats)
    or an array (arrays of its shape)."""
    scalar = np.ndim(dt) == 0
    dt = np.asarray(dt, dtype=float)
    if a == 0.0:
        out = (dt, np.ones_like(dt), q * dt**3 / 3, q * dt * dt / 2, q * dt)
    else:
        x = a * dt
        u, w = -np.expm1(-x), -np.expm1(-2 * x)  # 1 - E, 1 - E^2
        series = q * dt**3 * (1 / 3 - x / 4 + 7 * x * x / 60 - x**3 / 24 + 31 * x**4 / 2520)
        closed = q * (dt - 2 * u / a + w / (2 * a)) / (a * a)
        out = (u / a, np.exp(-x), np.where(x < OU_SERIES_BELOW, series, closed), q * u * u / (2 * a * a),
               q * w / (2 * a))
    if scalar:
        f01, f11, q00, q01, q11 = (float(v) for v in out)
        return f01, f11, q00, q01, q11
    return out


def predict_C(C: np.ndarray, dt: float, q: float, a: float = 0.0) -> np.ndarray:
    """C <- F1 C F1' + Q1 with F1 = [[1, dt], [0, 1]], Q1 = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    (a = 0, constant velocity), else the integrated Ornstein-Uhlenbeck step of
    :func:`ou_transition`.  C: (..., 3) rows (c_pp, c_pv, c_vv)."""
    pp, pv, vv = C[..., 0], C[..., 1], C[..., 2]
    if a != 0.0:
        f01, f11, q00, q01, q11 = ou_transition(dt, q, a)
        return np.stack([pp + 2 * f01 * pv + f01 * f01 * vv + q00,
                         f11 * pv + f01 * f11 * vv + q01,
                         f11 * f11 * vv + q11], -1)
    return np.stack([pp + 2 * dt * pv + dt * dt * vv + q * dt**3 / 3,
                     pv + dt * vv + q * dt * dt / 2,
                     vv + q * dt], -1)


def update_C(C: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The update with a position measurement of noise variance r (...,) (np.inf: none):
    the new C and the gain (..., 2) (position, velocity)."""
    pp, pv, vv = C[..., 0], C[..., 1], C[..., 2]
    with np.errstate(invalid="ignore"):
        S = pp + r
        kp, kv = np.where(np.isfinite(r), pp / S, 0.0), np.where(np.isfinite(r), pv / S, 0.0)
    return np.stack([pp - kp * pp, pv - kp * pv, vv - kv * pv], -1), np.stack([kp, kv], -1)


def prior_C(prior_variance, velocity_variance: float, n: int) -> np.ndarray:
    """(n, 3): position variance prior_variance (a number or (n,)), velocity variance
    velocity_variance, no correlation."""
    C = np.zeros((n, 3))
    C[:, 0], C[:, 2] = prior_variance, velocity_variance
    return C


def velocity_prior_variance(v_obj: float) -> float:
    """Per-axis second moment of a velocity of speed ~ U[0, v_obj] and uniform heading:
    E[s^2] / 2 = v_obj^2 / 6 (docs/model.md, Moving objects)."""
    return v_obj**2 / 6.0


def stationary_velocity_variance(v_rms: float) -> float:
    """Per-axis variance of an 'ou' object's stationary velocity of RMS speed v_rms (2D):
    v_rms^2 / 2 (the 'ou' belief's velocity prior)."""
    return v_rms**2 / 2.0


def filter_model(cfg) -> tuple[float, float]:
    """(q, a) of the motion-aware belief's filter under cfg (:class:`escortopt.params.Config`):
    (v_rms^2 / tau, 1 / tau) of objects.tau and objects.v_rms for belief.motion 'ou' (q
    = a v_rms^2 keeps the stationary RMS speed v_rms), else (objects.q, 0.0), constant velocity."""
    ob = cfg.objects
    if cfg.belief_motion == "ou":
        return ob.v_rms**2 / ob.tau, 1.0 / ob.tau
    return ob.q, 0.0


# --- prediction over the horizon ---------------------------------------------------------

@dataclass(frozen=True)
class Track:
    """A moving belief's prediction over the horizon, with no look: the means
    ``mean (T, N, 2)`` and position variances ``var (T, N)`` at steps 1..T ahead, and what
    the escorts' prediction needs (``C (N, 3)`` now, ``dt``, ``q``, ``a``: 0 for constant
    velocity, 1 / tau for the integrated Ornstein-Uhlenbeck model)."""

    mean: np.ndarray
    var: np.ndarray
    C: np.ndarray
    dt: float
    q: float
    a: float = 0.0

    @property
    def horizon(self) -> int:
        return self.mean.shape[0]


def track(mean: np.ndarray, velocity: np.ndarray, C: np.ndarray, T: int, dt: float, q: float,
          a: float = 0.0) -> Track:
    """The belief ``N((mean, velocity), C (x) I_2)`` predicted 1..T steps ahead.  With
    a > 0 (integrated Ornstein-Uhlenbeck) the t-step prediction is one exact step of t dt:
    mean ``mu + v (1 - E_t) / a``, E_t = exp(-a t dt), and position variance
    ``c_pp + 2 f c_pv + f^2 c_vv + Q_t[0,0]`` with f = (1 - E_t) / a (:func:`ou_transition`)."""
    tt = dt * np.arange(1, T + 1)[:, None]  # (T, 1)
    if a != 0.0:
        f, _, q00, _, _ = ou_transition(tt, q, a)
        means = mean[None] + f[..., None] * velocity[None]
        var = C[:, 0] + 2 * f * C[:, 1] + f * f * C[:, 2] + q00
        return Track(mean=means, var=var, C=np.asarray(C, dtype=float), dt=float(dt), q=float(q), a=float(a))
    means = mean[None] + tt[..., None] * velocity[None]
    var = C[:, 0] + 2 * tt * C[:, 1] + tt * tt * C[:, 2] + q * tt**3 / 3
    return Track(mean=means, var=var, C=np.asarray(C, dtype=float), dt=float(dt), q=float(q))


def moving_avoid_terms(P: np.ndarray, mean_t: np.ndarray, var_t: np.ndarray, p_obstacle: float,
                       r_obj: float) -> np.ndarray:
    """Per-object closed-form log avoid of moving objects summed over time:
    P (..., T, 2), mean_t (T, N, 2), var_t (..., T, N) -> (..., N)."""
    d2 = ((P[..., :, None, :] - mean_t) ** 2).sum(-1)  # (..., T, N)
    b = r_obj**2 + var_t
    return np.log1p(-p_obstacle * (r_obj**2 / b) * np.exp(-0.5 * d2 / b)).sum(-2)


def pa_reward_moving(P: np.ndarray, tr: Track, goal, p_obstacle: float, r_obj: float, r_goal: float) -> np.ndarray:
    """The PA's reward on a moving belief: sum_t sum_i log E[P_avoid(x_t, o_i(t))] with
    o_i(t) ~ N(mu_it, s_it^2 I), plus log P_reach.  P (..., T, 2) -> (...)."""
    if tr.mean.shape[1] == 0:
        return sat.log_reach(P, goal, r_goal)
    return moving_avoid_terms(P, tr.mean, tr.var, p_obstacle, r_obj).sum(-1) + sat.log_reach(P, goal, r_goal)


def look_counts(P: np.ndarray, mean_t: np.ndarray, sensing_range: float) -> np.ndarray:
    """Planned looks per step and object: P (..., T, 2) against the moving means
    mean_t (T, N, 2) -> (..., T, N) (1 where |x_t - mu_t| < R)."""
    d2 = ((P[..., :, None, :] - mean_t) ** 2).sum(-1)
    return (d2 < sensing_range**2).astype(float)


def smoothed_variance(C0: np.ndarray, counts: np.ndarray, dt: float, q: float, noise_var: float,
                      a: float = 0.0) -> np.ndarray:
    """The position variance at steps 1..T given every planned look of the horizon: a
    forward Kalman filter on C and a backward Rauch-Tung-Striebel pass, O(T) per pair.

    C0 (..., 3) now; counts (..., T) looks per step (each a measurement of noise variance
    ``noise_var``) -> (..., T); a: the model's 1 / tau (0: constant velocity, :func:`predict_C`)."""
    counts = np.asarray(counts, dtype=float)
    T = counts.shape[-1]
    with np.errstate(divide="ignore"):
        r = np.where(counts > 0, noise_var / np.maximum(counts, 1e-300), np.inf)
    pred, filt = [], []
    c = np.asarray(C0, dtype=float)
    for t in range(T):
        c = predict_C(c, dt, q, a)
        pred.append(c)
        c, _ = update_C(c, r[..., t])
        filt.append(c)
    out = np.empty(counts.shape)
    s = filt[-1]
    out[..., -1] = s[..., 0]
    for t in range(T - 2, -1, -1):
        s = rts_step(filt[t], pred[t + 1], s, dt, a)
        out[..., t] = s[..., 0]
    return out


def rts_step(f: np.ndarray, p: np.ndarray, s: np.ndarray, dt: float, a: float = 0.0) -> np.ndarray:
    """One backward step: the smoothed C at t from the filtered C at t (f), the
    predicted C at t+1 (p) and the smoothed C at t+1 (s): C + G (s - p) G' with
    G = C F1' p^-1 (F1 of :func:`ou_transition` for a > 0).  (..., 3) each."""
    fpp, fpv, fvv = f[..., 0], f[..., 1], f[..., 2]
    ppp, ppv, pvv = p[..., 0], p[..., 1], p[..., 2]
    det = ppp * pvv - ppv * ppv
    if a != 0.0:
        f01, f11, _, _, _ = ou_transition(dt, 0.0, a)
        a00, a01, a10, a11 = fpp + f01 * fpv, f11 * fpv, fpv + f01 * fvv, f11 * fvv  # C F1'
    else:
        a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv  # C F1'
    g00 = (a00 * pvv - a01 * ppv) / det
    g01 = (a01 * ppp - a00 * ppv) / det
    g10 = (a10 * pvv - a11 * ppv) / det
    g11 = (a11 * ppp - a10 * ppv) / det
    d00, d01, d11 = s[..., 0] - ppp, s[..., 1] - ppv, s[..., 2] - pvv
    # G D G' for symmetric D
    h00, h01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
    h10, h11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
    return np.stack([fpp + h00 * g00 + h01 * g01, fpv + h00 * g10 + h01 * g11, fvv + h10 * g10 + h11 * g11], -1)


def predicted_variance(tr: Track, counts: np.ndarray, noise_var: float) -> np.ndarray:
    """(..., T, N): the smoothed position variance of every (row, object) given its planned
    looks counts (..., T, N); pairs without a look keep the track's variance exactly."""
    counts = np.asarray(counts, dtype=float)
    var = np.broadcast_to(tr.var, counts.shape).copy()
    seen = counts.sum(-2) > 0  # (..., N)
    if seen.any():
        idx = np.nonzero(seen)
        n = np.moveaxis(counts, -2, -1)[idx]  # (M, T)
        s = smoothed_variance(tr.C[idx[-1]], n, tr.dt, tr.q, noise_var, tr.a)
        moved = np.moveaxis(var, -2, -1)
        moved[idx] = s
    return var


def gain_at_end(tr: Track, var_pred: np.ndarray) -> np.ndarray:
    """MI-UCB on a moving belief: sum_i 1/2 log det ratio of object i's position
    covariance at the horizon's end, log(s_T,i / s'_T,i) for isotropic beliefs.
    var_pred (..., T, N) -> (...)."""
    return np.log(tr.var[-1] / var_pred[..., -1, :]).sum(-1)


# --- the truth ---------------------------------------------------------------------------

@dataclass
class ObjectMotion:
    """The true objects' motion (:class:`escortopt.params.Objects`): positions and
    velocities (N, 2), which objects pursue, and the rng of their process noise; 'ou'
    objects (``ou``) move by the integrated Ornstein-Uhlenbeck model of ``ou_a`` = 1 / tau
    and ``ou_q`` = v_rms^2 / tau."""

    position: np.ndarray
    velocity: np.ndarray
    pursuer: np.ndarray  # (N,) bool
    cv: np.ndarray  # (N,) bool: nearly constant velocity (else static, unless pursuer or ou)
    q: float
    v_p: float
    map_size: float
    rng: np.random.Generator
    ou: np.ndarray | None = None  # (N,) bool: integrated Ornstein-Uhlenbeck (None: none)
    ou_a: float = 0.0
    ou_q: float = 0.0

    @classmethod
    def from_config(cls, cfg, objects: np.ndarray, rng: np.random.Generator) -> ObjectMotion:
        """The motion of the true objects (N, 2) under cfg.objects: initial velocities of
        speed ~ U[0, v_obj] and uniform heading for 'cv' objects (or objects.velocities),
        the stationary N(0, v_rms^2 / 2 I) for 'ou' objects, the first objects.pursuers
        (every object with 'pursuer') pursuers."""
        ob = cfg.objects
        N = len(objects)
        pursuer = np.zeros(N, dtype=bool)
        pursuer[: (N if ob.motion == "pursuer" else min(ob.pursuers, N))] = True
        cv = np.full(N, ob.motion == "cv") & ~pursuer
        velocity = np.zeros((N, 2))
        if ob.motion == "cv":
            if ob.velocities is not None:
                velocity = np.array(ob.velocities, dtype=float).reshape(-1, 2)
            else:
                speed = rng.uniform(0.0, ob.v_obj, N)
                heading = rng.uniform(-np.pi, np.pi, N)
                velocity = np.stack([speed * np.cos(heading), speed * np.sin(heading)], 1)
            velocity[~cv] = 0.0
        position = np.array(objects, dtype=float).reshape(-1, 2)
        if ob.motion == "ou":
            ou = ~pursuer
            velocity = rng.standard_normal((N, 2)) * np.sqrt(stationary_velocity_variance(ob.v_rms))
            velocity[~ou] = 0.0
            return cls(position, velocity, pursuer, cv, ob.q, ob.v_p, cfg.scenario.map_size, rng, ou,
                       1.0 / ob.tau, ob.v_rms**2 / ob.tau)
        return cls(position, velocity, pursuer, cv, ob.q, ob.v_p, cfg.scenario.map_size, rng)

    @property
    def moving(self) -> bool:
        return bool(self.cv.any() or self.pursuer.any() or (self.ou is not None and self.ou.any()))

    def step(self, dt: float, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one step; targets (A, 2): the active PAs' positions (the pursuers head for
        the nearest).  Returns the positions before and after (N, 2) each: the segment each
        object moves on (what the collision check uses)."""
        before = self.position.copy()
        if self.pursuer.any():
            o = before[self.pursuer]
            v = np.zeros_like(o)
            if len(targets):
                d = targets[None, :, :] - o[:, None, :]
                nearest = d[np.arange(len(o)), np.argmin((d * d).sum(-1), axis=1)]
                norm = np.linalg.norm(nearest, axis=1, keepdims=True)
                v = np.where(norm > 0, self.v_p * nearest / np.where(norm > 0, norm, 1.0), 0.0)
                v *= np.minimum(1.0, norm / max(self.v_p * dt, 1e-300))  # never past the PA within the step
            self.velocity[self.pursuer] = v
            self.position[self.pursuer] = o + dt * v
        if self.cv.any():
            n = int(self.cv.sum())
            Q = self.q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
            L = np.linalg.cholesky(Q) if self.q > 0 else np.zeros((2, 2))
            w = self.rng.standard_normal((n, 2, 2)) @ L.T  # (n, axis, [p, v])
            p, v = self.position[self.cv], self.velocity[self.cv]
            self.position[self.cv] = p + dt * v + w[:, :, 0]
            self.velocity[self.cv] = v + w[:, :, 1]
        if self.ou is not None and self.ou.any():
            n = int(self.ou.sum())
            f01, f11, q00, q01, q11 = ou_transition(dt, self.ou_q, self.ou_a)
            Q = np.array([[q00, q01], [q01, q11]])
            L = np.linalg.cholesky(Q) if self.ou_q > 0 else np.zeros((2, 2))
            w = self.rng.standard_normal((n, 2, 2)) @ L.T  # (n, axis, [p, v])
            p, v = self.position[self.ou], self.velocity[self.ou]
            self.position[self.ou] = p + f01 * v + w[:, :, 0]
            self.velocity[self.ou] = f11 * v + w[:, :, 1]
        self._reflect()
        return before, self.position.copy()

    def _reflect(self) -> None:
        """:func:`reflect` the positions and velocities at the map's edge."""
        self.position, self.velocity = reflect(self.position, self.velocity, self.map_size)


def reflect(position: np.ndarray, velocity: np.ndarray, map_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Mirror every coordinate of position (..., 2) that left [0, map_size] back into it,
    reversing that component of velocity (..., 2) once per edge crossed; new arrays.  A
    coordinate at most a map's width beyond an edge is mirrored directly (once, or twice
    where the first image is beyond the other edge); one farther (a step longer than the
    map) is folded modulo twice the width, the velocity reversed for an odd number of
    crossings."""
    L = map_size
    for _ in range(2):
        low, high = position < 0, position > L
        position = np.where(low, -position, np.where(high, 2 * L - position, position))
        velocity = np.where(low | high, -velocity, velocity)
    out = (position < 0) | (position > L)
    if out.any():
        m = np.mod(position, 2 * L)  # in [0, 2L): an even number of crossings below L, odd above
        odd = m >= L
        position = np.where(out, np.where(odd, 2 * L - m, m), position)
        velocity = np.where(out & odd, -velocity, velocity)
    return position, velocity


# --- collisions against moving objects ---------------------------------------------------

CLEARANCE_SAMPLES = 32
"""Samples of a step at which the robot-object distance is evaluated before refining."""


def moving_clearance(path, before: np.ndarray, after: np.ndarray, dt: float, threshold: float = 0.0) -> np.ndarray:
    """Minimum over one step of the distance between the robot, on its path, and each
    object moving on its segment ``before -> after`` (N, 2) each.

    path(s) -> (M, 2): the robot's positions at the times s (M,) in [0, dt] (its own model
    with the control held: exact along the arc).  The distance is sampled at
    CLEARANCE_SAMPLES + 1 times; an object whose sampled minimum is within one sample's
    relative motion of ``threshold`` (the collision radius) or of the smallest sampled
    minimum is refined by a golden-section search in the bracket of its nearest sample
    (to 1e-9 of a sample; a second minimum closer than a sample would need the robot to
    turn faster than any model here can).  The others keep their sampled minimum, which
    exceeds the true one by at most half a sample's relative motion and cannot cross the
    threshold.  tests/test_motion.py checks it against dense sampling."""
    before, after = np.asarray(before, float).reshape(-1, 2), np.asarray(after, float).reshape(-1, 2)
    N = len(before)
    if N == 0:
        return np.zeros(0)
    s = np.linspace(0.0, dt, CLEARANCE_SAMPLES + 1)
    x = path(s)  # (M, 2)
    o = before[None] + (s / dt)[:, None, None] * (after - before)[None]  # (M, N, 2)
    rel = x[:, None, :] - o
    d = np.linalg.norm(rel, axis=-1)  # (M, N)
    best = d.min(0)
    chord = np.linalg.norm(np.diff(rel, axis=0), axis=-1).max(0)  # (N,) one sample's relative motion
    refine = np.nonzero(best <= max(threshold, best.min()) + chord)[0]
    out = best.copy()
    for i in refine:
        j = int(np.argmin(d[:, i]))
        lo, hi = s[max(j - 1, 0)], s[min(j + 1, CLEARANCE_SAMPLES)]
        out[i] = min(best[i], _golden(lambda t, i=i: _distance(path, before[i], after[i], dt, t), lo, hi))
    return out


def _distance(path, b: np.ndarray, a: np.ndarray, dt: float, t: float) -> float:
    return float(np.linalg.norm(path(np.array([t]))[0] - (b + (t / dt) * (a - b))))


def _golden(f, lo: float, hi: float, iterations: int = 40) -> float:
    """min of a unimodal f on [lo, hi] by golden-section search (the bracket shrinks by
    0.618 a step: 4e-9 of it after 40)."""
    g = (np.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = f(a), f(b)
    for _ in range(iterations):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = f(b)
    return min(fa, fb)
