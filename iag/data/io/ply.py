"""The one PLY writer: points with colours and per-point properties, binary little-endian.

``iag-infer --out x.ply`` and the explorer's Export both write through
:func:`point_ply_bytes`, so their files share one header layout that any
PLY reader (trimesh, MeshLab, CloudCompare) opens.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import numpy as np

from iag.errors import InputError

__all__ = ["point_ply_bytes"]

# numpy dtype -> PLY property type
_PLY_TYPES = {np.dtype("<f4"): "float", np.dtype("<i4"): "int", np.dtype("u1"): "uchar"}


def _one_line(text: str) -> str:
    """``text`` with control characters (a newline would end the header line) as spaces."""
    return re.sub(r"[\x00-\x1f\x7f]+", " ", str(text))


def point_ply_bytes(
    points: np.ndarray,
    colours: np.ndarray,
    properties: Mapping[str, tuple[np.ndarray, str]] | None = None,
    comments: Sequence[str] = (),
) -> bytes:
    """A binary little-endian PLY of ``points [N, 3]`` (stored as float32) coloured ``colours [N, 3]`` uint8.

    Args:
        properties: more vertex properties after ``red green blue``, in order,
            as ``name -> (values [N], kind)`` with ``kind`` one of ``"float"``,
            ``"int"`` or ``"uchar"``.
        comments: header comment lines (control characters become spaces;
            non-ASCII characters become ``?``).
    """
    xyz = np.asarray(points)
    rgb = np.asarray(colours)
    count = xyz.shape[0] if xyz.ndim == 2 else -1
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"points: expected shape [N, 3], got {list(xyz.shape)}")
    if rgb.shape != (count, 3):
        raise InputError(f"colours: expected shape [{count}, 3], got {list(rgb.shape)}")
    kinds = {kind: dtype for dtype, kind in _PLY_TYPES.items()}
    extra = dict(properties or {})
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    for name, (values, kind) in extra.items():
        if kind not in kinds:
            raise InputError(f"property {name}: kind {kind!r}, expected one of {', '.join(kinds)}")
        if np.shape(values) != (count,):
            raise InputError(f"property {name}: expected shape [{count}], got {list(np.shape(values))}")
        fields.append((name, kinds[kind].str))
    vertex = np.empty(count, dtype=fields)
    vertex["x"], vertex["y"], vertex["z"] = (xyz[:, i].astype(np.float32) for i in range(3))
    vertex["red"], vertex["green"], vertex["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    for name, (values, _) in extra.items():
        vertex[name] = values
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {_one_line(c)}" for c in comments]
    lines.append(f"element vertex {count}")
    lines += [f"property {_PLY_TYPES[np.dtype(dtype)]} {name}" for name, dtype in fields]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii", errors="replace") + vertex.tobytes()
