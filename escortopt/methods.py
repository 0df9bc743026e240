"""The escort methods and the robot roles, named once.

Every other module (the rewards, the compiled kernels, the symbolic rewards, the CLI, the
studies and the figures) takes the names, the kernels' dispatch codes, what a method's
reward depends on and how figures label it from here.  ``docs/extending.md`` ("A new
escort method") lists the places a new method touches: every form of the reward
dispatches on the names (or kernel codes) below exhaustively, and raises
:func:`not_implemented` for a method it has no formula for.
"""

from __future__ import annotations

from dataclasses import dataclass

PA, EA = "pa", "ea"
"""The roles: principal agents (sensorless, they reach the goal) and escort agents."""
ROLES = (PA, EA)

BLIND = "blind"
"""The baseline without escorts: the PA plans on the prior alone."""


@dataclass(frozen=True)
class EscortMethod:
    """One escort reward.

    name: the config's ``method``; code: the compiled kernels' dispatch code;
    satisfaction: True if the reward is a function of the PAs' avoid probability under the
    current and the predicted belief (it then needs the PAs' planned trajectories), False
    if of the information alone; label and colour: how figures show it."""

    name: str
    code: int
    satisfaction: bool
    label: str
    colour: str
    description: str


MI_UCB, SI, SE = "mi-ucb", "si", "se"
"""The paper's three escort methods, by name."""

ESCORT_METHODS: dict[str, EscortMethod] = {m.name: m for m in (
    EscortMethod(MI_UCB, 0, False, "MI-UCB", "#b0b0b0",
                 "information gain: sum_i log(info'_i / info_i)"),
    EscortMethod(SI, 1, True, "SI", "#d62728",
                 "satisfaction improvement: P_avoid(predicted) - P_avoid(current), summed over the PAs"),
    EscortMethod(SE, 2, True, "SE", "#2ca02c",
                 "satisfaction entropy reduction: h(P_avoid(current)) - h(P_avoid(predicted)), summed over the PAs"),
)}
"""The escort rewards by name (the paper's three)."""

METHODS: tuple[str, ...] = (BLIND, *ESCORT_METHODS)
"""Every method a config may name: ``blind`` has no escorts; the others name the escorts' reward."""

METHOD_STYLE: dict[str, tuple[str, str]] = {BLIND: ("blind", "#404040"),
                                            **{m.name: (m.label, m.colour) for m in ESCORT_METHODS.values()}}
"""(label, colour) of every method in figures (the paper's Fig. 3 colours)."""


def escort_method(name: str) -> EscortMethod:
    """The escort method called ``name``; a ValueError naming the allowed ones otherwise."""
    try:
        return ESCORT_METHODS[name]
    except KeyError:
        raise ValueError(f"escort method must be one of {tuple(ESCORT_METHODS)}, got {name!r}") from None


def needs_principals(method: str) -> bool:
    """Whether an escort's reward under ``method`` depends on the PAs' planned trajectories."""
    return method in ESCORT_METHODS and ESCORT_METHODS[method].satisfaction


def not_implemented(method: str, form: str, implemented) -> ValueError:
    """The error of a reward form (``form``: 'numpy', 'compiled', 'CasADi') asked for an
    escort method it has no formula for; ``implemented``: the methods it has."""
    return ValueError(f"escort method {method!r} has no {form} reward; the {form} rewards are {tuple(implemented)}")
