"""Subjects built from primitives: hands (with forearm) and simple human figures.

A :class:`Subject` is a list of skin-coloured primitives and a few points
the camera should keep in frame. Hands are posed from the geometry of what
they touch: a bar to grip (its centre line, direction and radius), a
surface to press with a finger or push with the palm. Figures are posed by
their pelvis, facing, and targets for hands and feet, reached by two-link
inverse kinematics.

Metres, y up; a hand is about 19 cm long, a figure about 1.75 m tall.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from iag.synth.geometry import Capsule, Ellipsoid, Primitive, Revolve, capsule, clearance, frame_with_y

__all__ = ["Subject", "hand", "grip_hand", "press_hand", "push_hand", "pinch_hand", "figure", "two_link", "with_body"]

SKIN = "skin"
# Clothing: coloured like skin unless the renderer dresses the figure (photo-like renders).
TOP, SLEEVE, BOTTOMS, SHOES = "top", "sleeve", "bottoms", "shoes"
HEAD = "head"  # the head's skin: coloured as skin
HEAD_RADII = (0.078, 0.105, 0.092)  # the head's semi-axes (across, up the spine, towards the face) at scale 1
_FINGER_OFFSETS = (0.028, 0.0095, -0.0095, -0.027)  # along the thumb side, index first
_FINGER_LENGTHS = ((0.044, 0.027, 0.021), (0.047, 0.03, 0.022), (0.044, 0.028, 0.021), (0.034, 0.022, 0.018))
_FINGER_RADII = (0.0092, 0.0096, 0.009, 0.0082)
FINGER_RADIUS = 0.0095
_KNUCKLE_AHEAD = 0.044  # knuckles in front of the palm centre, along the fingers


@dataclasses.dataclass
class Subject:
    """Primitives of a subject, ``frame [k, 3]``: points to keep in the picture,
    ``arms [m, 3]``: the directions its forearms run from the wrist (a camera
    looking down an arm would see little but the arm), and for a hand with its
    arm, where the arm ends: ``shoulders [m, 3]`` and ``sides [m]`` (+1 a right
    arm, -1 a left one), so that :func:`with_body` can put a person behind it.
    ``elbows [m, 3]`` and ``upper_arms [m]`` (indices into ``primitives``) let it
    turn an upper arm about its elbow to reach a shoulder elsewhere."""

    primitives: list[Primitive]
    frame: np.ndarray
    arms: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    shoulders: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    sides: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    elbows: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    upper_arms: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __add__(self, other: Subject) -> Subject:
        return Subject(self.primitives + other.primitives, np.concatenate([self.frame, other.frame]),
                       np.concatenate([self.arms, other.arms]), np.concatenate([self.shoulders, other.shoulders]),
                       np.concatenate([self.sides, other.sides]), np.concatenate([self.elbows, other.elbows]),
                       np.concatenate([self.upper_arms, other.upper_arms + len(self.primitives)]))

    def moved(self, rotation: np.ndarray, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> Subject:
        t = np.asarray(translation, dtype=np.float64)
        return Subject([p.moved(rotation, t) for p in self.primitives], self.frame @ rotation.T + t, self.arms @ rotation.T,
                       self.shoulders @ rotation.T + t, self.sides, self.elbows @ rotation.T + t, self.upper_arms)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _limb(a, b, radius: float, material: str = SKIN) -> Capsule:
    return capsule(a, b, radius, part="subject", material=material)


def _arm(wrist: np.ndarray, arm_dir: np.ndarray, *, forearm: float = 0.26, upper: float = 0.29,
         bend: np.ndarray | None = None) -> tuple[list[Primitive], np.ndarray, np.ndarray]:
    """Forearm from ``wrist`` along ``arm_dir`` and an upper arm beyond the elbow.

    Returns the primitives and the elbow and shoulder positions.
    """
    d = _unit(arm_dir)
    elbow = wrist + d * forearm
    # A tapered forearm: a frustum along d, with joints as spheres.
    rot = frame_with_y(d)
    prims: list[Primitive] = [
        Revolve(profile=((0.0, 0.0), (0.0, 0.025), (forearm, 0.036), (forearm, 0.0)), rotation=rot, translation=wrist,
                part="subject", material=SKIN),
        Ellipsoid(radii=(0.037, 0.037, 0.037), translation=elbow, part="subject", material=SKIN),
    ]
    up_dir = d if bend is None else _unit(d + bend)
    shoulder = elbow + up_dir * upper
    prims.append(_limb(elbow, shoulder, 0.041, SLEEVE))
    return prims, elbow, shoulder


def hand(palm: Sequence[float], fingers: Sequence[float], palm_normal: Sequence[float], *, left: bool = False,
         curl: Sequence[float] = (0.3, 0.3, 0.3, 0.3), finger_paths: Sequence[np.ndarray] | None = None,
         thumb: Sequence[np.ndarray] | None = None, arm_dir: Sequence[float] | None = None,
         forearm: float = 0.26, upper_arm: float = 0.29, arm_bend: Sequence[float] | None = None) -> Subject:
    """A hand with its forearm and upper arm.

    Args:
        palm: ``[3]`` palm centre. fingers: ``[3]`` direction from the wrist
            to the knuckles. palm_normal: ``[3]`` the way the palm faces.
        left: a left hand (the thumb on the other side).
        curl: per finger (index first), the bend of each of its three
            joints towards the palm (radians).
        finger_paths: per finger, ``[4, 3]`` joint positions overriding ``curl``.
        thumb: joint positions ``[3, 3]`` (base, middle, tip), else a relaxed thumb.
        arm_dir: direction from the wrist to the elbow (default: back along the fingers).
    """
    palm = np.asarray(palm, dtype=np.float64)
    f, n = _unit(fingers), _unit(palm_normal)
    n = _unit(n - f * float(n @ f))
    side = np.cross(n, f) if left else np.cross(f, n)  # towards the thumb
    rot = np.stack([side, f, n], axis=1)
    prims: list[Primitive] = [Ellipsoid(radii=(0.041, 0.047, 0.014), rotation=rot, translation=palm, part="subject", material=SKIN)]
    tips = []
    for k in range(4):
        if finger_paths is not None:
            joints = np.asarray(finger_paths[k], dtype=np.float64)
        else:
            joints = [palm + f * _KNUCKLE_AHEAD + side * _FINGER_OFFSETS[k]]
            angle = 0.0
            for length in _FINGER_LENGTHS[k]:
                angle += curl[k]
                joints.append(joints[-1] + (f * math.cos(angle) + n * math.sin(angle)) * length)
            joints = np.array(joints)
        r = _FINGER_RADII[k]
        for j in range(3):
            prims.append(_limb(joints[j], joints[j + 1], r * (1.0 - 0.07 * j)))
        tips.append(joints[-1])
    if thumb is None:
        base = palm + side * 0.032 - f * 0.012 + n * 0.008
        d1 = _unit(side * 0.55 + f * 0.65 + n * 0.5)
        mid = base + d1 * 0.04
        tip = mid + _unit(d1 + n * 0.4 + f * 0.2) * 0.032
        thumb = (base, mid, tip)
    base, mid, tip = (np.asarray(t, dtype=np.float64) for t in thumb)
    prims += [_limb(base, mid, 0.0115), _limb(mid, tip, 0.0105)]
    wrist = palm - f * 0.05
    prims.append(Ellipsoid(radii=(0.034, 0.03, 0.02), rotation=rot, translation=wrist, part="subject", material=SKIN))
    arm, elbow, shoulder = _arm(wrist, -f if arm_dir is None else np.asarray(arm_dir, dtype=np.float64), forearm=forearm, upper=upper_arm,
                      bend=None if arm_bend is None else np.asarray(arm_bend, dtype=np.float64))
    prims += arm
    frame = np.array([palm, wrist, tip, *tips, wrist + (elbow - wrist) * 0.2])
    return Subject(prims, frame, _unit(elbow - wrist)[None], shoulder[None], np.array([-1.0 if left else 1.0]),
                   elbow[None], np.array([len(prims) - 1]))  # the upper arm is the arm's last primitive


def grip_hand(bar: Sequence[float], axis: Sequence[float], approach: Sequence[float], radius: float, *,
              thumb_dir: Sequence[float] | None = None, left: bool = False, arm_dir: Sequence[float] | None = None,
              **arm) -> Subject:
    """A hand closed around a bar (a handle, a rim, a bottle's body).

    Args:
        bar: ``[3]`` a point on the bar's centre line where the hand holds it.
        axis: ``[3]`` the bar's direction. approach: ``[3]`` from the palm
            towards the bar (perpendicular to ``axis``; made so).
        radius: the bar's radius; the fingers wrap a circle just outside it.
        thumb_dir: which way along the bar the thumb points (default ``axis``).
    """
    bar = np.asarray(bar, dtype=np.float64)
    axis = _unit(axis)
    n = _unit(np.asarray(approach, dtype=np.float64) - axis * float(np.asarray(approach) @ axis))
    t = axis if thumb_dir is None else _unit(thumb_dir)
    if float(t @ axis) < 0:
        axis = -axis
    f = np.cross(axis, n) if left else np.cross(n, axis)
    rho = radius + FINGER_RADIUS * 1.05
    centre = bar
    knuckle_line = centre - n * rho
    palm = knuckle_line - f * _KNUCKLE_AHEAD + n * min(0.25 * rho, 0.01)
    side = np.cross(n, f) if left else np.cross(f, n)

    def on_circle(phi: float) -> np.ndarray:
        return centre + rho * (-n * math.cos(phi) + f * math.sin(phi))

    paths = []
    for k in range(4):
        offset = side * _FINGER_OFFSETS[k]
        joints = [knuckle_line + offset]
        phi = 0.0
        for length in _FINGER_LENGTHS[k]:
            step = 2.0 * math.asin(min(length / (2.0 * rho), 1.0))
            phi = min(phi + step, 1.7 * math.pi)
            joints.append(on_circle(phi) + offset)
        paths.append(np.array(joints))
    base = palm + side * 0.032 - f * 0.01 + n * 0.01
    tip = on_circle(-1.45) + side * 0.012
    mid = (base + tip) / 2 - n * 0.006 + side * 0.012
    return hand(palm, f, n, left=left, finger_paths=paths, thumb=(base, mid, tip), arm_dir=arm_dir, **arm)


def press_hand(touch: Sequence[float], normal: Sequence[float], forward: Sequence[float], *, left: bool = False,
               **arm) -> Subject:
    """A hand pressing ``touch`` with its straight index finger, the other fingers curled.

    ``normal`` is the pressed surface's normal, ``forward`` the horizontal
    direction the hand points in.
    """
    touch = np.asarray(touch, dtype=np.float64)
    up = _unit(normal)
    h = _unit(np.asarray(forward, dtype=np.float64) - up * float(np.asarray(forward) @ up))
    a = math.radians(25)
    f = h * math.cos(a) - up * math.sin(a)
    n = -up * math.cos(a) - h * math.sin(a)
    side = np.cross(n, f) if left else np.cross(f, n)
    v = _unit(h * math.cos(math.radians(60)) - up * math.sin(math.radians(60)))
    tip = touch + up * FINGER_RADIUS
    knuckle = tip - v * sum(_FINGER_LENGTHS[0])
    palm = knuckle - f * _KNUCKLE_AHEAD - side * _FINGER_OFFSETS[0]
    paths = [np.array([knuckle, knuckle + v * 0.044, knuckle + v * 0.071, tip])]
    for k in range(1, 4):
        joints = [palm + f * _KNUCKLE_AHEAD + side * _FINGER_OFFSETS[k]]
        angle = 0.0
        for length in _FINGER_LENGTHS[k]:
            angle += 1.25
            joints.append(joints[-1] + (f * math.cos(angle) + n * math.sin(angle)) * length)
        paths.append(np.array(joints))
    base = palm + side * 0.03 - f * 0.01 + n * 0.008
    mid = base + _unit(side * 0.3 + f * 0.7 + n * 0.5) * 0.038
    thumb_tip = mid + _unit(f * 0.4 + n * 0.8 - side * 0.3) * 0.03
    arm.setdefault("arm_dir", _unit(-f * 0.85 + up * 0.55))
    return hand(palm, f, n, left=left, finger_paths=paths, thumb=(base, mid, thumb_tip), **arm)


def push_hand(contact: Sequence[float], normal: Sequence[float], up: Sequence[float], *, left: bool = False, **arm) -> Subject:
    """An open hand with its palm flat on a surface at ``contact`` (``normal`` out of the surface).

    ``up`` is the direction, in the surface, the fingers point to.
    """
    contact = np.asarray(contact, dtype=np.float64)
    nrm = _unit(normal)
    f = _unit(np.asarray(up, dtype=np.float64) - nrm * float(np.asarray(up) @ nrm))
    palm = contact + nrm * 0.015
    side = np.cross(-nrm, f) if left else np.cross(f, -nrm)
    base = palm + side * 0.032 - f * 0.012
    mid = base + _unit(side * 0.8 + f * 0.5) * 0.04
    tip = mid + _unit(side * 0.5 + f * 0.8) * 0.032
    arm.setdefault("arm_dir", _unit(nrm * 0.75 - f * 0.65))
    return hand(palm, f, -nrm, left=left, curl=(0.06, 0.05, 0.06, 0.08), thumb=(base, mid, tip), **arm)


def pinch_hand(item: Sequence[float], item_radius: float, forward: Sequence[float], *, left: bool = False, **arm) -> Subject:
    """A hand from above holding a small item at ``item`` between its fingertips and thumb."""
    item = np.asarray(item, dtype=np.float64)
    down = np.array([0.0, -1.0, 0.0])
    h = _unit(np.asarray(forward, dtype=np.float64) * np.array([1.0, 0.0, 1.0]))
    f = _unit(h * 0.8 + down * 0.6)
    n = _unit(down * 0.8 - h * 0.6)
    side = np.cross(n, f) if left else np.cross(f, n)
    # The finger tips close on the far side of the item, the thumb on the near side.
    palm = item - f * (_KNUCKLE_AHEAD + 0.04) - n * (item_radius + 0.035)
    paths = []
    for k in range(4):
        knuckle = palm + f * _KNUCKLE_AHEAD + side * _FINGER_OFFSETS[k] * 0.8
        target = item + h * (item_radius + FINGER_RADIUS) + side * _FINGER_OFFSETS[k] * 0.5 + np.array([0, 0.004 * k, 0])
        mid1 = knuckle + _unit(f + n * 0.2) * _FINGER_LENGTHS[k][0]
        mid2 = mid1 + (target - mid1) * 0.55 + n * 0.006
        paths.append(np.array([knuckle, mid1, mid2, target]))
    base = palm + side * 0.03 - f * 0.01 + n * 0.01
    tip = item - h * (item_radius + 0.011)
    mid = (base + tip) / 2 + n * 0.01 + side * 0.01
    arm.setdefault("arm_dir", _unit(-h * 0.9 - down * 0.45))
    return hand(palm, f, n, left=left, finger_paths=paths, thumb=(base, mid, tip), **arm)


# ------------------------------------------------------------------ figures


def two_link(root: np.ndarray, target: np.ndarray, l1: float, l2: float, bend: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Middle joint and end of a two-segment limb reaching from ``root`` towards ``target``.

    ``bend`` says which way the middle joint (elbow, knee) points. A target
    out of reach is approached as far as the limb allows.
    """
    d = target - root
    dist = float(np.linalg.norm(d))
    u = d / max(dist, 1e-9)
    dist = float(np.clip(dist, abs(l1 - l2) + 1e-4, (l1 + l2) * 0.999))
    a = (l1 * l1 - l2 * l2 + dist * dist) / (2.0 * dist)
    h = math.sqrt(max(l1 * l1 - a * a, 0.0))
    b = np.asarray(bend, dtype=np.float64) - u * float(np.asarray(bend) @ u)
    b = b / max(np.linalg.norm(b), 1e-9)
    return root + u * a + b * h, root + u * dist


def _left_right(targets, normals, pelvis, right):
    if targets[0] is None or targets[1] is None:
        return tuple(targets), tuple(normals)
    if float((np.asarray(targets[0]) - pelvis) @ right) > float((np.asarray(targets[1]) - pelvis) @ right):
        return (targets[1], targets[0]), (normals[1], normals[0])
    return tuple(targets), tuple(normals)


def figure(pelvis: Sequence[float], forward: Sequence[float], *, up: Sequence[float] = (0.0, 1.0, 0.0),
           lean: float = 0.0, scale: float = 1.0, hands: Sequence[np.ndarray | None] = (None, None),
           hand_normals: Sequence[np.ndarray | None] = (None, None), feet: Sequence[np.ndarray | None] = (None, None),
           elbow_bend: Sequence[float] | None = None, knee_bend: Sequence[float] | None = None,
           head_turn: Sequence[float] | None = None, arms: Sequence[bool] = (True, True), legs: bool = True) -> Subject:
    """A mannequin-like human figure.

    Args:
        pelvis: ``[3]`` pelvis centre. forward: the way the chest faces.
        up: the spine's direction before ``lean`` (radians, forwards).
        hands: targets ``[3]`` for the left and right hand (None: hanging).
        hand_normals: per hand, the way out of the surface it touches (the
            hand rests on that side of its target).
        feet: targets for the ankles (None: below the hips on the ground).
        elbow_bend / knee_bend: which way elbows and knees point.
        head_turn: a direction for the face (default ``forward``).
        arms: per side (left, right), whether to build that arm (a hand
            built on its own may take its place). legs: whether to build the legs.
    """
    s = scale
    p = np.asarray(pelvis, dtype=np.float64)
    fwd0, up0 = _unit(forward), _unit(up)
    fwd0 = _unit(fwd0 - up0 * float(fwd0 @ up0))
    spine = _unit(up0 * math.cos(lean) + fwd0 * math.sin(lean))
    fwd = _unit(fwd0 * math.cos(lean) - up0 * math.sin(lean))
    right = np.cross(fwd, spine)
    torso_rot = np.stack([right, spine, fwd], axis=1)
    # Whatever order targets come in, the left hand takes the one on the figure's left.
    hands, hand_normals = _left_right(hands, hand_normals, p, right)
    feet, _ = _left_right(feet, (None, None), p, right)
    neck = p + spine * 0.52 * s
    face = fwd if head_turn is None else _unit(head_turn)
    head = neck + spine * 0.15 * s + face * 0.01 * s
    prims: list[Primitive] = [
        Ellipsoid(radii=(0.16 * s, 0.27 * s, 0.1 * s), rotation=torso_rot, translation=p + spine * 0.27 * s, part="subject", material=TOP),
        Ellipsoid(radii=(0.16 * s, 0.11 * s, 0.1 * s), rotation=torso_rot, translation=p + spine * 0.02 * s, part="subject", material=BOTTOMS),
        _limb(neck - spine * 0.03 * s, head, 0.045 * s),
        Ellipsoid(radii=tuple(r * s for r in HEAD_RADII), rotation=frame_with_y(spine, face), translation=head, part="subject", material=HEAD),
    ]
    frame = [head + spine * 0.11 * s, p]
    elbow_bend = np.asarray(elbow_bend, dtype=np.float64) if elbow_bend is not None else -fwd * 0.3 - spine * 1.0
    for k, sign in enumerate((-1.0, 1.0)):  # left, right
        if not arms[k]:
            continue
        shoulder = p + spine * 0.46 * s + right * sign * 0.19 * s
        target = hands[k]
        if target is None:
            target = shoulder - spine * 0.52 * s + right * sign * 0.06 * s + fwd * 0.05 * s
            normal = None
        else:
            normal = hand_normals[k]
        target = np.asarray(target, dtype=np.float64)
        if normal is not None:
            target = target + _unit(normal) * 0.022 * s
        bend = elbow_bend + right * sign * 0.4
        wrist_goal = target - _unit(target - shoulder) * 0.075 * s
        elbow, wrist = two_link(shoulder, wrist_goal, 0.29 * s, 0.26 * s, bend)
        hand_dir = _unit(wrist - elbow)
        prims += [
            Ellipsoid(radii=(0.05 * s, 0.05 * s, 0.05 * s), translation=shoulder, part="subject", material=TOP),
            _limb(shoulder, elbow, 0.043 * s, TOP),
            _limb(elbow, wrist, 0.036 * s),
            Ellipsoid(radii=(0.045 * s, 0.085 * s, 0.022 * s),
                      rotation=frame_with_y(hand_dir, normal if normal is not None else right * sign),
                      translation=wrist + hand_dir * 0.07 * s, part="subject", material=SKIN),
        ]
        frame.append(wrist + hand_dir * 0.1 * s)
    knee_bend = np.asarray(knee_bend, dtype=np.float64) if knee_bend is not None else fwd0
    ground_down = -up0
    for k, sign in enumerate((-1.0, 1.0) if legs else ()):
        hip = p - spine * 0.04 * s + right * sign * 0.09 * s
        target = feet[k]
        if target is None:
            target = hip + ground_down * 0.86 * s + right * sign * 0.03 * s
        knee, ankle = two_link(hip, np.asarray(target, dtype=np.float64), 0.44 * s, 0.43 * s, knee_bend)
        prims += [_limb(hip, knee, 0.068 * s, BOTTOMS), _limb(knee, ankle, 0.05 * s, BOTTOMS)]
        foot_dir = _unit(fwd0 - up0 * float(fwd0 @ up0)) if feet[k] is None or abs(float(up0[1])) > 0.5 else _unit(up0)
        prims.append(Ellipsoid(radii=(0.045 * s, 0.035 * s, 0.12 * s), rotation=frame_with_y(up0, foot_dir),
                               translation=ankle + foot_dir * 0.07 * s - up0 * 0.03 * s, part="subject", material=SHOES))
        frame.append(ankle)
    return Subject(prims, np.array(frame))


# A person behind a hand stands this far (pelvis height) above a floor: legs reach it with bent knees.
_STANDING = (0.72, 0.95)
# Lower than that, down to this, the person crouches: feet further forward, knees well bent.
_CROUCHING = 0.45
_UPPER_ARM, _HALF_SHOULDERS, _SHOULDER_HEIGHT = 0.29, 0.19, 0.46  # as in :func:`_arm` and :func:`figure`
_BODY_TRIES = 32  # turned upper arms and leaning torsos tried when the arms as built fit no torso
_MAX_LEAN = 0.8  # radians forwards


@dataclasses.dataclass
class _Torso:
    """Where a body goes: the point between its shoulders, its right, its lean, and
    the shoulders its arms reach (None: the arms' own)."""

    mid: np.ndarray
    right: np.ndarray
    lean: float = 0.0
    shoulders: np.ndarray | None = None


def _horizontal(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64) * np.array([1.0, 0.0, 1.0])


def _turned(v: np.ndarray, angle: float) -> np.ndarray:
    """``v`` turned about the vertical by ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])


def _torso_as_built(subject: Subject, centre: np.ndarray, rng: np.random.Generator) -> _Torso | None:
    """Upright, the shoulders where the arms end."""
    if len(subject.shoulders) == 2:
        left, right_shoulder = subject.shoulders[np.argsort(subject.sides)]
        across = _horizontal(right_shoulder - left)
        if not 0.2 < float(np.linalg.norm(across)) < 0.6:
            return None
        return _Torso((left + right_shoulder) / 2, _unit(across))
    sign = float(subject.sides[0])
    away = _horizontal(subject.shoulders[0] - centre)
    if float(np.linalg.norm(away)) < 1e-3:
        away = np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), 0.0, math.sin(a)])
    # The torso's centre lies 0.19 m beside the shoulder, on the side away from the object.
    right = -_unit(away) * sign
    return _Torso(subject.shoulders[0] - right * sign * _HALF_SHOULDERS, right)


def _torso_turned(subject: Subject, centre: np.ndarray, rng: np.random.Generator) -> _Torso | None:
    """A random torso facing about towards the object, leaning forwards, each
    upper arm turned about its elbow to reach its shoulder."""
    up = np.array([0.0, 1.0, 0.0])
    lean = rng.uniform(0.0, _MAX_LEAN)
    if len(subject.shoulders) == 1:
        elbow, sign = subject.elbows[0], float(subject.sides[0])
        away = _horizontal(elbow - centre)
        away = _unit(away) if float(np.linalg.norm(away)) > 1e-3 else np.array([1.0, 0.0, 0.0])
        elevation = rng.uniform(0.25, 1.35)
        arm = np.cos(elevation) * _turned(away, rng.uniform(-0.7, 0.7)) + np.sin(elevation) * up
        shoulder = elbow + arm * _UPPER_ARM
        facing = _horizontal(centre - shoulder)
        if float(np.linalg.norm(facing)) < 1e-3:
            return None
        right = np.cross(_turned(_unit(facing), rng.uniform(-0.5, 0.5)), up)
        return _Torso(shoulder - right * sign * _HALF_SHOULDERS, right, lean, shoulder[None])
    order = np.argsort(subject.sides)  # left, right
    left_elbow, right_elbow = subject.elbows[order]
    across = _horizontal(right_elbow - left_elbow)
    if float(np.linalg.norm(across)) < 1e-3:
        return None
    right = _turned(_unit(across), rng.uniform(-0.4, 0.4))
    forward = np.cross(up, right)
    # The point between the shoulders is an upper arm's length from both elbows, each moved in by half the
    # shoulders' width: a circle where two spheres meet. Of it, a point up and back from the elbows.
    a, b = left_elbow + right * _HALF_SHOULDERS, right_elbow - right * _HALF_SHOULDERS
    gap = float(np.linalg.norm(b - a))
    if not 1e-6 < gap < 2 * _UPPER_ARM * 0.98:
        return None
    axis = (b - a) / gap
    towards = up * rng.uniform(0.5, 1.0) - forward * rng.uniform(0.0, 1.0)
    towards = towards - axis * float(towards @ axis)
    if float(np.linalg.norm(towards)) < 1e-6:
        return None
    mid = (a + b) / 2 + _unit(towards) * math.sqrt(_UPPER_ARM**2 - (gap / 2) ** 2)
    shoulders = np.stack([mid - right * _HALF_SHOULDERS, mid + right * _HALF_SHOULDERS])[np.argsort(order)]
    return _Torso(mid, right, lean, shoulders)


def _place_body(subject: Subject, obstacles: np.ndarray, torso: _Torso, rng: np.random.Generator,
                ground: float | None) -> tuple[Subject, Subject] | None:
    up = np.array([0.0, 1.0, 0.0])
    forward = np.cross(up, torso.right)
    spine = up * math.cos(torso.lean) + forward * math.sin(torso.lean)
    pelvis = torso.mid - spine * _SHOULDER_HEIGHT
    legs, feet = True, (None, None)
    if ground is not None:
        height = float(pelvis[1] - ground)
        if height < -0.3:  # the shoulders at the table top: too little of a person above it
            return None
        if _STANDING[0] <= height <= _STANDING[1]:
            feet = tuple(pelvis + torso.right * side * 0.1 - up * height + forward * rng.uniform(-0.05, 0.1) for side in (-1.0, 1.0))
        elif torso.shoulders is not None and _CROUCHING <= height < _STANDING[0]:
            feet = tuple(pelvis + torso.right * side * 0.12 - up * height + forward * rng.uniform(0.2, 0.35) for side in (-1.0, 1.0))
        else:
            legs = False  # behind a table, or above a floor too low to stand on: the table or the frame cuts them
    # The torso (an ellipsoid about the spine) must clear the object.
    if clearance(pelvis + spine * np.linspace(-0.05, 0.55, 13)[:, None], obstacles) < 0.2:
        return None
    sides = (-1.0, 1.0) if len(subject.shoulders) == 2 else (float(subject.sides[0]),)
    arms = (False, False) if len(sides) == 2 else (sides[0] > 0, sides[0] < 0)  # the free side's arm hangs
    body = figure(pelvis, forward, lean=torso.lean, hands=(None, None), feet=feet, arms=arms, legs=legs,
                  head_turn=_unit(forward + _horizontal(obstacles.mean(axis=0) - pelvis) * 0.5 - up * 0.3))
    primitives, shoulders = list(subject.primitives), subject.shoulders
    if torso.shoulders is not None:
        # The upper arms run from the elbows to the new shoulders, clear of the object, and so do the legs.
        t = np.linspace(0.3, 1.0, 8)[:, None, None]
        reach = subject.elbows[None] + t * (torso.shoulders - subject.elbows)[None]
        if clearance(reach.reshape(-1, 3), obstacles) < 0.05:
            return None
        if feet[0] is not None:
            hips = [pelvis - spine * 0.04 + torso.right * side * 0.09 for side in (-1.0, 1.0)]
            knees = [two_link(hip, foot, 0.44, 0.43, forward)[0] for hip, foot in zip(hips, feet)]
            leg_points = [h + t * (k - h) for h, k in zip(hips, knees) for t in (0.5, 1.0)] + [
                k + t * (f - k) for k, f in zip(knees, feet) for t in (0.5, 1.0)]
            if clearance(np.array(leg_points), obstacles) < 0.08:
                return None
        for index, elbow, shoulder in zip(subject.upper_arms, subject.elbows, torso.shoulders):
            primitives[int(index)] = _limb(elbow, shoulder, 0.041, SLEEVE)
        shoulders = torso.shoulders
    if not legs:  # behind a table top: frame points under it (the pelvis, a hanging hand) are hidden, not framed
        body = Subject(body.primitives, body.frame[body.frame[:, 1] >= ground])
    joined = Subject(primitives + body.primitives, subject.frame, subject.arms, shoulders, subject.sides,
                     subject.elbows, subject.upper_arms)
    return joined, body


def with_body(subject: Subject, obstacles: np.ndarray, rng: np.random.Generator, *,
              ground: float | None) -> tuple[Subject, Subject] | None:
    """``subject`` (one or two hands with their arms) with the rest of a person behind it.

    The torso, head and legs join the arms at their shoulders, the head
    turned to the ``obstacles [k, 3]`` (points of the object). First upright,
    the torso on the far side from the object and the shoulders where the
    arms end; where that does not fit, up to :data:`_BODY_TRIES` random
    poses: the torso facing about towards the object and leaning forwards,
    each upper arm turned about its elbow to reach its shoulder. A hand of
    its own hangs on a free side. Over a floor at ``ground`` the feet stand
    on it (crouching, for a turned pose low over it); too low for that (a
    table top, which the renderer then cuts the body at) the legs are left out.

    Returns:
        ``(subject with the body, the body alone)``: the body's frame points
        (head, pelvis, feet) let the camera keep the whole person in the
        picture or not. None when the subject has no arm to join or two of
        one side, or no pose tried keeps the torso, the turned upper arms and
        the legs clear of the object with enough of the person above the ground.
    """
    if len(subject.shoulders) not in (1, 2) or (len(subject.shoulders) == 2 and subject.sides[0] == subject.sides[1]):
        return None
    centre = obstacles.mean(axis=0)
    torso = _torso_as_built(subject, centre, rng)
    placed = None if torso is None else _place_body(subject, obstacles, torso, rng, ground)
    for _ in range(_BODY_TRIES if placed is None else 0):
        torso = _torso_turned(subject, centre, rng)
        placed = None if torso is None else _place_body(subject, obstacles, torso, rng, ground)
        if placed is not None:
            break
    return placed
