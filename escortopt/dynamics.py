"""Unicycle dynamics, exact for a turn rate held constant over one period.

State ``(x, y, theta)``; control: turn rate ``u`` (clipped to ``[-u_max, u_max]``);
fixed forward speed ``v``.  Integrating x' = v cos(theta), y' = v sin(theta),
theta' = u over ``dt`` with ``u`` constant gives, with ``a = u dt / 2``::

    x+ = x + v dt sinc(a) cos(theta + a)
    y+ = y + v dt sinc(a) sin(theta + a)
    theta+ = theta + u dt

(``sinc(a) = sin(a)/a``; this form is smooth through ``u = 0``, where it is the straight
line).  The symbolic twin is :func:`escortopt.symbolic.unicycle_step`.
"""

from __future__ import annotations

import numpy as np


def sinc(a: np.ndarray | float) -> np.ndarray:
    """Unnormalised sinc, sin(a)/a, exact at 0."""
    return np.sinc(np.asarray(a) / np.pi)


def step(state: np.ndarray, u: np.ndarray, v: float, dt: float, u_max: float) -> np.ndarray:
    """One exact step. state: (..., 3), u: (...) -> next state (..., 3)."""
    state = np.asarray(state, dtype=float)
    u = np.clip(u, -u_max, u_max)
    a = 0.5 * u * dt
    th = state[..., 2]
    s = v * dt * sinc(a)
    return np.stack([state[..., 0] + s * np.cos(th + a),
                     state[..., 1] + s * np.sin(th + a),
                     th + u * dt], axis=-1)


def rollout(x0: np.ndarray, U: np.ndarray, v: float, dt: float, u_max: float) -> np.ndarray:
    """Roll out a batch of control sequences without a Python loop over time.

    x0: (3,) or (K, 3) start state(s); U: (K, T) turn rates.
    Returns X: (K, T+1, 3) with X[:, 0] = x0.
    """
    U = np.clip(np.asarray(U, dtype=float), -u_max, u_max)
    K, T = U.shape
    x0 = np.broadcast_to(np.asarray(x0, dtype=float), (K, 3))
    X = np.empty((K, T + 1, 3))
    X[:, 0] = x0
    a = 0.5 * dt * U
    # heading at the start of each step: theta_0 + dt * cumulative turn before it
    X[:, 1:, 2] = x0[:, 2:3] + dt * np.cumsum(U, axis=1)
    th_mid = X[:, :-1, 2] + a
    s = (v * dt) * sinc(a)
    X[:, 1:, 0] = x0[:, 0:1] + np.cumsum(s * np.cos(th_mid), axis=1)
    X[:, 1:, 1] = x0[:, 1:2] + np.cumsum(s * np.sin(th_mid), axis=1)
    return X


def min_distance_along_step(state: np.ndarray, u: float, v: float, dt: float, u_max: float,
                            points: np.ndarray) -> np.ndarray:
    """Exact minimum distance from the path swept in one step to each point.

    The path of one step is a circular arc (a segment when ``u = 0``); this checks the
    whole arc, not only its end points.  state: (3,), points: (N, 2) -> (N,).
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if points.shape[0] == 0:
        return np.zeros(0)
    u = float(np.clip(u, -u_max, u_max))
    x, y, th = (float(c) for c in state)
    p0 = np.array([x, y])
    end = step(np.asarray(state, float), np.asarray(u), v, dt, u_max)[:2]
    sweep = u * dt
    if abs(sweep) < 1e-9:
        return arc_distance(points, p0, end, None, 0.0, sweep)
    rho = v / u  # signed turning radius: centre on the left for u > 0
    centre = p0 + rho * np.array([-np.sin(th), np.cos(th)])
    return arc_distance(points, p0, end, centre, abs(rho), sweep)


def arc_distance(points: np.ndarray, p0: np.ndarray, end: np.ndarray, centre: np.ndarray | None, radius: float,
                 sweep: float) -> np.ndarray:
    """Exact minimum distance (N,) from a circular arc to each point (N, 2): the arc from
    p0 to end around ``centre`` with ``radius``, turning by ``sweep`` rad (positive: to
    the left); the segment p0-end when ``abs(sweep) < 1e-9`` (``centre`` unused)."""
    d_end = np.minimum(np.linalg.norm(points - p0, axis=1), np.linalg.norm(points - end, axis=1))
    if abs(sweep) < 1e-9:  # straight segment
        seg = end - p0
        L2 = float(seg @ seg)
        t = np.clip((points - p0) @ seg / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(points))
        return np.linalg.norm(points - (p0 + t[:, None] * seg), axis=1)
    assert centre is not None, "an arc that turns has a centre"
    rel = points - centre
    # angle of each point around the centre, measured from the start point's angle,
    # in the direction of travel
    phi0 = np.arctan2(p0[1] - centre[1], p0[0] - centre[0])
    phi = np.arctan2(rel[:, 1], rel[:, 0]) - phi0
    if sweep < 0:
        phi = -phi
    phi = np.mod(phi, 2 * np.pi)
    on_arc = phi <= abs(sweep)
    radial = np.abs(np.linalg.norm(rel, axis=1) - radius)
    return np.where(on_arc, np.minimum(radial, d_end), d_end)
