"""Pictures the explorer shows: the image preview with its boxes, and the matrix phi.

Both are numpy images made on the server (PIL and matplotlib's Agg canvas,
no display needed). matplotlib is imported by the first :class:`SimilarityFigure`
only: importing it costs about 0.35 s, which a tab's first heatmap need not wait for.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from iag.render.colours import OBJECT_COLOUR, SUBJECT_COLOUR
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
    """The cross-similarity phi ``[64, 16]`` as a picture with labelled axes.

    Rows are the 64 sa3 centres of the cloud, columns the 16 object-box
    regions of the image (row-major 4x4). The colours span each matrix's own
    range (the title gives it). The axes are drawn once; each update redraws
    only the matrix, the marks and the title on a copy of that background, so
    it costs a few milliseconds instead of a full figure draw.
    """

    SIZE = (340, 370)  # width, height in pixels

    def __init__(self, width_px: int = SIZE[0], height_px: int = SIZE[1], dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Rectangle

        self.figure = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.axes = self.figure.add_axes((0.17, 0.12, 0.62, 0.8))
        colorbar_axes = self.figure.add_axes((0.83, 0.12, 0.04, 0.8))
        self.picture = self.axes.imshow(
            np.zeros((64, 16)), aspect="auto", cmap="magma", interpolation="nearest", vmin=0.0, vmax=1.0, animated=True
        )
        colorbar = self.figure.colorbar(self.picture, cax=colorbar_axes, ticks=[0.0, 0.5, 1.0])
        colorbar.ax.set_yticklabels(["min", "mid", "max"])
        colorbar_axes.tick_params(labelsize=7)
        self.axes.set_xlabel("object-box cell j (4x4 grid, by rows)", fontsize=8)
        self.axes.set_ylabel("cloud centre i (sa3)", fontsize=8)
        self.axes.set_xticks(range(0, 16, 3))
        self.axes.set_yticks(range(0, 64, 8))
        self.axes.tick_params(labelsize=7)
        self.title = self.axes.set_title("", fontsize=8.5, animated=True)
        style = dict(fill=False, edgecolor="#00c8ff", linewidth=1.6, animated=True)
        self.row_mark = self.axes.add_patch(Rectangle((-0.5, -0.5), 16, 1, **style))
        self.column_mark = self.axes.add_patch(Rectangle((-0.5, -0.5), 1, 64, **style))
        self.canvas.draw()  # animated artists are left out of this background
        self.background = self.canvas.copy_from_bbox(self.figure.bbox)

    def render(self, phi: np.ndarray | None, row: int | None = None, column: int | None = None) -> np.ndarray:
        """``[h, w, 3]`` uint8 of ``phi [64, 16]`` (blank when None) with the chosen row / column outlined."""
        self.canvas.restore_region(self.background)
        if phi is None:
            self.picture.set_data(np.zeros((64, 16)))
            self.title.set_text("phi: no grounding yet")
        else:
            data = np.asarray(phi, dtype=np.float64)
            low, high = float(data.min()), float(data.max())
            self.picture.set_data((data - low) / (high - low) if high > low else np.zeros_like(data))
            self.title.set_text(f"phi: cloud centre vs box cell ({low:.3g} .. {high:.3g})")
        self.axes.draw_artist(self.picture)
        self.axes.draw_artist(self.title)
        if row is not None:
            self.row_mark.set_xy((-0.5, row - 0.5))
            self.axes.draw_artist(self.row_mark)
        if column is not None:
            self.column_mark.set_xy((column - 0.5, -0.5))
            self.axes.draw_artist(self.column_mark)
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()
