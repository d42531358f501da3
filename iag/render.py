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
- :func:`save_figure`: PNG, PDF or SVG by suffix, written atomically.

Views are ``(elevation, azimuth)`` in degrees with ``y`` up (PIAD's clouds
stand on ``y``): azimuth 0 looks along ``-z`` (the camera on ``+z``),
positive elevation looks down from above.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Union

import numpy as np
import torch
from PIL import Image, ImageDraw

from iag.atomic import atomic_path
from iag.errors import InputError, OutputError
from iag.figure_layout import GridText, draw_colorbar, draw_texts, layout_grid, new_figure, panel_axes, saving_fonts
from iag.io import BoxPair

__all__ = [
    "CMAPS",
    "DEFAULT_VIEW",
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
    "figure_to_image",
]

CMAPS: tuple[str, ...] = ("paper", "viridis")
PAPER_GREY = (190, 190, 190)
PAPER_RED = (255, 0, 0)
SUBJECT_COLOUR = (255, 255, 0)
OBJECT_COLOUR = (255, 0, 0)
DEFAULT_VIEW = (20.0, -45.0)  # a three-quarter view from slightly above, as in the paper's figures
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")

# Shading: light from the upper left, slightly towards the viewer (camera coordinates).
_LIGHT = np.array([-0.3, 0.4, 0.87]) / np.linalg.norm([-0.3, 0.4, 0.87])
_AMBIENT = 0.62
_SPECULAR = 0.08
_DEPTH_DARKENING = 0.15  # the farthest point is this much darker than the nearest
_SPHERE_BLEND = 0.3  # share of the sphere profile in a disc's normal (the rest: the surface normal)
_NEIGHBOURS = 10  # for normals and the point spacing
_RADIUS_FACTOR = 0.95  # sphere radius as a multiple of the distance to the 4th neighbour
_RADIUS_CLIP = (0.8, 1.8)  # that distance bounded to these multiples of its median
_MARGIN = 0.05  # empty border of a cloud panel, as a fraction of its side

Colour = Union[str, Sequence[float]]


# --------------------------------------------------------------------- colours


def colour_map(values, cmap: str = "paper", *, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """RGB colours ``[N, 3]`` uint8 of values ``[N]``, clipped to ``[vmin, vmax]``.

    ``"paper"``: ``round((1 - v) * (190, 190, 190) + v * (255, 0, 0))`` for the
    value ``v`` scaled to [0, 1]; ``"viridis"``: matplotlib's viridis.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1:
        raise InputError(f"values: expected shape [N], got {list(v.shape)}")
    if not vmax > vmin:
        raise InputError(f"vmin, vmax: expected vmin < vmax, got {vmin}, {vmax}")
    v = np.clip((np.nan_to_num(v, nan=vmin) - vmin) / (vmax - vmin), 0.0, 1.0)
    if cmap == "paper":
        rgb = (1.0 - v)[:, None] * np.array(PAPER_GREY, float) + v[:, None] * np.array(PAPER_RED, float)
        return np.rint(rgb).astype(np.uint8)
    if cmap == "viridis":
        from matplotlib import colormaps

        return np.rint(colormaps["viridis"](v)[:, :3] * 255).astype(np.uint8)
    raise InputError(f"cmap: {cmap!r}, expected one of {', '.join(CMAPS)}")


def _matplotlib_cmap(cmap: str):
    from matplotlib import colormaps
    from matplotlib.colors import LinearSegmentedColormap

    if cmap == "paper":
        grey, red = (np.array(c) / 255.0 for c in (PAPER_GREY, PAPER_RED))
        return LinearSegmentedColormap.from_list("iag_paper", [grey, red])
    if cmap == "viridis":
        return colormaps["viridis"]
    raise InputError(f"cmap: {cmap!r}, expected one of {', '.join(CMAPS)}")


def _rgb(colour: Colour, name: str = "background") -> np.ndarray:
    """A colour name, ``#rrggbb`` or an RGB triple (0..1 floats or 0..255 ints) as floats 0..255."""
    from matplotlib.colors import to_rgb

    if isinstance(colour, str):
        try:
            return np.array(to_rgb(colour)) * 255.0
        except ValueError:
            raise InputError(f"{name}: {colour!r} is not a colour name or #rrggbb") from None
    triple = np.asarray(colour, dtype=np.float64)
    if triple.shape != (3,) or not np.isfinite(triple).all() or triple.min() < 0 or triple.max() > 255:
        raise InputError(f"{name}: expected a colour name or an RGB triple, got {colour!r}")
    return triple * 255.0 if triple.max() <= 1.0 and triple.dtype.kind == "f" else triple


def parse_view(text: str) -> tuple[float, float]:
    """``"ELEV,AZIM"`` in degrees -> ``(elev, azim)``."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        elev, azim = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"view: {text!r}, expected 'ELEV,AZIM' in degrees, e.g. '20,-45'") from None
    if not (math.isfinite(elev) and math.isfinite(azim)):
        raise InputError(f"view: {text!r}, expected finite angles")
    return elev, azim


# --------------------------------------------------------------------- clouds


def _camera_basis(view: Sequence[float], up: str) -> np.ndarray:
    """Rows: screen right, screen up and the direction towards the camera, in world coordinates."""
    try:
        elev, azim = (float(a) for a in view)
    except (TypeError, ValueError):
        raise InputError(f"view: expected (elevation, azimuth) in degrees, got {view!r}") from None
    if not (math.isfinite(elev) and math.isfinite(azim)):
        raise InputError(f"view: expected finite angles, got {view!r}")
    if not -90.0 < elev < 90.0:
        raise InputError(f"view: elevation {elev} must lie strictly between -90 and 90 degrees")
    e, a = math.radians(elev), math.radians(azim)
    # Built in a y-up frame, then permuted for z-up clouds.
    toward = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
    right = np.array([math.cos(a), 0.0, -math.sin(a)])
    screen_up = np.cross(toward, right)
    basis = np.stack([right, screen_up, toward])
    if up == "y":
        return basis
    if up == "z":
        # world (x, y, z) with z up plays the role of (x, z, -y) in the y-up frame
        return basis[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0])
    raise InputError(f"up: {up!r}, expected 'y' or 'z'")


def _neighbours(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``[N, k]`` and distances ``[N, k]`` of each point's k nearest other points."""
    xyz = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
    index, dist = [], []
    chunk = max(1, 2_000_000 // max(1, len(xyz)))  # bounds the distance block to ~8 MB
    for start in range(0, len(xyz), chunk):
        d = torch.cdist(xyz[start : start + chunk], xyz)
        values, idx = torch.topk(d, k + 1, dim=1, largest=False, sorted=True)
        index.append(idx[:, 1:])  # the first is the point itself (or a duplicate of it)
        dist.append(values[:, 1:])
    return torch.cat(index).numpy(), torch.cat(dist).numpy().astype(np.float64)


def estimate_normals(points, k: int = _NEIGHBOURS) -> np.ndarray:
    """Unit normals ``[N, 3]`` from the smallest principal axis of each point's ``k`` neighbours.

    The sign is arbitrary (a cloud has no inside); :func:`render_cloud`
    turns each normal towards the camera.
    """
    xyz = _check_cloud(points)
    if len(xyz) < 4:
        return np.tile([0.0, 0.0, 1.0], (len(xyz), 1))
    index, _ = _neighbours(xyz, min(k, len(xyz) - 1))
    return _normals_from(xyz, index)


def _normals_from(xyz: np.ndarray, index: np.ndarray) -> np.ndarray:
    patch = np.concatenate([xyz[:, None, :], xyz[index]], axis=1)  # [N, k+1, 3]
    centred = patch - patch.mean(axis=1, keepdims=True)
    covariance = np.einsum("nki,nkj->nij", centred, centred)
    _, vectors = np.linalg.eigh(covariance)  # ascending eigenvalues
    return vectors[:, :, 0]


def _check_cloud(points) -> np.ndarray:
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    xyz = np.asarray(points)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.shape[0] < 1 or xyz.dtype.kind not in "iuf":
        raise InputError(f"points: expected a numeric array of shape [N, 3] with N >= 1, got {list(xyz.shape)} {xyz.dtype}")
    xyz = xyz.astype(np.float64)
    if not np.isfinite(xyz).all():
        raise InputError("points: has NaN or infinite coordinates")
    return xyz


def _size(size) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
        width = height = int(size)
    else:
        try:
            width, height = (int(s) for s in size)
        except (TypeError, ValueError):
            raise InputError(f"size: expected an int or (width, height), got {size!r}") from None
    if not (8 <= width <= 8192 and 8 <= height <= 8192):
        raise InputError(f"size: expected 8..8192 pixels a side, got {width}x{height}")
    return width, height


class _Geometry(NamedTuple):
    """What a cloud's rendering needs besides its colours; reusable across views and colourings."""

    xyz: np.ndarray  # [n, 3] float64, the points drawn
    keep: np.ndarray | None  # [n] indices into the given points when subsampled, else None
    normals: np.ndarray  # [n, 3] unit, sign arbitrary
    spacing: np.ndarray  # [n] distance of each point to its 4th nearest neighbour (zeros for one point)


def _geometry(points, max_points: int) -> _Geometry:
    xyz = _check_cloud(points)
    keep = None
    if len(xyz) > max_points:
        keep = np.linspace(0, len(xyz) - 1, max_points).round().astype(np.int64)
        xyz = xyz[keep]
    n = len(xyz)
    k = min(_NEIGHBOURS, n - 1)
    if k < 1:
        return _Geometry(xyz, keep, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n))
    index, dist = _neighbours(xyz, k)
    normals = _normals_from(xyz, index) if k >= 3 else np.tile([0.0, 0.0, 1.0], (n, 1))
    return _Geometry(xyz, keep, normals, dist[:, min(3, k - 1)])


def render_cloud(
    points,
    values=None,
    *,
    view: Sequence[float] = DEFAULT_VIEW,
    size: int | Sequence[int] = 320,
    cmap: str = "paper",
    background: Colour = "white",
    colours: np.ndarray | None = None,
    vmin: float = 0.0,
    vmax: float = 1.0,
    point_radius: float | None = None,
    shading: bool = True,
    up: str = "y",
    supersample: int = 2,
    max_points: int = 50_000,
) -> np.ndarray:
    """Draw a cloud as shaded spheres; returns an RGB image ``[H, W, 3]`` uint8.

    Args:
        points: ``[N, 3]`` coordinates (any scale; the cloud is fitted to the image).
        values: ``[N]`` per-point values (a heatmap), coloured by ``cmap`` over
            ``[vmin, vmax]``; None draws the cloud in the colour map's low end.
        view: ``(elevation, azimuth)`` in degrees (see the module docstring).
        size: side of a square image, or ``(width, height)``.
        cmap: ``"paper"`` (grey to red) or ``"viridis"``.
        background: a colour name, ``#rrggbb`` or an RGB triple.
        colours: ``[N, 3]`` uint8 colours to draw instead of ``values``.
        point_radius: sphere radius in the cloud's units; None sizes each
            sphere from its own neighbourhood (the distance to its 4th nearest
            point, bounded around the median) so neighbouring spheres overlap.
        shading: Lambert shading from estimated normals, a small highlight and
            a depth cue; False draws flat colours (exactly ``colour_map``).
        up: the cloud's up axis, ``"y"`` (PIAD) or ``"z"``.
        supersample: render at this many times the size and average down
            (anti-aliasing); 1 turns it off.
        max_points: clouds with more points are drawn from an evenly strided
            subset of this many (normals and spacing included).

    The projection is orthographic. Each sphere covers the pixels within its
    radius with a per-pixel depth ``z + r * sqrt(1 - rho^2)``; the nearest
    covering sphere colours each pixel, so nearer points hide farther ones.
    """
    return _render(points, values, None, view=view, size=size, cmap=cmap, background=background, colours=colours,
                   vmin=vmin, vmax=vmax, point_radius=point_radius, shading=shading, up=up,
                   supersample=supersample, max_points=max_points)


def _base_colours(values, colours, n: int, cmap: str, vmin: float, vmax: float) -> np.ndarray:
    """``[n, 3]`` float colours before shading, from ``colours`` or ``values``."""
    if colours is not None:
        base = np.asarray(colours)
        if base.shape != (n, 3):
            raise InputError(f"colours: expected shape [{n}, 3] (one per point), got {list(base.shape)}")
        return base.astype(np.float64)
    if values is None:
        return np.broadcast_to(colour_map(np.array([vmin]), cmap, vmin=vmin, vmax=vmax).astype(np.float64), (n, 3))
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (n,):
        raise InputError(f"values: expected shape [{n}] (one per point), got {list(v.shape)}")
    return colour_map(v, cmap, vmin=vmin, vmax=vmax).astype(np.float64)


def _render(points, values, geometry: _Geometry | None, *, view, size, cmap, background, colours=None, vmin=0.0,
            vmax=1.0, point_radius=None, shading=True, up="y", supersample=2, max_points=50_000) -> np.ndarray:
    """:func:`render_cloud`, optionally with the cloud's geometry already computed."""
    given = _check_cloud(points)
    base = _base_colours(values, colours, len(given), cmap, vmin, vmax)
    width, height = _size(size)
    if not (isinstance(supersample, int) and 1 <= supersample <= 4):
        raise InputError(f"supersample: expected 1..4, got {supersample!r}")
    if point_radius is not None and not (math.isfinite(point_radius) and point_radius > 0):
        raise InputError(f"point_radius: expected a positive number, got {point_radius!r}")
    if not (isinstance(max_points, int) and max_points >= 1):
        raise InputError(f"max_points: expected a positive int, got {max_points!r}")
    back = _rgb(background)
    basis = _camera_basis(view, up)
    if geometry is None:
        geometry = _geometry(given, max_points)
    xyz = geometry.xyz
    if geometry.keep is not None:
        base = base[geometry.keep]

    cam = (xyz - xyz.mean(axis=0)) @ basis.T  # [n, 3]: screen x, screen y, towards the camera
    if point_radius is not None:
        radius = np.full(len(xyz), float(point_radius))
    else:
        # Each sphere sized by its own neighbourhood, so sparse parts close up without
        # bloating dense ones; bounded around the typical spacing.
        typical = float(np.median(geometry.spacing))
        if typical > 0:
            radius = _RADIUS_FACTOR * np.clip(geometry.spacing, _RADIUS_CLIP[0] * typical, _RADIUS_CLIP[1] * typical)
        else:
            extent = float(np.ptp(cam[:, :2], axis=0).max())
            radius = np.full(len(xyz), 0.01 * max(extent, 1e-9))

    ss = supersample
    big_w, big_h = width * ss, height * ss
    lo, hi = (cam[:, :2] - radius[:, None]).min(axis=0), (cam[:, :2] + radius[:, None]).max(axis=0)
    span = np.maximum(hi - lo, 1e-12)
    scale = min(big_w * (1 - 2 * _MARGIN) / span[0], big_h * (1 - 2 * _MARGIN) / span[1])
    centre = (lo + hi) / 2
    px = (cam[:, 0] - centre[0]) * scale + big_w / 2
    py = big_h / 2 - (cam[:, 1] - centre[1]) * scale
    radius_px = np.maximum(radius * scale, 0.5)  # [n]

    # (point, pixel) pairs of every sphere, built per integer reach so that small spheres do
    # not pay for the largest one's footprint.
    cx, cy = np.floor(px).astype(np.int64), np.floor(py).astype(np.int64)
    reach = np.ceil(radius_px).astype(np.int64)
    parts = []
    for r in np.unique(reach):
        members = np.flatnonzero(reach == r)
        oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
        disc = ox * ox + oy * oy <= r * r
        ox, oy = ox[disc], oy[disc]  # [M]
        rho2 = (ox * ox + oy * oy).astype(np.float32)[None, :] / (radius_px[members] ** 2).astype(np.float32)[:, None]
        rho2[:, (ox == 0) & (oy == 0)] = 0.0  # every sphere covers at least its centre pixel
        rows, cols = np.nonzero(rho2 <= 1.0)
        parts.append((members[rows], ox[cols], oy[cols], rho2[rows, cols]))
    pair_point, pair_dx, pair_dy, pair_rho2 = (np.concatenate(c) for c in zip(*parts))
    x, y = cx[pair_point] + pair_dx, cy[pair_point] + pair_dy
    inside = (x >= 0) & (x < big_w) & (y >= 0) & (y < big_h)  # always, by the fit above; kept as a guard
    if not inside.all():
        pair_point, pair_dx, pair_dy, pair_rho2, x, y = (a[inside] for a in (pair_point, pair_dx, pair_dy, pair_rho2, x, y))
    pixel = y * big_w + x
    pair_bulge = np.sqrt(np.clip(1.0 - pair_rho2, 0.0, 1.0))
    pair_depth = cam[pair_point, 2] + radius[pair_point] * pair_bulge

    # z-buffer: for each covered pixel the pair nearest the camera; on equal depth the
    # lowest pair index, so the result never depends on evaluation order.
    zbuffer = np.full(big_w * big_h, -np.inf)
    np.maximum.at(zbuffer, pixel, pair_depth)
    front = pair_depth == zbuffer[pixel]
    owner = np.full(big_w * big_h, len(pixel), dtype=np.int64)
    np.minimum.at(owner, pixel[front], np.flatnonzero(front))
    pixel = np.flatnonzero(owner < len(pair_point))
    winner = owner[pixel]
    point = pair_point[winner]

    colour = base[point]
    if shading:
        normals_cam = geometry.normals @ basis.T
        normals_cam *= np.where(normals_cam[:, 2:3] < 0, -1.0, 1.0)  # the visible side faces the camera
        r_px = radius_px[point]
        sphere = np.stack([pair_dx[winner] / r_px, -pair_dy[winner] / r_px, pair_bulge[winner]], axis=1)
        normal = (1 - _SPHERE_BLEND) * normals_cam[point] + _SPHERE_BLEND * sphere
        normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
        lambert = np.clip(normal @ _LIGHT, 0.0, 1.0)
        half = _LIGHT + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half)
        highlight = _SPECULAR * np.clip(normal @ half, 0.0, 1.0) ** 24
        z = cam[:, 2]
        z_range = max(float(np.ptp(z)), 1e-12)
        fade = 1.0 - _DEPTH_DARKENING * (z.max() - z[point]) / z_range
        light = (_AMBIENT + (1 - _AMBIENT) * lambert) * fade
        colour = colour * light[:, None] + 255.0 * highlight[:, None]

    canvas = np.empty((big_h * big_w, 3))
    canvas[:] = back
    canvas[pixel] = colour
    canvas = canvas.reshape(big_h, big_w, 3)
    if ss > 1:
        canvas = canvas.reshape(height, ss, width, ss, 3).mean(axis=(1, 3))
    return np.clip(np.rint(canvas), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------- images


def _as_pil(image, name: str = "image") -> Image.Image:
    if isinstance(image, Image.Image):
        return image.convert("RGB")
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4) and array.dtype == np.uint8:
        return Image.fromarray(array[:, :, :3], "RGB")
    raise InputError(f"{name}: expected a PIL image or an RGB array [H, W, 3] uint8, got {type(image).__name__} {list(array.shape)}")


def image_with_boxes(
    image,
    boxes: BoxPair | None = None,
    *,
    size: int | Sequence[int] | None = None,
    line_width: int | None = None,
) -> np.ndarray:
    """The image as RGB ``[H, W, 3]`` uint8 with the subject box in yellow and the object box in red.

    Args:
        image: a PIL image or an RGB array ``[H, W, 3]`` uint8.
        boxes: a :class:`~iag.io.BoxPair` in the image's own pixels (None: no boxes).
        size: fit the result within this many pixels (an int: the longer
            side; or ``(width, height)``), keeping the aspect ratio; boxes
            scale with it.
        line_width: box outline in pixels of the result; None: about 1/100
            of the longer side, at least 2.
    """
    pil = _as_pil(image)
    factor = 1.0
    if size is not None:
        if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
            box_w = box_h = int(size)
        else:
            box_w, box_h = _size(size)
        if box_w < 1 or box_h < 1:
            raise InputError(f"size: expected positive pixels, got {size!r}")
        factor = min(box_w / pil.width, box_h / pil.height)
        new = (max(1, round(pil.width * factor)), max(1, round(pil.height * factor)))
        pil = pil.resize(new, Image.BILINEAR)
    if boxes is not None:
        if not isinstance(boxes, BoxPair):
            raise InputError(f"boxes: expected an iag.io.BoxPair, got {type(boxes).__name__}")
        width = line_width or max(2, round(max(pil.size) / 100))
        draw = ImageDraw.Draw(pil)
        # Object last, so it stays visible where the boxes overlap.
        for box, colour in ((boxes.subject, SUBJECT_COLOUR), (boxes.object, OBJECT_COLOUR)):
            if box is None:
                continue
            x1, y1, x2, y2 = (float(c) * factor for c in box)
            draw.rectangle([x1, y1, x2, y2], outline=colour, width=width)
    return np.asarray(pil, dtype=np.uint8).copy()


# --------------------------------------------------------------------- grids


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
            cache[key] = (panel.points, _geometry(panel.points, options["max_points"]))
        return _render(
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
    under their panel. Text is placed by :func:`iag.figure_layout.layout_grid`:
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
    back = _rgb(background)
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


# --------------------------------------------------------------------- output


def save_figure(figure, path: str | Path) -> Path:
    """Write ``figure`` to ``path`` (``.png``, ``.pdf`` or ``.svg``) atomically; returns the path.

    The PNG has the figure's exact pixel size (no tight cropping), so panel
    geometry is as :func:`render_grid` laid it out.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        raise InputError(f"{path}: expected a {', '.join(FIGURE_SUFFIXES)} file, got {suffix or 'no suffix'!r}")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, expected a file name")
    with atomic_path(path) as tmp, saving_fonts():
        figure.savefig(tmp, format=suffix[1:], dpi=figure.dpi, facecolor=figure.get_facecolor())
    return path


def figure_to_image(figure) -> np.ndarray:
    """The figure drawn as an RGB array ``[H, W, 3]`` uint8."""
    canvas = figure.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
