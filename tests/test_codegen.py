"""CasADi functions compiled with the system's C compiler: bit for bit CasADi's own results
(:func:`codegen.compiled`), or to rounding over the samples' vector lanes (:func:`codegen.lanes`)."""

import pickle

import casadi as ca
import numpy as np
import pytest

from escortopt import codegen
from escortopt.robots import CasadiRobot

needs_cc = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler on this machine")


def _robot():
    x, u, dt = ca.SX.sym("state", 4), ca.SX.sym("control", 2), ca.SX.sym("dt")
    nxt = ca.vertcat(x[0] + dt * x[3] * ca.cos(x[2]), x[1] + dt * x[3] * ca.sin(x[2]), x[2] + dt * u[0],
                     ca.fmin(ca.fmax(x[3] + dt * u[1], 0), 2.0))
    return CasadiRobot(ca.Function("step", [x, u, dt], [nxt]), [-0.6, -1], [0.6, 1], start_extra=[1.0])


@needs_cc
def test_compiled_rollout_is_bit_for_bit_the_virtual_machines(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "exact")  # CasADi's generated code, not the lanes
    robot = _robot()
    assert robot.lanes() is None
    U = np.random.default_rng(0).uniform(-1, 1, (37, 9, 2))
    compiled = robot.rollout(robot.start(5, 6, 0.3), U, 0.7)
    assert list(tmp_path.glob("*.so"))  # it did compile
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "0")
    plain = _robot().rollout(robot.start(5, 6, 0.3), U, 0.7)
    np.testing.assert_array_equal(compiled, plain)


@needs_cc
def test_the_library_is_cached_and_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    fn = ca.Function("double_it", [x], [2 * x])
    a = codegen.compiled(fn)
    libs = sorted(tmp_path.glob("*.so"))
    b = codegen.compiled(fn)
    assert a is not None and b is not None and sorted(tmp_path.glob("*.so")) == libs and len(libs) == 1
    np.testing.assert_array_equal(np.asarray(b([1.5, -2.0])).ravel(), [3.0, -4.0])
    assert not list(tmp_path.glob("*.c"))  # no sources left behind


def test_without_a_compiler_the_virtual_machine_is_kept(monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "0")
    x = ca.SX.sym("x")
    assert codegen.compiled(ca.Function("f", [x], [x])) is None
    robot = _robot()
    X = robot.rollout(robot.start(0, 0, 0), np.zeros((2, 3, 2)), 1.0)
    np.testing.assert_allclose(X[:, -1, 0], 3.0)


def test_a_build_failure_is_survived(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    monkeypatch.setattr(codegen.shutil, "which", lambda name: "/bin/false" if name == "false" else None)
    x = ca.SX.sym("x")
    assert codegen.compiled(ca.Function("f", [x], [x])) is None
    assert _robot().lanes() is None
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.c"))




def _every_op_robot():
    """A step through every operation the lanes' printer knows (and a few constants C
    must read back exactly), kept finite on the controls and states below."""
    x, u, dt, p = ca.SX.sym("state", 5), ca.SX.sym("control", 2), ca.SX.sym("dt"), ca.SX.sym("params", 2)
    a, b = x[3], x[4]
    terms = [ca.exp(-a * a), ca.log(1 + a * a), ca.sin(a), ca.cos(b), ca.tan(0.3 * a), ca.asin(0.5 * ca.tanh(a)),
             ca.acos(0.5 * ca.tanh(b)), ca.atan(a), ca.sinh(0.1 * a), ca.cosh(0.1 * b), ca.tanh(a),
             ca.asinh(a), ca.acosh(1 + a * a), ca.atanh(0.5 * ca.tanh(b)), ca.erf(a), ca.log1p(a * a),
             ca.expm1(-a * a), ca.sqrt(1 + b * b), ca.fabs(a), ca.floor(a), ca.ceil(b), ca.sign(a),
             ca.sign(ca.floor(0.01 * a * a)), 1 / (2 + b * b),
             ca.fmod(a, 0.7), ca.atan2(a, b), ca.hypot(a, b), (1 + a * a) ** b, (1 + b * b) ** 1.5, ca.fmin(a, b),
             ca.fmax(a, b), ca.if_else(a > b, a, 2 * b), ca.if_else(ca.logic_and(a > 0, b > 0), 1.0, -1.0),
             ca.if_else(ca.logic_or(a < 0, ca.logic_not(b <= 0)), a, b), ca.copysign(a, b), (a == b) + (a != b),
             a - b, -a, a * a, 2 * a, 1e-300 * a, ca.fmin(a, np.inf), ca.fmax(b, -np.inf)]
    s = ca.sum1(ca.vertcat(*terms)) * p[1]
    nxt = ca.vertcat(x[0] + dt * p[0] * ca.cos(x[2]), x[1] + dt * p[0] * ca.sin(x[2]), x[2] + dt * u[0],
                     0.9 * a + dt * u[1] + 1e-3 * s, 0.9 * b - dt * u[1] + 1e-3 * ca.cos(s))
    return CasadiRobot(ca.Function("every_op", [x, u, dt, p], [nxt]), [-0.6, -1], [0.6, 1], params=[2.0, 0.5],
                       start_extra=[0.4, -0.7])


@needs_cc
@pytest.mark.parametrize("make", [_robot, _every_op_robot])
def test_the_lanes_agree_with_the_virtual_machine_to_rounding(tmp_path, monkeypatch, make):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    robot = make()
    assert robot.lanes() is not None  # every operation printed, the library built and loaded
    U = np.random.default_rng(1).uniform(-1, 1, (37, 9, 2))  # 37: not a multiple of the lanes
    x0 = robot.start(5, 6, 0.3)
    fast = robot.rollout(x0, U, 0.7)
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "0")
    plain = make().rollout(x0, U, 0.7)
    assert np.isfinite(plain).all() and not np.array_equal(plain[:, 1:, 3], np.repeat(plain[:, :1, 3], 9, 1))
    np.testing.assert_allclose(fast, plain, rtol=1e-13, atol=1e-13)


@needs_cc
def test_a_step_the_lanes_cannot_print_keeps_casadis_path(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    table = ca.interpolant("gain", "linear", [np.linspace(-2, 2, 5)], [0.0, 0.5, 1.0, 0.5, 0.0])
    x, u, dt = ca.SX.sym("state", 3), ca.SX.sym("control", 1), ca.SX.sym("dt")
    nxt = ca.vertcat(x[0] + dt * ca.cos(x[2]), x[1] + dt * ca.sin(x[2]), x[2] + dt * table(u[0]))
    robot = CasadiRobot(ca.Function("tabled", [x, u, dt], [nxt]), [-1], [1])
    assert robot.lanes() is None  # a call node: not an instruction the printer knows
    U = np.random.default_rng(2).uniform(-1, 1, (5, 4, 1))
    X = robot.rollout(robot.start(0, 0, 0), U, 0.5)
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "0")
    np.testing.assert_array_equal(X, CasadiRobot(robot.fn, [-1], [1]).rollout(robot.start(0, 0, 0), U, 0.5))


@needs_cc
def test_a_robot_with_its_lanes_pickles_and_rebuilds_them(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    robot = _robot()
    U = np.random.default_rng(3).uniform(-1, 1, (8, 5, 2))
    X = robot.rollout(robot.start(1, 2, 0.1), U, 0.5)
    copy = pickle.loads(pickle.dumps(robot))  # as a sweep sends it to a worker
    np.testing.assert_array_equal(copy.rollout(copy.start(1, 2, 0.1), U, 0.5), X)
    assert copy.lanes() is not None and len(list(tmp_path.glob("*-lanes-*.so"))) == 1  # from the cache


def test_the_lanes_reject_a_wrong_shape(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    lanes = _robot().lanes()
    if lanes is None:
        pytest.skip("no C compiler to build the lanes")
    with pytest.raises(ValueError, match="U \\(T, 2, K\\)"):
        lanes(np.zeros((4, 3)), np.zeros((5, 3, 3)), 0.1, np.zeros(0))
