"""Gaussian belief over object positions, kept in information form.

Object ``i`` is believed to be at ``N(mean_i, info_i^-1 I)`` (isotropic 2D). The update
is additive (paper eq. 3): ``info_i += sum sigma^-2`` over the measurements of ``i``,
``mean_i = (info_old mean_old + sigma^-2 sum y) / info_new``.  The predicted belief
after planned escort trajectories keeps the mean and adds ``sigma^-2`` per planned
in-range pose (:func:`predicted_information`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sensor import Measurements


@dataclass(frozen=True)
class Belief:
    """mean: (N, 2) object position means, m; info: (N,) information (1/variance), m^-2."""

    mean: np.ndarray
    info: np.ndarray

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
        info = self.info + w * count
        mean = (self.info[:, None] * self.mean + w * ysum) / info[:, None]
        return Belief(mean=mean, info=info)

    def information_gain(self, other: Belief) -> float:
        """Shannon information gained going from ``self`` to ``other`` (nats):
        1/2 log det Lambda' - 1/2 log det Lambda = sum_i log(info'_i / info_i)."""
        return float(np.sum(np.log(other.info / self.info)))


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
