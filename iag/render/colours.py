"""The one home of the project's colours: heatmap colour maps and the box colours.

Renders (:mod:`iag.render`), ``iag-infer``'s coloured ``.ply`` and the
explorer all colour through here, so a figure exported from the explorer and
the browser's view show the same colours.

- ``"paper"`` (the explorer calls it ``"grey-red"``, an alias): grey
  :data:`HEATMAP_LOW` ``(190, 190, 190)`` at 0 to red :data:`HEATMAP_HIGH`
  ``(255, 0, 0)`` at 1, linear in RGB, rounded to the nearest integer.
- ``"viridis"``: matplotlib's, perceptually uniform and readable for
  colour-blind viewers.
- Boxes: the subject in yellow :data:`SUBJECT_COLOUR`, the object in red
  :data:`OBJECT_COLOUR`, as in the paper's figures.
- :func:`colour_bar_image`: a map's colour bar as pixels (the explorer's
  sidebar, the interactive pages' ``colorbar.png``).
"""

from __future__ import annotations

import numpy as np

from iag.errors import InputError

__all__ = [
    "CMAPS",
    "CMAP_ALIASES",
    "COLOUR_BAR_MARGIN",
    "HEATMAP_LOW",
    "HEATMAP_HIGH",
    "SUBJECT_COLOUR",
    "OBJECT_COLOUR",
    "canonical_cmap",
    "colour_bar_image",
    "colour_map",
    "mask_colours",
    "matplotlib_cmap",
]

CMAPS: tuple[str, ...] = ("paper", "viridis")
CMAP_ALIASES: dict[str, str] = {"grey-red": "paper"}  # the explorer's name for the paper's map
HEATMAP_LOW = (190, 190, 190)  # grey, heatmap 0
HEATMAP_HIGH = (255, 0, 0)  # red, heatmap 1
SUBJECT_COLOUR = (255, 255, 0)
OBJECT_COLOUR = (255, 0, 0)


def canonical_cmap(cmap: str) -> str:
    """``cmap`` as one of :data:`CMAPS` (aliases resolved).

    Raises:
        InputError: an unknown name.
    """
    name = CMAP_ALIASES.get(cmap, cmap)
    if name not in CMAPS:
        known = ", ".join(CMAPS + tuple(CMAP_ALIASES))
        raise InputError(f"cmap: {cmap!r}, expected one of {known}")
    return name


def colour_map(values, cmap: str = "paper", *, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """RGB colours ``[N, 3]`` uint8 of values ``[N]``, clipped to ``[vmin, vmax]`` (NaN counts as ``vmin``).

    ``"paper"``: ``round((1 - v) * (190, 190, 190) + v * (255, 0, 0))`` for the
    value ``v`` scaled to [0, 1]; ``"viridis"``: matplotlib's viridis, rounded.
    """
    name = canonical_cmap(cmap)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1:
        raise InputError(f"values: expected shape [N], got {list(v.shape)}")
    if not vmax > vmin:
        raise InputError(f"vmin, vmax: expected vmin < vmax, got {vmin}, {vmax}")
    v = np.clip((np.nan_to_num(v, nan=vmin) - vmin) / (vmax - vmin), 0.0, 1.0)
    if name == "paper":
        rgb = (1.0 - v)[:, None] * np.array(HEATMAP_LOW, float) + v[:, None] * np.array(HEATMAP_HIGH, float)
        return np.rint(rgb).astype(np.uint8)
    from matplotlib import colormaps

    return np.rint(colormaps["viridis"](v)[:, :3] * 255).astype(np.uint8)


def mask_colours(values, threshold: float, cmap: str = "paper") -> np.ndarray:
    """``[N, 3]`` uint8: the map's top colour where ``values >= threshold``, its bottom colour elsewhere."""
    on = np.asarray(values, dtype=np.float64) >= threshold
    return colour_map(on.astype(np.float64), cmap)


def matplotlib_cmap(cmap: str):
    """The map as a matplotlib colour map, for colour bars drawn by matplotlib."""
    from matplotlib import colormaps
    from matplotlib.colors import LinearSegmentedColormap

    if canonical_cmap(cmap) == "paper":
        low, high = (np.array(c) / 255.0 for c in (HEATMAP_LOW, HEATMAP_HIGH))
        return LinearSegmentedColormap.from_list("iag_paper", [low, high])
    return colormaps["viridis"]


COLOUR_BAR_MARGIN = 12  # pixels left and right of the ramp, room for the end labels


def colour_bar_image(cmap: str = "paper", *, ticks=(0.0, 0.25, 0.5, 0.75, 1.0), threshold: float | None = None,
                     width: int = 300, height: int = 46) -> np.ndarray:
    """``[height, width, 3]`` uint8: the map from 0 to 1 on white, labelled ticks, a black mark at ``threshold``.

    The ramp spans columns ``COLOUR_BAR_MARGIN .. width - COLOUR_BAR_MARGIN - 1``
    (value 0 at the first, 1 at the last, colours of :func:`colour_map`) and
    rows 4..21; ticks and their labels sit below it.

    Raises:
        InputError: an unknown map, or a bar too small to draw.
    """
    from PIL import Image, ImageDraw, ImageFont

    name = canonical_cmap(cmap)
    if width < 2 * COLOUR_BAR_MARGIN + 2 or height < 24:
        raise InputError(f"colour bar: {width}x{height} pixels, expected at least {2 * COLOUR_BAR_MARGIN + 2}x24")
    bar_top, bar_bottom = 4, 22
    span = width - 2 * COLOUR_BAR_MARGIN
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    ramp = colour_map(np.linspace(0.0, 1.0, span), name)
    canvas.paste(Image.fromarray(np.repeat(ramp[None], bar_bottom - bar_top, axis=0)), (COLOUR_BAR_MARGIN, bar_top))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=12)
    for value in ticks:
        x = COLOUR_BAR_MARGIN + float(value) * (span - 1)
        draw.line([(x, bar_bottom), (x, bar_bottom + 4)], fill=(60, 60, 60))
        label = f"{value:g}"
        text_width = draw.textlength(label, font=font)
        draw.text((min(max(x - text_width / 2, 0), width - text_width), bar_bottom + 6), label, fill=(40, 40, 40), font=font)
    if threshold is not None:
        x = COLOUR_BAR_MARGIN + float(np.clip(threshold, 0.0, 1.0)) * (span - 1)
        draw.rectangle([x - 1, bar_top - 3, x + 1, bar_bottom + 2], fill=(0, 0, 0))
    return np.asarray(canvas)
