"""Control-limited iLQR / DDP for one robot (Tassa, Mansard and Todorov 2014, "Control-limited
differential dynamic programming"; crocoddyl's BoxDDP), built from :mod:`escortopt.symbolic`.

One concern a file:

* :mod:`~escortopt.solvers.ilqr.algorithm` -- the iteration, :func:`ilqr`: the rollout, the backward
  pass with its box QP, the line search and the regularisation schedule, on any
  :class:`IlqrProblem`;
* :mod:`~escortopt.solvers.ilqr.kernels` -- its backward pass, box QP and adjoint gradient compiled
  (numba; a self-contained file);
* :mod:`~escortopt.solvers.ilqr.problem` -- the problems it solves: one robot's reward as CasADi
  Functions built once per problem structure (:class:`RewardProblem`,
  :func:`built_functions`) and plain callables (:class:`CallableProblem`);
* :mod:`~escortopt.solvers.ilqr.solver` -- the ``"ilqr"`` robot solver, :class:`IlqrSolver`
  (settings ``[solvers.ilqr]``).

The names imported here are those the rest of the project uses.
"""

from .algorithm import (
    Derivatives,
    IlqrProblem,
    IlqrResult,
    backward_pass_compiled,
    ilqr,
    projected,
    reduced_gradient_compiled,
)
from .problem import (
    CallableProblem,
    Evaluators,
    RewardProblem,
    _Flat,  # noqa: F401  (escortopt.solvers.crocoddyl_peer calls its Functions through the same buffers)
    built_functions,
    evaluators,
)
from .solver import IlqrSolver

__all__ = [
    "CallableProblem",
    "Derivatives",
    "Evaluators",
    "IlqrProblem",
    "IlqrResult",
    "IlqrSolver",
    "RewardProblem",
    "backward_pass_compiled",
    "built_functions",
    "evaluators",
    "ilqr",
    "projected",
    "reduced_gradient_compiled",
]
