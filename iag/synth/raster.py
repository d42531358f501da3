"""Headless point-splat rendering with numpy: a pinhole camera, a z-buffer, Lambert shading.

Surfaces are sampled densely enough that every covered pixel receives
several samples; each sample is splatted onto a 2x2 block and the nearest
one wins. Alongside the colour the renderer keeps which layer (object,
subject, prop) every pixel shows, from which the boxes are measured.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from iag.synth.geometry import Primitive, apply_rotation

__all__ = ["Camera", "look_at_camera", "RenderItem", "render_items", "BACKGROUND", "OBJECT", "SUBJECT", "PROP"]

BACKGROUND, OBJECT, SUBJECT, PROP = -1, 0, 1, 2
_SAMPLES_PER_PIXEL = 0.75  # surface samples per pixel of a surface facing the camera (each covers 2x2)
_MAX_SAMPLES = 120_000  # per primitive: a huge plane close to the camera stays affordable


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    ``position [3]``; ``rotation [3, 3]`` with rows right, up, forward (into
    the picture); ``focal`` in pixels; principal point ``(cx, cy)``; image
    ``width`` x ``height`` pixels.
    """

    position: np.ndarray
    rotation: np.ndarray
    focal: float
    cx: float
    cy: float
    width: int
    height: int

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """``[n, 3]`` world points to camera coordinates (x right, y up, z depth)."""
        return apply_rotation(self.rotation, points - self.position)

    def scaled(self, factor: float) -> Camera:
        """The same view at ``factor`` times the resolution (a cheap preview)."""
        return dataclasses.replace(self, focal=self.focal * factor, cx=self.cx * factor, cy=self.cy * factor,
                                   width=max(int(round(self.width * factor)), 1), height=max(int(round(self.height * factor)), 1))

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``[n, 2]`` (x right, y down) and depths ``[n]``."""
        cam = self.to_camera(points)
        z = np.maximum(cam[:, 2], 1e-6)
        px = np.stack([self.cx + self.focal * cam[:, 0] / z, self.cy - self.focal * cam[:, 1] / z], axis=1)
        return px, cam[:, 2]


def look_at_camera(target: np.ndarray, azimuth: float, elevation: float, distance: float, *, width: int, height: int,
                   frame_points: np.ndarray, fill: float, offset: Sequence[float] = (0.0, 0.0), roll: float = 0.0) -> Camera:
    """A camera looking at ``target`` from ``azimuth`` / ``elevation`` (radians; azimuth 0 = from +z).

    Focal length and principal point are chosen so that ``frame_points``
    span ``fill`` of the image's limiting side, centred, shifted by
    ``offset`` (fractions of the free margin, each in ``[-1, 1]``).
    """
    back = np.array([math.sin(azimuth) * math.cos(elevation), math.sin(elevation), math.cos(azimuth) * math.cos(elevation)])
    position = target + back * distance
    fwd = -back
    right = np.cross(fwd, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    if roll:
        c, s = math.cos(roll), math.sin(roll)
        right, up = right * c + up * s, up * c - right * s
    rot = np.stack([right, up, fwd])
    cam = apply_rotation(rot, frame_points - position)
    z = np.maximum(cam[:, 2], 0.05 * distance)
    u, v = cam[:, 0] / z, cam[:, 1] / z
    span_u, span_v = max(u.max() - u.min(), 1e-6), max(v.max() - v.min(), 1e-6)
    focal = fill * min(width / span_u, height / span_v)
    free_x = max(width - focal * span_u, 0.0) / 2
    free_y = max(height - focal * span_v, 0.0) / 2
    cx = width / 2 - focal * (u.max() + u.min()) / 2 + offset[0] * free_x
    cy = height / 2 + focal * (v.max() + v.min()) / 2 + offset[1] * free_y
    return Camera(position, rot, float(focal), float(cx), float(cy), int(width), int(height))


@dataclasses.dataclass(frozen=True, eq=False)
class RenderItem:
    """A primitive with its layer (``OBJECT``, ``SUBJECT`` or ``PROP``) and its colouring.

    ``colour`` is an RGB triple in ``[0, 1]``, or a function of the
    samples' local coordinates ``[n, 3]`` returning ``[n, 3]`` colours
    (a lit screen). ``shine`` adds a specular highlight. ``above``: only
    the part of the surface at or above this height is drawn (a person
    standing behind a table, cut where the table top hides them).
    """

    primitive: Primitive
    layer: int
    colour: Sequence[float] | Callable[[np.ndarray], np.ndarray]
    shine: float = 0.0
    emissive: bool = False
    probe: np.ndarray | None = None  # [k, 3] a few surface points, to size the sampling per view
    above: float | None = None


def render_items(items: Sequence[RenderItem], camera: Camera, rng: np.random.Generator, *,
                 light: Sequence[float] = (0.4, 0.8, 0.45), ambient: float = 0.38,
                 key: float = 0.62) -> tuple[np.ndarray, np.ndarray]:
    """Render ``items`` lit by a light from direction ``light`` (world frame) of
    strength ``key`` over an ``ambient`` level.

    Returns:
        ``rgb [H, W, 3]`` float in ``[0, 1]`` (undefined where nothing was
        drawn) and ``layer [H, W]`` int8 (``BACKGROUND`` where nothing was).
    """
    w, h = camera.width, camera.height
    light = np.asarray(light, dtype=np.float64)
    light /= np.linalg.norm(light)
    pts, cols, layers = [], [], []
    for item in items:
        prim = item.primitive
        # A coarse probe: how near the primitive is and how much of it falls in the picture.
        probe = item.probe if item.probe is not None else prim.sample(48, rng)[0]
        ppx, pdepth = camera.project(probe)
        seen = (pdepth > 0.02) & (ppx[:, 0] > -0.1 * w) & (ppx[:, 0] < 1.1 * w) & (ppx[:, 1] > -0.1 * h) & (ppx[:, 1] < 1.1 * h)
        if not seen.any():
            continue
        # Sized for its nearest part: perspective thins the samples where it comes closest.
        scale = camera.focal / max(float(np.percentile(pdepth[seen], 5)), 0.05)
        count = int(min(math.ceil(prim.area() * scale * scale * _SAMPLES_PER_PIXEL * seen.mean()), _MAX_SAMPLES))
        if count <= 0:
            continue
        xyz, normals, local = prim.sample(max(count, 4), rng)
        if item.above is not None:
            kept = xyz[:, 1] >= item.above
            xyz, normals, local = xyz[kept], normals[kept], local[kept]
        to_cam = camera.position - xyz
        facing = np.einsum("ij,ij->i", normals, to_cam)
        if prim.closed:  # the far side of a solid is hidden by its near side
            front = facing > 0.0
            xyz, normals, local, to_cam, facing = xyz[front], normals[front], local[front], to_cam[front], facing[front]
        if callable(item.colour):
            base = np.asarray(item.colour(local), dtype=np.float64)
        else:
            base = np.asarray(item.colour, dtype=np.float64)[None, :]
        if item.emissive:
            shade = np.broadcast_to(base, xyz.shape)
        else:
            # Two-sided surfaces: a normal facing away from the camera is flipped.
            nrm = normals * np.where(facing < 0, -1.0, 1.0)[:, None]
            diffuse = np.clip(nrm[:, 0] * light[0] + nrm[:, 1] * light[1] + nrm[:, 2] * light[2], 0.0, 1.0)[:, None]
            shade = base * (ambient + 0.12 * nrm[:, 1:2] + key * diffuse)
            if item.shine:
                half = to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True) + light
                half /= np.linalg.norm(half, axis=1, keepdims=True)
                spec = np.clip(np.einsum("ij,ij->i", nrm, half), 0.0, 1.0)[:, None] ** 24
                shade = shade + item.shine * spec
        pts.append(xyz.astype(np.float32))
        cols.append(np.clip(shade, 0.0, 1.0).astype(np.float32))
        layers.append(np.full(len(xyz), item.layer, dtype=np.int8))
    rgb = np.zeros((h * w, 3), dtype=np.float32)
    layer = np.full(h * w, BACKGROUND, dtype=np.int8)
    if not pts:
        return rgb.reshape(h, w, 3), layer.reshape(h, w)
    xyz, col, lay = np.concatenate(pts), np.concatenate(cols), np.concatenate(layers)
    px, depth = camera.project(xyz.astype(np.float64))
    ok = (depth > 0.02) & (px[:, 0] > -2) & (px[:, 0] < w + 1) & (px[:, 1] > -2) & (px[:, 1] < h + 1)
    px, depth, col, lay = px[ok], depth[ok], col[ok], lay[ok]
    ix, iy = np.floor(px[:, 0]).astype(np.int64), np.floor(px[:, 1]).astype(np.int64)
    flat, dd, src = [], [], []
    for ox, oy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        x, y = ix + ox, iy + oy
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        flat.append(y[inside] * w + x[inside])
        dd.append(depth[inside])
        src.append(np.flatnonzero(inside))
    flat, dd, src = np.concatenate(flat), np.concatenate(dd), np.concatenate(src)
    zbuf = np.full(h * w, np.inf, dtype=np.float32)
    dd = dd.astype(np.float32)
    np.minimum.at(zbuf, flat, dd)
    win = dd <= zbuf[flat]
    rgb[flat[win]] = col[src[win]]
    layer[flat[win]] = lay[src[win]]
    rgb, layer = rgb.reshape(h, w, 3), layer.reshape(h, w)
    zbuf = zbuf.reshape(h, w)
    for _ in range(2):
        _fill_holes(rgb, layer, zbuf)
    return rgb, layer


def _fill_holes(rgb: np.ndarray, layer: np.ndarray, zbuf: np.ndarray) -> None:
    """Repair splatting gaps in place.

    A pixel that no sample of the nearest surface reached shows what lies
    behind it (or nothing). When at least 5 of its 8 neighbours are clearly
    nearer, it is such a gap: it takes their mean colour and the nearest
    one's layer and depth. Along a silhouette fewer neighbours are nearer,
    so edges stay sharp.
    """
    h, w = layer.shape
    pad = np.pad(zbuf, 1, constant_values=np.inf)
    shifts = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    nearest = np.min([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy, dx in shifts], axis=0)
    tol = 0.0015 * np.where(np.isfinite(zbuf), zbuf, 0.0) + 0.0008
    ys, xs = np.nonzero(nearest < zbuf - tol)  # candidates: some neighbour is clearly nearer
    if len(ys) == 0:
        return
    z_c = zbuf[ys, xs]
    t_c = tol[ys, xs]
    count = np.zeros(len(ys), dtype=np.int32)
    colour = np.zeros((len(ys), 3), dtype=rgb.dtype)
    best = np.full(len(ys), np.inf)
    best_layer = np.full(len(ys), BACKGROUND, dtype=np.int8)
    for dy, dx in shifts:
        y, x = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
        inside = (ys + dy >= 0) & (ys + dy < h) & (xs + dx >= 0) & (xs + dx < w)
        z_n = np.where(inside, zbuf[y, x], np.inf)
        near = np.isfinite(z_n) & (z_n < z_c - t_c)
        count += near
        colour += rgb[y, x] * near[:, None]
        closer = near & (z_n < best)
        best = np.where(closer, z_n, best)
        best_layer = np.where(closer, layer[y, x], best_layer)
    gap = count >= 5
    gy, gx = ys[gap], xs[gap]
    rgb[gy, gx] = colour[gap] / count[gap][:, None]
    layer[gy, gx] = best_layer[gap]
    zbuf[gy, gx] = best[gap]
