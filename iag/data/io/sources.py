"""Where every reader gets its bytes: a path, or an upload given as ``(bytes, filename)``.

An upload's filename only picks the format (by its suffix) and names the
input in messages; it is never opened as a path.
"""

from __future__ import annotations

from pathlib import Path, PurePath
from typing import Union


from iag.errors import FileFormatError, InputError


Source = Union[str, Path, tuple[bytes, str]]


def source_name(source, name: str | None) -> str:
    if name is not None:
        return name
    if isinstance(source, tuple):
        return str(source[1])
    if isinstance(source, (bytes, bytearray)):
        return "<upload>"
    return str(source)


def read_bytes(source, where: str, max_bytes: int) -> bytes:
    """The content of a path or an upload, refusing more than ``max_bytes``."""
    if isinstance(source, tuple):
        if len(source) != 2 or not isinstance(source[0], (bytes, bytearray)):
            raise InputError(f"{where}: an upload must be given as (bytes, filename)")
        data = bytes(source[0])
    elif isinstance(source, (bytes, bytearray)):
        data = bytes(source)
    elif isinstance(source, (str, Path)):
        path = Path(source)
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise FileFormatError(where, "no such file") from None
        except OSError as exc:
            raise FileFormatError(where, f"cannot be read ({exc.strerror or exc})") from None
        if path.is_dir():
            raise FileFormatError(where, "is a folder, expected a file")
        if size > max_bytes:
            raise FileFormatError(where, f"is {size:,} bytes, more than the {max_bytes:,} accepted")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise FileFormatError(where, f"cannot be read ({exc.strerror or exc})") from None
    else:
        raise InputError(f"{where}: expected a path or (bytes, filename), got {type(source).__name__}")
    if len(data) > max_bytes:
        raise FileFormatError(where, f"is {len(data):,} bytes, more than the {max_bytes:,} accepted")
    return data


def source_suffix(source, name: str | None) -> str:
    """The lower-case suffix that picks the format; for uploads from the filename only."""
    if isinstance(source, tuple):
        return PurePath(str(source[1])).suffix.lower()
    if isinstance(source, (bytes, bytearray)):
        return PurePath(name).suffix.lower() if name else ""
    return Path(source).suffix.lower()


def decode_text(data: bytes, where: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(where, f"is not a UTF-8 text file (byte {exc.start})") from None
