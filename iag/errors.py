"""Exception types a user of the library or the command lines can cause.

Every message names the input (file, line, field or argument) and says what
was expected, so that a command line can print it instead of a traceback.
"""

from __future__ import annotations

from pathlib import Path


class IagError(Exception):
    """Base class of every error a user's input can cause."""


class InputError(IagError, ValueError):
    """A tensor, array, box or argument has the wrong shape, type or value."""


class FileFormatError(IagError, ValueError):
    """A file could not be read: missing, unreadable or malformed.

    ``path`` and ``line`` (1-based, when it applies) locate the problem.
    """

    def __init__(self, path: str | Path, problem: str, *, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = self.path if line is None else f"{self.path}, line {line}"
        super().__init__(f"{where}: {problem}")


class CheckpointError(FileFormatError):
    """A checkpoint is missing, truncated, foreign, unsafe or mismatched."""


class DatasetError(FileFormatError):
    """A dataset tree or split list is inconsistent."""


class OutputError(IagError, OSError):
    """An output path cannot be written (exists, unwritable, disk full)."""
