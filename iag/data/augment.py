"""Training augmentation: the authors' crop keeping both boxes, mirrors, looser crops, and renders that vary the
way photographs do.

:func:`random_crop_keeping_boxes`, :func:`mirror_with_boxes` and :func:`zoom_out_with_boxes` move the boxes
with the image. :func:`photometric_jitter` leaves an image's geometry alone (the boxes stay valid): only colours,
sharpness, noise and compression change. Every draw comes from the caller's generator, so an item's
augmentation is reproducible from its seed like the rest of the training pipeline.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter

from iag.data.io import BoxPair

__all__ = ["random_crop_keeping_boxes", "mirror_with_boxes", "zoom_out_with_boxes", "ZOOM_OUT_MAX", "photometric_jitter"]


def photometric_jitter(image: Image.Image, rng: np.random.Generator, strength: float = 1.0) -> Image.Image:
    """``image`` (RGB) with random exposure, contrast, saturation, hue, white balance, blur, noise and JPEG.

    Args:
        image: an RGB image of any size.
        rng: the source of every random choice.
        strength: scales every range; 0 returns the image unchanged.

    Returns:
        A new RGB image of the same size.
    """
    if strength <= 0:
        return image.copy()
    s = float(strength)

    def factor(spread: float) -> float:
        return float(np.exp(rng.uniform(-spread, spread) * s))

    out = image.convert("RGB")
    out = ImageEnhance.Brightness(out).enhance(factor(0.35))
    out = ImageEnhance.Contrast(out).enhance(factor(0.35))
    out = ImageEnhance.Color(out).enhance(factor(0.5) if rng.random() > 0.1 * s else 0.0)  # sometimes grey
    pixels = np.asarray(out, dtype=np.float32)
    if rng.random() < 0.5 * s:  # hue: rotate the chroma plane around the grey axis
        pixels = _rotate_hue(pixels, rng.uniform(-0.08, 0.08) * s * 2 * np.pi)
    pixels = pixels * rng.uniform(1 - 0.12 * s, 1 + 0.12 * s, size=3).astype(np.float32)  # white balance
    if rng.random() < 0.4 * s:  # sensor noise
        pixels = pixels + rng.normal(0.0, rng.uniform(2.0, 10.0) * s, size=pixels.shape).astype(np.float32)
    out = Image.fromarray(np.clip(pixels, 0, 255).astype(np.uint8))
    if rng.random() < 0.4 * s:
        out = out.filter(ImageFilter.GaussianBlur(radius=float(rng.uniform(0.3, 1.6) * s)))
    if rng.random() < 0.5 * s:
        buffer = io.BytesIO()
        out.save(buffer, format="JPEG", quality=int(rng.integers(25, 90)))
        buffer.seek(0)
        out = Image.open(buffer).convert("RGB")
    return out


def _rotate_hue(pixels: np.ndarray, angle: float) -> np.ndarray:
    """Rotate ``[H, W, 3]`` RGB values by ``angle`` radians about the (1, 1, 1) axis."""
    axis = np.full(3, 1 / np.sqrt(3), dtype=np.float32)
    cos, sin = np.cos(angle), np.sin(angle)
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=np.float32)
    rotation = cos * np.eye(3, dtype=np.float32) + sin * cross + (1 - cos) * np.outer(axis, axis)
    return pixels @ rotation.T.astype(np.float32)


def random_crop_keeping_boxes(image: Image.Image, boxes: BoxPair, rng: np.random.Generator) -> tuple[Image.Image, BoxPair]:
    """The authors' training crop: random bounds between the image border and the boxes.

    Each crop edge is drawn uniformly among the integer pixel positions from
    the image border to the union of the object and subject boxes (the
    object alone when there is no subject), so both boxes stay whole. The
    boxes are shifted into the crop; resizing to 224 follows in
    :func:`iag.data.io.image_to_tensor` / :func:`iag.data.io.boxes_to_network`.
    (The authors' code also put a missing subject's all-zero box into the
    union, which pinned such crops to the top-left corner; it is left out.)

    Args:
        image: the PIL image.
        boxes: checked boxes (inside the image) in its pixels.
        rng: the generator that picks the bounds.

    Returns:
        ``(cropped image, boxes in the crop's pixels)``.
    """
    width, height = image.size
    union = [boxes.object] + ([boxes.subject] if boxes.subject is not None else [])
    ux1 = min(b[0] for b in union)
    uy1 = min(b[1] for b in union)
    ux2 = max(b[2] for b in union)
    uy2 = max(b[3] for b in union)
    left = int(rng.integers(0, int(np.floor(ux1)) + 1))
    top = int(rng.integers(0, int(np.floor(uy1)) + 1))
    right = int(rng.integers(min(int(np.ceil(ux2)), width), width + 1))
    bottom = int(rng.integers(min(int(np.ceil(uy2)), height), height + 1))
    cropped = image.crop((left, top, right, bottom))
    return cropped, _shifted(boxes, -left, -top, cropped.size)


def _shifted(boxes: BoxPair, dx: float, dy: float, image_size: tuple[int, int]) -> BoxPair:
    """``boxes`` moved by ``(dx, dy)`` pixels, in an image of ``image_size``."""

    def shift(box):
        return None if box is None else (box[0] + dx, box[1] + dy, box[2] + dx, box[3] + dy)

    return BoxPair(object=shift(boxes.object), subject=shift(boxes.subject), image_size=image_size)


def mirror_with_boxes(image: Image.Image, boxes: BoxPair) -> tuple[Image.Image, BoxPair]:
    """``image`` mirrored left to right, and its boxes with it (x -> width - x)."""
    width = image.size[0]

    def mirror(box):
        return None if box is None else (width - box[2], box[1], width - box[0], box[3])

    return (image.transpose(Image.Transpose.FLIP_LEFT_RIGHT),
            BoxPair(object=mirror(boxes.object), subject=mirror(boxes.subject), image_size=image.size))


# How much larger than the image a zoom-out canvas may be, per side length.
ZOOM_OUT_MAX = 1.8


def zoom_out_with_boxes(image: Image.Image, boxes: BoxPair, rng: np.random.Generator) -> tuple[Image.Image, BoxPair]:
    """``image`` placed at a random spot of a larger canvas, its boxes moved with it: a looser crop.

    The canvas is 1 to :data:`ZOOM_OUT_MAX` times the image's size (drawn per side ratio) and
    shows the image itself, stretched over it and strongly blurred, like an out-of-focus
    surround; the scene then fills less of the frame, as in photographs taken from further away.
    """
    width, height = image.size
    scale = float(rng.uniform(1.0, ZOOM_OUT_MAX))
    canvas_size = (max(width, int(round(width * scale))), max(height, int(round(height * scale))))
    left = int(rng.integers(0, canvas_size[0] - width + 1))
    top = int(rng.integers(0, canvas_size[1] - height + 1))
    radius = max(2.0, 0.04 * max(canvas_size))
    rgb = image.convert("RGB")
    canvas = rgb.resize(canvas_size, Image.Resampling.BILINEAR).filter(ImageFilter.GaussianBlur(radius))
    canvas.paste(rgb, (left, top))
    return canvas, _shifted(boxes, left, top, canvas_size)
