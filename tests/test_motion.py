"""Moving objects (docs/model.md): the 2x2 filter against filterpy's 4x4 Kalman filter and RTS
smoother, the predicted variance formula, the static limit, numpy = compiled, the moving
clearance against dense sampling, the truth's motion, and episodes in a moving world."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother

from escortopt import kernels, motion
from escortopt.belief import Belief
from escortopt.params import Config, ConfigError, Objects, Planner, Solvers
from escortopt.rewards import EscortModel, MovingEscortScorer
from escortopt.sensor import Measurements
from escortopt.simulation import step_path as _path
from escortopt.solvers.cem_settings import Cem


def _filterpy(C0, mean, vel, dt, q, r):
    """A 4x4 filterpy filter with the state (px, py, vx, vy)."""
    kf = KalmanFilter(dim_x=4, dim_z=2)
    I2 = np.eye(2)
    kf.F = np.block([[I2, dt * I2], [0 * I2, I2]])
    kf.Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    kf.H = np.hstack([I2, 0 * I2])
    kf.R = r * I2
    kf.x = np.r_[mean, vel]
    kf.P = np.kron(np.array([[C0[0], C0[1]], [C0[1], C0[2]]]), I2)
    return kf


@pytest.mark.parametrize("seed", range(5))
def test_filter_matches_filterpy(seed):
    """30 random predict / update steps (some with no, one or several measurements): the
    belief's mean, velocity and C equal filterpy's 4x4 filter, whose covariance stays C (x) I_2."""
    rng = np.random.default_rng(seed)
    dt, q, sigma = rng.uniform(0.2, 2), rng.uniform(1e-3, 0.5), rng.uniform(0.3, 2)
    prior = Belief(mean=rng.uniform(0, 50, (1, 2)), info=np.array([1 / rng.uniform(1, 30)]))
    b = Belief.moving_prior(prior, rng.uniform(0, 1))
    kf = _filterpy(b.C[0], b.mean[0], b.velocity[0], dt, q, sigma**2)
    for _ in range(30):
        b = b.predict(dt, q)
        kf.predict()
        n = int(rng.integers(0, 3))
        y = b.mean[0] + rng.normal(0, 3, (n, 2))
        if n:
            b = b.update(Measurements(np.zeros(n, int), y, np.zeros(n, int)), sigma)
            for yi in y:  # n sequential updates = one of their mean with sigma^2 / n
                kf.update(yi)
        np.testing.assert_allclose(b.mean[0], kf.x[:2], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.velocity[0], kf.x[2:], rtol=1e-9, atol=1e-9)
        C = b.C[0]
        np.testing.assert_allclose(kf.P, np.kron(np.array([[C[0], C[1]], [C[1], C[2]]]), np.eye(2)),
                                   rtol=1e-9, atol=1e-12)
        assert b.info[0] == pytest.approx(1 / C[0], rel=1e-15)


def test_predicted_variance_formula():
    """The track's position variance t steps ahead is c_pp + 2 t dt c_pv + (t dt)^2 c_vv +
    q (t dt)^3 / 3, what t predictions of the filter give."""
    dt, q = 0.7, 0.05
    C = np.array([[4.0, -0.3, 0.2], [1.0, 0.0, 0.0], [0.5, 0.1, 0.9]])
    tr = motion.track(np.zeros((3, 2)), np.array([[1, 0], [0, 0], [0.2, -0.5]]), C, 20, dt, q)
    c = C.copy()
    for t in range(20):
        c = motion.predict_C(c, dt, q)
        np.testing.assert_allclose(tr.var[t], c[:, 0], rtol=1e-12)
    np.testing.assert_allclose(tr.mean[4, 2], [0.2 * 5 * dt, -0.5 * 5 * dt])


@pytest.mark.parametrize("seed", range(4))
def test_smoother_matches_filterpy_rts(seed):
    """The forward-backward predicted variance equals filterpy's RTS smoother (4x4) run with
    a measurement at every planned look (several looks at one step: one of noise r / n)."""
    rng = np.random.default_rng(seed)
    dt, q, r, T = rng.uniform(0.5, 1.5), rng.uniform(0.01, 0.3), rng.uniform(0.5, 2), 15
    C0 = np.array([rng.uniform(1, 25), rng.uniform(-0.5, 0.5), rng.uniform(0.1, 1)])
    counts = rng.integers(0, 3, T) * (rng.random(T) < 0.4)
    kf = _filterpy(C0, np.zeros(2), np.zeros(2), dt, q, r)
    xs, Ps, Fs, Qs = [], [], [], []
    for t in range(T):
        kf.predict()
        if counts[t]:
            kf.update(np.zeros(2), R=r / counts[t] * np.eye(2))
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(kf.F)
        Qs.append(kf.Q)
    _, Psm, _, _ = rts_smoother(np.array(xs), np.array(Ps), np.array(Fs), np.array(Qs))
    ours = motion.smoothed_variance(C0[None], counts[None], dt, q, r)[0]
    np.testing.assert_allclose(ours, Psm[:, 0, 0], rtol=1e-9)
    compiled = motion_compiled_smooth(C0, counts, dt, q, r)
    np.testing.assert_allclose(compiled, ours, rtol=1e-12)


def motion_compiled_smooth(C0, counts, dt, q, r):
    from escortopt.kernels.moving import _smooth_lanes

    T = len(counts)
    s = np.zeros((T, 1))
    _smooth_lanes(counts.astype(float)[:, None], 1, np.asarray(C0, float), dt, q, r, np.zeros((3, T, 1)),
                  np.zeros((3, T, 1)), s, np.zeros((3, 1)), True, False, np.zeros(5))
    return s[:, 0]


def test_smoother_static_limit_is_the_papers():
    """Static objects (no velocity, q -> 0): the predicted variance at every step is the
    paper's 1 / (lambda + n / sigma^2) with n the looks of the whole horizon."""
    lam, sigma2 = 1 / 25, 1.0
    counts = np.array([[0, 1, 0, 0, 2, 0, 1, 0], [0] * 8, [3, 0, 0, 0, 0, 0, 0, 0]], dtype=float)
    s = motion.smoothed_variance(np.array([[1 / lam, 0, 0]] * 3), counts, 1.0, 1e-13, sigma2)
    expect = 1 / (lam + counts.sum(1) / sigma2)
    np.testing.assert_allclose(s, np.repeat(expect[:, None], 8, 1), rtol=1e-9)


def _problem(seed, K=150, A=2, T=9, N=6):
    rng = np.random.default_rng(seed)
    C = np.stack([rng.uniform(1, 25, N), rng.uniform(-0.5, 0.5, N), rng.uniform(0.05, 1, N)], 1)
    tr = motion.track(rng.uniform(0, 30, (N, 2)), rng.normal(0, 1, (N, 2)), C, T, 1.0, 0.02)
    own = rng.uniform(0, 30, (K, T, 2))
    pa = rng.uniform(0, 30, (K, A, T, 2))
    mates = (rng.random((K, T, N)) < 0.15).astype(float)
    return tr, own, pa, mates


@pytest.mark.parametrize("method", ["si", "se", "mi-ucb"])
@pytest.mark.parametrize("with_mates", [True, False])
def test_numpy_equals_compiled(method, with_mates):
    """The PA's reward, the looks and every escort reward on a moving belief: numpy = compiled
    to 1e-9 (150 samples: several of the compiled blocks)."""
    tr, own, pa, mates = _problem(3)
    P = pa[:, 0]
    np.testing.assert_allclose(kernels.pa_reward_moving(P, tr, (25, 15), 0.95, 3, 10),
                               motion.pa_reward_moving(P, tr, (25, 15), 0.95, 3, 10), rtol=1e-9)
    np.testing.assert_array_equal(kernels.look_counts_moving(own, tr.mean, 10).transpose(2, 1, 0),
                                  motion.look_counts(own, tr.mean, 10))
    model = EscortModel(10.0, 1.0, 0.95, 3.0)
    if method == "mi-ucb":
        pa = pa[:, :0]
    a = MovingEscortScorer(method, tr, pa, mates if with_mates else None, model, "numpy")(own)
    b = MovingEscortScorer(method, tr, pa, mates.transpose(2, 1, 0).copy() if with_mates else None, model,
                           "numba")(own)
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    assert np.abs(a).max() > 0  # the looks changed something


def test_escort_reward_is_the_reference_formula():
    """SI on a moving belief is sum_a P_avoid(predicted) - P_avoid(current), with the
    predicted variance the smoother's for the pairs looked at and the track's otherwise."""
    tr, own, pa, mates = _problem(5)
    model = EscortModel(10.0, 1.0, 0.95, 3.0)
    counts = mates + motion.look_counts(own, tr.mean, 10)
    var = np.broadcast_to(tr.var, counts.shape).copy()
    for k in range(counts.shape[0]):
        for i in range(counts.shape[2]):
            if counts[k, :, i].any():
                var[k, :, i] = motion.smoothed_variance(tr.C[i], counts[k, :, i], 1.0, 0.02, 1.0)
    lp = motion.moving_avoid_terms(pa, tr.mean, var[:, None], 0.95, 3).sum(-1)
    lp0 = motion.moving_avoid_terms(pa, tr.mean, tr.var, 0.95, 3).sum(-1)
    expect = (np.exp(lp) - np.exp(lp0)).sum(-1)
    np.testing.assert_allclose(MovingEscortScorer("si", tr, pa, mates, model)(own), expect, rtol=1e-12)
    assert np.abs(expect).max() > 1e-3


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_moving_clearance_against_dense_sampling():
    """The clearance of a unicycle's arc against objects moving on segments equals the
    minimum over 20,001 samples of the step (to their own resolution)."""
    from escortopt.robots import robot_model

    model = robot_model(Config().robots.pa)
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = np.array([*rng.uniform(0, 10, 2), rng.uniform(-np.pi, np.pi)])
        u = rng.uniform(-0.5, 0.5, 1)
        before = state[:2] + rng.uniform(-4, 4, (8, 2))
        after = before + rng.uniform(-1.5, 1.5, (8, 2))
        path = _path(model, state, u)
        d = motion.moving_clearance(path, before, after, 1.0, threshold=3.0)
        s = np.linspace(0, 1, 20_001)
        x = path(s)
        o = before[None] + s[:, None, None] * (after - before)[None]
        dense = np.linalg.norm(x[:, None] - o, axis=-1).min(0)
        near = dense <= max(3.0, dense.min()) + 0.01  # what a collision or the episode's clearance reads
        np.testing.assert_allclose(d[near], dense[near], atol=1e-7)
        assert (d >= dense - 1e-7).all()  # never below the truth
        assert (d - dense).max() < 0.1  # the unrefined: within a sample's relative motion
    # static objects: the moving check agrees with the exact arc clearance
    objs = rng.uniform(0, 10, (5, 2))
    state, u = np.array([1.0, 2.0, 0.3]), np.array([0.2])
    path = _path(model, state, u)
    exact = model.clearance(state, u, 1.0, objs)
    d = motion.moving_clearance(path, objs, objs, 1.0, threshold=100.0)
    np.testing.assert_allclose(d, exact, atol=1e-8)


def _truth(**objects):
    cfg = Config(objects=Objects(**objects))
    objs = np.array([[50.0, 50.0], [20.0, 80.0], [60.0, 30.0]])
    return motion.ObjectMotion.from_config(cfg, objs, np.random.default_rng(0))


def test_pursuer_reaches_a_stationary_pa():
    """A pursuer heads for the PA at v_p and ends on it (never past it)."""
    truth = _truth(motion="static", pursuers=1, v_p=1.5)
    pa = np.array([[56.0, 58.0]])  # 10 m away
    for _ in range(5):
        truth.step(1.0, pa)
    assert np.linalg.norm(truth.position[0] - pa[0]) == pytest.approx(10 - 5 * 1.5)
    for _ in range(5):
        truth.step(1.0, pa)
    np.testing.assert_allclose(truth.position[0], pa[0], atol=1e-12)
    np.testing.assert_array_equal(truth.position[1:], [[20, 80], [60, 30]])  # the others stand still


def test_cv_objects_move_and_reflect_at_the_edge():
    """cv objects start at speeds below v_obj and stay in the map, reflected at its edge."""
    truth = _truth(motion="cv", v_obj=5.0, q=0.5)
    assert (np.linalg.norm(truth.velocity, axis=1) <= 5.0).all()
    start = truth.position.copy()
    for _ in range(200):
        truth.step(1.0, np.zeros((1, 2)))
        assert ((truth.position >= 0) & (truth.position <= 100)).all()
    assert np.linalg.norm(truth.position - start, axis=1).min() > 0


def test_given_velocities_are_used():
    cfg = Config.from_dict({"scenario": {"objects": [[30, 40], [50, 60]]},
                            "objects": {"motion": "cv", "velocities": [[1, 0], [0, -0.5]], "q": 0.0},
                            "belief": {"motion": "static"}})
    truth = motion.ObjectMotion.from_config(cfg, np.array(cfg.scenario.objects), np.random.default_rng(0))
    truth.step(2.0, np.zeros((1, 2)))
    np.testing.assert_allclose(truth.position, [[32, 40], [50, 59]])


@pytest.mark.parametrize("data, words", [
    ({"objects": {"motion": "drift"}}, "objects.motion must be one of"),
    ({"objects": {"v_obj": -1}}, "objects.v_obj"),
    ({"objects": {"v_p": -0.5}}, "objects.v_p"),
    ({"objects": {"pursuers": 2, "v_p": 0}}, "objects.v_p must be > 0"),
    ({"objects": {"pursuers": 30}}, "objects.pursuers must be at most"),
    ({"objects": {"motion": "cv", "q": 0}}, "objects.q must be > 0"),
    ({"objects": {"motion": "cv", "velocities": [[1, 0]]}}, "needs the objects themselves"),
    ({"belief": {"motion": "sideways"}}, "belief.motion must be one of"),
    ({"objects": {"motion": "cv"}, "belief": {"negative_information": True}}, "negative_information"),
    ({"objects": {"motion": "cv"}, "planner": {"prediction": "detection"}}, "prediction = 'detection'"),
    ({"objects": {"motion": "cv"}, "planner": {"estimator": "exact"}}, "estimator = 'exact'"),
])
def test_bad_motion_configs(data, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        Config.from_dict(data)


def test_static_belief_in_a_moving_world_is_allowed():
    cfg = Config.from_dict({"objects": {"motion": "cv"}, "belief": {"motion": "static"},
                            "planner": {"prediction": "detection"}})
    assert not cfg.moving_belief and cfg.objects.moving
    assert Config().moving_belief is False
    assert Config.from_dict({"objects": {"motion": "pursuer"}}).moving_belief


SMALL = dict(planner=Planner(rounds=1, horizon=6), solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)))


@pytest.mark.parametrize("belief_motion", ["cv", "static"])
def test_moving_episode_records_the_tracks(belief_motion):
    """An episode in a moving world: the truth moves, the record holds the true tracks
    (and the motion-aware belief's velocities and C), collisions are judged against the
    moving objects."""
    from escortopt.simulation import run_episode
    from escortopt.solvers import team_planner

    cfg = Config(escorts=1, objects=Objects(motion="cv", pursuers=2),
                 belief=Config().belief.__class__(motion=belief_motion), **SMALL)
    cfg = cfg.replace(task=cfg.task.__class__(time_limit=8.0))
    res = run_episode(cfg, team_planner("cem"))
    rec = res.to_dict()["record"]
    tp = np.array(rec["true_positions"])
    assert tp.shape == (len(res.times), 20, 2)
    assert np.linalg.norm(tp[-1] - tp[0], axis=1).min() > 0  # every object moved
    if belief_motion == "cv":
        assert np.array(rec["belief_C"]).shape == (len(res.times), 20, 3)
        assert np.array(rec["belief_velocity"]).shape == (len(res.times), 20, 2)
    else:
        assert "belief_C" not in rec


def test_static_world_records_no_tracks():
    from escortopt.simulation import run_episode
    from escortopt.solvers import team_planner

    cfg = Config(escorts=1, **SMALL).replace(task=Config().task.__class__(time_limit=3.0))
    rec = run_episode(cfg, team_planner("cem")).to_dict()["record"]
    assert "true_positions" not in rec and "belief_C" not in rec


def _reflected_by_small_steps(p, v, dt, L, n):
    """The reference: the step cut into n pieces, each short enough for one reflection."""
    p, v = np.array(p, float), np.array(v, float)
    for _ in range(n):
        p = p + dt / n * v
        low, high = p < 0, p > L
        p = np.where(low, -p, np.where(high, 2 * L - p, p))
        v = np.where(low | high, -v, v)
    return p, v


@pytest.mark.parametrize("v, dt", [((70.0, -70.0), 10.0), ((73.0, 31.0), 10.0), ((-99.0, 5.0), 7.3),
                                   ((100.0, 0.0), 2.5)])
def test_an_object_faster_than_the_map_stays_in_it(v, dt):
    """A step that crosses the map several times is folded back into it, one reflection per
    edge crossed (the velocity reversed for an odd number of them)."""
    cfg = Config.from_dict({"scenario": {"objects": [[30.0, 40.0]]},
                            "objects": {"motion": "cv", "v_obj": 100.0, "velocities": [list(v)], "q": 0.0},
                            "belief": {"motion": "static"}})
    truth = motion.ObjectMotion.from_config(cfg, np.array(cfg.scenario.objects), np.random.default_rng(0))
    p, vel = np.array([30.0, 40.0]), np.array(v)
    for _ in range(3):
        truth.step(dt, np.zeros((1, 2)))
        p, vel = _reflected_by_small_steps(p, vel, dt, 100.0, 20_000)
        assert ((truth.position >= 0) & (truth.position <= 100)).all()
        np.testing.assert_allclose(truth.position[0], p, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(truth.velocity[0], vel)
