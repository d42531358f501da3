"""The explorer's colour-map menu and colour bar; the colours and the bar's pixels come from :mod:`iag.render.colours`.

``"grey-red"`` is the paper's: grey (190, 190, 190) at 0 to red (255, 0, 0)
at 1, linear in RGB (as ``iag-infer`` writes its ``.ply`` and the paper-style
exports draw it). ``"viridis"`` is perceptually uniform and readable for
colour-blind viewers.
"""

from __future__ import annotations

import numpy as np

from iag.render.colours import HEATMAP_HIGH, HEATMAP_LOW, canonical_cmap, colour_bar_image, colour_map, mask_colours

__all__ = ["COLORMAPS", "GREY", "RED", "heat_colors", "mask_colors", "colorbar_image"]

COLORMAPS: tuple[str, ...] = ("grey-red", "viridis")  # the menu's names (iag.render.colours knows "grey-red" as "paper")
GREY = np.array(HEATMAP_LOW, dtype=np.float64)
RED = np.array(HEATMAP_HIGH, dtype=np.float64)
GREY.setflags(write=False)
RED.setflags(write=False)


def _check_map(colormap: str) -> None:
    if colormap not in COLORMAPS:
        raise ValueError(f"colormap: {colormap!r}, expected one of {', '.join(COLORMAPS)}")


def heat_colors(values: np.ndarray, colormap: str = "grey-red") -> np.ndarray:
    """``[N, 3]`` uint8 colours of ``values [N]`` (clipped to [0, 1]) in ``colormap`` (:func:`iag.render.colours.colour_map`)."""
    _check_map(colormap)
    return colour_map(values, canonical_cmap(colormap))


def mask_colors(values: np.ndarray, threshold: float, colormap: str = "grey-red") -> np.ndarray:
    """``[N, 3]`` uint8: the map's top colour where ``values >= threshold``, its bottom colour elsewhere."""
    _check_map(colormap)
    return mask_colours(values, threshold, canonical_cmap(colormap))


def colorbar_image(colormap: str, *, threshold: float | None = None, width: int = 300, height: int = 46) -> np.ndarray:
    """``[height, width, 3]`` uint8: the map from 0 to 1 with ticks, and the threshold when given (:func:`iag.render.colours.colour_bar_image`)."""
    _check_map(colormap)
    return colour_bar_image(canonical_cmap(colormap), threshold=threshold, width=width, height=height)
