"""Errors shared by all stages.

A stage reports bad input with one :class:`InputError` whose message names the
file (when there is one) and the problem, so a user sees exactly what to fix.
"""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad user input: a malformed file, a wrong shape, a config value out of range."""

    def __init__(
        self, message: str, path: str | os.PathLike | None = None, line: int | None = None
    ):
        self.path = None if path is None else os.fspath(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = self.path + (f":{line}" if line is not None else "") + ": "
        super().__init__(where + message)
