"""The checks of a :class:`~escortopt.params.Config` that relate its objects' motion, its
belief and its planner (docs/model.md, Moving objects and When information arrives): each a
one-line :class:`~escortopt.config_errors.ConfigError` naming the fields.  Each takes the
Config as ``self`` (it is called from ``Config.__post_init__``; importing params here would
be a circle)."""

from __future__ import annotations

import math
from typing import Any

from .config_errors import ConfigError
from .config_errors import show as _show

MIN_Q = 1e-12
"""The smallest nonzero objects.q (and v_rms^2 / tau), m^2/s^3: below it no object's velocity
wanders by even 1 mm/s over the longest episode (sqrt(q t), t up to 1e6 s), and far below it
the process noise q dt^3 / 3 underflows the double range (at dt = 1e-6 s below about 1e-290)."""


def check_motion(self: Any) -> None:
        """The objects' motion against the rest: what a moving world or belief needs."""
        obj, sc = self.objects, self.scenario
        if obj.velocities is not None:
            if sc.objects is None:
                raise ConfigError("objects.velocities needs the objects themselves in scenario.objects")
            if len(obj.velocities) != len(sc.objects):
                raise ConfigError(f"objects.velocities must give one [vx, vy] per scenario.objects entry "
                                  f"({len(sc.objects)}), got {len(obj.velocities)}")
            if obj.motion != "cv":
                raise ConfigError(f"objects.velocities needs objects.motion = 'cv', got {_show(obj.motion)}")
        if obj.pursuers > sc.n_objects:
            raise ConfigError(f"objects.pursuers must be at most scenario.n_objects = {sc.n_objects}, "
                              f"got {obj.pursuers}")
        if (obj.motion == "pursuer" or obj.pursuers) and obj.v_p == 0:
            raise ConfigError("objects.v_p must be > 0 m/s for pursuers (a pursuer at 0 m/s never moves), got 0")
        if not self.moving_belief:
            return
        if self.belief_motion == "ou":
            if obj.v_rms**2 / obj.tau < MIN_Q:  # the filter's q
                raise ConfigError(f"objects.v_rms must be at least {math.sqrt(MIN_Q * obj.tau):.3g} m/s for the "
                                  f"motion-aware belief (belief.motion = 'ou') with objects.tau = {obj.tau:g} s: "
                                  f"its process noise v_rms^2 / tau must be at least {MIN_Q:g} m^2/s^3 (the "
                                  f"smoother inverts the predicted covariance); got {obj.v_rms:g}")
        elif obj.q <= 0:
            raise ConfigError("objects.q must be > 0 for the motion-aware belief (belief.motion = 'cv'): its "
                              "smoother inverts the predicted covariance, singular without process noise; "
                              f"got {obj.q:g}")
        why = f"the motion-aware belief (belief.motion = {self.belief_motion!r}) "
        if self.belief.negative_information:
            raise ConfigError(why + "does not support belief.negative_information: a miss makes each object's "
                              "4x4 position-velocity covariance anisotropic, and the 2x2 filter holds the "
                              "isotropic case only; use belief.motion = 'static' or negative_information = false")
        if self.planner.prediction == "detection":
            raise ConfigError(why + "does not support planner.prediction = 'detection': its corridor "
                              "terms assume a static object; use prediction = 'mean' or belief.motion = 'static'")
        if self.planner.estimator == "exact":
            raise ConfigError(why + "does not support planner.estimator = 'exact': it would integrate each "
                              "object's path over its 4D position-velocity Gaussian; use estimator = 'closed' "
                              "or belief.motion = 'static'")

def check_credit(self: Any) -> None:
        """Causal credit plans on a time-indexed belief (a static one as a track of its own)."""
        if self.planner.look_credit != "causal" or self.moving_belief:
            return
        why = "planner.look_credit = 'causal' "
        if self.belief.negative_information:
            raise ConfigError(why + "does not support belief.negative_information (full covariances); "
                              "use look_credit = 'smoothed' or negative_information = false")
        if self.planner.prediction == "detection" or self.planner.estimator == "exact":
            raise ConfigError(why + "needs planner.prediction = 'mean' and planner.estimator = 'closed', got "
                              f"{_show(self.planner.prediction)} and {_show(self.planner.estimator)}")
