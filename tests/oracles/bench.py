"""Timings of compiled kernels beside the product's (instruments the tests run small; no
product module imports them): the full-covariance PA reward against the isotropic one,
and a naive detection-aware prediction.  Run either on demand from the repository's root,
e.g. ``python -c "from tests.oracles.bench import bench_detection_prediction as b; b()"``."""

from __future__ import annotations

import time

import numpy as np

from escortopt.kernels import pa_reward, pa_reward_full, rollout_positions
from escortopt.studies.bench import bench_context

from .detection import p_detected_any_batch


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


def bench_detection_prediction(samples: int = 200, escorts: int = 3, horizon: int = 20, rays=(16, 64),
                               repeats: int = 5, seed: int = 0) -> list[dict]:
    """What a naive detection-aware prediction would cost per CEM iteration in the bench
    setting (:func:`escortopt.studies.bench.bench_context`: 1 PA + 3 escorts, 20 objects, the escorts
    mid-field): :func:`tests.oracles.detection.p_detected_any_kernel` for every (sample,
    object) pair against all the escorts' poses of that joint sample (escorts x horizon poses),
    recomputed from scratch.  Printed and returned (median seconds per iteration, per
    number of rays)."""
    ctx = bench_context(escorts=escorts, samples=samples, horizon=horizon)
    rng = np.random.default_rng(seed)
    team, cfg = ctx.team, ctx.config
    P = np.concatenate([team.models[r].positions(ctx.states[r], rng.uniform(-0.6, 0.6, (samples, horizon, 1)),
                                                 cfg.dynamics.dt) for r in team.escorts], axis=1)
    poses = np.ascontiguousarray(P)
    means, var = ctx.belief.mean, ctx.belief.variance
    out = np.empty((samples, len(var)))
    rows = []
    for n in rays:
        p_detected_any_batch(means, var, poses, cfg.sensor.range, 1.0, n, out)  # compile
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            p_detected_any_batch(means, var, poses, cfg.sensor.range, 1.0, n, out)
            times.append(time.perf_counter() - t0)
        rows.append({"rays": n, "seconds_per_iteration": float(np.median(times)), "pairs": out.size,
                     "poses_per_pair": poses.shape[1]})
        print(f"{n:>3} rays: {1e3 * rows[-1]['seconds_per_iteration']:.1f} ms per iteration "
              f"({out.size} (sample, object) pairs x {poses.shape[1]} poses)")
    return rows
