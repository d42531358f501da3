"""Interaction images: raster formats PIL decodes by itself, with byte and pixel caps checked before decoding.
"""

from __future__ import annotations

import io
import struct
import warnings
from pathlib import Path
from typing import Union

from PIL import Image, ImageOps, UnidentifiedImageError

from iag.errors import FileFormatError
from iag.data.io.sources import read_bytes, source_name


# Raster formats PIL decodes by itself (no Ghostscript or other helper programs).
IMAGE_FORMATS: tuple[str, ...] = ("JPEG", "PNG", "WEBP", "BMP", "GIF", "TIFF", "PPM", "TGA")


def load_image(
    source: Union[str, Path, bytes, tuple[bytes, str]],
    *,
    max_bytes: int = 20_000_000,
    max_pixels: int = 20_000_000,
    name: str | None = None,
    shrink_jpeg: bool = False,
) -> Image.Image:
    """Open an image as RGB, refusing oversized files before decoding them.

    Args:
        source: a path, the file's bytes, or ``(bytes, filename)``.
        max_bytes: largest file accepted.
        max_pixels: largest ``width * height`` accepted; read from the header,
            so an oversized image (a decompression bomb) is never decoded.
        name: how messages name the file.
        shrink_jpeg: a JPEG of more than ``max_pixels`` is decoded at 1/2, 1/4
            or 1/8 of its size, the largest that fits (JPEG's own reduced
            decoding, so it costs no more than ``max_pixels``), instead of
            being refused: a phone photo of 24 or 48 megapixels. Other formats
            over the cap are refused all the same.

    Formats: JPEG, PNG, WebP, BMP, GIF (first frame), TIFF, PPM, TGA. An EXIF
    orientation is applied, so the image comes upright as photo viewers,
    browsers and LabelMe show it (a phone photo is often stored sideways),
    and boxes drawn on it as seen fit; an EXIF block that cannot be read
    leaves the stored pixels as they are. PIAD's photos carry no orientation.

    Raises:
        FileFormatError: not an image, truncated or corrupt, or over a cap.
    """
    where = source_name(source, name)
    data = read_bytes(source, where, max_bytes)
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
    reduction = _jpeg_reduction(image, max_pixels) if shrink_jpeg and width * height > max_pixels else None
    if reduction is not None:
        image.draft("RGB", (-(-width // reduction), -(-height // reduction)))
        width, height = image.size
    if width * height > max_pixels:  # too large, or a JPEG the decoder did not reduce as asked
        raise FileFormatError(where, f"is {width}x{height} = {width * height:,} pixels, more than the {max_pixels:,} accepted")
    if width < 1 or height < 1:
        raise FileFormatError(where, f"has no pixels ({width}x{height})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image.load()
            return _upright(image).convert("RGB")
    except (OSError, SyntaxError, ValueError, struct.error, Image.DecompressionBombError) as exc:
        raise FileFormatError(where, f"is truncated or corrupt ({exc})") from None


def _jpeg_reduction(image: Image.Image, max_pixels: int) -> int | None:
    """The least of JPEG's reduced decodings (2, 4, 8) that brings ``image`` within ``max_pixels``; None for
    another format or when even 1/8 is too large."""
    if image.format != "JPEG":
        return None
    width, height = image.size
    for reduction in (2, 4, 8):
        if -(-width // reduction) * -(-height // reduction) <= max_pixels:
            return reduction
    return None


EXIF_ORIENTATION = 0x0112  # the EXIF tag of how the stored pixels are to be turned for display
_EXIF_ERRORS = (OSError, SyntaxError, ValueError, KeyError, TypeError, struct.error)


def _upright(image: Image.Image) -> Image.Image:
    """``image`` turned as its EXIF orientation says (1, or none: unchanged; unreadable EXIF: unchanged)."""
    try:
        orientation = image.getexif().get(EXIF_ORIENTATION, 1)
    except _EXIF_ERRORS:  # a damaged EXIF block: the pixels are still an image
        return image
    if orientation == 1:
        return image
    try:
        return ImageOps.exif_transpose(image)
    except _EXIF_ERRORS:
        return image
