"""A receding-horizon MPC for a car-like robot (kinematic bicycle) built only from the files
that ``escortopt export`` writes: no escortopt import, just numpy and CasADi.

    escortopt export --out DIR --no-c
    python examples/bicycle_mpc.py --models DIR [--seed S] [--steps N] [--known]

It loads three serialised CasADi functions from DIR,

* ``bicycle_step``:      state (4) = (x, y, psi, v), control (2) = (a, delta), dt, l_f, l_r -> next_state (4)
* ``bicycle_rollout``:   x0 (4), U (T, 2), dt, l_f, l_r -> X (4, T+1)
* ``bicycle_pa_reward``: x0, U, mean (2, N), variance (N), goal (2), dt, l_f, l_r, P_O, r_O, r_D -> reward

draws its own world with numpy (N objects uniform in [20, 80]^2 and a noisy prior over
them), builds ONE ``Opti`` problem over the T x 2 controls with the state, the belief and
the goal as parameters, maximises the reward with IPOPT under the control bounds and the
speed bounds at the rollout's nodes, and closes the loop with ``bicycle_step``.  Each
step only sets the parameters and warm-starts from the previous plan shifted by one step
(plus three fixed turn-right / straight / turn-left starts, keeping the best plan: see
:func:`solve`), applies the plan's first control and checks collision and goal reach on
sub-steps of the step.
``--known`` plans on the true objects (tiny variance) instead of the prior.

The exported step is the unclipped closed form (the speed is affine in the accelerations),
so the loop keeps the applied acceleration within what leaves the speed in [0, v_max]
over the step (then the closed form is the exact motion) and clips the speed after it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import casadi as ca
import numpy as np

# escortopt's defaults (escortopt.params: Scenario, Dynamics, Robot(model='bicycle'), Task)
OBJECT_REGION = (20.0, 80.0)  # objects uniform in this square, m
PRIOR_VARIANCE = 25.0  # prior variance of each object's position per axis, m^2
START = (10.0, 50.0)  # m; heading 0 (towards the goal)
START_HEADING = 0.0  # rad
V_START = 2.0  # m/s
GOAL = (90.0, 50.0)  # m
DT = 1.0  # control period, s
L_F, L_R = 0.8, 0.8  # centre of gravity to front / rear axle, m
DELTA_MAX = 0.46  # steering-angle bound, rad
A_MIN, A_MAX = -3.0, 2.0  # acceleration bounds, m/s^2
V_MAX = 2.0  # top speed, m/s
P_O = 0.95  # probability that an object is an obstacle
R_O = 3.0  # object radius in the avoid model, m
R_D = 25.0  # reach scale, m
COLLISION_RADIUS = 2.0  # m
GOAL_RADIUS = 5.0  # m
SUBSTEPS = 20  # sub-steps per step of the collision and goal checks

FILES = ("bicycle_step", "bicycle_rollout", "bicycle_pa_reward")


def load_models(models_dir) -> dict[str, ca.Function]:
    """The three exported functions, by name."""
    models_dir = Path(models_dir)
    fns = {}
    for name in FILES:
        path = models_dir / f"{name}.casadi"
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: write it with `escortopt export --out {models_dir} --no-c`")
        fns[name] = ca.Function.load(str(path))
    return fns


def draw_world(rng: np.random.Generator, n_objects: int):
    """True objects (N, 2) and the prior mean (N, 2) = truth + N(0, PRIOR_VARIANCE) noise."""
    objects = rng.uniform(*OBJECT_REGION, size=(n_objects, 2))
    mean = objects + rng.normal(0.0, np.sqrt(PRIOR_VARIANCE), size=objects.shape)
    return objects, mean


def build_controller(rollout: ca.Function, reward: ca.Function):
    """One Opti problem: maximise the PA reward over U (T, 2) = (a, delta) within the
    control bounds, with the speed at the rollout's nodes X[3, 1:] in [0, V_MAX]."""
    T, N = reward.size_in("U")[0], reward.size_in("mean")[1]
    opti = ca.Opti()
    U = opti.variable(T, 2)
    x0, mean, var, goal = opti.parameter(4), opti.parameter(2, N), opti.parameter(N), opti.parameter(2)
    r = reward(x0=x0, U=U, mean=mean, variance=var, goal=goal, dt=DT, l_f=L_F, l_r=L_R,
               P_O=P_O, r_O=R_O, r_D=R_D)["reward"]
    X = rollout(x0=x0, U=U, dt=DT, l_f=L_F, l_r=L_R)["X"]
    opti.minimize(-r)  # the reward is maximised; Opti minimises
    opti.subject_to(opti.bounded(A_MIN, U[:, 0], A_MAX))
    opti.subject_to(opti.bounded(-DELTA_MAX, U[:, 1], DELTA_MAX))
    opti.subject_to(opti.bounded(0.0, X[3, 1:], V_MAX))
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "max_iter": 200})
    return opti, U, (x0, mean, var, goal)


def turn_guesses(T: int, v: float, turn_steps: int = 2) -> list[np.ndarray]:
    """Extra initial plans: back to top speed, then turn right, go straight or turn left
    (full steering for ``turn_steps`` steps, then straight on)."""
    guesses = []
    for delta in (-DELTA_MAX, 0.0, DELTA_MAX):
        g = np.zeros((T, 2))
        g[0, 0] = min(A_MAX, (V_MAX - v) / DT)
        g[:turn_steps, 1] = delta
        guesses.append(g)
    return guesses


def solve(opti: ca.Opti, U, initial_plans: list[np.ndarray]) -> np.ndarray:
    """The best plan IPOPT finds from each initial plan (the first is the warm start).

    Multi-start because IPOPT is local: with the speed a decision, a stop (v = 0, where
    the steering has no effect and no gradient) in front of an object is a stationary
    point that the warm start alone never leaves."""
    best, best_f, fallback = None, np.inf, None
    for i, guess in enumerate(initial_plans):
        opti.set_initial(U, guess)
        try:
            sol = opti.solve()
        except RuntimeError:  # not converged from this start
            if i == 0:  # used if no start converges: IPOPT's last iterate from the warm start
                fallback = np.asarray(opti.debug.value(U)).reshape(guess.shape)
            continue
        f = float(sol.value(opti.f))
        if f < best_f:
            best, best_f = np.asarray(sol.value(U)).reshape(guess.shape), f
    return best if best is not None else fallback


def substep_positions(step: ca.Function, state: np.ndarray, u: np.ndarray, n: int = SUBSTEPS) -> np.ndarray:
    """Positions (n, 2) along one step of length DT under the held control u, by n
    sub-steps of DT / n through the exported step (exact: the path is one arc)."""
    pts, s = [], state
    for _ in range(n):
        s = np.asarray(step(s, u, DT / n, L_F, L_R)).reshape(-1)
        pts.append(s[:2])
    return np.array(pts)


def run(models_dir, seed: int = 0, known: bool = False, steps: int = 60) -> dict:
    """One closed-loop episode; returns outcome ('reached', 'collided' or 'timeout'), steps,
    min_clearance (m, to the true objects' centres), path (steps+1, 4) states and speeds."""
    fns = load_models(models_dir)
    step, rollout, reward = fns["bicycle_step"], fns["bicycle_rollout"], fns["bicycle_pa_reward"]
    T, N = reward.size_in("U")[0], reward.size_in("mean")[1]  # the sizes the files were exported with
    objects, prior_mean = draw_world(np.random.default_rng(seed), N)
    if known:
        mean, var = objects, np.full(N, 1e-6)
    else:
        mean, var = prior_mean, np.full(N, PRIOR_VARIANCE)

    opti, U, (p_x0, p_mean, p_var, p_goal) = build_controller(rollout, reward)
    opti.set_value(p_mean, mean.T)
    opti.set_value(p_var, var)
    opti.set_value(p_goal, np.array(GOAL))

    state = np.array([*START, START_HEADING, V_START])
    plan = np.zeros((T, 2))  # a = 0, delta = 0: straight on at the start speed
    outcome, path, clearance = "timeout", [state.copy()], np.inf
    for _ in range(steps):
        opti.set_value(p_x0, state)
        plan = solve(opti, U, [np.vstack([plan[1:], np.zeros((1, 2))]), *turn_guesses(T, state[3])])
        a = float(np.clip(plan[0, 0], A_MIN, A_MAX))
        a = float(np.clip(a, -state[3] / DT, (V_MAX - state[3]) / DT))  # the speed stays in [0, V_MAX]
        u = np.array([a, float(np.clip(plan[0, 1], -DELTA_MAX, DELTA_MAX))])

        pts = substep_positions(step, state, u)
        d = np.linalg.norm(pts[:, None, :] - objects[None, :, :], axis=2)  # (SUBSTEPS, N)
        d_goal = float(np.linalg.norm(pts - np.array(GOAL), axis=1).min())
        clearance = min(clearance, float(d.min()))

        state = np.asarray(step(state, u, DT, L_F, L_R)).reshape(-1)
        state[3] = np.clip(state[3], 0.0, V_MAX)
        path.append(state.copy())
        if d.min() < COLLISION_RADIUS:
            outcome = "collided"
            break
        if d_goal < GOAL_RADIUS:
            outcome = "reached"
            break
    path = np.array(path)
    return {"outcome": outcome, "steps": len(path) - 1, "min_clearance": clearance, "path": path,
            "speeds": path[:, 3].copy()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", required=True, help="directory written by `escortopt export`")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--known", action="store_true", help="plan on the true objects instead of the prior")
    args = parser.parse_args()
    res = run(args.models, args.seed, args.known, args.steps)
    v = res["speeds"]
    print(f"{res['outcome']} after {res['steps']} steps, min clearance {res['min_clearance']:.2f} m, "
          f"speed {v.min():.2f}-{v.max():.2f} m/s")


if __name__ == "__main__":
    main()
