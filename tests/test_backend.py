"""The backend seam (escortopt.backend): one object per planner.backend, samples first at
the seam, the compiled backend equal to the numpy reference."""

import numpy as np
import pytest

from escortopt import backend as be
from escortopt.belief import Belief
from escortopt.params import BACKENDS
from escortopt.studies.bench import bench_context


def _scene(seed=0, K=70, T=8, N=12):
    rng = np.random.default_rng(seed)
    mean = rng.uniform(0, 60, (N, 2))
    var = np.exp(rng.uniform(np.log(0.3), np.log(40), N))
    P = rng.uniform(0, 60, (K, T, 2))
    return rng, mean, var, P


def test_every_configurable_backend_has_one_and_no_other():
    assert set(be.BACKENDS) == set(BACKENDS)
    assert be.backend("numba") is be.BACKENDS["numba"] and be.backend(be.BACKENDS["numpy"]) is be.BACKENDS["numpy"]
    with pytest.raises(ValueError, match=r"backend must be one of .*'bogus'"):
        be.backend("bogus")


def test_the_seam_is_samples_first_and_the_backends_agree():
    rng, mean, var, P = _scene()
    numpy, numba = be.backend("numpy"), be.backend("numba")
    for b in (numpy, numba):
        assert b.visit_counts(P, mean, 12.0).shape == (len(P), len(mean))
        assert all(x.shape == (len(P), len(mean)) for x in b.looks(P, mean, np.sqrt(var), 12.0, 0.8))
    np.testing.assert_array_equal(numba.visit_counts(P, mean, 12.0), numpy.visit_counts(P, mean, 12.0))
    for got, ref in zip(numba.looks(P, mean, np.sqrt(var), 12.0, 0.8), numpy.looks(P, mean, np.sqrt(var), 12.0, 0.8),
                        strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    iso = Belief(mean=mean, info=1.0 / var)
    full = Belief.full(mean, rng.uniform(0.5, 2.0, (len(mean), 1, 1)) * np.eye(2) + 0.3 * np.eye(2)[::-1])
    goal = np.array([50.0, 30.0])
    for belief in (iso, full):
        for estimator in ("closed", "exact"):
            args = (belief, goal, 0.95, 3.0, 25.0, estimator, 4)
            np.testing.assert_allclose(numba.pa_reward(*args)(P), numpy.pa_reward(*args)(P), rtol=1e-10, atol=1e-10)


def test_a_planning_problem_picks_its_backend_once():
    ctx = bench_context(samples=16)
    assert ctx.backend is ctx.backend is be.BACKENDS[ctx.config.planner.backend]
    assert ctx.fast == ctx.backend.compiled
