"""Pictures the explorer shows: the image preview with its boxes, and the matrix phi.

Both are numpy images made on the server with PIL (no display, and no
matplotlib: importing it would cost a tab's first heatmap about 0.35 s and
the process 30 MB).
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from iag.render.colours import OBJECT_COLOUR, SUBJECT_COLOUR, colour_map
from iag.inference import object_regions  # the regions phi's columns stand for: the library's door owns them

__all__ = [
    "SUBJECT_COLOR",
    "OBJECT_COLOR",
    "REGION_COLOR",
    "SELECTED_COLOR",
    "object_regions",
    "region_of_pixel",
    "preview_image",
    "region_close_up",
    "SimilarityFigure",
]

SUBJECT_COLOR = SUBJECT_COLOUR  # yellow, as the paper draws the subject box (the exports' colour too)
OBJECT_COLOR = OBJECT_COLOUR  # red, the object box
REGION_COLOR = (255, 255, 255)
SELECTED_COLOR = (0, 200, 255)


def region_of_pixel(regions: np.ndarray, x: float, y: float) -> int | None:
    """The index of the region holding pixel ``(x, y)``, or None outside all of them."""
    inside = (regions[:, 0] <= x) & (x <= regions[:, 2]) & (regions[:, 1] <= y) & (y <= regions[:, 3])
    hits = np.flatnonzero(inside)
    return int(hits[0]) if hits.size else None


def preview_image(
    image: Image.Image,
    subject: tuple[float, float, float, float] | None,
    object_box: tuple[float, float, float, float] | None,
    *,
    max_size: int = 480,
    regions: np.ndarray | None = None,
    region_weights: np.ndarray | None = None,
    selected_region: int | None = None,
) -> np.ndarray:
    """``[h, w, 3]`` uint8: ``image`` scaled to ``max_size`` on its longer side, with both boxes drawn.

    Args:
        image: the RGB image the boxes refer to.
        subject / object_box: ``x1, y1, x2, y2`` in the image's pixels, or None.
        regions: ``[16, 4]`` bins to outline (see :func:`object_regions`).
        region_weights: ``[16]`` in [0, 1] to shade the bins with (a row of phi).
        selected_region: a bin to outline in the selection colour.
    """
    scale = max_size / max(image.width, image.height)
    size = (max(1, round(image.width * scale)), max(1, round(image.height * scale)))
    canvas = image.convert("RGB").resize(size, Image.BILINEAR) if size != image.size else image.convert("RGB").copy()
    line = max(2, round(max(size) / 160))
    if regions is not None and region_weights is not None:
        shade = Image.new("RGBA", size, (0, 0, 0, 0))
        shade_draw = ImageDraw.Draw(shade)
        for box, weight in zip(regions, np.clip(region_weights, 0.0, 1.0)):
            shade_draw.rectangle(list(box * scale), fill=SELECTED_COLOR + (int(15 + 125 * weight),))
        canvas = Image.alpha_composite(canvas.convert("RGBA"), shade).convert("RGB")
    draw = ImageDraw.Draw(canvas)
    if regions is not None:
        for box in regions:
            draw.rectangle(list(box * scale), outline=REGION_COLOR, width=1)
    font = ImageFont.load_default(size=max(11, round(max(size) / 32)))
    for box, colour, label in ((subject, SUBJECT_COLOR, "subject"), (object_box, OBJECT_COLOR, "object")):
        if box is None:
            continue
        x1, y1, x2, y2 = (v * scale for v in box)
        draw.rectangle([x1, y1, x2, y2], outline=colour, width=line)
        text_y = y1 - font.size - 3 if y1 - font.size - 3 >= 0 else y1 + line + 1
        draw.text((x1 + line + 1, text_y), label, fill=colour, font=font, stroke_width=1, stroke_fill=(0, 0, 0))
    if regions is not None and selected_region is not None:
        draw.rectangle(list(regions[selected_region] * scale), outline=SELECTED_COLOR, width=line + 1)
    return np.asarray(canvas)


def region_close_up(
    image: Image.Image,
    object_box: tuple[float, float, float, float],
    *,
    size: int = 320,
    region_weights: np.ndarray | None = None,
    selected_region: int | None = None,
) -> np.ndarray:
    """``[h, w, 3]`` uint8: the object box's neighbourhood enlarged to ``size``, its 4x4 regions drawn."""
    regions = object_regions(object_box, image.size)
    x1, y1 = regions[:, 0].min(), regions[:, 1].min()
    x2, y2 = regions[:, 2].max(), regions[:, 3].max()
    margin = 0.12 * max(x2 - x1, y2 - y1)
    left, top = max(0.0, x1 - margin), max(0.0, y1 - margin)
    right, bottom = min(float(image.width), x2 + margin), min(float(image.height), y2 + margin)
    crop = image.crop((int(left), int(top), int(np.ceil(right)), int(np.ceil(bottom))))
    scale = size / max(crop.width, crop.height)
    crop = crop.resize((max(1, round(crop.width * scale)), max(1, round(crop.height * scale))), Image.BILINEAR)
    shift = np.array([int(left), int(top)] * 2, dtype=np.float64)
    moved = (regions - shift) * scale
    box = tuple((np.asarray(object_box, dtype=np.float64) - shift) * scale)
    return preview_image(
        crop, None, box, max_size=size, regions=moved, region_weights=region_weights, selected_region=selected_region
    )


class SimilarityFigure:
    """The cross-similarity phi ``[64, 16]`` as a picture with labelled axes, drawn with PIL.

    Rows are the 64 sa3 centres of the cloud, columns the 16 object-box
    regions of the image (row-major 4x4), in the paper's grey-red (each
    matrix's own range: the title gives it). The axes, ticks and colour bar
    are drawn once; each update pastes the matrix, the marks and the title
    on a copy of that background (about a millisecond).
    """

    SIZE = (340, 330)  # width, height in pixels
    CELL = (13, 4)  # a column's width, a row's height
    ORIGIN = (52, 34)  # the matrix's top left corner
    INK = (40, 40, 40)

    def __init__(self):
        self._font = ImageFont.load_default(size=10)
        self._title_font = ImageFont.load_default(size=11)
        background = Image.new("RGB", self.SIZE, (255, 255, 255))
        draw = ImageDraw.Draw(background)
        (x0, y0), (x1, y1) = self.ORIGIN, self._corner()
        draw.rectangle([x0 - 1, y0 - 1, x1, y1], outline=self.INK)
        for j in range(0, 16, 3):
            x = x0 + j * self.CELL[0] + self.CELL[0] // 2
            draw.line([x, y1, x, y1 + 3], fill=self.INK)
            draw.text((x, y1 + 5), str(j), fill=self.INK, font=self._font, anchor="mt")
        for i in range(0, 64, 8):
            y = y0 + i * self.CELL[1] + self.CELL[1] // 2
            draw.line([x0 - 4, y, x0 - 1, y], fill=self.INK)
            draw.text((x0 - 6, y), str(i), fill=self.INK, font=self._font, anchor="rm")
        draw.text(((x0 + x1) // 2, y1 + 20), "object-box cell j (4x4 grid, by rows)", fill=self.INK, font=self._font,
                  anchor="mt")
        label = Image.new("RGB", (y1 - y0, 14), (255, 255, 255))
        ImageDraw.Draw(label).text(((y1 - y0) // 2, 7), "cloud centre i (sa3)", fill=self.INK, font=self._font, anchor="mm")
        background.paste(label.rotate(90, expand=True), (6, y0))
        bar_x = x1 + 18
        ramp = np.linspace(1.0, 0.0, y1 - y0)
        bar = np.repeat(colour_map(ramp)[:, None, :], 10, axis=1)
        background.paste(Image.fromarray(bar), (bar_x, y0))
        draw.rectangle([bar_x - 1, y0 - 1, bar_x + 10, y1], outline=self.INK)
        for text, y in (("max", y0), ("mid", (y0 + y1) // 2), ("min", y1 - 1)):
            draw.text((bar_x + 14, y), text, fill=self.INK, font=self._font, anchor="lm")
        self._background = background

    def _corner(self) -> tuple[int, int]:
        return (self.ORIGIN[0] + 16 * self.CELL[0], self.ORIGIN[1] + 64 * self.CELL[1])

    def render(self, phi: np.ndarray | None, row: int | None = None, column: int | None = None) -> np.ndarray:
        """``[h, w, 3]`` uint8 of ``phi [64, 16]`` (blank when None) with the chosen row / column outlined."""
        canvas = self._background.copy()
        draw = ImageDraw.Draw(canvas)
        (x0, y0), (x1, y1) = self.ORIGIN, self._corner()
        if phi is None:
            title = "phi: no grounding yet"
            canvas.paste(Image.new("RGB", (x1 - x0, y1 - y0), tuple(int(c) for c in colour_map(np.zeros(1))[0])), (x0, y0))
        else:
            data = np.asarray(phi, dtype=np.float64)
            low, high = float(data.min()), float(data.max())
            unit = (data - low) / (high - low) if high > low else np.zeros_like(data)
            cells = colour_map(unit.reshape(-1)).reshape(64, 16, 3)
            pixels = np.repeat(np.repeat(cells, self.CELL[1], axis=0), self.CELL[0], axis=1)
            canvas.paste(Image.fromarray(pixels), (x0, y0))
            title = f"phi: cloud centre vs box cell ({low:.3g} .. {high:.3g})"
        draw.text((self.SIZE[0] // 2, 8), title, fill=self.INK, font=self._title_font, anchor="mt")
        if row is not None:
            y = y0 + row * self.CELL[1]
            draw.rectangle([x0 - 1, y - 1, x1, y + self.CELL[1]], outline=SELECTED_COLOR, width=2)
        if column is not None:
            x = x0 + column * self.CELL[0]
            draw.rectangle([x - 1, y0 - 1, x + self.CELL[0], y1], outline=SELECTED_COLOR, width=2)
        return np.asarray(canvas)
