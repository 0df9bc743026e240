"""A receding-horizon controller written with plain CasADi ``Opti``, using escortopt's
symbolic models: the PA plans with IPOPT on a belief over the objects, and the loop is
closed with escortopt's exact unicycle dynamics and collision check.

    python examples/opti_controller.py [--seed S] [--known] [--steps N]

``--known`` gives the controller the true objects (tiny variance) instead of the prior.
The Opti problem is built ONCE, with the belief, the state and the goal as parameters;
each step only sets them and warm-starts from the previous plan shifted by one step.
"""

from __future__ import annotations

import argparse

import casadi as ca
import numpy as np

from escortopt import Config, dynamics, environment, symbolic


def build_controller(cfg: Config, n_objects: int):
    """An Opti MPC maximising the PA reward (closed-form avoid + reach) over T turn rates."""
    T, dyn, task, pa = cfg.planner.horizon, cfg.dynamics, cfg.task, cfg.robots.pa
    reward = symbolic.pa_reward(T, n_objects)
    opti = ca.Opti()
    U = opti.variable(T)
    x0, mean, var, goal = opti.parameter(3), opti.parameter(2, n_objects), opti.parameter(n_objects), opti.parameter(2)
    r = reward(x0=x0, U=U, mean=mean, variance=var, goal=goal, speed=pa.speed, dt=dyn.dt, u_max=pa.u_max,
               P_O=task.p_obstacle, r_O=task.object_radius, r_D=task.reach_scale)["reward"]
    opti.minimize(-r)  # rewards are maximised; Opti minimises
    opti.subject_to(opti.bounded(-pa.u_max, U, pa.u_max))
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "max_iter": 200})
    return opti, U, (x0, mean, var, goal)


def run(seed: int = 0, known: bool = False, steps: int = 60) -> dict:
    cfg = Config(method="blind", escorts=0, seed=seed)
    objects, belief = environment(cfg)
    mean, var = (objects, np.full(len(objects), 1e-6)) if known else (belief.mean, belief.variance)
    opti, U, (p_x0, p_mean, p_var, p_goal) = build_controller(cfg, len(objects))
    opti.set_value(p_mean, mean.T)
    opti.set_value(p_var, var)
    opti.set_value(p_goal, cfg.scenario.goal)
    dyn, task, pa = cfg.dynamics, cfg.task, cfg.robots.pa
    state = np.array([*cfg.scenario.start, cfg.scenario.start_heading])
    plan = np.zeros(cfg.planner.horizon)
    outcome, path, clearance = "timeout", [state.copy()], np.inf
    for _ in range(steps):
        opti.set_value(p_x0, state)
        opti.set_initial(U, np.append(plan[1:], 0.0))
        try:
            plan = np.asarray(opti.solve().value(U)).reshape(-1)
        except RuntimeError:  # not converged: keep the previous plan shifted
            plan = np.asarray(opti.debug.value(U)).reshape(-1)
        u = float(np.clip(plan[0], -pa.u_max, pa.u_max))
        d = dynamics.min_distance_along_step(state, u, pa.speed, dyn.dt, pa.u_max, objects)
        d_goal = dynamics.min_distance_along_step(state, u, pa.speed, dyn.dt, pa.u_max,
                                                  np.array([cfg.scenario.goal]))[0]
        clearance = min(clearance, float(d.min()))
        state = dynamics.step(state, u, pa.speed, dyn.dt, pa.u_max)
        path.append(state.copy())
        if d.min() < task.collision_radius:
            outcome = "collided"
            break
        if d_goal < task.goal_radius:
            outcome = "reached"
            break
    return {"outcome": outcome, "steps": len(path) - 1, "min_clearance": clearance, "path": np.array(path)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--known", action="store_true", help="plan on the true objects instead of the prior")
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args()
    res = run(args.seed, args.known, args.steps)
    print(f"{res['outcome']} after {res['steps']} steps, min clearance {res['min_clearance']:.2f} m")


if __name__ == "__main__":
    main()
