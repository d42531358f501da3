"""Thin command-line wrappers: parse arguments, call the library, print errors."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterable


def run_command(run: Callable[[], Iterable[str]], *, verbose: bool = False, interrupted: str = "interrupted") -> int:
    """Run a command body and print its lines; a user's error is one line on stderr.

    Returns the exit status: 0, 2 for one of the project's errors (the
    message, never a traceback), 130 on Ctrl-C.
    """
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from iag.errors import IagError

    try:
        lines = list(run())
    except IagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"error: {interrupted}", file=sys.stderr)
        return 130
    for line in lines:
        print(line)
    return 0
