"""Headless figures of affordance heatmaps in the paper's style (numpy and matplotlib Agg).

No display, no browser and no ray tracer: a cloud is drawn by
:func:`render_cloud` as small shaded spheres (discs with a spherical depth
and normal profile) composited with a z-buffer, so the nearest surface wins
as in the painter's algorithm, and a 2048-point cloud reads as a solid
object. Colours run from the paper's grey ``(190, 190, 190)`` at heatmap 0 to
red ``(255, 0, 0)`` at 1 (``cmap="paper"``), or matplotlib's viridis.

- :func:`colour_map`: values to RGB.
- :func:`render_cloud`: one cloud to an RGB array ``[H, W, 3]``.
- :func:`image_with_boxes`: an interaction image with its subject box in
  yellow and its object box in red.
- :func:`render_grid`: panels (clouds, images, arrays) in rows and columns
  with row and column titles and a shared colour bar, as a matplotlib
  :class:`~matplotlib.figure.Figure` (no pyplot, so no global figure state).
- :func:`render_columns`: samples given as columns of panels, wrapped into
  bands of at most ``cols`` samples.
- :func:`save_figure`: PNG, PDF or SVG by suffix, written atomically;
  :func:`figure_bytes`: the same as bytes.
- :func:`wrap_text`, :class:`TextMeasure`: text wrapped to a width in pixels,
  measured as matplotlib draws it (what the grid's titles go through).

A package whose modules are its sections (every name above is importable
from ``iag.render``): :mod:`iag.render.colours` (the one home of colours),
:mod:`iag.render.clouds` (the splat rasteriser), :mod:`iag.render.images`,
:mod:`iag.render.grids` (panels in a matplotlib figure), :mod:`iag.render.layout`
(where a grid figure's text goes: the one layout engine of every paper-style
figure), :mod:`iag.render.output` and :mod:`iag.render.share_page` (an interactive 3D page: viser's client and a
recorded scene; imported from its module).

Views are ``(elevation, azimuth)`` in degrees with ``y`` up (PIAD's clouds
stand on ``y``): azimuth 0 looks along ``-z`` (the camera on ``+z``),
positive elevation looks down from above.
"""

from iag.render.colours import CMAPS, HEATMAP_HIGH, HEATMAP_LOW, OBJECT_COLOUR, SUBJECT_COLOUR, colour_map
from iag.render.clouds import DEFAULT_VIEW, estimate_normals, parse_view, render_cloud
from iag.render.grids import CloudPanel, ImagePanel, render_columns, render_grid
from iag.render.images import image_with_boxes
from iag.render.layout import TextMeasure, wrap_text
from iag.render.output import FIGURE_FORMATS, FIGURE_SUFFIXES, figure_bytes, figure_to_image, save_figure

__all__ = [
    "CMAPS",
    "DEFAULT_VIEW",
    "FIGURE_FORMATS",
    "FIGURE_SUFFIXES",
    "PAPER_GREY",
    "PAPER_RED",
    "SUBJECT_COLOUR",
    "OBJECT_COLOUR",
    "CloudPanel",
    "ImagePanel",
    "colour_map",
    "parse_view",
    "estimate_normals",
    "render_cloud",
    "image_with_boxes",
    "render_grid",
    "render_columns",
    "save_figure",
    "figure_bytes",
    "figure_to_image",
    "TextMeasure",
    "wrap_text",
]

PAPER_GREY = HEATMAP_LOW
PAPER_RED = HEATMAP_HIGH
