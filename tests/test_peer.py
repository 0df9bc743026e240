"""The crocoddyl peer of iLQR (solvers/crocoddyl_peer.py, escortopt peer).

crocoddyl is an optional extra, not in the project's lock: the tests that run it are
skipped where it is not installed (run them in the peer's venv, docs/solvers.md); the
one-line error without it and the problems it refuses are tested everywhere.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
import pytest

from escortopt.solvers.crocoddyl_peer import PeerError, check_key, import_crocoddyl
from escortopt.solvers.symbolic_reward import reward_key, vec
from escortopt.studies.cli import main

from .test_bicycle_solvers import _smooth_bicycle_problem
from .test_gradient_solvers import escort_context, pa_context, plan_alone


def test_without_crocoddyl_the_peer_is_one_line_exit_2(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "crocoddyl", None)  # as if it were not installed
    assert main(["peer", "--problems", "1", "--repeats", "1", "--json", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "crocoddyl is not installed" in err[0] and "'peer'" in err[0], err
    assert not (tmp_path / "p.json").exists()


def test_the_peer_refuses_problems_it_cannot_pose():
    ctx = escort_context("se")
    with pytest.raises(PeerError, match="PA problems only"):
        check_key(reward_key(ctx, 1))
    _, bike = _smooth_bicycle_problem()
    with pytest.raises(PeerError, match="state bounds"):
        check_key(reward_key(bike, 0))
    ctx, _ = pa_context(((25.0, 55.0),), heading=math.pi / 2)
    exact = ctx.config.replace(planner=replace(ctx.config.planner, estimator="exact"))
    with pytest.raises(PeerError, match="stage-wise"):
        check_key(reward_key(replace(ctx, config=exact), 0))
    check_key(reward_key(ctx, 0))  # the closed-form PA: fine


# ------------------------------------------------------------- with crocoddyl installed


def _peer_problem():
    pytest.importorskip("crocoddyl")
    from escortopt.solvers.crocoddyl_peer import CrocoddylPA

    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi / 2)
    ipopt, plan = plan_alone("ipopt", ctx)
    return ctx, ipopt, plan, CrocoddylPA(reward_key(ctx, 0))


def test_the_nodes_sum_to_the_reward_and_their_derivatives_are_the_finite_differences():
    ctx, ipopt, plan, peer = _peer_problem()
    croc = import_crocoddyl()
    U = plan.controls + 0.05 * np.sin(np.arange(len(plan.controls)))[:, None]
    total = peer.check_stagewise(ctx.states[0], ipopt.p, U, ipopt.problem.value(vec(U), ipopt.p))
    assert total == pytest.approx(-ipopt.problem.value(vec(U), ipopt.p), rel=1e-12)
    node = peer.nodes[3]
    data = node.createData()
    x, u, h = np.array([12.0, 49.0, 0.7]), np.array([0.2]), 1e-6

    def calc(x, u):
        d = node.createData()
        node.calc(d, x, u)
        return d.cost, np.array(d.xnext)
    node.calc(data, x, u)
    node.calcDiff(data, x, u)
    E = np.eye(3) * h
    Lx = [(calc(x + E[i], u)[0] - calc(x - E[i], u)[0]) / (2 * h) for i in range(3)]
    Fx = np.array([(calc(x + E[i], u)[1] - calc(x - E[i], u)[1]) / (2 * h) for i in range(3)]).T
    Fu = (calc(x, u + h)[1] - calc(x, u - h)[1]) / (2 * h)
    np.testing.assert_allclose(data.Lx, Lx, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(data.Fx, Fx, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.ravel(data.Fu), Fu, rtol=1e-6, atol=1e-8)
    assert isinstance(data, croc.ActionDataAbstract)


def test_crocoddyl_from_the_ipopt_optimum_stays_there_within_the_box():
    ctx, ipopt, plan, peer = _peer_problem()
    r = peer.solve(ctx.states[0], ipopt.p, plan.controls)
    assert np.abs(r.U).max() <= ctx.config.robots.pa.u_max + 1e-12
    reward = ipopt.problem.value(vec(r.U), ipopt.p)
    assert reward == pytest.approx(plan.reward, rel=1e-8) and r.cost == pytest.approx(-reward, rel=1e-12)


def test_escortopt_peer_runs_and_scores_every_solver(tmp_path, capsys):
    pytest.importorskip("crocoddyl")
    import json

    path = tmp_path / "peer.json"
    assert main(["peer", "--problems", "1", "--repeats", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert {(r["start"], r["solver"]) for r in result["rows"]} == {
        (s, n) for s in ("warm", "cold") for n in ("ilqr", "ilqr-gn", "crocoddyl", "ipopt")}
    for start in ("warm", "cold"):
        regrets = [r["regret"] for r in result["rows"] if r["start"] == start]
        assert min(regrets) == 0 and all(g >= 0 for g in regrets)
    assert "x crocoddyl" in capsys.readouterr().out
