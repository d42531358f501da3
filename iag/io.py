"""Readers for everything a user hands the network, and the preprocessing the spec fixes.

Readers (numpy, PIL, trimesh):

- :func:`read_piad_points`: a PIAD point file (``SHAPE_ID CLASS x y z a_1..a_17``).
- :func:`read_labelme_boxes`: a LabelMe JSON with ``object`` / ``subject`` rectangles.
- :func:`parse_box_string`: ``x1,y1,x2,y2[;x1,y1,x2,y2]`` (object, then subject).
- :func:`load_image`: JPEG, PNG, WebP and other raster formats PIL reads
  without outside programs, with byte and pixel caps checked before decoding.
- :func:`read_cloud` / :func:`read_cloud_with_labels`: a PIAD point file,
  ``.xyz``/``.txt`` columns, ``.npy``/``.npz`` arrays, or a mesh / cloud that
  trimesh reads (``.ply .obj .off .stl .glb``; meshes are sampled);
  ``up="z"`` turns a z-up file y-up (:mod:`iag.orientation`).

Every reader takes a path or, for uploads, ``(bytes, filename)``; an upload's
filename only picks the format (by its suffix) and names the input in
messages, it is never opened as a path. Bad input raises
:class:`~iag.errors.FileFormatError` (file and, for text, the 1-based line)
or :class:`~iag.errors.InputError` (boxes, arrays).

Preprocessing (as in the published network's test pipeline):

- :func:`check_box` / :func:`check_boxes`: boxes inside the image, not degenerate.
- :func:`normalize_cloud`: PIAD normalisation (centre on the mean point,
  divide by the largest distance from it).
- :func:`image_to_tensor`: resize to 224x224 (bicubic, no crop), ``ToTensor``,
  ImageNet mean/std.
- :func:`boxes_to_network`: boxes from image pixels to 224-pixel coordinates.
- :func:`resample_cloud` / :func:`spread_to_points`: clouds of other than 2048
  points go to the network as 2048 points and the heatmap comes back to every
  original point.
"""

from __future__ import annotations

import io
import json
import logging
import math
import struct
import warnings
from collections.abc import Sequence
from pathlib import Path, PurePath
from typing import NamedTuple, Union

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError

from iag.constants import AFFORDANCES, IMAGE_SIZE, IMAGENET_MEAN, IMAGENET_STD, NUM_POINTS, OBJECTS
from iag.errors import FileFormatError, IagError, InputError
from iag.ops import farthest_point_sample
from iag.orientation import check_up, to_y_up

__all__ = [
    "Box",
    "BoxPair",
    "PiadCloud",
    "LoadedCloud",
    "CLOUD_SUFFIXES",
    "MESH_SUFFIXES",
    "read_piad_points",
    "read_labelme_boxes",
    "parse_box_string",
    "load_image",
    "read_cloud",
    "read_cloud_with_labels",
    "check_box",
    "check_boxes",
    "normalize_cloud",
    "image_to_tensor",
    "boxes_to_network",
    "resample_cloud",
    "SpreadWeights",
    "spread_weights",
    "spread_to_points",
]

log = logging.getLogger(__name__)

Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in pixels
Source = Union[str, Path, tuple[bytes, str]]

PIAD_TOKENS = 2 + 3 + len(AFFORDANCES)  # SHAPE_ID CLASS x y z a_1..a_17
MESH_SUFFIXES: tuple[str, ...] = (".ply", ".obj", ".off", ".stl", ".glb")
CLOUD_SUFFIXES: tuple[str, ...] = (".txt", ".xyz", ".npy", ".npz", *MESH_SUFFIXES)
# Vertices or faces a mesh may have; checked from the header where it says.
MAX_MESH_ELEMENTS = 5_000_000
DEFAULT_CLOUD_BYTES = 500_000_000
# Raster formats PIL decodes by itself (no Ghostscript or other helper programs).
IMAGE_FORMATS: tuple[str, ...] = ("JPEG", "PNG", "WEBP", "BMP", "GIF", "TIFF", "PPM", "TGA")
# Largest imageWidth / imageHeight a LabelMe file may state (20 megapixels are the most an image may have).
MAX_IMAGE_SIDE = 1_000_000
# LabelMe lets a corner land a little outside the image; that much is clipped.
BOX_TOLERANCE_PX = 5.0
BOX_TOLERANCE_FRACTION = 0.02
# Fine points per chunk when spreading a heatmap, bounds the distance matrix.
SPREAD_CHUNK = 4096


class BoxPair(NamedTuple):
    """The boxes of one image, ``x1, y1, x2, y2`` in the image's own pixels."""

    object: Box
    subject: Box | None = None
    image_size: tuple[int, int] | None = None  # (width, height) the boxes were drawn on


class PiadCloud(NamedTuple):
    """One PIAD point file as stored: raw coordinates and soft labels."""

    points: np.ndarray  # [N, 3] float32, as in the file (not normalised)
    labels: np.ndarray  # [N, 17] float32, columns in AFFORDANCES order
    shape_id: str
    object_class: str


class LoadedCloud(NamedTuple):
    """A cloud from any supported file; labels only when the file is a PIAD point file."""

    points: np.ndarray  # [N, 3] float32
    labels: np.ndarray | None  # [N, 17] float32 or None
    object_class: str | None


# --------------------------------------------------------------------- sources


def _source_name(source, name: str | None) -> str:
    if name is not None:
        return name
    if isinstance(source, tuple):
        return str(source[1])
    if isinstance(source, (bytes, bytearray)):
        return "<upload>"
    return str(source)


def _read_bytes(source, where: str, max_bytes: int) -> bytes:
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


def _suffix(source, name: str | None) -> str:
    """The lower-case suffix that picks the format; for uploads from the filename only."""
    if isinstance(source, tuple):
        return PurePath(str(source[1])).suffix.lower()
    if isinstance(source, (bytes, bytearray)):
        return PurePath(name).suffix.lower() if name else ""
    return Path(source).suffix.lower()


def _decode_text(data: bytes, where: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(where, f"is not a UTF-8 text file (byte {exc.start})") from None


# ------------------------------------------------------------------ PIAD files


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
    where = _source_name(source, name)
    text = _decode_text(_read_bytes(source, where, DEFAULT_CLOUD_BYTES), where)
    return _parse_piad(text, where)


def _nonblank_rows(text: str) -> tuple[list[list[str]], list[int]]:
    """Whitespace-split rows of the non-blank lines and their 1-based line numbers."""
    rows: list[list[str]] = []
    numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if tokens:
            rows.append(tokens)
            numbers.append(number)
    return rows, numbers


def _first_bad_number(rows: list[list[str]], numbers: list[int], start: int, stop: int) -> tuple[int, str]:
    """Line number and token of the first token in ``row[start:stop]`` that is not a number."""
    for tokens, number in zip(rows, numbers):
        for token in tokens[start:stop]:
            try:
                float(token)
            except ValueError:
                return number, token
    raise AssertionError("no bad token found")  # only called after numpy failed


def _parse_piad(text: str, where: str) -> PiadCloud:
    rows, numbers = _nonblank_rows(text)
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
        number, token = _first_bad_number(rows, numbers, 2, PIAD_TOKENS)
        raise FileFormatError(where, f"{token!r} is not a number (expected x y z and 17 labels)", line=number) from None
    finite = _finite_float32(values)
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


def _looks_like_piad(text: str) -> bool:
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


# ---------------------------------------------------------------------- boxes


def read_labelme_boxes(source: Source, *, name: str | None = None) -> BoxPair:
    """Read the ``object`` and ``subject`` rectangles of a LabelMe JSON.

    Args:
        source: a path, or ``(bytes, filename)`` for an upload.
        name: how messages name the file.

    A rectangle's two ``points`` may be any two opposite corners; the box is
    their min / max. ``imageWidth`` / ``imageHeight`` give
    :attr:`BoxPair.image_size` when present. ``imageData`` is ignored, and so
    are shapes with other labels. The subject rectangle is optional.

    Raises:
        FileFormatError: not JSON, no ``shapes`` list, no (or two) ``object``
            rectangles, a rectangle without exactly 2 corner points of finite
            JSON numbers, an ``imageWidth`` / ``imageHeight`` outside
            1..1,000,000.
    """
    where = _source_name(source, name)
    data = _read_bytes(source, where, 200_000_000)
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise FileFormatError(where, f"is not valid JSON ({getattr(exc, 'msg', exc)})", line=line) from None
    except RecursionError:
        raise FileFormatError(where, "is not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list):
        raise FileFormatError(where, "expected a LabelMe JSON object with a 'shapes' list")
    found: dict[str, Box] = {}
    for i, shape in enumerate(doc["shapes"]):
        if not isinstance(shape, dict):
            raise FileFormatError(where, f"shapes[{i}] is not an object")
        label = shape.get("label")
        if label not in ("object", "subject"):
            continue
        field = f"shapes[{i}] ({label})"
        if label in found:
            raise FileFormatError(where, f"{field}: a second {label!r} rectangle, expected at most one")
        kind = shape.get("shape_type", "rectangle")
        if kind != "rectangle":
            raise FileFormatError(where, f"{field}: shape_type {kind!r}, expected 'rectangle'")
        found[label] = _corners_to_box(shape.get("points"), where, field)
    if "object" not in found:
        raise FileFormatError(where, "no rectangle labelled 'object', expected one")
    size = None
    width, height = doc.get("imageWidth"), doc.get("imageHeight")
    if width is not None or height is not None:
        if not all(_is_finite_number(v) and 1 <= v <= MAX_IMAGE_SIDE for v in (width, height)):
            raise FileFormatError(
                where, f"imageWidth/imageHeight {width!r}/{height!r}, expected numbers of pixels in 1..{MAX_IMAGE_SIDE:,}"
            )
        size = (int(width), int(height))
    return BoxPair(object=found["object"], subject=found.get("subject"), image_size=size)


def _corners_to_box(points, where: str, field: str) -> Box:
    if not isinstance(points, list) or len(points) != 2:
        count = len(points) if isinstance(points, list) else type(points).__name__
        raise FileFormatError(where, f"{field}: expected 2 corner points [[x1, y1], [x2, y2]], got {count}")
    # JSON numbers only: a string or a boolean is not a coordinate, even where numpy would convert it.
    if not all(isinstance(c, list) and len(c) == 2 and all(_is_finite_number(v) for v in c) for c in points):
        raise FileFormatError(where, f"{field}: corner points must be pairs of numbers (finite JSON numbers), got {points!r:.80}")
    corners = np.array(points, dtype=np.float64)
    x1, y1 = corners.min(axis=0)
    x2, y2 = corners.max(axis=0)
    return (float(x1), float(y1), float(x2), float(y2))


def _is_finite_number(value) -> bool:
    """True for a JSON number (int or float, not bool) that is finite as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an int beyond float range
        return False


def parse_box_string(text: str) -> BoxPair:
    """Parse ``x1,y1,x2,y2`` or ``x1,y1,x2,y2;x1,y1,x2,y2`` (object, then subject).

    Coordinates are in the image's own pixels. Corners are taken as given
    (a reversed box is caught by :func:`check_box`). ``image_size`` is None.

    Raises:
        InputError: not one or two groups of four finite numbers.
    """
    expected = "expected 'x1,y1,x2,y2' or 'x1,y1,x2,y2;x1,y1,x2,y2' (object, then subject) in image pixels"
    if not isinstance(text, str):
        raise InputError(f"box string: {expected}, got {type(text).__name__}")
    groups = [g for g in text.strip().split(";")]
    if groups and not groups[-1].strip() and len(groups) > 1:
        groups = groups[:-1]  # a trailing ';' is harmless
    if len(groups) not in (1, 2):
        raise InputError(f"box string {text!r}: {expected}, got {len(groups)} boxes")
    boxes: list[Box] = []
    for which, group in zip(("object", "subject"), groups):
        parts = [p.strip() for p in group.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"box string {text!r}: {which} box {group.strip()!r} has a non-number; {expected}") from None
        if len(values) != 4:
            raise InputError(f"box string {text!r}: {which} box has {len(values)} numbers; {expected}")
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"box string {text!r}: {which} box has a NaN or infinite value; {expected}")
        boxes.append((values[0], values[1], values[2], values[3]))
    return BoxPair(object=boxes[0], subject=boxes[1] if len(boxes) > 1 else None)


def check_box(box: Sequence[float], image_size: tuple[int, int], name: str) -> Box:
    """Check a box against its image and return it clipped into the image.

    Args:
        box: ``x1, y1, x2, y2`` in the image's pixels.
        image_size: ``(width, height)`` of the image.
        name: how the message names the box (e.g. ``"object box"``).

    A corner up to ``max(5 px, 2% of the side)`` outside the image is clipped
    onto its border, as LabelMe lets corners slip past the edge; farther out
    is an error.

    Raises:
        InputError: not 4 finite numbers, zero area, ``x2 <= x1`` or
            ``y2 <= y1``, or (partly) outside the image beyond the tolerance.
    """
    try:
        x1, y1, x2, y2 = (float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected 4 numbers x1, y1, x2, y2, got {box!r}") from None
    shown = f"({x1:g}, {y1:g}, {x2:g}, {y2:g})"
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise InputError(f"{name}: {shown} has a NaN or infinite coordinate")
    if x2 <= x1 or y2 <= y1:
        raise InputError(f"{name}: {shown} is degenerate, expected x1 < x2 and y1 < y2 (a box of positive area)")
    width, height = image_size
    tol_x = max(BOX_TOLERANCE_PX, BOX_TOLERANCE_FRACTION * width)
    tol_y = max(BOX_TOLERANCE_PX, BOX_TOLERANCE_FRACTION * height)
    if x1 < -tol_x or y1 < -tol_y or x2 > width + tol_x or y2 > height + tol_y:
        raise InputError(f"{name}: {shown} lies outside the {width}x{height} image")
    clipped = (min(max(x1, 0.0), width), min(max(y1, 0.0), height), min(max(x2, 0.0), width), min(max(y2, 0.0), height))
    if clipped[2] <= clipped[0] or clipped[3] <= clipped[1]:
        raise InputError(f"{name}: {shown} lies outside the {width}x{height} image")
    return clipped


def check_boxes(boxes: BoxPair, image_size: tuple[int, int], name: str = "boxes") -> BoxPair:
    """Fit a :class:`BoxPair` to an image of ``image_size = (width, height)``.

    When the boxes were drawn on an image of another size with the same
    aspect ratio (a resized copy), they are scaled to this one; a different
    aspect ratio is an error. Each box then goes through :func:`check_box`.
    """
    width, height = image_size
    obj, sub = boxes.object, boxes.subject
    if boxes.image_size is not None and tuple(boxes.image_size) != (width, height):
        drawn_w, drawn_h = boxes.image_size
        sx, sy = width / drawn_w, height / drawn_h
        if abs(sx / sy - 1.0) > 0.01:
            raise InputError(
                f"{name}: drawn on a {drawn_w}x{drawn_h} image, this image is {width}x{height} "
                "(expected the same image or a resized copy)"
            )
        log.info("%s: scaling boxes drawn on %dx%d to %dx%d", name, drawn_w, drawn_h, width, height)
        obj = (obj[0] * sx, obj[1] * sy, obj[2] * sx, obj[3] * sy)
        if sub is not None:
            sub = (sub[0] * sx, sub[1] * sy, sub[2] * sx, sub[3] * sy)
    obj = check_box(obj, (width, height), f"{name}: object box")
    if sub is not None:
        sub = check_box(sub, (width, height), f"{name}: subject box")
    return BoxPair(object=obj, subject=sub, image_size=(width, height))


# --------------------------------------------------------------------- images


def load_image(
    source: Union[str, Path, bytes, tuple[bytes, str]],
    *,
    max_bytes: int = 20_000_000,
    max_pixels: int = 20_000_000,
    name: str | None = None,
) -> Image.Image:
    """Open an image as RGB, refusing oversized files before decoding them.

    Args:
        source: a path, the file's bytes, or ``(bytes, filename)``.
        max_bytes: largest file accepted.
        max_pixels: largest ``width * height`` accepted; read from the header,
            so an oversized image (a decompression bomb) is never decoded.
        name: how messages name the file.

    Formats: JPEG, PNG, WebP, BMP, GIF (first frame), TIFF, PPM, TGA. EXIF
    orientation is not applied (the published pipeline did not either, and
    LabelMe boxes refer to the stored pixels).

    Raises:
        FileFormatError: not an image, truncated or corrupt, or over a cap.
    """
    where = _source_name(source, name)
    data = _read_bytes(source, where, max_bytes)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data), formats=IMAGE_FORMATS)
    except Image.DecompressionBombError:
        raise FileFormatError(where, f"has more than the {max_pixels:,} pixels accepted") from None
    except UnidentifiedImageError:
        raise FileFormatError(where, "is not an image that can be read (expected JPEG, PNG, WebP, ...)") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise FileFormatError(where, f"is not an image that can be read (JPEG, PNG, WebP, ...): {exc}") from None
    width, height = image.size
    if width * height > max_pixels:
        raise FileFormatError(where, f"is {width}x{height} = {width * height:,} pixels, more than the {max_pixels:,} accepted")
    if width < 1 or height < 1:
        raise FileFormatError(where, f"has no pixels ({width}x{height})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image.load()
            return image.convert("RGB")
    except (OSError, SyntaxError, ValueError, struct.error, Image.DecompressionBombError) as exc:
        raise FileFormatError(where, f"is truncated or corrupt ({exc})") from None


# --------------------------------------------------------------------- clouds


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
            ``(x, y, z) -> (x, z, -y)`` (:func:`iag.orientation.to_y_up`),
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
    where = _source_name(source, name)
    suffix = _suffix(source, name)
    if suffix not in CLOUD_SUFFIXES:
        raise FileFormatError(where, f"unknown cloud format {suffix or '(no suffix)'!r}, expected one of {' '.join(CLOUD_SUFFIXES)}")
    data = _read_bytes(source, where, max_bytes)
    labels = None
    object_class = None
    if suffix in (".txt", ".xyz"):
        text = _decode_text(data, where)
        if _looks_like_piad(text):
            piad = _parse_piad(text, where)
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
    rows, numbers = _nonblank_rows(text)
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
        number, token = _first_bad_number(rows, numbers, 0, 3)
        raise FileFormatError(where, f"{token!r} is not a number (expected x y z)", line=number) from None
    finite = _finite_float32(values)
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
    finite = _finite_float32(points)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise FileFormatError(where, f"point {i} has a NaN or infinite coordinate (or one beyond float32 range)")
    return np.ascontiguousarray(points, dtype=np.float32)


def _finite_float32(values: np.ndarray) -> np.ndarray:
    """Per row of ``values [N, K]``: all finite, and still finite as float32 (|v| <= 3.4e38)."""
    if values.dtype.kind != "f":
        return np.ones(values.shape[0], dtype=bool)  # integers never overflow float32
    return (np.abs(values) <= np.finfo(np.float32).max).all(axis=1)  # False for NaN and inf too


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


# -------------------------------------------------------------- preprocessing


def normalize_cloud(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """PIAD normalisation: centre on the mean point, divide by the largest distance from it.

    Args:
        points: ``[N, 3]`` raw coordinates.

    Returns:
        ``(normalised [N, 3] float32, centre [3] float64, scale)`` with
        ``normalised = (points - centre) / scale``: mean zero and largest
        norm one. Computed in float64.

    Raises:
        InputError: not ``[N, 3]`` with N >= 3, NaN / infinity, or all points equal.
    """
    array = _as_cloud(points, "points")
    centre = array.mean(axis=0)
    centred = array - centre
    scale = float(np.sqrt((centred * centred).sum(axis=1)).max())
    if not scale > 0:
        raise InputError("points: all points coincide, cannot normalise a cloud of zero extent")
    return (centred / scale).astype(np.float32), centre, scale


def _as_cloud(points, name: str) -> np.ndarray:
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape [N, 3], got {list(array.shape)}")
    if array.dtype.kind not in "iuf":
        raise InputError(f"{name}: expected numbers, got {array.dtype}")
    if array.shape[0] < 3:
        raise InputError(f"{name}: has {array.shape[0]} points, expected at least 3")
    array = array.astype(np.float64)
    if not np.isfinite(array).all():
        raise InputError(f"{name}: has NaN or infinite coordinates")
    return array


def image_to_tensor(image: Image.Image) -> torch.Tensor:
    """The network's image input ``[3, 224, 224]`` float32.

    Resized to 224x224 with PIL's bicubic filter, the default of
    ``Image.resize`` that the published pipeline calls (no crop, aspect ratio
    not kept), scaled to ``[0, 1]``
    (``ToTensor``), then normalised with the ImageNet mean / std.
    """
    if not isinstance(image, Image.Image):
        raise InputError(f"image: expected a PIL image, got {type(image).__name__}")
    resized = image.convert("RGB").resize((IMAGE_SIZE, IMAGE_SIZE), Image.BICUBIC)
    pixels = torch.from_numpy(np.array(resized, dtype=np.uint8)).permute(2, 0, 1).float().div(255)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
    return (pixels - mean) / std


def boxes_to_network(boxes: BoxPair, image_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Boxes in 224-pixel coordinates: ``(sub [4], obj [4])`` float32.

    ``x`` scales by ``224 / width`` and ``y`` by ``224 / height`` of
    ``image_size = (width, height)``, matching the resize of
    :func:`image_to_tensor`. A missing subject box is all zeros. The boxes
    should already have passed :func:`check_boxes`.
    """
    width, height = image_size
    if not (width > 0 and height > 0):
        raise InputError(f"image_size: expected a positive (width, height), got {image_size!r}")
    scale = torch.tensor([IMAGE_SIZE / width, IMAGE_SIZE / height] * 2, dtype=torch.float64)
    obj = (torch.tensor(boxes.object, dtype=torch.float64) * scale).float()
    if boxes.subject is None:
        sub = torch.zeros(4, dtype=torch.float32)
    else:
        sub = (torch.tensor(boxes.subject, dtype=torch.float64) * scale).float()
    return sub, obj


def resample_cloud(points: np.ndarray, n: int = NUM_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Bring a cloud of N points to the ``n`` points the network takes.

    Args:
        points: ``[N, 3]``, N >= 1 (normalise first, see :func:`normalize_cloud`).
        n: points wanted (2048 for the published network).

    Returns:
        ``(sampled [n, 3], index [n] int64)`` with ``sampled = points[index]``.

    - ``N == n``: the cloud as it is (``index = 0..n-1``).
    - ``N > n``: ``n`` points by farthest point sampling starting from point 0
      (deterministic: the same cloud always gives the same points), kept in
      their original order.
    - ``N < n``: every point once, in order, then repeated cyclically
      (``index[i] = i mod N``), so each point appears ``n // N`` or
      ``n // N + 1`` times and the density stays even.

    :func:`spread_to_points` takes a heatmap over the ``n`` points back to all N.
    """
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1:
        raise InputError(f"points: expected an array of shape [N, 3] with N >= 1, got {list(array.shape)}")
    if not isinstance(n, int) or n < 1:
        raise InputError(f"n: expected a positive int, got {n!r}")
    count = array.shape[0]
    if count == n:
        index = np.arange(n, dtype=np.int64)
    elif count > n:
        xyz = torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))[None]
        index = np.sort(farthest_point_sample(xyz, n)[0].numpy())
    else:
        index = np.arange(n, dtype=np.int64) % count
    return array[index], index


class SpreadWeights(NamedTuple):
    """How each original point reads its value off the sampled points (see :func:`spread_weights`)."""

    index: np.ndarray  # [N, 3] int64, indices into the sampled points
    weight: np.ndarray  # [N, 3] float32, summing to 1 per point


def spread_weights(sampled: np.ndarray, points: np.ndarray) -> SpreadWeights:
    """The 3-NN inverse-distance weights that :func:`spread_to_points` applies.

    Args:
        sampled: ``[n, 3]`` the sampled points (from :func:`resample_cloud`).
        points: ``[N, 3]`` the original points, in the same coordinates.

    Each point gets its 3 nearest sampled points with weights
    ``1 / (d^2 + 1e-8)`` normalised to sum 1 (the network's own feature
    propagation rule). A point that coincides with a sampled point gets that
    point alone (weights ``1, 0, 0``; the lowest sampled index when several
    coincide). Computed once per cloud, the weights re-spread any heatmap by
    a gather.
    """
    sampled_np = np.asarray(sampled, dtype=np.float32)
    points_np = np.asarray(points, dtype=np.float32)
    if sampled_np.ndim != 2 or sampled_np.shape[1] != 3 or sampled_np.shape[0] < 1:
        raise InputError(f"sampled: expected an array of shape [n, 3], got {list(sampled_np.shape)}")
    if points_np.ndim != 2 or points_np.shape[1] != 3:
        raise InputError(f"points: expected an array of shape [N, 3], got {list(points_np.shape)}")
    count = sampled_np.shape[0]
    k = min(3, count)
    # Candidates from a matmul on unit-scaled coordinates (fast, relative error
    # ~1e-7); the weights and the coincidence test then use exact differences.
    centre = sampled_np.mean(axis=0, dtype=np.float64)
    extent = float(np.abs(sampled_np - centre).max()) or 1.0
    coarse = torch.from_numpy(sampled_np)
    coarse_unit = torch.from_numpy(((sampled_np - centre) / extent).astype(np.float32))
    coarse_sq = (coarse_unit * coarse_unit).sum(dim=1)
    index_out = np.zeros((points_np.shape[0], 3), dtype=np.int64)
    weight_out = np.zeros((points_np.shape[0], 3), dtype=np.float32)
    for start in range(0, points_np.shape[0], SPREAD_CHUNK):
        chunk = points_np[start : start + SPREAD_CHUNK]
        fine = torch.from_numpy(chunk)
        fine_unit = torch.from_numpy(((chunk - centre) / extent).astype(np.float32))
        # |f - c|^2 up to the per-row constant |f|^2, which does not change the order.
        approx = torch.addmm(coarse_sq[None, :], fine_unit, coarse_unit.T, alpha=-2)
        index = torch.topk(approx, k, dim=1, largest=False, sorted=True).indices  # [M, k]
        diff = fine[:, None, :] - coarse[index]
        d2 = (diff * diff).sum(dim=-1)
        weight = 1.0 / (d2 + 1e-8)
        weight = weight / weight.sum(dim=1, keepdim=True)
        hit = d2 == 0
        exact = hit.any(dim=1)
        hit_index = torch.where(hit, index, count).min(dim=1).values
        index = torch.where(exact[:, None], torch.cat([hit_index[:, None], index[:, 1:]], dim=1), index)
        one_hot = torch.zeros_like(weight)
        one_hot[:, 0] = 1.0
        weight = torch.where(exact[:, None], one_hot, weight)
        stop = start + chunk.shape[0]
        index_out[start:stop, :k] = index.numpy()
        weight_out[start:stop, :k] = weight.numpy()
    return SpreadWeights(index_out, weight_out)


def spread_to_points(
    values: np.ndarray,
    sampled: np.ndarray,
    points: np.ndarray,
    *,
    weights: SpreadWeights | None = None,
) -> np.ndarray:
    """Carry per-point values from the sampled cloud back to every original point.

    Args:
        values: ``[n]`` values on the sampled points (e.g. the heatmap).
        sampled: ``[n, 3]`` the sampled points (from :func:`resample_cloud`).
        points: ``[N, 3]`` the original points, in the same coordinates.
        weights: :func:`spread_weights` of ``sampled`` and ``points``, when
            already computed (they depend on the cloud only, not the values).

    Returns:
        ``[N]`` float32: for each point, the inverse-squared-distance weighted
        mean over its 3 nearest sampled points, weights ``1 / (d^2 + 1e-8)``
        normalised to sum 1 (the network's own feature propagation rule). A
        point that coincides with a sampled point takes that point's value
        exactly, so values on the sampled points come back unchanged, and a
        constant heatmap stays constant (to float32 rounding).
    """
    values_np = np.asarray(values, dtype=np.float32)
    count = np.asarray(sampled).shape[0]
    if values_np.shape != (count,):
        raise InputError(f"values: expected shape [{count}] (one per sampled point), got {list(values_np.shape)}")
    if weights is None:
        weights = spread_weights(sampled, points)
    elif weights.index.shape[0] != np.asarray(points).shape[0]:
        raise InputError(f"weights: made for {weights.index.shape[0]} points, not {np.asarray(points).shape[0]}")
    return (values_np[weights.index] * weights.weight).sum(axis=1, dtype=np.float32)
