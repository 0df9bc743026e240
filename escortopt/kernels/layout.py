"""The kernels' array layout: coordinate planes with the samples last (see
:mod:`escortopt.kernels`).  Plain numpy, no compiled code."""

from __future__ import annotations

import numpy as np


def _planes(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y planes of positions P (K, T, 2) or (K, A, T, 2), samples last:
    (T, K) or (A, T, K), C-contiguous (no copy for the views this module returns)."""
    Q = np.asarray(P, dtype=float)
    Q = Q.transpose((Q.ndim - 1, *tuple(range(1, Q.ndim - 1)), 0))  # (2, ..., K)
    if not Q.flags.c_contiguous:
        Q = np.ascontiguousarray(Q)
    return Q[0], Q[1]


def stack_positions(paths: list[np.ndarray]) -> np.ndarray:
    """Stack A position arrays (K, T, 2) into (K, A, T, 2), as a view of a (2, A, T, K)
    buffer (see the module docstring)."""
    K, T = np.shape(paths[0])[:2]
    buf = np.empty((2, len(paths), T, K))
    for a, p in enumerate(paths):
        buf[:, a] = np.asarray(p, dtype=float).transpose(2, 1, 0)
    return buf.transpose(3, 1, 2, 0)
