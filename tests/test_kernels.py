"""The compiled kernels give the numpy reference's numbers (to 1e-9, the pruning bound
being far below that), on random inputs and through the whole planner."""

from dataclasses import replace

import numpy as np
import pytest

from escortopt import dynamics, kernels
from escortopt import satisfaction as sat
from escortopt.belief import Belief, visit_counts
from escortopt.rewards import EscortModel, EscortScorer
from escortopt.studies.bench import bench_context


def _inputs(seed, K=50, A=2, T=12, N=15):
    rng = np.random.default_rng(seed)
    U = rng.uniform(-0.8, 0.8, (K, T))
    x0 = np.array([rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(-3, 3)])
    mean = rng.uniform(0, 100, (N, 2))
    var = np.exp(rng.uniform(np.log(1e-4), np.log(100), N))
    P = rng.uniform(0, 100, (K, A, T, 2))
    return rng, U, x0, mean, var, P


@pytest.mark.parametrize("seed", range(4))
def test_rollout_matches_reference(seed):
    _, U, x0, *_ = _inputs(seed)
    U[0] = 0.0  # straight line
    U[1, ::2] = 1e-12  # the sinc limit
    ref = dynamics.rollout(x0, U, 3.0, 0.7, 0.6)[:, 1:, :2]
    np.testing.assert_allclose(kernels.rollout_positions(x0, U, 3.0, 0.7, 0.6), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_visit_counts_match_reference(seed):
    _, _, _, mean, _, P = _inputs(seed)
    flat = P.reshape(P.shape[0], -1, 2)
    np.testing.assert_array_equal(kernels.visit_counts(flat, mean, 17.0), visit_counts(flat, mean, 17.0))


@pytest.mark.parametrize("seed", range(4))
def test_avoid_terms_and_pa_reward_match_reference(seed):
    _, _, _, mean, var, P = _inputs(seed)
    ref_terms = sat.log_avoid_terms(sat.sq_dist(P, mean), var, 0.9, 3.0)
    np.testing.assert_allclose(kernels.log_avoid_terms(P, mean, var, 0.9, 3.0), ref_terms, rtol=1e-12, atol=1e-12)
    Pa = P[:, 0]
    ref = sat.log_avoid_closed(Pa, mean, var, 0.9, 3.0) + sat.log_reach(Pa, (50.0, 40.0), 25.0)
    got = kernels.pa_reward(Pa, mean, var, np.array([50.0, 40.0]), 0.9, 3.0, 25.0)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)


def test_product_flush_keeps_long_products_exact():
    # 400 objects on the path with P_O near 1: the raw product would underflow to 0
    rng = np.random.default_rng(9)
    P = np.zeros((3, 30, 2)) + rng.normal(0, 0.1, (3, 30, 2))
    mean = rng.normal(0, 0.5, (400, 2))
    var = np.full(400, 1e-3)
    ref = sat.log_avoid_closed(P, mean, var, 0.9999, 3.0)
    assert ref.max() < -5000  # exp of this underflows
    got = kernels.pa_reward(P, mean, var, np.zeros(2), 0.9999, 3.0, 1e9)
    np.testing.assert_allclose(got, ref, rtol=1e-12)


def test_pruned_terms_are_within_the_stated_bound():
    # every term sits just past the pruning threshold: the kernel drops them all
    b = 9.0 + 1.0
    d = np.sqrt(2 * b * (kernels.PRUNE_Z + 1e-9))
    P = np.array([[[d, 0.0]] * 20])
    mean = np.zeros((20, 2))
    ref = sat.log_avoid_closed(P, mean, np.ones(20), 0.95, 3.0)[0]
    got = kernels.pa_reward(P, mean, np.ones(20), np.zeros(2), 0.95, 3.0, 1e12)[0]
    assert got == pytest.approx(0.0, abs=1e-20)  # pruned
    assert abs(got - ref) <= 20 * 20 * 4.3e-18


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
@pytest.mark.parametrize("seed", range(3))
def test_escort_scorer_backends_agree(method, seed):
    rng, _U, _x0, mean, var, P = _inputs(seed)
    belief = Belief(mean=mean, info=1.0 / var)
    others = rng.integers(0, 3, (P.shape[0], len(var))).astype(float)
    own = rng.uniform(0, 100, (P.shape[0], 12, 2))
    args = (method, belief, P, others, EscortModel(20.0, 0.8, 0.95, 3.0))
    ref = EscortScorer(*args, backend="numpy")(own)
    got = EscortScorer(*args, backend="numba")(own)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("robot", [0, 1, 3])
def test_planner_objectives_agree_between_backends(robot):
    ctx = bench_context(samples=64)
    slow = replace(ctx, config=ctx.config.replace(planner=replace(ctx.config.planner, backend="numpy")))
    rng = np.random.default_rng(robot)
    Us = {r: rng.normal(0, 0.3, (64, 20, 1)) for r in range(len(ctx.team))}  # (K, T, nu), unicycle nu = 1
    fast_obj, slow_obj = ctx.objective(robot), slow.objective(robot)
    others = {o: Us[o] for o in fast_obj.others}
    np.testing.assert_allclose(fast_obj.condition(others)(Us[robot]), slow_obj.condition(others)(Us[robot]),
                               rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_exact_estimator_kernels_match_reference(seed):
    _, _, _, mean, var, P = _inputs(seed, K=20, N=8)
    Z, logw = sat.gauss_hermite_2d(5)
    got = kernels.log_avoid_exact_terms(P, mean, var, Z, logw, 0.95, 3.0).sum(-1)
    np.testing.assert_allclose(got, sat.log_avoid_exact(P, mean, var, 0.95, 3.0, 5), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("method", ["se", "si"])
def test_exact_escort_scorer_backends_agree(method):
    rng, _U, _x0, mean, var, P = _inputs(5, K=20, N=8)
    belief = Belief(mean=mean, info=1.0 / var)
    others = rng.integers(0, 3, (20, 8)).astype(float)
    own = rng.uniform(0, 100, (20, 12, 2))
    args = (method, belief, P, others, EscortModel(20.0, 0.8, 0.95, 3.0, "exact", 5))
    np.testing.assert_allclose(EscortScorer(*args, backend="numba")(own), EscortScorer(*args, backend="numpy")(own),
                               rtol=1e-10, atol=1e-12)


def test_exact_pa_objective_agrees_between_backends():
    ctx = bench_context(samples=16)
    cfg = ctx.config.replace(planner=replace(ctx.config.planner, estimator="exact", quadrature_points=4))
    fast = replace(ctx, config=cfg)
    slow = replace(ctx, config=cfg.replace(planner=replace(cfg.planner, backend="numpy")))
    U = np.random.default_rng(0).normal(0, 0.3, (16, 20, 1))  # (K, T, nu)
    np.testing.assert_allclose(fast.objective(0).condition({})(U), slow.objective(0).condition({})(U),
                               rtol=1e-10, atol=1e-10)


def test_far_objects_are_culled_without_changing_any_result():
    # 400 objects over a 2 km square, trajectories in one corner: most are culled by the
    # bounding-box test, and every kernel still matches the numpy reference
    rng = np.random.default_rng(11)
    mean = rng.uniform(0, 2000, (400, 2))
    mean[:5] = rng.uniform(0, 60, (5, 2))  # a few near ones
    var = np.exp(rng.uniform(np.log(0.01), np.log(25), 400))
    P = rng.uniform(0, 60, (30, 2, 12, 2))
    np.testing.assert_allclose(kernels.log_avoid_terms(P, mean, var, 0.95, 3.0),
                               sat.log_avoid_terms(sat.sq_dist(P, mean), var, 0.95, 3.0), rtol=1e-12, atol=1e-14)
    goal = np.array([50.0, 50.0])
    np.testing.assert_allclose(kernels.pa_reward(P[:, 0], mean, var, goal, 0.95, 3.0, 25.0),
                               sat.log_avoid_closed(P[:, 0], mean, var, 0.95, 3.0) + sat.log_reach(P[:, 0], goal, 25.0),
                               rtol=1e-12, atol=1e-12)
    flat = P.reshape(30, -1, 2)
    np.testing.assert_array_equal(kernels.visit_counts(flat, mean, 10.0), visit_counts(flat, mean, 10.0))
    Z, logw = sat.gauss_hermite_2d(3)
    np.testing.assert_allclose(kernels.log_avoid_exact_terms(P, mean, var, Z, logw, 0.95, 3.0).sum(-1),
                               sat.log_avoid_exact(P, mean, var, 0.95, 3.0, 3), rtol=1e-12, atol=1e-12)


def test_polynomial_exp_is_within_its_stated_error():
    z = np.linspace(0.0, kernels.PRUNE_Z, 400_001)
    got = np.array([kernels.avoid._exp_neg(v) for v in z[::7]])
    assert np.max(np.abs(got / np.exp(-z[::7]) - 1)) < kernels.EXP_REL_ERROR
    # and inside the vectorised loop, on every point of the grid: a single factor per row
    X, Y = np.sqrt(2 * z)[None, :], np.zeros((1, z.size))
    prod = np.ones(z.size)
    kernels.avoid._mul_factors(X, Y, 0, 1, 0, np.zeros(z.size), np.zeros(z.size), np.ones(z.size),
                               np.full(z.size, 0.5), prod)
    inside = z < kernels.PRUNE_Z
    e = np.exp(-z[inside])
    assert np.all(np.abs(prod[inside] - (1 - e)) <= kernels.EXP_REL_ERROR * e + 2.3e-16)
    assert np.all(prod[~inside] == 1.0)  # pruned


def _one_step_factors(X, Y, t0, t1, k0, mx, my, amp, inv, prod):
    """The factor loop as it was before its speed work: one step of t a pass (the reference of the
    four-step loop, compiled below with the kernels' flags)."""
    exp_neg, prune = kernels.avoid._exp_neg, kernels.PRUNE_Z
    n = prod.shape[0]
    for t in range(t0, t1):
        xt, yt = X[t, k0:k0 + n], Y[t, k0:k0 + n]
        for j in range(n):
            dx = xt[j] - mx[j]
            dy = yt[j] - my[j]
            z = (dx * dx + dy * dy) * inv[j]
            f = 1.0 - amp[j] * exp_neg(min(z, prune))
            prod[j] *= f if z < prune else 1.0


def test_four_step_factor_loop_is_the_one_step_loop_bit_for_bit():
    from numba import njit

    one_step = njit(fastmath=kernels.avoid._SIMD)(_one_step_factors)
    rng = np.random.default_rng(11)
    for _ in range(200):  # any span of steps (remainders of 0-3), any block, pruned terms among them
        T, K = int(rng.integers(1, 45)), int(rng.integers(1, 300))
        n = int(rng.integers(1, K + 1))
        k0 = int(rng.integers(0, K - n + 1))
        t0 = int(rng.integers(0, T))
        t1 = int(rng.integers(t0, T + 1))
        X, Y = rng.normal(0, 20, (T, K)), rng.normal(0, 20, (T, K))
        mx, my = rng.normal(0, 20, n), rng.normal(0, 20, n)
        b = 9 + rng.exponential(10, n)
        start = rng.uniform(0.01, 1, n)
        want, got = start.copy(), start.copy()
        one_step(X, Y, t0, t1, k0, mx, my, 0.95 * 9 / b, 0.5 / b, want)
        kernels.avoid._mul_factors(X, Y, t0, t1, k0, mx, my, 0.95 * 9 / b, 0.5 / b, got)
        np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))


def _one_pose_counts(X, Y, mean, sensing_range, blocks):
    """The visit counts as they were before their speed work: one pose a pass (the reference of the
    four-pose loop, compiled below with the kernels' flags)."""
    box_of, box_d2 = kernels.avoid._block_box, kernels.avoid._box_d2
    n_pose, K = X.shape
    r2 = sensing_range * sensing_range
    out = np.zeros((mean.shape[0], K))
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        box = box_of(X, Y, k0, k1)
        for i in range(mean.shape[0]):
            mx, my = mean[i, 0], mean[i, 1]
            if box_d2(box, mx, my) >= r2:
                continue
            row = out[i, k0:k1]
            for p in range(n_pose):
                xp, yp = X[p, k0:k1], Y[p, k0:k1]
                for j in range(k1 - k0):
                    dx = xp[j] - mx
                    dy = yp[j] - my
                    row[j] += dx * dx + dy * dy < r2
    return out


def test_four_pose_visit_counts_are_the_one_pose_loop_exactly():
    from numba import njit

    one_pose = njit(fastmath=kernels.avoid._SIMD)(_one_pose_counts)
    rng = np.random.default_rng(12)
    for _ in range(100):
        T, K, N = int(rng.integers(1, 45)), int(rng.integers(1, 300)), int(rng.integers(0, 25))
        X, Y = rng.normal(0, 20, (T, K)), rng.normal(0, 20, (T, K))
        mean = rng.normal(0, 20, (N, 2))
        R = float(rng.uniform(1, 30))
        if N:  # poses on the range's edge, where the rounding of the squared distance decides
            X[0, 0], Y[0, 0] = mean[0, 0] + R, mean[0, 1]
            X[-1, -1], Y[-1, -1] = mean[-1, 0] + R * 0.6, mean[-1, 1] - R * 0.8
        blocks = kernels.avoid._blocks(K)
        np.testing.assert_array_equal(kernels.avoid._visit_counts(X, Y, mean, R, blocks),
                                      one_pose(X, Y, mean, R, blocks))


@pytest.mark.parametrize("dt, u_max", [(2.0, 1.0), (1.0, 3.0)])
def test_rollout_with_large_turns_matches_reference(dt, u_max):
    # half-turn angles beyond the polynomials' range take the libm path
    rng = np.random.default_rng(3)
    U = rng.uniform(-2 * u_max, 2 * u_max, (70, 15))
    U[0] = 0.0
    x0 = np.array([5.0, -3.0, 1.0])
    ref = dynamics.rollout(x0, U, 2.0, dt, u_max)[:, 1:, :2]
    np.testing.assert_allclose(kernels.rollout_positions(x0, U, 2.0, dt, u_max), ref, rtol=0, atol=1e-9)


def test_many_blocks_and_any_layout_match_reference():
    # K spans several culling blocks (and a partial last one); inputs in plain C layout
    K = 3 * kernels.BLOCK + 5 if kernels.BLOCK < 10_000 else 150
    _, _, _, mean, var, P = _inputs(7, K=K, A=2, T=9, N=11)
    ref_terms = sat.log_avoid_terms(sat.sq_dist(P, mean), var, 0.95, 3.0)
    np.testing.assert_allclose(kernels.log_avoid_terms(P, mean, var, 0.95, 3.0), ref_terms, rtol=1e-12, atol=1e-12)
    goal = np.array([10.0, 90.0])
    np.testing.assert_allclose(kernels.pa_reward(P[:, 1], mean, var, goal, 0.95, 3.0, 25.0),
                               sat.log_avoid_closed(P[:, 1], mean, var, 0.95, 3.0) + sat.log_reach(P[:, 1], goal, 25.0),
                               rtol=1e-12, atol=1e-9)
    flat = P.reshape(K, -1, 2)
    np.testing.assert_array_equal(kernels.visit_counts(flat, mean, 30.0), visit_counts(flat, mean, 30.0))
    stacked = kernels.stack_positions([P[:, 0], P[:, 1]])
    np.testing.assert_array_equal(stacked, P)
    X, _Y = kernels.layout._planes(stacked)
    assert X.base is not None and np.shares_memory(X, stacked)  # the planes are views, not copies
    rng = np.random.default_rng(1)
    belief = Belief(mean=mean, info=1.0 / var)
    others = rng.integers(0, 3, (K, len(var))).astype(float)
    own = rng.uniform(0, 100, (K, 9, 2))
    for method in ("se", "si", "mi-ucb"):
        args = (method, belief, P, others, EscortModel(30.0, 0.8, 0.95, 3.0))
        np.testing.assert_allclose(EscortScorer(*args, backend="numba")(own), EscortScorer(*args, backend="numpy")(own),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_objects_out_of_the_escorts_reach_are_summed_once_and_exactly(method):
    # own poses inside a 25 m disk; objects all over a 300 m square, many of them seen by
    # the others (nonzero counts) but out of this escort's reach
    rng = np.random.default_rng(4)
    K, T, N = 90, 8, 120
    centre = np.array([60.0, 60.0])
    ang, rad = rng.uniform(0, 2 * np.pi, (K, T)), 25.0 * np.sqrt(rng.uniform(0, 1, (K, T)))
    own = centre + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
    mean = rng.uniform(0, 300, (N, 2))
    var = np.exp(rng.uniform(np.log(0.1), np.log(30), N))
    belief = Belief(mean=mean, info=1.0 / var)
    P = rng.uniform(20, 140, (K, 1, T, 2))
    others = rng.integers(0, 3, (K, N)).astype(float)
    args = (method, belief, P, others, EscortModel(12.0, 0.8, 0.95, 3.0))
    fast = EscortScorer(*args, backend="numba", reach=(*centre, 25.0))
    assert 0 < len(fast.kernel.info) < N  # some objects really are out of reach
    np.testing.assert_allclose(fast(own), EscortScorer(*args, backend="numpy")(own), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
@pytest.mark.parametrize("objects", [20, 200])  # 200: most of them out of the escort's reach
def test_a_kernel_for_the_first_joint_samples_is_the_one_built_from_them(method, objects):
    # EscortKernel.first(k) slices its fixed part instead of building it again: it must be
    # the kernel of the first k joint samples bit for bit (sums, far products and all)
    from escortopt.solvers.samplers import RoundObjective

    ctx = bench_context(escorts=3, samples=130, n_objects=objects)
    ctx = replace(ctx, config=ctx.config.replace(method=method))
    escort = ctx.team.escorts[1]
    objective = ctx.objective(escort)
    models = ctx.team.models
    rng = np.random.default_rng(3)
    others = {o: (np.full((20, models[o].nu), 0.1 * o), np.full((20, models[o].nu), 0.4)) for o in objective.others}
    joint = RoundObjective(objective, others, models, 130, rng).joint
    full = objective.condition(joint)
    U = np.random.default_rng(4).uniform(-0.6, 0.6, (130, 20, 1))
    full(U)  # builds the scorer against all 130 joint samples
    for k in (1, 2, 63, 64, 65, 129, 130):
        fresh = objective.condition({o: J[:k] for o, J in joint.items()})
        derived = full.first(k)
        assert k in derived.scorers or k == 130  # derived, not built (k = K: built on its call)
        for _ in range(2):  # twice: a derived kernel keeps no state between calls
            np.testing.assert_array_equal(derived(U[:k]).view(np.int64), fresh(U[:k]).view(np.int64))
    if objects == 200:
        assert full.scorers[130].kernel.far is not None  # the far objects' products were recomputed


def test_two_far_sums_at_once_are_the_two_sums_bit_for_bit():
    # the escort kernel's far objects: their log avoid under the current information and under
    # the others' predicted one, summed in one pass (factors shared where the two agree)
    A = kernels.avoid
    rng = np.random.default_rng(13)
    for trial in range(40):
        n_pa, T, K = int(rng.integers(1, 3)), int(rng.integers(1, 30)), int(rng.integers(1, 200))
        N = int(rng.integers(0, 40))
        X, Y = rng.normal(0, 15, (n_pa, T, K)), rng.normal(0, 15, (n_pa, T, K))
        mean = rng.normal(0, 15, (N, 2))
        info = np.exp(rng.uniform(-3, 1, N))
        seen = rng.random((N, K)) < (0.0 if trial % 3 == 0 else 0.3)  # some blocks unchanged, some not
        info_two = info[:, None] + seen * rng.integers(1, 5, (N, K)) * 1.5625
        p_o = 0.95 if trial % 2 else 0.999  # chunks of 230 factors, or 111: flushed within a block
        model = A.avoid_model(p_o, 3.0)
        blocks = A._blocks(K)
        one = A._log_avoid_terms(X, Y, mean, info, info[:, None], *model, blocks, True)[:, 0]
        two = A._log_avoid_terms(X, Y, mean, info, info_two, *model, blocks, True)[:, 0]
        got_one, got_two = A._log_avoid_summed_two(X, Y, mean, info, info_two, *model, blocks)
        np.testing.assert_array_equal(got_one.view(np.int64), one.view(np.int64))
        np.testing.assert_array_equal(got_two.view(np.int64), two.view(np.int64))


def test_the_moving_kernels_copies_of_the_avoid_primitives_are_the_same_code_and_bits():
    # kernels/moving.py is self-contained (numba's cache checks a function against its own
    # file only), so it carries copies of avoid's exp, factor, flush, boxes and log P_reach
    import inspect

    from escortopt.kernels import avoid, moving

    for name in ("PRUNE_Z", "_SIMD", "_EXP_CENTRE", *(f"_C{n}" for n in range(11))):
        assert getattr(moving, name) == getattr(avoid, name), name
    for args in ((), (8, 0.25), (12, 0.5)):
        assert moving._exp_coefficients(*args) == avoid._exp_coefficients(*args)
    compiled = ("_exp_neg", "_factor", "_flush", "_block_box", "_box_d2", "_log_reach")
    for name in ("_exp_coefficients", *compiled):
        copy, original = getattr(moving, name), getattr(avoid, name)
        if name in compiled:
            assert copy.targetoptions == original.targetoptions, name
            copy, original = copy.py_func, original.py_func
        assert inspect.getsource(copy) == inspect.getsource(original), name

    def same(got, want):
        np.testing.assert_array_equal(np.asarray(got, float).view(np.int64), np.asarray(want, float).view(np.int64))

    # each copy compiled afresh with its own options: the dispatchers' overloads come from
    # the tree's on-disk cache, which other processes of a run write too (a full run once
    # loaded a moving._box_d2 whose results were fused multiply-adds in 12% of cases)
    import numba

    def fresh(module):
        return type("Fresh", (), {name: staticmethod(numba.njit(
            **{k: v for k, v in getattr(module, name).targetoptions.items() if k not in ("cache", "nopython")})(
                getattr(module, name).py_func)) for name in compiled})

    moving, avoid = fresh(moving), fresh(avoid)
    z = np.linspace(0.0, kernels.PRUNE_Z, 4001)
    same([moving._exp_neg(v) for v in z], [avoid._exp_neg(v) for v in z])
    rng = np.random.default_rng(14)
    for _ in range(200):
        x, y, mx, my = rng.normal(0, 20, 4)
        amp, inv = rng.uniform(0, 0.999), rng.exponential(0.05)
        same(moving._factor(x, y, mx, my, amp, inv), avoid._factor(x, y, mx, my, amp, inv))
    for _ in range(20):
        T, K = int(rng.integers(1, 30)), int(rng.integers(1, 200))
        X, Y = rng.normal(0, 20, (T, K)), rng.normal(0, 20, (T, K))
        k0 = int(rng.integers(0, K))
        k1 = int(rng.integers(k0 + 1, K + 1))
        box = np.array(moving._block_box(X, Y, k0, k1))
        same(box, avoid._block_box(X, Y, k0, k1))
        for mx, my in rng.normal(0, 30, (5, 2)):
            same(moving._box_d2(box, mx, my), avoid._box_d2(box, mx, my))
        goal, r_goal = rng.normal(0, 20, 2), float(rng.uniform(1, 30))
        same(moving._log_reach(X, Y, goal, r_goal), avoid._log_reach(X, Y, goal, r_goal))
        prod, acc = rng.uniform(1e-300, 1, K), rng.normal(0, 10, K)
        prod_two, acc_two = prod.copy(), acc.copy()
        moving._flush(prod, acc)
        avoid._flush(prod_two, acc_two)
        same(acc, acc_two)
        same(prod, prod_two)
