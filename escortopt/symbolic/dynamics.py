"""The robot models as CasADi functions: the unicycle's step and rollout, the bicycle's.

The bicycle's ``bicycle_step`` is :meth:`escortopt.robots.Bicycle.step` itself (the
controls clipped to their bounds, the speed clipped piecewise to ``[0, v_max]`` inside the
step: :func:`escortopt.robots.bicycle_step_expr`), and ``bicycle_rollout`` /
``bicycle_pa_reward`` roll it out.  ``bicycle_rollout_unclipped(T)`` (x0, U, dt, l_f,
l_r -> X) and ``bicycle_pa_reward_unclipped(T, N)`` (x0, U, mean, variance, goal, dt, l_f,
l_r, P_O, r_O, r_D -> reward) are the twin the gradient solvers plan on
(:meth:`~escortopt.robots.Bicycle.sym_rollout`: the speed affine in the accelerations):
smooth, and the same motion where U is within its bounds and the speed X[3, 1:] within
[0, v_max], which a planner keeps as constraints.  One step of each robot's smooth twin is
``unicycle_step_unclipped`` / ``bicycle_step_unclipped``, and ``unicycle_ode`` /
``bicycle_ode`` their continuous-time right-hand side (state, control, parameters ->
state_dot), for controllers that take the dynamics a step or a derivative at a time.  (The
PA rewards on these rollouts are in :mod:`escortopt.symbolic.avoid`.)  The numpy twins are
in :mod:`escortopt.dynamics` and :mod:`escortopt.robots`.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from ._common import SX, _rollout_expr, _solvers_bicycle, _step_expr


def _make_unicycle_step() -> ca.Function:
    state, u, v, dt = SX.sym("state", 3), SX.sym("turn_rate"), SX.sym("speed"), SX.sym("dt")
    return ca.Function("unicycle_step", [state, u, v, dt], [_step_expr(state, u, v, dt)],
                       ["state", "turn_rate", "speed", "dt"], ["next_state"])


unicycle_step = _make_unicycle_step()


BICYCLE_PARAMS = ("l_f", "l_r", "delta_max", "a_min", "a_max", "v_max")
"""The bicycle functions' parameter inputs after ``dt``, in order (``escortopt.params.Robot``'s fields)."""


def _make_bicycle_step() -> ca.Function:
    from ..robots import bicycle_step_expr

    x, u, dt = SX.sym("state", 4), SX.sym("control", 2), SX.sym("dt")
    p = [SX.sym(n) for n in BICYCLE_PARAMS]
    return ca.Function("bicycle_step", [x, u, dt, *p], [bicycle_step_expr(x, u, dt, *p)],
                       ["state", "control", "dt", *BICYCLE_PARAMS], ["next_state"])


bicycle_step = _make_bicycle_step()


def _make_unicycle_step_unclipped() -> ca.Function:
    state, u, v, dt = SX.sym("state", 3), SX.sym("turn_rate"), SX.sym("speed"), SX.sym("dt")
    return ca.Function("unicycle_step_unclipped", [state, u, v, dt], [_step_expr(state, u, v, dt)],
                       ["state", "turn_rate", "speed", "dt"], ["next_state"])


unicycle_step_unclipped = _make_unicycle_step_unclipped()
"""state (3), turn_rate, speed, dt -> next_state (3): the unicycle's exact step with the turn
rate not clipped (the same expression as :data:`unicycle_step`); within ``[-u_max, u_max]``
it is :meth:`escortopt.robots.Unicycle.step`."""


def _make_bicycle_step_unclipped() -> ca.Function:
    x, u, dt, l_f, l_r = SX.sym("state", 4), SX.sym("control", 2), SX.sym("dt"), SX.sym("l_f"), SX.sym("l_r")
    x1 = _solvers_bicycle().sym_step(x, u, dt, ca.vertcat(l_f, l_r))
    return ca.Function("bicycle_step_unclipped", [x, u, dt, l_f, l_r], [x1], ["state", "control", "dt", "l_f", "l_r"],
                       ["next_state"])


bicycle_step_unclipped = _make_bicycle_step_unclipped()
"""state (4) = (x, y, psi, v), control (2) = (a, delta), dt, l_f, l_r -> next_state (4): one
step of the bicycle's unclipped closed form (:meth:`escortopt.robots.Bicycle.sym_step`, the
speed affine in the acceleration), smooth; where the controls are within their bounds and
the speed within ``[0, v_max]`` over the step it is :data:`bicycle_step`."""


def _make_unicycle_ode() -> ca.Function:
    x, u, v = SX.sym("state", 3), SX.sym("turn_rate"), SX.sym("speed")
    return ca.Function("unicycle_ode", [x, u, v], [ca.vertcat(v * ca.cos(x[2]), v * ca.sin(x[2]), u)],
                       ["state", "turn_rate", "speed"], ["state_dot"])


unicycle_ode = _make_unicycle_ode()
"""state (3), turn_rate, speed -> state_dot (3): the unicycle's continuous-time right-hand
side (v cos theta, v sin theta, u); :data:`unicycle_step_unclipped` is its exact solution
with the turn rate held for dt."""


def _make_bicycle_ode() -> ca.Function:
    x, u, l_f, l_r = SX.sym("state", 4), SX.sym("control", 2), SX.sym("l_f"), SX.sym("l_r")
    beta = ca.atan(l_r / (l_f + l_r) * ca.tan(u[1]))
    xdot = ca.vertcat(x[3] * ca.cos(x[2] + beta), x[3] * ca.sin(x[2] + beta), x[3] * ca.sin(beta) / l_r, u[0])
    return ca.Function("bicycle_ode", [x, u, l_f, l_r], [xdot], ["state", "control", "l_f", "l_r"], ["state_dot"])


bicycle_ode = _make_bicycle_ode()
"""state (4) = (x, y, psi, v), control (2) = (a, delta), l_f, l_r -> state_dot (4): the
kinematic bicycle's continuous-time right-hand side (v cos(psi + beta), v sin(psi + beta),
v sin(beta) / l_r, a), beta = atan(l_r / (l_f + l_r) tan delta), unclipped;
:data:`bicycle_step_unclipped` is its exact solution with the controls held for dt."""


@cache
def rollout(T: int) -> ca.Function:
    """X (3, T+1) of a unicycle from x0 under T turn rates (clipped to +-u_max)."""
    x0, U, v, dt, u_max = SX.sym("x0", 3), SX.sym("U", T), SX.sym("speed"), SX.sym("dt"), SX.sym("u_max")
    return ca.Function("rollout", [x0, U, v, dt, u_max], [_rollout_expr(x0, U, v, dt, u_max)],
                       ["x0", "U", "speed", "dt", "u_max"], ["X"])


@cache
def bicycle_rollout(T: int) -> ca.Function:
    """X (4, T+1) of a kinematic bicycle from x0 = (x, y, psi, v) under U (T, 2) =
    (acceleration, steering angle): T steps of :data:`bicycle_step` (the library's exact
    step: the controls clipped to their bounds, the speed piecewise to [0, v_max])."""
    x0, U, dt = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("dt")
    p = [SX.sym(n) for n in BICYCLE_PARAMS]
    cols, x = [x0], x0
    for t in range(T):
        x = bicycle_step(x, U[t, :].T, dt, *p)
        cols.append(x)
    return ca.Function("bicycle_rollout", [x0, U, dt, *p], [ca.horzcat(*cols)],
                       ["x0", "U", "dt", *BICYCLE_PARAMS], ["X"])


@cache
def bicycle_rollout_unclipped(T: int) -> ca.Function:
    """X (4, T+1) of the bicycle's unclipped closed form (the speed affine in the
    accelerations, the controls not clipped): :meth:`escortopt.robots.Bicycle.sym_rollout`,
    what the gradient solvers plan on, keeping U within its bounds and the speed X[3, 1:]
    within [0, v_max] as constraints; there it equals :func:`bicycle_rollout`."""
    x0, U, dt, l_f, l_r = SX.sym("x0", 4), SX.sym("U", T, 2), SX.sym("dt"), SX.sym("l_f"), SX.sym("l_r")
    X = _solvers_bicycle().sym_rollout(x0, U, dt, ca.vertcat(l_f, l_r))
    return ca.Function("bicycle_rollout_unclipped", [x0, U, dt, l_f, l_r], [X], ["x0", "U", "dt", "l_f", "l_r"],
                       ["X"])
