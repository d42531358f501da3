"""One cloud as an RGB array: small shaded spheres composited with a z-buffer (numpy only).

Views are ``(elevation, azimuth)`` in degrees with ``y`` up (PIAD's clouds
stand on ``y``): azimuth 0 looks along ``-z`` (the camera on ``+z``),
positive elevation looks down from above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Union

import numpy as np
import torch

from iag.render.colours import colour_map
from iag.errors import InputError
from iag.data.io import check_cloud
from iag.network.ops import k_nearest
from iag.data.orientation import from_y_up


DEFAULT_VIEW = (20.0, -45.0)  # a three-quarter view from slightly above, as in the paper's figures


# Shading: light from the upper left, slightly towards the viewer (camera coordinates).
_LIGHT = np.array([-0.3, 0.4, 0.87]) / np.linalg.norm([-0.3, 0.4, 0.87])


_AMBIENT = 0.62


_SPECULAR = 0.08


_DEPTH_DARKENING = 0.15  # the farthest point is this much darker than the nearest


_SPHERE_BLEND = 0.3  # share of the sphere profile in a disc's normal (the rest: the surface normal)


_NEIGHBOURS = 10  # for normals and the point spacing


_NEIGHBOUR_CHUNK = 256  # points searched at once (keeps the distance block in cache)


_RADIUS_FACTOR = 0.95  # sphere radius as a multiple of the distance to the 4th neighbour


_RADIUS_CLIP = (0.8, 1.8)  # that distance bounded to these multiples of its median


_MARGIN = 0.05  # empty border of a cloud panel, as a fraction of its side


Colour = Union[str, Sequence[float]]


def colour_rgb(colour: Colour, name: str = "background") -> np.ndarray:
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
    # Each row a direction of the y-up frame, taken back to the cloud's own frame.
    return from_y_up(basis, up)


def _neighbours(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``[N, k]`` and distances ``[N, k]`` of each point's k nearest other points."""
    xyz = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))[None]
    near = k_nearest(xyz, xyz, k + 1, chunk=_NEIGHBOUR_CHUNK)
    # The first is the point itself (or a duplicate of it with a lower index).
    index = near.index[0, :, 1:].numpy()
    dist = np.sqrt(near.square_distance[0, :, 1:].numpy().astype(np.float64))
    return index, dist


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
    return check_cloud(points, min_points=1)


def check_size(size) -> tuple[int, int]:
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


class CloudGeometry(NamedTuple):
    """What a cloud's rendering needs besides its colours; reusable across views and colourings."""

    xyz: np.ndarray  # [n, 3] float64, the points drawn
    keep: np.ndarray | None  # [n] indices into the given points when subsampled, else None
    normals: np.ndarray  # [n, 3] unit, sign arbitrary
    spacing: np.ndarray  # [n] distance of each point to its 4th nearest neighbour (zeros for one point)


def cloud_geometry(points, max_points: int) -> CloudGeometry:
    xyz = _check_cloud(points)
    keep = None
    if len(xyz) > max_points:
        keep = np.linspace(0, len(xyz) - 1, max_points).round().astype(np.int64)
        xyz = xyz[keep]
    n = len(xyz)
    k = min(_NEIGHBOURS, n - 1)
    if k < 1:
        return CloudGeometry(xyz, keep, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n))
    index, dist = _neighbours(xyz, k)
    normals = _normals_from(xyz, index) if k >= 3 else np.tile([0.0, 0.0, 1.0], (n, 1))
    return CloudGeometry(xyz, keep, normals, dist[:, min(3, k - 1)])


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
    return render_with_geometry(points, values, None, view=view, size=size, cmap=cmap, background=background, colours=colours,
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


def render_with_geometry(points, values, geometry: CloudGeometry | None, *, view, size, cmap, background, colours=None, vmin=0.0,
            vmax=1.0, point_radius=None, shading=True, up="y", supersample=2, max_points=50_000) -> np.ndarray:
    """:func:`render_cloud`, optionally with the cloud's geometry already computed."""
    given = _check_cloud(points)
    base = _base_colours(values, colours, len(given), cmap, vmin, vmax)
    width, height = check_size(size)
    if not (isinstance(supersample, int) and 1 <= supersample <= 4):
        raise InputError(f"supersample: expected 1..4, got {supersample!r}")
    if point_radius is not None and not (math.isfinite(point_radius) and point_radius > 0):
        raise InputError(f"point_radius: expected a positive number, got {point_radius!r}")
    if not (isinstance(max_points, int) and max_points >= 1):
        raise InputError(f"max_points: expected a positive int, got {max_points!r}")
    back = colour_rgb(background)
    basis = _camera_basis(view, up)
    if geometry is None:
        geometry = cloud_geometry(given, max_points)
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
