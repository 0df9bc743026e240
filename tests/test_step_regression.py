"""The team planners' results, bit for bit: a regression test for speed work (issue 20).

Each case runs a few replanning steps of a team on the bench's mid-episode problem
(:func:`studies.bench.bench_context`) and hashes everything the steps produce: every
robot's plan, applied control and reward, and the generators' states after the steps (so a
change in how many random numbers are drawn shows too).  The digests were computed on the
commit issue 20 starts from (56d4868); a speed-up that changes any bit of any result
fails here.  The moving-world cases (``moving-*``: the same problems with issue 19's moving
objects and motion-aware belief, :func:`studies.bench.moving_context`) have digests of their
own, computed on 40ed1ff (before the moving step's speed work).

The compiled kernels are built for the host CPU, and on a CPU without fused multiply-add
their rounding differs (legitimately), so the digests are only checked on x86-64 hosts
with AVX2 and FMA (the machine they were made on).
"""

from __future__ import annotations

import hashlib
import platform
from dataclasses import replace

import numpy as np
import pytest

from solvers import DecentralisedTeam
from studies.bench import bench_context, fast_team, moving_context


def _host_has_fma_avx2() -> bool:
    if platform.machine() not in ("x86_64", "AMD64"):
        return False
    try:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features()
        return bool(features.get("fma")) and bool(features.get("avx2"))
    except Exception:  # pragma: no cover - no way to tell
        return False


pytestmark = pytest.mark.skipif(not _host_has_fma_avx2(), reason="the digests were made with AVX2 and FMA kernels")


def _digest(ctx, solver: str, steps: int) -> str:
    """sha256 of ``steps`` team steps of ``solver`` on ``ctx`` (the same problem each step,
    the planners warm-starting from their last plans)."""
    planner = DecentralisedTeam(solver)
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    h = hashlib.sha256()
    for _ in range(steps):
        plan = planner.plan(ctx)
        for controls, first, st in zip(plan.controls, plan.first, plan.stats, strict=True):
            h.update(np.ascontiguousarray(controls, dtype=float).tobytes())
            h.update(np.ascontiguousarray(first, dtype=float).tobytes())
            h.update(repr((st.get("reward"), st.get("iterations"), st.get("success"), st.get("nonfinite"),
                           st.get("final_std"), st.get("effective_samples"), st.get("evaluations"))).encode())
    for agent in planner.agents:
        h.update(repr(agent.solver.rng.bit_generator.state).encode())
    return h.hexdigest()


def _method(ctx, method: str):
    return replace(ctx, config=ctx.config.replace(method=method))


def _fast(ctx):
    _, solver, fctx = fast_team(ctx)
    return fctx, solver


def _case(name: str):
    """(context, solver, steps) of a named case."""
    if name == "dec-cem-bench":  # the bench's step: 3 escorts, K = 500, SE
        return bench_context(), "cem", 2
    if name == "dec-cem-k200-si-1":
        return _method(bench_context(escorts=1, samples=200), "si"), "cem", 2
    if name == "dec-cem-k200-mi-ucb-2":
        return _method(bench_context(escorts=2, samples=200), "mi-ucb"), "cem", 2
    if name == "dec-cem-far-objects":  # 200 objects: most out of the escorts' reach
        return bench_context(escorts=2, samples=200, n_objects=200), "cem", 2
    if name == "fast-team-si-far":
        ctx, solver = _fast(_method(bench_context(escorts=3, samples=200, n_objects=200), "si"))
        return ctx, solver, 2
    if name.startswith("fast-team-"):  # the samplers study's mppi-200x1-1round, 1-3 escorts
        ctx, solver = _fast(bench_context(escorts=int(name.rsplit("-", 1)[1]), samples=200))
        return ctx, solver, 3
    if name == "icem-mi-ucb-2":
        return _method(bench_context(escorts=2, samples=200), "mi-ucb"), "icem", 2
    if name == "predictive-sampling-se-2":
        return bench_context(escorts=2, samples=200), "predictive-sampling", 2
    if name.startswith("moving-"):  # issue 19's moving world (studies.bench.moving_context) of a case above
        return _moving_case(name)
    raise KeyError(name)


def _moving_case(name: str):
    if name == "moving-dec-cem-bench":  # the bench's moving step
        return moving_context(bench_context()), "cem", 2
    if name == "moving-dec-cem-k200-se-3":
        return moving_context(bench_context(escorts=3, samples=200)), "cem", 2
    if name == "moving-dec-cem-k200-mi-ucb-2":
        return moving_context(_method(bench_context(escorts=2, samples=200), "mi-ucb")), "cem", 2
    if name == "moving-dec-cem-k200-si-1":
        return moving_context(_method(bench_context(escorts=1, samples=200), "si")), "cem", 2
    if name == "moving-dec-cem-far-objects":
        return moving_context(bench_context(escorts=2, samples=200, n_objects=200)), "cem", 2
    if name == "moving-dec-cem-t13-se-2":  # a horizon that is not a multiple of 4, K not of the block
        return moving_context(bench_context(escorts=2, samples=150, horizon=13)), "cem", 2
    if name == "moving-fast-team-3":
        ctx, solver = _fast(moving_context(bench_context(escorts=3, samples=200)))
        return ctx, solver, 3
    raise KeyError(name)


DIGESTS = {
    "dec-cem-bench": "670e26f9b8a68f5d6bb8985356cfb69963161fb058a8f19ea5ae6f2bd585358e",
    "dec-cem-k200-si-1": "6a66f6b825a8e263cfec2b52d134ddd3c97c2c1b285a74341c284f01468eebe9",
    "dec-cem-k200-mi-ucb-2": "6dd6701426a0841ebeab3fad0862adda34fa990d0f8eedb96c609112405386a0",
    "dec-cem-far-objects": "32cd06ddbfec44e113c42bb5884d40a21ff6d6090faea6c962c61cbfc6eb471e",
    "fast-team-1": "05793b9a2fea28b5ed1949a66f387fd4d1bf2b4c60e873d5e88335558f151760",
    "fast-team-2": "59a1f77db8036d0fda25d12fc1fc0164650b8bc7959cde48aafdc748621f55c0",
    "fast-team-3": "037d325ab5f45bfcb571e9c119c147d2f90f294e81a5d15e80dbc3387e9c7881",
    "fast-team-si-far": "205d0e66cd12a780437a013600fddebba4da44b2bc2027f518faa74907e82711",
    "icem-mi-ucb-2": "3827338aa6ad2a818171a2534e764fe6e9d755c21387bd1e209fa1c8887fffc3",
    "predictive-sampling-se-2": "e9ad43a6cdd98c6e92c2e81ced8794da1a0940cda2f893890f1836f18db51b7e",
}
"""The digests of the start commit (56d4868), per case."""

MOVING_DIGESTS = {
    "moving-dec-cem-bench": "f3cc016c7564f8d033c7ea80bf5c8122103df6871e788d1fbac5966bd5bbefc4",
    "moving-dec-cem-k200-se-3": "b863bcc0eb007a923fe2ddcb78f8091fd9ec07eaae7f3e6fedd9e9954c8c10ba",
    "moving-dec-cem-k200-mi-ucb-2": "5d4552c45eea80b8bd39aead471d0e049e33b8ffe0d420a71f7777e686c3dcdb",
    "moving-dec-cem-k200-si-1": "b782270ef7d9f4a560e99513b43cb766a3582be6f34c4d94baf0cbc61822b03b",
    "moving-dec-cem-far-objects": "8065f73077d1a1901b053d9bd16f200e5ccb9dfaf132c915c7aa09706e29f3b2",
    "moving-dec-cem-t13-se-2": "f53503e9cc45518e81f82b810378a567692122103d62caee1b90faabdab5bf1d",
    "moving-fast-team-3": "3c2f4362e39ef698300c0b51cdb570122819c0096e6f8ac24e57e7963cfd1da5",
}
"""The moving-world cases' digests, computed on 40ed1ff (before the moving step's speed work
after issue 20)."""


@pytest.mark.parametrize("name", sorted(DIGESTS))
def test_team_steps_are_bit_for_bit_those_of_the_start_commit(name):
    ctx, solver, steps = _case(name)
    assert _digest(ctx, solver, steps) == DIGESTS[name]


@pytest.mark.parametrize("name", sorted(MOVING_DIGESTS))
def test_moving_team_steps_are_bit_for_bit_those_of_40ed1ff(name):
    ctx, solver, steps = _case(name)
    assert _digest(ctx, solver, steps) == MOVING_DIGESTS[name]
