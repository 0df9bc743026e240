"""The team planners' results, bit for bit on a pinned target and to a tolerance everywhere:
a regression test for speed work.

Each case runs a few replanning steps of a team on the bench's mid-episode problem
(:func:`escortopt.studies.bench.bench_context`, and :func:`escortopt.studies.bench.moving_context` for the
``moving-*`` cases) and records everything the steps produce: every robot's plan, applied
control and statistics, and the generators' states after the steps (so a change in how
many random numbers are drawn shows too).

A compiled kernel's bits follow the CPU it is compiled for: numba builds the kernels for
the host (an AVX-512 host vectorises and rounds its loops otherwise than an AVX2 one) and
numpy dispatches its vector routines by the CPU.  So the bits are asserted on one target,
pinned, and the rest is a stated tolerance:

* on any x86-64 host with AVX2 and FMA (with or without AVX-512), the cases run in a child
  process on the reference target :data:`REFERENCE_TARGET` (numba compiling for Haswell
  with Haswell's features, numpy dispatching to ``X86_V3`` at most), and the sha256 of each
  case's results must be its digest in :data:`DIGESTS`: a speed change that alters any bit
  of any result fails on every such host;
* on every host, on its own targets (aarch64 included), each case's results must agree
  with the reference target's, stored in ``tests/data/step_regression.npz``, to
  :data:`RTOL` / :data:`ATOL`, and the generators' states exactly.

The digests were computed on the host-compiled kernels of an AVX2 machine (Zen 3), where
the pinned target gives the same bits; ``python tests/test_step_regression.py --record``
rewrites the stored arrays on the reference target, for a change that means to alter
results.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from escortopt.solvers import DecentralisedTeam
from escortopt.studies.bench import bench_context, fast_team, moving_context


def _host_has_fma_avx2() -> bool:
    """Whether this host can run the reference target's code (x86-64 with AVX2 and FMA)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return False
    import llvmlite.binding as llvm

    features = llvm.get_host_cpu_features()
    return bool(features.get("fma")) and bool(features.get("avx2"))


REFERENCE_TARGET = {"NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": "", "NPY_ENABLE_CPU_FEATURES": "X86_V3"}
"""The environment that pins the kernels' target: numba compiles for Haswell with Haswell's
own features (AVX2 and FMA, no AVX-512, whatever the host has), numpy dispatches to no more
than ``X86_V3`` (AVX2 and FMA)."""


def _pinned_env() -> dict[str, str]:
    """This process's environment on the reference target (numpy takes no list of features
    to disable beside the list to enable)."""
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    return {**env, **REFERENCE_TARGET}
RTOL, ATOL = 1e-7, 1e-9
"""How far a case's numbers may be from the reference target's on another target (seen: at
most 1e-11 relative with numba's generic target and numpy's baseline dispatch)."""
REFERENCE = Path(__file__).with_name("data") / "step_regression.npz"
"""The reference target's results of every case (``CASE:KEY`` arrays, :func:`_run`'s trace)."""


STATS = ("reward", "iterations", "success", "nonfinite", "final_std", "effective_samples", "evaluations")
"""The statistics of a robot's step that a case records."""


def _run(ctx, solver: str, steps: int) -> tuple[str, dict[str, np.ndarray]]:
    """``steps`` team steps of ``solver`` on ``ctx`` (the same problem each step, the
    planners warm-starting from their last plans): the sha256 digest of everything they
    produce (every robot's plan, applied control and statistics, then the generators'
    states after the steps, so a change in how many random numbers are drawn shows too),
    and the same as arrays (the trace compared to a tolerance)."""
    planner = DecentralisedTeam(solver)
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    h = hashlib.sha256()
    trace: dict[str, np.ndarray] = {}
    for t in range(steps):
        plan = planner.plan(ctx)
        for r, (controls, first, st) in enumerate(zip(plan.controls, plan.first, plan.stats, strict=True)):
            h.update(np.ascontiguousarray(controls, dtype=float).tobytes())
            h.update(np.ascontiguousarray(first, dtype=float).tobytes())
            stats = tuple(st.get(k) for k in STATS)
            h.update(repr(stats).encode())
            trace[f"{t}/{r}/controls"] = np.array(controls, dtype=float)
            trace[f"{t}/{r}/first"] = np.array(first, dtype=float)
            trace[f"{t}/{r}/stats"] = np.array([np.nan if v is None else float(v) for v in stats])
    for r, agent in enumerate(planner.agents):
        state = repr(agent.solver.rng.bit_generator.state)
        h.update(state.encode())
        trace[f"rng/{r}"] = np.frombuffer(state.encode(), dtype=np.uint8)
    return h.hexdigest(), trace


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
    if name.startswith("moving-"):  # the moving world (escortopt.studies.bench.moving_context) of a case above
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
"""The moving-world cases' digests, computed on 40ed1ff (before the moving step's speed work)."""


CASES = sorted({**DIGESTS, **MOVING_DIGESTS})


@pytest.fixture(scope="module")
def pinned(tmp_path_factory) -> dict[str, np.ndarray]:
    """Every case run once in a child process on the reference target."""
    path = tmp_path_factory.mktemp("pinned") / "runs.npz"
    subprocess.run([sys.executable, __file__, str(path)], env=_pinned_env(), check=True, cwd=Path(__file__).parent)
    with np.load(path) as runs:
        return dict(runs)


@pytest.mark.skipif(not _host_has_fma_avx2(), reason="the reference target (Haswell: AVX2, FMA) needs an x86-64 "
                                                     "host with AVX2 and FMA")
@pytest.mark.parametrize("name", CASES)
def test_team_steps_are_bit_for_bit_the_digests_on_the_reference_target(pinned, name):
    assert bytes(pinned[f"{name}:digest"]).decode() == {**DIGESTS, **MOVING_DIGESTS}[name]


@pytest.mark.parametrize("name", CASES)
def test_team_steps_agree_with_the_reference_on_this_hosts_target(name):
    _, trace = _run(*_case(name))
    with np.load(REFERENCE) as ref:
        stored = {key.split(":", 1)[1]: ref[key] for key in ref.files if key.startswith(f"{name}:")}
    stored.pop("digest")
    assert sorted(trace) == sorted(stored)
    for key, value in trace.items():
        if key.startswith("rng/"):
            assert np.array_equal(value, stored[key]), key
        else:
            np.testing.assert_allclose(value, stored[key], rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=key)


def _write_runs(path: str, names: list[str]) -> None:
    """Run the named cases in this process and save their digests and traces to ``path``
    (an ``.npz``: ``NAME:digest`` and ``NAME:KEY`` for each entry of its trace)."""
    arrays: dict[str, np.ndarray] = {}
    for name in names:
        digest, trace = _run(*_case(name))
        arrays[f"{name}:digest"] = np.frombuffer(digest.encode(), dtype=np.uint8)
        arrays.update({f"{name}:{key}": value for key, value in trace.items()})
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    # python tests/test_step_regression.py OUT.npz [CASE ...]: run cases here (the pinned child's side);
    # python tests/test_step_regression.py --record: rewrite the stored reference on the reference target
    if sys.argv[1:] == ["--record"]:
        REFERENCE.parent.mkdir(exist_ok=True)
        if not _host_has_fma_avx2():
            sys.exit("the reference target (Haswell) needs an x86-64 host with AVX2 and FMA")
        subprocess.run([sys.executable, __file__, str(REFERENCE)], env=_pinned_env(), check=True)
        with np.load(REFERENCE) as ref:
            for case in CASES:  # for DIGESTS and MOVING_DIGESTS
                print(f'"{case}": "{bytes(ref[case + ":digest"]).decode()}",')
    else:
        _write_runs(sys.argv[1], sys.argv[2:] or CASES)
