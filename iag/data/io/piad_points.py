"""PIAD point files: ``SHAPE_ID CLASS x y z a_1..a_17`` per line (raw coordinates, soft labels).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from iag.constants import AFFORDANCES, OBJECTS
from iag.errors import FileFormatError
from iag.data.io.sources import Source, decode_text, read_bytes, source_name


DEFAULT_CLOUD_BYTES = 500_000_000
PIAD_TOKENS = 2 + 3 + len(AFFORDANCES)  # SHAPE_ID CLASS x y z a_1..a_17


class PiadCloud(NamedTuple):
    """One PIAD point file as stored: raw coordinates and soft labels."""

    points: np.ndarray  # [N, 3] float32, as in the file (not normalised)
    labels: np.ndarray  # [N, 17] float32, columns in AFFORDANCES order
    shape_id: str
    object_class: str


def read_piad_points(source: Source, *, name: str | None = None) -> PiadCloud:
    """Read a PIAD point file.

    Args:
        source: a path, or ``(bytes, filename)`` for an upload.
        name: how messages name the file (default: the path or filename).

    Each non-blank line is ``SHAPE_ID CLASS x y z a_1 ... a_17`` (22 tokens);
    ``a_k`` is the soft label of the k-th affordance of
    :data:`iag.constants.AFFORDANCES`, in ``[0, 1]``. All lines must name the
    same shape and the same object class, one of :data:`iag.constants.OBJECTS`.

    Returns:
        :class:`PiadCloud` with ``points [N, 3]`` exactly as in the file and
        ``labels [N, 17]``.

    Raises:
        FileFormatError: naming the file and the 1-based line for a wrong
            token count, a token that is not a number, NaN or infinity, an
            unknown or changing class or shape, a label outside ``[0, 1]``,
            or an empty file.
    """
    where = source_name(source, name)
    text = decode_text(read_bytes(source, where, DEFAULT_CLOUD_BYTES), where)
    return parse_piad_rows(text, where)


def nonblank_rows(text: str) -> tuple[list[list[str]], list[int]]:
    """Whitespace-split rows of the non-blank lines and their 1-based line numbers."""
    rows: list[list[str]] = []
    numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if tokens:
            rows.append(tokens)
            numbers.append(number)
    return rows, numbers


def first_bad_number(rows: list[list[str]], numbers: list[int], start: int, stop: int) -> tuple[int, str]:
    """Line number and token of the first token in ``row[start:stop]`` that is not a number."""
    for tokens, number in zip(rows, numbers):
        for token in tokens[start:stop]:
            try:
                float(token)
            except ValueError:
                return number, token
    raise AssertionError("no bad token found")  # only called after numpy failed


def parse_piad_rows(text: str, where: str) -> PiadCloud:
    rows, numbers = nonblank_rows(text)
    if not rows:
        raise FileFormatError(where, f"is empty, expected lines of {PIAD_TOKENS} tokens (SHAPE_ID CLASS x y z a_1..a_17)")
    counts = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    wrong = np.flatnonzero(counts != PIAD_TOKENS)
    if wrong.size:
        i = int(wrong[0])
        raise FileFormatError(
            where,
            f"expected {PIAD_TOKENS} space-separated tokens (SHAPE_ID CLASS x y z and "
            f"{len(AFFORDANCES)} labels), got {counts[i]}",
            line=numbers[i],
        )
    flat = [token for tokens in rows for token in tokens[2:]]
    try:
        values = np.array(flat, dtype=np.float64).reshape(len(rows), PIAD_TOKENS - 2)
    except ValueError:
        number, token = first_bad_number(rows, numbers, 2, PIAD_TOKENS)
        raise FileFormatError(where, f"{token!r} is not a number (expected x y z and 17 labels)", line=number) from None
    finite = finite_float32(values)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise FileFormatError(where, "NaN or infinite value (or one beyond float32 range), expected finite numbers", line=numbers[i])
    shape_id, object_class = rows[0][0], rows[0][1]
    for tokens, number in zip(rows, numbers):
        if tokens[0] != shape_id:
            raise FileFormatError(where, f"shape {tokens[0]!r} differs from {shape_id!r} of the first line", line=number)
        if tokens[1] != object_class:
            raise FileFormatError(where, f"class {tokens[1]!r} differs from {object_class!r} of the first line", line=number)
    if object_class not in OBJECTS:
        raise FileFormatError(
            where, f"unknown object class {object_class!r}, expected one of {', '.join(OBJECTS)}", line=numbers[0]
        )
    labels = values[:, 3:]
    # A little slack: labels were written as float32 by the dataset's tools.
    outside = (labels < -1e-4) | (labels > 1 + 1e-4)
    if outside.any():
        i, k = (int(v) for v in np.argwhere(outside)[0])
        raise FileFormatError(
            where, f"label {AFFORDANCES[k]!r} is {labels[i, k]:g}, expected a value in [0, 1]", line=numbers[i]
        )
    return PiadCloud(
        points=values[:, :3].astype(np.float32),
        labels=labels.astype(np.float32),
        shape_id=shape_id,
        object_class=object_class,
    )


def looks_like_piad(text: str) -> bool:
    """True when the first non-blank line starts with a non-number and has 22 tokens."""
    for line in text.splitlines():
        tokens = line.split()
        if not tokens:
            continue
        try:
            float(tokens[0])
        except ValueError:
            return len(tokens) == PIAD_TOKENS
        return False
    return False


def finite_float32(values: np.ndarray) -> np.ndarray:
    """Per row of ``values [N, K]``: all finite, and still finite as float32 (|v| <= 3.4e38)."""
    if values.dtype.kind != "f":
        return np.ones(values.shape[0], dtype=bool)  # integers never overflow float32
    return (np.abs(values) <= np.finfo(np.float32).max).all(axis=1)  # False for NaN and inf too
