"""Training augmentation: renders that vary the way photographs do.

:func:`photometric_jitter` leaves an image's geometry alone (the boxes stay valid): only colours,
sharpness, noise and compression change. Every draw comes from the caller's generator, so an item's
augmentation is reproducible from its seed like the rest of the training pipeline.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter

__all__ = ["photometric_jitter"]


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
