"""The error a bad configuration raises, and how its message shows a value.

:class:`ConfigError` is what every check of a configuration raises: a field out of its
range (:mod:`escortopt.params`), a config file that cannot be read
(:mod:`escortopt.config_files`), an old configuration that cannot be read as the run it
was (:mod:`escortopt.migrations`).  :func:`show` writes a value into such a message.
"""

from __future__ import annotations

import itertools
from typing import Any


class ConfigError(ValueError):
    """A parameter is outside its allowed range (the message names the field)."""


SHOWN_ITEMS = 8
"""Most items of a list (or table) an error message shows (the rest are '...')."""


def show(value: Any, depth: int = 0) -> str:
    """A value as an error message shows it: as TOML writes it (lists in brackets, true and
    false, tables in braces), strings and numbers as Python writes them (also TOML's
    spelling), and at most :data:`SHOWN_ITEMS` items of a list, three lists deep."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        if depth >= 3:
            return "{...}"
        shown = [f"{k} = {show(v, depth + 1)}" for k, v in itertools.islice(value.items(), SHOWN_ITEMS)]
        return "{" + ", ".join(shown + _more(value)) + "}"
    if isinstance(value, (tuple, list)):
        if depth >= 3:
            return "[...]"
        return "[" + ", ".join([show(v, depth + 1) for v in value[:SHOWN_ITEMS]] + _more(value)) + "]"
    return repr(value)


def _more(items) -> list[str]:
    """What :func:`show` writes after the items it shows: how many there are, if not all."""
    return [f"... ({len(items)} in all)"] if len(items) > SHOWN_ITEMS else []
