"""The single-robot CEM: known optimum, non-finite rewards, early stop, determinism."""

import numpy as np

from escortopt.solvers.cem import GaussianCEM, cem_maximise


def test_cem_finds_known_optimum_of_shifted_quadratic():
    target = np.array([0.3, -0.7, 1.2, 0.0, -0.2])

    def f(U):
        return -((U - target) ** 2).sum(-1)

    cem = cem_maximise(f, 5, np.random.default_rng(0), std=1.0, samples=300, elites=30, iterations=60)
    np.testing.assert_allclose(cem.mean, target, atol=1e-3)


def test_cem_finds_global_optimum_of_multimodal_function():
    # two basins; the global one (value 1 at x = 2) is narrower than the local one (0.8 at x = -2)
    def f(U):
        x = U[:, 0]
        return np.exp(-(x - 2) ** 2) + 0.8 * np.exp(-((x + 2) ** 2) / 4)

    grid = np.linspace(-6, 6, 1_200_001)[:, None]
    x_star = grid[np.argmax(f(grid)), 0]  # ~1.985: the other basin's tail shifts it
    cem = cem_maximise(f, 1, np.random.default_rng(1), std=3.0, samples=500, elites=25, iterations=40)
    assert abs(cem.mean[0] - x_star) < 1e-4


def test_nonfinite_rewards_rank_last_and_are_counted():
    def f(U):
        R = -(U**2).sum(-1)
        R[U[:, 0] > 0.5] = np.nan  # a region that must never be chosen
        R[U[:, 0] < -0.5] = np.inf  # +inf is not a reward either
        return R

    cem = GaussianCEM(mean=np.zeros(2), std=np.ones(2), lower=-np.inf, upper=np.inf, samples=200, elites=20,
                      min_std=1e-9, rng=np.random.default_rng(2))
    cem.iterate(f, 1)
    assert cem.nonfinite > 0
    assert np.isfinite(cem.best_reward)
    assert abs(cem.mean[0]) <= 0.5


def test_early_stop_on_variance():
    cem = GaussianCEM(mean=np.zeros(3), std=np.full(3, 1.0), lower=-np.inf, upper=np.inf, samples=100, elites=10,
                      min_std=0.05, rng=np.random.default_rng(3))
    cem.iterate(lambda U: -(U**2).sum(-1), 500)
    assert cem.converged
    assert cem.iterations < 500


def test_samples_respect_the_bound():
    cem = GaussianCEM(mean=np.zeros(4), std=np.full(4, 5.0), lower=-0.6, upper=0.6, samples=1000, elites=10,
                      min_std=1e-3, rng=np.random.default_rng(4))
    U = cem.sample()
    assert U.shape == (1000, 4) and np.abs(U).max() <= 0.6


def test_same_seed_same_result():
    def run(seed):
        return cem_maximise(lambda U: -np.abs(U - 0.1).sum(-1), 3, np.random.default_rng(seed),
                            iterations=5).mean

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))
