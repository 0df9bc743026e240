"""The example controller (plain CasADi Opti on escortopt.symbolic) works as documented."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "opti_controller.py"


def _load():
    spec = importlib.util.spec_from_file_location("opti_controller", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_opti_controller_reaches_the_goal_when_it_knows_the_objects():
    res = _load().run(seed=0, known=True, steps=60)
    assert res["outcome"] == "reached"
    assert res["min_clearance"] > 2.0
    assert np.linalg.norm(res["path"][-1, :2] - (90, 50)) < 7.5  # within the goal radius plus one step


def test_opti_controller_planning_on_the_prior_is_the_blind_baseline():
    res = _load().run(seed=0, known=False, steps=60)
    assert res["outcome"] in ("collided", "reached", "timeout")
    assert res["path"].shape[1] == 3


BICYCLE_EXAMPLE = EXAMPLE.parent / "bicycle_mpc.py"


def _load_bicycle():
    spec = importlib.util.spec_from_file_location("bicycle_mpc", BICYCLE_EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_bicycle_mpc_on_the_exported_files_reaches_the_goal_when_it_knows_the_objects(tmp_path):
    from escortopt.export import export_models

    export_models(tmp_path, c_code=False)
    res = _load_bicycle().run(tmp_path, seed=0, known=True, steps=50)
    assert res["outcome"] == "reached"
    assert res["steps"] < 50
    assert res["min_clearance"] > 2.0  # the collision radius
    assert np.linalg.norm(res["path"][-1, :2] - (90, 50)) < 7.5  # within the goal radius plus one step
    assert res["path"].shape == (res["steps"] + 1, 4)
    assert np.all(res["speeds"] >= 0.0) and np.all(res["speeds"] <= 2.0 + 1e-9)


def test_bicycle_mpc_imports_nothing_of_escortopt_solvers_or_studies():
    import ast

    tree = ast.parse(BICYCLE_EXAMPLE.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "no relative imports"
            names.add(node.module.split(".")[0])
    assert names, "the parse found the imports"
    assert not names & {"escortopt", "solvers", "studies"}, names


def _load_example(name):
    path = EXAMPLE.parent / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow  # a closed loop of an external MPC per case: make test-slow (and CI) runs it
@pytest.mark.parametrize("example", ["do_mpc_pa", "rockit_pa"])
@pytest.mark.parametrize("model", ["unicycle", "bicycle"])
def test_the_other_controllers_examples_reach_the_goal_with_their_defaults(example, model):
    """examples/do_mpc_pa.py and examples/rockit_pa.py as docs/interop.md runs them."""
    outcome, steps = _load_example(example).run(model=model)
    assert outcome == "reached" and steps < 100
