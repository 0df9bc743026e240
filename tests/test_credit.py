"""Causal credit and a PA that counts on its escorts (escortopt.credit): the numpy
reference against a plain filter, the compiled and CasADi twins against it, the static
prefix count, the hedge, and the settings."""

import casadi as ca
import numpy as np
import pytest

from escortopt import credit, motion, symbolic
from escortopt.backend import backend
from escortopt.config_errors import ConfigError
from escortopt.escort_model import EscortModel
from escortopt.params import Config, Planner
from escortopt.rewards import MovingEscortScorer

DT, Q, NOISE = 1.0, 0.01, 0.25


def _filtered_at(C0, counts, t, lead):
    """The position variance at step index t from the looks at indices <= t - lead, one
    predict-update at a time (the definition)."""
    c = np.array(C0, float)
    for u in range(t + 1):
        c = motion.predict_C(c, DT, Q)
        if u <= t - lead and counts[u] > 0:
            c, _ = motion.update_C(c, np.array(NOISE / counts[u]))
    return c[0]


@pytest.mark.parametrize("lead", [0, 1, 4])
def test_causal_variance_is_the_filter_over_the_earlier_looks(lead):
    rng = np.random.default_rng(lead)
    C0 = np.array([4.0, 0.5, 0.3])
    counts = (rng.random((6, 20)) < 0.3) * rng.integers(1, 3, (6, 20)).astype(float)
    got = credit.causal_variance(C0, counts, DT, Q, NOISE, lead)
    want = np.array([[_filtered_at(C0, n, t, lead) for t in range(20)] for n in counts])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # a look never lowers the variance credited before it (plus the lead)
    first = np.argmax(counts > 0, axis=1)
    track = motion.track(np.zeros((1, 2)), np.zeros((1, 2)), C0[None], 20, DT, Q).var[:, 0]
    for k, f in enumerate(first):
        if counts[k].any():
            np.testing.assert_allclose(got[k, : f + lead], track[: f + lead], rtol=1e-12)


def test_a_static_belief_credits_a_prefix_count():
    info = np.array([0.1, 0.2, 0.5])
    tr = credit.static_track(np.zeros((3, 2)), info, 20, DT)
    counts = (np.random.default_rng(0).random((4, 20, 3)) < 0.3).astype(float)
    for lead in (0, 2):
        got = credit.predicted_variance(tr, counts, NOISE, lead)
        n = np.concatenate([np.zeros((4, lead, 3)), np.cumsum(counts, 1)[:, : 20 - lead]], 1)
        np.testing.assert_allclose(got, 1.0 / (info + n / NOISE), rtol=1e-12)


def test_the_hedge_keeps_the_looks_enough_plans_make():
    counts = np.zeros((4, 3, 2))
    counts[:3, 1, 0] = 1.0  # 3 of 4 plans look at object 0 at step 1
    counts[:1, 2, 1] = 1.0  # 1 of 4 at object 1 at step 2
    kept = credit.hedged(counts, 0.5)
    assert kept[:, 1, 0].sum() == 3 and kept[:, 2, 1].sum() == 0
    assert credit.hedged(counts, 0.0) is counts


def _problem(seed, a=0.0):
    rng = np.random.default_rng(seed)
    K, T, A, N = 40, 20, 1, 8
    C = np.stack([rng.uniform(0.5, 25, N), rng.uniform(-0.5, 0.5, N), rng.uniform(0.05, 1, N)], 1)
    tr = motion.track(rng.uniform(0, 60, (N, 2)), rng.normal(0, 1, (N, 2)), C, T, DT, Q, a)
    own = rng.uniform(0, 60, (K, T, 2))
    pa = rng.uniform(0, 60, (K, A, T, 2))
    mates = rng.uniform(0, 60, (K, T, 2))
    return tr, own, pa, mates


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
@pytest.mark.parametrize("lead", [0, 3])
def test_compiled_and_numpy_causal_rewards_agree(method, lead):
    tr, own, pa, mates = _problem(lead)
    model = EscortModel(12.0, 0.5, 0.95, 3.0, credit="causal", lead=lead)
    out = {}
    for name in ("numpy", "numba"):
        be = backend(name)
        counts = be.look_counts(mates, tr, model.sensing_range)
        out[name] = MovingEscortScorer(method, tr, pa, counts, model, be)(own)
    np.testing.assert_allclose(out["numba"], out["numpy"], rtol=1e-9, atol=1e-12)
    smoothed = MovingEscortScorer(method, tr, pa, backend("numpy").look_counts(mates, tr, 12.0),
                                  EscortModel(12.0, 0.5, 0.95, 3.0), "numpy")(own)
    # the credit changes the reward (not MI-UCB's with lead 0: at the horizon's end the
    # smoothed variance is the filtered one)
    assert np.allclose(smoothed, out["numpy"]) == (method == "mi-ucb" and lead == 0)


@pytest.mark.parametrize("credit_", ["smoothed", "causal"])
@pytest.mark.parametrize("method", ["se", "mi-ucb"])
def test_compiled_and_numpy_agree_on_ou_objects(method, credit_):
    tr, own, pa, mates = _problem(20, a=0.125)
    model = EscortModel(12.0, 0.5, 0.95, 3.0, credit=credit_, lead=2)
    out = {}
    for name in ("numpy", "numba"):
        be = backend(name)
        out[name] = MovingEscortScorer(method, tr, pa, be.look_counts(mates, tr, 12.0), model, be)(own)
    np.testing.assert_allclose(out["numba"], out["numpy"], rtol=1e-9, atol=1e-12)
    cv = MovingEscortScorer(method, _problem(20)[0], pa, None, model, "numpy")(own)
    assert not np.allclose(cv, out["numpy"])  # the model's step is used


@pytest.mark.parametrize("lead", [0, 3])
def test_casadi_causal_reward_is_the_numpy_one(lead):
    tr, own, pa, mates = _problem(10 + lead)
    model = EscortModel(12.0, 0.5, 0.95, 3.0, credit="causal", lead=lead)
    counts = backend("numpy").look_counts(mates[:1], tr, 12.0)
    want = MovingEscortScorer("se", tr, pa[:1], counts, model, "numpy")(own[:1])[0]
    mean_t, var_t = symbolic.track_values(tr)
    expr = symbolic.moving_escort_reward_expr("se", [ca.DM(own[0].T), ca.DM(mates[0].T)], [ca.DM(pa[0, 0].T)],
                                              ca.DM(mean_t), ca.DM(var_t), ca.DM(tr.C.T), DT, Q, 12.0, 0.5, 0.95,
                                              3.0, 1.0, "hard", credit="causal", lead=lead)
    assert abs(float(ca.evalf(expr)) - want) <= 1e-9 * max(1.0, abs(want))


def test_settings_are_checked_in_one_line():
    with pytest.raises(ConfigError, match=r"planner.look_lead must be an integer in \[0, 19\]"):
        Planner(look_lead=20)
    with pytest.raises(ConfigError, match=r"pa_counts_on_escorts needs planner\.look_credit = 'causal'"):
        Planner(pa_counts_on_escorts=True)
    with pytest.raises(ConfigError, match=r"look_hedge needs planner\.pa_counts_on_escorts"):
        Planner(look_hedge=0.5)
    with pytest.raises(ConfigError, match=r"look_credit = 'causal' does not support belief\.negative_information"):
        Config.from_dict({"planner": {"look_credit": "causal"}, "belief": {"negative_information": True}})
    assert Planner().look_credit == "smoothed" and not Planner().pa_counts_on_escorts


@pytest.mark.parametrize("lead", [0, 2])
def test_compiled_counted_variance_and_avoid_are_the_numpy_ones(lead):
    from escortopt import kernels

    tr, _own, pa, mates = _problem(30 + lead, a=0.1 * lead)
    counts = backend("numpy").look_counts(mates, tr, 12.0)  # (K, T, N)
    want = credit.counted_variance(tr, counts, NOISE, lead)
    got = credit.counted_variance(tr, counts, NOISE, lead, pairs=kernels.causal_pairs)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    avoid = motion.moving_avoid_terms(pa[:, 0], tr.mean, want, 0.95, 3.0).sum(-1)
    np.testing.assert_allclose(kernels.avoid_per_sample(pa[:, 0], tr.mean, want, 0.95, 3.0), avoid, rtol=1e-12)
    np.testing.assert_allclose(kernels.avoid_per_sample(pa[:, 0], tr.mean, want[:1], 0.95, 3.0),
                               motion.moving_avoid_terms(pa[:, 0], tr.mean, want[:1], 0.95, 3.0).sum(-1), rtol=1e-12)
