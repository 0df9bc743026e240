"""Objects that keep a speed (integrated Ornstein-Uhlenbeck, docs/model.md): the exact step
against Euler-Maruyama paths and high precision, the cv limit, the track and the smoother
against stepping and filterpy, the truth's stationary speed, the matched filter's
consistency, the filter's reflection at the map's edge, and the settings."""

from __future__ import annotations

from decimal import Decimal, getcontext

import numpy as np
import pytest
from filterpy.kalman import rts_smoother

from escortopt import motion
from escortopt.belief import Belief
from escortopt.params import BeliefSettings, Config, ConfigError, Objects, Planner, Scenario, Solvers, Task
from escortopt.sensor import Measurements
from escortopt.solvers.cem_settings import Cem


def test_exact_step_matches_euler_maruyama():
    """F1 and Q1 (a = 0.1, q = 0.1, dt = 1) against 400,000 Euler-Maruyama paths of 50
    substeps (the position by the trapezoid rule) from (p, v) = (0.3, 1): every entry of the
    mean and covariance within 1%."""
    a, q, dt, M, n = 0.1, 0.1, 1.0, 400_000, 50
    rng = np.random.default_rng(1)
    h = dt / n
    p, v = np.full(M, 0.3), np.ones(M)
    for _ in range(n):
        v_next = v - a * v * h + np.sqrt(q * h) * rng.standard_normal(M)
        p += 0.5 * h * (v + v_next)
        v = v_next
    f01, f11, q00, q01, q11 = motion.ou_transition(dt, q, a)
    np.testing.assert_allclose([p.mean() - 0.3, v.mean()], [f01, f11], rtol=0.01)
    cov = np.cov(np.stack([p, v]))
    np.testing.assert_allclose([cov[0, 0], cov[0, 1], cov[1, 1]], [q00, q01, q11], rtol=0.01)


def _exact_q00(dt: float, q: float, a: float) -> Decimal:
    getcontext().prec = 50
    dt_, q_, a_ = Decimal(dt), Decimal(q), Decimal(a)
    E = (-a_ * dt_).exp()
    return q_ * (dt_ - 2 * (1 - E) / a_ + (1 - E * E) / (2 * a_)) / a_**2


def test_q00_series_and_closed_form():
    """Q1[0,0] against 50 digits: the closed form within 1e-11 from a dt = 1e-2 up, the
    series within 1.3e-7 below it; the two meet at the switch to that."""
    a, q = 0.37, 0.2
    for x, tol in [(1e-6, 1e-15), (1e-3, 2e-10), (0.9999e-2, 1.3e-7), (1e-2, 1e-11), (0.1, 1e-11), (3.0, 1e-11),
                   (40.0, 1e-11)]:
        got = motion.ou_transition(x / a, q, a)[2]
        assert abs(Decimal(got) / _exact_q00(x / a, q, a) - 1) < tol, x
    below, above = (motion.ou_transition(x / a, q, a)[2] for x in (np.nextafter(1e-2, 0), 1e-2))
    assert above / below - 1 == pytest.approx(0.0, abs=1.3e-7)
    # vectorised: the same values, each on its own side of the switch
    x = np.array([1e-3, 0.9999e-2, 1e-2, 0.5])
    np.testing.assert_array_equal(np.stack(motion.ou_transition(x / a, q, a)),
                                  np.array([motion.ou_transition(d / a, q, a) for d in x]).T)


def test_small_a_tends_to_the_cv_model():
    """a -> 0: the transition, the prediction, the track and the smoother tend to the cv
    model's; a = 0 is its own code path."""
    dt, q = 0.8, 0.05
    C = np.array([[4.0, -0.3, 0.2], [1.0, 0.0, 0.0], [0.5, 0.1, 0.9]])
    assert motion.ou_transition(dt, q, 0.0) == (dt, 1.0, q * dt**3 / 3, q * dt * dt / 2, q * dt)
    np.testing.assert_allclose(motion.ou_transition(dt, q, 1e-9), motion.ou_transition(dt, q, 0.0), rtol=1e-8)
    np.testing.assert_allclose(motion.predict_C(C, dt, q, 1e-9), motion.predict_C(C, dt, q), rtol=1e-8)
    v = np.array([[1.0, 0.0], [0.0, 0.0], [0.2, -0.5]])
    cv, ou = motion.track(np.zeros((3, 2)), v, C, 15, dt, q), motion.track(np.zeros((3, 2)), v, C, 15, dt, q, 1e-9)
    np.testing.assert_allclose(ou.var, cv.var, rtol=1e-7)
    np.testing.assert_allclose(ou.mean, cv.mean, rtol=1e-7, atol=1e-12)
    assert (cv.a, ou.a) == (0.0, 1e-9)
    counts = np.array([[0, 1, 0, 2, 0, 0, 1, 0]] * 3, dtype=float)
    np.testing.assert_allclose(motion.smoothed_variance(C, counts, dt, q, 1.0, 1e-9),
                               motion.smoothed_variance(C, counts, dt, q, 1.0), rtol=1e-7)


@pytest.mark.parametrize("a, dt", [(0.1, 1.0), (0.05, 0.7), (2.0, 0.5)])
def test_track_is_the_stepped_prediction(a, dt):
    """The track t steps ahead (one exact step of t dt) equals t predictions of the filter:
    the position variance to 1e-12 relative, the mean that of Belief.predict."""
    q = 0.03
    C = np.array([[4.0, -0.3, 0.2], [1.0, 0.0, 0.01], [0.5, 0.1, 0.9]])
    mean, vel = np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]]), np.array([[1, 0], [0, 0], [0.2, -0.5]])
    tr = motion.track(mean, vel, C, 20, dt, q, a)
    b = Belief(mean=mean, info=1 / C[:, 0], velocity=vel.astype(float), C=C)
    for t in range(20):
        b = b.predict(dt, q, a)
        np.testing.assert_allclose(tr.var[t], b.C[:, 0], rtol=1e-12)
        np.testing.assert_allclose(tr.mean[t], b.mean, rtol=1e-12)
    np.testing.assert_allclose(b.velocity, vel * np.exp(-a * dt * 20), rtol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_smoother_matches_filterpy_rts_with_the_ou_model(seed):
    """The forward-backward predicted variance with a > 0 equals filterpy's 4x4 RTS smoother
    run on the exact OU F and Q."""
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(seed)
    dt, q, a, r, T = rng.uniform(0.5, 1.5), rng.uniform(0.01, 0.3), rng.uniform(0.02, 1.0), rng.uniform(0.5, 2), 15
    C0 = np.array([rng.uniform(1, 25), rng.uniform(-0.5, 0.5), rng.uniform(0.1, 1)])
    counts = rng.integers(0, 3, T) * (rng.random(T) < 0.4)
    f01, f11, q00, q01, q11 = motion.ou_transition(dt, q, a)
    kf, I2 = KalmanFilter(dim_x=4, dim_z=2), np.eye(2)
    kf.F = np.kron(np.array([[1, f01], [0, f11]]), I2)
    kf.Q = np.kron(np.array([[q00, q01], [q01, q11]]), I2)
    kf.H, kf.R = np.hstack([I2, 0 * I2]), r * I2
    kf.x, kf.P = np.zeros(4), np.kron(np.array([[C0[0], C0[1]], [C0[1], C0[2]]]), I2)
    xs, Ps = [], []
    for t in range(T):
        kf.predict()
        if counts[t]:
            kf.update(np.zeros(2), R=r / counts[t] * I2)
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    _, Psm, _, _ = rts_smoother(np.array(xs), np.array(Ps), np.array([kf.F] * T), np.array([kf.Q] * T))
    ours = motion.smoothed_variance(C0[None], counts[None], dt, q, r, a)[0]
    np.testing.assert_allclose(ours, Psm[:, 0, 0], rtol=1e-9)
    tr = motion.track(np.zeros((1, 2)), np.zeros((1, 2)), C0[None], T, dt, q, a)
    np.testing.assert_allclose(motion.predicted_variance(tr, counts[:, None], r)[:, 0], ours, rtol=0)


def _ou_config(**objects) -> Config:
    return Config(scenario=Scenario(map_size=1e5), objects=Objects(motion="ou", **objects))


def test_ou_truth_keeps_its_stationary_speed():
    """'ou' objects start from the stationary velocity and keep it: the mean square speed
    over 2000 objects and 100 steps is v_rms^2 within 3% (its spread over seeds here is
    0.4%), at the start within 7% (2000 draws: 2.2%); the mean velocity stays near 0."""
    cfg = _ou_config(tau=5.0, v_rms=1.5)
    start = np.full((2000, 2), 5e4)
    truth = motion.ObjectMotion.from_config(cfg, start, np.random.default_rng(0))
    assert truth.moving and truth.ou.all() and not truth.cv.any()
    assert (truth.velocity**2).sum(1).mean() == pytest.approx(1.5**2, rel=0.07)
    square = []
    for _ in range(100):
        truth.step(1.0, np.zeros((1, 2)))
        square.append((truth.velocity**2).sum(1).mean())
    assert np.mean(square) == pytest.approx(1.5**2, rel=0.03)
    assert np.abs(truth.velocity.mean(0)).max() < 0.1


def test_matched_filter_is_consistent():
    """The 'ou' belief on simulated 'ou' objects, measured at random steps: the 2D NEES
    |e|^2 / (2 c_pp) has median ln 2 (within 5%) and mean 1 (within 5%)."""
    cfg = _ou_config(tau=8.0, v_rms=1.0)
    q, a = motion.filter_model(cfg)
    assert (q, a) == (1.0 / 8.0, 1.0 / 8.0)
    rng = np.random.default_rng(3)
    N, sigma = 1000, 1.0
    truth = motion.ObjectMotion.from_config(cfg, rng.uniform(4e4, 6e4, (N, 2)), np.random.default_rng(4))
    belief = Belief.moving_prior(Belief.prior(truth.position, 25.0, rng), motion.stationary_velocity_variance(1.0))
    nees = []
    for k in range(40):
        truth.step(1.0, np.zeros((1, 2)))
        belief = belief.predict(1.0, q, a)
        idx = np.nonzero(rng.random(N) < 0.3)[0]
        y = truth.position[idx] + rng.normal(0, sigma, (len(idx), 2))
        belief = belief.update(Measurements(idx, y, np.zeros(len(idx), int)), sigma)
        if k >= 5:
            nees.append(((belief.mean - truth.position) ** 2).sum(1) / (2 * belief.C[:, 0]))
    nees = np.concatenate(nees)
    assert np.median(nees) == pytest.approx(np.log(2), rel=0.05)
    assert nees.mean() == pytest.approx(1.0, rel=0.05)


def test_the_filter_reflects_its_means_at_the_edge():
    """With map_size a predicted mean that leaves the map is mirrored back and that component
    of its velocity reversed, C as without reflection; without it the mean leaves the map."""
    mean = np.array([[99.5, 50.0], [0.2, 0.4], [50.0, 50.0]])
    vel = np.array([[1.0, 0.3], [-0.5, -1.0], [0.2, 0.1]])
    C = np.array([[2.0, 0.1, 0.5]] * 3)
    b = Belief(mean=mean, info=1 / C[:, 0], velocity=vel, C=C)
    for a in (0.0, 0.1):
        free, kept = b.predict(1.0, 0.01, a), b.predict(1.0, 0.01, a, map_size=100.0)
        assert free.mean[0, 0] > 100 and free.mean[1, 0] < 0 and free.mean[1, 1] < 0
        expect = free.mean.copy()
        expect[0, 0], expect[1] = 200 - free.mean[0, 0], -free.mean[1]
        np.testing.assert_allclose(kept.mean, expect, rtol=1e-15)
        np.testing.assert_array_equal(kept.velocity * np.array([[-1, 1], [-1, -1], [1, 1]]), free.velocity)
        np.testing.assert_array_equal(kept.C, free.C)
        np.testing.assert_array_equal(kept.info, free.info)


@pytest.mark.parametrize("data, words", [
    ({"objects": {"tau": 0.05}}, r"^objects\.tau must be in \[0\.1, 10000\], got 0\.05$"),
    ({"objects": {"tau": 2e4}}, r"^objects\.tau must be in \[0\.1, 10000\], got 20000"),
    ({"objects": {"v_rms": -1}}, r"^objects\.v_rms must be in \[0, 100\], got -1$"),
    ({"objects": {"v_rms": 101.0}}, r"^objects\.v_rms must be in \[0, 100\], got 101"),
    ({"objects": {"v_rms": "fast"}}, r"^objects\.v_rms must be a number"),
    ({"belief": {"edge_reflection": 1}}, r"^belief\.edge_reflection must be true or false"),
    ({"objects": {"motion": "ou", "v_rms": 0.0}}, r"^objects\.v_rms must be at least 3\.16e-06 m/s .*'ou'"),
    ({"objects": {"motion": "ou"}, "planner": {"estimator": "exact"}}, r"belief\.motion = 'ou'\) does not"),
])
def test_bad_ou_configs(data, words):
    with pytest.raises(ConfigError, match=words):
        Config.from_dict(data)


def test_belief_motion_resolves_and_the_keys_stay():
    """'auto' is 'ou' for 'ou' objects; an 'ou' belief on cv objects is allowed (a
    mismatched model); the new fields at their defaults are not in the plain data run keys
    hash, and set, they are (and read back)."""
    assert Config(objects=Objects(motion="ou")).belief_motion == "ou"
    assert Config(objects=Objects(motion="ou", pursuers=3)).belief_motion == "ou"
    assert Config(objects=Objects(motion="cv")).belief_motion == "cv"
    assert Config().belief_motion == "static" and not Config().moving_belief
    mismatched = Config(objects=Objects(motion="cv", q=0.0), belief=BeliefSettings(motion="ou"))
    assert mismatched.moving_belief and motion.filter_model(mismatched) == (0.1, 0.1)
    assert motion.filter_model(Config(objects=Objects(motion="ou"), belief=BeliefSettings(motion="cv"))) == (0.01, 0.0)
    data = Config(objects=Objects(motion="ou")).to_dict()
    assert "tau" not in data["objects"] and "v_rms" not in data["objects"]
    assert "edge_reflection" not in data["belief"]
    cfg = Config(objects=Objects(motion="ou", tau=4.0, v_rms=0.5), belief=BeliefSettings(edge_reflection=True))
    data = cfg.to_dict()
    assert (data["objects"]["tau"], data["objects"]["v_rms"], data["belief"]["edge_reflection"]) == (4.0, 0.5, True)
    assert Config.from_dict(data) == cfg


def test_an_ou_episode_runs_on_the_numpy_backend():
    """A short episode with 'ou' objects, the matched belief and the edge reflection, on the
    numpy reference: the objects move and stay in the map, the belief starts from the
    stationary velocity variance v_rms^2 / 2."""
    from escortopt.simulation import run_episode
    from escortopt.solvers import team_planner

    cfg = Config(escorts=1, objects=Objects(motion="ou", tau=5.0, v_rms=2.0),
                 belief=BeliefSettings(edge_reflection=True), planner=Planner(rounds=1, horizon=6, backend="numpy"),
                 solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)), task=Task(time_limit=6.0))
    rec = run_episode(cfg, team_planner("cem")).to_dict()["record"]
    tp = np.array(rec["true_positions"])
    assert np.linalg.norm(tp[-1] - tp[0], axis=1).min() > 0 and ((tp >= 0) & (tp <= 100)).all()
    C = np.array(rec["belief_C"])
    assert C.shape[1:] == (20, 3) and C[0, :, 2].max() == 2.0  # an object not yet measured
