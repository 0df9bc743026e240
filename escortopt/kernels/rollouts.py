"""Compiled rollouts: the unicycle's and the kinematic bicycle's positions for K control
sequences at once (the numpy references are :mod:`escortopt.dynamics` and
:mod:`escortopt.robots`; see :mod:`escortopt.kernels` for the tricks and the layout).

Self-contained: its compiled functions call only compiled functions of this file
(numba's cache checks a function against its own file only)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _half_turn(a):
    """(sin a, cos a, sin(a)/a) for |a| <= 1/2 by Taylor polynomials (error < 1e-17)."""
    a2 = a * a
    sinc = 1.0 + a2 * (-1.0 / 6 + a2 * (1.0 / 120 + a2 * (-1.0 / 5040 + a2 * (
        1.0 / 362880 + a2 * (-1.0 / 39916800 + a2 * (1.0 / 6227020800 + a2 * (-1.0 / 1307674368000)))))))
    cos = 1.0 + a2 * (-0.5 + a2 * (1.0 / 24 + a2 * (-1.0 / 720 + a2 * (1.0 / 40320 + a2 * (
        -1.0 / 3628800 + a2 * (1.0 / 479001600 + a2 * (-1.0 / 87178291200 + a2 / 20922789888000)))))))
    return a * sinc, cos, sinc


@njit(cache=True)
def _rollout(x0, Ut, v, dt, u_max, out):
    """Fill out (2, T, K) with the positions after each control of Ut (T, K)."""
    T, K = Ut.shape
    x, y = np.full(K, x0[0]), np.full(K, x0[1])
    c, s = np.full(K, math.cos(x0[2])), np.full(K, math.sin(x0[2]))
    step = v * dt
    small = 0.5 * dt * u_max <= 0.5  # every half-turn angle is in the polynomials' range
    for t in range(T):
        for k in range(K):
            a = 0.5 * dt * min(max(Ut[t, k], -u_max), u_max)
            if small:
                sa, ca, sinc = _half_turn(a)
            else:
                sa, ca = math.sin(a), math.cos(a)
                sinc = sa / a if a != 0.0 else 1.0
            cm, sm = c[k] * ca - s[k] * sa, s[k] * ca + c[k] * sa  # heading at mid-step, th + a
            x[k] += step * sinc * cm
            y[k] += step * sinc * sm
            c[k], s[k] = cm * ca - sm * sa, sm * ca + cm * sa  # th + 2a
            out[0, t, k] = x[k]
            out[1, t, k] = y[k]


def rollout_positions(x0, U, v, dt, u_max) -> np.ndarray:
    """Positions (K, T, 2) after each of the T controls of every row of U (K, T): a view
    of a (2, T, K) buffer (see the module docstring)."""
    Ut = np.ascontiguousarray(np.asarray(U, dtype=float).T)
    out = np.empty((2, *Ut.shape))
    _rollout(np.asarray(x0, dtype=float), Ut, float(v), float(dt), float(u_max), out)
    return out.transpose(2, 1, 0)


@njit(cache=True)
def _bicycle(x0, At, Dt, dt, l_f, l_r, delta_max, a_min, a_max, v_max, out):
    """Fill out (2, T, K) with the bicycle's positions under accelerations At and steering
    angles Dt (T, K): the exact arc of each step, the speed clipped to [0, v_max] inside
    the step (escortopt.robots.bicycle_arc).  The heading is carried as (cos, sin)."""
    T, K = At.shape
    x, y = np.full(K, x0[0]), np.full(K, x0[1])
    c, s = np.full(K, math.cos(x0[2])), np.full(K, math.sin(x0[2]))
    v = np.full(K, min(max(x0[3], 0.0), v_max))
    ratio = l_r / (l_f + l_r)
    for t in range(T):
        for k in range(K):
            a = min(max(At[t, k], a_min), a_max)
            q = ratio * math.tan(min(max(Dt[t, k], -delta_max), delta_max))  # tan(beta)
            r = 1.0 / math.sqrt(1.0 + q * q)
            cb, sb = r, q * r  # cos(beta), sin(beta)
            v0 = v[k]
            v1 = v0 + a * dt
            if a < 0.0 and v1 < 0.0:
                arc, v1 = v0 * v0 / (-2.0 * a), 0.0
            elif a > 0.0 and v1 > v_max:
                ts = (v_max - v0) / a
                arc, v1 = v0 * ts + 0.5 * a * ts * ts + v_max * (dt - ts), v_max
            else:
                arc = v0 * dt + 0.5 * a * dt * dt
            h = 0.5 * sb / l_r * arc
            if abs(h) <= 0.5:
                sh, ch, sinc = _half_turn(h)
            else:
                sh, ch = math.sin(h), math.cos(h)
                sinc = sh / h
            cd, sd = c[k] * cb - s[k] * sb, s[k] * cb + c[k] * sb  # psi + beta
            cm, sm = cd * ch - sd * sh, sd * ch + cd * sh  # psi + beta + h
            x[k] += arc * sinc * cm
            y[k] += arc * sinc * sm
            ch2, sh2 = ch * ch - sh * sh, 2.0 * sh * ch  # psi + 2h
            c[k], s[k] = c[k] * ch2 - s[k] * sh2, s[k] * ch2 + c[k] * sh2
            v[k] = v1
            out[0, t, k] = x[k]
            out[1, t, k] = y[k]


def bicycle_positions(x0, U, dt, l_f, l_r, delta_max, a_min, a_max, v_max) -> np.ndarray:
    """Bicycle positions (K, T, 2) under controls U (K, T, 2) = (a, delta): a view of a
    (2, T, K) buffer (see the module docstring)."""
    U = np.asarray(U, dtype=float)
    At, Dt = np.ascontiguousarray(U[..., 0].T), np.ascontiguousarray(U[..., 1].T)
    out = np.empty((2, *At.shape))
    _bicycle(np.asarray(x0, dtype=float), At, Dt, float(dt), float(l_f), float(l_r), float(delta_max), float(a_min),
             float(a_max), float(v_max), out)
    return out.transpose(2, 1, 0)
