"""Errors of the program core. Every message says where ("line 3, col 18", "layers[2].h")."""
from __future__ import annotations


class ProgramError(ValueError):
    """A program text, JSON document or token sequence that is not a valid program."""

    def __init__(self, message: str, where: str | None = None):
        self.message = message
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class ProgramSyntaxError(ProgramError):
    """The text or JSON form cannot be read."""


class ProgramCheckError(ProgramError):
    """The program reads but breaks a rule (parents, heights, polygons, nesting, limits)."""


def at(line: int, col: int) -> str:
    return f"line {line}, col {col}"
