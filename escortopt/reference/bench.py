"""Timings of the compiled kernels (test and bench code: no product module imports it)."""

from __future__ import annotations

import time

import numpy as np

from ..kernels import pa_reward, pa_reward_full, rollout_positions


def bench_pa_reward_full(K: int = 1000, T: int = 20, N: int = 20, repeats: int = 31, seed: int = 0) -> dict:
    """Median seconds of :func:`pa_reward_full` against :func:`pa_reward` on K unicycle
    samples of T steps among N objects, printed and returned.

    Two scenes: ``spread`` (objects uniform over the region the samples sweep, anisotropic
    covariances of condition numbers up to 50, the isotropic kernel given var = trace/2)
    and ``near`` (every object within a few metres of the samples' start, so neither kernel
    culls anything: the per-term cost)."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(-0.6, 0.6, (K, T))
    P = rollout_positions(np.array([0.0, 50.0, 0.0]), U, 4.0, 1.0, 0.6)
    goal = np.array([100.0, 50.0])
    lam = np.exp(rng.uniform(np.log(0.5), np.log(25.0), (N, 2)))
    th = rng.uniform(0, np.pi, N)
    R = np.stack([np.stack([np.cos(th), -np.sin(th)], -1), np.stack([np.sin(th), np.cos(th)], -1)], -1)
    cov = np.einsum("nij,nj,nkj->nik", R, lam, R)
    var = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
    scenes = {"spread": np.stack([rng.uniform(0, 100, N), rng.uniform(20, 80, N)], -1),
              "near": np.stack([rng.uniform(0, 8, N), rng.uniform(46, 54, N)], -1)}

    def median_time(f, *args):
        f(*args)  # compiled (or loaded from the cache) outside the timing
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f(*args)
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    out = {}
    for name, mean in scenes.items():
        full = median_time(pa_reward_full, P, mean, cov, goal, 0.95, 3.0, 25.0)
        iso = median_time(pa_reward, P, mean, var, goal, 0.95, 3.0, 25.0)
        out[name] = {"full_s": full, "isotropic_s": iso, "ratio": full / iso}
        print(f"{name:7s} K={K} T={T} N={N}: full {full * 1e3:.3f} ms, isotropic {iso * 1e3:.3f} ms, "
              f"ratio {full / iso:.2f} (median of {repeats})")
    return out
