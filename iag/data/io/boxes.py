"""Interaction boxes: LabelMe JSON files, box strings, and the checks against the image.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from iag.errors import FileFormatError, InputError
from iag.data.io.sources import Source, read_bytes, source_name

log = logging.getLogger(__name__)


Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in pixels


# Largest imageWidth / imageHeight a LabelMe file may state (20 megapixels are the most an image may have).
MAX_IMAGE_SIDE = 1_000_000


# LabelMe lets a corner land a little outside the image; that much is clipped.
BOX_TOLERANCE_PX = 5.0


BOX_TOLERANCE_FRACTION = 0.02


class BoxPair(NamedTuple):
    """The boxes of one image, ``x1, y1, x2, y2`` in the image's own pixels."""

    object: Box
    subject: Box | None = None
    image_size: tuple[int, int] | None = None  # (width, height) the boxes were drawn on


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
    where = source_name(source, name)
    data = read_bytes(source, where, 200_000_000)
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
