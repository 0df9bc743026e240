"""Every escort-method dispatch is exhaustive: a method (or kernel code) that a form does
not implement raises a ValueError naming it, in numpy, numba and CasADi, instead of being
scored as another method (SE for a satisfaction method, MI-UCB for any other)."""

import casadi as ca
import numpy as np
import pytest

from escortopt import kernels, methods, rewards, symbolic
from escortopt.belief import Belief
from escortopt.methods import EscortMethod
from escortopt.rewards import EscortModel

TOY_SAT = EscortMethod("toy", 3, True, "toy", "#000000", "a satisfaction method no form implements")
TOY_INFO = EscortMethod("toy-info", 4, False, "toy-info", "#000000", "an information method no form implements")


@pytest.fixture
def toys(monkeypatch):
    """Two methods named in methods.py but given no reward formula anywhere."""
    monkeypatch.setitem(methods.ESCORT_METHODS, TOY_SAT.name, TOY_SAT)
    monkeypatch.setitem(methods.ESCORT_METHODS, TOY_INFO.name, TOY_INFO)


def _scene(K=70, A=1, T=6, N=9, seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.uniform(0, 40, (N, 2))
    belief = Belief(mean=mean, info=np.full(N, 0.5))
    pa_P = rng.uniform(0, 40, (K, A, T, 2))
    own = rng.uniform(0, 40, (K, T, 2))
    counts = rng.integers(0, 2, (K, N)).astype(float)
    return belief, pa_P, own, counts


@pytest.mark.parametrize("name", [TOY_SAT.name, TOY_INFO.name])
def test_numpy_reference_reward_rejects_a_method_it_does_not_implement(toys, name):
    belief, pa_P, _own, counts = _scene()
    with pytest.raises(ValueError, match=name):
        rewards.escort_reward(name, pa_P, belief, belief.info + counts, 0.95, 3.0)


@pytest.mark.parametrize("name", [TOY_SAT.name, TOY_INFO.name])
@pytest.mark.parametrize("backend, estimator", [("numpy", "closed"), ("numpy", "exact"), ("numba", "closed"),
                                                ("numba", "exact")])
def test_escort_scorer_rejects_a_method_no_backend_implements(toys, name, backend, estimator):
    belief, pa_P, own, counts = _scene()
    with pytest.raises(ValueError, match=name):
        model = EscortModel(10.0, 0.8, 0.95, 3.0, estimator=estimator, points=3)
        rewards.EscortScorer(name, belief, pa_P, counts, model, backend=backend)(own)


@pytest.mark.parametrize("name", [TOY_SAT.name, TOY_INFO.name])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_detection_aware_scorer_rejects_a_method_no_backend_implements(toys, name, backend):
    belief, pa_P, own, counts = _scene()
    looks = (np.zeros_like(counts), np.zeros_like(counts))
    with pytest.raises(ValueError, match=name):
        model = EscortModel(10.0, 0.8, 0.95, 3.0, prediction="detection", max_looks=12.0)
        rewards.EscortScorer(name, belief, pa_P, looks, model, backend=backend)(own)


@pytest.mark.parametrize("code", [3, -1])
def test_compiled_reduction_rejects_an_unknown_code(code):
    lp = -np.abs(np.random.default_rng(1).normal(size=(2, 5)))
    with pytest.raises(ValueError, match="escort method code"):
        kernels.escort._method_reward(code, lp, lp - 0.1)


@pytest.mark.parametrize("kind", ["mean", "detection"])
@pytest.mark.parametrize("code", [3, 4])
def test_compiled_escort_kernels_reject_an_unknown_code(kind, code):
    """The fused kernels themselves (not only their Python constructors) branch on every
    code they know and raise for any other: a code that slipped past the validation is
    never scored as SE or MI-UCB."""
    belief, pa_P, own, counts = _scene()
    if kind == "mean":
        kernel = kernels.EscortKernel("se", belief, pa_P, counts, EscortModel(10.0, 0.8, 0.95, 3.0))
    else:
        z = np.zeros_like(counts)
        model = EscortModel(10.0, 0.8, 0.95, 3.0, prediction="detection", max_looks=12.0)
        kernel = kernels.DetectionKernel("se", belief, pa_P, (z, z), model)
    kernel.method = code
    with pytest.raises(ValueError, match="escort method code"):
        kernel(own)


@pytest.mark.parametrize("name", [TOY_SAT.name, TOY_INFO.name])
def test_compiled_kernel_constructors_reject_a_method_they_do_not_implement(toys, name):
    belief, pa_P, _own, counts = _scene()
    with pytest.raises(ValueError, match=name):
        kernels.EscortKernel(name, belief, pa_P, counts, EscortModel(10.0, 0.8, 0.95, 3.0))


@pytest.mark.parametrize("name", [TOY_SAT.name, TOY_INFO.name])
@pytest.mark.parametrize("prediction", ["mean", "detection"])
def test_symbolic_reward_rejects_a_method_it_does_not_implement(toys, name, prediction):
    rng = np.random.default_rng(2)
    PE = [ca.DM(rng.uniform(0, 40, (2, 4)))]
    XA = [ca.DM(rng.uniform(0, 40, (2, 4)))]
    mean, info = ca.DM(rng.uniform(0, 40, (2, 3))), ca.DM(np.full(3, 0.5))
    with pytest.raises(ValueError, match=name):
        symbolic.escort_reward_expr(name, PE if prediction == "detection" else PE[0], XA, mean, info, 10.0, 0.8,
                                    0.95, 3.0, 5.0, prediction=prediction, p_D=1.0, max_looks=4)


@pytest.mark.parametrize("name", ["se", "si", "mi-ucb"])
def test_every_paper_method_is_implemented_by_every_form(name):
    belief, pa_P, own, counts = _scene()
    ref = rewards.escort_reward(name, pa_P, belief, belief.info + 0.8**-2 * (counts + 0), 0.95, 3.0)
    assert np.all(np.isfinite(ref))
    for backend in ("numpy", "numba"):
        got = rewards.EscortScorer(name, belief, pa_P, counts, EscortModel(10.0, 0.8, 0.95, 3.0), backend=backend)(own)
        assert np.all(np.isfinite(got))


def test_unknown_method_names_are_rejected_naming_the_allowed_ones():
    with pytest.raises(ValueError, match=r"'mi-ucb', 'si', 'se'.*'bogus'"):
        methods.escort_method("bogus")


def test_kernel_codes_are_the_methods_codes():
    """The compiled kernels keep the codes as literals of their own file (numba's cache
    tracks no other file): they must be methods.py's."""
    assert kernels.KERNEL_CODES == {name: m.code for name, m in methods.ESCORT_METHODS.items()}
    assert (kernels.MI_UCB_CODE, kernels.SI_CODE, kernels.SE_CODE) == tuple(
        methods.ESCORT_METHODS[n].code for n in (methods.MI_UCB, methods.SI, methods.SE))


def test_a_new_method_through_the_documented_places(monkeypatch):
    """docs/extending.md ("An escort method") lists the places a method touches; a toy
    satisfaction method entered in methods.py, the numpy table and the CasADi table is
    scored by the numpy reference, the numpy scorer and the CasADi reward alike (here
    sum over the PAs of log P_avoid(predicted) - log P_avoid(current)), and the compiled
    backend, whose place (kernels/escort.py) it was not given, refuses it."""
    from escortopt import satisfaction as sat

    monkeypatch.setitem(methods.ESCORT_METHODS, TOY_SAT.name, TOY_SAT)
    monkeypatch.setitem(rewards._SATISFACTION_TERMS, TOY_SAT.name, lambda lp: lp)
    monkeypatch.setitem(symbolic._SATISFACTION_EXPRS, TOY_SAT.name, lambda lp_cur, lp_pred: lp_pred - lp_cur)
    belief, pa_P, own, counts = _scene(K=1, A=2)
    model = EscortModel(10.0, 0.8, 0.95, 3.0)
    info_pred = rewards.EscortScorer("se", belief, pa_P, counts, model).predicted_info(own)
    lp_cur = sat.log_avoid(pa_P, belief.mean, belief.variance, 0.95, 3.0)
    lp_pred = sat.log_avoid(pa_P, belief.mean, 1.0 / info_pred[:, None, :], 0.95, 3.0)
    expected = (lp_pred - lp_cur).sum(-1)
    assert abs(expected[0]) > 1e-6  # not vacuous
    np.testing.assert_allclose(rewards.escort_reward(TOY_SAT.name, pa_P, belief, info_pred, 0.95, 3.0), expected,
                               rtol=1e-12)
    np.testing.assert_allclose(rewards.EscortScorer(TOY_SAT.name, belief, pa_P, counts, model)(own), expected,
                               rtol=1e-12)
    # the CasADi form, on the same positions (its hard in-range indicator is the numpy
    # count; it sees the own poses only, so the others' counts are left out here)
    zero = np.zeros_like(counts)
    alone = rewards.EscortScorer(TOY_SAT.name, belief, pa_P, zero, model)(own)
    expr = symbolic.escort_reward_expr(TOY_SAT.name, ca.DM(own[0].T), [ca.DM(X.T) for X in pa_P[0]],
                                       ca.DM(belief.mean.T), ca.DM(belief.info), 10.0, 0.8, 0.95, 3.0, 0.0,
                                       indicator="hard")
    assert abs(alone[0]) > 1e-6
    assert float(ca.evalf(expr)) == pytest.approx(float(alone[0]), rel=1e-10, abs=1e-12)
    with pytest.raises(ValueError, match="no compiled reward"):
        rewards.EscortScorer(TOY_SAT.name, belief, pa_P, counts, model, backend="numba")
