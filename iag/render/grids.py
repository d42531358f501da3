"""Panels (clouds, images, arrays) in rows and columns with titles and a shared colour bar,
as a matplotlib :class:`~matplotlib.figure.Figure` (no pyplot, so no global figure state).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Union

import numpy as np
from PIL import Image

from iag.render.colours import matplotlib_cmap as _matplotlib_cmap
from iag.errors import InputError
from iag.data.io import BoxPair
from iag.render.clouds import DEFAULT_VIEW, cloud_geometry, render_with_geometry, colour_rgb, Colour
from iag.render.images import image_with_boxes
from iag.render.layout import GridText, draw_colorbar, draw_texts, layout_grid, new_figure, panel_axes


@dataclass(frozen=True)
class CloudPanel:
    """A cloud coloured by per-point values, for :func:`render_grid`."""

    points: np.ndarray  # [N, 3]
    values: np.ndarray | None = None  # [N] in [0, 1] (heatmap or ground truth)
    title: str | None = None
    view: tuple[float, float] | None = None  # None: the grid's view


@dataclass(frozen=True)
class ImagePanel:
    """An interaction image with its boxes, for :func:`render_grid`."""

    image: object  # a PIL image or an RGB array [H, W, 3] uint8
    boxes: BoxPair | None = None
    title: str | None = None


Panel = Union[CloudPanel, ImagePanel, np.ndarray, None]


def _fit(array: np.ndarray, width: int, height: int, background: np.ndarray) -> np.ndarray:
    """``array`` scaled to fit ``width x height`` and centred on the background."""
    h, w = array.shape[:2]
    if (w, h) != (width, height):
        factor = min(width / w, height / h)
        new = (max(1, round(w * factor)), max(1, round(h * factor)))
        array = np.asarray(Image.fromarray(array).resize(new, Image.BILINEAR))
        h, w = array.shape[:2]
    out = np.empty((height, width, 3), dtype=np.uint8)
    out[:] = np.rint(background).astype(np.uint8)
    top, left = (height - h) // 2, (width - w) // 2
    out[top : top + h, left : left + w] = array[:, :, :3]
    return out


def _panel_pixels(panel: Panel, width: int, height: int, options: dict, where: str) -> np.ndarray | None:
    if panel is None:
        return None
    if isinstance(panel, CloudPanel):
        # Rows often show one cloud several times (truth, predictions): its geometry is computed once.
        cache = options["geometries"]
        key = id(panel.points)
        if key not in cache:
            cache[key] = (panel.points, cloud_geometry(panel.points, options["max_points"]))
        return render_with_geometry(
            panel.points,
            panel.values,
            cache[key][1],
            view=panel.view or options["view"],
            size=(width, height),
            cmap=options["cmap"],
            background=options["background"],
            up=options["up"],
            supersample=options["supersample"],
            max_points=options["max_points"],
        )
    if isinstance(panel, ImagePanel):
        array = image_with_boxes(panel.image, panel.boxes, size=(width, height))
        return _fit(array, width, height, options["back"])
    array = np.asarray(panel)
    if array.ndim == 3 and array.shape[2] in (3, 4) and array.dtype == np.uint8:
        return _fit(array, width, height, options["back"])
    raise InputError(f"{where}: expected a CloudPanel, ImagePanel, an RGB array [H, W, 3] uint8 or None, got {type(panel).__name__}")


def _panel_title(panel: Panel) -> str | None:
    return getattr(panel, "title", None)


def render_grid(
    panels: Sequence[Sequence[Panel]],
    *,
    row_titles: Sequence[str | None] | None = None,
    column_titles: Sequence[str] | Mapping[int, Sequence[str]] | None = None,
    colorbar: bool = True,
    colorbar_label: str = "affordance",
    cmap: str = "paper",
    view: Sequence[float] = DEFAULT_VIEW,
    panel_size: int = 240,
    gap: int = 6,
    dpi: int = 100,
    background: Colour = "white",
    up: str = "y",
    supersample: int = 2,
    font_size: float | None = None,
):
    """A figure of ``rows x columns`` panels in the paper's style.

    Args:
        panels: ``panels[r][c]`` is a :class:`CloudPanel`, an
            :class:`ImagePanel`, an RGB array or None (left blank); every row
            has the same number of columns.
        row_titles: one per row (None entries allowed), written rotated on
            the left (e.g. ``"GT"``).
        column_titles: one per column, written above the first row; or a
            mapping ``row -> titles`` to write titles above several rows
            (e.g. above each band of :func:`render_columns`).
        colorbar: a shared colour bar from 0 to 1 on the right.
        colorbar_label: its label.
        cmap: ``"paper"`` or ``"viridis"`` for clouds and the colour bar.
        view: ``(elevation, azimuth)`` of cloud panels without their own view.
        panel_size: each panel's side in pixels of the saved PNG.
        gap: pixels between panels.
        dpi: pixels per inch (a PNG of the figure has exactly the panel geometry above).
        background: the figure's and the panels' background.
        up, supersample: passed to :func:`render_cloud`.
        font_size: in points; None scales with ``panel_size``.

    Panel titles (``CloudPanel.title``, ``ImagePanel.title``) are written
    under their panel. Text is placed by :func:`iag.render.layout.layout_grid`:
    long titles wrap (or give a shared ``(detail)`` to an empty row label) and
    the figure grows to hold them, so no text overlaps another or a panel.
    Returns a :class:`matplotlib.figure.Figure` bound to an Agg canvas; save
    it with :func:`save_figure`.
    """
    rows = [list(row) for row in panels]
    if not rows or not rows[0]:
        raise InputError("panels: expected at least one row with at least one panel")
    n_cols = len(rows[0])
    for r, row in enumerate(rows):
        if len(row) != n_cols:
            raise InputError(f"panels: row {r} has {len(row)} panels, row 0 has {n_cols}; every row needs the same number")
    n_rows = len(rows)
    if row_titles is not None and len(row_titles) != n_rows:
        raise InputError(f"row_titles: {len(row_titles)} titles for {n_rows} rows")
    headers: dict[int, list[str]] = {}
    if isinstance(column_titles, Mapping):
        headers = {int(r): list(t) for r, t in column_titles.items()}
    elif column_titles is not None:
        headers = {0: list(column_titles)}
    for r, titles in headers.items():
        if not 0 <= r < n_rows:
            raise InputError(f"column_titles: row {r} is not one of the {n_rows} rows")
        if len(titles) != n_cols:
            raise InputError(f"column_titles: {len(titles)} titles for {n_cols} columns")
    if not (isinstance(panel_size, (int, np.integer)) and 16 <= panel_size <= 4096):
        raise InputError(f"panel_size: expected 16..4096 pixels, got {panel_size!r}")
    if not (isinstance(dpi, (int, np.integer)) and 10 <= dpi <= 1200):
        raise InputError(f"dpi: expected 10..1200, got {dpi!r}")
    if gap < 0:
        raise InputError(f"gap: expected >= 0 pixels, got {gap}")
    _matplotlib_cmap(cmap)  # checks the name
    back = colour_rgb(background)
    options = {
        "view": tuple(view), "cmap": cmap, "background": background, "up": up, "supersample": supersample,
        "back": back, "max_points": 50_000, "geometries": {},
    }

    # Where the panels and the text go: the layout engine shared by every paper-style figure.
    layout = layout_grid(
        GridText(n_rows, n_cols, headers, list(row_titles or [None] * n_rows),
                 [[_panel_title(p) for p in row] for row in rows], colorbar_label if colorbar else None),
        panel_size=int(panel_size), gap=int(gap), dpi=int(dpi), font_size=font_size,
    )
    size = layout.panel_size
    fig = new_figure(layout, back / 255.0)
    for r, row in enumerate(rows):
        for c, panel in enumerate(row):
            pixels = _panel_pixels(panel, size, size, options, f"panels[{r}][{c}]")
            ax = panel_axes(fig, layout, r, c)
            if pixels is not None:
                ax.imshow(pixels, extent=(0, size, size, 0), interpolation="nearest", aspect="auto")
                ax.set_xlim(0, size)
                ax.set_ylim(size, 0)
    draw_texts(fig, layout)
    draw_colorbar(fig, layout, _matplotlib_cmap(cmap))
    return fig


def render_columns(
    columns: Sequence[Sequence[Panel]],
    *,
    row_titles: Sequence[str | None] | None = None,
    column_titles: Sequence[str] | None = None,
    cols: int | None = None,
    rows: int | None = None,
    lead: Sequence[Panel] | None = None,
    lead_title: str = "",
    **options,
):
    """Samples as columns of panels, wrapped into bands of ``cols`` samples.

    Args:
        columns: ``columns[j]`` holds the panels of sample ``j`` from top to
            bottom (e.g. image, ground truth, prediction); every sample has
            the same number.
        row_titles: one per panel of a sample, repeated for every band.
        column_titles: one per sample, written above its band.
        cols: samples per band; None: ``ceil(samples / rows)``, or all in one band.
        rows: the number of bands; with ``cols`` it must hold every sample.
        lead: panels of a column put before the samples in the first band
            (blank in later bands), e.g. the one image of an
            image-against-many-clouds study.
        lead_title: the lead column's title.
        **options: passed to :func:`render_grid`.

    The last band is padded with blanks.
    """
    samples = [list(col) for col in columns]
    if not samples:
        raise InputError("columns: expected at least one sample")
    depth = len(samples[0])
    if depth == 0 or any(len(s) != depth for s in samples):
        raise InputError("columns: every sample needs the same, non-zero number of panels")
    if column_titles is not None and len(column_titles) != len(samples):
        raise InputError(f"column_titles: {len(column_titles)} titles for {len(samples)} samples")
    if row_titles is not None and len(row_titles) != depth:
        raise InputError(f"row_titles: {len(row_titles)} titles for {depth} panels per sample")
    if lead is not None and len(lead) != depth:
        raise InputError(f"lead: {len(lead)} panels, expected {depth} (one per row of a sample)")
    count = len(samples)
    for name, value in (("cols", cols), ("rows", rows)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise InputError(f"{name}: expected a positive int, got {value!r}")
    if cols is None:
        width = math.ceil(count / rows) if rows is not None else count
    else:
        width = int(cols)
        if rows is not None and rows * width < count:
            raise InputError(f"rows x cols: {rows} x {cols} holds {rows * width} samples, got {count}")
    width = min(width, count)
    bands = math.ceil(count / width)
    grid: list[list[Panel]] = []
    titles: list[str | None] | None = [] if row_titles is not None else None
    headers: dict[int, list[str]] = {}
    for band in range(bands):
        chunk = samples[band * width : (band + 1) * width]
        chunk += [[None] * depth] * (width - len(chunk))
        if lead is not None:
            chunk = [list(lead) if band == 0 else [None] * depth] + chunk
        for k in range(depth):
            grid.append([sample[k] for sample in chunk])
            if titles is not None:
                titles.append(row_titles[k])
        if column_titles is not None:
            names = list(column_titles[band * width : (band + 1) * width])
            names += [""] * (width - len(names))
            if lead is not None:
                names = [lead_title if band == 0 else ""] + names
            headers[band * depth] = names
    return render_grid(grid, row_titles=titles, column_titles=headers or None, **options)
