"""The example controller (plain CasADi Opti on escortopt.symbolic) works as documented."""

import importlib.util
from pathlib import Path

import numpy as np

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
