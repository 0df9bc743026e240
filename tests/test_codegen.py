"""CasADi functions compiled with the system's C compiler: bit for bit CasADi's own results."""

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
    robot = _robot()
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
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.c"))


