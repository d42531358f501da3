"""An interaction image with its subject box in yellow and its object box in red.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from iag.render.colours import OBJECT_COLOUR, SUBJECT_COLOUR
from iag.errors import InputError
from iag.data.io import BoxPair
from iag.render.clouds import check_size


def _as_pil(image, name: str = "image") -> Image.Image:
    if isinstance(image, Image.Image):
        return image.convert("RGB")
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4) and array.dtype == np.uint8:
        return Image.fromarray(array[:, :, :3], "RGB")
    raise InputError(f"{name}: expected a PIL image or an RGB array [H, W, 3] uint8, got {type(image).__name__} {list(array.shape)}")


def image_with_boxes(
    image,
    boxes: BoxPair | None = None,
    *,
    size: int | Sequence[int] | None = None,
    line_width: int | None = None,
) -> np.ndarray:
    """The image as RGB ``[H, W, 3]`` uint8 with the subject box in yellow and the object box in red.

    Args:
        image: a PIL image or an RGB array ``[H, W, 3]`` uint8.
        boxes: a :class:`~iag.data.io.BoxPair` in the image's own pixels (None: no boxes).
        size: fit the result within this many pixels (an int: the longer
            side; or ``(width, height)``), keeping the aspect ratio; boxes
            scale with it.
        line_width: box outline in pixels of the result; None: about 1/100
            of the longer side, at least 2.
    """
    pil = _as_pil(image)
    factor = 1.0
    if size is not None:
        if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
            box_w = box_h = int(size)
        else:
            box_w, box_h = check_size(size)
        if box_w < 1 or box_h < 1:
            raise InputError(f"size: expected positive pixels, got {size!r}")
        factor = min(box_w / pil.width, box_h / pil.height)
        new = (max(1, round(pil.width * factor)), max(1, round(pil.height * factor)))
        pil = pil.resize(new, Image.BILINEAR)
    if boxes is not None:
        if not isinstance(boxes, BoxPair):
            raise InputError(f"boxes: expected an iag.data.io.BoxPair, got {type(boxes).__name__}")
        width = line_width or max(2, round(max(pil.size) / 100))
        draw = ImageDraw.Draw(pil)
        # Object last, so it stays visible where the boxes overlap.
        for box, colour in ((boxes.subject, SUBJECT_COLOUR), (boxes.object, OBJECT_COLOUR)):
            if box is None:
                continue
            x1, y1, x2, y2 = (float(c) * factor for c in box)
            draw.rectangle([x1, y1, x2, y2], outline=colour, width=width)
    return np.asarray(pil, dtype=np.uint8).copy()
