"""Point clouds from any supported file: PIAD point files, ``.xyz``/``.txt`` columns,
``.npy``/``.npz`` arrays, and meshes or clouds trimesh reads (meshes are sampled);
``up="z"`` turns a z-up file y-up (:mod:`iag.data.orientation`).
"""

from __future__ import annotations

import io
import json
import math
import struct
from typing import NamedTuple

import numpy as np

from iag.constants import NUM_POINTS
from iag.errors import FileFormatError, IagError, InputError
from iag.data.io.piad_points import (
    DEFAULT_CLOUD_BYTES,
    finite_float32,
    first_bad_number,
    looks_like_piad,
    nonblank_rows,
    parse_piad_rows,
)
from iag.data.io.sources import Source, decode_text, read_bytes, source_name, source_suffix
from iag.data.orientation import check_up, to_y_up


MESH_SUFFIXES: tuple[str, ...] = (".ply", ".obj", ".off", ".stl", ".glb")


CLOUD_SUFFIXES: tuple[str, ...] = (".txt", ".xyz", ".npy", ".npz", *MESH_SUFFIXES)


# Vertices or faces a mesh may have; checked from the header where it says.
MAX_MESH_ELEMENTS = 5_000_000


class LoadedCloud(NamedTuple):
    """A cloud from any supported file; labels only when the file is a PIAD point file."""

    points: np.ndarray  # [N, 3] float32
    labels: np.ndarray | None  # [N, 17] float32 or None
    object_class: str | None


def read_cloud(
    source: Source,
    *,
    max_points: int = 500_000,
    mesh_samples: int = NUM_POINTS,
    seed: int = 0,
    name: str | None = None,
    max_bytes: int = DEFAULT_CLOUD_BYTES,
    up: str = "y",
) -> np.ndarray:
    """Read the points ``[N, 3]`` (float32) of any supported cloud or mesh file.

    See :func:`read_cloud_with_labels`, which also returns a PIAD file's labels.
    """
    return read_cloud_with_labels(
        source, max_points=max_points, mesh_samples=mesh_samples, seed=seed, name=name, max_bytes=max_bytes, up=up
    ).points


def read_cloud_with_labels(
    source: Source,
    *,
    max_points: int = 500_000,
    mesh_samples: int = NUM_POINTS,
    seed: int = 0,
    name: str | None = None,
    max_bytes: int = DEFAULT_CLOUD_BYTES,
    up: str = "y",
) -> LoadedCloud:
    """Read a point cloud, keeping its labels when it is a PIAD point file.

    Args:
        source: a path, or ``(bytes, filename)`` for an upload (the filename's
            suffix picks the format; it is never opened).
        max_points: most points accepted in a cloud.
        mesh_samples: points sampled from a mesh's surface.
        seed: seed of the mesh sampling, so a mesh always gives the same cloud.
        name: how messages name the file.
        max_bytes: largest file accepted.
        up: the file's up axis, ``"y"`` (PIAD's, the default) or ``"z"``
            (most robotics and CAD tools); a z-up cloud is turned y-up by
            ``(x, y, z) -> (x, z, -y)`` (:func:`iag.data.orientation.to_y_up`),
            exactly, before anything else sees it.

    Formats, by suffix:

    - ``.txt``: a PIAD point file (labels kept) or numeric columns like ``.xyz``.
    - ``.xyz``: one point per line, 3 or more numeric columns separated by
      spaces or commas, the first three used; blank and ``#`` lines skipped.
    - ``.npy``: an array ``[N, 3]``, ``[3, N]`` or ``[N, >3]`` (first three
      columns); a leading axis of size 1 is dropped.
    - ``.npz``: the array ``points``, or the only array in the file; one
      that would unpack to more than ``max_bytes`` is refused from its header.
    - ``.ply .obj .off .stl .glb`` through trimesh: a mesh with faces is
      sampled area-weighted to ``mesh_samples`` points with ``seed``; a cloud
      (vertices only) is taken as it is. A GLB scene's parts are placed by
      their transforms and joined. Meshes with more than 5,000,000 vertices
      or faces are refused from the header before loading (PLY, OFF, STL,
      OBJ, GLB).

    Returns:
        :class:`LoadedCloud`: ``points [N, 3]`` float32 in the file's own
        units (not normalised), y-up, ``labels [N, 17]`` or None, the PIAD
        class or None.

    Raises:
        FileFormatError: unknown suffix, unreadable or malformed file, a mesh
            too large, fewer than 3 or more than ``max_points`` points, NaN or
            infinite coordinates.
        InputError: ``up`` is not ``"y"`` or ``"z"``.
    """
    up = check_up(up)
    where = source_name(source, name)
    suffix = source_suffix(source, name)
    if suffix not in CLOUD_SUFFIXES:
        raise FileFormatError(where, f"unknown cloud format {suffix or '(no suffix)'!r}, expected one of {' '.join(CLOUD_SUFFIXES)}")
    data = read_bytes(source, where, max_bytes)
    labels = None
    object_class = None
    if suffix in (".txt", ".xyz"):
        text = decode_text(data, where)
        if looks_like_piad(text):
            piad = parse_piad_rows(text, where)
            points, labels, object_class = piad.points, piad.labels, piad.object_class
        else:
            points = _parse_columns(text, where)
    elif suffix == ".npy":
        points = _points_from_array(_load_npy(data, where), where)
    elif suffix == ".npz":
        points = _points_from_array(_load_npz(data, where, max_bytes), where)
    else:
        points = _load_mesh(data, suffix, where, mesh_samples=mesh_samples, seed=seed, max_points=max_points)
    points = to_y_up(_check_points(points, where, max_points), up)
    return LoadedCloud(points=points, labels=labels, object_class=object_class)


def _parse_columns(text: str, where: str) -> np.ndarray:
    """``[N, 3]`` from lines of 3 or more numbers (spaces or commas); ``#`` lines skipped."""
    if "," in text:
        text = text.replace(",", " ")
    rows, numbers = nonblank_rows(text)
    keep = [(r, n) for r, n in zip(rows, numbers) if not r[0].startswith("#")]
    if not keep:
        raise FileFormatError(where, "has no points, expected lines 'x y z'")
    rows = [r for r, _ in keep]
    numbers = [n for _, n in keep]
    width = len(rows[0])
    if width < 3:
        raise FileFormatError(where, f"expected at least 3 numbers per line (x y z), got {width}", line=numbers[0])
    for tokens, number in zip(rows, numbers):
        if len(tokens) != width:
            raise FileFormatError(where, f"expected {width} columns as on the first line, got {len(tokens)}", line=number)
    flat = [token for tokens in rows for token in tokens[:3]]
    try:
        values = np.array(flat, dtype=np.float64).reshape(len(rows), 3)
    except ValueError:
        number, token = first_bad_number(rows, numbers, 0, 3)
        raise FileFormatError(where, f"{token!r} is not a number (expected x y z)", line=number) from None
    finite = finite_float32(values)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise FileFormatError(where, "NaN or infinite coordinate (or one beyond float32 range), expected finite numbers", line=numbers[i])
    return values


def _load_npy(data: bytes, where: str) -> np.ndarray:
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as exc:  # numpy raises ValueError, OSError, EOFError... for bad files
        raise FileFormatError(where, f"is not a readable .npy array ({exc})") from None
    if not isinstance(array, np.ndarray):
        raise FileFormatError(where, "is not a .npy array")
    return array


def _load_npz(data: bytes, where: str, max_bytes: int) -> np.ndarray:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            keys = list(archive.keys())
            key = "points" if "points" in keys else (keys[0] if len(keys) == 1 else None)
            if key is not None:
                _check_npz_member(archive, key, where, max_bytes)
                return archive[key]
    except FileFormatError:
        raise
    except Exception as exc:  # zipfile / numpy errors for a bad archive
        raise FileFormatError(where, f"is not a readable .npz archive ({exc})") from None
    raise FileFormatError(where, f"expected an array named 'points' or a single array, found {keys or 'none'}")


def _check_npz_member(archive, key: str, where: str, max_bytes: int) -> None:
    """Refuse, from its header, an array that would unpack to more than ``max_bytes``.

    The members are compressed: zeros shrink about 1000 times, so a small
    upload could otherwise unpack to gigabytes.
    """
    with archive.zip.open(f"{key}.npy") as member:
        version = np.lib.format.read_magic(member)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(member)
    size = math.prod(shape) * dtype.itemsize
    if size > max_bytes:
        raise FileFormatError(where, f"array {key!r} would unpack to {size:,} bytes, more than the {max_bytes:,} accepted")


def _points_from_array(array: np.ndarray, where: str) -> np.ndarray:
    """Interpret an array as ``[N, 3]``; see :func:`read_cloud_with_labels`."""
    if array.dtype.kind not in "iuf":
        raise FileFormatError(where, f"array of {array.dtype}, expected numbers")
    if array.ndim == 3 and array.shape[0] == 1:
        array = array[0]
    if array.ndim != 2:
        raise FileFormatError(where, f"array of shape {list(array.shape)}, expected [N, 3] or [3, N]")
    if array.shape[1] == 3:
        return array
    if array.shape[0] == 3:
        return array.T
    if array.shape[1] > 3:
        return array[:, :3]
    raise FileFormatError(where, f"array of shape {list(array.shape)}, expected [N, 3] or [3, N]")


def _check_points(points: np.ndarray, where: str, max_points: int) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FileFormatError(where, f"holds points of shape {list(points.shape)}, expected [N, 3]")
    count = points.shape[0]
    if count < 3:
        raise FileFormatError(where, f"has {count} points, expected at least 3")
    if count > max_points:
        raise FileFormatError(where, f"has {count:,} points, more than the {max_points:,} accepted")
    finite = finite_float32(points)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise FileFormatError(where, f"point {i} has a NaN or infinite coordinate (or one beyond float32 range)")
    return np.ascontiguousarray(points, dtype=np.float32)


def _mesh_counts(data: bytes, suffix: str) -> tuple[int, int] | None:
    """``(vertices, faces)`` as the file's header states them, or None if it does not say."""
    try:
        if suffix == ".ply":
            # The whole header, however long: comments must not push the counts out of sight.
            end = data.find(b"end_header")
            if end < 0:
                return None
            vertices = faces = 0
            for line in data[:end].decode("ascii", "replace").splitlines():
                parts = line.split()
                if len(parts) == 3 and parts[0] == "element":
                    if parts[1] == "vertex":
                        vertices = int(parts[2])
                    elif parts[1] == "face":
                        faces = int(parts[2])
            return vertices, faces
        if suffix == ".off":
            # The first two numbers after the keyword, past any number of comment lines.
            tokens: list[str] = []
            for line in io.BytesIO(data):
                tokens.extend(line.split(b"#", 1)[0].decode("ascii", "replace").split())
                if tokens and tokens[0].upper().endswith("OFF"):  # 'OFF', 'COFF', 'NOFF', ...
                    tokens = tokens[1:]
                if len(tokens) >= 2:
                    return int(tokens[0]), int(tokens[1])
            return None
        if suffix == ".stl":
            if len(data) >= 84:
                (triangles,) = struct.unpack("<I", data[80:84])
                if len(data) == 84 + 50 * triangles:  # binary STL
                    return 3 * triangles, triangles
            return data.count(b"vertex"), data.count(b"facet normal")
        if suffix == ".obj":
            return data.count(b"\nv "), data.count(b"\nf ")
        if suffix == ".glb":
            if data[:4] != b"glTF" or len(data) < 20:
                return None
            (length,) = struct.unpack("<I", data[12:16])
            doc = json.loads(data[20 : 20 + length])
            accessors = doc.get("accessors", [])
            vertices = faces = 0
            for mesh in doc.get("meshes", []):
                for primitive in mesh.get("primitives", []):
                    position = primitive.get("attributes", {}).get("POSITION")
                    if position is not None:
                        vertices += int(accessors[position]["count"])
                    if primitive.get("indices") is not None:
                        faces += int(accessors[primitive["indices"]]["count"]) // 3
            return vertices, faces
    except (ValueError, IndexError, KeyError, TypeError, struct.error):
        return None  # trimesh will report what is wrong with the file
    return None


def _load_mesh(data: bytes, suffix: str, where: str, *, mesh_samples: int, seed: int, max_points: int) -> np.ndarray:
    import trimesh  # noqa: PLC0415  (trimesh is slow to import; only meshes need it)

    counts = _mesh_counts(data, suffix)
    if counts is not None:
        vertices, faces = counts
        if max(vertices, faces) > MAX_MESH_ELEMENTS:
            raise FileFormatError(
                where,
                f"has {vertices:,} vertices and {faces:,} faces, more than the {MAX_MESH_ELEMENTS:,} accepted",
            )
    try:
        # trimesh computes normals while loading; NaN vertices are reported below, not as numpy warnings.
        with np.errstate(all="ignore"):
            loaded = trimesh.load(io.BytesIO(data), file_type=suffix[1:], process=False)
        return _mesh_points(loaded, where, mesh_samples=mesh_samples, seed=seed)
    except IagError:
        raise
    except Exception as exc:  # trimesh raises many types for malformed files, some only when a property is read
        raise FileFormatError(where, f"is not a readable {suffix} file ({exc})") from None


def _mesh_points(loaded, where: str, *, mesh_samples: int, seed: int) -> np.ndarray:
    """Points of what trimesh loaded: a mesh's surface sampled, or a cloud's vertices as they are."""
    import trimesh  # noqa: PLC0415

    parts = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [g for g in parts if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if meshes:
        for part in meshes:
            # trimesh checks neither until a property is computed from them.
            if part.faces.min() < 0 or part.faces.max() >= len(part.vertices):
                raise FileFormatError(where, f"a face refers to a vertex that does not exist (the mesh has {len(part.vertices):,})")
            if not np.isfinite(part.vertices).all():
                raise FileFormatError(where, "has a NaN or infinite vertex coordinate")
        mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
        if not mesh.area > 0:
            raise FileFormatError(where, "mesh has zero surface area, nothing to sample")
        if mesh_samples < 3:
            raise InputError(f"mesh_samples: expected at least 3, got {mesh_samples}")
        samples, _ = trimesh.sample.sample_surface(mesh, mesh_samples, seed=seed)
        return np.asarray(samples, dtype=np.float64)
    clouds = [np.asarray(g.vertices, dtype=np.float64) for g in parts if hasattr(g, "vertices")]
    if not clouds:
        raise FileFormatError(where, "holds no vertices")
    if any(c.ndim != 2 or c.shape[1] != 3 for c in clouds):
        raise FileFormatError(where, f"holds vertices of shape {[list(c.shape) for c in clouds]}, expected [N, 3]")
    return np.concatenate(clouds, axis=0)
