"""A receding-horizon MPC for a car-like robot (kinematic bicycle) built only from the files
that ``escortopt export`` writes: no escortopt import, just numpy, json and CasADi.

    escortopt export --out DIR --no-c [--config FILE]
    python examples/bicycle_mpc.py --models DIR [--seed S] [--steps N] [--known]

It loads three serialised CasADi functions from DIR,

* ``bicycle_step``: state (4) = (x, y, psi, v), control (2) = (a, delta), dt, l_f, l_r,
  delta_max, a_min, a_max, v_max -> next_state (4): the library's bicycle itself (the
  controls clipped to their bounds, the speed clipped piecewise to [0, v_max] inside the
  step), which closes the loop;
* ``bicycle_rollout_unclipped``: x0 (4), U (T, 2), dt, l_f, l_r -> X (4, T+1) and
* ``bicycle_pa_reward_unclipped``: x0, U, mean (2, N), variance (N), goal (2), dt, l_f,
  l_r, P_O, r_O, r_D -> reward: the smooth closed form the plan is made on (as the
  library's gradient solvers do), with the speed bounded at the rollout's nodes, where it
  is the same motion as the step,

and DIR/manifest.json, which gives every input's default (the value of its config field
in the config exported with: dt, the bicycle's lengths and bounds, P_O, ...) and the
config itself (the world: object region, prior variance, collision and goal radii).

It draws its own world with numpy (N objects uniform in the object region and a noisy
prior over them), builds ONE ``Opti`` problem over the T x 2 controls with the state, the
belief and the goal as parameters, maximises the reward with IPOPT under the control
bounds and the speed bounds at the rollout's nodes, and closes the loop with
``bicycle_step``.  Each step only sets the parameters and warm-starts from the previous
plan shifted by one step (plus three fixed turn-right / straight / turn-left starts,
keeping the best plan: see :func:`solve`), applies the plan's first control and checks
collision and goal reach on sub-steps of the step.  ``--known`` plans on the true objects
(tiny variance) instead of the prior.

Planning on the clipped ``bicycle_rollout`` instead works too, but is flat where it clips:
a planned stop (v = 0) gives the steering no effect and no gradient, and the MPC stalls
in front of objects.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import casadi as ca
import numpy as np

SUBSTEPS = 20  # sub-steps per step of the collision and goal checks

FILES = ("bicycle_step", "bicycle_rollout_unclipped", "bicycle_pa_reward_unclipped")


class Exported:
    """The three functions, their inputs' defaults and the config they were exported with,
    read from an export directory (``manifest.json`` beside the ``.casadi`` files)."""

    def __init__(self, models_dir):
        models_dir = Path(models_dir)
        hint = f"write it with `escortopt export --out {models_dir} --no-c`"
        path = models_dir / "manifest.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: {hint}")
        manifest = json.loads(path.read_text())
        self.fns: dict[str, ca.Function] = {}
        self.defaults: dict[str, dict] = {}  # per function: input name -> default
        for name in FILES:
            entry = manifest["functions"][name]
            fpath = models_dir / entry["file"]
            if not fpath.is_file():
                raise FileNotFoundError(f"{fpath} not found: {hint}")
            self.fns[name] = ca.Function.load(str(fpath))
            self.defaults[name] = {i["name"]: i["default"] for i in entry["inputs"] if "default" in i}
        self.config = manifest["config"]  # the world (scenario) and the task's radii
        self.T, self.N = manifest["sizes"]["T"], manifest["sizes"]["N"]  # fixed in the files
        # dt and the bicycle's parameters (l_f, l_r, delta_max, a_min, a_max, v_max), as the step takes them
        self.params = {n: v for n, v in self.defaults["bicycle_step"].items() if n != "state"}


def draw_world(rng: np.random.Generator, n_objects: int, scenario: dict):
    """True objects (N, 2) uniform in the object region, and the prior mean (N, 2) = truth
    + N(0, prior_variance) noise."""
    objects = rng.uniform(*scenario["object_region"], size=(n_objects, 2))
    mean = objects + rng.normal(0.0, np.sqrt(scenario["prior_variance"]), size=objects.shape)
    return objects, mean


def build_controller(m: Exported):
    """One Opti problem: maximise the PA reward over U (T, 2) = (a, delta) within the
    control bounds, with the speed at the rollout's nodes X[3, 1:] in [0, v_max]; the
    start state, the belief and the goal are parameters, every other input the manifest's
    default."""
    p, reward, rollout = m.params, m.fns["bicycle_pa_reward_unclipped"], m.fns["bicycle_rollout_unclipped"]
    opti = ca.Opti()
    U = opti.variable(m.T, 2)
    x0, mean, var, goal = opti.parameter(4), opti.parameter(2, m.N), opti.parameter(m.N), opti.parameter(2)
    fixed = {k: v for k, v in m.defaults["bicycle_pa_reward_unclipped"].items()
             if k not in ("x0", "variance", "goal")}
    r = reward(x0=x0, U=U, mean=mean, variance=var, goal=goal, **fixed)["reward"]
    X = rollout(x0=x0, U=U, dt=p["dt"], l_f=p["l_f"], l_r=p["l_r"])["X"]
    opti.minimize(-r)  # the reward is maximised; Opti minimises
    opti.subject_to(opti.bounded(p["a_min"], U[:, 0], p["a_max"]))
    opti.subject_to(opti.bounded(-p["delta_max"], U[:, 1], p["delta_max"]))
    opti.subject_to(opti.bounded(0.0, X[3, 1:], p["v_max"]))
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "max_iter": 200})
    return opti, U, (x0, mean, var, goal)


def turn_guesses(m: Exported, v: float, turn_steps: int = 2) -> list[np.ndarray]:
    """Extra initial plans: back to top speed, then turn right, go straight or turn left
    (full steering for ``turn_steps`` steps, then straight on)."""
    p = m.params
    guesses = []
    for delta in (-p["delta_max"], 0.0, p["delta_max"]):
        g = np.zeros((m.T, 2))
        g[0, 0] = min(p["a_max"], (p["v_max"] - v) / p["dt"])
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


def substep_positions(m: Exported, state: np.ndarray, u: np.ndarray, n: int = SUBSTEPS) -> np.ndarray:
    """Positions (n, 2) along one step under the held control u, by n sub-steps of dt / n
    through the exported step (exact: the path is one arc, the speed clipped as in the
    whole step)."""
    p = {**m.params, "dt": m.params["dt"] / n}
    pts, s = [], state
    for _ in range(n):
        s = np.asarray(m.fns["bicycle_step"](state=s, control=u, **p)["next_state"]).reshape(-1)
        pts.append(s[:2])
    return np.array(pts)


def run(models_dir, seed: int = 0, known: bool = False, steps: int = 60) -> dict:
    """One closed-loop episode; returns outcome ('reached', 'collided' or 'timeout'), steps,
    min_clearance (m, to the true objects' centres), path (steps+1, 4) states and speeds."""
    m = Exported(models_dir)
    scenario, task = m.config["scenario"], m.config["task"]
    objects, prior_mean = draw_world(np.random.default_rng(seed), m.N, scenario)
    if known:
        mean, var = objects, np.full(m.N, 1e-6)
    else:
        mean, var = prior_mean, np.full(m.N, scenario["prior_variance"])
    goal = np.array(m.defaults["bicycle_pa_reward_unclipped"]["goal"])

    opti, U, (p_x0, p_mean, p_var, p_goal) = build_controller(m)
    opti.set_value(p_mean, mean.T)
    opti.set_value(p_var, var)
    opti.set_value(p_goal, goal)

    state = np.array(m.defaults["bicycle_step"]["state"], dtype=float)  # the start state
    plan = np.zeros((m.T, 2))  # a = 0, delta = 0: straight on at the start speed
    outcome, path, clearance = "timeout", [state.copy()], np.inf
    for _ in range(steps):
        opti.set_value(p_x0, state)
        plan = solve(opti, U, [np.vstack([plan[1:], np.zeros((1, 2))]), *turn_guesses(m, state[3])])
        u = plan[0]  # within its bounds if IPOPT converged; the step clips it otherwise

        pts = substep_positions(m, state, u)
        d = np.linalg.norm(pts[:, None, :] - objects[None, :, :], axis=2)  # (SUBSTEPS, N)
        d_goal = float(np.linalg.norm(pts - goal, axis=1).min())
        clearance = min(clearance, float(d.min()))

        state = np.asarray(m.fns["bicycle_step"](state=state, control=u, **m.params)["next_state"]).reshape(-1)
        path.append(state.copy())
        if d.min() < task["collision_radius"]:
            outcome = "collided"
            break
        if d_goal < task["goal_radius"]:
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
