"""CasADi functions compiled with the system's C compiler: bit for bit CasADi's own results
(:func:`codegen.compiled`), or to rounding over the samples' vector lanes (:func:`codegen.lanes`)."""

import hashlib
import os
import pickle
import re
import shutil
import stat
import subprocess
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from escortopt import codegen
from escortopt.params import ConfigError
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


# ------------------------------------------------------------------- the cache's trust


def _doubler(name="double_it"):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [2 * x])


def _impostor(path, name="double_it"):
    """A valid library under ``path`` exporting CasADi function ``name``, which triples."""
    x = ca.SX.sym("x", 2)
    cg = ca.CodeGenerator("impostor.c", {"with_header": False})
    cg.add(ca.Function(name, [x], [3 * x]))
    cg.generate(str(path.parent) + "/")
    subprocess.run([codegen.compiler(), "-O2", "-fPIC", "-shared", str(path.parent / "impostor.c"), "-o", str(path),
                    "-lm"], check=True, capture_output=True)
    (path.parent / "impostor.c").unlink()


def _doubles(fn):
    return fn is not None and np.array_equal(np.asarray(fn([1.5, -2.0])).ravel(), [3.0, -4.0])


def _sidecar_for(lib):
    """The sidecar that vouches for ``lib``'s present bytes (``sha256sum`` format)."""
    Path(str(lib) + ".sha256").write_text(f"{hashlib.sha256(lib.read_bytes()).hexdigest()}  {lib.name}\n")


@needs_cc
def test_a_library_swapped_under_the_expected_name_is_rebuilt_not_loaded(tmp_path, monkeypatch):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    assert _doubles(codegen.compiled(_doubler()))
    (lib,) = tmp_path.glob("*.so")
    _impostor(lib)
    impostor = lib.read_bytes()
    assert _doubles(codegen.compiled(_doubler()))  # not the impostor's triples
    assert lib.read_bytes() != impostor  # rebuilt in place
    assert _doubles(codegen.compiled(_doubler()))


@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "garbage", "no sidecar"])
def test_a_damaged_library_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    assert _robot().lanes() is not None
    (lib,) = tmp_path.glob("*-lanes-*.so")
    good = lib.read_bytes()
    if damage == "no sidecar":
        Path(str(lib) + ".sha256").unlink()
    else:  # as another process leaves it: a new file under the name
        lib.unlink()
        lib.write_bytes(good[:len(good) // 3] if damage == "truncated" else b"\x7fELF" + bytes(range(256)) * 40)
    robot = _robot()
    assert robot.lanes() is not None  # rebuilt, not the slower path
    assert len(lib.read_bytes()) == len(good) and Path(str(lib) + ".sha256").exists()
    U = np.random.default_rng(4).uniform(-1, 1, (6, 5, 2))
    fast = robot.rollout(robot.start(1, 2, 0.1), U, 0.5)
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "0")
    np.testing.assert_allclose(fast, _robot().rollout(robot.start(1, 2, 0.1), U, 0.5), rtol=1e-13, atol=1e-13)


def _foreign_files(monkeypatch, kind):
    """Make os.fstat report files of ``kind`` (S_ISREG or S_ISDIR) as another user's."""
    real = os.fstat

    def fstat(fd):
        st = real(fd)
        if not kind(st.st_mode):
            return st
        fields = list(st[:10])
        fields[4] = os.getuid() + 1
        return os.stat_result(fields)

    monkeypatch.setattr(codegen.os, "fstat", fstat)


@needs_cc
@pytest.mark.parametrize("fault", ["none", "library writable by others", "sidecar writable by group",
                                   "owned by another user"])
def test_a_library_is_trusted_only_if_yours_and_writable_by_you_alone(tmp_path, monkeypatch, fault):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    name = f"trust_{fault.split()[0]}_{fault.split()[-1]}"  # a library of its own (never loaded before)
    assert _doubles(codegen.compiled(_doubler(name)))
    (lib,) = tmp_path.glob(f"{name}-*.so")
    _impostor(lib, name)
    _sidecar_for(lib)  # the impostor vouched for, as only the cache's owner can
    if fault == "none":  # the trust the cache gives its owner's own files
        fn = codegen.compiled(_doubler(name))
        assert fn is not None and np.array_equal(np.asarray(fn([1.0, 2.0])).ravel(), [3.0, 6.0])
        return
    if fault == "library writable by others":
        lib.chmod(0o666)
    elif fault == "sidecar writable by group":
        Path(str(lib) + ".sha256").chmod(0o660)
    else:
        _foreign_files(monkeypatch, stat.S_ISREG)
    assert _doubles(codegen.compiled(_doubler(name)))
    monkeypatch.undo()  # the real fstat again
    assert stat.S_IMODE(lib.stat().st_mode) & 0o022 == 0


@needs_cc
@pytest.mark.parametrize("fault", ["world-writable", "another user's"])
def test_a_cache_directory_others_could_write_to_is_not_used(tmp_path, monkeypatch, fault):
    own = tmp_path / "own"
    monkeypatch.setenv("ESCORTOPT_CACHE", str(own))
    name = f"shared_{fault[:5]}"
    assert _doubles(codegen.compiled(_doubler(name)))
    shared = tmp_path / "shared"
    shared.mkdir()
    for path in own.iterdir():  # what an attacker could plant there: the impostor under the expected names
        shutil.copy(path, shared / path.name)
    (lib,) = shared.glob("*.so")
    _impostor(lib, name)
    _sidecar_for(lib)
    monkeypatch.setenv("ESCORTOPT_CACHE", str(shared))
    if fault == "world-writable":
        shared.chmod(0o777)
    else:
        _foreign_files(monkeypatch, stat.S_ISDIR)
    before = sorted((p.name, p.read_bytes()) for p in shared.iterdir())
    with pytest.warns(RuntimeWarning, match=f"codegen cache {re.escape(str(shared))} .*ESCORTOPT_CACHE"):
        assert _doubles(codegen.compiled(_doubler(name)))  # built privately: the same code, not the impostor
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once
        assert _doubles(codegen.compiled(_doubler(name)))
    assert sorted((p.name, p.read_bytes()) for p in shared.iterdir()) == before  # nothing written there
    if fault == "world-writable":
        assert stat.S_IMODE(shared.stat().st_mode) == 0o777  # the user's directory, left as it is


@needs_cc
def test_the_cache_directory_is_created_private_whatever_the_umask(tmp_path, monkeypatch):
    cache = tmp_path / "made" / "cache"
    monkeypatch.setenv("ESCORTOPT_CACHE", str(cache))
    old = os.umask(0)
    try:
        assert _doubles(codegen.compiled(_doubler()))
    finally:
        os.umask(old)
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700
    assert all(stat.S_IMODE(p.stat().st_mode) & 0o077 == 0 for p in cache.iterdir())


@pytest.mark.parametrize("value", ["0", "off", "OFF", "false", "no", " No "])
def test_the_switch_turns_codegen_off(tmp_path, monkeypatch, value):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    monkeypatch.setenv("ESCORTOPT_CODEGEN", value)
    assert codegen.compiler() is None and codegen.compiled(_doubler()) is None and _robot().lanes() is None
    assert not list(tmp_path.iterdir())


@needs_cc
@pytest.mark.parametrize("value", [None, "", "1", "on", "true", "yes", "YES", "exact"])
def test_the_switch_turns_codegen_on(tmp_path, monkeypatch, value):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    if value is None:
        monkeypatch.delenv("ESCORTOPT_CODEGEN", raising=False)
    else:
        monkeypatch.setenv("ESCORTOPT_CODEGEN", value)
    assert _doubles(codegen.compiled(_doubler()))
    assert (_robot().lanes() is None) == (value == "exact")


def test_a_bad_switch_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ESCORTOPT_CACHE", str(tmp_path))
    monkeypatch.setenv("ESCORTOPT_CODEGEN", "bogus")
    for compile_it in (lambda: codegen.compiled(_doubler()), lambda: _robot().lanes(), codegen.compiler):
        with pytest.raises(ConfigError, match="ESCORTOPT_CODEGEN") as exc:
            compile_it()
        message = str(exc.value)
        assert "\n" not in message and "'bogus'" in message
        assert all(word in message for word in ("0", "off", "exact", "1", "on"))
    from escortopt.studies.cli import main

    assert main(["config"]) == 2  # before any work
    err = capsys.readouterr().err
    assert err.startswith("error: ESCORTOPT_CODEGEN") and err.count("\n") == 1
