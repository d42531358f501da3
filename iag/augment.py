"""Training augmentation: renders that vary the way photographs do, clouds that vary the way real shapes do.

:func:`photometric_jitter` leaves an image's geometry alone (the boxes stay valid): only colours,
sharpness, noise and compression change. :func:`shape_augment` stretches a cloud along its axes, takes
out patches of it and shakes its points, keeping each point's label. Every draw comes from the caller's
generator, so an item's augmentation is reproducible from its seed like the rest of the training pipeline.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter

__all__ = ["photometric_jitter", "shape_augment"]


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


def shape_augment(points: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A training cloud as another shape of its kind might come: ``(points [N, 3], index [N])``.

    With ``points[i]`` derived from ``original[index[i]]`` (so labels follow by ``labels[index]``):

    - half of the time, one to three patches taken out (the nearest 3-12% of the points around a random
      point each), their places filled by repeats of the points kept, so N stays;
    - each axis stretched by its own factor, log-uniform in [2/3, 3/2];
    - half of the time, Gaussian noise of sigma 0.005-0.015, clipped at 3 sigma.

    The caller normalises the result again (PIAD normalisation); the input is left unchanged.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    index = np.arange(n)
    if n >= 16 and rng.random() < 0.5:
        dropped = np.zeros(n, dtype=bool)
        for _ in range(int(rng.integers(1, 4))):
            centre = points[int(rng.integers(n))]
            count = int(n * rng.uniform(0.03, 0.12))
            dropped[np.argsort(((points - centre) ** 2).sum(axis=1), kind="stable")[:count]] = True
        kept = np.flatnonzero(~dropped)
        index = np.concatenate([kept, rng.choice(kept, size=n - len(kept), replace=True)])
    out = points[index] * np.exp(rng.uniform(np.log(2 / 3), np.log(3 / 2), size=3))
    if rng.random() < 0.5:
        sigma = rng.uniform(0.005, 0.015)
        out = out + np.clip(rng.normal(0.0, sigma, size=out.shape), -3 * sigma, 3 * sigma)
    return out, index
