"""The roofline (``python tools/roofline.py``): the work counters against
hand counts on tiny cases, their replicas of the kernels' branches against the kernels
themselves, the peak loop, and the table's rows.  No timed assertion beyond the peak loop
beating its own scalar build (by several times)."""

import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from escortopt import prediction, sampling
from escortopt.kernels import SE_CODE, avoid, looks, rollouts
from tools import roofline as rf

ROOT = Path(__file__).resolve().parents[1]
F = rf.FACTOR_FLOPS


def _flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((x for x in text.splitlines() if x.startswith("flags")), "")
    return set(line.split(":", 1)[-1].split())


def _numba_targets_the_host() -> bool:
    """Whether numba compiles for this host's CPU (no NUMBA_CPU_NAME / NUMBA_CPU_FEATURES pin)."""
    from numba.core import config

    return config.CPU_NAME is None and config.CPU_FEATURES is None


_TARGET_LOOP = """
import json
from numba import njit
from tools import roofline as rf
f = njit("float64(float64[::1], int64, float64)", fastmath=True)(rf._fma_chains)
inner = max(rf.innermost_loops(f.inspect_asm(f.signatures[0])), key=lambda lp: sum(lp["instructions"].values()))
print(json.dumps({"vector_fma": rf.is_vector_fma_loop(inner), "lanes": inner["lanes"]}))
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86-64 targets")
@pytest.mark.parametrize("cpu", ["haswell", "skylake-avx512", "znver4"])
def test_the_peak_loop_is_recognised_as_compiled_for_each_x86_target(cpu):
    # compiled (not run) for another CPU in a child: AVX-512 targets unroll the 10 chains twice
    env = {**os.environ, "NUMBA_CPU_NAME": cpu, "NUMBA_CPU_FEATURES": ""}
    out = subprocess.run([sys.executable, "-c", _TARGET_LOOP], env=env, cwd=ROOT, capture_output=True, text=True,
                         check=True)
    loop = json.loads(out.stdout.strip().splitlines()[-1])
    assert loop["vector_fma"] and loop["lanes"] == (8 if cpu == "znver4" else 4)


def test_the_avoid_factor_is_counted_as_its_operations():
    # dx, dy; dx^2 + dy^2 and x inv (3 + 1); the exp: 2 + 10 x 2 + 1 + 6; 1 - amp e (2); the product (1)
    assert rf.EXP_NEG_FLOPS == 2 + 20 + 1 + 6
    assert rf.FACTOR_FLOPS == 2 + 4 + rf.EXP_NEG_FLOPS + 2 + 1


def test_the_factor_loop_alone_counts_every_factor():
    X = np.zeros((5, 8))
    w = rf.work_mul_factors(X, X, 1, 4, 0, *(np.zeros(8),) * 4, np.ones(8))
    assert (w.flops, w.units, w.bytes) == (F * 3 * 8, 3 * 8, 8 * (2 * 3 * 8 + 6 * 8))


def test_pa_reward_count_one_object_two_samples():
    # T = 3 poses, K = 2 samples (one block), 1 object beside sample 0: not culled
    X = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    Y = np.zeros((3, 2))
    mean, var = np.array([[1.0, 1.0]]), np.array([1.0])
    args = (np.zeros(2), 0.95, 3.0, 25.0, avoid._chunk(0.95), avoid._blocks(2))
    w = rf.work_pa_reward(X, Y, mean, var, *args)
    # log P_reach 6 a pose + 1 a sample; one culling test (10, a division); the amplitude (a
    # division); 2 x 3 factors; one flush: a log and an add a sample; the block's sum (2)
    assert w.flops == 6 * 3 * 2 + 2 + 10 + 1 + F * 6 + 2 + 2
    assert (w.div, w.libm, w.units) == (2, 2, 6)
    assert w.bytes == 8 * (2 * 3 * 2 + 3 + 2 + 2)
    # the object far away: culled, no factors, the flush still runs
    far = rf.work_pa_reward(X, Y, np.array([[500.0, 500.0]]), var, *args)
    assert far.flops == 6 * 3 * 2 + 2 + 10 + 2 + 2 and (far.div, far.libm, far.units) == (1, 2, 0)


@pytest.mark.parametrize("seed", range(3))
def test_the_culling_replicas_never_cull_what_the_kernels_use(seed):
    # an object the kernel multiplies into a block (its log avoid there is not 0), or counts
    # in range, is one the replica keeps for that block; and most objects are culled somewhere
    rng = np.random.default_rng(seed)
    K, T, N = 200, 12, 30
    X = np.cumsum(rng.normal(0, 2, (T, K)), 0) + np.sort(rng.uniform(0, 400, K))  # the blocks apart in x
    Y = np.cumsum(rng.normal(0, 2, (T, K)), 0) + rng.uniform(0, 50, K)
    mean, var = rng.uniform(-20, 420, (N, 2)) * [1, 0.2], np.exp(rng.uniform(0, 3, N))
    blocks = avoid._blocks(K)
    kept = rf.pa_kept(X, Y, mean, var, 3.0, blocks)
    in_range = rf.visit_kept(X, Y, mean, 17.0, blocks)
    reach = avoid._log_reach(X, Y, np.zeros(2), 25.0)
    block_of = np.repeat(np.arange(len(blocks) - 1), np.diff(blocks))
    for i in range(N):
        one = (mean[i:i + 1], var[i:i + 1])
        used = avoid._pa_reward(X, Y, *one, np.zeros(2), 0.95, 3.0, 25.0, avoid._chunk(0.95), blocks) != reach
        assert kept[block_of[used], i].all()
        counted = avoid._visit_counts(X, Y, mean[i:i + 1], 17.0, blocks)[0] > 0
        assert in_range[block_of[counted], i].all()
    assert 0 < kept.sum() < kept.size and 0 < in_range.sum() < in_range.size


def test_flushes_follow_the_chunks():
    # T = 5 factors an object in chunks of 3: 3 fit, the next 2 flush first; then the last flush
    assert rf._flushes(1, 5, 3) == (2, 2)
    assert rf._flushes(11, 20, 230) == (1, 220)  # 11 objects of 20 fit in 230: only the final flush
    assert rf._flushes(12, 20, 230) == (2, 20)


def test_visit_counts_and_rollout_counts():
    X = np.array([[0.0, 1.0, 2.0], [0.5, 1.5, 2.5]])  # 2 poses, 3 samples
    Y = np.zeros((2, 3))
    w = rf.work_visit_counts(X, Y, np.array([[0.0, 0.0], [900.0, 0.0]]), 17.0, avoid._blocks(3))
    # two box tests (7 each); the near object's 2 x 3 distance tests (6 each); the far one culled
    assert (w.flops, w.units) == (2 * 7 + 6 * 6, 6)
    U = np.zeros((4, 5))  # T = 4, K = 5
    r = rf.work_rollout(np.zeros(3), U, 2.0, 1.0, 0.6, np.empty((2, 4, 5)))
    assert (r.flops, r.div, r.libm, r.units) == (50 * 20 + 3, 20, 2, 20)
    trig = rf.work_rollout(np.zeros(3), U, 2.0, 1.0, 2.0, np.empty((2, 4, 5)))  # half turns up to 1: sin, cos
    assert (trig.flops, trig.libm) == (19 * 20 + 3, 2 * 20 + 2)


def test_own_pairs_delta_count_one_pair():
    T, K = 4, 2
    P = np.zeros((K, 1, T, 2))
    P[:, 0, :, 0] = np.arange(T)
    pa = avoid.pa_samples(P)
    model = avoid.avoid_model(0.95, 3.0)
    mean = np.array([[1.0, 1.0]])
    counts = np.array([[2.0, 0.0]])  # the own poses see object 0 from sample 0 only
    info_base, terms_base, out = np.ones((1, K)), np.zeros((1, 1, K)), np.zeros((1, K))
    w = rf.work_own_pairs_delta(pa, mean, info_base, counts, 1.0, terms_base, model, out)
    # the new information (2); b and the box test (11, 2 divisions); the amplitude (a division);
    # T factors; one log and its add; the change added (2)
    assert w.flops == 2 + 11 + 1 + F * T + 1 + 2
    assert (w.div, w.libm, w.units) == (3, 1, T)


def test_se_reduction_counts_each_branch_of_the_entropy():
    lp = np.array([[math.log(0.3), math.log(0.9), 0.0]])
    w = rf.work_method_reward(SE_CODE, lp, lp.copy())
    # p < 1/2: 1 - p, two products, the sum (4), exp and log1p; p >= 1/2: 3, exp, expm1, log;
    # p = 1: q = 0, one product and the sum (2), exp and expm1; per value twice, and 2 for the change
    assert w.flops == 2 * (4 + 3 + 2) + 2 * 3
    assert w.libm == 2 * (2 + 3 + 2)


def test_se_reduction_from_the_current_terms_counts_the_entropy_once():
    lp = np.array([[math.log(0.3), math.log(0.9), 0.0]])
    w = rf.work_method_reward_from(SE_CODE, lp, np.zeros_like(lp))
    # the entropy of lp only (the current terms are fixed with the joint samples), 2 for the change
    assert w.flops == (4 + 3 + 2) + 2 * 3 and w.libm == 2 + 3 + 2 and w.units == 3


def test_the_clipped_draw_counts_the_draw_and_the_clip():
    rng = np.random.default_rng(4)
    n, D = 1000, 40
    raw, spare = rng.bit_generator.random_raw(n * D), rng.bit_generator.random_raw(64 + n * D // 16)
    out, ok = np.empty(n * D), np.empty(n * D, dtype=np.bool_)
    mean, std, lo, hi = np.zeros(D), np.ones(D), np.full(D, -1.0), np.full(D, 1.0)
    assert sampling._draw_clipped(raw, spare, out, ok, mean, std, lo, hi) >= 0
    w = rf.work_draw_clipped(raw, spare, out, ok, mean, std, lo, hi)
    d = rf.work_draw(raw, spare, out, ok)
    assert w.flops == d.flops + 2 * n * D and w.units == n * D and w.libm == d.libm


def test_the_ziggurat_replay_uses_the_kernels_spare_words():
    rng = np.random.default_rng(3)
    n = 20_000
    raw = rng.bit_generator.random_raw(n)
    spare = rng.bit_generator.random_raw(64 + n // 16)
    out, ok = np.empty(n), np.empty(n, dtype=np.bool_)
    used = sampling._draw(raw, spare, out, ok)
    replay = rf._slow_replay(raw, spare)
    assert used > 0 and replay.s == used
    w = rf.work_draw(raw, spare, out, ok)
    assert w.units == n and w.flops > n and w.libm > 0


def _looks_inputs(seed: int):
    """A rollout's planes and objects around it: some far, some on the path, some by its
    ends, with stds from 0.3 to 6 m."""
    rng = np.random.default_rng(seed)
    K, T = 96, 20
    U = rng.uniform(-0.6, 0.6, (K, T))
    U[:8] = 0.0  # straight paths
    P = rollouts.rollout_positions(np.array([0.0, 0.0, 0.3]), U, 3.0, 1.0, 0.6)
    X, Y = (np.ascontiguousarray(a) for a in (P[..., 0].T, P[..., 1].T))
    mean = np.concatenate([rng.uniform(-20, 80, (14, 2)), [[0.0, 0.0], [1.0, -12.0], [60.0, 20.0], [200.0, 0.0]]])
    std = np.exp(rng.uniform(np.log(0.3), np.log(6.0), len(mean)))
    return X, Y, mean, std


@pytest.mark.parametrize("seed", range(3))
def test_the_corridor_replica_sees_the_pairs_the_kernel_sees(seed):
    X, Y, mean, std = _looks_inputs(seed)
    N, K = len(mean), X.shape[1]
    rule = prediction.look_rule()
    lm, det, seen = np.zeros((N, K)), np.zeros((N, K)), np.zeros((N, K), np.bool_)
    looks._escort_looks_k(X, Y, mean, std, 12.0, 0.9, rule, lm, det, seen)
    mine = rf.seen_pairs(X, Y, mean, std, 12.0, rule)
    assert 0 < seen.sum() < seen.size
    np.testing.assert_array_equal(mine, seen)
    w = rf.work_escort_looks(X, Y, mean, std, 12.0, 0.9, rule, lm, det, seen)
    assert w.units >= seen.sum() and w.flops > 0 and w.libm >= seen.sum()


def test_corridor_count_of_one_pair_by_hand():
    # one straight sample of 3 poses 2 m apart along x, one object on it mid-way (std 1),
    # R = 12: within the cut, both ends within the cut and within 6 std (both caps), seen
    X, Y = np.array([[0.0], [2.0], [4.0]]), np.zeros((3, 1))
    mean, std = np.array([[2.0, 0.5]]), np.array([1.0])
    rule = prediction.look_rule()
    w = rf.work_escort_looks(X, Y, mean, std, 12.0, 1.0, rule, np.zeros((1, 1)), np.zeros((1, 1)),
                             np.zeros((1, 1), np.bool_))
    g = rf.GL_NODES
    per_call = 3 * 2 + 2 * 2 + 18 * g + 3 + 7  # 2 segments (3 + 2 divisions); the geometry; the cut; the box
    # the scan: 2 segments (12), the first is a new nearest (4; the second only ties); the sqrt,
    # the spacing, the cut; the object is nearest the interior vertex's end of segment 0: 1
    search = 2 * 12 + 4 + 4 + 1
    caps = 4 + 1 + 2 + (17 + 16 + 1) + 2 * (25 * g + 2) + (6 * g + 3) + 1  # tests, masses, 2 discs, chord, T pg
    seen = 3  # log_miss and detections
    assert w.flops == per_call + search + caps + seen
    assert w.div == 2 * 2 + 2 * g + 1 + 4 + 2 * (3 * g + 1) + (g + 2)
    assert w.libm == 2 + 2 + 2 * g + g + 1  # the segments' hypots, the caps' hypots, 3 quadratures, the log1p
    assert w.units == 1


def test_stream_bandwidth_and_perf_check_report_numbers_or_reasons():
    bw = rf.stream_bandwidth(n=100_000, repeats=2)
    assert bw["gbs"] > 0 and math.isfinite(bw["gbs"]) and bw["best_gbs"] >= bw["gbs"]
    assert isinstance(rf.perf_counters(), str)


def test_the_peak_loop_vectorises_and_beats_its_scalar_build():
    peak = rf.peak_flops(seconds=0.01, repeats=5)
    scalar = rf.peak_flops(seconds=0.01, repeats=5, scalar=True)
    assert math.isfinite(peak["gflops"]) and peak["gflops"] > 0
    if {"avx2", "fma"} <= _flags() and _numba_targets_the_host():
        assert peak["vector_fma"]
    assert not scalar["vector_fma"]
    # the best of 5 (the machine's other load only lowers a rate); a vectorised FMA loop is
    # several times its scalar build (4 lanes, fused)
    assert peak["best_gflops"] > scalar["best_gflops"]


def test_innermost_loops_reads_a_loop_of_packed_instructions():
    asm = "\n".join(["f:", ".LBB0_1:", "\tvmovupd\t(%rdx), %ymm1", ".LBB0_2:", "\tvfmadd231pd\t%ymm1, %ymm2, %ymm3",
                     "\tvmulpd\t%ymm1, %ymm1, %ymm4", "\tvdivsd\t%xmm1, %xmm1, %xmm1", "\tjne\t.LBB0_2",
                     "\tvaddpd\t%ymm1, %ymm1, %ymm1", "\tjne\t.LBB0_1", "\tretq"])
    loops = rf.innermost_loops(asm)
    assert len(loops) == 1  # the outer loop holds the inner one
    assert loops[0]["lanes"] == 4 and loops[0]["flops_per_lane"] == 3
    assert loops[0]["packed"] == {"vfmadd231pd": 1, "vmulpd": 1}


def test_the_tool_passes_its_options_on_and_refuses_bad_ones(monkeypatch, tmp_path, capsys):
    seen = {}
    monkeypatch.setattr(rf, "run_roofline", lambda **kw: seen.update(kw))
    assert rf.main(["--repeats", "3", "--json", str(tmp_path / "r.json")]) == 0
    assert seen == {"repeats": 3, "json_path": str(tmp_path / "r.json"), "markdown_path": None}
    assert rf.main([]) == 0 and seen["repeats"] == 15
    seen.clear()
    assert rf.main(["--repeats", "0"]) == 2
    assert rf.main(["--markdown", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --repeats must be an integer >= 1, got 0",
                   f"error: output file {str(tmp_path)!r} is a directory"]
    assert seen == {}


def test_the_tool_runs_as_a_script():
    out = subprocess.run([sys.executable, "tools/roofline.py", "--help"], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    assert "--repeats" in out.stdout and "--markdown" in out.stdout


@pytest.mark.slow  # about 15 s: three bench settings run, every call replayed
def test_the_table_has_every_kernel_row(tmp_path):
    bw = rf.stream_bandwidth(n=200_000, repeats=1)
    res = rf.roofline_rows(repeats=1, bandwidth=bw, l2_bandwidth=bw)
    rows = {r["kernel"]: r for r in res["rows"]}
    assert list(rows) == [k.row for k in rf.KERNELS] + ["step_kernels"]
    for k in rf.KERNELS:
        r = rows[k.row]
        assert r["calls"] > 0 and r["flops_per_call"] > 0 and r["bytes_per_call"] > 0 and r["ms_per_run"] > 0
        assert 0 < r["fraction_of_peak"] and r["bound_gflops"] <= res["peak_in_turn"]["gflops"]
        assert r["bandwidth_level"] in ("L2", "mem")
    total = rows["step_kernels"]
    assert res["step_ms_in_turn"]["median"] > 0 and 0 < total["bound_gflops"] <= res["peak_in_turn"]["gflops"]
    assert total["fraction_of_bound"] == pytest.approx(total["gflops"] / total["bound_gflops"])
    # the step's breakdown: 10 PA rewards, 30 escort iterations, 6 rounds, 12 mates' counts
    assert [rows[n]["calls"] for n in ("pa_reward", "escort_pairs_delta", "round_base_terms",
                                       "round_mates_visit_counts")] == [10, 30, 6, 12]
    step = [r for r in res["rows"] if r["setting"] == "step" and r["calls"]]
    assert rows["step_kernels"]["flops_per_call"] == pytest.approx(sum(r["flops_per_call"] * r["calls"]
                                                                       for r in step))
    results = {"machine": {"processor": "x", "python": "3", "numpy": "2", "numba": "0"},
               "peak": rf.peak_flops(seconds=0.005, repeats=2), "scalar": rf.peak_flops(0.005, 2, True),
               "bandwidth": bw, "l2_bandwidth": bw, "perf": "not here", "loops": None, **res}
    table = rf.markdown(results).splitlines()
    assert all(any(line.startswith(f"| {name} |") for line in table) for name in rows)
    path = tmp_path / "run.json"
    path.write_text(__import__("json").dumps(results))
    runs = rf.runs_table([path, path]).splitlines()
    assert runs[0] == "| row | run 1 | run 2 |" and len(runs) == 5 + len(rows)


@pytest.mark.slow  # about 15 s a target: the kernels compiled afresh in a subprocess
@pytest.mark.parametrize("cpu", [None, "haswell", "znver4"])
def test_the_compiled_loops_hold_the_counted_flops(cpu):
    # None: numba's target here; the others compiled (not run) for an AVX2 and an AVX-512 CPU
    if cpu is not None and platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("x86-64 targets")
    loops = rf.compiled_loops(cpu)
    vector = cpu is not None or ({"avx2", "fma"} <= _flags() and _numba_targets_the_host())
    for name, lp in loops.items():
        if name == "_fast":  # scalar without AVX-512: 1 multiply per draw, in unrolled copies
            assert not vector or lp["lanes"] > 1 or (lp["scalar_flops"] % lp["counted_flops"] == 0
                                                     and lp["scalar_flops"] > 0)
            continue
        if vector or lp["lanes"] > 1:  # (a target without AVX2, such as numba's generic, may not vectorise)
            assert lp["flops_per_lane"] == lp["counted_flops"], (name, lp["packed"])
        if vector:
            assert lp["lanes"] >= (8 if cpu == "znver4" else 4), name
