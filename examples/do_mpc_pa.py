"""The PA's MPC in do-mpc, built by escortopt.interop from a config, in a closed loop on
escortopt's exact model and collision check (needs the extra: pip install escortopt[interop]).

    python examples/do_mpc_pa.py [--model unicycle|bicycle] [--seed S] [--prior]

The PA plans on the objects known to a variance of 1 m^2 (``--prior``: on the prior belief,
as a blind PA does).  Each step: solve from the true state (warm-started from the last plan
shifted), apply the first control, advance the true state with the model's exact step.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from escortopt import Belief, Config, Team, environment
from escortopt.interop import do_mpc_pa


def run(model: str = "unicycle", seed: int = 2, prior: bool = False) -> tuple[str, int]:
    cfg = Config(method="blind", escorts=0, seed=seed)
    cfg = cfg.replace(robots=replace(cfg.robots, pa=replace(cfg.robots.pa, model=model)))
    objects, belief = environment(cfg)
    if not prior:
        belief = Belief(objects, np.ones(len(objects)))  # info 1: variance 1 m^2
    mpc = do_mpc_pa(cfg, belief.mean, belief.variance)  # .model, .mpc: the do-mpc objects
    team = Team.from_config(cfg)
    robot, state, goal = team.models[0], team.starts[0].copy(), team.goals[0]
    dt, task = cfg.dynamics.dt, cfg.task
    for step in range(1, int(task.time_limit / dt) + 1):
        u = robot.clip(mpc.solve(state)[0])
        if robot.clearance(state, u, dt, objects).min() < task.collision_radius:
            return "collided", step
        if robot.clearance(state, u, dt, goal[None])[0] < task.goal_radius:
            return "reached", step
        state = robot.step(state, u, dt)
    return "timeout", step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="unicycle", choices=("unicycle", "bicycle"))
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--prior", action="store_true", help="plan on the prior belief instead of the known objects")
    args = parser.parse_args()
    outcome, steps = run(args.model, args.seed, args.prior)
    print(f"{outcome} after {steps} steps")


if __name__ == "__main__":
    main()
