"""Primitive surfaces with area-uniform sampling, and rigid transforms.

Every primitive is defined in its own local frame and placed by a rotation
``[3, 3]`` and a translation ``[3]`` (no scaling, so areas are invariant).
Sampling returns, per point, the world position ``[n, 3]``, the unit outward
normal ``[n, 3]`` and three *local coordinates* ``[n, 3]`` in ``[0, 1]`` whose
meaning depends on the primitive (documented on each class). The local
coordinates let an object name a sub-region of a part, e.g. "the top 10% of
the mug's body", independently of where the part sits in the world.

Coordinates are metres, y up, the object's front towards +z.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "Primitive", "Box", "Revolve", "Ellipsoid", "Torus", "Capsule", "Prism",
    "SurfaceSample", "rotation_about", "frame_with_y", "box", "tube", "disc",
    "capsule", "sample_surface", "allocate_counts", "apply_rotation", "clearance",
]

_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")


def apply_rotation(rotation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``rotation [3, 3]`` applied to ``points [n, 3]``.

    Written out per column: a tall ``[n, 3] @ [3, 3]`` product goes through
    BLAS, which is several times slower for this shape.
    """
    r = rotation
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    out = np.empty(points.shape, dtype=np.result_type(points, r))
    for i in range(3):
        out[:, i] = r[i, 0] * x + r[i, 1] * y + r[i, 2] * z
    return out


def rotation_about(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rotation matrix ``[3, 3]`` of ``angle`` radians about ``axis`` (right-handed)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x, y, z = a
    c, s = math.cos(angle), math.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def frame_with_y(y_axis: Sequence[float], z_hint: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Orthonormal rotation ``[3, 3]`` whose second column is ``y_axis``.

    The third column is ``z_hint`` made orthogonal to ``y_axis`` (another
    axis is used when the hint is parallel to it).
    """
    y = np.asarray(y_axis, dtype=np.float64)
    y = y / np.linalg.norm(y)
    z = np.asarray(z_hint, dtype=np.float64)
    z = z - y * float(z @ y)
    if np.linalg.norm(z) < 1e-6:
        other = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        z = other - y * float(other @ y)
    z = z / np.linalg.norm(z)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Primitive:
    """A surface patch placed in the world.

    ``part`` names the object part it belongs to (several primitives may
    share one), ``material`` tells the renderer how to colour it.
    """

    part: str = ""
    material: str = "main"
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def area(self) -> float:
        raise NotImplementedError

    def sample_local(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` area-uniform points in the local frame: ``xyz, normals, local``, each ``[n, 3]``."""
        raise NotImplementedError

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` area-uniform world points: ``xyz [n, 3], normals [n, 3], local [n, 3]``."""
        xyz, normals, local = self.sample_local(n, rng)
        rot = np.asarray(self.rotation, dtype=np.float64)
        return apply_rotation(rot, xyz) + np.asarray(self.translation), apply_rotation(rot, normals), local

    def moved(self, rotation: np.ndarray | None = None, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> Primitive:
        """This primitive after the rigid motion ``x -> rotation @ x + translation``."""
        rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        return dataclasses.replace(
            self,
            rotation=rot @ np.asarray(self.rotation),
            translation=rot @ np.asarray(self.translation) + np.asarray(translation, dtype=np.float64),
        )

    def with_part(self, part: str, material: str | None = None) -> Primitive:
        return dataclasses.replace(self, part=part, material=self.material if material is None else material)

    def centre(self) -> np.ndarray:
        """The world position of the local origin."""
        return np.asarray(self.translation, dtype=np.float64)

    @property
    def closed(self) -> bool:
        """True when the surface bounds a solid, so its back faces are never seen."""
        return False


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Box(Primitive):
    """Axis-aligned box centred at the local origin.

    ``faces`` selects which of ``+x -x +y -y +z -z`` exist (an open box has
    fewer); ``inward`` flips the normals (the inside of a cavity). Local
    coordinates: ``xyz / size + 0.5``.
    """

    size: tuple[float, float, float]
    faces: tuple[str, ...] = _FACES
    inward: bool = False

    @property
    def closed(self) -> bool:
        return len(self.faces) == 6 and not self.inward

    def _face_areas(self) -> np.ndarray:
        sx, sy, sz = self.size
        per = {"+x": sy * sz, "-x": sy * sz, "+y": sx * sz, "-y": sx * sz, "+z": sx * sy, "-z": sx * sy}
        return np.array([per[f] for f in self.faces], dtype=np.float64)

    def area(self) -> float:
        return float(self._face_areas().sum())

    def sample_local(self, n, rng):
        size = np.asarray(self.size, dtype=np.float64)
        areas = self._face_areas()
        which = rng.choice(len(self.faces), size=n, p=areas / areas.sum())
        uvw = rng.random((n, 3)) - 0.5
        normals = np.zeros((n, 3))
        for k, face in enumerate(self.faces):
            sel = which == k
            axis = "xyz".index(face[1])
            sign = 1.0 if face[0] == "+" else -1.0
            uvw[sel, axis] = 0.5 * sign
            normals[sel, axis] = sign
        if self.inward:
            normals = -normals
        return uvw * size, normals, uvw + 0.5


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Revolve(Primitive):
    """Surface of revolution of a polyline ``profile`` of ``(y, r)`` about the y axis.

    Traversing the profile from the bottom centre outwards, up and back in
    gives outward normals; ``inward`` flips them. ``arc`` limits the sweep
    (fractions of a full turn, angle measured from +x towards +z). A flat
    segment is a disc or annulus. Local coordinates: ``(position in the arc,
    (y - y_min) / height, r / r_max)`` (the second is 0 for a flat profile).
    """

    profile: tuple[tuple[float, float], ...]
    inward: bool = False
    arc: tuple[float, float] = (0.0, 1.0)

    @property
    def closed(self) -> bool:
        return (not self.inward and self.arc == (0.0, 1.0) and self.profile[0][1] == 0.0 and self.profile[-1][1] == 0.0
                and len(self.profile) > 2)

    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        prof = np.asarray(self.profile, dtype=np.float64)
        y0, r0, y1, r1 = prof[:-1, 0], prof[:-1, 1], prof[1:, 0], prof[1:, 1]
        length = np.hypot(y1 - y0, r1 - r0)
        sweep = 2.0 * math.pi * (self.arc[1] - self.arc[0])
        areas = 0.5 * sweep * (r0 + r1) * length
        return prof, length, areas

    def area(self) -> float:
        return float(self._segments()[2].sum())

    def sample_local(self, n, rng):
        prof, length, areas = self._segments()
        seg = rng.choice(len(areas), size=n, p=areas / areas.sum())
        y0, r0 = prof[seg, 0], prof[seg, 1]
        y1, r1 = prof[seg + 1, 0], prof[seg + 1, 1]
        u = rng.random(n)
        # Area density along a frustum grows linearly with the radius: invert its CDF.
        dr = r1 - r0
        flat = np.abs(dr) < 1e-9
        t = np.where(flat, u, (np.sqrt(np.maximum(r0**2 + (r1**2 - r0**2) * u, 0.0)) - r0) / np.where(flat, 1.0, dr))
        y = y0 + (y1 - y0) * t
        r = r0 + dr * t
        a = rng.random(n)
        theta = 2.0 * math.pi * (self.arc[0] + (self.arc[1] - self.arc[0]) * a)
        c, s = np.cos(theta), np.sin(theta)
        xyz = np.stack([r * c, y, r * s], axis=1)
        seg_len = length[seg]
        n_r, n_y = (y1 - y0) / seg_len, -(r1 - r0) / seg_len
        normals = np.stack([n_r * c, n_y, n_r * s], axis=1)
        if self.inward:
            normals = -normals
        ymin, ymax = prof[:, 0].min(), prof[:, 0].max()
        height = ymax - ymin
        local = np.stack([
            a,
            (y - ymin) / height if height > 1e-9 else np.zeros(n),
            r / max(prof[:, 1].max(), 1e-9),
        ], axis=1)
        return xyz, normals, local


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Ellipsoid(Primitive):
    """Ellipsoid of semi-axes ``radii`` about the local origin, cut to ``y_range``.

    ``y_range`` is in units of the y semi-axis (``(0, 1)`` is the upper half,
    a dome). Local coordinates: ``(azimuth / 2 pi, (y / r_y + 1) / 2, 0)``.
    """

    radii: tuple[float, float, float]
    y_range: tuple[float, float] = (-1.0, 1.0)
    inward: bool = False

    @property
    def closed(self) -> bool:
        return tuple(self.y_range) == (-1.0, 1.0) and not self.inward

    def area(self) -> float:
        a, b, c = self.radii
        p = 1.6075  # Thomsen's approximation of the ellipsoid's surface area
        full = 4.0 * math.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3.0) ** (1.0 / p)
        return full * (self.y_range[1] - self.y_range[0]) / 2.0

    def sample_local(self, n, rng):
        radii = np.asarray(self.radii, dtype=np.float64)
        out_p, out_u = [], []
        need = n
        while need > 0:
            m = max(2 * need, 16)
            # Uniform y on the unit sphere is area-uniform (Archimedes); then weight by the stretch.
            y = rng.uniform(self.y_range[0], self.y_range[1], m)
            az = rng.uniform(0.0, 2.0 * math.pi, m)
            rr = np.sqrt(np.maximum(1.0 - y * y, 0.0))
            unit = np.stack([rr * np.cos(az), y, rr * np.sin(az)], axis=1)
            stretch = np.linalg.norm(unit * radii[[1, 0, 0]] * radii[[2, 2, 1]], axis=1)
            keep = rng.random(m) * stretch.max(initial=1e-12) <= stretch
            out_p.append(unit[keep])
            out_u.append(np.stack([az[keep] / (2.0 * math.pi), (y[keep] + 1.0) / 2.0], axis=1))
            need -= int(keep.sum())
        unit = np.concatenate(out_p)[:n]
        uv = np.concatenate(out_u)[:n]
        xyz = unit * radii
        normals = unit / radii
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        if self.inward:
            normals = -normals
        return xyz, normals, np.concatenate([uv, np.zeros((n, 1))], axis=1)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Torus(Primitive):
    """Torus (or an arc of one) about the local y axis.

    The centre circle has radius ``major`` in the xz plane; the tube has
    radius ``minor``. ``arc`` as for :class:`Revolve`. Local coordinates:
    ``(position in the arc, tube angle / 2 pi, 0)``.
    """

    major: float
    minor: float
    arc: tuple[float, float] = (0.0, 1.0)

    @property
    def closed(self) -> bool:
        return tuple(self.arc) == (0.0, 1.0)

    def area(self) -> float:
        return 4.0 * math.pi**2 * self.major * self.minor * (self.arc[1] - self.arc[0])

    def sample_local(self, n, rng):
        big, small = self.major, self.minor
        phis, psis, arcs = [], [], []
        need = n
        while need > 0:
            m = max(2 * need, 16)
            psi = rng.uniform(0.0, 2.0 * math.pi, m)
            keep = rng.random(m) * (big + small) <= big + small * np.cos(psi)
            a = rng.random(m)[keep]
            arcs.append(a)
            phis.append(2.0 * math.pi * (self.arc[0] + (self.arc[1] - self.arc[0]) * a))
            psis.append(psi[keep])
            need -= int(keep.sum())
        a, phi, psi = (np.concatenate(v)[:n] for v in (arcs, phis, psis))
        radial = np.stack([np.cos(phi), np.zeros(n), np.sin(phi)], axis=1)
        normals = radial * np.cos(psi)[:, None] + np.array([0.0, 1.0, 0.0]) * np.sin(psi)[:, None]
        xyz = radial * big + normals * small
        return xyz, normals, np.stack([a, psi / (2.0 * math.pi), np.zeros(n)], axis=1)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Capsule(Primitive):
    """Cylinder of ``length`` along local +y from the origin, with hemispherical caps.

    Local coordinates: ``(y / length clipped to [0, 1], azimuth / 2 pi, 0)``.
    """

    length: float
    radius: float

    @property
    def closed(self) -> bool:
        return True

    def area(self) -> float:
        return 2.0 * math.pi * self.radius * self.length + 4.0 * math.pi * self.radius**2

    def sample_local(self, n, rng):
        r, length = self.radius, self.length
        side = 2.0 * math.pi * r * length
        on_side = rng.random(n) < side / self.area()
        az = rng.uniform(0.0, 2.0 * math.pi, n)
        # Caps: uniform on the sphere, then shifted to the end they belong to.
        y = rng.uniform(-1.0, 1.0, n)
        rr = np.sqrt(np.maximum(1.0 - y * y, 0.0))
        normals = np.where(on_side[:, None], np.stack([np.cos(az), np.zeros(n), np.sin(az)], axis=1),
                           np.stack([rr * np.cos(az), y, rr * np.sin(az)], axis=1))
        base = np.where(on_side, rng.random(n) * length, np.where(y > 0, length, 0.0))
        xyz = normals * r + np.stack([np.zeros(n), base, np.zeros(n)], axis=1)
        return xyz, normals, np.stack([np.clip(xyz[:, 1] / length, 0, 1), az / (2 * math.pi), np.zeros(n)], axis=1)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Prism(Primitive):
    """A convex polygon in the local xy plane extruded along z by ``thickness``.

    ``polygon`` is counter-clockwise ``(x, y)`` vertices. ``open_edges``
    lists indices ``i`` of rim strips (edge from vertex i to i+1) left out;
    ``inward`` flips the normals. Local coordinates: ``x`` and ``y`` scaled
    to ``[0, 1]`` over the polygon's bounds, and ``z / thickness + 0.5``.
    """

    polygon: tuple[tuple[float, float], ...]
    thickness: float
    open_edges: tuple[int, ...] = ()
    inward: bool = False

    def _pieces(self):
        poly = np.asarray(self.polygon, dtype=np.float64)
        a, b, c = poly[0], poly[1:-1], poly[2:]
        cross = (b[:, 0] - a[0]) * (c[:, 1] - a[1]) - (b[:, 1] - a[1]) * (c[:, 0] - a[0])
        tri_areas = 0.5 * np.abs(cross)
        edges = [i for i in range(len(poly)) if i not in self.open_edges]
        p0 = poly[edges]
        p1 = poly[[(i + 1) % len(poly) for i in edges]]
        edge_areas = np.linalg.norm(p1 - p0, axis=1) * self.thickness
        return poly, tri_areas, p0, p1, edge_areas

    @property
    def closed(self) -> bool:
        return not self.open_edges and not self.inward

    def area(self) -> float:
        _, tri, _, _, edge = self._pieces()
        return float(2.0 * tri.sum() + edge.sum())

    def sample_local(self, n, rng):
        poly, tri, p0, p1, edge = self._pieces()
        weights = np.concatenate([tri, tri, edge])
        which = rng.choice(len(weights), size=n, p=weights / weights.sum())
        nt = len(tri)
        xyz = np.zeros((n, 3))
        normals = np.zeros((n, 3))
        half = self.thickness / 2.0
        for side, sign in ((0, 1.0), (1, -1.0)):
            sel = (which >= side * nt) & (which < (side + 1) * nt)
            k = which[sel] - side * nt
            u, v = rng.random(sel.sum()), rng.random(sel.sum())
            flip = u + v > 1.0
            u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
            a, b, c = poly[0], poly[1 + k], poly[2 + k]
            xyz[sel, :2] = a + (b - a) * u[:, None] + (c - a) * v[:, None]
            xyz[sel, 2] = sign * half
            normals[sel, 2] = sign
        sel = which >= 2 * nt
        k = which[sel] - 2 * nt
        t = rng.random(sel.sum())
        xyz[sel, :2] = p0[k] + (p1[k] - p0[k]) * t[:, None]
        xyz[sel, 2] = rng.uniform(-half, half, sel.sum())
        d = p1[k] - p0[k]
        out = np.stack([d[:, 1], -d[:, 0]], axis=1)  # outward for a counter-clockwise polygon
        normals[sel, :2] = out / np.linalg.norm(out, axis=1, keepdims=True)
        if self.inward:
            normals = -normals
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        local = np.concatenate([(xyz[:, :2] - lo) / np.maximum(hi - lo, 1e-9), xyz[:, 2:] / self.thickness + 0.5], axis=1)
        return xyz, normals, local


# ----------------------------------------------------------------- shorthands


def box(size: Sequence[float], centre: Sequence[float], **kw) -> Box:
    """A :class:`Box` of ``size`` centred at ``centre`` (further fields as keywords)."""
    rot = kw.pop("rotation", np.eye(3))
    return Box(size=tuple(float(s) for s in size), rotation=rot, translation=np.asarray(centre, dtype=np.float64), **kw)


def tube(r0: float, r1: float, y0: float, y1: float, **kw) -> Revolve:
    """Side of a frustum about the y axis from ``(y0, r0)`` to ``(y1, r1)`` (open ends)."""
    return Revolve(profile=((y0, r0), (y1, r1)), **kw)


def disc(r: float, y: float, *, up: bool = True, r_in: float = 0.0, **kw) -> Revolve:
    """Horizontal disc (or annulus ``r_in..r``) at height ``y`` facing up or down."""
    prof = ((y, r), (y, r_in)) if up else ((y, r_in), (y, r))
    return Revolve(profile=prof, **kw)


def capsule(a: Sequence[float], b: Sequence[float], radius: float, **kw) -> Capsule:
    """A :class:`Capsule` from point ``a`` to point ``b``."""
    a = np.asarray(a, dtype=np.float64)
    d = np.asarray(b, dtype=np.float64) - a
    length = float(np.linalg.norm(d))
    rot = frame_with_y(d if length > 1e-9 else (0.0, 1.0, 0.0))
    return Capsule(length=max(length, 1e-6), radius=radius, rotation=rot, translation=a, **kw)


# ------------------------------------------------------------------ sampling


@dataclasses.dataclass(frozen=True)
class SurfaceSample:
    """Points sampled on a list of primitives.

    ``points [n, 3]``, ``normals [n, 3]``, ``prim [n]`` (index of the
    primitive each point lies on), ``local [n, 3]`` (its local coordinates).
    """

    points: np.ndarray
    normals: np.ndarray
    prim: np.ndarray
    local: np.ndarray


def allocate_counts(n: int, weights: np.ndarray, minimum: int = 0) -> np.ndarray:
    """Split ``n`` into integer counts proportional to ``weights``, each at least ``minimum``.

    Largest-remainder rounding; the minimum is met as long as
    ``n >= minimum * len(weights)``. Deterministic.
    """
    weights = np.asarray(weights, dtype=np.float64)
    k = len(weights)
    floor_min = min(minimum, n // max(k, 1))
    rest = n - floor_min * k
    share = rest * weights / weights.sum()
    counts = np.floor(share).astype(np.int64)
    order = np.argsort(-(share - counts), kind="stable")
    counts[order[: rest - counts.sum()]] += 1
    return counts + floor_min


def clearance(points: np.ndarray, others: np.ndarray) -> float:
    """The smallest distance between any of ``points [n, 3]`` and any of ``others [m, 3]``."""
    return float(np.linalg.norm(others[:, None, :] - points[None], axis=2).min())


def sample_surface(prims: Sequence[Primitive], n: int, rng: np.random.Generator, *, min_per_part: int = 0) -> SurfaceSample:
    """``n`` points on ``prims``, area-weighted, every part getting at least ``min_per_part``.

    Parts are the primitives' ``part`` names: small functional parts (a
    handle, a button) must not vanish from a 2048-point cloud.
    """
    areas = np.array([p.area() for p in prims])
    parts = sorted({p.part for p in prims})
    part_of = np.array([parts.index(p.part) for p in prims])
    part_areas = np.array([areas[part_of == k].sum() for k in range(len(parts))])
    per_part = allocate_counts(n, part_areas, min_per_part)
    counts = np.zeros(len(prims), dtype=np.int64)
    for k in range(len(parts)):
        members = np.flatnonzero(part_of == k)
        counts[members] = rng.multinomial(per_part[k], areas[members] / areas[members].sum())
    pts, nrm, idx, loc = [], [], [], []
    for i, (prim, c) in enumerate(zip(prims, counts)):
        if c == 0:
            continue
        p, q, l = prim.sample(int(c), rng)
        pts.append(p)
        nrm.append(q)
        loc.append(l)
        idx.append(np.full(int(c), i))
    return SurfaceSample(np.concatenate(pts), np.concatenate(nrm), np.concatenate(idx), np.concatenate(loc))
