"""Errors raised at the project's input boundaries."""

from __future__ import annotations

from typing import Any

__all__ = ["ScenarioError", "clipped", "MAX_PROBLEM_CHARS"]

#: A message's ``problem`` part is cut to this many characters (a value from a file can be megabytes).
MAX_PROBLEM_CHARS = 400


def clipped(value: Any, limit: int = 60) -> str:
    """``repr(value)`` for a message, cut to ``limit`` characters (the rest counted, never printed)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}... ({len(text):,} characters)"


def _printable(text: str) -> str:
    """``text`` with every non-printable character escaped (a key ``"\\n"`` or ``"\\x00"``): one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


class ScenarioError(ValueError):
    """A scenario, vehicle or gains file is invalid.

    The message always names the file, the field path inside it and what was expected, e.g.
    ``scenarios/x.yaml: faults[0].rotor: expected an integer 1..4, got 5``, on one line (non-printable
    characters escaped; ``source``, ``path`` and ``problem`` keep them as they are).
    """

    def __init__(self, source: str, path: str, problem: str):
        self.source = source
        self.path = path
        if len(problem) > MAX_PROBLEM_CHARS:  # the last resort: every quoted value should be clipped() already
            problem = f"{problem[:MAX_PROBLEM_CHARS - 40]}... ({len(problem):,} characters)"
        self.problem = problem
        where = f"{source}: {path}" if path else source
        super().__init__(_printable(f"{where}: {problem}"))
