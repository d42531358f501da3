"""Interaction scenes: for every (class, affordance) pair, how a subject meets the object.

(Longer than the ~700 lines a module usually gets: it is a table of
independent recipes, one per (class, affordance) pair, read one at a time.)

A recipe poses the object (opens a door, tilts a mug), places a subject in
contact with the part that affords the action, adds props that make the
action unmistakable (a stream for pour, contents for contain, a loaf under
a cutting blade), and says from where the camera should look. The cue is
kept strong and consistent per affordance, since the network that learns
from these images is small and trained from scratch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from iag.synth.geometry import Box, Ellipsoid, Primitive, Revolve, box, capsule, disc, rotation_about
from iag.synth.objects import Anchor, SynthObject
from iag.synth.subjects import Subject, figure, grip_hand, pinch_hand, press_hand

__all__ = ["Scene", "SCENES", "build_scene"]

X, Y, Z = np.eye(3)


@dataclasses.dataclass
class Scene:
    """What to render for one interaction image.

    ``obj``: the object's primitives as posed; ``subject``; ``props``
    (materials name their colours); the camera's preferred ``azimuth`` and
    its ``spread`` (degrees, 0 = from +z), ``elevation`` range (degrees);
    ``ground``: height of a floor or table plane drawn behind, or None;
    ``screen_on``: screens show content. Props whose part is ``"setting"``
    (a desk, a board) are drawn but not framed.
    """

    obj: list[Primitive]
    subject: Subject
    props: list[Primitive]
    azimuth: float
    spread: float
    elevation: tuple[float, float]
    ground: float | None = 0.0
    screen_on: bool = False


# ------------------------------------------------------------------ helpers


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _az(direction) -> float:
    """Azimuth (degrees) of a camera placed in ``direction`` from the object."""
    return math.degrees(math.atan2(float(direction[0]), float(direction[2])))


class _Pose:
    """An object's primitives and anchors under hinge openings and rigid motions."""

    def __init__(self, obj: SynthObject):
        self.obj = obj
        self.prims = list(obj.primitives)
        self.anchors = dict(obj.anchors)

    def open(self, hinge: str, angle: float) -> _Pose:
        h = self.obj.hinges[hinge]
        rot, t = h.motion(angle)
        for i in h.members:
            self.prims[i] = self.prims[i].moved(rot, t)
        for name, a in self.anchors.items():
            if a.hinge == hinge:
                self.anchors[name] = a.moved(rot, t)
        return self

    def move(self, rotation: np.ndarray, translation=(0.0, 0.0, 0.0)) -> _Pose:
        self.prims = [p.moved(rotation, translation) for p in self.prims]
        self.anchors = {k: a.moved(rotation, translation) for k, a in self.anchors.items()}
        return self

    def tilt(self, axis, angle: float, pivot) -> _Pose:
        rot = rotation_about(axis, angle)
        pivot = np.asarray(pivot, dtype=np.float64)
        return self.move(rot, pivot - rot @ pivot)

    def drop_part(self, part: str) -> list[Primitive]:
        removed = [p for p in self.prims if p.part == part]
        self.prims = [p for p in self.prims if p.part != part]
        return removed

    def a(self, name: str) -> Anchor:
        return self.anchors[name]


def _sphere(centre, r: float, material: str) -> Ellipsoid:
    return Ellipsoid(radii=(r, r, r), translation=np.asarray(centre, dtype=np.float64), part="prop", material=material)


def _prop(prim: Primitive, material: str) -> Primitive:
    return prim.with_part("prop", material)


def _stream(start, velocity, ground: float, radius: float, material: str = "liquid", drop: float = 0.25) -> list[Primitive]:
    """A falling stream from ``start`` with initial ``velocity`` (m/s), as capsules."""
    start = np.asarray(start, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    fall = max(min(start[1] - ground, drop), 0.05)
    t_end = math.sqrt(2 * fall / 9.81) + 0.02
    ts = np.linspace(0, t_end, 9)
    pts = start + v * ts[:, None] - 0.5 * 9.81 * np.outer(ts**2, Y)
    return [capsule(pts[i], pts[i + 1], radius * (1 - 0.03 * i), part="prop", material=material) for i in range(len(pts) - 1)]


def _falling_items(start, velocity, ground: float, size: float, rng, material: str = "paper", count: int = 4) -> list[Primitive]:
    start = np.asarray(start, dtype=np.float64)
    out = []
    for k in range(count):
        t = 0.05 + 0.07 * k
        p = start + np.asarray(velocity) * t - 0.5 * 9.81 * t * t * Y + rng.normal(0, size * 0.5, 3)
        if p[1] - size > ground:
            out.append(_sphere(p, size * rng.uniform(0.7, 1.1), material))
    return out


def _lowest_on_circle(centre_local, radius: float, rotation: np.ndarray, translation) -> np.ndarray:
    """The lowest point of a horizontal circle of the unposed object after a rigid motion."""
    ang = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    ring = np.asarray(centre_local) + radius * np.stack([np.cos(ang), np.zeros_like(ang), np.sin(ang)], axis=1)
    moved = ring @ rotation.T + np.asarray(translation)
    return moved[np.argmin(moved[:, 1])]


def _random_side(rng, around=None, spread: float = 70.0) -> np.ndarray:
    """A horizontal unit vector within ``spread`` degrees of ``around`` (any way if None)."""
    base = 0.0 if around is None else math.atan2(around[0], around[2])
    a = base + math.radians(rng.uniform(-spread, spread)) if around is not None else rng.uniform(0, 2 * math.pi)
    return np.array([math.sin(a), 0.0, math.cos(a)])


def _wrap(anchor: Anchor, side: np.ndarray, rng, *, left: bool | None = None, radius: float | None = None, **kw) -> Subject:
    """A hand around a vessel's body at ``anchor``, its palm on ``side`` (horizontal)."""
    left = bool(rng.random() < 0.3) if left is None else left
    r = anchor.radius if radius is None else radius
    tangent = np.cross(anchor.axis, side)
    arm = kw.pop("arm_dir", None)
    if arm is None:
        arm = _unit(side * 0.7 + tangent * (0.6 if left else -0.6) - anchor.axis * 0.25)
    return grip_hand(anchor.point, anchor.axis, -side, r, thumb_dir=anchor.axis, left=left, arm_dir=arm, **kw)


def _vessel_pour(pose: _Pose, rng, *, height: float, rim_centre, rim_radius: float, grip: str, stream_radius: float,
                 items: bool = False) -> tuple[list[Primitive], Subject]:
    """Tilt a vessel over its rim towards -x, lifted; a hand holds it and a stream falls from the rim."""
    angle = math.radians(rng.uniform(65, 115) if not items else rng.uniform(45, 75))
    lift = height * rng.uniform(0.3, 0.8) + 0.04
    rot = rotation_about(Z, angle)
    pivot = np.array([0.0, height * 0.5, 0.0])
    trans = pivot - rot @ pivot + Y * lift
    pose.move(rot, trans)
    lip = _lowest_on_circle(rim_centre, rim_radius, rot, trans)
    direction = rot @ np.array([-1.0, 0.3, 0.0])
    if items:
        props = _falling_items(lip, direction * 0.6, 0.0, rim_radius * 0.15, rng)
    else:
        props = _stream(lip, direction * 0.35, 0.0, stream_radius, material="liquid")
    a = pose.a(grip)
    if grip == "handle":
        hand = grip_hand(a.point, a.axis, -a.normal, a.radius, thumb_dir=a.axis, left=bool(rng.random() < 0.3),
                         arm_dir=_unit(a.normal * 0.6 + Z * 0.7 + Y * 0.2))
    else:
        up = _unit(Y - a.axis * float(Y @ a.axis))
        side = _unit(up * 0.8 + Z * 0.6)
        side = _unit(side - a.axis * float(side @ a.axis))
        hand = grip_hand(a.point, a.axis, -side, a.radius, thumb_dir=-a.axis if float(a.axis @ X) > 0 else a.axis,
                         left=False, arm_dir=_unit(side * 0.6 + X * 0.6 + Z * 0.3))
    return props, hand


# ----------------------------------------------------------------- vessels


def _mug_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("handle")
    left = bool(rng.random() < 0.4)
    back = -Z if left else Z  # the wrist sits on this side of the handle
    hand = grip_hand(a.point, a.axis, -a.normal, a.radius, thumb_dir=Y, left=left, arm_dir=_unit(back * 0.8 + X * 0.45 - Y * 0.2))
    if rng.random() < 0.5:  # lifted off the table
        lift = rng.uniform(0.03, 0.12)
        pose.move(np.eye(3), Y * lift)
        hand = hand.moved(np.eye(3), Y * lift)
    return Scene(pose.prims, hand, [], _az(X * 0.7 + back * 0.7), 45, (5, 35))


def _wrapgrasp(obj, rng, *, spread_around=None, two_hands: bool = False, lift: float | None = None):
    pose = _Pose(obj)
    a = pose.a("body")
    side = _random_side(rng, spread_around if spread_around is not None else a.normal, 70)
    if two_hands:  # a right hand and a left one (the draw that picks a single hand's side is spent all the same)
        rng.random()
        hand = _wrap(a, side, rng, left=False) + _wrap(a, -side, rng, left=True)
    else:
        hand = _wrap(a, side, rng)
    if lift is None:
        lift = rng.uniform(0.0, 0.1) if rng.random() < 0.5 else 0.0
    if lift:
        pose.move(np.eye(3), Y * lift)
        hand = hand.moved(np.eye(3), Y * lift)
    # Seen from beside the hand, so that both the hand and the body show.
    view = _az(side) + rng.choice([-1.0, 1.0]) * rng.uniform(35, 100)
    return Scene(pose.prims, hand, [], view, 0, (20, 45) if two_hands else (5, 35))


def _place_into(rng, opening: Anchor, item_r: float, material: str = "item") -> tuple[list[Primitive], Subject]:
    """A hand from above placing a small item into an opening, the item at the opening's level."""
    item = opening.point + Y * (item_r * 0.3) + _random_side(rng) * opening.radius * rng.uniform(0.0, 0.4)
    if rng.random() < 0.5:
        prop = _prop(box((item_r * 1.6,) * 3, item, rotation=rotation_about(Y, rng.uniform(0, 1))), material)
    else:
        prop = _sphere(item, item_r, material)
    hand = pinch_hand(item, item_r, _random_side(rng), left=bool(rng.random() < 0.3))
    return [prop], hand


def _pour_recipe(rim: str, *, grip: str, stream_radius: float, tip: str | None = None,
                 drop: str | None = None) -> Callable:
    """A vessel tipped over its ``rim`` anchor, held by ``grip``; ``tip`` (default: the rim) sets how high
    it is lifted, and part ``drop`` (a cap) is removed first."""

    def recipe(obj, rng):
        pose = _Pose(obj)
        o, top = obj.anchors[rim], obj.anchors[tip or rim]
        if drop is not None:
            pose.drop_part(drop)
        props, hand = _vessel_pour(pose, rng, height=top.point[1], rim_centre=o.point, rim_radius=o.radius, grip=grip,
                                   stream_radius=stream_radius)
        return Scene(pose.prims, hand, props, rng.uniform(-40, 40), 0, (0, 25))

    return recipe


_mug_pour = _pour_recipe("opening", grip="handle", stream_radius=0.005)
_bottle_pour = _pour_recipe("mouth", tip="cap", drop="cap", grip="body", stream_radius=0.005)
_bowl_pour = _pour_recipe("opening", grip="body", stream_radius=0.006)


def _mug_contain(obj, rng):
    pose = _Pose(obj)
    o = pose.a("opening")
    fill = o.point[1] * rng.uniform(0.6, 0.8)
    props = [_prop(disc(o.radius * 0.98, fill), "coffee" if rng.random() < 0.6 else "liquid")]
    extra, hand = _place_into(rng, o, o.radius * rng.uniform(0.25, 0.35))
    return Scene(pose.prims, hand, props + extra, rng.uniform(-180, 180), 0, (35, 60))


def _bottle_contain(obj, rng):
    pose = _Pose(obj)
    cap = pose.drop_part("cap")
    m = pose.a("mouth")
    yn, rn = m.point[1], m.radius
    top = yn + rng.uniform(0.05, 0.08)
    wide = rn * rng.uniform(2.8, 3.6)
    funnel = _prop(Revolve(profile=((yn - 0.02, rn * 0.7), (yn + 0.01, rn * 0.8), (top, wide))), "item")
    props = [funnel] + _stream((0, top + 0.2, 0), (0, 0, 0), top - 0.01, 0.004)
    # The removed cap lies beside the bottle.
    lie = rotation_about(X, math.pi / 2)
    spot = _random_side(rng) * rng.uniform(0.08, 0.14)
    props += [_prop(p.moved(np.eye(3), -Y * yn).moved(lie, spot + Y * 0.015), "accent") for p in cap]
    # The hand holds the funnel by its spout, where it sits in the bottle's mouth.
    side = _random_side(rng)
    hand = grip_hand((0.0, yn + 0.012, 0.0), Y, -side, rn * 0.85, thumb_dir=Y, left=bool(rng.random() < 0.3),
                     arm_dir=_unit(side * 0.9 + np.cross(Y, side) * 0.3 + Y * 0.1))
    return Scene(pose.prims, hand, props, _az(side) + rng.choice([-1.0, 1.0]) * rng.uniform(50, 100), 0, (5, 30))


def _bottle_open(obj, rng):
    pose = _Pose(obj)
    c = pose.a("cap")
    # The cap is a little unscrewed: raised and tipped.
    tip = rotation_about(X, math.radians(rng.uniform(5, 20)))
    lift = Y * rng.uniform(0.004, 0.012)
    for i, p in enumerate(pose.prims):
        if p.part == "cap":
            pose.prims[i] = p.moved(tip, c.point - tip @ c.point + lift)
    side = _random_side(rng)
    hand = grip_hand(c.point + lift, Y, -side, c.radius, thumb_dir=Y, left=bool(rng.random() < 0.3),
                     arm_dir=_unit(side * 0.8 - Y * 0.35))
    return Scene(pose.prims, hand, [], _az(side) + rng.uniform(-50, 50), 0, (5, 35))


def _bowl_contain(obj, rng):
    pose = _Pose(obj)
    o, inner = pose.a("opening"), pose.a("interior")
    r_f = o.radius * rng.uniform(0.22, 0.3)
    material = "fruit"
    props = []
    for k in range(int(rng.integers(3, 7))):
        ang = rng.uniform(0, 2 * math.pi)
        d = inner.radius * rng.uniform(0.0, 0.75)
        props.append(_sphere(inner.point + np.array([math.cos(ang) * d, r_f * 0.6 + k * r_f * 0.15, math.sin(ang) * d]), r_f, material))
    extra, hand = _place_into(rng, o, r_f, material)
    return Scene(pose.prims, hand, props + extra, rng.uniform(-180, 180), 0, (35, 60))


def _vase_contain(obj, rng):
    pose = _Pose(obj)
    o = pose.a("opening")
    h = o.point[1]
    props = []
    for k in range(int(rng.integers(3, 7))):
        side = _random_side(rng)
        base = np.array([0.0, h * 0.7, 0.0]) + side * o.radius * 0.4
        top = np.array([0.0, h + rng.uniform(0.15, 0.3), 0.0]) + side * rng.uniform(0.04, 0.14)
        props.append(capsule(base, top, 0.004, part="prop", material="plant"))
        props.append(_sphere(top, rng.uniform(0.028, 0.045), "flower"))
    grip_y = h + rng.uniform(0.03, 0.06)
    side = _random_side(rng)
    hand = grip_hand((0, grip_y, 0), Y, -side, 0.012, thumb_dir=Y, left=bool(rng.random() < 0.3),
                     arm_dir=_unit(side * 0.8 + Y * 0.2 + np.cross(Y, side) * 0.4))
    return Scene(pose.prims, hand, props, _az(side) + rng.uniform(-60, 60), 0, (5, 35))


def _trash_open(obj, rng):
    pose = _Pose(obj).open("lid", math.radians(rng.uniform(35, 70)))
    a = pose.a("lid_handle")
    hand = grip_hand(a.point, a.axis, -a.normal, a.radius, thumb_dir=X, left=bool(rng.random() < 0.3),
                     arm_dir=_unit(a.normal * 0.5 + Z * 0.8))
    return Scene(pose.prims, hand, [], rng.uniform(-60, 60), 0, (10, 35))


def _trash_contain(obj, rng):
    pose = _Pose(obj).open("lid", math.radians(rng.uniform(95, 110)))
    o = pose.a("opening")
    props = []
    size = o.radius * 0.22
    for k in range(int(rng.integers(2, 6))):
        ang, d = rng.uniform(0, 2 * math.pi), o.radius * rng.uniform(0, 0.6)
        props.append(_sphere(np.array([math.cos(ang) * d, o.point[1] * rng.uniform(0.6, 0.85), math.sin(ang) * d]), size, "paper"))
    extra, hand = _place_into(rng, o, size, "paper")
    return Scene(pose.prims, hand, props + extra, rng.uniform(-70, 70), 0, (35, 60))


def _trash_pour(obj, rng):
    pose = _Pose(obj).open("lid", math.radians(110))
    o = obj.anchors["opening"]
    props, _ = _vessel_pour(pose, rng, height=o.point[1], rim_centre=o.point, rim_radius=o.radius, grip="body",
                            stream_radius=0.0, items=True)
    a = pose.a("rim_front")
    hand = grip_hand(a.point, a.axis, -a.normal, 0.01, thumb_dir=a.axis, left=False, arm_dir=_unit(a.normal * 0.7 + Y * 0.4))
    b = pose.a("body")
    side = _unit(np.cross(b.axis, Z))
    hand = hand + _wrap(b, side if side[1] > 0 else -side, rng, left=True)
    return Scene(pose.prims, hand, props, rng.uniform(-35, 35), 0, (0, 25))


# ------------------------------------------------------------------ blades


def _board(centre_x: float, size=(0.32, 0.02, 0.22)) -> Primitive:
    return box(size, (centre_x, size[1] / 2, 0.0), part="setting", material="board")


def _held_in_air(pose: _Pose, hand: Subject, rng, tilt: float = 25.0) -> tuple[list[Primitive], Subject]:
    """Turn an object and the hand holding it together to a random attitude, lifted."""
    rot = rotation_about(Y, rng.uniform(0, 2 * math.pi)) @ rotation_about(X, math.radians(rng.uniform(-tilt, tilt)))
    lift = Y * 0.3
    pose.move(rot, lift)
    return pose.prims, hand.moved(rot, lift)


def _knife_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("handle")
    hand = grip_hand(a.point, X, -Y, a.radius, thumb_dir=X, arm_dir=_unit(-X * 0.8 + Y * 0.3 + Z * 0.3))
    prims, hand = _held_in_air(pose, hand, rng)
    return Scene(prims, hand, [], rng.uniform(-180, 180), 0, (5, 40), ground=None)


def _blade_cut(obj, rng, *, sheet: bool):
    pose = _Pose(obj)
    e = pose.a("edge")
    if sheet:  # scissors closing on a sheet of paper
        paper = _prop(box((0.14, 0.0008, 0.18), (e.point[0] + 0.05, 0.0, 0.0)), "paper")
        a = pose.a("handle")
        hand = grip_hand(a.point, a.axis, Z, a.radius, thumb_dir=Y, arm_dir=_unit(-X * 0.8 + Z * 0.2 - Y * 0.2))
        rot = rotation_about(Y, rng.uniform(0, 2 * math.pi)) @ rotation_about(X, math.radians(rng.uniform(-15, 15)))
        lift = Y * 0.25
        pose.move(rot, lift)
        return Scene(pose.prims, hand.moved(rot, lift), [paper.moved(rot, lift)], rng.uniform(-180, 180), 0, (15, 50), ground=None)
    board_top = 0.02
    loaf_h = rng.uniform(0.05, 0.09)
    loaf = _prop(box((rng.uniform(0.1, 0.16), loaf_h, rng.uniform(0.08, 0.11)), (0, board_top + loaf_h / 2, 0)), "bread")
    # The blade's edge sinks a little into the loaf.
    shift = np.array([-e.point[0], board_top + loaf_h - 0.015 - e.point[1], 0.0])
    pose.move(np.eye(3), shift)
    a = pose.a("handle")
    hand = grip_hand(a.point, X, -Y, a.radius, thumb_dir=X, arm_dir=_unit(-X * 0.8 + Y * 0.35 + Z * 0.3))
    return Scene(pose.prims, hand, [loaf, _board(0.0)], rng.uniform(-70, 70), 0, (10, 40))


def _blade_stab(obj, rng, *, target: str):
    pose = _Pose(obj)
    pose.move(rotation_about(Z, -math.pi / 2))  # the tip points down
    t = pose.a("tip")
    board_top = 0.02
    if target == "fruit":
        r = rng.uniform(0.035, 0.05)
        centre = np.array([0.0, board_top + r, 0.0])
        props = [_sphere(centre, r, "fruit"), _board(0.0)]
        goal = centre + Y * r * 0.1
    else:
        s = rng.uniform(0.08, 0.14)
        props = [_prop(box((s, s * 0.8, s), (0, board_top + s * 0.4, 0)), "item"), _board(0.0)]
        goal = np.array([0.0, board_top + s * 0.8 - 0.015, 0.0])
    pose.move(np.eye(3), goal - t.point)
    a = pose.a("handle")
    hand = grip_hand(a.point, a.axis, -Z, a.radius, thumb_dir=Y, arm_dir=_unit(Z * 0.65 + Y * 0.6 + X * 0.2))
    return Scene(pose.prims, hand, props, rng.uniform(-60, 60), 0, (10, 35))


def _scissors_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("handle")
    hand = grip_hand(a.point, a.axis, Z, a.radius, thumb_dir=Y, arm_dir=_unit(-X * 0.8 + Z * 0.3 - Y * 0.2))
    prims, hand = _held_in_air(pose, hand, rng)
    return Scene(prims, hand, [], rng.uniform(-180, 180), 0, (5, 45), ground=None)


# ----------------------------------------------------------------- wearables


def _bust_frame(subject: Subject, head: np.ndarray) -> Subject:
    """Keep only the head and shoulders in frame."""
    return Subject(subject.primitives, np.array([head + Y * 0.12, head - Y * 0.3 + X * 0.2, head - Y * 0.3 - X * 0.2, head - Y * 0.35]))


def _head_figure(head_centre: np.ndarray, head_half_width: float) -> Subject:
    """A standing figure whose head (of the given half width) is centred at ``head_centre``, framed as a bust."""
    scale = float(np.clip(head_half_width / 0.078, 0.88, 1.2))
    pelvis = head_centre - Y * 0.67 * scale - Z * 0.01 * scale
    person = figure(pelvis, Z, scale=scale)
    return _bust_frame(person, head_centre)


def _hat_wear(obj, rng):
    pose = _Pose(obj)
    a = pose.a("head")
    head = a.point - Y * 0.025
    person = _head_figure(head, a.radius * 0.9)
    return Scene(pose.prims, person, [], rng.uniform(-75, 75), 0, (-5, 20), ground=None)


def _hat_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("brim")
    hand = grip_hand(a.point, a.axis, -a.normal, a.radius + 0.004, thumb_dir=X, arm_dir=_unit(a.normal * 0.7 - Y * 0.5 + X * 0.3))
    prims, hand = _held_in_air(pose, hand, rng, tilt=30)
    return Scene(prims, hand, [], rng.uniform(-180, 180), 0, (0, 40), ground=None)


def _earphone_listen(obj, rng):
    pose = _Pose(obj)
    a = pose.a("head")
    person = _head_figure(a.point, a.radius)
    return Scene(pose.prims, person, [], rng.uniform(-80, 80), 0, (-5, 20), ground=None)


def _earphone_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("band_top")
    hand = grip_hand(a.point, a.axis, -a.normal, a.radius, thumb_dir=X, arm_dir=_unit(Y * 0.8 + Z * 0.5))
    rot = rotation_about(Y, rng.uniform(0, 2 * math.pi))
    pose.move(rot, Y * 0.3)
    return Scene(pose.prims, hand.moved(rot, Y * 0.3), [], rng.uniform(-180, 180), 0, (-5, 30), ground=None)


# -------------------------------------------------------------- electronics


def _desk(centre, size=(1.2, 0.03, 0.7)) -> Primitive:
    """A desk top under the object; part "setting": drawn, but not framed."""
    c = np.asarray(centre, dtype=np.float64)
    return box(size, c - Y * size[1] / 2, faces=("+y", "+z", "+x", "-x"), part="setting", material="board")


def _viewer(obj, rng, *, desk: bool, sitting: bool):
    """A person seen over the shoulder, looking at a lit screen."""
    pose = _Pose(obj)
    s = pose.a("screen")
    normal = _unit(s.normal * np.array([1.0, 0.0, 1.0]))
    lateral = np.cross(Y, normal)
    dist = s.radius * rng.uniform(1.2, 1.8) + 0.3
    side = 1.0 if rng.random() < 0.5 else -1.0
    head = (s.point + normal * dist + lateral * side * (s.radius * rng.uniform(0.9, 1.3) + 0.12)
            + Y * (s.radius * rng.uniform(0.2, 0.5) if desk else rng.uniform(-0.05, 0.05)))
    face = _unit(s.point - head)
    pelvis = head - Y * 0.67 - normal * 0.05
    if sitting:
        knees = pelvis - normal * 0.45 + Y * 0.02
        feet = (knees - lateral * 0.1 - Y * 0.45, knees + lateral * 0.1 - Y * 0.45)
        person = figure(pelvis, -normal, feet=feet, knee_bend=-normal + Y, head_turn=face)
    else:
        person = figure(pelvis, -normal, head_turn=face)
    person = Subject(person.primitives, np.array([head + Y * 0.1, head - Y * 0.25 + lateral * 0.2, head - Y * 0.25 - lateral * 0.2]))
    props = [_desk(-normal * 0.1)] if desk else []
    # Over the shoulder: from behind the viewer and a little to its side, its head against the screen's edge.
    az = _az(normal) + side * rng.uniform(5, 25)
    return Scene(pose.prims, person, props, az, 6, (8, 25), ground=None if not desk else 0.0, screen_on=True)


def _press(obj, rng, *, key_anchor: str, extent=None):
    pose = _Pose(obj)
    k = pose.a(key_anchor)
    if extent is None:
        half = np.array([k.radius, 0, k.radius * 0.35])
    else:
        half = np.abs(extent.point - k.point) * np.array([0.85, 0, 0.7])
    hands = []
    count = 2 if rng.random() < 0.4 else 1
    for j in range(count):
        lr = (j == 0 and count == 2) or (count == 1 and rng.random() < 0.3)
        sx = (-1 if lr else 1) * rng.uniform(0.1, 1.0) if count == 2 else rng.uniform(-1, 1)
        touch = k.point + np.array([sx * half[0], 0.0, rng.uniform(-1, 1) * half[2]])
        forward = _unit(-Z + X * rng.uniform(-0.3, 0.3))
        hands.append(press_hand(touch, Y, forward, left=lr))
    hand = hands[0] if count == 1 else hands[0] + hands[1]
    return Scene(pose.prims, hand, [], rng.uniform(-50, 50), 0, (30, 60), screen_on=rng.random() < 0.7)


# ----------------------------------------------------------------- furniture


def _reach_pelvis(targets: list[np.ndarray], facing: np.ndarray, *, height: float, lean: float, reach: float = 0.48) -> np.ndarray:
    """Pelvis of a figure facing ``facing`` whose shoulders are ``reach`` from the targets."""
    mid = np.mean(targets, axis=0)
    shoulder_up = 0.46 * math.cos(lean)
    shoulder_fwd = 0.46 * math.sin(lean)
    dy = mid[1] - (height + shoulder_up)
    horiz = math.sqrt(max(reach * reach - dy * dy, 0.04**2))
    pos = mid - facing * (horiz + shoulder_fwd)
    return np.array([pos[0], height, pos[2]])


def _chair_sit(obj, rng):
    pose = _Pose(obj)
    s = pose.a("seat")
    seat_y = s.point[1]
    pelvis = np.array([0.0, seat_y + 0.1, -s.radius * 0.25])
    feet = (pelvis + np.array([-0.12, 0, 0.5]) * [1, 0, 1] + Y * (0.09 - pelvis[1]),
            pelvis + np.array([0.12, 0, 0.5]) * [1, 0, 1] + Y * (0.09 - pelvis[1]))
    hands = (pelvis + Z * 0.3 - X * 0.12 + Y * 0.05, pelvis + Z * 0.3 + X * 0.12 + Y * 0.05)
    person = figure(pelvis, Z, lean=rng.uniform(-0.12, 0.05), hands=hands, hand_normals=(Y, Y), feet=feet, knee_bend=Z + Y,
                    scale=rng.uniform(0.92, 1.05))
    return Scene(pose.prims, person, [], rng.uniform(-70, 70), 0, (5, 30))


def _chair_move(obj, rng):
    pose = _Pose(obj)
    a = pose.a("back_top")
    if rng.random() < 0.5:  # tipped back onto its rear legs, towards the mover
        pose.tilt(X, -math.radians(rng.uniform(4, 12)), (0, 0, -0.2))
        a = pose.a("back_top")
    grips = [a.point + X * 0.14 + Y * 0.03, a.point - X * 0.14 + Y * 0.03]
    lean = rng.uniform(0.2, 0.45)
    pelvis = _reach_pelvis(grips, Z, height=0.93, lean=lean)
    normal = _unit(Y - Z)
    person = figure(pelvis, Z, lean=lean, hands=(grips[1], grips[0]), hand_normals=(normal, normal))
    side = 1.0 if rng.random() < 0.5 else -1.0
    return Scene(pose.prims, person, [], side * rng.uniform(35, 110), 0, (10, 30))


def _leg_tops(obj: SynthObject, pose: _Pose, frac: float = 0.75) -> list[np.ndarray]:
    tops = []
    for i, p in enumerate(obj.primitives):
        if p.part != "legs":
            continue
        moved = pose.prims[i]
        if isinstance(p, Box):
            top = moved.translation + moved.rotation @ np.array([0.0, p.size[1] * (frac - 0.5), 0.0])
        elif isinstance(p, Revolve) and len(p.profile) == 2:
            y0, y1 = p.profile[0][0], p.profile[1][0]
            top = moved.translation + moved.rotation @ np.array([0.0, y0 + (y1 - y0) * frac, 0.0])
        else:
            continue
        tops.append(top)
    return tops


def _table_move(obj, rng):
    pose = _Pose(obj)
    e = obj.anchors["extent"]
    half_x = e.point[0]
    lift = math.asin(min(rng.uniform(0.08, 0.2) / (2 * half_x), 0.5))
    pose.tilt(Z, lift, (-half_x, 0, 0))
    tops = _leg_tops(obj, pose)
    tops.sort(key=lambda t: -t[0])
    near = tops[:2] if len(tops) >= 2 else [tops[0] + Z * 0.04, tops[0] - Z * 0.04]
    near.sort(key=lambda t: t[2])
    grips = [t + X * 0.03 for t in near]
    lean = rng.uniform(0.55, 0.8)
    height = 0.7
    pelvis = _reach_pelvis(grips, -X, height=height, lean=lean, reach=0.45)
    feet = (np.array([pelvis[0] + 0.12, 0.09, pelvis[2] - 0.12]), np.array([pelvis[0] + 0.12, 0.09, pelvis[2] + 0.12]))
    person = figure(pelvis, -X, lean=lean, hands=(grips[1], grips[0]), hand_normals=(X, X), feet=feet, knee_bend=-X + Y * 0.3)
    side = 1.0 if rng.random() < 0.5 else -1.0
    return Scene(pose.prims, person, [], 90 + side * rng.uniform(25, 70), 0, (8, 30))


def _table_support(obj, rng):
    pose = _Pose(obj)
    t, e = pose.a("top"), pose.a("extent")
    hx, hz = e.point[0] * 0.8, e.point[2] * 0.75
    top = t.point[1]
    props = []
    for k in range(int(rng.integers(2, 5))):
        x, z = rng.uniform(-hx, hx), rng.uniform(-hz, hz)
        kind = rng.random()
        if kind < 0.4:
            s = rng.uniform(0.08, 0.22, 3) * [1, 0.6, 1]
            props.append(_prop(box(s, (x, top + s[1] / 2, z), rotation=rotation_about(Y, rng.uniform(0, 3))), "item"))
        elif kind < 0.7:
            r, hh = rng.uniform(0.03, 0.07), rng.uniform(0.08, 0.25)
            props.append(_prop(Revolve(profile=((top, 0.0), (top, r), (top + hh, r), (top + hh, 0.0)), translation=np.array([x, 0, z])), "item"))
        else:
            r = rng.uniform(0.04, 0.07)
            props.append(_sphere((x, top + r, z), r, "fruit"))
    side = 1.0 if rng.random() < 0.5 else -1.0
    facing = -Z * side
    edge_z = e.point[2] * side
    contact = np.array([rng.uniform(-hx, hx) * 0.6, top, edge_z * 0.7])
    placed = np.array([contact[0] + rng.choice([-1, 1]) * 0.25, top, edge_z * 0.6])
    s = rng.uniform(0.08, 0.14)
    props.append(_prop(box((s, s * 0.7, s), placed + Y * s * 0.35), "item"))
    grips = [contact, placed + Y * s * 0.7]
    lean = rng.uniform(0.25, 0.5)
    pelvis = _reach_pelvis(grips, facing, height=0.92, lean=lean)
    order = sorted(range(2), key=lambda i: float(np.cross(facing, Y) @ grips[i]))
    person = figure(pelvis, facing, lean=lean, hands=(grips[order[0]], grips[order[1]]), hand_normals=(Y, Y))
    return Scene(pose.prims, person, props, _az(facing) + rng.uniform(-75, 75), 0, (20, 45))


def _bed_lay(obj, rng):
    pose = _Pose(obj)
    a, e = pose.a("lay"), pose.a("extent")
    top = a.point[1]
    z_head = -e.point[2] + 0.28
    pelvis = np.array([rng.uniform(-0.1, 0.1) * e.point[0], top + 0.1, z_head + 0.72])
    person = figure(pelvis, Y, up=-Z, elbow_bend=Y * 0.3 + Z, knee_bend=Y)
    side = 1.0 if rng.random() < 0.5 else -1.0
    return Scene(pose.prims, person, [], side * 90 + rng.uniform(-45, 45), 0, (20, 50))


def _bed_sit(obj, rng):
    pose = _Pose(obj)
    a = pose.a("sit_edge")
    top = a.point[1]
    pelvis = a.point + Y * 0.1 - X * 0.12
    feet = (np.array([pelvis[0] + 0.42, 0.09, pelvis[2] + 0.12]), np.array([pelvis[0] + 0.42, 0.09, pelvis[2] - 0.12]))
    hands = (pelvis + Z * 0.25 - X * 0.03 + Y * (top - pelvis[1]), pelvis - Z * 0.25 - X * 0.03 + Y * (top - pelvis[1]))
    person = figure(pelvis, X, lean=rng.uniform(-0.05, 0.2), hands=hands, hand_normals=(Y, Y), feet=feet, knee_bend=X + Y)
    return Scene(pose.prims, person, [], 90 + rng.uniform(-55, 55), 0, (5, 30))


def _door_push(obj, rng):
    pose = _Pose(obj).open("door", math.radians(rng.uniform(4, 25)))
    a = pose.a("push")
    tangent = np.cross(Y, a.normal)
    grips = [a.point + tangent * 0.18, a.point - tangent * 0.18]
    lean = rng.uniform(0.15, 0.3)
    pelvis = _reach_pelvis(grips, -a.normal, height=0.95, lean=lean, reach=0.5)
    order = sorted(range(2), key=lambda i: float(np.cross(-a.normal, Y) @ grips[i]))
    person = figure(pelvis, -a.normal, lean=lean, hands=(grips[order[0]], grips[order[1]]), hand_normals=(a.normal, a.normal),
                    feet=(pelvis + np.array([-0.1, -0.86, 0.25]), pelvis + np.array([0.1, -0.86, -0.1])), knee_bend=-a.normal)
    return Scene(pose.prims, person, [], rng.uniform(-55, 55), 0, (3, 20))


def _door_open(obj, rng):
    pose = _Pose(obj).open("door", math.radians(rng.uniform(5, 30)))
    a = pose.a("handle")
    facing = -Z
    pelvis = _reach_pelvis([a.point], facing, height=0.93, lean=0.1, reach=0.5) + X * 0.18 * (1 if a.point[0] > 0 else -1)
    person = figure(pelvis, facing, lean=0.1, hands=(None, a.point), hand_normals=(None, Z))
    return Scene(pose.prims, person, [], rng.uniform(-50, 50), 0, (3, 20))


def _cabinet_doors(obj: SynthObject) -> list[str]:
    return sorted(k for k in obj.hinges if k.startswith("door"))


def _cabinet_open(obj, rng, *, figure_scale: bool):
    pose = _Pose(obj)
    doors = _cabinet_doors(obj)
    pick = doors[int(rng.integers(len(doors)))]
    pose.open(pick, math.radians(rng.uniform(20, 45)))
    a = pose.a("handle" + pick[len("door"):])
    if figure_scale:
        pelvis = _reach_pelvis([a.point], -Z, height=0.92, lean=-0.05, reach=0.5)
        out = 1.0 if a.point[0] > 0 else -1.0
        person = figure(pelvis + X * 0.12 * out, -Z, lean=-0.05, hands=(None, a.point) if out > 0 else (a.point, None),
                        hand_normals=(None, a.normal) if out > 0 else (a.normal, None))
        return Scene(pose.prims, person, [], rng.uniform(-50, 50), 0, (5, 25))
    approach = -a.normal
    arm = _unit(a.normal * 0.8 + X * 0.3 * (1 if a.point[0] >= 0 else -1) - Y * 0.3)
    if abs(float(a.axis @ Y)) > 0.7:  # a vertical bar
        hand = grip_hand(a.point, Y, approach, a.radius, thumb_dir=Y, arm_dir=arm)
    else:
        hand = grip_hand(a.point, a.axis, approach, a.radius, thumb_dir=a.axis, arm_dir=arm)
    return Scene(pose.prims, hand, [], rng.uniform(-50, 50), 0, (10, 35))


def _shelf_tops(obj: SynthObject) -> list[tuple[float, float, float]]:
    """``(y of the top, half width, z centre)`` of every shelf, the cavity floor included."""
    out = []
    for p in obj.primitives:
        if p.part == "inside" and isinstance(p, Box):
            if p.size[1] < 0.02:
                out.append((p.translation[1] + p.size[1] / 2, p.size[0] / 2, p.translation[2]))
            elif p.inward:
                out.append((p.translation[1] - p.size[1] / 2, p.size[0] / 2, p.translation[2]))
    return out


def _cabinet_contain(obj, rng, *, figure_scale: bool):
    pose = _Pose(obj)
    for name in _cabinet_doors(obj):
        pose.open(name, math.radians(rng.uniform(90, 105)))
    shelves = _shelf_tops(obj)
    props = []
    for k in range(int(rng.integers(3, 7))):
        y, hw, zc = shelves[int(rng.integers(len(shelves)))]
        x = rng.uniform(-hw * 0.8, hw * 0.8)
        z = zc + rng.uniform(-0.1, 0.05)
        if rng.random() < 0.5:
            s = rng.uniform(0.06, 0.15, 3)
            props.append(_prop(box(s, (x, y + s[1] / 2, z)), "item"))
        else:
            r, hh = rng.uniform(0.025, 0.045), rng.uniform(0.1, 0.22)
            props.append(_prop(Revolve(profile=((y, 0.0), (y, r), (y + hh, r), (y + hh, 0.0)), translation=np.array([x, 0, z])), "item"))
    # The item being put in, at the front of a shelf near hand height.
    reach_y = 1.05 if figure_scale else 0.0
    y, hw, zc = min(shelves, key=lambda s: abs(s[0] + 0.08 - reach_y) if figure_scale else -s[0])
    e = obj.anchors["extent"]
    s = rng.uniform(0.08, 0.13)
    front = e.point[2] - 0.06
    item = np.array([rng.uniform(-hw * 0.5, hw * 0.5), y + s * 0.4, front - s * 0.8])
    props.append(_prop(box((s, s * 0.8, s), item), "item"))
    grip = item + Z * s * 0.5 + Y * s * 0.1
    if figure_scale:
        pelvis = _reach_pelvis([grip], -Z, height=0.92, lean=0.2, reach=0.5)
        person = figure(pelvis + X * 0.1, -Z, lean=0.2, hands=(None, grip), hand_normals=(None, Z))
        return Scene(pose.prims, person, props, rng.uniform(-40, 40), 0, (5, 25))
    hand = grip_hand(item, Y, -Z, s * 0.45, thumb_dir=Y, arm_dir=_unit(Z * 0.9 - Y * 0.2 + X * 0.2))
    return Scene(pose.prims, hand, props, rng.uniform(-35, 35), 0, (15, 40))


def _microwave_contain(obj, rng):
    pose = _Pose(obj).open("door0", math.radians(rng.uniform(85, 100)))
    a = pose.a("interior")
    r = a.radius * rng.uniform(0.55, 0.75)
    y0 = a.point[1]
    bowl = Revolve(profile=((y0, r * 0.5), (y0 + r * 0.35, r * 0.85), (y0 + r * 0.55, r)), translation=np.array([a.point[0], 0, a.point[2]]))
    inner = Revolve(profile=((y0 + 0.004, r * 0.46), (y0 + r * 0.35, r * 0.8), (y0 + r * 0.55, r * 0.95)), inward=True,
                    translation=np.array([a.point[0], 0, a.point[2]]))
    props = [_prop(bowl, "item"), _prop(inner, "item"), _prop(disc(r * 0.85, y0 + r * 0.35, translation=np.array([a.point[0], 0, a.point[2]])), "coffee")]
    rim = np.array([a.point[0], y0 + r * 0.55, a.point[2] + r])
    hand = grip_hand(rim, X, -Z, 0.004, thumb_dir=X, arm_dir=_unit(Z * 0.9 + Y * 0.2 + X * 0.2))
    return Scene(pose.prims, hand, props, rng.uniform(-35, 35), 0, (15, 40))


def _dishwasher_contain(obj, rng):
    pose = _Pose(obj).open("door0", math.radians(90))
    a = pose.a("interior")
    props = []
    rp = rng.uniform(0.09, 0.12)
    rack_y = a.point[1] - 0.2
    for k in range(int(rng.integers(3, 6))):
        x = -0.2 + 0.09 * k
        props.append(_prop(Revolve(profile=((-0.006, 0.0), (-0.006, rp), (0.006, rp), (0.006, 0.0)), rotation=rotation_about(Z, math.pi / 2),
                                   translation=np.array([x, rack_y + rp, rng.uniform(-0.05, 0.05)])), "white"))
    e = obj.anchors["extent"]
    held_at = np.array([0.2, rack_y + rp + rng.uniform(0.05, 0.12), e.point[2] * 0.4])
    props.append(_prop(Revolve(profile=((-0.006, 0.0), (-0.006, rp), (0.006, rp), (0.006, 0.0)), rotation=rotation_about(Z, math.pi / 2),
                               translation=held_at), "white"))
    hand = grip_hand(held_at + Y * rp, Z, -Y, 0.006, thumb_dir=Z, arm_dir=_unit(Z * 0.6 + Y * 0.6 + X * 0.3))
    return Scene(pose.prims, hand, props, rng.uniform(-35, 35), 0, (25, 50))


def _faucet_open(obj, rng):
    pose = _Pose(obj)
    a = pose.a("lever")
    o = pose.a("outlet")
    hand = grip_hand(a.point, a.axis, -a.normal, a.radius, thumb_dir=a.axis, arm_dir=_unit(a.axis * 0.6 + Y * 0.5 + Z * 0.4))
    props = _stream(o.point, (0, 0, 0), 0.0, 0.009, drop=0.5)
    return Scene(pose.prims, hand, props, rng.uniform(-80, 80), 0, (10, 35))


def _faucet_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("spout")
    side = _unit(np.cross(a.axis, Y))
    hand = grip_hand(a.point, a.axis, -Y, a.radius, thumb_dir=a.axis, arm_dir=_unit(Y * 0.5 + side * 0.6 + a.axis * 0.4))
    return Scene(pose.prims, hand, [], rng.uniform(-80, 80), 0, (10, 35))


def _bag_lift(obj, rng):
    pose = _Pose(obj)
    a = pose.a("handles_top")
    hand = grip_hand(a.point, X, -Y, a.radius, thumb_dir=X, arm_dir=_unit(Y * 0.9 + Z * 0.3), left=bool(rng.random() < 0.4))
    lift = Y * rng.uniform(0.15, 0.4)
    pose.move(np.eye(3), lift)
    return Scene(pose.prims, hand.moved(np.eye(3), lift), [], rng.uniform(-60, 60), 0, (-5, 20), ground=None)


def _bag_grasp(obj, rng):
    pose = _Pose(obj)
    a = pose.a("side")
    hand = grip_hand(a.point, Y, -X, a.radius, thumb_dir=Y, arm_dir=_unit(X * 0.8 - Y * 0.2 + Z * 0.3))
    rot = rotation_about(Y, rng.uniform(-0.6, 0.6))
    lift = Y * 0.3
    pose.move(rot, lift)
    return Scene(pose.prims, hand.moved(rot, lift), [], rng.uniform(-50, 70), 0, (0, 30), ground=None)


def _bag_open(obj, rng):
    pose = _Pose(obj)
    f, b = pose.a("rim_front"), pose.a("rim_back")
    hand = grip_hand(f.point, X, -f.normal, f.radius, thumb_dir=X, arm_dir=_unit(f.normal * 0.7 + Y * 0.4 + X * 0.3))
    hand = hand + grip_hand(b.point, X, -b.normal, b.radius, thumb_dir=-X, left=True, arm_dir=_unit(b.normal * 0.7 + Y * 0.4 - X * 0.3))
    return Scene(pose.prims, hand, [], rng.uniform(-60, 60), 0, (25, 50))


def _bag_contain(obj, rng):
    pose = _Pose(obj)
    o = pose.a("opening")
    props = []
    for k in range(int(rng.integers(1, 3))):
        s = rng.uniform(0.05, 0.09)
        props.append(_prop(box((s, s * 1.6, s * 0.6), (rng.uniform(-0.4, 0.4) * o.radius, o.point[1] - s * 0.3, 0)), "item"))
    opening = dataclasses.replace(o, radius=o.radius * 0.4)
    extra, hand = _place_into(rng, opening, 0.03)
    return Scene(pose.prims, hand, props + extra, rng.uniform(-60, 60), 0, (30, 55))


SCENES: dict[tuple[str, str], Callable[[SynthObject, np.random.Generator], Scene]] = {
    ("Vase", "wrapgrasp"): lambda o, r: _wrapgrasp(o, r),
    ("Vase", "contain"): _vase_contain,
    ("Display", "display"): lambda o, r: _viewer(o, r, desk=True, sitting=True),
    ("Bed", "lay"): _bed_lay,
    ("Bed", "sit"): _bed_sit,
    ("Microwave", "contain"): _microwave_contain,
    ("Microwave", "open"): lambda o, r: _cabinet_open(o, r, figure_scale=False),
    ("Door", "push"): _door_push,
    ("Door", "open"): _door_open,
    ("Earphone", "listen"): _earphone_listen,
    ("Earphone", "grasp"): _earphone_grasp,
    ("Bottle", "wrapgrasp"): lambda o, r: _wrapgrasp(o, r),
    ("Bottle", "contain"): _bottle_contain,
    ("Bottle", "open"): _bottle_open,
    ("Bottle", "pour"): _bottle_pour,
    ("Bowl", "wrapgrasp"): lambda o, r: _wrapgrasp(o, r, two_hands=True),
    ("Bowl", "contain"): _bowl_contain,
    ("Bowl", "pour"): _bowl_pour,
    ("Laptop", "display"): lambda o, r: _viewer(o, r, desk=True, sitting=True),
    ("Laptop", "press"): lambda o, r: _press(o, r, key_anchor="keyboard"),
    ("Clock", "display"): lambda o, r: _viewer(o, r, desk=False, sitting=False),
    ("Scissors", "cut"): lambda o, r: _blade_cut(o, r, sheet=True),
    ("Scissors", "stab"): lambda o, r: _blade_stab(o, r, target="box"),
    ("Scissors", "grasp"): _scissors_grasp,
    ("Mug", "wrapgrasp"): lambda o, r: _wrapgrasp(o, r),
    ("Mug", "contain"): _mug_contain,
    ("Mug", "grasp"): _mug_grasp,
    ("Mug", "pour"): _mug_pour,
    ("Faucet", "open"): _faucet_open,
    ("Faucet", "grasp"): _faucet_grasp,
    ("StorageFurniture", "contain"): lambda o, r: _cabinet_contain(o, r, figure_scale=True),
    ("StorageFurniture", "open"): lambda o, r: _cabinet_open(o, r, figure_scale=True),
    ("Bag", "contain"): _bag_contain,
    ("Bag", "open"): _bag_open,
    ("Bag", "grasp"): _bag_grasp,
    ("Bag", "lift"): _bag_lift,
    ("Chair", "sit"): _chair_sit,
    ("Chair", "move"): _chair_move,
    ("Dishwasher", "contain"): _dishwasher_contain,
    ("Dishwasher", "open"): lambda o, r: _cabinet_open(o, r, figure_scale=False),
    ("Refrigerator", "contain"): lambda o, r: _cabinet_contain(o, r, figure_scale=True),
    ("Refrigerator", "open"): lambda o, r: _cabinet_open(o, r, figure_scale=True),
    ("Table", "move"): _table_move,
    ("Table", "support"): _table_support,
    ("Hat", "wear"): _hat_wear,
    ("Hat", "grasp"): _hat_grasp,
    ("Keyboard", "press"): lambda o, r: _press(o, r, key_anchor="keys", extent=o.anchors["extent"]),
    ("Knife", "cut"): lambda o, r: _blade_cut(o, r, sheet=False),
    ("Knife", "stab"): lambda o, r: _blade_stab(o, r, target="fruit"),
    ("Knife", "grasp"): _knife_grasp,
    ("TrashCan", "contain"): _trash_contain,
    ("TrashCan", "open"): _trash_open,
    ("TrashCan", "pour"): _trash_pour,
}


def build_scene(obj: SynthObject, affordance: str, rng: np.random.Generator) -> Scene:
    """The interaction scene of ``obj`` for ``affordance`` (a pair listed in :data:`SCENES`)."""
    return SCENES[(obj.class_name, affordance)](obj, rng)
