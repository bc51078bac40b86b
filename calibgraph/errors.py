"""Errors a user can act on. The CLI prints their message as one line and exits non-zero."""

from __future__ import annotations

from pathlib import Path


class CalibgraphError(Exception):
    """Something the user can fix: the message says what is wrong and what to do."""

    exit_code = 2


class InputError(CalibgraphError):
    """An input file that cannot be used, naming the file and, where known, the field."""

    def __init__(self, path: str | Path | None, problem: str, *, field: str | None = None, hint: str = ""):
        where = str(path) if path is not None else "input"
        if field:
            where += f": field '{field}'"
        message = f"{where}: {problem}"
        if hint:
            message += f"; {hint}"
        super().__init__(message)
        self.path = path
        self.field = field


class ConfigError(CalibgraphError):
    """A config key with a value that is not allowed."""


class ObservabilityError(CalibgraphError):
    """The data cannot determine the requested parameters (too few poses, missing directions)."""

    exit_code = 3
