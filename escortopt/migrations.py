"""Older configurations read as the runs they were.

:func:`migrate` turns the plain data of a configuration of any escortopt version into the
form :class:`escortopt.params.Config` reads, before it is checked:

* :func:`upgrade_dynamics` -- [dynamics] pa_speed / ea_speed / u_max (a configuration
  written before [robots] existed) become [robots.pa] / [robots.ea] fields;
* :func:`move_cem_fields` -- Dec-CEM's settings in [planner] (before [solvers.cem]
  existed) move to [solvers.cem];
* :func:`lift_team_spreads` -- the spreads the whole team shares (:data:`TEAM_SPREADS`), in
  [solvers.cem] before they were [planner]'s, move to [planner];
* :func:`drop_retired` -- the retired Dec-CEM settings (:data:`RETIRED_CEM`) at their one
  value are dropped, at any other value refused with the git tag where they still run.

A config file that names a retired setting at all is refused (:func:`refuse_retired`).
Values are moved, not checked: a bad one is reported by the validation that follows,
under its new name.  This module knows the schema only through the arguments
:func:`migrate` takes (the fields of ``Cem``, ``Robot``'s default ``u_max``).
"""

from __future__ import annotations

import math
from typing import Any

from .config_errors import ConfigError, show

RETIRED_TAG = "experiments/escort-screens"
"""The git tag at which the retired Dec-CEM settings (:data:`RETIRED_CEM`) still run."""
STORED_SOLVERS = ("cem", "ipopt", "scp", "ilqr", "cma_es", "icem", "mppi", "predictive_sampling")
"""The [solvers.<name>] tables every stored run's configuration holds, at their values or
defaults (:meth:`escortopt.params.Solvers.to_dict`): a run key hashes them whichever solver
ran, as it always has."""
RETIRED_CEM: dict[str, Any] = {"others": "samples", "detection_screen": None}
"""Dec-CEM settings that made the escorts less safe than the paper's planner, retired to
the git tag :data:`RETIRED_TAG`, each with the one value every run now has.  The plain-data
form of a config (:meth:`Config.to_dict`, which run keys hash) still holds them at these
values, so a run's key does not depend on whether they exist; reading a config, such a value
is dropped and any other refused (a config file that names them at all is refused)."""


def retired(name: str) -> ConfigError:
    """The error for a config that asks for retired setting ``name``."""
    return ConfigError(f"{name} is retired (it made the escorts less safe than the paper's planner): "
                       f"re-run it at git tag {RETIRED_TAG}")


def migrate(data: dict[str, Any], cem_fields: tuple[str, ...], u_max: float) -> dict[str, Any]:
    """``data`` (a configuration's plain data) in the current form: :func:`upgrade_dynamics`
    (``u_max``: the unicycles' default turn-rate bound), then :func:`move_cem_fields`
    (``cem_fields``: Dec-CEM's settings), then :func:`lift_team_spreads` and :func:`drop_retired`."""
    return drop_retired(lift_team_spreads(move_cem_fields(upgrade_dynamics(data, u_max), cem_fields)))


_LEGACY_DYNAMICS = {"pa_speed": ("pa", "speed"), "ea_speed": ("ea", "speed"), "u_max": (("pa", "ea"), "u_max")}
"""Fields of [dynamics] before the robot models were a choice, and where they live now."""


def upgrade_dynamics(data: dict[str, Any], u_max: float) -> dict[str, Any]:
    """A configuration written before [robots] existed (every stored run up to v0.1):
    [dynamics] pa_speed / ea_speed / u_max become the unicycles' [robots.pa] / [robots.ea]
    speed and u_max, and the samplers' standard deviations, then in rad/s of the turn rate,
    become fractions of its half-range (``u_max`` when [dynamics] does not set it).  Values
    are moved, not checked: a bad one is reported by the validation that follows, under its
    new name."""
    dyn = data.get("dynamics")
    if not isinstance(dyn, dict) or not set(dyn) & set(_LEGACY_DYNAMICS):
        return data
    robots = dict(_sub_table(data, "robots", "robots"))
    for key, (roles, name) in _LEGACY_DYNAMICS.items():
        if key not in dyn:
            continue
        for role in (roles if isinstance(roles, tuple) else (roles,)):
            robots[role] = {name: dyn[key], **_sub_table(robots, role, f"robots.{role}")}
    planner = dict(_sub_table(data, "planner", "planner"))
    half = dyn.get("u_max", u_max)
    if _is_number(half) and half > 0:
        for name, legacy_default in (("init_std", 0.3), ("min_std", 0.01)):
            value = planner.get(name, legacy_default)
            if _is_number(value):
                planner[name] = float(value) / float(half)
    return {**data, "dynamics": {k: v for k, v in dyn.items() if k not in _LEGACY_DYNAMICS}, "robots": robots,
            "planner": planner}


def move_cem_fields(data: dict[str, Any], cem_fields: tuple[str, ...]) -> dict[str, Any]:
    """A configuration written before [solvers.cem] existed (every stored run up to 0.2, and
    a user's file of then) has Dec-CEM's samples, elites, iterations, init_std, min_std,
    warm_start and action in [planner]: they (any of ``cem_fields``) move to [solvers.cem],
    unchanged.  The same field in both places is an error (which one is meant?)."""
    planner = data.get("planner")
    if not isinstance(planner, dict) or not set(planner) & set(cem_fields):
        return data
    solvers = _sub_table(data, "solvers", "solvers")
    cem = _sub_table(solvers, "cem", "solvers.cem")
    both = sorted(set(planner) & set(cem) & set(cem_fields))
    if both:
        raise ConfigError(f"{', '.join('planner.' + b for b in both)} moved to solvers.cem, which sets "
                          f"{'it' if len(both) == 1 else 'them'} too: give each once, in [solvers.cem]")
    moved = {k: v for k, v in planner.items() if k in cem_fields}
    return {**data, "planner": {k: v for k, v in planner.items() if k not in cem_fields},
            "solvers": {**solvers, "cem": {**moved, **cem}}}


TEAM_SPREADS = ("init_std", "min_std")
"""The spreads the whole team shares, [planner] fields: every robot's spread until it is
heard from, and the floor of every broadcast spread.  They were [solvers.cem]'s, and the
plain data of every run (:meth:`escortopt.params.Config.to_dict`, which run keys hash) holds
them there still, so that no run's key changed when they moved."""


def lift_team_spreads(data: dict[str, Any]) -> dict[str, Any]:
    """[solvers.cem] init_std / min_std (:data:`TEAM_SPREADS`: a configuration, or a stored
    run's plain data, from before they were the planner's) move to [planner], unchanged.
    The same field in both places is an error (which one is meant?)."""
    solvers = data.get("solvers")
    cem = solvers.get("cem") if isinstance(solvers, dict) else None
    if not isinstance(solvers, dict) or not isinstance(cem, dict) or not set(cem) & set(TEAM_SPREADS):
        return data
    planner = _sub_table(data, "planner", "planner")
    both = sorted(set(planner) & set(cem) & set(TEAM_SPREADS))
    if both:
        raise ConfigError(f"{', '.join('solvers.cem.' + b for b in both)} moved to planner, which sets "
                          f"{'it' if len(both) == 1 else 'them'} too: give each once, in [planner]")
    moved = {k: v for k, v in cem.items() if k in TEAM_SPREADS}
    return {**data, "planner": {**planner, **moved},
            "solvers": {**solvers, "cem": {k: v for k, v in cem.items() if k not in TEAM_SPREADS}}}


def drop_retired(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` without the retired Dec-CEM settings at their one value (:data:`RETIRED_CEM`);
    a :func:`retired` error for one at any other value."""
    solvers = data.get("solvers")
    cem = solvers.get("cem") if isinstance(solvers, dict) else None
    if not isinstance(solvers, dict) or not isinstance(cem, dict) or not set(cem) & set(RETIRED_CEM):
        return data
    for name, value in RETIRED_CEM.items():
        if name in cem and (cem[name] != value or type(cem[name]) is not type(value)):
            raise retired(f"solvers.cem.{name}")
    cem = {k: v for k, v in cem.items() if k not in RETIRED_CEM}
    return {**data, "solvers": {**solvers, "cem": cem}}


def refuse_retired(data: dict[str, Any]) -> None:
    """A :func:`retired` error for the first retired Dec-CEM setting (:data:`RETIRED_CEM`)
    the tables of a config file name, at any value."""
    cem = data.get("solvers", {}).get("cem", {}) if isinstance(data.get("solvers"), dict) else {}
    named = [name for name in RETIRED_CEM if isinstance(cem, dict) and name in cem]
    if named:
        raise retired(f"solvers.cem.{named[0]}")


def _sub_table(data: dict[str, Any], key: str, name: str) -> dict[str, Any]:
    """``data[key]`` (an empty table when absent) of a configuration being upgraded, or a
    ConfigError saying that ``name`` must be a table."""
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{name} must be a table, got {show(table)}")
    return table


def _is_number(value: Any) -> bool:
    """A finite int or float (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond the float range
        return False
