"""The one interface every solver implements, and the registry that names them.

A :class:`RobotSolver` plans for ONE robot over one replanning step, driven round by
round by the team planner (:class:`escortopt.solvers.team.DecentralisedTeam`):

* ``start(ctx, robot, previous)`` -- a new step: the planning problem, which robot, and
  that robot's previous plan (T, nu) or None;
* ``improve(others)`` -- one communication round: ``others`` maps each teammate to the
  distribution ``(mean (T, nu), std (T, nu))`` (of the teammate's own model) last received
  from it; returns the distribution this robot broadcasts (a deterministic solver
  broadcasts its plan with a small std);
* ``finish()`` -- the :class:`RobotPlan`: controls, the control to apply now, the reward
  reached (the solver's own objective, maximised) and the solver statistics.

A solver reports failure through ``PlanStats(success=False, ...)`` (or by raising); the
team then applies the robot's previous plan shifted by one step and records the failure.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from escortopt.params import Config
from escortopt.problem import PlanningContext
from escortopt.robots import RobotModel
from escortopt.settings import register as register_settings

Distribution = tuple[np.ndarray, np.ndarray]


@dataclass
class PlanStats:
    """What a solver reports of one step: whether it succeeded, its status, its iteration
    count, and its own further numbers (``details``: JSON-able, e.g. IPOPT's solve time).
    ``stats[name]`` reads a field or a detail; :meth:`to_dict` is the record's form."""

    success: bool
    status: str
    iterations: int
    details: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        if name in ("success", "status", "iterations"):
            return getattr(self, name)
        return self.details[name]

    def to_dict(self) -> dict[str, Any]:
        return {"success": bool(self.success), "status": str(self.status), "iterations": int(self.iterations),
                **self.details}


@dataclass
class RobotPlan:
    """controls: (T, nu) planned controls; first: (nu,) the one to apply now; reward: the
    objective value the solver reached; stats: the solver's :class:`PlanStats`."""

    controls: np.ndarray
    first: np.ndarray
    reward: float
    stats: PlanStats


class RobotSolver(ABC):
    """One robot's planner; see the module docstring for the protocol."""

    name: str = "solver"

    def __init__(self, config: Config, rng: np.random.Generator):
        self.config, self.rng = config, rng

    @abstractmethod
    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None: ...

    @abstractmethod
    def improve(self, others: dict[int, Distribution]) -> Distribution: ...

    @abstractmethod
    def finish(self) -> RobotPlan: ...


def shifted(plan: np.ndarray | None, horizon: int, model: RobotModel) -> np.ndarray:
    """The previous plan (T, nu) advanced by one step (its first control is in the past),
    padded with the model's neutral control; the neutral plan when there is none."""
    pad = np.broadcast_to(model.neutral, (1, model.nu))
    if plan is None:
        return np.repeat(pad, horizon, axis=0)
    return np.concatenate([np.asarray(plan, float).reshape(-1, model.nu)[1:], pad])


def default_distribution(model: RobotModel, config: Config) -> Distribution:
    """The distribution assumed of a robot not heard from: N(neutral, (planner.init_std x half-range)^2)."""
    T = config.planner.horizon
    return (np.repeat(model.neutral[None], T, axis=0),
            np.repeat((config.planner.init_std * model.half_range)[None], T, axis=0))


SOLVERS: dict[str, Callable[[Config, np.random.Generator], RobotSolver]] = {}
"""Registered solvers by name (``cem``, ...); see :func:`register`."""


def register(name: str, settings: type | None = None):
    """Class decorator: make a RobotSolver available under ``name``; with ``settings`` (a
    table of :mod:`escortopt.settings`), also its ``[solvers.<name>]`` table, which the
    solver reads as ``config.solvers.<name>``.  escortopt's own solvers declare theirs as
    entry points instead (pyproject.toml), so that a config is read without importing them."""
    if settings is not None:
        register_settings(name, settings)

    def deco(cls):
        SOLVERS[name] = cls
        cls.name = name
        return cls
    return deco


def parse_solver_spec(spec: str | dict[str, str]) -> str | dict[str, str]:
    """'cem' (every robot) or 'pa=ipopt,ea=cem' (per role), checked against the registry."""
    if isinstance(spec, dict):
        roles = dict(spec)
    elif "=" not in spec:
        roles = {"*": spec.strip()}
    else:
        roles = {}
        for part in spec.split(","):
            role, _, name = part.partition("=")
            if role.strip() in roles:  # not the last one silently winning
                raise ValueError(f"solver: give each role once (pa=...,ea=...), got {role.strip()} twice")
            roles[role.strip()] = name.strip()
        bad = sorted(set(roles) - {"pa", "ea"})
        if bad:
            raise ValueError(f"solver roles must be 'pa' and 'ea' (e.g. pa=ipopt,ea=cem), got {', '.join(bad)}")
        missing = sorted({"pa", "ea"} - set(roles))
        if missing:
            raise ValueError(f"solver: give both roles (pa=...,ea=...), missing {', '.join(missing)}")
    for name in roles.values():
        if name not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(sorted(SOLVERS))}, got {name!r}")
    return roles["*"] if "*" in roles else roles


def make_solver(name: str, config: Config, rng: np.random.Generator) -> RobotSolver:
    try:
        return SOLVERS[name](config, rng)
    except KeyError:
        raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {name!r}") from None
