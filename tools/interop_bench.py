"""One closed-loop step of the PA's MPC built for do-mpc and rockit (escortopt.interop) beside
the project's IPOPT and iLQR PA on the same problem, timed in interleaved rounds.

    .venv/bin/python tools/interop_bench.py [--rounds 30] [--seed 0] [--models unicycle,bicycle]

The problem: the default blind PA (config defaults, T = 20, 20 objects, the prior belief) one
step into its episode: the state after the project's IPOPT plan's first control, every solver
warm-started from that plan shifted by one step (the closed loop's start).  Each solver is built
and solved once before the timing.  Printed: each solver's median time of a step and, for each
pair, the median over rounds of the per-round ratio.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from itertools import combinations

import numpy as np

from escortopt import Config, PlanningContext, Team, environment
from escortopt.interop import do_mpc_pa, rockit_pa
from escortopt.solvers import make_solver
from escortopt.solvers.symbolic_reward import vec


def problem(model: str, seed: int):
    """The config, the team, the belief, the first plan (T, nu) and the state one step on."""
    cfg = Config(method="blind", escorts=0, seed=seed)
    cfg = cfg.replace(robots=replace(cfg.robots, pa=replace(cfg.robots.pa, model=model)))
    _, belief = environment(cfg)
    team = Team.from_config(cfg)
    ipopt = make_solver("ipopt", cfg, np.random.default_rng(0))
    ipopt.start(PlanningContext(cfg, team, team.starts, belief, (True,)), 0, None)
    ipopt.improve({})
    plan0 = ipopt.finish().controls
    state1 = team.models[0].step(team.starts[0], plan0[0], cfg.dynamics.dt)
    return cfg, team, belief, plan0, state1


def steppers(cfg, team, belief, plan0, state1):
    """name -> a function doing one closed-loop step (from state1, warm-started from plan0
    shifted) and returning (plan (T, nu), the project's reward of it)."""
    ctx = PlanningContext(cfg, team, (state1,), belief, (True,))
    shifted = np.concatenate([plan0[1:], np.zeros((1, plan0.shape[1]))])
    out = {}
    for name in ("ipopt", "ilqr"):
        solver = make_solver(name, cfg, np.random.default_rng(0))

        def step(solver=solver):
            solver.start(ctx, 0, plan0)
            solver.improve({})
            plan = solver.finish()
            return plan.controls, plan.reward
        out[name] = step
    reference = make_solver("ipopt", cfg, np.random.default_rng(0))
    reference.start(ctx, 0, plan0)
    reference.improve({})
    reference.finish()

    def reward(U):
        return reference.problem.value(vec(U), reference.p)
    for name, build in (("do-mpc", do_mpc_pa), ("rockit", rockit_pa)):
        controller = build(cfg, belief.mean, belief.variance)

        def step(controller=controller):
            U = controller.solve(state1, shifted)
            return U, reward(U)
        out[name] = step
    return out


def bench(model: str, seed: int, rounds: int) -> None:
    steps = steppers(*problem(model, seed))
    names = list(steps)
    rewards = {n: steps[n]()[1] for n in names}  # built and solved once before the timing
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for n in names[r % len(names):] + names[: r % len(names)]:  # interleaved, the order rotated
            t0 = time.perf_counter()
            steps[n]()
            times[n].append(time.perf_counter() - t0)
    print(f"{model} PA, seed {seed}, {rounds} rounds: one closed-loop step")
    print(f"  {'solver':<8} {'median ms':>10} {'reward':>14}")
    for n in names:
        print(f"  {n:<8} {1e3 * np.median(times[n]):>10.2f} {rewards[n]:>14.6f}")
    print("  per-pair ratio (median over rounds of a / b):")
    for a, b in combinations(names, 2):
        print(f"    {a} / {b}: {np.median(np.array(times[a]) / np.array(times[b])):.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", default="unicycle,bicycle")
    args = parser.parse_args()
    for model in args.models.split(","):
        bench(model, args.seed, args.rounds)


if __name__ == "__main__":
    main()
