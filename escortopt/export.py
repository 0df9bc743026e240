"""Export the symbolic models for other controllers: CasADi serialised files and C code.

:func:`export_models` writes, for a horizon ``T``, ``N`` objects and ``B`` escorts,

* ``<name>.casadi`` for every function (load with ``casadi.Function.load(path)``), and
* ``escortopt_models.c`` / ``escortopt_models.h``: generated C code of all of them
  (CasADi's ``CodeGenerator``, with the header), to compile into a controller that has no
  Python.

The bicycle's step, rollout and PA reward (``bicycle_*``) are exported beside the
unicycle's; inputs are named as in :mod:`escortopt.symbolic`'s table.  The escort rewards are exported with the smooth range indicator (the form a gradient
controller needs) and, as ``*_hard``, with the reference hard indicator.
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
