"""The CasADi twin of the detection-aware prediction and its use by the
gradient solvers.

* ``symbolic.detection_info_expr`` / ``escort_looks_expr`` (form 'twin') agree with
  ``prediction.escort_looks`` + ``prediction.predicted_info`` to 1e-10 on random problems
  that reach every branch: several escorts, T = 1, 2 and 20, p_D = 1 and 0.7, objects near
  the paths, at their ends, just inside and just beyond the cuts, far away, on the outside
  of a turn, a stopped escort (a zero-length segment);
* the SE / SI / MI-UCB escort rewards with ``prediction='detection'`` agree with the numpy
  scorer (``EscortScorer``) on the same positions; the gradient solvers' reward (form
  'smooth') is the samplers' objective;
* the gradient is a central finite difference's and finite at the degenerate points;
* ipopt / scp / cem+ipopt escorts and the centralised planner run closed-loop on
  ``planner.prediction='detection'`` with ``belief.negative_information``;
* the PA plans on a full-covariance belief's covariances;
* the default path (prediction 'mean', isotropic belief) is unchanged.
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from escortopt import Belief, Config, PlanningContext, Team, environment, prediction, run_episode, symbolic
from escortopt.params import BeliefSettings, Planner, Scenario, Sensor, Solvers, Task
from escortopt.rewards import EscortModel, EscortScorer
from escortopt.solvers import CentralisedIpopt, DecentralisedTeam
from escortopt.solvers.cem_settings import Cem
from escortopt.solvers.joint import _PARAMS, joint_params, joint_reward
from escortopt.solvers.symbolic_reward import (
    covariance_rows,
    parametrised_reward,
    reference_reward,
    reward_key,
    reward_values,
    vec,
)

R_S, SIGMA, P_O, R_O = 10.0, 0.8, 0.95, 3.0  # sigma != 1 on purpose


def num(x):
    return np.asarray(ca.DM(x).full(), dtype=float)


# ---------------------------------------------------------------- problems

def turning_path(rng, T, turn=0.6, spacing=4.0):
    """T poses ``spacing`` apart, turning by up to ``turn`` rad a step (the unicycle's u_max dt)."""
    x, h = rng.uniform(35, 65, 2), rng.uniform(-math.pi, math.pi)
    out = []
    for _ in range(T):
        h += rng.uniform(-turn, turn)
        x = x + spacing * np.array([math.cos(h), math.sin(h)])
        out.append(x.copy())
    return np.array(out)


def outer_wedge_points(P, d=(9.0, 12.0)):
    """Points on the outside of each turn of P (T, 2), closest to the turn's vertex: on the
    bisector and near the later segment's normal (where the two segments' frames differ most)."""
    pts = []
    for k in range(1, len(P) - 1):
        u1, u2 = P[k] - P[k - 1], P[k + 1] - P[k]
        if min(np.hypot(*u1), np.hypot(*u2)) == 0:  # a stopped escort
            continue
        u1, u2 = u1 / np.hypot(*u1), u2 / np.hypot(*u2)
        bis = u1 - u2
        if np.hypot(*bis) < 0.05:  # hardly a turn
            continue
        bis /= np.hypot(*bis)
        n2 = np.array([-u2[1], u2[0]])
        n2 *= np.sign(n2 @ bis)
        near_n2 = 0.2 * bis + 0.8 * n2
        pts += [P[k] + d[0] * bis, P[k] + d[1] * near_n2 / np.hypot(*near_n2)]
    return pts


def detection_problem(seed, B, T):
    """Per-escort paths and objects (mean (N, 2), info (N,)) reaching every branch."""
    rng = np.random.default_rng(seed)
    paths = [turning_path(rng, T) for _ in range(B)]
    if T > 7:
        paths[0][7] = paths[0][6]  # a stopped escort: a zero-length segment
    P0 = paths[0]
    pts, stds = [], []

    def add(x, s):
        pts.append(np.asarray(x, float))
        stds.append(s)

    for _ in range(10):  # near a random pose of a random escort
        P = paths[rng.integers(B)]
        add(P[rng.integers(T)] + rng.normal(0, 6, 2), rng.uniform(0.3, 6.0))
    add(P0[0], 1.5)  # right at the ends
    add(P0[-1], 0.5)
    back = P0[0] - P0[1] if T > 1 else np.array([1.0, 0.0])
    back /= np.hypot(*back)
    ahead = P0[-1] - P0[-2] if T > 1 else np.array([-1.0, 0.0])
    ahead /= np.hypot(*ahead)
    add(P0[-1] + 0.3 * ahead, 2.0)
    for s in (0.5, 2.0):  # behind the start: just inside the cuts, just beyond (if no other escort is near)
        add(P0[0] + (R_S + prediction.CUT_STD * s - 0.05) * back, s)
        add(P0[0] + (R_S + prediction.CUT_STD * s + 0.05) * back, s)
        add(P0[-1] + (R_S + prediction.CAP_STD * s) * ahead, s)  # near the end cap's cut
        if T > 1:  # beside the first segment, where the rectangle's mass beyond the cut is not 0
            side = np.array([back[1], -back[0]])
            add(0.5 * (P0[0] + P0[1]) + (R_S + prediction.CUT_STD * s + 0.05) * side, s)
            add(0.5 * (P0[0] + P0[1]) - (R_S + prediction.CUT_STD * s - 0.05) * side, s)
    for x in outer_wedge_points(P0)[:6]:
        add(x, rng.uniform(0.5, 3.0))
    add((-90.0, -80.0), 1.0)  # far from everything
    add((190.0, 185.0), 5.0)
    mean = np.array(pts)
    info = 1.0 / np.array(stds) ** 2
    return paths, mean, info


def numpy_prediction(paths, mean, info, p_D):
    """Summed per-escort terms and the predicted information, numpy (escort order)."""
    std = np.sqrt(1.0 / info)
    lm, det = np.zeros(len(info)), np.zeros(len(info))
    for P in paths:
        a, b = prediction.escort_looks(P[None], mean, std, R_S, p_D)
        lm += a[0]
        det += b[0]
    T = len(paths[0])
    return prediction.predicted_info(info, lm, det, SIGMA, len(paths) * T)


# ---------------------------------------------------------------- (a) the twin agrees with numpy

@pytest.mark.parametrize("p_D", [1.0, 0.7])
@pytest.mark.parametrize("T", [1, 2, 20])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predicted_information_agrees_with_numpy(seed, T, p_D):
    B = 1 + seed  # one to three escorts
    paths, mean, info = detection_problem([seed, T], B, T)
    ref = numpy_prediction(paths, mean, info, p_D)
    f = symbolic.detection_information(T, len(info), B)
    got = num(f(np.concatenate(paths).T, mean.T, info, R_S, SIGMA, p_D, B * T)).ravel()
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=0)
    # objects beyond every cut keep their information exactly, as in numpy
    np.testing.assert_array_equal(got == info, ref == info)
    assert (ref == info).any() and (ref != info).sum() >= 10  # both kinds are there
    # each escort's terms: 1 - P_e (log(1 - P_e) is ill-conditioned where P_e -> 1) and detections
    std = np.sqrt(1.0 / info)
    for P in paths:
        lm, det = prediction.escort_looks(P[None], mean, std, R_S, p_D)
        g_lm, g_det = (num(v).ravel() for v in symbolic.escort_looks_expr(ca.DM(P.T), ca.DM(mean.T), ca.DM(info),
                                                                          R_S, p_D))
        np.testing.assert_allclose(np.exp(g_lm), np.exp(lm[0]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g_det, det[0], rtol=1e-10, atol=1e-15)


def test_the_closest_segment_on_the_outside_of_a_turn_is_numpys():
    # a 34 degree turn: a mean on its outside is closest to the vertex, at the same distance
    # from both segments.  The path is straightened at the vertex (prediction.corridor), so
    # the estimate is continuous across the later segment's normal (extending the first
    # segment past the vertex made it jump from 0.81 to 0.16 there); the twin agrees.
    h = np.r_[np.zeros(10), np.full(10, np.radians(34.0))]
    P = np.cumsum(4.0 * np.stack([np.cos(h), np.sin(h)], 1), 0) + np.array([20.0, 40.0])
    edge = np.radians(-90.0 + 34.0)
    pts = [P[9] + 11.0 * np.array([math.cos(edge + e), math.sin(edge + e)]) for e in (-1e-4, 1e-4, -0.3)]
    mean, info = np.array(pts), np.full(3, 1.0)
    pg, _ = prediction.corridor(P[None], mean, np.ones(3), R_S)
    assert abs(pg[0, 0] - pg[0, 1]) < 1e-6  # continuous across the normal
    ref = numpy_prediction([P], mean, info, 1.0)
    got = num(symbolic.detection_information(20, 3, 1)(P.T, mean.T, info, R_S, SIGMA, 1.0, 20)).ravel()
    np.testing.assert_allclose(got, ref, rtol=1e-12)


# ---------------------------------------------------------------- (b) rewards against the numpy scorer

def reward_problem(seed, A=2, B=3, T=8, N=12):
    rng = np.random.default_rng(seed)
    own, *mates = [turning_path(rng, T, turn=0.3) for _ in range(B)]
    pas = [turning_path(rng, T, turn=0.2, spacing=2.0) for _ in range(A)]
    anchors = np.concatenate([own, *mates, *pas])
    mean = anchors[rng.integers(len(anchors), size=N)] + rng.normal(0, 5, (N, 2))
    L = rng.normal(0, 1, (N, 2, 2)) * rng.uniform(0.5, 3, (N, 1, 1))
    cov = L @ L.transpose(0, 2, 1) + 0.3 * np.eye(2)
    return own, mates, pas, mean, cov


def casadi_escort_reward(method, own, mates, pas, mean, info, p_D, form="twin"):
    """escort_reward_expr with symbols for every input (mates first, as the solvers), evaluated."""
    T = len(own)
    S_own, S_mates = ca.SX.sym("own", 2, T), [ca.SX.sym(f"mate{j}", 2, T) for j in range(len(mates))]
    S_pas = [ca.SX.sym(f"pa{a}", 2, T) for a in range(len(pas))]
    S_mean, S_info, S_pd = ca.SX.sym("mean", *mean.T.shape), ca.SX.sym("info", len(info)), ca.SX.sym("p_D")
    expr = symbolic.escort_reward_expr(method, [*S_mates, S_own], S_pas, S_mean, S_info, R_S, SIGMA, P_O, R_O, 1.0,
                                       prediction="detection", p_D=S_pd, max_looks=float((len(mates) + 1) * T),
                                       form=form)
    f = ca.Function("f", [S_own, *S_mates, *S_pas, S_mean, S_info, S_pd], [expr])
    return float(f(own.T, *[m.T for m in mates], *[x.T for x in pas], mean.T, info, p_D))


@pytest.mark.parametrize("full", [False, True])
@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_detection_escort_rewards_agree_with_the_numpy_scorer(method, full):
    own, mates, pas, mean, cov = reward_problem(3)
    belief = Belief.full(mean, cov) if full else Belief(mean, 1.0 / np.trace(cov, axis1=1, axis2=2) * 2.0)
    p_D, T = 0.7, len(own)
    std = np.sqrt(1.0 / belief.info)
    lm, det = np.zeros((1, len(mean))), np.zeros((1, len(mean)))
    for P in mates:
        a, b = prediction.escort_looks(P[None], belief.mean, std, R_S, p_D)
        lm += a
        det += b
    pa_P = np.stack(pas)[None]  # (1, A, T, 2)
    max_looks = (len(mates) + 1) * T
    got = casadi_escort_reward(method, own, mates, pas, belief.mean, belief.info, p_D)
    for backend, tol in (("numpy", 1e-10), ("numba", 1e-9)):
        model = EscortModel(R_S, SIGMA, P_O, R_O, "closed", 6, "detection", p_D, max_looks)
        scorer = EscortScorer(method, belief, pa_P, (lm, det), model, backend=backend)
        ref = float(scorer(own[None])[0])
        assert got == pytest.approx(ref, rel=tol, abs=1e-13), backend
    assert abs(ref) > 1e-3  # not vacuous
    # the mean-based reward is another number: the comparison sees the prediction
    mean_pred = float(EscortScorer(method, belief, pa_P, np.zeros((1, len(mean))), EscortModel(R_S, SIGMA, P_O, R_O),
                                   backend="numpy")(np.concatenate([own, *mates])[None])[0])
    assert abs(mean_pred - ref) > 1e-4
    # the smooth form the gradient solvers plan on is within 1e-5 of it
    smooth = casadi_escort_reward(method, own, mates, pas, belief.mean, belief.info, p_D, "smooth")
    assert smooth == pytest.approx(ref, rel=1e-5, abs=1e-9)


def detection_context(method="se", escorts=2, p_D=0.7, full=True, seed=4, T=8, principals=1):
    cfg = Config(method=method, escorts=escorts, seed=seed, scenario=Scenario(n_principals=principals),
                 planner=Planner(horizon=T, prediction="detection"), sensor=Sensor(detection_probability=p_D))
    team = Team.from_config(cfg)
    _, belief = environment(cfg)
    if full:  # anisotropic beliefs, as negative information makes them
        rng = np.random.default_rng(seed)
        L = rng.normal(0, 1, (len(belief.info), 2, 2)) * 2.0
        belief = Belief.full(belief.mean, L @ L.transpose(0, 2, 1) + np.eye(2))
    states = [x.copy() for x in team.starts]
    for j, r in enumerate(team.escorts):  # the escorts spread over the object region
        states[r] = np.array([24.0, 35.0 + 15.0 * j, 0.2 - 0.2 * j])
    return PlanningContext(cfg, team, tuple(states), belief, (True,) * len(team))


@pytest.mark.parametrize("method", ["se", *(pytest.param(m, marks=pytest.mark.slow) for m in ("si", "mi-ucb"))])
def test_gradient_solvers_reward_is_the_samplers_objective(method):  # (SI and MI-UCB: about 5 s each, slow)
    ctx = detection_context(method)
    T, r = ctx.config.planner.horizon, ctx.team.escorts[0]
    key = reward_key(ctx, r)
    assert key.prediction == "detection" and key.detection_form == "smooth" and not key.full_covariance
    rng = np.random.default_rng(0)
    # the escorts fly straight (their closest segments tie only between collinear ones,
    # where both frames agree); the PA turns
    others = {o: (np.zeros((T, 1)) if o in ctx.team.escorts else rng.uniform(-0.3, 0.3, (T, 1)),
                  np.full((T, 1), 0.01)) for o in range(len(ctx.team)) if o != r}
    values = reward_values(ctx, r, others, 2.0)
    assert values["p_D"] == 0.7 and values["max_looks"] == 2 * T
    np.testing.assert_array_equal(values["info"], ctx.belief.info)  # the isotropic equivalent
    U = np.zeros((T, 1))
    ref = reference_reward(ctx, r, others, U)  # the samplers' compiled DetectionKernel
    assert abs(ref) > 1e-3
    for form, tol in (("smooth", 1e-5), ("twin", 1e-9)):
        pr = parametrised_reward(dataclasses.replace(key, detection_form=form))
        assert [n for n, _ in pr.layout][-3:] == ["sharpness", "p_D", "max_looks"]
        got = pr.value(vec(U), pr.pack(values))
        assert got == pytest.approx(ref, rel=tol, abs=1e-12), form


# ---------------------------------------------------------------- (c) gradients

@pytest.mark.parametrize("method", ["se", "mi-ucb"])
def test_detection_reward_gradient_is_the_finite_difference(method):
    ctx = detection_context(method, full=False)
    T, r = ctx.config.planner.horizon, ctx.team.escorts[0]
    pr = parametrised_reward(reward_key(ctx, r))
    rng = np.random.default_rng(1)
    others = {o: (rng.uniform(-0.3, 0.3, (T, 1)), np.full((T, 1), 0.01)) for o in range(len(ctx.team)) if o != r}
    p = pr.pack(reward_values(ctx, r, others, 2.0))
    U = rng.uniform(-0.3, 0.3, T)  # inside the box, where the rollout's clip is inactive
    _, grad = pr.gradient(U, p)
    grad = np.asarray(grad, float).ravel()
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 1e-3
    h = 1e-6
    fd = np.array([(pr.value(U + h * e, p) - pr.value(U - h * e, p)) / (2 * h) for e in np.eye(T)])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.abs(grad).max())
    assert np.all(np.isfinite(np.asarray(pr.hessian(U, p))))


@pytest.mark.parametrize("form", ["twin", "smooth"])
@pytest.mark.parametrize("p_D", [1.0, 0.7])
def test_detection_gradient_is_finite_at_the_degenerate_points(form, p_D):
    # a mean on a pose, an escort that stands still (a zero-length segment), T = 1, an object
    # beyond the cut, p_D = 1 (log1p(-p_D) is -inf in the unused branch)
    P = np.array([[20.0, 50.0], [24.0, 50.0], [24.0, 50.0], [28.0, 51.0]])
    mean = np.array([[24.0, 50.0], [20.0, 50.0], [26.0, 53.0], [90.0, 90.0]])
    info = np.array([1.0, 0.5, 0.04, 1.0])
    for Q in (P, P[:1]):
        S = ca.SX.sym("P", 2, len(Q))
        out = symbolic.detection_info_expr([S], ca.DM(mean.T), ca.DM(info), R_S, SIGMA, p_D, form=form)
        J = ca.Function("J", [S], [out, ca.jacobian(out, S), ca.hessian(ca.sum1(out), S)[0]])
        values = [num(v) for v in J(Q.T)]
        assert all(np.all(np.isfinite(v)) for v in values), form
        ref = numpy_prediction([Q], mean, info, p_D)
        tol = 1e-12 if form == "twin" else 1e-5
        np.testing.assert_allclose(values[0].ravel(), ref, rtol=tol)
        assert values[0][3, 0] == info[3] and np.all(values[1][3] == 0)  # beyond the cut: unchanged, flat


# ---------------------------------------------------------------- (d) closed loop

def detection_config(method="se", T=8, time_limit=3.0, **cem):
    return Config(method=method, escorts=2, seed=1, planner=Planner(horizon=T, prediction="detection"),
                  solvers=Solvers(cem=Cem(**cem)),
                  belief=BeliefSettings(negative_information=True), sensor=Sensor(detection_probability=0.8),
                  task=Task(time_limit=time_limit))


@pytest.mark.slow  # about 5 s: make test-slow (and CI) runs it
def test_ipopt_escorts_plan_on_the_detection_prediction_in_closed_loop():
    from escortopt.solvers import symbolic_reward

    r = run_episode(detection_config(), DecentralisedTeam("ipopt"))
    assert len(r.times) == 3
    stats = [s for step in r.plan_stats for s in step]
    assert all(s["solver"] == "ipopt" and np.isfinite(s["hard_reward"]) for s in stats), stats
    escorts = [s for step in r.plan_stats for s in step[1:]]
    assert sum(s["success"] for s in escorts) >= len(escorts) // 2, escorts
    assert np.all(np.isfinite(np.asarray(r.controls)))
    keys = list(symbolic_reward._REWARDS)
    assert any(k.method == "se" and k.prediction == "detection" for k in keys)
    assert any(k.method == "pa" and k.full_covariance for k in keys)  # the belief went full after a miss


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
@pytest.mark.parametrize("planner", ["scp", "cem+ipopt", "centralised"])
def test_other_gradient_planners_run_on_the_detection_prediction(planner):
    cfg = detection_config("si", time_limit=2.0, samples=60, elites=8, iterations=4)
    team = CentralisedIpopt() if planner == "centralised" else DecentralisedTeam(planner)
    r = run_episode(cfg, team)
    assert len(r.times) == 2 and np.all(np.isfinite(np.asarray(r.controls)))
    stats = [s for step in r.plan_stats for s in step]
    assert all(s["reward"] is None or np.isfinite(s["reward"]) for s in stats), stats


def test_joint_objective_with_detection_and_full_covariances_is_its_parts():
    ctx = detection_context("se", full=True)
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    key, robots, p = planner.problem(ctx)
    assert key.prediction == "detection" and key.full_covariance and key.estimator == "closed"
    assert joint_params(key)[3:5] == ("covariance", "info") and joint_params(key)[-2:] == ("p_D", "max_looks")
    jp = joint_reward(key)
    T = ctx.config.planner.horizon
    U = np.random.default_rng(2).uniform(-0.4, 0.4, (T, len(robots)))
    got = float(ca.Function("f", [jp.x, jp.p], [jp.expr])(U.ravel(order="F"), p))
    b, task, cfg = ctx.belief, ctx.config.task, ctx.config
    X = [ctx.positions(r, U[:, j].reshape(1, T, 1))[0].T for j, r in enumerate(robots)]
    pa = float(symbolic.pa_reward_full_expr(ca.DM(X[0]), ca.DM(b.mean.T), ca.DM(covariance_rows(b.cov)),
                                            ca.DM(ctx.team.goals[0]), task.p_obstacle, task.object_radius,
                                            task.reach_scale))
    ea = float(ca.evalf(symbolic.escort_reward_expr(
        "se", [ca.DM(x) for x in X[1:]], [ca.DM(X[0])], ca.DM(b.mean.T), ca.DM(b.info), cfg.sensor.range,
        cfg.sensor.noise_std, task.p_obstacle, task.object_radius, 2.0, prediction="detection", p_D=0.7,
        max_looks=2.0 * T, form="smooth")))
    assert got == pytest.approx(pa + ea, rel=1e-9)
    assert abs(ea) > 1e-3


# ---------------------------------------------------------------- the PA on full covariances

def test_pa_plans_on_the_full_covariances():
    ctx = detection_context("se", full=True)
    T = ctx.config.planner.horizon
    key = reward_key(ctx, 0)
    assert key.full_covariance and key.prediction == "mean"
    pr = parametrised_reward(key)
    assert [n for n, _ in pr.layout][:3] == ["x0", "mean", "covariance"]
    others = {o: (np.zeros((T, 1)), np.full((T, 1), 0.01)) for o in range(1, len(ctx.team))}
    values = reward_values(ctx, 0, others, 2.0)
    np.testing.assert_array_equal(values["covariance"][1], ctx.belief.cov[:, 0, 1])
    U = np.random.default_rng(3).uniform(-0.4, 0.4, (T, 1))
    got = pr.value(vec(U), pr.pack(values))
    assert got == pytest.approx(reference_reward(ctx, 0, others, U), rel=1e-9)  # the samplers' full-covariance PA
    iso = dataclasses.replace(ctx, belief=Belief(ctx.belief.mean, ctx.belief.info))
    assert abs(got - reference_reward(iso, 0, others, U)) > 1e-3  # the covariances matter


# ---------------------------------------------------------------- (e) the default path is unchanged

@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_default_parameters_and_reward_are_the_papers(method):
    cfg = Config(method=method, escorts=2, seed=3, planner=Planner(horizon=6))
    team = Team.from_config(cfg)
    _, belief = environment(cfg)
    ctx = PlanningContext(cfg, team, team.starts, belief, (True,) * len(team))
    T, r, mate = 6, 2, 1
    key = reward_key(ctx, r)
    assert key.prediction == "mean" and not key.full_covariance
    pr = parametrised_reward(key)
    rng = np.random.default_rng(5)
    others = {o: (rng.uniform(-0.3, 0.3, (T, 1)), np.full((T, 1), 0.01)) for o in (0, mate)}
    p = pr.pack(reward_values(ctx, r, others, 2.0))
    ea, pa = cfg.robots.ea, cfg.robots.pa
    X_A = ctx.positions(0, others[0][0][None])[0].T  # the PA's broadcast plan from its state
    blocks = [X_A] if method != "mi-ucb" else []
    blocks += [np.stack([ctx.states[r], ctx.states[mate]], 1), others[mate][0], belief.mean.T, belief.info,
               cfg.dynamics.dt, [ea.speed, ea.u_max], R_S, cfg.sensor.noise_std]
    blocks += [cfg.task.p_obstacle, cfg.task.object_radius] if method != "mi-ucb" else []
    blocks += [2.0]
    np.testing.assert_array_equal(p, np.concatenate([np.asarray(v, float).ravel(order="F") for v in blocks]))
    U = rng.uniform(-0.4, 0.4, T)
    common = dict(x0_E=np.stack([ctx.states[r], ctx.states[mate]], 1), U_E=np.stack([U, others[mate][0][:, 0]], 1),
                  mean=belief.mean.T, info=belief.info, speed=ea.speed, dt=cfg.dynamics.dt, u_max=ea.u_max,
                  R_S=R_S, sigma=cfg.sensor.noise_std, sharpness=2.0)
    if method == "mi-ucb":
        paper = symbolic.mi_ucb_reward(T, len(belief.info), 2, "smooth")(**common)["reward"]
    else:
        f = symbolic.se_reward if method == "se" else symbolic.si_reward
        paper = f(T, len(belief.info), 2, "smooth")(X_A=X_A, P_O=cfg.task.p_obstacle, r_O=cfg.task.object_radius,
                                                    **common)["reward"]
    assert pr.value(U, p) == float(paper)  # bit for bit
    # the PA's parameters and reward: the isotropic variance, the paper's pa_reward
    pa_pr = parametrised_reward(reward_key(ctx, 0))
    assert [n for n, _ in pa_pr.layout] == ["x0", "mean", "variance", "goal", "dt", "model", "P_O", "r_O", "r_D"]
    pa_p = pa_pr.pack(reward_values(ctx, 0, {}, 2.0))
    paper_pa = symbolic.pa_reward(T, len(belief.info))(ctx.states[0], U, belief.mean.T, belief.variance,
                                                        team.goals[0], pa.speed, cfg.dynamics.dt, pa.u_max,
                                                        cfg.task.p_obstacle, cfg.task.object_radius,
                                                        cfg.task.reach_scale)
    assert pa_pr.value(U, pa_p) == float(paper_pa)
    # the joint problem's parameters are the paper's blocks
    planner = CentralisedIpopt()
    planner.reset(team, cfg, np.random.SeedSequence(0))
    jkey, _, jp = planner.problem(ctx)
    assert joint_params(jkey) == _PARAMS and jkey.prediction == "mean" and not jkey.full_covariance
    assert jp.shape == (joint_reward(jkey).p.numel(),)


GOLDEN = {  # (reward, gradient, PA reward) of the problem below, written by the code before the prediction's wiring
    "se": ("0x1.bad25648ae52ep-2", ["0x1.914339b802b11p-10", "0x1.82b6943eadc17p-11", "0x1.7c8a6d9f5644ap-13",
                                    "0x1.8c6e1448fe492p-20", "0x1.32e79e1dbfad6p-21", "0x1.68e68db139800p-23"],
           "-0x1.a82a692285220p+4"),
    "si": ("0x1.b1b5ef2033110p-3", ["0x1.b222ca71ac911p-12", "0x1.a2650107cf65ep-13", "0x1.9bb7665b8016ep-15",
                                    "0x1.ace84ab29a588p-22", "0x1.4c0c3e36217fap-23", "0x1.86779e40f2000p-25"],
           "-0x1.a82a692285220p+4"),
    "mi-ucb": ("0x1.20fc255f95084p+3", ["0x1.793cf4e3c0272p-3", "0x1.66fc1ff7d4090p-4", "0x1.556f12fbd01d8p-6",
                                        "-0x1.01dbd569e3d3ep-14", "0x1.255967d79897cp-14", "0x1.5da58316eb000p-16"],
               "-0x1.a82a692285220p+4"),
}
GOLDEN_JOINT = {"se": "-0x1.96ccacdb0551cp+4", "mi-ucb": "-0x1.0476affe9f3a5p+4"}


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_default_rewards_are_bit_for_bit_those_before_the_detection_wiring(method):
    """The gradient solvers' rewards on the default path, to the last bit, as the code at
    c1bc33b computed them (CasADi 3.8.2 on this machine: another libm may round exp / tanh
    differently; re-derive with that commit's escortopt.solvers.symbolic_reward if so)."""
    cfg = Config(method=method, escorts=2, seed=3, planner=Planner(horizon=6))
    team = Team.from_config(cfg)
    _, belief = environment(cfg)
    ctx = PlanningContext(cfg, team, team.starts, belief, (True,) * len(team))
    T, r, mate = 6, 2, 1
    rng = np.random.default_rng(5)
    others = {o: (rng.uniform(-0.3, 0.3, (T, 1)), np.full((T, 1), 0.01)) for o in (0, mate)}
    pr = parametrised_reward(reward_key(ctx, r))
    U = rng.uniform(-0.4, 0.4, T)
    f, g = pr.gradient(U, pr.pack(reward_values(ctx, r, others, 2.0)))
    pa = parametrised_reward(reward_key(ctx, 0))
    got = (float(f).hex(), [float(v).hex() for v in np.asarray(g).ravel()],
           pa.value(U, pa.pack(reward_values(ctx, 0, {}, 2.0))).hex())
    assert got == GOLDEN[method]
    if method in GOLDEN_JOINT:
        planner = CentralisedIpopt()
        planner.reset(team, cfg, np.random.SeedSequence(0))
        key, _, p = planner.problem(ctx)
        jp = joint_reward(key)
        x = np.random.default_rng(6).uniform(-0.4, 0.4, jp.x.numel())
        assert float(ca.Function("f", [jp.x, jp.p], [jp.expr])(x, p)).hex() == GOLDEN_JOINT[method]


def test_escort_reward_expr_mean_path_takes_a_list_of_plans_unchanged():
    rng = np.random.default_rng(7)
    P = [rng.uniform(20, 60, (2, 5)) for _ in range(2)]
    X_A = [rng.uniform(20, 60, (2, 5))]
    mean, info = rng.uniform(20, 60, (2, 4)), rng.uniform(0.04, 1.0, 4)
    args = (X_A, ca.DM(mean), ca.DM(info), R_S, SIGMA, P_O, R_O, 2.0)
    for method in ("se", "si", "mi-ucb"):
        a = float(ca.evalf(symbolic.escort_reward_expr(method, ca.DM(np.hstack(P)), *args)))
        b = float(ca.evalf(symbolic.escort_reward_expr(method, [ca.DM(x) for x in P], *args)))
        assert a == b
    with pytest.raises(TypeError, match="per-escort"):
        symbolic.escort_reward_expr("se", ca.DM(np.hstack(P)), *args, prediction="detection")
    with pytest.raises(ValueError, match="prediction"):
        symbolic.escort_reward_expr("se", P, *args, prediction="median")
