"""Sequential convex programming (SCP) for one robot, with cvxpy.

Same reward as :mod:`escortopt.solvers.ipopt_mpc` (:mod:`escortopt.solvers.symbolic_reward`: built from
:mod:`escortopt.symbolic`, the escorts' with the smooth range indicator).  One SCP
iteration at the current plan ``U_k`` (T,):

1. the reward, its gradient ``g`` and (``model='second'``) its Hessian ``H`` from CasADi;
2. the convex subproblem over the step ``D = U - U_k`` (maximised)::

       maximise   g^T D - 1/2 |L D|^2
       subject to lower <= U_k + D <= upper,   |D_i| <= rho half_i

   with ``L^T L`` the Hessian made negative-definite: its eigenvalues ``lambda`` replaced
   by ``-max(|lambda|, mu max|lambda|)`` (saddle-free Newton: a concave model with the
   Hessian's curvature magnitude in every direction; with ``-lambda`` clipped at a floor
   instead, positive-curvature directions made the steps too short: 2-5x more
   iterations), or ``L = sqrt(mu) I`` for ``model='first'`` (a trust-region linear
   model, slower);
3. accept the step if the TRUE (symbolic) reward improves; the ratio of the actual to the
   predicted improvement steers the trust region: below 0.25 (or rejected) ``rho`` halves,
   above 0.75 with the step on the trust-region edge it doubles (up to ``rho_max``).

Where the concave model predicts no gain but the Hessian has positive curvature (a saddle
or a minimum of the reward: a PA pointing straight away from its goal), the iteration
tries the step of length ``rho`` along the most positive curvature direction instead
(``saddle_escapes`` counts them).  It stops, converged, when the predicted improvement
falls below ``pred_tol`` with no positive curvature left, an accepted step is below
``step_tol`` (inf-norm) or ``rho`` below ``rho_min``; at ``max_iter`` iterations it stops
unconverged (``success`` False).  ``g``, ``L``,
``U_k`` and ``rho`` are cvxpy Parameters of ONE disciplined-parametrised (DPP) Problem,
built at construction: cvxpy compiles it on the first solve and every later solve only
re-fills the parameters.

Per step, ``start`` warm-starts from the previous plan shifted by one step (zero if none)
and resets ``rho`` to ``rho_init``; each ``improve`` round runs the iterations with that
round's messages from where the last round stopped (a round whose parameters equal those
of the last converged round is skipped).

Statistics (``finish().stats``): ``success``, ``status``, ``iterations`` (summed over the
step's rounds), ``accepted`` steps, the final trust region ``rho``, ``saddle_escapes``,
``qp_solves``, ``qp_time_s``, and as :class:`~escortopt.solvers.ipopt_mpc.IpoptSolver`:
``improvement``, ``start_gradient``, ``hard_reward``.

Settings: ``[solvers.scp]`` of the config: ``max_iter`` (a failure when reached),
``sharpness`` (the escorts' smooth range indicator), ``model`` ('second' | 'first') and
``mu``, the trust region ``rho_init`` / ``rho_min`` / ``rho_max`` and ``step_tol`` (all in
units of each control's half-range: the trust region is ``|D_i| <= rho x half_i``),
``pred_tol`` and ``qp_solver`` ('CLARABEL' | 'OSQP').  Where the robot's model bounds a
state at the nodes (the bicycle's speed), those constraints are linearised at ``U_k``
in every subproblem (exact here: the bicycle's speed is affine in its accelerations).
"""
from __future__ import annotations

import time

import numpy as np

from escortopt.params import Config
from escortopt.problem import PlanningContext

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted
from .symbolic_reward import (
    ParametrisedReward,
    parametrised_reward,
    reference_reward,
    reward_key,
    reward_values,
    unvec,
    vec,
)

_TINY = 1e-12


@register("scp")
class SCPSolver(RobotSolver):
    """One robot's SCP; see the module docstring for the algorithm and the settings.

    ``trace`` (reset by ``start``) holds one tuple per iteration for diagnostics: the reward,
    the trial reward, the predicted gain, their ratio, rho and the step's inf-norm.
    """

    def __init__(self, config: Config, rng: np.random.Generator):
        super().__init__(config, rng)
        st = config.solvers.scp
        self.T = config.planner.horizon
        self.max_iter, self.sharpness, self.model, self.mu = st.max_iter, float(st.sharpness), st.model, float(st.mu)
        self.rho_init, self.rho_min, self.rho_max = float(st.rho_init), float(st.rho_min), float(st.rho_max)
        self.step_tol, self.pred_tol, self.qp_solver = float(st.step_tol), float(st.pred_tol), st.qp_solver
        self._built_for: tuple | None = None

    def _build_subproblem(self, n: int, scale: np.ndarray, m: int) -> None:
        """The one cvxpy Problem of n variables, trust-region scale (n,) and m linearised
        node constraints; only its Parameters change afterwards."""
        import cvxpy as cp  # here, not at module level: importing solvers stays fast

        self.cp = cp
        self.D = cp.Variable(n, name="D")
        self.g = cp.Parameter(n, name="g")
        self.L = cp.Parameter((n, n), name="L")
        self.U_k = cp.Parameter(n, name="U_k")
        self.rho = cp.Parameter(nonneg=True, name="rho")
        model = self.g @ self.D - 0.5 * cp.sum_squares(self.L @ self.D)
        box = [self.U_k + self.D <= self.upper, self.U_k + self.D >= self.lower,
               self.D <= self.rho * scale, self.D >= -self.rho * scale]
        if m:  # the node bounds, linearised at U_k: lbg <= c + J D <= ubg
            self.c, self.J = cp.Parameter(m, name="c"), cp.Parameter((m, n), name="J")
            lin = self.c + self.J @ self.D
            box += [lin >= self.lbg_c, lin <= self.ubg_c]
        self.problem = cp.Problem(cp.Maximize(model), box)
        if not self.problem.is_dpp():  # pragma: no cover - a design error, not a runtime condition
            raise RuntimeError("the SCP subproblem must be DPP (compiled once)")

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.robot_model = rm = ctx.team.models[robot]
        self.reward_fn: ParametrisedReward = parametrised_reward(reward_key(ctx, robot))
        pr = self.reward_fn
        self.lower, self.upper = pr.lower, pr.upper
        self.scale = np.repeat(rm.half_range, self.T)
        finite = np.isfinite(pr.lbg) | np.isfinite(pr.ubg)
        self.lbg_c = np.where(np.isfinite(pr.lbg), pr.lbg, -1e20)
        self.ubg_c = np.where(np.isfinite(pr.ubg), pr.ubg, 1e20)
        built_for = (pr.key, tuple(self.scale), int(finite.sum()))
        if built_for != self._built_for:
            self._build_subproblem(len(self.lower), self.scale, len(pr.lbg))
            self._built_for = built_for
        self.U = vec(rm.clip(shifted(previous, self.T, rm)))
        self.U_start = self.U.copy()
        self.rho_value = self.rho_init
        self.others: dict | None = None
        self.p: np.ndarray | None = None
        self.converged_p: np.ndarray | None = None
        self.iterations = self.accepted = self.qp_solves = self.escapes = 0
        self.qp_time = 0.0
        self.trace: list[tuple[float, ...]] = []  # per iteration: f, f_new, predicted, ratio, rho, |D|_inf
        self.status, self.success = "not solved", False

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        self.others = others
        self.p = p = self.reward_fn.pack(reward_values(self.ctx, self.robot, others, self.sharpness))
        if not (self.converged_p is not None and np.array_equal(p, self.converged_p)):
            self._iterate(p)
            self.converged_p = p.copy() if self.success else None
        rm = self.robot_model
        return unvec(self.U, rm.nu), np.repeat((self.config.planner.min_std * rm.half_range)[None], self.T, axis=0)

    def _value_and_gradient(self, U: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
        f, grad = self.reward_fn.gradient(U, p)
        return float(f), np.asarray(grad, dtype=float).ravel()

    def _model(self, U: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The model factor L (T, T) at U, and the Hessian's eigenpairs (lambda (T,), V (T, T))
        for the second-order model (None for the first-order one).

        L^T L = V diag(max(|lambda|, mu max|lambda|)) V^T: a concave model with the Hessian's
        curvature magnitude in every direction (saddle-free Newton); 'first': L = sqrt(mu) I.
        """
        if self.model == "first":
            return np.sqrt(self.mu) * np.eye(len(U)), None, None
        H = np.asarray(self.reward_fn.hessian(U, p), dtype=float)
        lam, V = np.linalg.eigh(0.5 * (H + H.T))
        mag = np.abs(lam)
        floor = self.mu * max(float(mag.max()), _TINY)  # relative: the rewards differ in scale by 1e5
        return np.sqrt(np.maximum(mag, floor))[:, None] * V.T, lam, V

    def _escape_step(self, grad: np.ndarray, lam: np.ndarray | None, V: np.ndarray | None,
                     f: float) -> tuple[np.ndarray, float] | None:
        """At a point where the concave model predicts no gain (a saddle or a minimum of the
        reward, e.g. a PA pointing straight away from its goal): the step of inf-norm rho along
        the Hessian's most positive curvature direction, with its predicted gain (quadratic
        model), or None if no direction promises more than ``pred_tol`` (a local maximum)."""
        if lam is None or V is None or lam.max() <= self.mu * max(float(np.abs(lam).max()), _TINY):
            return None
        v = V[:, int(np.argmax(lam))]
        best: tuple[np.ndarray, float] | None = None
        for sign in (1.0, -1.0) if grad @ v >= 0 else (-1.0, 1.0):
            D = np.clip(self.U + sign * self.rho_value * self.scale * v / np.abs(v).max(), self.lower,
                        self.upper) - self.U
            gain = float(grad @ D + 0.5 * np.sum(lam * (V.T @ D) ** 2))
            if best is None or gain > best[1]:
                best = (D, gain)
        return best if best is not None and best[1] > self.pred_tol * (1 + abs(f)) else None

    def _iterate(self, p: np.ndarray) -> None:
        f, grad = self._value_and_gradient(self.U, p)
        self.status, self.success = "max_iter", False
        for _ in range(self.max_iter):
            if not (np.isfinite(f) and np.all(np.isfinite(grad))):
                self.status = "non-finite reward or gradient"
                return
            self.iterations += 1
            L, lam, V = self._model(self.U, p)
            self.g.value, self.L.value, self.U_k.value, self.rho.value = grad, L, self.U, self.rho_value
            if len(self.reward_fn.lbg):
                c, J = self.reward_fn.constraints(self.U, p)
                self.c.value, self.J.value = np.asarray(c, float).ravel(), np.asarray(J, float)
            t0 = time.perf_counter()
            try:
                self.problem.solve(solver=self.qp_solver)
            except self.cp.error.SolverError as exc:
                self.status = f"subproblem failed: {exc}"
                return
            finally:
                self.qp_time += time.perf_counter() - t0
                self.qp_solves += 1
            if self.problem.status not in (self.cp.OPTIMAL, self.cp.OPTIMAL_INACCURATE) or self.D.value is None:
                self.status = f"subproblem {self.problem.status}"
                return
            D = np.clip(self.U + np.asarray(self.D.value, dtype=float), self.lower, self.upper) - self.U
            predicted = float(grad @ D - 0.5 * np.sum((L @ D) ** 2))
            if predicted <= self.pred_tol * (1 + abs(f)):
                escape = self._escape_step(grad, lam, V, f)
                if escape is None:
                    self.status, self.success = "converged: predicted improvement", True
                    return
                (D, predicted), self.escapes = escape, self.escapes + 1
            U_new = self.U + D
            f_new = self.reward_fn.value(U_new, p)
            ratio = (f_new - f) / predicted
            step = float(np.max(np.abs(D) / self.scale))
            self.trace.append((f, f_new, predicted, ratio, self.rho_value, step))
            if f_new > f:  # accept: the true reward improved
                self.U, self.accepted = U_new, self.accepted + 1
                f, grad = self._value_and_gradient(self.U, p)
                if step < self.step_tol:
                    self.status, self.success = "converged: small step", True
                    return
            if ratio < 0.25:
                self.rho_value *= 0.5
            elif ratio > 0.75 and step > 0.9 * self.rho_value:
                self.rho_value = min(2 * self.rho_value, self.rho_max)
            if self.rho_value < self.rho_min:
                self.status, self.success = "converged: trust region below rho_min", True
                return

    def finish(self) -> RobotPlan:
        if self.p is None or self.others is None:
            raise RuntimeError("finish() before any improve() round")
        reward = self.reward_fn.value(self.U, self.p)
        start_reward, start_gradient = self.reward_fn.gradient(self.U_start, self.p)
        hard = reference_reward(self.ctx, self.robot, self.others, unvec(self.U, self.robot_model.nu))
        stats = PlanStats(self.success, self.status, self.iterations, {
                 "accepted": self.accepted, "rho": self.rho_value, "saddle_escapes": self.escapes,
                 "qp_solves": self.qp_solves, "qp_time_s": self.qp_time,
                 "improvement": reward - float(start_reward),
                 "start_gradient": float(np.abs(np.asarray(start_gradient)).max(initial=0.0)),
                 "hard_reward": hard})
        U = unvec(self.U, self.robot_model.nu)
        return RobotPlan(controls=U, first=U[0].copy(), reward=reward, stats=stats)
