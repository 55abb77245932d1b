"""Small helpers for the sentences commands print."""

from __future__ import annotations


def plural(count: int, noun: str, plural_form: str | None = None) -> str:
    """``1 episode``, ``2 episodes``, ``0 episodes``; ``plural_form`` where adding an s is wrong."""
    return f"{count} {noun if count == 1 else (plural_form or noun + 's')}"
