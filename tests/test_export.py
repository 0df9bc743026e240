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
        for a, b in zip(f.call(args), g.call(args)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_generated_c_code_compiles_and_gives_the_same_numbers(tmp_path):
    assert main(["export", "--out", str(tmp_path), "--horizon", str(T), "--objects", str(N),
                 "--escorts", str(B)]) == 0
    lib = tmp_path / "libescortopt_models.so"
    subprocess.run(["gcc", "-O1", "-fPIC", "-shared", str(tmp_path / "escortopt_models.c"), "-o", str(lib), "-lm"],
                   check=True)
    rng = np.random.default_rng(1)
    for name in ("pa_reward", "se_reward", "mi_ucb_reward_hard", "rollout"):
        f = model_functions(T, N, B)[name]
        g = ca.external(name, str(lib))
        args = _random_args(f, rng)
        for a, b in zip(f.call(args), g.call(args)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)


def test_export_rejects_bad_sizes(capsys):
    assert main(["export", "--horizon", "0"]) == 2
    assert "--horizon must be an integer >= 1" in capsys.readouterr().err
