"""The detection-aware prediction (escortopt.prediction): its estimator against Monte
Carlo, the compiled twin against the numpy reference, and its use by the escorts'
scorers; the full-covariance belief and negative information (escortopt.belief)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from escortopt import detection, kernels, prediction
from escortopt import satisfaction as sat
from escortopt.belief import Belief
from escortopt.kernels import log_avoid_nodes
from escortopt.params import BeliefSettings, Config, ConfigError, Planner
from escortopt.rewards import EscortModel, EscortScorer
from escortopt.sensor import Measurements
from escortopt.solvers.cem_settings import Cem
from tests.oracles import detection as rd

R = 10.0


@pytest.fixture(scope="module")
def cases():
    """The realistic cases of rd.bench_cases (60), each escort's 20 poses apart,
    with a Monte Carlo truth of 'detected at least once' per escort and for the team."""
    means, var, poses, m, p_D = rd.bench_cases(60, seed=7)
    z = np.random.default_rng(8).standard_normal((200_000, 2))
    team = rd._mc_truth(means, var, poses, m, R, p_D, 1.0, z)
    single = rd._mc_truth(means, var, np.ascontiguousarray(poses[:, :20]), np.full(len(var), 20), R,
                                 np.ones(len(var)), 1.0, z)
    return means, var, poses, m, p_D, team, single


def test_one_escort_detected_at_least_once_against_monte_carlo(cases):
    """The corridor estimator of one escort's P(detected at least once), p_D = 1: within
    0.05 of Monte Carlo on every case (the module docstring's figure); independent looks
    are far off on the same cases (what a correlation-blind estimator gives)."""
    means, var, poses, _m, _p, _team, single = cases
    est, indep = [], []
    for i in range(len(var)):
        P = poses[i, :20][None]
        pg, _ = prediction.corridor(P, means[i:i + 1], np.sqrt(var[i:i + 1]), R)
        est.append(pg[0, 0])
        p_t = rd.p_in(np.hypot(*(poses[i, :20] - means[i]).T), np.sqrt(var[i]), R)
        indep.append(1 - np.prod(1 - p_t))
    err = np.abs(np.array(est) - single[:, 0])
    assert err.max() < 0.05
    assert err.mean() < 0.01
    assert np.abs(np.array(indep) - single[:, 0]).max() > 0.2


def test_team_estimate_and_expected_variance_against_monte_carlo(cases):
    """1-3 escorts, p_D 1 or 0.7: P(detected at least once) and the expected posterior
    variance E[v'] (over detect and miss, with the looks' count) against Monte Carlo:
    within 0.2 (P) and 0.2 s^2 (v') everywhere, 0.03 on average (escorts whose corridors
    overlap are combined as independent: the largest errors)."""
    means, var, poses, m, p_D, team, _single = cases
    P_est, V_est = [], []
    for i in range(len(var)):
        lm = det = 0.0
        for j in range(m[i] // 20):
            a, b = prediction.escort_looks(poses[i, 20 * j:20 * j + 20][None], means[i:i + 1], np.sqrt(var[i:i + 1]),
                                           R, p_D[i])
            lm, det = lm + a, det + b
        info = prediction.predicted_info(np.array([1 / var[i]]), lm[0], det[0], 1.0, m[i])
        P_est.append(-np.expm1(lm[0, 0]))
        V_est.append(1 / info[0])
    ep = np.abs(np.array(P_est) - team[:, 0])
    ev = np.abs(np.array(V_est) - team[:, 2]) / var
    assert ep.max() < 0.2 and ep.mean() < 0.03
    assert ev.max() < 0.2 and ev.mean() < 0.03


def test_phi_table_against_the_normal_cdf():
    from scipy.special import ndtr

    x = np.linspace(-12, 12, 200_001)
    assert np.abs(prediction._phi(x) - ndtr(x)).max() < 5e-7


def _paths(rng, K, T, start=(40.0, 50.0), turn=0.4, step=4.0):
    head = rng.uniform(-turn, turn, (K, T)).cumsum(1) + rng.uniform(0, 2 * np.pi, (K, 1))
    return np.cumsum(step * np.stack([np.cos(head), np.sin(head)], -1), 1) + np.asarray(start)


@pytest.mark.parametrize("T", [1, 2, 20])
@pytest.mark.parametrize("p_D", [1.0, 0.7])
def test_compiled_twin_equals_the_numpy_reference(T, p_D):
    rng = np.random.default_rng(T)
    P = _paths(rng, 64, T)
    P[3, 1:] = P[3, :1]  # a robot that does not move (zero-length segments)
    mean = rng.uniform(0, 100, (30, 2))
    mean[0] = P[5, -1] + (3.0, 0.0)  # right at a path's end
    std = rng.uniform(0.3, 7.0, 30)
    a, b = prediction.escort_looks(P, mean, std, R, p_D)
    ak, bk = kernels.looks_kernel(P, mean, std, R, p_D)
    np.testing.assert_allclose(ak.T, a, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(bk.T, b, rtol=1e-12, atol=1e-15)
    assert (a == 0).any() and (a < 0).any()  # both seen and unseen pairs are exercised
    assert np.array_equal(ak.T == 0, a == 0)  # the cut is the same: exact zeros agree


@pytest.mark.parametrize("T", [1, 2, 6, 7, 20])
@pytest.mark.parametrize("p_D", [1.0, 0.7])
def test_lanes_equal_the_pair_by_pair_kernel_bit_for_bit(T, p_D):
    """The compiled kernel over lanes (kernels.looks._escort_looks_k) does, for every pair,
    the operations of the pair-by-pair form (_escort_looks_scalar): the same bits, on
    sample counts that are and are not a multiple of the lanes, paths that turn back
    (interior vertices, skipped chunks), a robot that does not move, objects at a path's
    ends and at the cut, and added to terms already there."""
    from escortopt.kernels import looks

    rng = np.random.default_rng(100 + T)
    K = 64 * 3 + 37
    P = _paths(rng, K, T, turn=1.2)
    P[3, 1:] = P[3, :1]
    mean = rng.uniform(-20, 120, (40, 2))
    mean[0] = P[5, -1] + (3.0, 0.0)
    mean[1] = P[7, 0] - (2.0, 1.0)
    std = rng.choice([0.3, 1.0, 5.0, 9.0], 40)
    std[2] = 1e-3  # a nearly known object: a sharp cut
    cut = R + prediction.CUT_STD * std[3]
    mean[3] = P[9, 0] + (cut, 0.0)  # on the cut of a path's start
    rule = prediction.look_rule()
    X, Y = kernels.layout._planes(P)
    lm0 = np.where(rng.random((40, K)) < 0.3, -rng.random((40, K)), 0.0)
    det0 = np.where(lm0 < 0, rng.random((40, K)), 0.0)
    out = []
    for fn in (looks._escort_looks_k, looks._escort_looks_scalar):
        lm, det, seen = lm0.copy(), det0.copy(), np.zeros((40, K), np.bool_)
        fn(X, Y, mean, std, R, p_D, rule, lm, det, seen)
        out.append((lm, det, seen))
    (a, b, c), (a2, b2, c2) = out
    assert np.array_equal(a, a2) and np.array_equal(b, b2) and np.array_equal(c, c2)
    assert c.any() and not c.all()  # seen and unseen pairs both exercised


def test_predicted_info_limits():
    info = np.array([0.04, 1.0])
    # nothing seen: exactly unchanged
    assert np.array_equal(prediction.predicted_info(info, np.zeros(2), np.zeros(2), 1.0, 20), info)
    # certain detection with c looks: the paper's info + c sigma^-2
    lm = np.full(2, np.log(1e-300))
    np.testing.assert_allclose(prediction.predicted_info(info, lm, np.full(2, 5.0), 1.0, 20), info + 5.0)
    # a half chance of one look: E[v'] = v/2 + 1/(2 (lambda + 1)), not 1/(lambda + 1/2)
    out = prediction.predicted_info(info, np.full(2, np.log(0.5)), np.full(2, 0.5), 1.0, 20)
    np.testing.assert_allclose(1 / out, 0.5 / info + 0.5 / (info + 1.0))
    assert (out < info + 0.5).all()


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
@pytest.mark.parametrize("full", [False, True])
def test_scorer_backends_agree_and_searching_is_valued(method, full):
    """The compiled detection-aware scorer equals the numpy one; and an escort passing
    near, but not within range of, a never-measured object's mean now gains something
    (the paper's prediction gives it exactly nothing)."""
    rng = np.random.default_rng(1)
    N, K, T = 12, 40, 20
    mean = rng.uniform(20, 80, (N, 2))
    belief = Belief(mean=mean, info=np.full(N, 1 / 25.0))
    if full:
        belief = belief.as_full()
    pa = np.linspace([20.0, 50.0], [60.0, 50.0], T)[None, None] + rng.normal(0, 1, (K, 1, T, 2))
    mates = prediction.escort_looks(_paths(rng, K, T, (30.0, 40.0)), mean, np.sqrt(1 / belief.info), R)
    own = _paths(rng, K, T, (30.0, 60.0))
    model = EscortModel(R, 1.0, 0.95, 3.0, prediction="detection", max_looks=2 * T)
    slow = EscortScorer(method, belief, pa, mates, model, backend="numpy")(own)
    fast = EscortScorer(method, belief, pa, mates, model, backend="numba")(own)
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)
    # one object 13 m beside a straight pass (beyond range of its mean), nothing else
    b1 = Belief(mean=np.array([[50.0, 63.0]]), info=np.array([1 / 25.0]))
    path = np.linspace([30.0, 50.0], [70.0, 50.0], T)[None]
    pa1 = np.linspace([45.0, 40.0], [55.0, 80.0], T)[None, None]
    zero = (np.zeros((1, 1)), np.zeros((1, 1)))
    det = EscortScorer(method, b1, pa1, zero, model, backend="numba")(path)
    paper = EscortScorer(method, b1, pa1, np.zeros((1, 1)), EscortModel(R, 1.0, 0.95, 3.0), backend="numba")(path)
    assert paper[0] == 0.0
    assert abs(det[0]) > 1e-3


# ---------------------------------------------------------------------------- beliefs


def _batch(rng, n, m, looks):
    return Measurements(index=rng.integers(0, n, m), value=rng.uniform(0, 100, (m, 2)), sensor=np.zeros(m, int),
                        looks=looks)


def test_full_covariance_update_equals_the_isotropic_one():
    rng = np.random.default_rng(0)
    b = Belief.prior(rng.uniform(20, 80, (8, 2)), 25.0, rng)
    meas = _batch(rng, 8, 12, np.zeros((0, 3)))
    iso, full = b.update(meas, 0.7), b.as_full().update(meas, 0.7)
    np.testing.assert_allclose(full.mean, iso.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(full.cov, iso.covariance, rtol=1e-13, atol=0)
    np.testing.assert_allclose(full.info, iso.info, rtol=1e-13)
    assert b.observe(meas, 0.7, R) is not None
    same = b.observe(meas, 0.7, R, 1.0, negative=False)
    assert np.array_equal(same.mean, iso.mean) and np.array_equal(same.info, iso.info) and same.cov is None


def test_a_miss_pushes_the_mean_away_and_leaves_far_objects_alone():
    b = Belief(mean=np.array([[50.0, 50.0], [95.0, 95.0]]), info=np.full(2, 1 / 25.0))
    meas = Measurements(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0, int), np.array([[0, 45.0, 50.0]]))
    after = b.observe(meas, 1.0, R, 1.0, negative=True)
    ref_mean, ref_cov = detection.miss_update(b.mean[0], 25.0 * np.eye(2), np.array([45.0, 50.0]), R, 1.0)
    np.testing.assert_allclose(after.mean[0], ref_mean, rtol=1e-12)
    np.testing.assert_allclose(after.cov[0], ref_cov, rtol=1e-12)
    assert after.mean[0, 0] > 50.0 + 4  # pushed away from the escort (Monte Carlo: 4.85 at d = 5)
    assert np.array_equal(after.mean[1], b.mean[1]) and np.array_equal(after.cov[1], 25.0 * np.eye(2))
    # measured by that look: no miss update for it, the Kalman update only
    hit = Measurements(np.array([0]), np.array([[49.0, 51.0]]), np.array([0]), np.array([[0, 45.0, 50.0]]))
    kal = b.observe(hit, 1.0, R, 1.0, negative=True)
    np.testing.assert_allclose(kal.mean[0], b.as_full().update(hit, 1.0).mean[0])


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 100), st.floats(0, 100), st.booleans(), st.floats(0.3, 1.0)),
                min_size=1, max_size=12), st.integers(0, 2**31))
def test_covariances_stay_symmetric_positive_definite(steps, seed):
    """Any interleaving of looks that miss or measure, at any detection probability."""
    rng = np.random.default_rng(seed)
    b = Belief.prior(rng.uniform(30, 70, (4, 2)), 25.0, rng)
    for x, y, measured, p_D in steps:
        idx = np.array([rng.integers(4)]) if measured else np.zeros(0, int)
        meas = Measurements(idx, rng.uniform(30, 70, (len(idx), 2)), np.zeros(len(idx), int), np.array([[0, x, y]]))
        b = b.observe(meas, 1.0, R, p_D, negative=True)
        S = b.cov
        assert np.all(np.isfinite(S)) and np.all(np.isfinite(b.mean))
        np.testing.assert_array_equal(S, S.transpose(0, 2, 1))
        assert np.all(np.linalg.eigvalsh(S) > 0)
        np.testing.assert_allclose(b.info, 2 / (S[:, 0, 0] + S[:, 1, 1]))


def test_exact_estimator_on_full_covariance_nodes():
    """The exact estimator's full-covariance form: equal to the isotropic one for var I,
    compiled equal to numpy, and anisotropic covariances matter."""
    rng = np.random.default_rng(3)
    P = rng.uniform(30, 70, (16, 20, 2))
    mean = rng.uniform(30, 70, (6, 2))
    var = rng.uniform(0.5, 25, 6)
    Z, logw = sat.gauss_hermite_2d(6)
    iso = sat.log_avoid_exact(P, mean, var, 0.95, 3.0, 6)
    nodes = sat.exact_nodes(mean, var[:, None, None] * np.eye(2), Z)
    np.testing.assert_allclose(sat.log_avoid_at_nodes(P, nodes, logw, 0.95, 3.0), iso, rtol=1e-12)
    cov = var[:, None, None] * np.eye(2)
    cov[:, 0, 1] = cov[:, 1, 0] = 0.6 * var
    full = sat.log_avoid_at_nodes(P, sat.exact_nodes(mean, cov, Z), logw, 0.95, 3.0)
    np.testing.assert_allclose(log_avoid_nodes(P, sat.exact_nodes(mean, cov, Z), logw, 0.95, 3.0), full,
                               rtol=1e-10)
    assert np.abs(full - iso).max() > 1e-3


def test_config_names_the_field():
    with pytest.raises(ConfigError, match=r"planner\.prediction"):
        Planner(prediction="max")
    with pytest.raises(ConfigError, match=r"belief\.negative_information"):
        BeliefSettings(negative_information=1)
    cfg = Config.from_dict({"planner": {"prediction": "detection"}, "belief": {"negative_information": True}})
    assert cfg.planner.prediction == "detection" and cfg.belief.negative_information


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_episode_with_both_ideas(backend):
    from escortopt.simulation import run_episode
    from escortopt.solvers import DecentralisedTeam

    cfg = Config(method="se", escorts=2, seed=4)
    cfg = cfg.replace(planner=replace(cfg.planner, prediction="detection", backend=backend, horizon=10),
                      solvers=cfg.solvers.replace(cem=Cem(samples=40, elites=8, iterations=2)),
                      belief=BeliefSettings(negative_information=True),
                      task=replace(cfg.task, time_limit=12.0))
    r = run_episode(cfg, DecentralisedTeam("cem"))
    assert r.outcome in ("reached", "collided", "timeout") and len(r.times) > 0
    assert np.isfinite(r.information_gain) and np.all(np.isfinite(r.belief_var[-1]))


@pytest.mark.parametrize("solver", ["icem", "mppi", "predictive-sampling", "cma-es"])
def test_every_sampler_plans_with_both_ideas(solver):
    from escortopt.simulation import run_episode
    from escortopt.solvers import DecentralisedTeam

    from .conftest import small_config

    cfg = small_config("si", 1, seed=2, time_limit=5)
    cfg = cfg.replace(planner=replace(cfg.planner, prediction="detection"),
                      belief=BeliefSettings(negative_information=True))
    r = run_episode(cfg, DecentralisedTeam(solver))
    assert len(r.times) > 0 and np.isfinite(r.information_gain)


def _sampler_like_paths(n, seed):
    """Plans like the sampler's: 20 poses 4 m apart, turn rates N(0, 0.3) clipped to the
    unicycle's 0.6 rad/s (zig-zag) or a constant turn up to 0.6 (curling), passing within
    20 m of the mean at the origin; std 1-7 m."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = rng.uniform(1, 7)
        turns = np.full(20, rng.uniform(-0.6, 0.6)) if i % 3 == 0 else np.clip(rng.normal(0, 0.3, 20), -0.6, 0.6)
        head = rng.uniform(0, 2 * np.pi) + np.cumsum(turns)
        path = np.cumsum(4.0 * np.stack([np.cos(head), np.sin(head)], -1), 0)
        th = rng.uniform(0, 2 * np.pi)
        path += rng.uniform(0, 20) * np.array([np.cos(th), np.sin(th)]) - path[rng.integers(20)]
        out.append((path, s))
    return out


def test_sharp_turns_against_converged_rays():
    """On sampler-like plans the corridor estimate stays within 0.16 of the converged rays
    (1024 angles; equal to Monte Carlo to its standard error, tests/test_detection.py), mean
    0.015; the compiled twin is the same."""
    errs = []
    for path, s in _sampler_like_paths(120, 11):
        pg, _ = prediction.corridor(path[None], np.zeros((1, 2)), np.array([s]), R)
        lm, _ = kernels.looks_kernel(path[None], np.zeros((1, 2)), np.array([s]), R)
        assert -np.expm1(lm[0, 0]) == pytest.approx(min(pg[0, 0], 1 - 1e-15), abs=1e-12)
        errs.append(pg[0, 0] - rd.p_detected_any(np.zeros(2), s * s, path, R, 1.0, n_rays=1024))
    errs = np.abs(errs)
    assert errs.max() < 0.16 and errs.mean() < 0.015


def test_outside_of_a_turn_is_not_overestimated():
    """A mean on the outside of a 34-degree turn, 11 m from the vertex (s = 1): the estimate
    is the disc's, not a straight corridor's past the vertex (which gave 0.3-0.8)."""
    ang = 0.6
    path = np.concatenate([np.stack([np.linspace(-40, 0, 11), np.zeros(11)], -1),
                           4 * np.arange(1, 10)[:, None] * np.array([np.cos(ang), np.sin(ang)])])
    mu = 11 * np.array([np.cos(ang / 2 - np.pi / 2), np.sin(ang / 2 - np.pi / 2)])
    ref = rd.p_detected_any(mu, 1.0, path, R, 1.0, n_rays=4096)
    for eps in (-1e-6, 0.0, 1e-6):  # either side of a segment's normal at the vertex: continuous
        rot = np.array([[np.cos(eps), -np.sin(eps)], [np.sin(eps), np.cos(eps)]])
        pg, _ = prediction.corridor(path[None], (rot @ mu)[None], np.ones(1), R)
        assert abs(pg[0, 0] - ref) < 0.03
