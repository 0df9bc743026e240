"""Settings declared once: a field's default, its allowed values and its reason in one place.

A settings table is a frozen dataclass whose fields are made with :func:`setting`, each
with a :class:`Rule` (:class:`Integer`, :class:`Real`, :class:`Positive`, :class:`Flag`,
:class:`Choice`, any of them ``optional``) and the docstring written under it, which
``escortopt config`` prints.  :class:`Settings` checks every field's rule when the table is
built, in declaration order, and then calls :meth:`Settings.check` for the rules that
relate fields; a bad value raises a :class:`ConfigError` that names the field and the
allowed range.  A bound may name an earlier field (``Integer(2, "samples")``) or be a
function of the table.

Each solver declares its table beside its code and registers it under its TOML name
(``[solvers.<name>]``), with an entry point in the group :data:`ENTRY_POINT_GROUP` (how
escortopt's own solvers and an installed package's do it) or with :func:`register` (a
script's).  :func:`solver_settings` is every registered table, which
:class:`escortopt.params.Solvers` reads without importing any solver.

Why not pydantic, msgspec or attrs: the tables are plain frozen dataclasses that users
replace, compare and hash, and whose ``dataclasses.asdict`` the run keys hash; a field's
rule is one line of metadata here, and the messages (the same as before these rules were
declarative, tests/test_params.py pins them) need no translation from a library's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from .config_errors import ConfigError
from .config_errors import show as _show

ENTRY_POINT_GROUP = "escortopt.solver_settings"
"""The entry-point group of the solvers' settings tables: name = the TOML table's name,
value = ``module:Class``."""


# ---------------------------------------------------------------------------- checks


def finite(name: str, value: Any) -> float:
    """``value`` as a finite float, else a ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {_show(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ConfigError(f"{name} must be a finite number, got an integer with {len(str(value))} digits") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {_show(value)}")
    return v


def positive(name: str, value: Any) -> None:
    if finite(name, value) <= 0:
        raise ConfigError(f"{name} must be > 0, got {_show(value)}")


def in_range(name: str, value: Any, lo: float, hi: float, *, lo_open=False, hi_open=False) -> None:
    v = finite(name, value)
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ConfigError(f"{name} must be in {lb}{lo:g}, {hi:g}{rb}, got {_show(value)}")


def integer(name: str, value: Any, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {_show(value)}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name} must be an integer {rng}, got {_show(value)}")


def flag(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false, got {_show(value)}")


def choice(name: str, value: Any, options: tuple[str, ...]) -> None:
    if value not in options:
        raise ConfigError(f"{name} must be one of {options}, got {_show(value)}")


def point(name: str, value: Any, dim: int = 2) -> tuple[float, ...]:
    if not isinstance(value, (tuple, list)) or len(value) != dim:
        raise ConfigError(f"{name} must be a list of {dim} numbers, got {_show(value)}")
    return tuple(finite(f"{name}[{k}]", v) for k, v in enumerate(value))


# ---------------------------------------------------------------------------- rules

Bound = float | int | str | Callable[[Any], Any] | None
"""A bound of a rule: a number, the name of an earlier field of the table, or a function
of the table."""


def _resolve(bound: Bound, table: Any) -> Any:
    if isinstance(bound, str):
        return getattr(table, bound)
    if callable(bound):
        return bound(table)
    return bound


@dataclass(frozen=True)
class Rule:
    """What one field may hold; ``optional``: None too (the field is then unset)."""

    optional: bool = dataclasses.field(default=False, kw_only=True)

    def __call__(self, name: str, value: Any, table: Any) -> None:
        if value is None and self.optional:
            return
        self.check(name, value, table)

    def check(self, name: str, value: Any, table: Any) -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class Integer(Rule):
    """An integer in [lo, hi] (hi None: no upper bound)."""

    lo: Bound = 0
    hi: Bound = None

    def check(self, name, value, table) -> None:
        integer(name, value, _resolve(self.lo, table), _resolve(self.hi, table))


@dataclass(frozen=True)
class Real(Rule):
    """A finite number in [lo, hi], either end open."""

    lo: Bound = 0.0
    hi: Bound = 1e6
    lo_open: bool = False
    hi_open: bool = False

    def check(self, name, value, table) -> None:
        in_range(name, value, _resolve(self.lo, table), _resolve(self.hi, table),
                 lo_open=self.lo_open, hi_open=self.hi_open)


@dataclass(frozen=True)
class Positive(Rule):
    """A finite number > 0."""

    def check(self, name, value, table) -> None:
        positive(name, value)


@dataclass(frozen=True)
class Flag(Rule):
    """true or false."""

    def check(self, name, value, table) -> None:
        flag(name, value)


@dataclass(frozen=True)
class Choice(Rule):
    """One of a fixed set of strings."""

    options: tuple[str, ...] = ()

    def check(self, name, value, table) -> None:
        choice(name, value, self.options)


def setting(default: Any = dataclasses.MISSING, rule: Rule | None = None, *,
            default_factory: Any = dataclasses.MISSING) -> Any:
    """A field of a settings table with its rule (the docstring goes under the field)."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata={"rule": rule})


def check_fields(table: Any, prefix: str) -> None:
    """Check every field of ``table`` that has a rule, in declaration order; ``prefix`` is
    the table's name in the messages ('solvers.cem', 'robots.pa')."""
    for f in dataclasses.fields(table):
        rule = f.metadata.get("rule")
        if rule is not None:
            rule(f"{prefix}.{f.name}", getattr(table, f.name), table)


class Settings:
    """Base of a settings table: a frozen dataclass whose :data:`SECTION` names it in the
    messages.  Its fields' rules are checked when it is built, then :meth:`check`."""

    SECTION: ClassVar[str] = ""

    def __post_init__(self) -> None:
        check_fields(self, self.SECTION)
        self.check()

    def check(self) -> None:
        """The rules that relate fields (none by default)."""


# ---------------------------------------------------------------------------- registry

_REGISTERED: dict[str, type] = {}
_LOADED = False


def register(name: str, cls: type) -> type:
    """Register ``cls`` (a frozen dataclass, every field with a default) as the settings of
    ``[solvers.<name>]``; a name may be registered again only with the same class."""
    if not name.isidentifier():
        raise ValueError(f"a solver's settings name must be an identifier, got {name!r}")
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"the settings of solvers.{name} must be a dataclass, got {cls!r}")
    try:
        cls()
    except TypeError as exc:
        raise TypeError(f"the settings of solvers.{name} must build with no arguments "
                        f"(every field has a default): {exc}") from None
    known = _REGISTERED.get(name)
    if known is not None and known is not cls and _qualname(known) != _qualname(cls):
        raise ValueError(f"solvers.{name} is already registered to {_qualname(known)}")
    _REGISTERED[name] = cls
    return cls


def _qualname(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def solver_settings() -> dict[str, type]:
    """Every registered solver's settings table: name -> class, the installed entry points
    first (loaded once), then those registered with :func:`register`."""
    global _LOADED
    if not _LOADED:
        from importlib.metadata import entry_points

        for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            if ep.name not in _REGISTERED:
                try:
                    cls = ep.load()
                except Exception as exc:  # an installed package's broken plugin: named, not a traceback
                    raise ConfigError(f"the settings of solvers.{ep.name} (entry point {ep.value!r} of "
                                      f"{ENTRY_POINT_GROUP}) cannot be loaded: {type(exc).__name__}: {exc}") from None
                register(ep.name, cls)
        _LOADED = True
    return dict(_REGISTERED)
