"""The explorer's colour-map menu and colour bar; the colours themselves come from :mod:`iag.colours`.

``"grey-red"`` is the paper's: grey (190, 190, 190) at 0 to red (255, 0, 0)
at 1, linear in RGB (as ``iag-infer`` writes its ``.ply`` and the paper-style
exports draw it). ``"viridis"`` is perceptually uniform and readable for
colour-blind viewers.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from iag.colours import HEATMAP_HIGH, HEATMAP_LOW, canonical_cmap, colour_map, mask_colours

__all__ = ["COLORMAPS", "GREY", "RED", "heat_colors", "mask_colors", "colorbar_image"]

COLORMAPS: tuple[str, ...] = ("grey-red", "viridis")  # the menu's names (iag.colours knows "grey-red" as "paper")
GREY = np.array(HEATMAP_LOW, dtype=np.float64)
RED = np.array(HEATMAP_HIGH, dtype=np.float64)
GREY.setflags(write=False)
RED.setflags(write=False)


def _check_map(colormap: str) -> None:
    if colormap not in COLORMAPS:
        raise ValueError(f"colormap: {colormap!r}, expected one of {', '.join(COLORMAPS)}")


def heat_colors(values: np.ndarray, colormap: str = "grey-red") -> np.ndarray:
    """``[N, 3]`` uint8 colours of ``values [N]`` (clipped to [0, 1]) in ``colormap`` (:func:`iag.colours.colour_map`)."""
    _check_map(colormap)
    return colour_map(values, canonical_cmap(colormap))


def mask_colors(values: np.ndarray, threshold: float, colormap: str = "grey-red") -> np.ndarray:
    """``[N, 3]`` uint8: the map's top colour where ``values >= threshold``, its bottom colour elsewhere."""
    _check_map(colormap)
    return mask_colours(values, threshold, canonical_cmap(colormap))


def colorbar_image(colormap: str, *, threshold: float | None = None, width: int = 300, height: int = 46) -> np.ndarray:
    """``[height, width, 3]`` uint8: the map from 0 to 1 with ticks, and the threshold when given."""
    _check_map(colormap)
    margin = 12
    bar_top, bar_bottom = 4, 22
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    ramp = heat_colors(np.linspace(0.0, 1.0, width - 2 * margin), colormap)
    strip = np.repeat(ramp[None], bar_bottom - bar_top, axis=0)
    canvas.paste(Image.fromarray(strip), (margin, bar_top))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=12)
    for value in (0.0, 0.25, 0.5, 0.75, 1.0):
        x = margin + value * (width - 2 * margin - 1)
        draw.line([(x, bar_bottom), (x, bar_bottom + 4)], fill=(60, 60, 60))
        label = f"{value:g}"
        text_width = draw.textlength(label, font=font)
        draw.text((min(max(x - text_width / 2, 0), width - text_width), bar_bottom + 6), label, fill=(40, 40, 40), font=font)
    if threshold is not None:
        x = margin + float(np.clip(threshold, 0.0, 1.0)) * (width - 2 * margin - 1)
        draw.rectangle([x - 1, bar_top - 3, x + 1, bar_bottom + 2], fill=(0, 0, 0))
    return np.asarray(canvas)
