"""Reading the published PIAD-C files (Python pickles) without running their code.

A pickle is a program: ``pickle.load`` calls whatever importable function the
file names, so a hostile file can run anything. :func:`load_restricted_pickle`
admits only what arrays and plain containers need (numpy's array, dtype and
scalar rebuilders; ``set``, ``frozenset`` and the latin-1 encoder protocol 2
writes bytes with; every other plain value has its own opcode) and refuses any other global before it is imported or called,
then checks that every array it rebuilt holds numbers, not Python objects.

:func:`read_piad_c_file` reads one ``KIND_LEVEL.pkl`` of PIAD-C as GEAL's
public loader does: a list of records with ``point`` ``[N, 3]``, ``mask``
``[N]``, ``class`` and ``affordance``. Generating the corruptions from PIAD
itself (:mod:`iag.data.corrupt_pointcloud_c`, ``iag-eval --corrupt-suite``) is the
main path; this reader is for checking against the published files.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from iag.errors import FileFormatError

__all__ = ["ALLOWED_GLOBALS", "load_restricted_pickle", "PiadCRecord", "read_piad_c_file"]

# (module, name) pairs a pickle of numpy arrays and plain containers refers to.
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset({
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),  # protocol 5 arrays
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("_codecs", "encode"),  # bytes in protocol 2 (text to latin-1 bytes)
})
_PYTHON2_MODULES = {"__builtin__": "builtins"}  # what protocols 0-2 call builtins
MAX_BYTES = 4 << 30  # a PIAD-C file is a few hundred MB


class _ArraysOnlyUnpickler(pickle.Unpickler):
    def __init__(self, handle, path: Path):
        super().__init__(handle)
        self._path = path

    def find_class(self, module: str, name: str) -> Any:
        if (_PYTHON2_MODULES.get(module, module), name) in ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise FileFormatError(
            self._path, f"refused: the pickle asks for {module}.{name}; only numpy arrays and plain containers are read"
        )

    def persistent_load(self, pid: Any) -> Any:
        raise FileFormatError(self._path, "refused: the pickle refers to a persistent object; only arrays and plain containers are read")


def _check_values(value: Any, path: Path, depth: int = 0) -> None:
    """Refuse object arrays and anything but arrays, numbers, strings, bytes, None and containers of them."""
    if depth > 100:
        raise FileFormatError(path, "refused: containers nested deeper than 100 levels")
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise FileFormatError(path, f"refused: an array of dtype {value.dtype} holds Python objects")
        return
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes, bytearray, np.generic)):
        return
    if isinstance(value, dict):
        for key, item in value.items():
            _check_values(key, path, depth + 1)
            _check_values(item, path, depth + 1)
        return
    if isinstance(value, (list, tuple, set, frozenset)):
        for item in value:
            _check_values(item, path, depth + 1)
        return
    raise FileFormatError(path, f"refused: the pickle holds a {type(value).__name__}")


def load_restricted_pickle(path: str | Path) -> Any:
    """Unpickle ``path`` admitting numpy arrays (of numbers) and plain containers only.

    Returns:
        The unpickled value: dicts, lists, tuples, sets, strings, numbers,
        None and numeric numpy arrays / scalars.

    Raises:
        FileFormatError: missing, unreadable, larger than 4 GiB, malformed,
            or asking for anything else (its code is never run); the message
            names the file and what it asked for.
    """
    path = Path(path).expanduser()
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise FileFormatError(path, f"{size} bytes, larger than the {MAX_BYTES} a PIAD-C file needs")
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise FileFormatError(path, "is a folder, expected a .pkl file") from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot read ({exc.strerror or exc})") from None
    try:
        value = _ArraysOnlyUnpickler(io.BytesIO(data), path).load()
    except FileFormatError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            ImportError, MemoryError) as exc:
        raise FileFormatError(path, f"not a readable pickle ({type(exc).__name__}: {exc})") from None
    _check_values(value, path)
    return value


class PiadCRecord(NamedTuple):
    """One pair of a PIAD-C file."""

    points: np.ndarray  # [N, 3] float32, the corrupted cloud as published
    mask: np.ndarray  # [N] float32 ground truth of the pair's affordance
    object_class: str
    affordance: str


def read_piad_c_file(path: str | Path) -> list[PiadCRecord]:
    """The records of one PIAD-C ``KIND_LEVEL.pkl`` (through :func:`load_restricted_pickle`).

    Raises:
        FileFormatError: refused or malformed; the message names the file
            and the record.
    """
    path = Path(path).expanduser()
    value = load_restricted_pickle(path)
    if not isinstance(value, (list, tuple)):
        raise FileFormatError(path, f"expected a list of records, got a {type(value).__name__}")
    records = []
    for i, item in enumerate(value):
        where = f"record {i}"
        if not isinstance(item, dict):
            raise FileFormatError(path, f"{where}: expected a dict, got a {type(item).__name__}")
        missing = [key for key in ("point", "mask", "class", "affordance") if key not in item]
        if missing:
            raise FileFormatError(path, f"{where}: missing key(s) {missing}")
        points = np.asarray(item["point"])
        mask = np.asarray(item["mask"]).reshape(-1)
        if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "fiu":
            raise FileFormatError(path, f"{where}: point must be a numeric [N, 3] array, got {list(points.shape)} {points.dtype}")
        if mask.shape[0] != points.shape[0] or mask.dtype.kind not in "fiub":
            raise FileFormatError(path, f"{where}: mask must be numeric with one value per point ({points.shape[0]}), "
                                        f"got {list(mask.shape)} {mask.dtype}")
        if not isinstance(item["class"], str) or not isinstance(item["affordance"], str):
            raise FileFormatError(path, f"{where}: class and affordance must be strings")
        records.append(PiadCRecord(points.astype(np.float32), mask.astype(np.float32), item["class"], item["affordance"]))
    return records
