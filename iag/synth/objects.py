"""Procedural objects: one generator per PIAD class, built from named parts.

(Longer than the ~700 lines a module usually gets: it is a table of 23
independent recipes, one per class, read one at a time; splitting it would
only scatter the table.)

Each generator draws its proportions (and optional parts) from the caller's
random generator, so every instance differs. An object also names

- its *functional regions*: for each affordance of its class (paper,
  supplement Tab. B.1), the parts (or sub-regions of parts, in the parts'
  local coordinates) that afford it;
- *anchors*: points where a subject touches it (a handle to grip, a seat to
  sit on), with the directions a renderer needs to pose a hand or a figure;
- *hinges*: doors and lids that a renderer may open.

Coordinates are metres, y up, the object's front towards +z, standing on
y = 0 (small hand-held objects too; they are lifted by whoever holds them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable, Sequence

import numpy as np

from iag.constants import NUM_POINTS, OBJECT_AFFORDANCES, OBJECTS
from iag.errors import InputError
from iag.synth.geometry import (
    Ellipsoid,
    Primitive,
    Prism,
    Revolve,
    Torus,
    box,
    capsule,
    disc,
    rotation_about,
    sample_surface,
    tube,
)

__all__ = ["Region", "Anchor", "Hinge", "SynthObject", "make_object", "GENERATORS"]

# A part gets at least this many of the 2048 points, so that small
# functional parts (a lever, a cap) are always present in the cloud.
MIN_POINTS_PER_PART = 24


@dataclasses.dataclass(frozen=True)
class Region:
    """The points of ``part`` whose local coordinates lie within ``bounds``.

    ``bounds`` holds ``(axis, lo, hi)`` triples on the local coordinates of
    the primitives the part is made of (see :mod:`iag.synth.geometry`).
    """

    part: str
    bounds: tuple[tuple[int, float, float], ...] = ()


@dataclasses.dataclass(frozen=True, eq=False)
class Anchor:
    """Where a subject touches an object.

    ``point [3]``: the contact (for a grip, a point on the bar's centre line);
    ``axis [3]``: the bar's direction, or a tangent of the surface;
    ``normal [3]``: the side the subject comes from; ``radius``: the bar's or
    the body's radius (metres). ``hinge`` names the hinge that moves it.
    """

    point: np.ndarray
    axis: np.ndarray
    normal: np.ndarray
    radius: float
    hinge: str | None = None

    def moved(self, rotation: np.ndarray, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> Anchor:
        return dataclasses.replace(
            self,
            point=rotation @ self.point + np.asarray(translation, dtype=np.float64),
            axis=rotation @ self.axis,
            normal=rotation @ self.normal,
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Hinge:
    """A rotation axis through ``origin [3]`` along ``axis [3]`` moving primitives ``members``.

    A positive angle opens the door or lid; ``max_angle`` (radians) is as
    far as it opens.
    """

    members: tuple[int, ...]
    origin: np.ndarray
    axis: np.ndarray
    max_angle: float = math.radians(100)

    def motion(self, angle: float) -> tuple[np.ndarray, np.ndarray]:
        """``(rotation [3, 3], translation [3])`` of the opening by ``angle`` radians."""
        rot = rotation_about(self.axis, angle)
        return rot, self.origin - rot @ self.origin


@dataclasses.dataclass(frozen=True, eq=False)
class SynthObject:
    """One generated object instance with its sampled point cloud.

    Attributes:
        class_name: one of :data:`iag.constants.OBJECTS`.
        shape_id: 32 hex digits, unique per instance (like PIAD's ids).
        primitives: the surfaces it is made of, each naming its part.
        points: ``[N, 3]`` surface samples in metres (area-weighted).
        normals: ``[N, 3]`` unit outward normals at the samples.
        prim_index: ``[N]`` index of the primitive each sample lies on.
        local: ``[N, 3]`` the samples' local coordinates on their primitive.
        functional: affordance -> the regions that afford it.
        anchors: name -> :class:`Anchor`, for posing subjects.
        hinges: name -> :class:`Hinge`.
    """

    class_name: str
    shape_id: str
    primitives: tuple[Primitive, ...]
    points: np.ndarray
    normals: np.ndarray
    prim_index: np.ndarray
    local: np.ndarray
    functional: dict[str, tuple[Region, ...]]
    anchors: dict[str, Anchor]
    hinges: dict[str, Hinge]

    @property
    def part_of_point(self) -> np.ndarray:
        """``[N]`` part name of every sample."""
        names = np.array([p.part for p in self.primitives])
        return names[self.prim_index]

    @property
    def radius(self) -> float:
        """Largest distance of a sample from the samples' mean (metres)."""
        return float(np.linalg.norm(self.points - self.points.mean(axis=0), axis=1).max())

    def region_mask(self, affordance: str) -> np.ndarray:
        """``[N]`` bool: the samples on the functional regions of ``affordance``."""
        parts = self.part_of_point
        mask = np.zeros(len(self.points), dtype=bool)
        for region in self.functional.get(affordance, ()):
            sel = parts == region.part
            for axis, lo, hi in region.bounds:
                sel &= (self.local[:, axis] >= lo) & (self.local[:, axis] <= hi)
            mask |= sel
        return mask


class _Parts:
    """Collects the primitives, regions, anchors and hinges of one object."""

    def __init__(self) -> None:
        self.prims: list[Primitive] = []
        self.functional: dict[str, list[Region]] = {}
        self.anchors: dict[str, Anchor] = {}
        self.hinges: dict[str, Hinge] = {}

    def add(self, part: str, *prims: Primitive, material: str | None = None) -> list[int]:
        """Add primitives to ``part``; returns their indices (for hinges)."""
        start = len(self.prims)
        for p in prims:
            self.prims.append(p.with_part(part, material))
        return list(range(start, len(self.prims)))

    def region(self, affordance: str, part: str, *bounds: tuple[int, float, float]) -> None:
        self.functional.setdefault(affordance, []).append(Region(part, tuple(bounds)))

    def anchor(self, name: str, point, axis, normal, radius: float, hinge: str | None = None) -> None:
        unit = lambda v: np.asarray(v, dtype=np.float64) / np.linalg.norm(v)  # noqa: E731
        self.anchors[name] = Anchor(np.asarray(point, dtype=np.float64), unit(axis), unit(normal), float(radius), hinge)

    def hinge(self, name: str, members: Sequence[int], origin, axis, max_angle: float = math.radians(100)) -> None:
        axis = np.asarray(axis, dtype=np.float64)
        self.hinges[name] = Hinge(tuple(members), np.asarray(origin, dtype=np.float64), axis / np.linalg.norm(axis), max_angle)


X, Y, Z = np.eye(3)
ROT_Y_TO_Z = rotation_about(X, math.pi / 2)  # turns a y-axis revolve to face +z
ROT_Y_TO_X = rotation_about(Z, -math.pi / 2)  # turns a y-axis revolve to face +x
ROT_XZ_TO_XY = rotation_about(X, math.pi / 2)  # puts a torus ring (xz plane) into the xy plane


def _smooth_profile(ys: Sequence[float], rs: Sequence[float], n: int = 14) -> list[tuple[float, float]]:
    """``n`` points of a smooth curve through the control points ``(y, r)`` (Catmull-Rom)."""
    ctrl = np.stack([np.asarray(ys, float), np.asarray(rs, float)], axis=1)
    pad = np.concatenate([ctrl[:1] * 2 - ctrl[1:2], ctrl, ctrl[-1:] * 2 - ctrl[-2:-1]])
    out = []
    segs = len(ctrl) - 1
    for i in range(n):
        s = i / (n - 1) * segs
        k = min(int(s), segs - 1)
        t = s - k
        p0, p1, p2, p3 = pad[k], pad[k + 1], pad[k + 2], pad[k + 3]
        q = 0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t * t + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)
        out.append((float(q[0]), float(max(q[1], 1e-3))))
    return out


def _closed_cylinder(r: float, y0: float, y1: float, **kw) -> list[Primitive]:
    """A solid cylinder about the y axis: bottom, side and top."""
    return [Revolve(profile=((y0, 0.0), (y0, r), (y1, r), (y1, 0.0)), **kw)]


def _open_container(parts: _Parts, profile: list[tuple[float, float]], wall: float, *,
                    outer: str = "body", inside: str = "inside", rim: str = "rim", base: str = "base") -> None:
    """A thick-walled vessel of revolution open at the top.

    ``profile`` runs up the outer wall from the bottom edge; the inner wall
    is the outer one moved in by ``wall`` (and up by ``wall`` at the bottom).
    """
    y0, r0 = profile[0]
    parts.add(base, disc(r0, y0, up=False))
    parts.add(outer, Revolve(profile=tuple(profile)))
    ytop, rtop = profile[-1]
    parts.add(rim, disc(rtop, ytop, r_in=max(rtop - wall, 1e-3)))
    inner = [(max(y, y0 + wall), max(r - wall, 1e-3)) for y, r in profile]
    inner = [p for i, p in enumerate(inner) if i == 0 or p[0] > inner[i - 1][0] + 1e-6]
    parts.add(inside, Revolve(profile=tuple(inner), inward=True), disc(inner[0][1], inner[0][0], up=True))


def _profile_radius(profile: list[tuple[float, float]], y: float) -> float:
    ys = np.array([p[0] for p in profile])
    rs = np.array([p[1] for p in profile])
    return float(np.interp(y, ys, rs))


# ------------------------------------------------------------------ vessels


def _vase(rng: np.random.Generator, p: _Parts) -> None:
    h = rng.uniform(0.2, 0.45)
    rb, rm, ym = h * rng.uniform(0.1, 0.18), h * rng.uniform(0.18, 0.3), h * rng.uniform(0.3, 0.55)
    rn, yn = rm * rng.uniform(0.35, 0.7), h * rng.uniform(0.75, 0.9)
    rl = rn * rng.uniform(1.0, 1.4)
    wall = rng.uniform(0.006, 0.01)
    prof = _smooth_profile([0.0, ym, yn, h], [rb, rm, rn, rl])
    _open_container(p, prof, wall, rim="lip")
    p.region("wrapgrasp", "body", (1, 0.15, 0.65))
    p.region("contain", "inside", (1, 0.0, 0.9))
    yg = ym * rng.uniform(0.8, 1.1)
    p.anchor("body", (0, yg, 0), Y, X, _profile_radius(prof, yg))
    p.anchor("opening", (0, h, 0), X, Y, rl - wall)


def _bottle(rng, p):
    r, h = rng.uniform(0.028, 0.045), rng.uniform(0.18, 0.3)
    ys, rn = h * rng.uniform(0.55, 0.7), r * rng.uniform(0.3, 0.45)
    yn, cap_h = h * rng.uniform(0.82, 0.88), h * rng.uniform(0.05, 0.08)
    wall = rng.uniform(0.003, 0.005)
    shoulder = [(ys + (yn - ys) * 0.7 * t, rn + (r - rn) * math.cos(t * math.pi / 2)) for t in np.linspace(0, 1, 7)]
    p.add("base", disc(r * 0.94, 0.0, up=False), tube(r * 0.94, r, 0.0, 0.008))
    p.add("body", tube(r, r, 0.008, ys))
    p.add("shoulder", Revolve(profile=tuple(shoulder)))
    y_neck0 = shoulder[-1][0]
    p.add("neck", tube(rn, rn, y_neck0, yn))
    rc = rn * rng.uniform(1.1, 1.3)
    p.add("cap", Revolve(profile=((yn, rn), (yn, rc), (yn + cap_h, rc), (yn + cap_h, 0.0))), material="accent")
    p.add("inside", tube(r - wall, r - wall, wall, ys, inward=True), disc(r - wall, wall, up=True))
    p.region("wrapgrasp", "body", (1, 0.1, 0.9))
    p.region("contain", "inside")
    p.region("open", "cap")
    p.region("pour", "neck", (1, 0.0, 0.7))
    p.region("pour", "shoulder", (1, 0.5, 1.0))
    yg = ys * rng.uniform(0.45, 0.7)
    p.anchor("body", (0, yg, 0), Y, X, r)
    p.anchor("cap", (0, yn + cap_h * 0.5, 0), Y, Y, rc)
    p.anchor("mouth", (0, yn, 0), Y, Y, rn)


def _bowl(rng, p):
    rt = rng.uniform(0.07, 0.13)
    h = rt * rng.uniform(0.45, 0.8)
    rf, hf = rt * rng.uniform(0.35, 0.55), h * rng.uniform(0.06, 0.12)
    wall = rt * rng.uniform(0.05, 0.07)
    s = np.linspace(0, 1, 12)
    prof = [(hf + (h - hf) * (1 - math.cos(t * math.pi / 2)), rf + (rt - rf) * math.sin(t * math.pi / 2)) for t in s]
    p.add("base", tube(rf * 0.9, rf, 0.0, hf), disc(rf * 0.9, 0.0, up=False), disc(rf, hf, up=False))
    p.add("body", Revolve(profile=tuple(prof)))
    p.add("rim", disc(rt, h, r_in=rt - wall))
    inner = [(y + wall * (1 - t), r - wall) for (y, r), t in zip(prof, s)]
    p.add("inside", Revolve(profile=tuple(inner), inward=True), disc(inner[0][1], inner[0][0], up=True))
    p.region("wrapgrasp", "body", (1, 0.1, 0.8))
    p.region("contain", "inside", (1, 0.0, 0.85))
    p.region("pour", "rim")
    p.region("pour", "body", (1, 0.9, 1.0))
    p.region("pour", "inside", (1, 0.9, 1.0))
    yg = hf + (h - hf) * 0.55
    p.anchor("body", (0, yg, 0), Y, X, _profile_radius(prof, yg))
    p.anchor("opening", (0, h, 0), X, Y, rt - wall)
    p.anchor("interior", (0, hf + wall + (h - hf) * 0.25, 0), X, Y, rt * 0.6)


def _mug(rng, p):
    r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
    rt = r * rng.uniform(1.0, 1.15)
    wall = rng.uniform(0.004, 0.007)
    _open_container(p, [(0.0, r), (h, rt)], wall)
    rh = rng.uniform(0.005, 0.008)
    big = min(rng.uniform(0.022, 0.032), 0.38 * h)
    hc = h * rng.uniform(0.45, 0.55)
    rmid = (r + rt) / 2
    cx = rmid + big * 0.25
    handle = Torus(major=big, minor=rh, arc=(-110 / 360, 110 / 360), rotation=ROT_XZ_TO_XY, translation=np.array([cx, hc, 0.0]))
    p.add("handle", handle)
    p.region("grasp", "handle")
    p.region("wrapgrasp", "body", (1, 0.15, 0.8))
    p.region("contain", "inside", (1, 0.0, 0.8))
    p.region("pour", "rim")
    p.region("pour", "body", (1, 0.9, 1.0))
    p.region("pour", "inside", (1, 0.9, 1.0))
    p.anchor("handle", (cx + big, hc, 0), Y, X, rh)
    p.anchor("body", (0, h * 0.45, 0), Y, -X, rmid)
    p.anchor("opening", (0, h, 0), Z, Y, rt - wall)


def _trashcan(rng, p):
    r, h = rng.uniform(0.12, 0.2), rng.uniform(0.3, 0.6)
    rt = r * rng.uniform(1.0, 1.2)
    wall = rng.uniform(0.006, 0.01)
    _open_container(p, [(0.0, r), (h, rt)], wall)
    if rng.random() < 0.5:  # a foot ring
        p.add("base", tube(r * 1.02, r * 1.02, 0.0, 0.02))
    lt, rl = rng.uniform(0.015, 0.03), rt * 1.03
    lid = [tube(rl, rl, h, h + lt), disc(rl, h, up=False)]
    if rng.random() < 0.5:
        lid.append(Ellipsoid(radii=(rl, rl * rng.uniform(0.15, 0.35), rl), y_range=(0.0, 1.0), translation=np.array([0, h + lt, 0.0])))
    else:
        lid.append(disc(rl, h + lt))
    hy = h + lt + (lid[-1].radii[1] if isinstance(lid[-1], Ellipsoid) else 0.0)
    knob_z = rl * 0.75 if isinstance(lid[-1], Ellipsoid) else rl * 0.8
    knob_y = h + lt + (hy - h - lt) * math.sqrt(max(1 - 0.75**2, 0.0)) if isinstance(lid[-1], Ellipsoid) else h + lt
    handle = capsule((-0.035, knob_y + 0.012, knob_z), (0.035, knob_y + 0.012, knob_z), 0.007)
    # Only the lid's top and its handle afford opening; its rim sits on the can's rim (pouring).
    members = p.add("lid_rim", *lid[:2], material="accent") + p.add("lid", *lid[2:], handle, material="accent")
    p.hinge("lid", members, (0, h + lt / 2, -rl), -X, math.radians(110))
    p.region("contain", "inside", (1, 0.0, 0.9))
    p.region("open", "lid")
    p.region("pour", "rim")
    p.region("pour", "body", (1, 0.85, 1.0))
    p.anchor("lid_handle", (0, knob_y + 0.012, knob_z), X, Y, 0.007, hinge="lid")
    p.anchor("rim_front", (0, h - 0.01, rt), X, Z, wall)
    p.anchor("body", (0, h * 0.55, 0), Y, Z, (r + rt) / 2)
    p.anchor("opening", (0, h, 0), X, Y, rt - wall)


# ---------------------------------------------------------------- blades


def _knife(rng, p):
    lb, hb = rng.uniform(0.1, 0.22), rng.uniform(0.02, 0.045)
    yt = hb * rng.uniform(0.3, 0.9)
    poly = ((0.0, 0.0), (0.7 * lb, 0.0), (0.92 * lb, yt * 0.45), (lb, yt), (0.85 * lb, hb), (0.0, hb))
    blade = Prism(polygon=poly, thickness=rng.uniform(0.002, 0.003), translation=np.array([0.0, -hb * 0.6, 0.0]))
    p.add("blade", blade, material="metal")
    lh, rh = rng.uniform(0.09, 0.13), rng.uniform(0.009, 0.013)
    width = rng.uniform(0.007, 0.011)
    p.add("handle", Ellipsoid(radii=(lh / 2, rh, width), translation=np.array([-lh / 2 - 0.006, 0.0, 0.0])))
    p.add("handle", box((0.012, 2 * rh * 1.05, 2 * width * 1.05), (-0.006, 0.0, 0.0)), material="metal")
    p.region("grasp", "handle")
    p.region("cut", "blade", (0, 0.05, 0.75), (1, 0.0, 0.3))
    p.region("stab", "blade", (0, 0.86, 1.0))
    p.anchor("handle", (-lh / 2 - 0.006, 0, 0), X, Y, rh)
    p.anchor("tip", (lb, yt - hb * 0.6, 0), X, X, 0.002)
    p.anchor("edge", (0.4 * lb, -hb * 0.6, 0), X, -Y, 0.002)


def _scissors(rng, p):
    lb, wb = rng.uniform(0.07, 0.12), rng.uniform(0.012, 0.02)
    gap = math.radians(rng.uniform(0.0, 18.0))
    tb = 0.002
    poly = ((-0.012, -wb / 2), (lb * 0.9, -wb * 0.15), (lb, 0.0), (lb * 0.9, wb * 0.3), (-0.012, wb / 2))
    big, small = rng.uniform(0.014, 0.022), rng.uniform(0.004, 0.006)
    shank = rng.uniform(0.025, 0.04)
    for side in (1.0, -1.0):
        rot = rotation_about(Z, side * gap / 2)
        blade = Prism(polygon=poly, thickness=tb, rotation=rot, translation=np.array([0.0, 0.0, side * tb * 0.6]))
        p.add("blade", blade, material="metal")
        # The handle of one blade sits on the other side of the pivot.
        centre = rot @ np.array([-shank - big, -side * (big * 0.9), 0.0])
        ring = Torus(major=big, minor=small, rotation=ROT_XZ_TO_XY, translation=centre)
        stem = capsule(rot @ np.array([-0.005, 0.0, 0.0]), centre + rot @ np.array([big * 0.7, side * big * 0.5, 0.0]), small * 1.1)
        p.add("handle", ring, stem, material="accent")
    p.add("pivot", Revolve(profile=((-0.003, 0.0), (-0.003, 0.005), (0.003, 0.005), (0.003, 0.0)), rotation=ROT_Y_TO_Z), material="metal")
    # Local y of each blade: its cutting edge faces the other blade.
    p.region("cut", "blade", (0, 0.15, 0.8))
    p.region("stab", "blade", (0, 0.88, 1.0))
    p.region("grasp", "handle")
    p.anchor("handle", (-shank - big, 0, 0), Y, -X, big * 0.9)
    p.anchor("tip", (lb, 0, 0), X, X, 0.002)
    p.anchor("edge", (0.5 * lb, 0, 0), X, Y, 0.002)


# --------------------------------------------------------------- wearables


def _hat(rng, p):
    rc, hc = rng.uniform(0.085, 0.1), rng.uniform(0.08, 0.14)
    q = rng.uniform(2.0, 5.0)
    s = np.linspace(0, 1, 12)
    prof = [(hc * math.sin(t * math.pi / 2), rc * max(math.cos(t * math.pi / 2), 0.0) ** (1 / q)) for t in s]
    wall = 0.004
    p.add("crown", Revolve(profile=tuple(prof)))
    inner = [(y * (1 - wall / hc), r * (1 - wall / rc)) for y, r in prof]
    p.add("inside", Revolve(profile=tuple(inner), inward=True))
    if rng.random() < 0.5:
        p.add("crown", tube(rc * 1.01, rc * (0.995 - 0.02 / q), 0.0, hc * 0.25), material="accent")
    cap = rng.random() < 0.35
    width = rng.uniform(0.06, 0.085) if cap else rng.uniform(0.03, 0.08)
    droop = width * rng.uniform(0.0, 0.35)
    arc = (0.25 - 0.16, 0.25 + 0.16) if cap else (0.0, 1.0)
    top = Revolve(profile=((-droop, rc + width), (0.0, rc)), arc=arc)
    under = Revolve(profile=((-0.004, rc), (-droop - 0.004, rc + width)), arc=arc)
    edge = Revolve(profile=((-droop - 0.004, rc + width), (-droop, rc + width)), arc=arc)
    p.add("brim", top, under, edge)
    p.region("wear", "inside")
    p.region("grasp", "brim")
    p.anchor("head", (0, 0, 0), Z, Y, rc)
    p.anchor("brim", (0, -droop * 0.7, rc + width * 0.7), X, Z, 0.004)


def _earphone(rng, p):
    head = rng.uniform(0.07, 0.085)
    cup_r, cup_t = rng.uniform(0.035, 0.05), rng.uniform(0.025, 0.04)
    cushion = rng.uniform(0.008, 0.014)
    xc = head + cushion * 1.6 + cup_t / 2
    big = xc * rng.uniform(1.0, 1.1)
    small = rng.uniform(0.008, 0.013)
    yc = cup_r * rng.uniform(0.6, 1.2)  # band circle centre above the cups
    band = Torus(major=big, minor=small, arc=(0.48, 1.02), rotation=ROT_XZ_TO_XY, translation=np.array([0.0, yc, 0.0]))
    p.add("band", band)
    for side in (1.0, -1.0):
        rot = ROT_Y_TO_X if side > 0 else rotation_about(Z, math.pi / 2)
        shell = Revolve(profile=((-cup_t / 2, 0.0), (-cup_t / 2, cup_r), (cup_t / 2, cup_r * 0.92), (cup_t / 2, 0.0)),
                        rotation=rot, translation=np.array([side * xc, 0.0, 0.0]))
        p.add("cup", shell, material="accent")
        pad = Torus(major=cup_r * 0.72, minor=cushion, rotation=rot, translation=np.array([side * (xc - cup_t / 2 - cushion * 0.6), 0.0, 0.0]))
        inner = disc(cup_r * 0.72, 0.0, up=False, rotation=rot, translation=np.array([side * (xc - cup_t / 2 - cushion * 0.3), 0.0, 0.0]))
        p.add("cushion", pad, inner, material="dark")
        end = np.array([side * big * math.cos(math.radians(7)), yc - big * math.sin(math.radians(7)), 0.0])
        p.add("band", capsule(end, (side * xc, cup_r * 0.5, 0.0), small * 0.8), material="metal")
    p.region("listen", "cushion")
    p.region("grasp", "band", (0, 0.15, 0.85))
    p.anchor("band_top", (0, yc + big, 0), X, Y, small)
    p.anchor("head", (0, 0, 0), X, Y, head)


# ------------------------------------------------------------- electronics


def _display(rng, p):
    sw = rng.uniform(0.4, 0.7)
    sh, sd = sw * rng.uniform(0.5, 0.65), rng.uniform(0.02, 0.05)
    bezel = rng.uniform(0.008, 0.025)
    neck_h = rng.uniform(0.06, 0.16)
    yc = neck_h + sh / 2 + 0.02
    p.add("frame", box((sw, sh, sd), (0, yc, 0)))
    p.add("screen", box((sw - 2 * bezel, sh - 2 * bezel, 0.004), (0, yc, sd / 2 + 0.002)), material="screen")
    nw, nd = rng.uniform(0.04, 0.08), rng.uniform(0.02, 0.04)
    p.add("stand", box((nw, yc - 0.015, nd), (0, (yc + 0.015) / 2, -sd / 2 - nd / 2)), material="accent")
    if rng.random() < 0.5:
        p.add("stand", box((sw * rng.uniform(0.3, 0.5), 0.015, rng.uniform(0.15, 0.22)), (0, 0.0075, -sd / 2)), material="accent")
    else:
        p.add("stand", *_closed_cylinder(rng.uniform(0.08, 0.12), 0.0, 0.015, translation=np.array([0, 0, -sd / 2])), material="accent")
    p.region("display", "screen")
    p.anchor("screen", (0, yc, sd / 2 + 0.004), X, Z, math.hypot(sw, sh) / 2)


def _laptop(rng, p):
    w = rng.uniform(0.28, 0.38)
    d, hb, hl = w * rng.uniform(0.62, 0.72), rng.uniform(0.012, 0.022), rng.uniform(0.006, 0.012)
    p.add("base", box((w, hb, d), (0, hb / 2, 0)))
    p.add("keyboard", box((w * 0.86, 0.002, d * 0.45), (0, hb + 0.001, -d * 0.12), faces=("+y", "+x", "-x", "+z", "-z")), material="dark")
    p.add("base", box((w * 0.3, 0.001, d * 0.22), (0, hb + 0.0005, d * 0.3), faces=("+y",)), material="accent")
    angle = math.radians(rng.uniform(100, 125))
    rot = rotation_about(X, -(angle - math.pi / 2))
    origin = np.array([0.0, hb, -d / 2])
    lid = box((w, d, hl), (0, d / 2, -hl / 2)).moved(rot, origin)
    screen = box((w * 0.92, d * 0.86, 0.004), (0, d * 0.52, 0.002)).moved(rot, origin)
    p.add("lid", lid)
    p.add("screen", screen, material="screen")
    p.region("display", "screen")
    p.region("press", "keyboard")
    centre = rot @ np.array([0, d * 0.52, 0.004]) + origin
    p.anchor("screen", centre, X, rot @ Z, math.hypot(w, d) / 2)
    p.anchor("keyboard", (0, hb + 0.002, -d * 0.12), X, Y, w * 0.4)


def _clock(rng, p):
    if rng.random() < 0.6:  # a round wall clock
        rc, dc = rng.uniform(0.12, 0.2), rng.uniform(0.03, 0.06)
        body = Revolve(profile=((-dc, 0.0), (-dc, rc), (0.0, rc)), rotation=ROT_Y_TO_Z, translation=np.array([0, rc, 0.0]))
        p.add("frame", body, Torus(major=rc, minor=rng.uniform(0.006, 0.012), rotation=ROT_Y_TO_Z, translation=np.array([0, rc, 0.0])))
        centre = np.array([0.0, rc, 0.0])
        p.add("face", disc(rc * 0.97, 0.0, rotation=ROT_Y_TO_Z, translation=centre), material="white")
    else:  # a desk clock: a box with a round face
        w, d = rng.uniform(0.12, 0.22), rng.uniform(0.05, 0.09)
        h = w * rng.uniform(0.9, 1.3)
        p.add("frame", box((w, h, d), (0, h / 2, -d / 2)))
        rc = w * 0.42
        centre = np.array([0.0, h * 0.55, 0.0015])
        p.add("face", disc(rc, 0.0, rotation=ROT_Y_TO_Z, translation=centre), material="white")
    for k in range(12):  # hour ticks
        a = k * math.pi / 6
        tick = box((0.004, rc * 0.12, 0.002), centre + np.array([math.sin(a), math.cos(a), 0.0]) * rc * 0.82 + [0, 0, 0.001],
                   rotation=rotation_about(Z, -a))
        p.add("face", tick, material="dark")
    for length, width in ((0.55, 0.008), (0.8, 0.005)):
        a = rng.uniform(0, 2 * math.pi)
        hand = box((width, rc * length, 0.002), centre + np.array([math.sin(a), math.cos(a), 0.0]) * rc * length / 2 + [0, 0, 0.002],
                   rotation=rotation_about(Z, -a))
        p.add("face", hand, material="dark")
    p.region("display", "face")
    p.anchor("screen", centre + [0, 0, 0.002], X, Z, rc)


def _keyboard(rng, p):
    w, d, hb = rng.uniform(0.3, 0.45), rng.uniform(0.11, 0.16), rng.uniform(0.012, 0.022)
    p.add("base", box((w, hb, d), (0, hb / 2, 0)))
    rows, cols = int(rng.integers(4, 7)), int(rng.integers(11, 16))
    pitch_x, pitch_z = w * 0.94 / cols, d * 0.86 / rows
    kh = rng.uniform(0.006, 0.01)
    faces = ("+x", "-x", "+y", "+z", "-z")
    for i in range(rows):
        z = -d * 0.43 + (i + 0.5) * pitch_z
        if i == rows - 1:  # the space bar row
            keys = [(-w * 0.47 + pitch_x * 0.5, 1), (-w * 0.47 + pitch_x * 2.0, 2), (0.0, 6), (w * 0.47 - pitch_x * 2.0, 2)]
        else:
            keys = [(-w * 0.47 + (j + 0.5) * pitch_x, 1) for j in range(cols)]
        for x, span in keys:
            p.add("keys", box((pitch_x * (span - 0.18), kh, pitch_z * 0.82), (x, hb + kh / 2, z), faces=faces), material="keys")
    p.region("press", "keys")
    p.anchor("keys", (0, hb + kh, 0), X, Y, min(w, d) * 0.4)
    p.anchor("extent", (w / 2, hb + kh, d / 2), X, Y, 0.0)


# ----------------------------------------------------------------- furniture


def _legs(p: _Parts, part: str, corners: list[tuple[float, float]], height: float, size: float, round_legs: bool) -> None:
    for x, z in corners:
        if round_legs:
            p.add(part, tube(size / 2, size / 2, 0.0, height, translation=np.array([x, 0.0, z])), disc(size / 2, 0.0, up=False, translation=np.array([x, 0.0, z])))
        else:
            p.add(part, box((size, height, size), (x, height / 2, z), faces=("+x", "-x", "-y", "+z", "-z")))


def _chair(rng, p):
    sw, sd = rng.uniform(0.4, 0.52), rng.uniform(0.38, 0.5)
    st, sh = rng.uniform(0.025, 0.07), rng.uniform(0.42, 0.5)
    p.add("seat", box((sw, st, sd), (0, sh - st / 2, 0)))
    lt = rng.uniform(0.025, 0.045)
    if rng.random() < 0.25:  # pedestal with a star base
        p.add("legs", tube(0.025, 0.025, 0.08, sh - st), material="metal")
        for k in range(5):
            a = 2 * math.pi * k / 5 + rng.uniform(0, 0.3)
            p.add("legs", capsule((0, 0.07, 0), (math.cos(a) * sw * 0.55, 0.04, math.sin(a) * sw * 0.55), 0.018), material="metal")
    else:
        ix, iz = sw / 2 - lt * 0.7, sd / 2 - lt * 0.7
        _legs(p, "legs", [(ix, iz), (-ix, iz), (ix, -iz), (-ix, -iz)], sh - st, lt, rng.random() < 0.4)
    bh, bt = rng.uniform(0.35, 0.55), rng.uniform(0.02, 0.05)
    tilt = math.radians(rng.uniform(0, 15))
    rot = rotation_about(X, -tilt)
    origin = np.array([0.0, sh, -sd / 2 + bt / 2])
    if rng.random() < 0.5:  # a solid back panel
        p.add("back", box((sw, bh, bt), (0, bh / 2, 0)).moved(rot, origin))
        p.region("move", "back", (1, 0.6, 1.0))
    else:  # posts, slats and a top rail
        for x in (sw / 2 - 0.02, -sw / 2 + 0.02):
            p.add("back", box((0.035, bh, bt), (x, bh / 2, 0)).moved(rot, origin))
        for k in range(int(rng.integers(1, 4))):
            p.add("back", box((sw - 0.06, 0.03, bt * 0.7), (0, bh * (0.3 + 0.18 * k), 0)).moved(rot, origin))
        p.add("back_top", box((sw, rng.uniform(0.05, 0.09), bt * 1.1), (0, bh - 0.035, 0)).moved(rot, origin))
        p.region("move", "back", (1, 0.6, 1.0))
        p.region("move", "back_top")
    if rng.random() < 0.3:
        for x in (sw / 2, -sw / 2):
            p.add("arms", box((0.05, 0.03, sd * 0.8), (x, sh + 0.22, 0)), box((0.03, 0.22, 0.03), (x, sh + 0.11, sd * 0.3)))
    p.region("sit", "seat", (1, 0.99, 1.0))
    top = rot @ np.array([0, bh, 0]) + origin
    p.anchor("seat", (0, sh, 0), X, Y, min(sw, sd) / 2)
    p.anchor("back_top", top - [0, 0.03, 0], X, -Z, bt / 2)


def _table(rng, p):
    height, tt = rng.uniform(0.68, 0.78), rng.uniform(0.025, 0.06)
    y_top = height - tt / 2
    legs_h = height - tt
    if rng.random() < 0.3:  # round
        r = rng.uniform(0.35, 0.6)
        p.add("top", disc(r, height))
        p.add("edge", tube(r, r, height - tt, height))
        p.add("underside", disc(r, height - tt, up=False))
        if rng.random() < 0.5:
            p.add("legs", tube(0.04, 0.04, 0.03, legs_h), material="accent")
            p.add("legs", *_closed_cylinder(r * 0.55, 0.0, 0.03), material="accent")
        else:
            k = int(rng.integers(3, 5))
            _legs(p, "legs", [(math.cos(2 * math.pi * i / k) * r * 0.7, math.sin(2 * math.pi * i / k) * r * 0.7) for i in range(k)],
                  legs_h, rng.uniform(0.03, 0.05), True)
        half_x, half_z = r, r
    else:
        w, d = rng.uniform(0.8, 1.6), rng.uniform(0.5, 0.9)
        size = (w, tt, d)
        p.add("top", box(size, (0, y_top, 0), faces=("+y",)))
        p.add("edge", box(size, (0, y_top, 0), faces=("+x", "-x", "+z", "-z")))
        p.add("underside", box(size, (0, y_top, 0), faces=("-y",)))
        lt = rng.uniform(0.04, 0.07)
        ix, iz = w / 2 - lt - rng.uniform(0.0, 0.08), d / 2 - lt - rng.uniform(0.0, 0.05)
        _legs(p, "legs", [(ix, iz), (-ix, iz), (ix, -iz), (-ix, -iz)], legs_h, lt, rng.random() < 0.4)
        if rng.random() < 0.5:
            ah = rng.uniform(0.06, 0.1)
            for sx, sz in ((2 * ix, 0.02), (0.02, 2 * iz)):
                for sign in (1, -1):
                    cx, cz = (0, sign * iz) if sz == 0.02 else (sign * ix, 0)
                    p.add("apron", box((sx, ah, sz), (cx, legs_h - ah / 2, cz), faces=("+x", "-x", "-y", "+z", "-z")))
        half_x, half_z = w / 2, d / 2
    p.region("support", "top")
    # A table is moved by lifting or dragging it by its legs.
    p.region("move", "legs")
    p.anchor("top", (0, height, 0), X, Y, min(half_x, half_z))
    p.anchor("edge_end", (half_x - 0.03, height - tt, 0), Z, -Y, tt / 2)
    p.anchor("extent", (half_x, height, half_z), X, Y, 0.0)


def _bed(rng, p):
    w, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.1)
    fh, mt = rng.uniform(0.2, 0.35), rng.uniform(0.15, 0.28)
    leg_h = rng.uniform(0.0, 0.1)
    p.add("frame", box((w, fh - leg_h, length), (0, leg_h + (fh - leg_h) / 2, 0)))
    if leg_h > 0.02:
        _legs(p, "frame", [(w / 2 - 0.04, length / 2 - 0.04), (-w / 2 + 0.04, length / 2 - 0.04),
                           (w / 2 - 0.04, -length / 2 + 0.04), (-w / 2 + 0.04, -length / 2 + 0.04)], leg_h, 0.06, False)
    msize = (w * 0.97, mt, length * 0.96)
    mc = (0, fh + mt / 2, length * 0.01)
    p.add("mattress_top", box(msize, mc, faces=("+y",)), material="fabric")
    p.add("mattress_side", box(msize, mc, faces=("+x", "-x")), material="fabric")
    p.add("mattress_end", box(msize, mc, faces=("+z", "-z")), material="fabric")
    top = fh + mt
    hh = rng.uniform(0.3, 0.7)
    p.add("headboard", box((w * 1.02, top + hh, rng.uniform(0.04, 0.08)), (0, (top + hh) / 2, -length / 2)))
    if rng.random() < 0.5:
        p.add("headboard", box((w * 1.02, top + rng.uniform(0.0, 0.2), 0.05), (0, (top + 0.1) / 2, length / 2)))
    pillows = 1 if w < 1.3 else 2
    for k in range(pillows):
        x = 0.0 if pillows == 1 else (k - 0.5) * w * 0.48
        p.add("pillow", Ellipsoid(radii=(min(0.3, w * 0.22), 0.06, 0.18), translation=np.array([x, top + 0.04, -length / 2 + 0.28])), material="white")
    p.region("lay", "mattress_top", (0, 0.2, 0.8))
    p.region("lay", "pillow")
    for lo, hi in ((0.0, 0.1), (0.9, 1.0)):
        p.region("sit", "mattress_top", (0, lo, hi), (2, 0.3, 1.0))
    p.region("sit", "mattress_side", (1, 0.3, 1.0), (2, 0.3, 1.0))
    p.anchor("lay", (0, top, 0), -Z, Y, w / 2)
    p.anchor("sit_edge", (w * 0.485, top, length * rng.uniform(0.0, 0.2)), Z, X, mt)
    p.anchor("extent", (w / 2, top, length / 2), X, Y, 0.0)


def _door(rng, p):
    dw, dh, dt = rng.uniform(0.75, 0.95), rng.uniform(1.9, 2.15), rng.uniform(0.035, 0.05)
    hinge_left = rng.random() < 0.5
    hx = -dw / 2 if hinge_left else dw / 2
    fw, fd = rng.uniform(0.05, 0.1), dt * rng.uniform(1.6, 2.5)
    p.add("frame", box((fw, dh + fw, fd), (-dw / 2 - fw / 2, (dh + fw) / 2, 0)), box((fw, dh + fw, fd), (dw / 2 + fw / 2, (dh + fw) / 2, 0)),
          box((dw, fw, fd), (0, dh + fw / 2, 0)), material="accent")
    members = p.add("panel", box((dw, dh, dt), (0, dh / 2, 0)))
    if rng.random() < 0.6:  # raised inset panels
        for yc in (dh * 0.28, dh * 0.72):
            members += p.add("panel", box((dw * 0.62, dh * 0.34, 0.006), (0, yc, dt / 2 + 0.003), faces=("+y", "-y", "+x", "-x", "+z")))
    side = -1.0 if hinge_left else 1.0  # direction from the handle towards the hinge
    handle_x = (dw / 2 - 0.07) * (1 if hinge_left else -1)
    hy = rng.uniform(0.95, 1.05)
    lever = rng.uniform(0.1, 0.14)
    for face in (1.0, -1.0):
        zf = face * dt / 2
        rose = Revolve(profile=((0.0, 0.0), (0.0, 0.03), (0.012, 0.028), (0.012, 0.0)),
                       rotation=ROT_Y_TO_Z if face > 0 else rotation_about(X, -math.pi / 2), translation=np.array([handle_x, hy, zf]))
        neck = capsule((handle_x, hy, zf), (handle_x, hy, zf + face * 0.05), 0.009)
        grip = capsule((handle_x, hy, zf + face * 0.05), (handle_x + side * lever, hy, zf + face * 0.05), 0.01)
        members += p.add("handle", rose, neck, grip, material="metal")
    for yy in (0.2, dh - 0.25):
        p.add("frame", tube(0.012, 0.012, yy, yy + 0.1, translation=np.array([hx, 0, dt / 2])), material="metal")
    p.hinge("door", members, (hx, 0, 0), Y if hinge_left else -Y, math.radians(80))
    p.region("push", "panel", (0, 0.2, 0.8), (1, 0.45, 0.85))
    p.region("open", "handle")
    p.anchor("handle", (handle_x + side * lever * 0.55, hy, dt / 2 + 0.05), X, Z, 0.01, hinge="door")
    p.anchor("push", (-handle_x * 0.3, dh * rng.uniform(0.58, 0.68), dt / 2), X, Z, dw / 2, hinge="door")
    p.anchor("extent", (dw / 2 + fw, dh + fw, dt), X, Y, 0.0)


def _cabinet(rng, p, *, w, h, d, wall, doors: list[tuple[float, float, str, float, float]], door_t: float,
             handle: str, shelves: int, floor: float = 0.0) -> None:
    """A box with an open front, an inner cavity with shelves, and hinged doors.

    ``doors`` lists ``(y0, y1, hinge side 'L' or 'R', x0, x1)``; ``handle``
    is ``'bar'`` or ``'knob'``, placed near each door's free edge.
    """
    yc = floor + h / 2
    p.add("body", box((w, h, d), (0, yc, 0), faces=("+x", "-x", "+y", "-y", "-z")))
    iw, ih = w - 2 * wall, h - 2 * wall
    # The front frame around the cavity's opening.
    for size, centre in (((wall, h, wall), (w / 2 - wall / 2, yc, d / 2 - wall / 2)),
                         ((wall, h, wall), (-w / 2 + wall / 2, yc, d / 2 - wall / 2)),
                         ((iw, wall, wall), (0, floor + h - wall / 2, d / 2 - wall / 2)),
                         ((iw, wall, wall), (0, floor + wall / 2, d / 2 - wall / 2))):
        p.add("body", box(size, centre, faces=("+z",)))
    p.add("inside", box((iw, ih, d - wall), (0, yc, wall / 2), faces=("+x", "-x", "+y", "-y", "-z"), inward=True))
    for k in range(shelves):
        y = floor + wall + ih * (k + 1) / (shelves + 1)
        p.add("inside", box((iw, 0.012, d - 2 * wall), (0, y, wall / 2)), material="white")
    zf = d / 2 + door_t
    for k, (y0, y1, side, x0, x1) in enumerate(doors):
        members = p.add("door", box((x1 - x0 - 0.004, y1 - y0, door_t), ((x0 + x1) / 2, (y0 + y1) / 2, d / 2 + door_t / 2)))
        xh, hx = (x0, x1 - 0.05) if side == "L" else (x1, x0 + 0.05)
        if handle == "bar":
            hl = min(0.35, (y1 - y0) * 0.5)
            yb = float(np.clip(1.0, y0 + hl / 2 + 0.05, y1 - hl / 2 - 0.05))
            members += p.add("handle", capsule((hx, yb - hl / 2, zf + 0.04), (hx, yb + hl / 2, zf + 0.04), 0.012),
                             capsule((hx, yb - hl / 2 + 0.02, zf), (hx, yb - hl / 2 + 0.02, zf + 0.04), 0.008),
                             capsule((hx, yb + hl / 2 - 0.02, zf), (hx, yb + hl / 2 - 0.02, zf + 0.04), 0.008), material="metal")
            p.anchor(f"handle{k}", (hx, yb, zf + 0.04), Y, Z, 0.012, hinge=f"door{k}")
        else:
            yb = float(np.clip(1.0, y0 + 0.1, y1 - 0.1)) if y1 - y0 > 0.9 else (y0 + y1) / 2
            members += p.add("handle", Ellipsoid(radii=(0.018, 0.018, 0.014), translation=np.array([hx, yb, zf + 0.025])),
                             capsule((hx, yb, zf), (hx, yb, zf + 0.02), 0.007), material="metal")
            p.anchor(f"handle{k}", (hx, yb, zf + 0.025), Y, Z, 0.018, hinge=f"door{k}")
        # Opening towards +z: a left hinge turns about -y, a right one about +y.
        p.hinge(f"door{k}", members, (xh, 0, d / 2), -Y if side == "L" else Y, math.radians(105))
    p.region("contain", "inside")
    p.region("open", "door")
    p.region("open", "handle")
    p.anchor("interior", (0, floor + wall + ih * 0.5, wall), X, Z, min(iw, ih) / 2)
    p.anchor("extent", (w / 2, floor + h, zf), X, Y, 0.0)


def _refrigerator(rng, p):
    w, h, d = rng.uniform(0.6, 0.9), rng.uniform(1.5, 1.9), rng.uniform(0.6, 0.75)
    side = "L" if rng.random() < 0.5 else "R"
    if rng.random() < 0.5:
        split = h * rng.uniform(0.62, 0.72)
        doors = [(0.0, split - 0.005, side, -w / 2, w / 2), (split + 0.005, h, side, -w / 2, w / 2)]
    else:
        doors = [(0.0, h, side, -w / 2, w / 2)]
    _cabinet(rng, p, w=w, h=h, d=d, wall=0.045, doors=doors, door_t=rng.uniform(0.05, 0.08), handle="bar",
             shelves=int(rng.integers(2, 5)))


def _storage(rng, p):
    w, h, d = rng.uniform(0.5, 1.1), rng.uniform(0.6, 1.8), rng.uniform(0.35, 0.55)
    floor = rng.uniform(0.0, 0.12)
    if floor > 0.03:
        _legs(p, "body", [(w / 2 - 0.03, d / 2 - 0.03), (-w / 2 + 0.03, d / 2 - 0.03), (w / 2 - 0.03, -d / 2 + 0.03),
                          (-w / 2 + 0.03, -d / 2 + 0.03)], floor, 0.04, False)
    top = floor + h
    if w > 0.75 and rng.random() < 0.7:  # two doors meeting in the middle
        doors = [(floor, top, "L", -w / 2, 0.0), (floor, top, "R", 0.0, w / 2)]
    else:
        doors = [(floor, top, "L" if rng.random() < 0.5 else "R", -w / 2, w / 2)]
    _cabinet(rng, p, w=w, h=h, d=d, wall=0.02, doors=doors, door_t=0.02, handle="knob" if rng.random() < 0.5 else "bar",
             shelves=int(rng.integers(1, 4)), floor=floor)


def _microwave(rng, p):
    w, h, d = rng.uniform(0.45, 0.6), rng.uniform(0.26, 0.36), rng.uniform(0.33, 0.45)
    wall = 0.02
    cw = w * rng.uniform(0.66, 0.74)  # cavity and door width; the control panel takes the rest
    p.add("body", box((w, h, d), (0, h / 2, 0), faces=("+x", "-x", "+y", "-y", "-z")))
    x0 = -w / 2 + wall
    ix = cw - 2 * wall
    cavity_c = np.array([x0 + ix / 2 + 0.005, h / 2, wall / 2])
    p.add("inside", box((ix, h - 2 * wall, d - wall), cavity_c, faces=("+x", "-x", "+y", "-y", "-z"), inward=True))
    p.add("inside", *_closed_cylinder(min(ix, d) * 0.38, wall, wall + 0.006, translation=np.array([cavity_c[0], 0.0, wall / 2])), material="white")
    pw = w - cw
    p.add("panel", box((pw, h, 0.01), (w / 2 - pw / 2, h / 2, d / 2 - 0.005), faces=("+z", "+x", "+y", "-y")), material="accent")
    for k in range(int(rng.integers(2, 6))):
        p.add("panel", *_closed_cylinder(0.012, 0.0, 0.008, rotation=ROT_Y_TO_Z, translation=np.array([w / 2 - pw / 2, h * (0.75 - 0.15 * k), d / 2])), material="dark")
    for size, centre in (((cw, wall, wall), (-w / 2 + cw / 2, h - wall / 2, d / 2 - wall / 2)), ((cw, wall, wall), (-w / 2 + cw / 2, wall / 2, d / 2 - wall / 2)),
                         ((wall, h, wall), (-w / 2 + wall / 2, h / 2, d / 2 - wall / 2))):
        p.add("body", box(size, centre, faces=("+z",)))
    dt = 0.03
    members = p.add("door", box((cw, h * 0.97, dt), (-w / 2 + cw / 2, h / 2, d / 2 + dt / 2)))
    members += p.add("door", box((cw * 0.7, h * 0.6, 0.002), (-w / 2 + cw * 0.45, h / 2, d / 2 + dt + 0.001), faces=("+z",)), material="dark")
    hxp = -w / 2 + cw - 0.03
    hl = h * 0.6
    members += p.add("handle", capsule((hxp, h / 2 - hl / 2, d / 2 + dt + 0.03), (hxp, h / 2 + hl / 2, d / 2 + dt + 0.03), 0.01),
                     capsule((hxp, h / 2 - hl / 2 + 0.01, d / 2 + dt), (hxp, h / 2 - hl / 2 + 0.01, d / 2 + dt + 0.03), 0.007),
                     capsule((hxp, h / 2 + hl / 2 - 0.01, d / 2 + dt), (hxp, h / 2 + hl / 2 - 0.01, d / 2 + dt + 0.03), 0.007), material="metal")
    p.hinge("door0", members, (-w / 2, 0, d / 2), -Y, math.radians(100))
    p.region("contain", "inside")
    p.region("open", "door")
    p.region("open", "handle")
    p.anchor("handle0", (hxp, h / 2, d / 2 + dt + 0.03), Y, Z, 0.01, hinge="door0")
    p.anchor("interior", (cavity_c[0], wall + 0.02, 0.0), X, Z, min(ix, h) / 2)
    p.anchor("extent", (w / 2, h, d / 2 + dt), X, Y, 0.0)


def _dishwasher(rng, p):
    w, h, d = rng.uniform(0.55, 0.62), rng.uniform(0.8, 0.88), rng.uniform(0.55, 0.62)
    wall, plinth = 0.03, rng.uniform(0.08, 0.12)
    p.add("body", box((w, h, d), (0, h / 2, 0), faces=("+x", "-x", "+y", "-y", "-z")))
    p.add("body", box((w, plinth, 0.02), (0, plinth / 2, d / 2 - 0.04)), material="accent")
    top = h - wall
    ih = top - plinth
    p.add("inside", box((w - 2 * wall, ih, d - wall), (0, plinth + ih / 2, wall / 2), faces=("+x", "-x", "+y", "-y", "-z"), inward=True))
    for frac in (0.2, 0.62):  # two racks: a frame and a few wires
        y = plinth + ih * frac
        rw, rd = w - 2 * wall - 0.03, d - 2 * wall - 0.04
        for sgn in (1, -1):
            p.add("inside", capsule((-rw / 2, y, sgn * rd / 2), (rw / 2, y, sgn * rd / 2), 0.005), material="metal")
            p.add("inside", capsule((sgn * rw / 2, y, -rd / 2), (sgn * rw / 2, y, rd / 2), 0.005), material="metal")
        for k in range(5):
            x = -rw / 2 + rw * (k + 0.5) / 5
            p.add("inside", capsule((x, y, -rd / 2), (x, y, rd / 2), 0.003), material="metal")
    for size, centre in (((wall, h, wall), (w / 2 - wall / 2, h / 2, d / 2 - wall / 2)), ((wall, h, wall), (-w / 2 + wall / 2, h / 2, d / 2 - wall / 2)),
                         ((w, wall, wall), (0, h - wall / 2, d / 2 - wall / 2))):
        p.add("body", box(size, centre, faces=("+z",)))
    dt = 0.05
    door_h = h - plinth
    members = p.add("door", box((w, door_h, dt), (0, plinth + door_h / 2, d / 2 + dt / 2)))
    members += p.add("door", box((w * 0.96, door_h * 0.1, 0.003), (0, h - door_h * 0.07, d / 2 + dt + 0.0015), faces=("+z",)), material="dark")
    yb = h - door_h * 0.17
    members += p.add("handle", capsule((-w * 0.35, yb, d / 2 + dt + 0.03), (w * 0.35, yb, d / 2 + dt + 0.03), 0.011),
                     capsule((-w * 0.33, yb, d / 2 + dt), (-w * 0.33, yb, d / 2 + dt + 0.03), 0.007),
                     capsule((w * 0.33, yb, d / 2 + dt), (w * 0.33, yb, d / 2 + dt + 0.03), 0.007), material="metal")
    p.hinge("door0", members, (0, plinth, d / 2), X, math.radians(90))
    p.region("contain", "inside")
    p.region("open", "door")
    p.region("open", "handle")
    p.anchor("handle0", (w * rng.uniform(-0.15, 0.15), yb, d / 2 + dt + 0.03), X, Z, 0.011, hinge="door0")
    p.anchor("interior", (0, plinth + ih * 0.62, 0.0), X, Z, w / 2)
    p.anchor("extent", (w / 2, h, d / 2 + dt), X, Y, 0.0)


def _faucet(rng, p):
    rb, rc = rng.uniform(0.025, 0.035), rng.uniform(0.012, 0.02)
    hc = rng.uniform(0.1, 0.22)
    p.add("base", *_closed_cylinder(rb, 0.0, 0.012), material="metal")
    p.add("column", tube(rc, rc * 0.95, 0.012, hc), material="metal")
    rs = rc * rng.uniform(0.55, 0.8)
    ls = rng.uniform(0.1, 0.2)
    if rng.random() < 0.5:  # a straight spout with a short downturn
        ys = hc * rng.uniform(0.6, 0.85)
        start, end = np.array([0, ys, 0.0]), np.array([0, ys + ls * 0.1, ls])
        p.add("spout", capsule(start, end, rs), material="metal")
        outlet = end + np.array([0, -0.03, 0.0])
        p.add("spout", capsule(end, outlet, rs * 0.9), material="metal")
        grip = start + (end - start) * 0.55
        axis = end - start
    else:  # a gooseneck: half a torus in the yz plane
        big = ls / 2
        ring = Torus(major=big, minor=rs, arc=(0.5, 1.0), rotation=rotation_about(Y, math.pi / 2) @ ROT_XZ_TO_XY,
                     translation=np.array([0.0, hc, big]))
        p.add("spout", ring, material="metal")
        outlet = np.array([0.0, hc - 0.01, ls])
        grip = np.array([0.0, hc + big * 0.95, big * 0.7])
        axis = np.array([0.0, -0.3, 1.0])
    p.add("column", disc(rc * 0.95, hc), material="metal")
    ll = rng.uniform(0.06, 0.09)
    if rng.random() < 0.5:  # a lever on top, pointing back
        pivot = np.array([0, hc + 0.012, 0.0])
        tipp = pivot + np.array([0, ll * 0.35, -ll])
        p.add("lever", *_closed_cylinder(rc * 0.8, hc, hc + 0.015), material="accent")
        p.add("lever", capsule(pivot, tipp, 0.007), material="accent")
        normal = np.array([0, 1.0, 0.0])
    else:  # a lever on the side
        pivot = np.array([rc, hc * 0.8, 0.0])
        tipp = pivot + np.array([ll, ll * 0.25, -ll * 0.2])
        p.add("lever", *_closed_cylinder(rc * 0.7, 0, 0.015, rotation=ROT_Y_TO_X, translation=pivot - [0.002, 0, 0]), material="accent")
        p.add("lever", capsule(pivot, tipp, 0.007), material="accent")
        normal = np.array([0, 1.0, 0.0])
    p.region("open", "lever")
    p.region("grasp", "spout")
    p.anchor("lever", pivot + (tipp - pivot) * 0.7, tipp - pivot, normal, 0.007)
    p.anchor("spout", grip, axis, np.array([0, 1.0, 0.0]), rs)
    p.anchor("outlet", outlet, -Y, -Y, rs)


def _bag(rng, p):
    w, h, d = rng.uniform(0.26, 0.42), rng.uniform(0.18, 0.32), rng.uniform(0.08, 0.16)
    wt = w * rng.uniform(0.75, 1.0)
    poly = ((-w / 2, 0.0), (w / 2, 0.0), (wt / 2, h), (-wt / 2, h))
    p.add("body", Prism(polygon=poly, thickness=d, open_edges=(2,)))
    t = 0.006
    inner = ((-w / 2 + t, t), (w / 2 - t, t), (wt / 2 - t, h), (-wt / 2 + t, h))
    p.add("inside", Prism(polygon=inner, thickness=d - 2 * t, open_edges=(2,), inward=True), material="fabric")
    for z in (d / 2 - t / 2, -d / 2 + t / 2):
        p.add("rim", box((wt, 0.004, t), (0, h, z)))
    if rng.random() < 0.5:
        p.add("body", box((wt * 0.9, 0.012, 0.004), (0, h * 0.8, d / 2 + 0.002), faces=("+z", "+y", "-y")), material="accent")
    big, small = wt * rng.uniform(0.22, 0.33), rng.uniform(0.006, 0.01)
    for z in (d / 2 - 0.02, -d / 2 + 0.02):
        p.add("handle", Torus(major=big, minor=small, arc=(0.5, 1.0), rotation=ROT_XZ_TO_XY, translation=np.array([0, h, z])), material="accent")
    p.region("contain", "inside", (1, 0.0, 0.85))
    p.region("open", "rim")
    p.region("open", "body", (1, 0.9, 1.0))
    p.region("open", "inside", (1, 0.9, 1.0))
    p.region("grasp", "body", (0, 0.0, 0.12), (1, 0.25, 0.85))
    p.region("grasp", "body", (0, 0.88, 1.0), (1, 0.25, 0.85))
    p.region("lift", "handle", (0, 0.2, 0.8))
    p.anchor("handles_top", (0, h + big, 0), X, Y, d / 2 - 0.01)
    p.anchor("side", ((w + wt) / 4 - 0.01, h * 0.55, 0), Y, X, d / 2)
    p.anchor("opening", (0, h, 0), X, Y, wt / 2)
    p.anchor("rim_front", (wt * 0.15, h, d / 2), X, Z, 0.005)
    p.anchor("rim_back", (-wt * 0.15, h, -d / 2), X, -Z, 0.005)


GENERATORS: dict[str, Callable[[np.random.Generator, _Parts], None]] = {
    "Vase": _vase, "Display": _display, "Bed": _bed, "Microwave": _microwave, "Door": _door,
    "Earphone": _earphone, "Bottle": _bottle, "Bowl": _bowl, "Laptop": _laptop, "Clock": _clock,
    "Scissors": _scissors, "Mug": _mug, "Faucet": _faucet, "StorageFurniture": _storage, "Bag": _bag,
    "Chair": _chair, "Dishwasher": _dishwasher, "Refrigerator": _refrigerator, "Table": _table,
    "Hat": _hat, "Keyboard": _keyboard, "Knife": _knife, "TrashCan": _trashcan,
}


def _generate(class_name: str, rng: np.random.Generator) -> _Parts:
    if class_name not in GENERATORS:
        raise InputError(f"unknown object class {class_name!r}, expected one of {', '.join(OBJECTS)}")
    parts = _Parts()
    GENERATORS[class_name](rng, parts)
    return parts


def object_primitives(class_name: str, rng: np.random.Generator) -> tuple[Primitive, ...]:
    """The primitives of a random instance of a class, without its point cloud (what
    :func:`make_object` draws first from ``rng``)."""
    return tuple(_generate(class_name, rng).prims)


def make_object(class_name: str, rng: np.random.Generator, *, num_points: int = NUM_POINTS) -> SynthObject:
    """Generate one random instance of a PIAD class with its point cloud.

    Args:
        class_name: one of :data:`iag.constants.OBJECTS`.
        rng: drives every random choice (proportions, optional parts, the
            sampled points, the shape id): the same generator state gives
            the same object.
        num_points: points sampled on the surface (area-weighted, every
            part at least :data:`MIN_POINTS_PER_PART`), in random order.

    Returns:
        :class:`SynthObject` with ``points [num_points, 3]`` in metres.

    Raises:
        InputError: unknown class name.
    """
    parts = _generate(class_name, rng)
    missing = set(OBJECT_AFFORDANCES[class_name]) - set(parts.functional)
    assert not missing, f"{class_name} generator lacks regions for {missing}"
    prims = tuple(parts.prims)
    sample = sample_surface(prims, num_points, rng, min_per_part=MIN_POINTS_PER_PART)
    order = rng.permutation(num_points)
    shape_id = hashlib.md5(rng.bytes(16)).hexdigest()
    return SynthObject(
        class_name=class_name,
        shape_id=shape_id,
        primitives=prims,
        points=sample.points[order],
        normals=sample.normals[order],
        prim_index=sample.prim[order],
        local=sample.local[order],
        functional={k: tuple(v) for k, v in parts.functional.items()},
        anchors=dict(parts.anchors),
        hinges=dict(parts.hinges),
    )
