"""The models and rewards as named CasADi ``Function`` objects, for any controller.

Size-free functions are module attributes; functions over a horizon ``T``, ``N`` objects
or ``B`` escorts are built (and cached) by factories.  Every function has named inputs and
outputs, so it can be called with keywords (``f(x0=..., U=...)``) and dropped into an
``Opti`` or ``nlpsol`` problem.  Positions are columns: a trajectory is ``(2, T)``, the
object means ``(2, N)``.  Units: metres, seconds, radians; rewards are maximised.

===========================  ====================================================================
``unicycle_step``            state (3), turn_rate, speed, dt -> next_state (3)
``bicycle_step``             state (4) = (x, y, psi, v), control (2) = (a, delta), dt, l_f, l_r, delta_max,
                             a_min, a_max, v_max -> next_state (4)
``unicycle_step_unclipped``  state (3), turn_rate, speed, dt -> next_state (3) (the turn rate not clipped)
``bicycle_step_unclipped``   state (4), control (2), dt, l_f, l_r -> next_state (4) (the unclipped closed form)
``unicycle_ode``             state (3), turn_rate, speed -> state_dot (3)
``bicycle_ode``              state (4), control (2), l_f, l_r -> state_dot (4)
``bicycle_rollout(T)``       x0 (4), U (T, 2), dt, l_f, l_r, delta_max, a_min, a_max, v_max -> X (4, T+1)
``bicycle_pa_reward(T,N)``   x0 (4), U (T, 2), mean, variance, goal, dt, l_f, ..., v_max, P_O, r_O, r_D -> reward
``expected_avoid``           position (2), object_mean (2), object_variance, P_O, r_O -> p_avoid
``binary_entropy``           log_p -> h  (nats; h(p) = -p log p - (1-p) log(1-p))
``rollout(T)``               x0 (3), U (T), speed, dt, u_max -> X (3, T+1)
``log_avoid(T, N)``          X (2, T), mean (2, N), variance (N), P_O, r_O -> log_p_avoid
``log_avoid_exact(T,N,n)``   same, Gauss-Hermite over each object (n x n points) -> log_p_avoid
``log_avoid_full(T, N)``     X (2, T), mean (2, N), covariance (3, N), P_O, r_O -> log_p_avoid
``log_reach(T)``             X (2, T), goal (2), r_D -> log_p_reach
``pa_reward(T, N)``          x0, U, mean, variance, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``pa_reward_full(T, N)``     x0, U, mean, covariance, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``predicted_information``    (P, N, indicator) P_E (2, P), mean, info (N), R_S, sigma, sharpness -> info_pred (N)
``mi_ucb_reward(T,N,B)``     x0_E (3, B), U_E (T, B), mean, info, speed, dt, u_max, R_S, sigma, sharpness -> reward
``si_reward(T,N,B)``         X_A (2, T), x0_E, U_E, mean, info, speed, dt, u_max, R_S, sigma, P_O, r_O, sharpness
                             -> reward
``se_reward(T,N,B)``         same inputs as si_reward -> reward
``detection_information``    (T, N, B) P_E (2, B*T), mean, info (N), R_S, sigma, p_D, max_looks -> info_pred (N)
``track(T, N)``              mean (2, N), velocity (2, N), C (3, N), dt, q -> mean_t (2, N*T), var_t (N, T)
``log_avoid_moving(T,N)``    X (2, T), mean_t, var_t, P_O, r_O -> log_p_avoid
``pa_reward_moving(T,N)``    x0, U, mean_t, var_t, goal, speed, dt, u_max, P_O, r_O, r_D -> reward
``smoothed_variance(T)``     C (3), counts (T), dt, q, sigma -> variance (T)
``mi_ucb_reward_moving``     (T, N, B) x0_E, U_E, mean_t, var_t, C, speed, dt, u_max, q, R_S, sigma, sharpness
                             -> reward
``si_reward_moving``         (T, N, B) X_A, x0_E, ..., sigma (as mi_ucb_reward_moving), P_O, r_O, sharpness -> reward
``se_reward_moving``         same inputs as si_reward_moving -> reward
===========================  ====================================================================

One module per part, every name above importable from this package:

* :mod:`~escortopt.symbolic.dynamics`: the unicycle's and the bicycle's steps and rollouts
  (clipped, and the unclipped twin the gradient solvers plan on);
* :mod:`~escortopt.symbolic.avoid`: the PA's avoid and reach terms (closed form,
  Gauss-Hermite, full covariance) and the PA rewards, unicycle and bicycle;
* :mod:`~escortopt.symbolic.rewards`: the escorts' rewards (MI-UCB, SI, SE) of a static
  belief, the in-range prediction of the information and the binary entropy;
* :mod:`~escortopt.symbolic.detection`: the detection-aware prediction;
* :mod:`~escortopt.symbolic.moving`: moving objects, the track and the time-indexed rewards;
* ``_methods``: each escort method's formula (``_SATISFACTION_EXPRS``,
  ``_INFORMATION_EXPRS``, where a new method enters: docs/extending.md); ``_common``: the
  expression pieces several parts build on.

The numpy twins are in :mod:`escortopt.dynamics`, :mod:`escortopt.satisfaction`,
:mod:`escortopt.belief` and :mod:`escortopt.rewards`; tests check they agree to 1e-9.
"""

from ._methods import _INFORMATION_EXPRS as _INFORMATION_EXPRS
from ._methods import _SATISFACTION_EXPRS as _SATISFACTION_EXPRS
from .avoid import (
    bicycle_pa_reward,
    bicycle_pa_reward_unclipped,
    expected_avoid,
    log_avoid,
    log_avoid_exact,
    log_avoid_full,
    log_reach,
    pa_reward,
    pa_reward_expr,
    pa_reward_full,
    pa_reward_full_expr,
)
from .detection import FORMS, TIE_RTOL, detection_info_expr, detection_information, escort_looks_expr
from .dynamics import (
    BICYCLE_PARAMS,
    bicycle_ode,
    bicycle_rollout,
    bicycle_rollout_unclipped,
    bicycle_step,
    bicycle_step_unclipped,
    rollout,
    unicycle_ode,
    unicycle_step,
    unicycle_step_unclipped,
)
from .moving import (
    causal_variance,
    causal_variance_expr,
    counted_variance,
    log_avoid_moving,
    mi_ucb_reward_moving,
    moving_causal_variance_expr,
    moving_escort_reward_expr,
    moving_looks_expr,
    moving_predicted_variance_expr,
    pa_reward_moving,
    pa_reward_moving_expr,
    se_reward_moving,
    si_reward_moving,
    smoothed_variance,
    smoothed_variance_expr,
    track,
    track_expr,
    track_values,
)
from .rewards import binary_entropy, escort_reward_expr, mi_ucb_reward, predicted_information, se_reward, si_reward

__all__ = [
    "BICYCLE_PARAMS",
    "FORMS",
    "TIE_RTOL",
    "bicycle_ode",
    "bicycle_pa_reward",
    "bicycle_pa_reward_unclipped",
    "bicycle_rollout",
    "bicycle_rollout_unclipped",
    "bicycle_step",
    "bicycle_step_unclipped",
    "binary_entropy",
    "causal_variance",
    "causal_variance_expr",
    "counted_variance",
    "detection_info_expr",
    "detection_information",
    "escort_looks_expr",
    "escort_reward_expr",
    "expected_avoid",
    "log_avoid",
    "log_avoid_exact",
    "log_avoid_full",
    "log_avoid_moving",
    "log_reach",
    "mi_ucb_reward",
    "mi_ucb_reward_moving",
    "moving_causal_variance_expr",
    "moving_escort_reward_expr",
    "moving_looks_expr",
    "moving_predicted_variance_expr",
    "pa_reward",
    "pa_reward_expr",
    "pa_reward_full",
    "pa_reward_full_expr",
    "pa_reward_moving",
    "pa_reward_moving_expr",
    "predicted_information",
    "rollout",
    "se_reward",
    "se_reward_moving",
    "si_reward",
    "si_reward_moving",
    "smoothed_variance",
    "smoothed_variance_expr",
    "track",
    "track_expr",
    "track_values",
    "unicycle_ode",
    "unicycle_step",
    "unicycle_step_unclipped",
]
