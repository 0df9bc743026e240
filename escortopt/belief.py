"""Gaussian belief over object positions, kept in information form.

Object ``i`` is believed to be at ``N(mean_i, info_i^-1 I)`` (isotropic 2D). The update
is additive (paper eq. 3): ``info_i += sum sigma^-2`` over the measurements of ``i``,
``mean_i = (info_old mean_old + sigma^-2 sum y) / info_new``.  The predicted belief
after planned escort trajectories keeps the mean and adds ``sigma^-2`` per planned
in-range pose (:func:`predicted_information`).

Beyond the paper (``belief.negative_information``), a look that finds nothing is
information too: :meth:`Belief.observe` moment-matches each missed object's belief
(:func:`escortopt.detection.miss_update`).  The result is anisotropic and its variance
can grow, so such a belief keeps a full 2 x 2 covariance per object (``cov``); its
``info`` is then the isotropic equivalent ``2 / trace(cov)`` (what the escorts' predictions
and the records use), while the PA's avoid term uses the full covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .detection import miss_update
from .motion import ou_transition, predict_C, prior_C, reflect, update_C
from .sensor import Measurements


@dataclass(frozen=True)
class Belief:
    """mean: (N, 2) object position means, m; info: (N,) information (1/variance), m^-2;
    cov: (N, 2, 2) full covariances, m^2, or None (the paper's isotropic info^-1 I).
    With ``cov`` set, ``info`` is its isotropic equivalent 2 / trace (:meth:`full`)."""

    mean: np.ndarray
    info: np.ndarray
    cov: np.ndarray | None = None
    velocity: np.ndarray | None = None
    """(N, 2) velocity means, m/s, of a motion-aware belief (belief.motion = 'cv' or 'ou');
    None: the paper's static objects."""
    C: np.ndarray | None = None
    """(N, 3) rows (c_pp, c_pv, c_vv) of a motion-aware belief: its covariance is
    C (x) I_2 (docs/model.md, Moving objects; :mod:`escortopt.motion`); ``info`` is then 1 / c_pp."""

    @property
    def moving(self) -> bool:
        """Whether this is a motion-aware belief (velocities and the 2 x 2 C per object)."""
        return self.velocity is not None

    @property
    def kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """(velocity (N, 2), C (N, 3)) of a motion-aware belief; a ValueError for a static one."""
        if self.velocity is None or self.C is None:
            raise ValueError("a static belief has no velocities (belief.motion = 'cv' makes one)")
        return self.velocity, self.C

    @classmethod
    def moving_prior(cls, prior: Belief, velocity_variance: float) -> Belief:
        """The motion-aware belief of a static prior: the same position mean and variance,
        velocity mean 0 with variance ``velocity_variance`` per axis, uncorrelated."""
        n = len(prior.info)
        C = prior_C(1.0 / prior.info, velocity_variance, n)
        return cls(mean=prior.mean, info=prior.info, velocity=np.zeros((n, 2)), C=C)

    def predict(self, dt: float, q: float, a: float = 0.0, map_size: float | None = None) -> Belief:
        """The motion-aware belief dt later (the static one is returned as it is): constant
        velocity (a = 0) or the integrated Ornstein-Uhlenbeck model of a = 1 / tau
        (:func:`escortopt.motion.ou_transition`: the mean velocity decays by exp(-a dt)).
        With ``map_size`` (belief.edge_reflection) a predicted mean that left
        [0, map_size] is mirrored back and that component of the velocity mean reversed, as
        the truth is (:func:`escortopt.motion.reflect`); C is kept."""
        if not self.moving:
            return self
        velocity, C = self.kinematics
        if a != 0.0:
            f01, f11, _, _, _ = ou_transition(dt, q, a)
            mean, velocity = self.mean + f01 * velocity, f11 * velocity
        else:
            mean = self.mean + dt * velocity
        C = predict_C(C, dt, q, a)
        if map_size is not None:
            mean, velocity = reflect(mean, velocity, map_size)
        return Belief(mean=mean, info=1.0 / C[:, 0], velocity=velocity, C=C)

    @classmethod
    def full(cls, mean: np.ndarray, cov: np.ndarray) -> Belief:
        """A full-covariance belief (its ``info`` the isotropic equivalent)."""
        cov = np.asarray(cov, dtype=float)
        return cls(mean=np.asarray(mean, dtype=float), info=2.0 / (cov[:, 0, 0] + cov[:, 1, 1]), cov=cov)

    @property
    def covariance(self) -> np.ndarray:
        """(N, 2, 2) covariances (var I for an isotropic belief)."""
        if self.cov is not None:
            return self.cov
        return (1.0 / self.info)[:, None, None] * np.eye(2)

    def as_full(self) -> Belief:
        """The same belief with an explicit covariance per object."""
        return self if self.cov is not None else Belief(mean=self.mean, info=self.info, cov=self.covariance)

    @property
    def variance(self) -> np.ndarray:
        """(N,) per-axis variance, m^2."""
        return 1.0 / self.info

    @classmethod
    def prior(cls, true_objects: np.ndarray, prior_variance: float,
              rng: np.random.Generator) -> Belief:
        """Consistent prior: the mean is the truth corrupted by a draw from the prior."""
        true_objects = np.asarray(true_objects, dtype=float).reshape(-1, 2)
        mean = true_objects + rng.normal(0.0, np.sqrt(prior_variance), size=true_objects.shape)
        return cls(mean=mean, info=np.full(len(true_objects), 1.0 / prior_variance))

    def update(self, meas: Measurements, noise_std: float) -> Belief:
        """Information-form update with a batch of measurements (any order, any count)."""
        if len(meas) == 0:
            return self
        w = noise_std**-2
        n = len(self.info)
        count = np.bincount(meas.index, minlength=n).astype(float)
        ysum = np.stack([np.bincount(meas.index, weights=meas.value[:, k], minlength=n)
                         for k in range(2)], axis=1)
        if self.cov is not None:
            return self._update_full(count, ysum, w)
        if self.moving:
            return self._update_moving(count, ysum, noise_std**2)
        info = self.info + w * count
        mean = (self.info[:, None] * self.mean + w * ysum) / info[:, None]
        return Belief(mean=mean, info=info)

    def _update_moving(self, count: np.ndarray, ysum: np.ndarray, noise_var: float) -> Belief:
        """The Kalman update on C (docs/model.md, Moving objects): the n measurements of an object are one of their
        mean with noise variance sigma^2 / n."""
        velocity, C = self.kinematics
        hit = count > 0
        r = np.where(hit, noise_var / np.maximum(count, 1.0), np.inf)
        C, gain = update_C(C, r)
        e = np.where(hit[:, None], ysum / np.maximum(count, 1.0)[:, None] - self.mean, 0.0)
        mean = self.mean + gain[:, :1] * e
        velocity = velocity + gain[:, 1:] * e
        return Belief(mean=mean, info=1.0 / C[:, 0], velocity=velocity, C=C)

    def _update_full(self, count: np.ndarray, ysum: np.ndarray, w: float) -> Belief:
        """Information-form update of full covariances: Lambda' = S^-1 + w n I,
        mean' = Lambda'^-1 (S^-1 mean + w sum y); objects without measurements keep theirs."""
        hit = count > 0
        if not hit.any():
            return self
        mean, cov = self.mean.copy(), self.covariance.copy()
        lam = _inv2(cov[hit])
        eta = np.einsum("nij,nj->ni", lam, mean[hit]) + w * ysum[hit]
        lam[:, 0, 0] += w * count[hit]
        lam[:, 1, 1] += w * count[hit]
        S = _inv2(lam)
        S = 0.5 * (S + S.transpose(0, 2, 1))
        mean[hit] = np.einsum("nij,nj->ni", S, eta)
        cov[hit] = S
        return Belief.full(mean, cov)

    def observe(self, meas: Measurements, noise_std: float, sensing_range: float,
                detection_probability: float = 1.0, negative: bool = False) -> Belief:
        """The update with one step's batch.  ``negative`` (belief.negative_information):
        first every look of the batch (``meas.looks``) that did not measure an object
        moment-matches its belief to the miss (docs/model.md, Escorts that search), then the measurements update as
        usual; the belief is then full-covariance.  Without it, :meth:`update`."""
        if not negative:
            return self.update(meas, noise_std)
        mean, cov = self.mean.copy(), self.covariance.copy()
        n = len(mean)
        R = float(sensing_range)
        for sensor, x, y in np.asarray(meas.looks, dtype=float).reshape(-1, 3):
            missed = np.ones(n, dtype=bool)
            missed[meas.index[meas.sensor == int(sensor)]] = False
            # a look whose disc lies MISS_CUT_STD std beyond the mean changes nothing (mass < 1e-15)
            tr = cov[:, 0, 0] + cov[:, 1, 1]
            top = 0.5 * tr + np.sqrt(0.25 * (cov[:, 0, 0] - cov[:, 1, 1]) ** 2 + cov[:, 0, 1] ** 2)
            near = np.hypot(mean[:, 0] - x, mean[:, 1] - y) < R + MISS_CUT_STD * np.sqrt(top)
            sel = missed & near
            if sel.any():
                m2, c2 = miss_update(mean[sel], cov[sel], np.array([x, y]), R, detection_probability)
                mean[sel], cov[sel] = m2, 0.5 * (c2 + c2.transpose(0, 2, 1))
        return Belief.full(mean, cov).update(meas, noise_std)

    def information_gain(self, other: Belief) -> float:
        """Shannon information gained going from ``self`` to ``other`` (nats):
        1/2 log det Lambda' - 1/2 log det Lambda = sum_i log(info'_i / info_i) (isotropic;
        with full covariances 1/2 sum_i log(det S_i / det S'_i))."""
        if self.cov is None and other.cov is None:
            return float(np.sum(np.log(other.info / self.info)))
        a, b = self.covariance, other.covariance
        det = lambda S: S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]  # noqa: E731
        return float(0.5 * np.sum(np.log(det(a) / det(b))))


MISS_CUT_STD = 8.0
"""A missed look farther than R + MISS_CUT_STD std (largest axis) from an object's mean
leaves its belief as it is."""


def _inv2(M: np.ndarray) -> np.ndarray:
    """Inverses of (n, 2, 2) matrices (adjugate over determinant)."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    out = np.empty_like(M)
    out[:, 0, 0], out[:, 1, 1] = M[:, 1, 1] / det, M[:, 0, 0] / det
    out[:, 0, 1], out[:, 1, 0] = -M[:, 0, 1] / det, -M[:, 1, 0] / det
    return out


def visit_counts(positions: np.ndarray, mean: np.ndarray, sensing_range: float) -> np.ndarray:
    """Planned in-range count per object, with the indicator on the belief MEAN.

    positions: (..., P, 2) planned escort poses (any leading batch dims, P poses summed);
    mean: (N, 2) -> counts (..., N).
    """
    d2 = positions[..., :, None, 0] - mean[:, 0]
    d2 *= d2
    dy = positions[..., :, None, 1] - mean[:, 1]
    dy *= dy
    d2 += dy
    inside = (d2 < sensing_range**2).view(np.uint8)  # summing bytes is faster than bools
    return inside.sum(-2, dtype=np.int32).astype(float)


def predicted_information(info: np.ndarray, positions: np.ndarray, mean: np.ndarray,
                          sensing_range: float, noise_std: float) -> np.ndarray:
    """info' = info + sigma^-2 * (in-range count over all planned escort poses).

    info: (N,); positions: (..., P, 2) -> (..., N).
    """
    return info + visit_counts(positions, mean, sensing_range) * noise_std**-2
