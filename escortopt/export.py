"""Export the symbolic models for other controllers: CasADi serialised files and C code.

:func:`export_models` writes, for a horizon ``T``, ``N`` objects and ``B`` escorts,

* ``<name>.casadi`` for every function (load with ``casadi.Function.load(path)``), and
* ``escortopt_models.c`` / ``escortopt_models.h``: generated C code of all of them
  (CasADi's ``CodeGenerator``, with the header), to compile into a controller that has no
  Python.

The bicycle's step, rollout and PA reward (``bicycle_*``) are exported beside the
unicycle's; inputs are named as in :mod:`escortopt.symbolic`'s table.  The escort
rewards are exported with the smooth range indicator (the form a gradient controller
needs) and, as ``*_hard``, with the reference hard indicator.  :func:`describe` writes
the table of every exported function (``escortopt export --describe``).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from . import symbolic


def model_functions(T: int, N: int, B: int) -> dict[str, ca.Function]:
    """Every exported function by file name."""
    fns = {
        "unicycle_step": symbolic.unicycle_step,
        "expected_avoid": symbolic.expected_avoid,
        "binary_entropy": symbolic.binary_entropy,
        "rollout": symbolic.rollout(T),
        "log_avoid": symbolic.log_avoid(T, N),
        "log_reach": symbolic.log_reach(T),
        "pa_reward": symbolic.pa_reward(T, N),
        "bicycle_step": symbolic.bicycle_step,
        "bicycle_rollout": symbolic.bicycle_rollout(T),
        "bicycle_pa_reward": symbolic.bicycle_pa_reward(T, N),
    }
    for name, factory in (("mi_ucb_reward", symbolic.mi_ucb_reward), ("si_reward", symbolic.si_reward),
                          ("se_reward", symbolic.se_reward)):
        fns[name] = factory(T, N, B, "smooth")
        fns[name + "_hard"] = factory(T, N, B, "hard")
    return fns


def export_models(out: str | Path, T: int = 20, N: int = 20, B: int = 2, c_code: bool = True) -> list[Path]:
    """Write the serialised functions (and C code) to ``out``; returns the written paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    fns = model_functions(T, N, B)
    for name, f in fns.items():
        path = out / f"{name}.casadi"
        f.save(str(path))
        written.append(path)
    if c_code:
        gen = ca.CodeGenerator("escortopt_models.c", {"with_header": True})
        for name, f in fns.items():
            # one C symbol per export name (the *_hard twins share their function's name)
            sx_in = f.sx_in()
            gen.add(ca.Function(name, sx_in, f.call(sx_in), f.name_in(), f.name_out()))
        gen.generate(str(out) + "/")
        written += [out / "escortopt_models.c", out / "escortopt_models.h"]
    return written


UNITS = {
    "state": "x, y (m), heading (rad)[, speed (m/s)]", "next_state": "as state", "x0": "start state, as state",
    "x0_E": "each escort's start state (a column each)", "turn_rate": "rad/s", "speed": "m/s", "dt": "s",
    "u_max": "rad/s", "control": "(acceleration m/s^2, steering angle rad)", "U": "controls per step",
    "U_E": "each escort's turn rates (a column each), rad/s", "l_f": "m", "l_r": "m",
    "X": "a trajectory, a column per step (m, rad)",
    "X_A": "a PA's planned positions, m", "position": "m", "object_mean": "m", "object_variance": "m^2 per axis",
    "mean": "belief means (a column per object), m", "variance": "belief variances per axis, m^2",
    "info": "belief information (1/variance), 1/m^2", "goal": "m", "P_O": "probability", "r_O": "m", "r_D": "m",
    "R_S": "sensing range, m", "sigma": "measurement noise std, m", "sharpness": "1/m (smooth indicator only)",
    "log_p": "nats", "h": "nats", "p_avoid": "probability", "log_p_avoid": "nats", "log_p_reach": "nats",
    "reward": "maximised", "info_pred": "1/m^2",
}
"""The unit (or meaning) of every input and output name of the exported functions."""


def _shape(rows: int, cols: int, sizes: dict[int, str]) -> str:
    def dim(n):
        return sizes.get(n, str(n))
    if cols == 1:
        return "scalar" if rows == 1 else f"({dim(rows)})"
    return f"({dim(rows)}, {dim(cols)})"


def describe() -> str:
    """Every exported function as a Markdown table: inputs and outputs with their shapes
    (in terms of the horizon T, objects N and escorts B) and units.  Read off the functions
    themselves, built at sizes that tell the symbols apart."""
    T, N, B = 7, 5, 6
    sizes = {T: "T", T + 1: "T+1", N: "N", B: "B"}
    lines = ["| function | inputs | outputs |", "|---|---|---|"]
    for name, f in model_functions(T, N, B).items():
        def io(names, shapes):
            return "<br>".join(f"`{n}` {_shape(*sh, sizes)}" + (f": {UNITS[n]}" if n in UNITS else "")
                               for n, sh in zip(names, shapes, strict=True))
        ins = io(f.name_in(), [(f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())])
        outs = io(f.name_out(), [(f.size1_out(i), f.size2_out(i)) for i in range(f.n_out())])
        label = name if name in ("unicycle_step", "expected_avoid", "binary_entropy", "bicycle_step") else \
            f"{name}(T, N, B)" if name.startswith(("mi_ucb", "si_", "se_")) else \
            f"{name}(T)" if name in ("rollout", "log_reach", "bicycle_rollout") else f"{name}(T, N)"
        lines.append(f"| `{label}` | {ins} | {outs} |")
    return "\n".join(lines) + "\n"
