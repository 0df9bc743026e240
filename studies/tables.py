"""The Markdown pieces every study's tables are made of (the README's tables)."""

from __future__ import annotations

from typing import Any


def markdown_table(header: list[str], rows: list[list[Any]]) -> list[str]:
    """Lines of a Markdown table."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + \
        ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def rate_ci(row: dict[str, Any], name: str = "failure") -> str:
    """A summary row's ``<name>_rate`` with its ``<name>_lo`` .. ``<name>_hi`` interval:
    ``0.06 [0.03, 0.12]``."""
    return f"{row[name + '_rate']:.2f} [{row[name + '_lo']:.2f}, {row[name + '_hi']:.2f}]"


def seconds(value: float | None) -> str:
    """A time in whole seconds (``41 s``), ``-`` if there is none (no run reached the goal)."""
    return f"{value:.0f} s" if value is not None else "-"
