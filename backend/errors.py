"""Errors that name where the bad input is."""

from __future__ import annotations


class RefpathError(Exception):
    """Base class of refpath's own errors: the message is meant for the user."""


class FormatError(RefpathError):
    """Malformed input file. The message names the file and, where known, the line."""

    def __init__(self, path, message: str, line: int | None = None, field: str | None = None):
        self.path = str(path)
        self.line = line
        self.field = field
        where = self.path if line is None else f"{self.path}:{line}"
        if field:
            where += f" ({field})"
        super().__init__(f"{where}: {message}")


class DatasetError(RefpathError):
    """A dataset in the store is missing or invalid. Names the file or field."""
