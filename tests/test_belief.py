"""escortopt.belief and escortopt.sensor: property-based checks of the information form.

Data are drawn from seeded numpy Generators whose seeds and sizes hypothesis chooses;
references are explicit loops and explicit 2N x 2N information matrices.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from escortopt import sensor
from escortopt.belief import Belief, predicted_information, visit_counts
from escortopt.sensor import Measurements

SETTINGS = settings(deadline=None, max_examples=50, database=None)

seeds = st.integers(0, 2**32 - 1)
n_objects = st.integers(1, 8)
n_meas = st.integers(0, 30)
noise = st.floats(0.1, 5.0)


def random_belief(rng, n):
    return Belief(mean=rng.uniform(0, 100, size=(n, 2)), info=rng.uniform(0.01, 5.0, size=n))


def random_meas(rng, n, m):
    return Measurements(index=rng.integers(0, n, size=m), value=rng.uniform(0, 100, size=(m, 2)),
                        sensor=rng.integers(0, 3, size=m))


def concat(a, b):
    return Measurements(np.concatenate([a.index, b.index]), np.concatenate([a.value, b.value]),
                        np.concatenate([a.sensor, b.sensor]))


def assert_belief_close(a, b, tol=1e-9):
    np.testing.assert_allclose(a.info, b.info, rtol=tol, atol=0)
    np.testing.assert_allclose(a.mean, b.mean, rtol=0, atol=tol * 100)  # means are O(100) m


def explicit_update(belief, meas, noise_std):
    """Sequential scalar Kalman (information) update, one measurement at a time."""
    mean = belief.mean.copy()
    info = belief.info.copy()
    w = noise_std**-2
    for i, y in zip(meas.index, meas.value, strict=True):
        new = info[i] + w
        mean[i] = (info[i] * mean[i] + w * y) / new
        info[i] = new
    return Belief(mean, info)


@SETTINGS
@given(seed=seeds, n=n_objects, ma=n_meas, mb=n_meas, s=noise)
def test_update_additivity(seed, n, ma, mb, s):
    rng = np.random.default_rng(seed)
    b0 = random_belief(rng, n)
    A, B = random_meas(rng, n, ma), random_meas(rng, n, mb)
    assert_belief_close(b0.update(A, s).update(B, s), b0.update(concat(A, B), s))


@SETTINGS
@given(seed=seeds, n=n_objects, m=n_meas, s=noise)
def test_update_matches_sequential_scalar_updates(seed, n, m, s):
    rng = np.random.default_rng(seed)
    b0 = random_belief(rng, n)
    meas = random_meas(rng, n, m)
    assert_belief_close(b0.update(meas, s), explicit_update(b0, meas, s))


@SETTINGS
@given(seed=seeds, n=n_objects, m=n_meas, s=noise, data=st.data())
def test_update_order_independent(seed, n, m, s, data):
    rng = np.random.default_rng(seed)
    b0 = random_belief(rng, n)
    meas = random_meas(rng, n, m)
    perm = np.array(data.draw(st.permutations(list(range(m)))), dtype=int)
    permuted = Measurements(meas.index[perm], meas.value[perm], meas.sensor[perm])
    assert_belief_close(b0.update(meas, s), b0.update(permuted, s))


@SETTINGS
@given(seed=seeds, n=n_objects, m=n_meas, s=noise)
def test_variance_never_grows_and_info_exact(seed, n, m, s):
    rng = np.random.default_rng(seed)
    b0 = random_belief(rng, n)
    meas = random_meas(rng, n, m)
    b1 = b0.update(meas, s)
    assert np.all(b1.variance <= b0.variance)
    counts = np.array([np.sum(meas.index == i) for i in range(n)])
    np.testing.assert_allclose(b1.info - b0.info, counts / s**2, rtol=1e-12, atol=1e-12)
    # objects without a measurement are untouched
    untouched = counts == 0
    np.testing.assert_allclose(b1.mean[untouched], b0.mean[untouched], rtol=1e-14, atol=0)
    np.testing.assert_array_equal(b1.info[untouched], b0.info[untouched])


@SETTINGS
@given(seed=seeds, n=n_objects, v=st.floats(0.01, 100.0), s=noise)
def test_single_measurement_posterior_mean(seed, n, v, s):
    rng = np.random.default_rng(seed)
    b0 = Belief(mean=rng.uniform(0, 100, size=(n, 2)), info=np.full(n, 1.0 / v))
    i = int(rng.integers(0, n))
    y = rng.uniform(0, 100, size=2)
    b1 = b0.update(Measurements(np.array([i]), y[None], np.array([0])), s)
    ref = (b0.mean[i] / v + y / s**2) / (1 / v + 1 / s**2)
    np.testing.assert_allclose(b1.mean[i], ref, rtol=1e-12, atol=1e-10)
    assert b1.variance[i] == pytest.approx(1 / (1 / v + 1 / s**2), rel=1e-12)


def test_empty_update_is_identity():
    b0 = Belief(np.ones((3, 2)), np.ones(3))
    b1 = b0.update(Measurements.empty(), 1.0)
    np.testing.assert_array_equal(b1.mean, b0.mean)
    np.testing.assert_array_equal(b1.info, b0.info)
    assert len(Measurements.empty()) == 0


def test_prior_reproducible_and_consistent():
    truth = np.random.default_rng(0).uniform(20, 80, size=(20, 2))
    a = Belief.prior(truth, 25.0, np.random.default_rng(42))
    b = Belief.prior(truth, 25.0, np.random.default_rng(42))
    c = Belief.prior(truth, 25.0, np.random.default_rng(43))
    np.testing.assert_array_equal(a.mean, b.mean)
    assert not np.allclose(a.mean, c.mean)
    np.testing.assert_allclose(a.info, 1 / 25.0)
    np.testing.assert_allclose(a.variance, 25.0)
    # consistent prior: the error is a draw from N(0, 25 I)
    many = np.zeros((20_000, 2))
    big = Belief.prior(many, 25.0, np.random.default_rng(5))
    err = big.mean - many
    assert abs(err.mean()) < 5 * 5.0 / math.sqrt(err.size)
    assert err.std() == pytest.approx(5.0, rel=0.02)


def explicit_predicted(info, positions, mean, r_s, sigma):
    out = np.array(info, dtype=float).copy()
    for i in range(len(mean)):
        for p in positions:
            if math.hypot(p[0] - mean[i][0], p[1] - mean[i][1]) < r_s:
                out[i] += 1.0 / sigma**2
    return out


@SETTINGS
@given(seed=seeds, n=n_objects, P=st.integers(1, 25), K=st.integers(1, 4),
       r_s=st.floats(1.0, 30.0), s=noise)
def test_predicted_information_explicit_loop(seed, n, P, K, r_s, s):
    rng = np.random.default_rng(seed)
    b = random_belief(rng, n)
    pos = rng.uniform(0, 100, size=(K, P, 2))
    got = predicted_information(b.info, pos, b.mean, r_s, s)
    assert got.shape == (K, n)
    for k in range(K):
        np.testing.assert_allclose(got[k], explicit_predicted(b.info, pos[k], b.mean, r_s, s), rtol=1e-12)
    single = predicted_information(b.info, pos[0], b.mean, r_s, s)
    np.testing.assert_allclose(single, got[0], rtol=1e-14)
    counts = visit_counts(pos, b.mean, r_s)
    assert np.all(counts == np.round(counts)) and np.all(counts >= 0) and np.all(counts <= P)


def test_predicted_information_uses_the_mean_not_the_truth():
    mean = np.array([[0.0, 0.0], [50.0, 0.0]])
    info = np.array([1.0, 1.0])
    pos = np.array([[9.0, 0.0], [11.0, 0.0], [45.0, 0.0]])  # 9 in range of 0; 11 not; 45 of #2
    got = predicted_information(info, pos, mean, 10.0, 0.5)
    np.testing.assert_allclose(got, [1.0 + 4.0, 1.0 + 4.0])


def information_matrix(info):
    """Explicit 2N x 2N information matrix of independent isotropic 2D blocks."""
    n = len(info)
    L = np.zeros((2 * n, 2 * n))
    for i in range(n):
        L[2 * i:2 * i + 2, 2 * i:2 * i + 2] = info[i] * np.eye(2)
    return L


@SETTINGS
@given(seed=seeds, n=n_objects, m=n_meas, s=noise)
def test_information_gain_is_half_logdet_difference(seed, n, m, s):
    rng = np.random.default_rng(seed)
    b0 = random_belief(rng, n)
    b1 = b0.update(random_meas(rng, n, m), s)
    sign0, ld0 = np.linalg.slogdet(information_matrix(b0.info))
    sign1, ld1 = np.linalg.slogdet(information_matrix(b1.info))
    assert sign0 == 1 and sign1 == 1
    ref = 0.5 * (ld1 - ld0)
    assert b0.information_gain(b1) == pytest.approx(ref, rel=1e-9, abs=1e-9)
    assert b0.information_gain(b1) >= 0


def test_measure_only_objects_in_true_range():
    rng = np.random.default_rng(21)
    truth = rng.uniform(0, 100, size=(60, 2))
    escorts = rng.uniform(0, 100, size=(4, 2))
    r_s = 18.0
    meas = sensor.measure(escorts, truth, r_s, 1.0, np.random.default_rng(3))
    got = sorted(zip(meas.sensor.tolist(), meas.index.tolist(), strict=True))
    ref = sorted((b, i) for b in range(4) for i in range(60)
                 if math.hypot(*(escorts[b] - truth[i])) < r_s)
    assert got == ref and len(ref) > 0
    # a belief mean is not involved: an object just outside range is never measured
    edge = np.array([[r_s + 1e-9, 0.0], [r_s - 1e-9, 0.0]])
    m2 = sensor.measure(np.zeros((1, 2)), edge, r_s, 1.0, np.random.default_rng(0))
    assert m2.index.tolist() == [1]
    # a single escort position (2,) is accepted
    m3 = sensor.measure(escorts[0], truth, r_s, 1.0, np.random.default_rng(3))
    assert sorted(m3.index.tolist()) == sorted(i for b, i in ref if b == 0)


def test_measure_none_in_range():
    m = sensor.measure(np.array([[0.0, 0.0]]), np.array([[50.0, 50.0]]), 10.0, 1.0,
                       np.random.default_rng(0))
    assert len(m) == 0 and m.value.shape == (0, 2)


@pytest.mark.parametrize("noise_std", [0.5, 2.0])
def test_measure_noise_statistics(noise_std):
    rng = np.random.default_rng(31)
    truth = rng.uniform(-5, 5, size=(20_000, 2))  # all within range of the origin
    meas = sensor.measure(np.zeros((1, 2)), truth, 10.0, noise_std, np.random.default_rng(32))
    assert len(meas) == len(truth)
    err = meas.value - truth[meas.index]
    assert np.abs(err.mean(0)).max() < 5 * noise_std / math.sqrt(len(truth))
    np.testing.assert_allclose(err.std(0), noise_std, rtol=0.03)
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.05


@pytest.mark.parametrize("p_d", [0.3, 0.8])
def test_detection_probability_thins_the_looks_independently(p_d):
    truth = np.random.default_rng(5).uniform(-5, 5, size=(4000, 2))  # all within range of both escorts
    escorts = np.array([[0.0, 0.0], [1.0, 0.0]])
    meas = sensor.measure(escorts, truth, 10.0, 1.0, np.random.default_rng(6), detection_probability=p_d)
    n = 2 * len(truth)
    assert abs(len(meas) - p_d * n) < 4 * math.sqrt(n * p_d * (1 - p_d))  # binomial, 4 sigma
    both = np.intersect1d(meas.index[meas.sensor == 0], meas.index[meas.sensor == 1])
    assert abs(len(both) - p_d**2 * len(truth)) < 4 * math.sqrt(len(truth) * p_d**2 * (1 - p_d**2))
    # a detected object is measured as always: truth plus the noise
    err = meas.value - truth[meas.index]
    np.testing.assert_allclose(err.std(0), 1.0, rtol=0.05)


def test_detection_probability_one_is_the_papers_sensor_bit_for_bit():
    # the paper's sensor draws exactly one normal pair per in-range object and nothing else
    rng = np.random.default_rng(21)
    truth, escorts = rng.uniform(0, 100, size=(60, 2)), rng.uniform(0, 100, size=(4, 2))
    used = np.random.default_rng(3)
    m = sensor.measure(escorts, truth, 18.0, 1.0, used, detection_probability=1.0)
    ref = np.random.default_rng(3)
    noise = ref.normal(0.0, 1.0, size=(len(m), 2))
    assert used.bit_generator.state == ref.bit_generator.state  # no detection draw was made
    np.testing.assert_array_equal(m.value, truth[m.index] + noise)
    thinned = np.random.default_rng(3)
    sensor.measure(escorts, truth, 18.0, 1.0, thinned, detection_probability=0.999)
    assert thinned.bit_generator.state != ref.bit_generator.state  # below 1 the draw is made
