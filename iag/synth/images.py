"""Interaction images: a subject using an object, rendered headlessly, with tight boxes.

:func:`render_interaction` builds the scene of an (object, affordance) pair
(:mod:`iag.synth.scenes`), picks a random camera around the side the scene
prefers, colours the object at random and the subject in a constant skin
tone, paints a cluttered background (a wall with shapes, a floor or table
plane with a soft contact shadow), and measures the subject and object
boxes from the pixels each one covers.
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from collections.abc import Callable, Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

from iag.constants import OBJECT_AFFORDANCES, OBJECTS
from iag.errors import InputError
from iag.synth.geometry import Primitive, apply_rotation, clearance, rotation_about, sample_surface
from iag.synth.objects import SynthObject, object_primitives
from iag.synth.raster import BACKGROUND, OBJECT, PROP, SUBJECT, Camera, RenderItem, look_at_camera, render_items
from iag.synth.scenes import Scene, build_scene
from iag.synth.subjects import with_body

__all__ = ["render_interaction", "IMAGE_SIDES", "SKIN_COLOUR", "SKIN_TONES", "PHOTO_BACKGROUND_SHARE", "TEXTURED_MATERIALS"]

IMAGE_SIDES = (256, 400)  # each side of an image is drawn from this range (pixels)
SKIN_COLOUR = (0.88, 0.66, 0.52)
# Photo-like renders draw the skin between these tones (light to dark, linear RGB-ish 0..1),
# dress the figure, and paint the wall with a photograph this share of the time.
SKIN_TONES = ((0.96, 0.80, 0.69), (0.88, 0.66, 0.52), (0.73, 0.52, 0.38), (0.55, 0.37, 0.25), (0.36, 0.23, 0.15))
PHOTO_BACKGROUND_SHARE = 0.6
# Object materials that a textured photo-like render covers with a photograph's grain (not metal, screens, liquids).
TEXTURED_MATERIALS = frozenset({"main", "accent", "fabric", "board", "white", "dark"})
# A render with a body behind the hands frames the whole person this share of the time (else the view of the hands).
WHOLE_BODY_SHARE = 0.35
LIGHT_ELEVATION = (15.0, 80.0)  # degrees above the horizon of a photo-like image's drawn light
CLUTTER_COUNT = (1, 3)  # other objects beside the object in a cluttered image
_CLUTTER_GAP = (0.04, 0.45)  # metres between the object's and a neighbour's footprints
_BACKGROUND_DIR = Path(__file__).with_name("backgrounds")
_MIN_PIXELS = {OBJECT: 500, SUBJECT: 120}
_ATTEMPTS = 8
_TOUCH_PX = 2.0  # subject and object boxes must overlap or come this close

BoxXYXY = tuple[float, float, float, float]


def _random_colour(rng: np.random.Generator, *, sat=(0.25, 0.85), val=(0.3, 0.9)) -> tuple[float, float, float]:
    """A random colour that is not skin-like, so the subject stands out."""
    while True:
        h, s, v = rng.random(), rng.uniform(*sat), rng.uniform(*val)
        if 0.02 < h < 0.13 and s < 0.75 and v > 0.5:
            continue
        return colorsys.hsv_to_rgb(h, s, v)


def _screen_texture(rng: np.random.Generator):
    """A colourful 'desktop' as a function of a screen's local coordinates ``[n, 3] -> [n, 3]``."""
    base_a, base_b = np.array(_random_colour(rng, val=(0.5, 1.0))), np.array(_random_colour(rng, val=(0.5, 1.0)))
    rects = []
    for _ in range(int(rng.integers(2, 6))):
        x0, y0 = rng.uniform(0.0, 0.7, 2)
        rects.append((x0, y0, x0 + rng.uniform(0.15, 0.45), y0 + rng.uniform(0.15, 0.45), np.array(_random_colour(rng, val=(0.7, 1.0)))))

    def texture(local: np.ndarray) -> np.ndarray:
        u, v = local[:, 0], local[:, 1]
        col = base_a * (1 - v[:, None]) + base_b * v[:, None]
        for x0, y0, x1, y1, c in rects:
            inside = (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
            col[inside] = c
        return col * 0.95 + 0.05

    return texture


def _palette(rng: np.random.Generator, screen_on: bool) -> dict:
    main = _random_colour(rng)
    accent = _random_colour(rng) if rng.random() < 0.6 else tuple(np.array(main) * 0.55)
    grey = rng.uniform(0.62, 0.85)
    return {
        "main": main,
        "accent": accent,
        "metal": (grey, grey, grey * 1.02),
        "dark": (rng.uniform(0.07, 0.16),) * 3,
        "white": (rng.uniform(0.84, 0.95),) * 3,
        "fabric": colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.05, 0.3), rng.uniform(0.78, 0.95)),
        "keys": (rng.uniform(0.1, 0.2),) * 3 if rng.random() < 0.6 else (rng.uniform(0.85, 0.95),) * 3,
        "screen": _screen_texture(rng) if screen_on else (0.05, 0.06, 0.09),
        "skin": tuple(np.array(SKIN_COLOUR) * rng.uniform(0.95, 1.04)),
        "liquid": (0.45, 0.66, 0.95),
        "coffee": (0.3, 0.17, 0.08),
        "paper": (0.95, 0.95, 0.9),
        "plant": (0.22, 0.55, 0.2),
        "board": colorsys.hsv_to_rgb(rng.uniform(0.06, 0.1), rng.uniform(0.4, 0.6), rng.uniform(0.45, 0.7)),
        "bread": (0.8, 0.58, 0.32),
    }


_FRUIT = ((0.95, 0.5, 0.08), (0.82, 0.1, 0.1), (0.45, 0.75, 0.18), (0.95, 0.82, 0.15))
_FLOWER = ((0.9, 0.1, 0.2), (0.98, 0.85, 0.1), (0.95, 0.5, 0.75), (0.55, 0.25, 0.8), (0.97, 0.97, 0.97))


def _colour_of(prim: Primitive, palette: dict, rng: np.random.Generator):
    m = prim.material
    if m == "fruit":
        return _FRUIT[int(rng.integers(len(_FRUIT)))]
    if m == "flower":
        return _FLOWER[int(rng.integers(len(_FLOWER)))]
    if m == "item":
        return _random_colour(rng)
    return palette.get(m, palette["main"])


def _dress(rng: np.random.Generator) -> dict:
    """Skin and clothes of one photo-like figure: palette entries for the subject's materials."""
    low = int(rng.integers(len(SKIN_TONES) - 1))
    t = rng.random()
    skin = tuple(float(v) for v in np.array(SKIN_TONES[low]) * (1 - t) + np.array(SKIN_TONES[low + 1]) * t)
    top = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.8), rng.uniform(0.12, 0.95))
    bottoms = colorsys.hsv_to_rgb(rng.choice([0.6, 0.62, 0.08, 0.0]), rng.uniform(0.0, 0.6), rng.uniform(0.1, 0.7))
    shoes = (rng.uniform(0.05, 0.9),) * 3
    # Short sleeves show the skin of the upper arm.
    return {"skin": skin, "top": top, "sleeve": top if rng.random() < 0.7 else skin, "bottoms": bottoms, "shoes": shoes}


def _items(scene: Scene, palette: dict, rng: np.random.Generator, textures: np.random.Generator | None = None,
           body: set[int] | None = None, body_rng: np.random.Generator | None = None) -> list[RenderItem]:
    """Render items of the scene. ``body``: ids of the primitives of a person added behind the hands
    (:func:`~iag.synth.subjects.with_body`): drawn only above the scene's ground (a table top hides the rest),
    their probes drawn from ``body_rng`` so that ``rng`` draws what it would without them."""
    out = []
    for layer, prims in ((OBJECT, scene.obj), (SUBJECT, scene.subject.primitives), (PROP, scene.props)):
        for p in prims:
            if layer != SUBJECT:
                colour = _colour_of(p, palette, rng)
                if textures is not None and layer == OBJECT and p.material in TEXTURED_MATERIALS and not callable(colour):
                    colour = _photo_texture(colour, textures)
            else:  # clothes are skin-coloured unless the palette dresses the figure (see _dress)
                colour = palette.get(p.material, palette["skin"])
            shine = 0.35 if p.material in ("metal", "liquid") else (0.12 if layer == OBJECT else 0.0)
            in_body = body is not None and id(p) in body
            out.append(RenderItem(p, layer, colour, shine=shine, emissive=(p.material == "screen" and callable(palette["screen"])),
                                  probe=p.sample(48, body_rng if in_body else rng)[0], above=scene.ground if in_body else None))
    return out


def _footprint(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (the points' mean, on the ground plane) and radius of the upright cylinder about it that holds them all."""
    centre = points.mean(axis=0) * np.array([1.0, 0.0, 1.0])
    return centre, float(np.linalg.norm((points - centre)[:, [0, 2]], axis=1).max())


def clutter(scene: Scene, class_name: str, rng: np.random.Generator) -> list[list[Primitive]]:
    """Other objects standing on the scene's ground beside its object, as in a real room or on a real table.

    :data:`CLUTTER_COUNT` objects of other SynthPIAD classes, each no larger
    than the larger of 0.4 m and 1.3 times the object, turned at random, their
    footprints :data:`_CLUTTER_GAP` from the object's and apart from each
    other, and 5 cm clear of the subject. None for a scene without a ground
    (an object held in the air). All the draws come from ``rng``.

    Returns:
        One list of primitives per object placed (fewer than drawn where none
        of 8 tries fits).
    """
    if scene.ground is None:
        return []
    obj_points = sample_surface(scene.obj, 300, rng).points
    limit = max(0.4, 1.3 * float(np.ptp(obj_points, axis=0).max()))
    centre, radius = _footprint(obj_points)
    subject_points = sample_surface(scene.subject.primitives, 400, rng).points
    others = [name for name in OBJECTS if name != class_name]
    placed: list[list[Primitive]] = []
    taken: list[tuple[np.ndarray, float]] = []  # the footprints of the objects placed so far
    for _ in range(int(rng.integers(CLUTTER_COUNT[0], CLUTTER_COUNT[1] + 1))):
        for _ in range(8):
            prims = object_primitives(others[int(rng.integers(len(others)))], rng)
            rot = rotation_about((0.0, 1.0, 0.0), rng.uniform(0.0, 2.0 * math.pi))
            points = sample_surface(prims, 150, rng).points @ rot.T
            if float(np.ptp(points, axis=0).max()) > limit:
                continue
            own_centre, own_radius = _footprint(points)
            a = rng.uniform(0.0, 2.0 * math.pi)
            spot = centre + np.array([math.cos(a), 0.0, math.sin(a)]) * (radius + own_radius + rng.uniform(*_CLUTTER_GAP))
            shift = spot - own_centre + np.array([0.0, scene.ground - float(points[:, 1].min()), 0.0])
            if any(np.linalg.norm(spot - c) < r + own_radius + 0.02 for c, r in taken):
                continue
            if clearance(points + shift, subject_points) < 0.05:
                continue
            placed.append([p.moved(rot, shift) for p in prims])
            taken.append((spot, own_radius))
            break
    return placed


def _clutter_items(objects: list[list[Primitive]], palette: dict, rng: np.random.Generator) -> list[RenderItem]:
    """Render items of :func:`clutter`'s objects, each in colours of its own."""
    items = []
    for prims in objects:
        own = dict(palette, main=_random_colour(rng), accent=_random_colour(rng),
                   fabric=colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.05, 0.4), rng.uniform(0.5, 0.95)))
        for p in prims:
            colour = _colour_of(p, own, rng)
            if callable(colour):  # a screen: switched off
                colour = (0.05, 0.06, 0.09)
            shine = 0.35 if p.material in ("metal", "liquid") else 0.12
            items.append(RenderItem(p, PROP, colour, shine=shine, probe=p.sample(48, rng)[0]))
    return items


def _view(scene: Scene, rng: np.random.Generator) -> tuple[float, float, np.ndarray]:
    """Azimuth, elevation (radians) and the unit vector towards the camera.

    Views looking down a forearm are redrawn: the arm would fill the picture.
    """
    for _ in range(24):
        az = math.radians(scene.azimuth + rng.uniform(-scene.spread, scene.spread) + rng.uniform(-8, 8))
        el = math.radians(rng.uniform(*scene.elevation))
        back = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        if len(scene.subject.arms) == 0 or float((scene.subject.arms @ back).max()) < 0.15:
            break
    return az, el, back


def _camera(scene: Scene, frame_points: np.ndarray, rng: np.random.Generator) -> Camera:
    width, height = (int(v) for v in rng.integers(IMAGE_SIDES[0], IMAGE_SIDES[1] + 1, 2))
    az, el, back = _view(scene, rng)
    lo, hi = frame_points.min(axis=0), frame_points.max(axis=0)
    target = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    # Never inside the scene: farther than every framed point along the view.
    nearest = float(((frame_points - target) @ back).max())
    # Far enough that an arm reaching in from the side is not blown up by perspective.
    distance = max(radius * rng.uniform(2.6, 4.0), rng.uniform(0.6, 0.9), nearest + radius * 0.6 + 0.05)
    return look_at_camera(target, az, el, distance, width=width, height=height, frame_points=frame_points,
                          fill=rng.uniform(0.62, 0.88), offset=rng.uniform(-0.8, 0.8, 2), roll=math.radians(rng.uniform(-6, 6)))


def _rays(camera: Camera) -> np.ndarray:
    """``[H, W, 3]`` world directions through the pixel centres."""
    ys, xs = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64) + 0.5
    cam = np.stack([(xs - camera.cx) / camera.focal, -(ys - camera.cy) / camera.focal, np.ones_like(xs)], axis=-1)
    return apply_rotation(camera.rotation.T, cam.reshape(-1, 3)).reshape(cam.shape)


@lru_cache(maxsize=1)
def _background_photos() -> tuple[np.ndarray, ...]:
    """The bundled photographs (see ``backgrounds/LICENSES.md``) as ``[H, W, 3]`` uint8 arrays."""
    return tuple(np.asarray(Image.open(p).convert("RGB")) for p in sorted(_BACKGROUND_DIR.glob("*.jpg")))


def _photo_texture(colour: Sequence[float], rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """A surface colour ``local [n, 3] -> [n, 3]``: ``colour`` with the grain of a patch of a bundled photograph.

    The patch's luminance modulates ``colour`` (wood, weave, gravel, print) and some of its own colour shows
    through; it repeats 1-4 times across the part's local coordinates.
    """
    photos = _background_photos()
    photo = photos[int(rng.integers(len(photos)))]
    ph, pw = photo.shape[:2]
    side = int(rng.integers(24, max(25, min(ph, pw) // 2)))
    y0, x0 = int(rng.integers(ph - side + 1)), int(rng.integers(pw - side + 1))
    patch = photo[y0 : y0 + side, x0 : x0 + side].astype(np.float64) / 255.0
    lum = patch.mean(axis=2, keepdims=True)
    detail = np.clip(1.0 + rng.uniform(0.6, 1.4) * (lum - lum.mean()) / max(float(lum.std()), 0.05) * 0.25, 0.3, 1.7)
    show = rng.uniform(0.0, 0.45)  # how much of the photograph's own colour shows
    texel = (1.0 - show) * np.asarray(colour, dtype=np.float64) * detail + show * patch
    repeats = rng.uniform(1.0, 4.0, 2)

    def texture(local: np.ndarray) -> np.ndarray:
        u = ((local[:, 0] + local[:, 2]) * repeats[0]) % 1.0
        v = (local[:, 1] * repeats[1]) % 1.0
        return np.clip(texel[(v * side).astype(np.int64) % side, (u * side).astype(np.int64) % side], 0.0, 1.0)

    return texture


def _photo_wall(width: int, height: int, rng: np.random.Generator) -> Image.Image:
    """A random crop of a bundled photograph, flipped, tinted, resized to ``width x height``."""
    photos = _background_photos()
    photo = photos[int(rng.integers(len(photos)))]
    ph, pw = photo.shape[:2]
    aspect = width / height
    crop_w = min(pw, ph * aspect) * rng.uniform(0.45, 1.0)
    crop_h = crop_w / aspect
    x0, y0 = rng.uniform(0, pw - crop_w), rng.uniform(0, ph - crop_h)
    wall = Image.fromarray(photo).crop((int(x0), int(y0), int(x0 + crop_w), int(y0 + crop_h))).resize((width, height), Image.BILINEAR)
    if rng.random() < 0.5:
        wall = wall.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
    tint = np.array(_random_colour(rng, sat=(0.0, 0.35), val=(0.75, 1.0)), dtype=np.float32)
    pixels = np.asarray(wall, dtype=np.float32) * (0.55 + 0.45 * tint) * rng.uniform(0.7, 1.2)
    return Image.fromarray(np.clip(pixels, 0, 255).astype(np.uint8))


def _background(camera: Camera, scene: Scene, obj_points: np.ndarray, rng: np.random.Generator, *, photo: bool = False) -> np.ndarray:
    """``[H, W, 3]`` float: a wall with clutter (or a photograph) and, when the scene has one, a floor plane."""
    w, h = camera.width, camera.height
    if photo:
        canvas = _photo_wall(w, h, rng).filter(ImageFilter.GaussianBlur(rng.uniform(0.0, 2.5)))
        return _floor(camera, scene, obj_points, np.asarray(canvas, dtype=np.float32) / np.float32(255.0), rng)
    top, bottom = np.array(_random_colour(rng, sat=(0.05, 0.45), val=(0.45, 0.95))), np.array(_random_colour(rng, sat=(0.05, 0.45), val=(0.3, 0.85)))
    t = np.linspace(0, 1, h)[:, None, None]
    wall = top * (1 - t) + bottom * t + np.zeros((1, w, 3))
    canvas = Image.fromarray((np.clip(wall, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(canvas, "RGBA")
    for _ in range(int(rng.integers(5, 13))):
        c = tuple(int(v * 255) for v in _random_colour(rng, sat=(0.1, 0.7), val=(0.25, 0.95))) + (int(rng.integers(90, 230)),)
        x0, y0 = rng.uniform(-0.1, 1.0) * w, rng.uniform(-0.1, 1.0) * h
        x1, y1 = x0 + rng.uniform(0.05, 0.45) * w, y0 + rng.uniform(0.05, 0.45) * h
        kind = rng.random()
        if kind < 0.45:
            draw.rectangle((x0, y0, x1, y1), fill=c)
        elif kind < 0.8:
            draw.ellipse((x0, y0, x1, y1), fill=c)
        else:
            pts = [tuple(p) for p in rng.uniform([x0, y0], [x1 + 1, y1 + 1], (int(rng.integers(3, 6)), 2))]
            draw.polygon(pts, fill=c)
    canvas = canvas.filter(ImageFilter.GaussianBlur(rng.uniform(0.5, 2.5)))
    return _floor(camera, scene, obj_points, np.asarray(canvas, dtype=np.float32) / np.float32(255.0), rng)


def _floor(camera: Camera, scene: Scene, obj_points: np.ndarray, bg: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``bg`` with the scene's floor plane (tiled, fogged, with a contact shadow), when it has one."""
    if scene.ground is not None:
        rays = _rays(camera).astype(np.float32)
        down = rays[..., 1] < -1e-6
        tt = np.where(down, (scene.ground - camera.position[1]) / np.where(down, rays[..., 1], -1.0), np.inf)
        hit = camera.position.astype(np.float32) + rays * np.where(down, tt, 0.0).astype(np.float32)[..., None]
        floor_a = np.array(_random_colour(rng, sat=(0.05, 0.5), val=(0.35, 0.85)), dtype=np.float32)
        floor_b = floor_a * rng.uniform(0.75, 0.92)
        tile = rng.uniform(0.15, 0.6)
        if rng.random() < 0.5:
            pattern = ((np.floor(hit[..., 0] / tile) + np.floor(hit[..., 2] / tile)) % 2)[..., None]
        else:
            pattern = (np.floor(hit[..., 0] / tile * 2) % 2)[..., None]
        floor = floor_a * (1 - pattern) + floor_b * pattern
        fog = np.clip(np.where(down, tt, 1e9) / (np.linalg.norm(camera.position) * 6 + 1e-6), 0, 1)[..., None]
        floor = floor * (1 - fog) + bg * fog
        floor = _contact_shadow(camera, scene.ground, obj_points, floor, rng)
        bg = np.where(down[..., None] & (fog < 1), floor, bg)
    return bg


def _contact_shadow(camera: Camera, ground: float, points: np.ndarray, floor: np.ndarray, rng) -> np.ndarray:
    """Darken the floor under the points that stand near it."""
    low = points[points[:, 1] < ground + 0.25 * (points[:, 1].max() - ground) + 1e-3]
    if len(low) == 0:
        return floor
    flat = low.copy()
    flat[:, 1] = ground
    px, depth = camera.project(flat)
    mask = Image.new("L", (camera.width, camera.height), 0)
    draw = ImageDraw.Draw(mask)
    for (x, y), z in zip(px, depth):
        if z > 0:
            draw.ellipse((x - 3, y - 2, x + 3, y + 2), fill=255)
    mask = mask.filter(ImageFilter.GaussianBlur(6))
    m = np.asarray(mask, dtype=np.float32)[..., None] / np.float32(255.0)
    return floor * (1 - np.float32(rng.uniform(0.25, 0.45)) * m)


def _bbox(layer: np.ndarray, which: int) -> tuple[BoxXYXY | None, int]:
    ys, xs = np.nonzero(layer == which)
    if len(xs) == 0:
        return None, 0
    return (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)), len(xs)


def _touching(a: BoxXYXY, b: BoxXYXY, tol: float) -> bool:
    gap_x = max(a[0] - b[2], b[0] - a[2], 0.0)
    gap_y = max(a[1] - b[3], b[1] - a[3], 0.0)
    return gap_x <= tol and gap_y <= tol


def _usable(rgb: np.ndarray, layer: np.ndarray, *, scale: float) -> bool:
    """Both the subject and the object show enough pixels, and their boxes overlap or touch."""
    obj_box, n_obj = _bbox(layer, OBJECT)
    sub_box, n_sub = _bbox(layer, SUBJECT)
    area = scale * scale
    return (obj_box is not None and sub_box is not None and n_obj >= _MIN_PIXELS[OBJECT] * area
            and n_sub >= _MIN_PIXELS[SUBJECT] * area and _touching(obj_box, sub_box, max(_TOUCH_PX * scale, 1.0)))


def lighting(rng: np.random.Generator) -> dict:
    """A random light for :func:`~iag.synth.raster.render_items`: from any side, :data:`LIGHT_ELEVATION`
    above the horizon, harder or softer (the key's strength against the ambient level)."""
    az, el = rng.uniform(0.0, 2.0 * math.pi), math.radians(rng.uniform(*LIGHT_ELEVATION))
    return {"light": (math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)),
            "ambient": rng.uniform(0.22, 0.5), "key": rng.uniform(0.5, 0.85)}


def _shoot(scene: Scene, items: list[RenderItem], frame_points: np.ndarray, rng: np.random.Generator,
           light: dict | None = None) -> tuple[Camera, np.ndarray, np.ndarray]:
    """A camera and its render ``(camera, rgb, layer)``: the first of :data:`_ATTEMPTS` random views that
    shows enough of both the subject and the object (else the last one tried)."""
    for attempt in range(_ATTEMPTS):
        camera = _camera(scene, frame_points, rng)
        # A quarter-resolution preview weeds out views that hide the subject or the object.
        last = attempt == _ATTEMPTS - 1
        if not last and not _usable(*render_items(items, camera.scaled(0.25), rng, **(light or {})), scale=0.25):
            continue
        rgb, layer = render_items(items, camera, rng, **(light or {}))
        if _usable(rgb, layer, scale=1.0) or last:
            break
    return camera, rgb, layer


def render_interaction(
    obj: SynthObject, affordance: str, rng: np.random.Generator, *, photo_like: bool = False,
    textures: np.random.Generator | None = None, bodies: np.random.Generator | None = None,
    clutters: np.random.Generator | None = None, lights: np.random.Generator | None = None,
    whole_body: float = WHOLE_BODY_SHARE,
) -> tuple[Image.Image, BoxXYXY, BoxXYXY]:
    """Render a subject performing ``affordance`` on ``obj``.

    Args:
        obj: the instance shown (a dataset pairs the image with clouds of
            *other* instances of the class).
        affordance: one of the affordances of ``obj``'s class.
        rng: drives the pose, props, camera, colours and background.
        photo_like: skin tones from :data:`SKIN_TONES`, clothes on the figure,
            and a photograph (``backgrounds/``) behind the scene in
            :data:`PHOTO_BACKGROUND_SHARE` of the images. Off, the output is
            exactly that of earlier versions for the same ``rng``.
        textures: with ``photo_like``, the object's painted parts (materials
            :data:`TEXTURED_MATERIALS`) wear patches of the bundled photographs
            drawn from this generator. It is separate from ``rng``, so the scene,
            camera, boxes and everything but the object's colours are those of
            the same render without it.
        bodies: with ``photo_like``, a subject that is only hands and arms
            gets the rest of a person behind it
            (:func:`~iag.synth.subjects.with_body`), drawn from this
            generator; ``whole_body`` of the time the whole person
            is framed, else only what falls in the picture around the hand. The subject box then
            covers the person's visible body, as PIAD's boxes do.
        clutters: with ``photo_like``, other objects stand beside the object
            (:func:`clutter`), drawn from this generator; where they hide the
            subject or the object from every view tried, they are left out.
        lights: with ``photo_like``, the scene is lit by a light drawn from
            this generator (:func:`lighting`) instead of the fixed one.
        whole_body: the share (0 to 1) of the renders with a person behind
            the hands that frame the whole person (default
            :data:`WHOLE_BODY_SHARE`). It reuses the same draw of ``bodies``,
            so other values change only which renders are framed whole.

    Returns:
        ``(image, subject_box, object_box)``: an RGB image with sides in
        :data:`IMAGE_SIDES` and two ``(x1, y1, x2, y2)`` boxes in its
        pixels, tight around what the subject and the object cover. They
        overlap or touch: the subject is in contact with the object.

    Raises:
        InputError: the class does not afford ``affordance``.
    """
    if affordance not in OBJECT_AFFORDANCES[obj.class_name]:
        raise InputError(
            f"{obj.class_name} does not afford {affordance!r}, expected one of {', '.join(OBJECT_AFFORDANCES[obj.class_name])}"
        )
    scene = build_scene(obj, affordance, rng)
    plain_scene = scene
    body_frame, body, turned = None, None, {}
    if photo_like and bodies is not None:
        joined = with_body(scene.subject, sample_surface(scene.obj, 300, bodies).points, bodies, ground=scene.ground)
        if joined is not None:
            scene = dataclasses.replace(scene, subject=joined[0])
            body_frame = joined[1].frame if bodies.random() < whole_body else None
            body = {id(p) for p in joined[1].primitives}
            # Upper arms turned to reach the body's shoulders, and what they were.
            turned = {id(new): old for new, old in zip(joined[0].primitives, plain_scene.subject.primitives) if new is not old}
    palette = _palette(rng, scene.screen_on)
    if photo_like:
        palette.update(_dress(rng))
    items = _items(scene, palette, rng, textures if photo_like else None, body, bodies)
    extra: set[int] = set()
    if photo_like and clutters is not None:
        extra_items = _clutter_items(clutter(scene, obj.class_name, clutters), palette, clutters)
        items += extra_items
        extra = {id(item) for item in extra_items}
    coarse = sample_surface(scene.obj, 400, rng).points
    frame_points = [coarse, scene.subject.frame]
    framed_props = [p for p in scene.props if p.part != "setting"]
    if framed_props:
        frame_points.append(sample_surface(framed_props, 200, rng).points)
    frame_points = np.concatenate(frame_points)
    framed = frame_points if body_frame is None else np.concatenate([frame_points, body_frame])
    light = lighting(lights) if photo_like and lights is not None else None
    camera, rgb, layer = _shoot(scene, items, framed, rng, light)
    if extra and not _usable(rgb, layer, scale=1.0):
        # The other objects hide the object or the subject from every view tried: the scene without them.
        items = [item for item in items if id(item) not in extra]
        camera, rgb, layer = _shoot(scene, items, framed, rng, light)
    if body is not None and not _usable(rgb, layer, scale=1.0):
        # The person hides the object or the hands from every view tried: the scene without them.
        scene = plain_scene
        items = [item for item in items if id(item.primitive) not in body]
        items = [dataclasses.replace(item, primitive=turned[id(item.primitive)], probe=turned[id(item.primitive)].sample(48, bodies)[0])
                 if id(item.primitive) in turned else item for item in items]
        camera, rgb, layer = _shoot(scene, items, frame_points, rng, light)
    obj_box, _ = _bbox(layer, OBJECT)
    sub_box, _ = _bbox(layer, SUBJECT)
    bg = _background(camera, scene, coarse, rng, photo=photo_like and rng.random() < PHOTO_BACKGROUND_SHARE)
    image = np.where((layer != BACKGROUND)[..., None], rgb, bg)
    image = image + np.float32(0.012) * rng.standard_normal(image.shape, dtype=np.float32)
    pil = Image.fromarray((np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)).filter(ImageFilter.GaussianBlur(0.5))
    if obj_box is None or sub_box is None:
        raise RuntimeError(f"{obj.class_name}/{affordance}: the scene left the subject or the object out of every view")
    return pil, sub_box, obj_box
