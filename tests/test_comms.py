"""The channel's fault models, and what they do to an episode."""

import numpy as np
import pytest

from escortopt import run_episode
from escortopt.comms import Channel, keep_probability
from escortopt.params import Comms, ConfigError
from escortopt.solvers import DecCEM

from .conftest import small_config


def test_synchronous_channel_delivers_at_the_end_of_the_round():
    ch = Channel(3)
    ch.broadcast(0, "a")
    assert ch.receive(1) == {}
    ch.end_round()
    assert ch.receive(1) == {0: "a"} and ch.receive(2) == {0: "a"} and ch.receive(0) == {}
    ch.broadcast(0, "b")
    ch.end_round()
    assert ch.receive(1) == {0: "b"}  # the latest message per sender


@pytest.mark.parametrize("delay", [1, 3])
def test_delay_of_k_exchanges(delay):
    ch = Channel(2, Comms(delay=delay))
    ch.broadcast(0, "x")
    for _ in range(delay):
        ch.end_round()
        assert ch.receive(1) == {}
    ch.end_round()
    assert ch.receive(1) == {0: "x"}


def test_measurements_are_queued_not_overwritten():
    ch = Channel(2)
    ch.broadcast(0, "m1", kind="meas")
    ch.broadcast(0, "m2", kind="meas")
    ch.end_round()
    assert ch.collect(1) == [(0, "m1"), (0, "m2")]
    assert ch.collect(1) == []
    assert ch.receive(1) == {}  # measurement batches are not planner messages


def test_independent_loss_has_the_configured_rate():
    ch = Channel(2, Comms(loss=0.3), np.random.default_rng(0))
    n = 20000
    for _ in range(n):
        ch.broadcast(0, 1, kind="meas")
    ch.end_round()
    got = len(ch.collect(1)) / n
    assert abs(got - 0.7) < 4 * np.sqrt(0.21 / n)
    assert ch.stats()["lost"] + ch.stats()["delivered"] == n


def test_loss_grows_with_distance_beyond_the_range():
    comms = Comms(range=20.0, range_scale=10.0)
    assert keep_probability(15.0, comms) == 1.0
    assert keep_probability(30.0, comms) == pytest.approx(np.exp(-1.0))
    ch = Channel(3, comms, np.random.default_rng(1))
    ch.set_positions(np.array([[0, 0], [10, 0], [60, 0]]))
    n = 5000
    for _ in range(n):
        ch.broadcast(0, 1, kind="meas")
    ch.end_round()
    assert len(ch.collect(1)) == n  # within range
    assert abs(len(ch.collect(2)) / n - np.exp(-4.0)) < 0.01  # 40 m beyond


def test_blackout_delivers_nothing():
    ch = Channel(3, Comms(blackout=True))
    ch.broadcast(0, "x")
    ch.broadcast(1, "y", kind="meas")
    ch.end_round()
    assert all(ch.receive(r) == {} and ch.collect(r) == [] for r in range(3))


@pytest.mark.parametrize("bad, field", [({"loss": 1.5}, "comms.loss"), ({"delay": -1}, "comms.delay"),
                                        ({"range": 0.0}, "comms.range"), ({"range_scale": -2.0}, "comms.range_scale")])
def test_bad_comms_values_are_rejected(bad, field):
    with pytest.raises(ConfigError, match=field):
        Comms(**bad)


def test_a_blacked_out_pa_plans_on_the_prior_like_the_blind_baseline():
    cfg = small_config("se", 2, time_limit=10)
    cut = cfg.replace(comms=Comms(blackout=True))
    r = run_episode(cut, DecCEM())
    var = np.asarray(r.robot_belief_var)  # (steps, R, N)
    assert np.all(var[:, 0] == cfg.scenario.prior_variance)  # the PA never hears a measurement
    assert np.any(var[-1, 1:] < cfg.scenario.prior_variance)  # escorts still measure for themselves
    assert r.to_dict()["channel"]["delivered"] == 0


def test_lost_measurements_never_reach_a_robot_and_beliefs_diverge():
    cfg = small_config("se", 2, time_limit=12).replace(comms=Comms(loss=0.5))
    r = run_episode(cfg, DecCEM())
    var = np.asarray(r.robot_belief_var)
    fused = np.asarray(r.belief_var)
    assert np.all(var >= fused[:, None, :] - 1e-12)  # nobody knows more than all measurements
    assert not np.allclose(var[:, 0], var[:, 1])  # PA and escort hold different beliefs
    ch = r.to_dict()["channel"]
    assert ch["lost"] > 0 and ch["delivered"] > 0


def test_lossless_channel_means_one_shared_belief():
    # a comms range no robot can leave: lossless, but recorded like any other channel
    cfg = small_config("se", 2, time_limit=8).replace(comms=Comms(range=1e6))
    r = run_episode(cfg, DecCEM())
    var = np.asarray(r.robot_belief_var)
    for robot in range(var.shape[1]):
        np.testing.assert_array_equal(var[:, robot], np.asarray(r.belief_var))
    assert r.to_dict()["channel"]["lost"] == 0
    # and it is the very episode of the default channel
    default = run_episode(small_config("se", 2, time_limit=8), DecCEM())
    assert default.robot_belief_var == []
    np.testing.assert_array_equal(np.asarray(default.poses), np.asarray(r.poses))
