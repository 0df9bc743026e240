"""The parameters of an escort's reward (:class:`EscortModel`): what it depends on besides
its method, the belief and the samples.  The numpy rewards (:mod:`escortopt.rewards`),
the backends (:mod:`escortopt.backend`) and the compiled escort kernels all take one."""

from __future__ import annotations

from dataclasses import dataclass

from .params import Config


@dataclass(frozen=True)
class EscortModel:
    """What an escort's reward depends on besides its method, the belief and the samples:
    the sensor (range, noise std, detection probability), the avoid term (P_O, r_O), the
    estimator (``'closed'`` or ``'exact'`` with ``points`` per axis) and the prediction
    (``'mean'``, the paper's, or ``'detection'``, which needs ``max_looks``: every escort
    pose planned), and when a look counts (``credit``, ``lead``: docs/model.md, When
    information arrives).  :meth:`from_config` takes them from a configuration."""

    sensing_range: float
    noise_std: float
    p_obstacle: float
    r_obj: float
    estimator: str = "closed"
    points: int = 6
    prediction: str = "mean"
    detection_probability: float = 1.0
    max_looks: float | None = None
    credit: str = "smoothed"
    """Which PA steps a planned look is credited for: 'smoothed' or 'causal' (planner.look_credit)."""
    lead: int = 0
    """Steps a causal look must come before the step it is credited for (planner.look_lead)."""

    def __post_init__(self):
        if self.prediction == "detection" and self.max_looks is None:
            raise ValueError("prediction 'detection' needs max_looks: every escort pose planned")

    @property
    def detection(self) -> bool:
        """Whether the prediction is the detection-aware one."""
        return self.prediction == "detection"

    @classmethod
    def from_config(cls, cfg: Config, max_looks: float | None = None) -> EscortModel:
        """The model of ``cfg`` (``max_looks``: every escort pose planned)."""
        sensor, task, planner = cfg.sensor, cfg.task, cfg.planner
        return cls(sensor.range, sensor.noise_std, task.p_obstacle, task.object_radius, planner.estimator,
                   planner.quadrature_points, planner.prediction, sensor.detection_probability, max_looks,
                   planner.look_credit, planner.look_lead)
