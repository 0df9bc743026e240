"""Exported models round-trip: a deserialised function, and the generated C code compiled
and loaded back, give the same numbers as the original."""

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from escortopt.export import model_functions
from studies.cli import main

T, N, B = 5, 3, 2


def _random_args(f, rng):
    return [rng.uniform(0.5, 3.0, f.size_in(i)) for i in range(f.n_in())]


def test_export_command_writes_every_function(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B)]) == 0
    names = set(model_functions(T, N, B))
    assert {p.stem for p in tmp_path.glob("*.casadi")} == names
    assert (tmp_path / "escortopt_models.c").exists() and (tmp_path / "escortopt_models.h").exists()
    rng = np.random.default_rng(0)
    for name, f in model_functions(T, N, B).items():
        g = ca.Function.load(str(tmp_path / f"{name}.casadi"))
        assert g.name_in() == f.name_in() and g.name_out() == f.name_out()
        args = _random_args(f, rng)
        for a, b in zip(f.call(args), g.call(args), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_generated_c_code_compiles_and_gives_the_same_numbers(tmp_path):
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B)]) == 0
    lib = tmp_path / "libescortopt_models.so"
    subprocess.run(["gcc", "-O1", "-fPIC", "-shared", str(tmp_path / "escortopt_models.c"), "-o", str(lib), "-lm"],
                   check=True)
    rng = np.random.default_rng(1)
    for name in ("pa_reward", "se_reward", "mi_ucb_reward_hard", "rollout", "bicycle_step", "bicycle_pa_reward"):
        f = model_functions(T, N, B)[name]
        g = ca.external(name, str(lib))
        args = _random_args(f, rng)
        for a, b in zip(f.call(args), g.call(args), strict=True):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)


def test_exported_bicycle_functions_are_the_model_the_simulator_steps():
    """bicycle_step / bicycle_rollout / bicycle_pa_reward against escortopt.robots.Bicycle
    (where the speed stays inside its bounds: the exported step is the unclipped form)."""
    from escortopt.robots import Bicycle
    from escortopt.satisfaction import log_avoid_closed, log_reach

    fns = model_functions(T, N, B)
    assert fns["bicycle_step"].name_in() == ["state", "control", "dt", "l_f", "l_r"]
    assert fns["bicycle_pa_reward"].name_in() == ["x0", "U", "mean", "variance", "goal", "dt", "l_f", "l_r", "P_O",
                                                   "r_O", "r_D"]
    model = Bicycle(0.7, 0.9, 0.46, -3.0, 2.0, 10.0, 2.0)
    rng = np.random.default_rng(2)
    x0 = np.array([10.0, 50.0, 0.3, 2.0])
    U = np.stack([rng.uniform(-0.3, 0.3, T), rng.uniform(-0.4, 0.4, T)], axis=1)
    X = model.rollout(x0, U[None], 1.0)[0]
    assert np.all((X[:, 3] > 0) & (X[:, 3] < 10.0))
    np.testing.assert_allclose(np.asarray(fns["bicycle_rollout"](x0, U, 1.0, 0.7, 0.9)).T, X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fns["bicycle_step"](x0, U[0], 1.0, 0.7, 0.9)).ravel(), X[1], atol=1e-12)
    mean, var, goal = rng.uniform(10, 20, (N, 2)), rng.uniform(1, 5, N), np.array([90.0, 50.0])
    P = X[None, 1:, :2]
    expected = log_avoid_closed(P, mean, var, 0.95, 3.0)[0] + log_reach(P, goal, 25.0)[0]
    got = float(fns["bicycle_pa_reward"](x0, U, mean.T, var, goal, 1.0, 0.7, 0.9, 0.95, 3.0, 25.0))
    assert got == pytest.approx(expected, rel=1e-12)


def test_export_rejects_bad_sizes(capsys):
    assert main(["export", "--horizon", "0"]) == 2
    assert "--horizon must be an integer >= 1" in capsys.readouterr().err


def test_describe_lists_every_exported_function_with_its_shapes(capsys):
    assert main(["export", "--describe"]) == 0
    out = capsys.readouterr().out
    for name in model_functions(T, N, B):
        assert f"`{name}" in out
    assert "`U` (T, 2)" in out and "`mean` (2, N)" in out and "`U_E` (T, B)" in out and "`X` (4, T+1)" in out
