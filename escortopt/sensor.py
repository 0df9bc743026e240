"""The escorts' range-limited noisy sensor.

An escort at position ``x`` measures every object whose TRUE distance is below the range:
``y_i = o_i + eps``, ``eps ~ N(0, noise_std^2 I)``, with known data association (each
measurement carries its object's index).  With a detection probability ``p_D < 1`` each
object in range is detected independently with probability ``p_D`` (per escort and step);
a missed object gives no measurement.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Measurements:
    """A batch of measurements taken at one time step.

    index: (M,) object index of each measurement; value: (M, 2) measured positions;
    sensor: (M,) index of the escort that took it; looks: (S, 3) rows (sensor, x, y), where
    each escort of the batch looked from (every object it did not measure was missed by
    that look: what negative information uses; empty when not recorded).
    """

    index: np.ndarray
    value: np.ndarray
    sensor: np.ndarray
    looks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @classmethod
    def empty(cls) -> Measurements:
        return cls(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0, int))

    def __len__(self) -> int:
        return len(self.index)


def in_range(positions: np.ndarray, objects: np.ndarray, sensing_range: float) -> np.ndarray:
    """Hard range indicator. positions: (B, 2), objects: (N, 2) -> bool (B, N)."""
    d2 = ((np.asarray(positions)[:, None, :] - np.asarray(objects)[None, :, :]) ** 2).sum(-1)
    return d2 < sensing_range**2


def measure(positions: np.ndarray, true_objects: np.ndarray, sensing_range: float,
            noise_std: float, rng: np.random.Generator, detection_probability: float = 1.0) -> Measurements:
    """Measurements of every escort at ``positions`` (B, 2) of ``true_objects`` (N, 2).

    With ``detection_probability`` 1 (the paper's sensor) no detection draw is made, so the
    noise stream is the same as without the option."""
    positions = np.atleast_2d(np.asarray(positions, dtype=float)).reshape(-1, 2)
    mask = in_range(positions, true_objects, sensing_range)
    if detection_probability < 1.0:
        mask &= rng.random(mask.shape) < detection_probability
    sensor, index = np.nonzero(mask)
    noise = rng.normal(0.0, noise_std, size=(len(index), 2))
    return Measurements(index=index, value=np.asarray(true_objects)[index] + noise, sensor=sensor)
