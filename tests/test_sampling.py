"""The compiled ziggurat draws standard normals: the whole distribution, every layer's
mass, the tail, and the scalar pass's retry when its spare bits run out.  Seeds are
fixed, so these statistical tests are deterministic (each would fail a wrong sampler:
a missing wedge or tail moves its layer's mass by many standard errors)."""

import numpy as np
import pytest
from scipy import stats

from escortopt.sampling import _W, R, standard_normal


def test_distribution_is_standard_normal():
    x = standard_normal(np.random.default_rng(0), (400_000,))
    assert stats.kstest(x, "norm").pvalue > 1e-3
    n = x.size
    assert abs(x.mean()) < 5 / np.sqrt(n)
    assert abs(x.var() - 1) < 5 * np.sqrt(2 / n)


def test_every_layer_and_the_tail_have_their_mass():
    n = 2_000_000
    x = np.abs(standard_normal(np.random.default_rng(1), (n,)))
    edges = np.sort(_W[1:] * 2.0**52)  # each layer's right edge; the widest is R
    assert edges[-1] == pytest.approx(R)
    bins = np.concatenate([[0.0], edges, [np.inf]])
    observed = np.histogram(x, bins)[0]
    expected = n * 2 * np.diff(stats.norm.cdf(bins))
    assert stats.chisquare(observed, expected).pvalue > 1e-3
    tail = observed[-1]  # beyond R: drawn only by the tail branch
    assert abs(tail - expected[-1]) < 5 * np.sqrt(expected[-1])
    # and the shape of the tail: |x| given |x| > R is the normal truncated at R
    assert stats.kstest(x[x > R], stats.truncnorm(R, np.inf).cdf).pvalue > 1e-3


def test_seeded_draws_repeat_and_shapes_hold():
    a = standard_normal(np.random.default_rng(5), (7, 3))
    b = standard_normal(np.random.default_rng(5), (7, 3))
    assert a.shape == (7, 3) and np.array_equal(a, b)
    assert standard_normal(np.random.default_rng(5), (0, 4)).shape == (0, 4)


def test_running_out_of_spare_bits_is_retried_exactly():
    # with a single spare word every rejected draw forces a retry with more
    rng = np.random.default_rng(2)
    x = standard_normal(rng, (200_000,), spare=1)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    assert np.array_equal(x, standard_normal(np.random.default_rng(2), (200_000,), spare=1))


def test_branch_free_sign_gives_the_branching_pass_bit_for_bit():
    # the rectangle pass as it was before its speed work (a branch on the sign bit), against today's
    from numba import njit

    from escortopt import sampling

    @njit
    def branching(raw, out, ok, k, w):
        for j in range(out.shape[0]):
            bits = raw[j]
            idx = bits & np.uint64(255)
            rabs = (bits >> np.uint64(9)) & sampling._MASK
            x = np.float64(np.int64(rabs)) * w[idx]
            out[j] = -x if (bits >> np.uint64(8)) & np.uint64(1) else x
            ok[j] = rabs < k[idx]

    raw = np.random.default_rng(5).bit_generator.random_raw(100_000)
    raw[:2] = [np.uint64(0), np.uint64(1 << 8)]  # x = 0 with either sign: -0.0 stays -0.0
    want, got = np.empty(raw.size), np.empty(raw.size)
    ok_want, ok_got = np.empty(raw.size, np.bool_), np.empty(raw.size, np.bool_)
    branching(raw, want, ok_want, sampling._K, sampling._W)
    sampling._fast(raw, got, ok_got, sampling._K, sampling._W)
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
    np.testing.assert_array_equal(ok_got, ok_want)


def test_clipped_draws_are_the_normals_then_the_clip_bit_for_bit():
    # clipped_gaussian draws and clips in one compiled call: the same numbers, and the same
    # words taken from the generator, as drawing the normals and then clipping them
    from escortopt import sampling

    for n, shape in [(200, (20, 1)), (7, (5, 2)), (1, (20, 1)), (0, (20, 1)), (3000, (4, 3))]:
        mean = np.random.default_rng(n).normal(0, 0.3, shape)
        std = np.full(shape, 0.4)
        lo, hi = -0.6, np.full(shape[1:], 0.5)
        a, b = np.random.default_rng(9), np.random.default_rng(9)
        got = sampling.clipped_gaussian(a, mean, std, n, lo, hi)
        Z = sampling._normals(b, n * mean.size, None).reshape(n, mean.size)
        sampling._affine_clip(Z, mean.reshape(-1), std.reshape(-1), np.broadcast_to(lo, shape).reshape(-1).copy(),
                              np.broadcast_to(hi, shape).reshape(-1).copy())
        np.testing.assert_array_equal(got.view(np.int64), Z.reshape((n, *shape)).view(np.int64))
        assert a.bit_generator.state == b.bit_generator.state
