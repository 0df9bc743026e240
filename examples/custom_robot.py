"""Your own robot, given only symbolically: a CasADi step function that every solver uses.

The robot here is a unicycle whose speed is a control too: state ``(x, y, theta, v)``,
controls ``(turn rate w, acceleration a)``, ``v`` clipped to ``[0, v_max]``.  Its step over
``dt`` (four RK4 sub-steps, written in CasADi) is saved with ``casadi.Function.save``; a
config section ``[robots.pa] model = "casadi"`` pointing at the file, with the control
bounds, makes it the principal.  The samplers roll it out over all their samples at once
(its SX step compiled as a C loop over the samples' vector lanes where there is a C
compiler, else CasADi's ``Function.map``), the gradient solvers differentiate it, and
the collision check sub-steps it (``escortopt.robots.CasadiRobot``).

    python examples/custom_robot.py [--out DIR] [--solvers cem,ipopt,cem+ipopt] [--seed S]

runs one closed-loop episode with each solver and prints the outcomes.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import casadi as ca

V_MAX = 2.0
W_MAX = 0.6


def speed_unicycle_step() -> ca.Function:
    """(state (4), control (2), dt, params (1): v_max) -> next_state (4)."""
    x, u, dt, p = ca.SX.sym("state", 4), ca.SX.sym("control", 2), ca.SX.sym("dt"), ca.SX.sym("params", 1)
    v_max = p[0]

    def f(s):
        v = ca.fmin(ca.fmax(s[3], 0), v_max)
        return ca.vertcat(v * ca.cos(s[2]), v * ca.sin(s[2]), u[0], u[1])

    n = 4
    h = dt / n
    s = x
    for _ in range(n):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    s = ca.vertcat(s[:3], ca.fmin(ca.fmax(s[3], 0), v_max))
    return ca.Function("speed_unicycle_step", [x, u, dt, p], [s], ["state", "control", "dt", "params"],
                       ["next_state"])


def robot_config(path: str | Path):
    """Save the step function to ``path`` and return the [robots.pa] section that uses it."""
    from escortopt.params import Robot

    speed_unicycle_step().save(str(path))
    return Robot(model="casadi", step_file=str(path), control_lower=(-W_MAX, -3.0), control_upper=(W_MAX, 2.0),
                 parameters=(V_MAX,), start_extra=(V_MAX,), max_speed=V_MAX, speed_index=3,
                 state_lower=(-1e9, -1e9, -1e9, 0.0), state_upper=(1e9, 1e9, 1e9, V_MAX))


def main(argv=None) -> int:
    from dataclasses import replace

    from escortopt import Config, run_episode
    from escortopt.solvers import DecentralisedTeam

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="where to save the step function (default: a temporary folder)")
    ap.add_argument("--solvers", default="cem,ipopt,cem+ipopt", help="comma-separated PA solvers")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="escortopt-robot-"))
    out.mkdir(parents=True, exist_ok=True)
    pa = robot_config(out / "speed_unicycle.casadi")
    cfg = Config(seed=args.seed)
    cfg = cfg.replace(robots=replace(cfg.robots, pa=pa))
    print(f"step function saved to {out / 'speed_unicycle.casadi'}")
    for name in args.solvers.split(","):
        res = run_episode(cfg, DecentralisedTeam({"pa": name, "ea": "cem"}))
        ttg = f"{res.time_to_goal:.0f} s" if res.time_to_goal is not None else "-"
        speeds = [float(s[0]) for s in res.speeds]
        print(f"PA solver {name}: {res.outcome} (time to goal {ttg}, min clearance {res.min_clearance:.2f} m, "
              f"PA speed {min(speeds):.2f}-{max(speeds):.2f} m/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
