"""Files a browser uploads: checked against size caps, then read by :mod:`iag.data.io`.

Upload names come from the browser; they only ever label things, they are
never opened as paths.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Hashable
from pathlib import PurePath


from iag.errors import InputError
from iag.inference import image_tensor
from iag.data.io import BoxPair, check_boxes, load_image, read_cloud_with_labels, read_labelme_boxes
from iag.data.piad_files import image_affordance, parse_image_name

from explorer.inputs import CloudData, ImageData

__all__ = [
    "read_image_upload", "read_cloud_upload", "read_boxes_upload", "safe_name",
    "MAX_UPLOAD_BYTES", "MAX_UPLOAD_PIXELS", "MAX_UPLOAD_POINTS", "UPLOAD_IMAGE_SUFFIXES", "MESH_SAMPLES",
]

MAX_UPLOAD_BYTES = 20_000_000
MAX_UPLOAD_PIXELS = 20_000_000
MAX_UPLOAD_POINTS = 500_000

UPLOAD_IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".webp")


MESH_SAMPLES = 8192  # points sampled from an uploaded mesh (denser than the network's 2048, for display)


def safe_name(filename: str, limit: int = 60) -> str:
    """A display name for an uploaded file: its last path part, printable, at most ``limit`` characters.

    Upload names come from the browser; they only ever label things, they are
    never opened as paths.
    """
    name = PurePath(str(filename).replace("\\", "/")).name or "upload"
    name = "".join(ch for ch in name if unicodedata.category(ch)[0] not in ("C",))
    name = name.replace("`", "'")
    if len(name) > limit:
        suffix = PurePath(name).suffix  # kept: it picks the upload's format
        suffix = suffix if len(suffix) <= 10 else ""
        name = name[: limit - 3 - len(suffix)] + "..." + suffix
    return name or "upload"


def _check_upload_size(content: bytes, name: str) -> None:
    if not isinstance(content, (bytes, bytearray)):
        raise InputError(f"{name}: expected the uploaded bytes, got {type(content).__name__}")
    if len(content) == 0:
        raise InputError(f"{name}: the file is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InputError(f"{name}: {len(content):,} bytes, more than the {MAX_UPLOAD_BYTES // 1_000_000} MB accepted")


def read_image_upload(content: bytes, filename: str) -> ImageData:
    """Check and decode an uploaded image (JPEG, PNG or WebP; at most 20 MB and 20 megapixels; a larger JPEG,
    such as a phone's 24 or 48 megapixel photo, is decoded at half, a quarter or an eighth of its size).

    Raises:
        InputError / FileFormatError: naming the file and what is wrong.
    """
    name = safe_name(filename)
    _check_upload_size(content, name)
    suffix = PurePath(name).suffix.lower()
    if suffix not in UPLOAD_IMAGE_SUFFIXES:
        accepted = ", ".join(UPLOAD_IMAGE_SUFFIXES)
        raise InputError(f"{name}: expected a JPEG, PNG or WebP image ({accepted}), got {suffix or 'no suffix'}")
    image = load_image((bytes(content), name), max_bytes=MAX_UPLOAD_BYTES, max_pixels=MAX_UPLOAD_PIXELS, name=name,
                       shrink_jpeg=True)
    # A photo named as PIAD names its images (Img_Test_Bag_lift_1.jpg) states its affordance; any other is unknown.
    affordance = image_affordance(name)
    object_class = parse_image_name(name)[0] if affordance is not None else None
    return ImageData(name=name, image=image, tensor=image_tensor(image), source="upload", affordance=affordance,
                     object_class=object_class)


def read_boxes_upload(content: bytes, filename: str, image_size: tuple[int, int]) -> BoxPair:
    """Check and read an uploaded LabelMe JSON (at most 20 MB) of the boxes of a photo of ``image_size``.

    The same reader and checks as a dataset's box files (:func:`iag.data.io.read_labelme_boxes`,
    :func:`iag.data.io.check_boxes`): boxes drawn on a resized copy are scaled, boxes that do not fit are refused.

    Raises:
        InputError / FileFormatError: naming the file and what is wrong.
    """
    name = safe_name(filename)
    _check_upload_size(content, name)
    if PurePath(name).suffix.lower() != ".json":
        raise InputError(f"{name}: expected a LabelMe JSON (.json) with 'object' and 'subject' rectangles")
    boxes = read_labelme_boxes((bytes(content), name), name=name)
    return check_boxes(boxes, image_size, name=f"{name} (boxes of a {image_size[0]}x{image_size[1]} photo)")


def read_cloud_upload(content: bytes, filename: str, key: Hashable) -> CloudData:
    """Check and read an uploaded cloud (any format ``iag-infer`` reads; at most 20 MB and 500k points).

    A PIAD point file keeps its labels, so ground truth can be compared.
    """
    name = safe_name(filename)
    _check_upload_size(content, name)
    loaded = read_cloud_with_labels(
        (bytes(content), name), max_points=MAX_UPLOAD_POINTS, mesh_samples=MESH_SAMPLES, name=name, max_bytes=MAX_UPLOAD_BYTES
    )
    return CloudData(key, name, loaded.points, loaded.labels, loaded.object_class, "upload")
