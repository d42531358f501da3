"""SynthPIAD: procedural objects, soft labels, renders and the PIAD-format writer.

Fast tests cover the pieces; the tests marked slow generate the ``tiny``
scale once per module (and once more for the determinism check) and check
the files the way a PIAD reader sees them.
"""

from __future__ import annotations

import errno
import hashlib
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from iag.cli.synth import main as synth_main
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, NUM_POINTS, OBJECT_AFFORDANCES, OBJECTS, UNSEEN_TEST_OBJECTS
from iag.errors import InputError, OutputError
from iag.data.io import read_labelme_boxes, read_piad_points
from iag.synth import affordance_labels, generate_dataset, make_object, plan_lists, render_interaction
from iag.synth import dataset as synth_dataset
from iag.synth.dataset import format_point_file, labelme_json
from iag.synth.geometry import Box, sample_surface
from iag.synth.images import WHOLE_BODY_SHARE
from iag.synth.labels import LABEL_FLOOR, LABEL_WIDTH, surface_distances

IMG_RE = re.compile(r"^(Seen|Unseen)/Img/(Train|Test)/(\w+)/(\w+)/Img_(Train|Test)_(\w+?)_([a-z]+)_(\d+)\.jpg$")
BOX_RE = re.compile(r"^(Seen|Unseen)/Box/(Train|Test)/(\w+)/(\w+)/Img_(Train|Test)_(\w+?)_([a-z]+)_(\d+)\.json$")
POINT_RE = re.compile(r"^(Seen|Unseen)/Point/(Train|Test)/(\w+)/Point_(Train|Test)_(\w+)_(\d+)\.txt$")
LIST_NAMES = ("Img_Train", "Box_Train", "Point_Train", "Img_Test", "Box_Test", "Point_Test")
SIDES = (256, 400)


def sim(p: np.ndarray, q: np.ndarray) -> float:
    """PIAD's SIM: the overlap of the two maps, each normalised to sum 1."""
    p = p / max(p.sum(), 1e-12)
    q = q / max(q.sum(), 1e-12)
    return float(np.minimum(p, q).sum())


def image_fields(path: str) -> tuple[str, str]:
    """(object, affordance): third- and second-from-last ``_`` fields of the stem."""
    fields = Path(path).stem.split("_")
    return fields[-3], fields[-2]


def gap(a, b) -> float:
    """Largest axis gap between two boxes (0 when they overlap or touch)."""
    return max(a[0] - b[2], b[0] - a[2], a[1] - b[3], b[1] - a[3], 0.0)


@pytest.fixture(scope="module")
def labelled():
    """One instance of every class with its soft labels."""
    out = {}
    for name in OBJECTS:
        obj = make_object(name, np.random.default_rng([0, 11]))
        out[name] = (obj, affordance_labels(obj))
    return out


# ------------------------------------------------------------------ objects


def test_every_class_makes_a_cloud_with_its_functional_regions(labelled):
    for name in OBJECTS:
        obj, _ = labelled[name]
        assert obj.class_name == name
        assert obj.points.shape == (NUM_POINTS, 3) and np.isfinite(obj.points).all()
        assert np.allclose(np.linalg.norm(obj.normals, axis=1), 1.0, atol=1e-6)
        assert re.fullmatch(r"[0-9a-f]{32}", obj.shape_id)
        assert set(obj.functional) == set(OBJECT_AFFORDANCES[name])
        for affordance in OBJECT_AFFORDANCES[name]:
            assert obj.region_mask(affordance).sum() >= 10, (name, affordance)


def test_instances_differ_and_repeat_with_the_same_generator(labelled):
    for name in OBJECTS:
        a, _ = labelled[name]
        b = make_object(name, np.random.default_rng([1, 11]))
        extent_a = np.ptp(a.points, axis=0)
        extent_b = np.ptp(b.points, axis=0)
        assert a.shape_id != b.shape_id
        assert not np.allclose(extent_a, extent_b, rtol=1e-3), name
    again = make_object("Mug", np.random.default_rng([0, 11]))
    first, _ = labelled["Mug"]
    assert again.shape_id == first.shape_id
    assert np.array_equal(again.points, first.points)


def test_unknown_class_is_an_input_error():
    with pytest.raises(InputError, match="unknown object class 'Teapot'"):
        make_object("Teapot", np.random.default_rng(0))


# ------------------------------------------------------------------ labels


def test_maps_are_one_on_the_functional_part_and_zero_for_other_affordances(labelled):
    for name, (obj, labels) in labelled.items():
        assert labels.shape == (NUM_POINTS, len(AFFORDANCES)) and labels.dtype == np.float32
        assert labels.min() >= 0.0 and labels.max() <= 1.0
        afforded = [AFFORDANCE_INDEX[a] for a in OBJECT_AFFORDANCES[name]]
        others = [k for k in range(len(AFFORDANCES)) if k not in afforded]
        assert not labels[:, others].any(), name
        for affordance in OBJECT_AFFORDANCES[name]:
            column = labels[:, AFFORDANCE_INDEX[affordance]]
            mask = obj.region_mask(affordance)
            assert (column[mask] == 1.0).all()
            assert (column[~mask] < 1.0).all()


def test_maps_never_exceed_the_gaussian_of_the_straight_line_distance(labelled):
    # Distances along the surface are never shorter than straight ones, so a
    # label is at most the Gaussian of the straight distance, and 0 where that
    # is under the floor. Points labelled 0 satisfy both; check the others.
    for name, (obj, labels) in labelled.items():
        sigma = LABEL_WIDTH * obj.radius
        for affordance in OBJECT_AFFORDANCES[name]:
            region = obj.points[obj.region_mask(affordance)]
            column = labels[:, AFFORDANCE_INDEX[affordance]]
            lit = np.flatnonzero(column > 0)
            d = np.sqrt(((obj.points[lit, None, :] - region[None, :, :]) ** 2).sum(-1)).min(axis=1)
            bound = np.exp(-0.5 * (d / sigma) ** 2)
            assert (column[lit] <= bound + 1e-5).all(), (name, affordance)
            assert (bound >= LABEL_FLOOR * 0.999).all(), (name, affordance)


def test_maps_of_different_affordances_of_a_class_mostly_differ(labelled):
    values = []
    for name, (_, labels) in labelled.items():
        for a, b in itertools.combinations(OBJECT_AFFORDANCES[name], 2):
            values.append(sim(labels[:, AFFORDANCE_INDEX[a]], labels[:, AFFORDANCE_INDEX[b]]))
    values = np.array(values)
    assert len(values) == 43
    assert (values < 0.5).mean() >= 0.9
    assert values.mean() < 0.3


def test_surface_distance_along_a_circle_is_the_arc_length():
    angles = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    points = np.stack([np.cos(angles), np.zeros_like(angles), np.sin(angles)], axis=1)
    source = np.zeros(len(points), dtype=bool)
    source[0] = True
    d = surface_distances(points, points.copy(), source)
    arc = np.minimum(angles, 2 * math.pi - angles)
    assert np.allclose(d, arc, rtol=0.01, atol=1e-3)


def test_surface_distance_goes_around_a_thin_wall():
    # The two faces of a 1 cm sheet are 1 cm apart in space but 0.5 m apart along it.
    sheet = Box(size=(1.0, 0.01, 1.0))
    sample = sample_surface([sheet], 4000, np.random.default_rng(0))
    top = sample.normals[:, 1] > 0.5
    bottom = sample.normals[:, 1] < -0.5
    source = top & (np.abs(sample.points[:, 0]) < 0.1) & (np.abs(sample.points[:, 2]) < 0.1)
    d = surface_distances(sample.points, sample.normals, source)
    below = bottom & (np.abs(sample.points[:, 0]) < 0.1) & (np.abs(sample.points[:, 2]) < 0.1)
    assert below.sum() > 10
    assert d[below].min() > 0.7


# ------------------------------------------------------------------ renders


@pytest.mark.parametrize("name, affordance", [("Mug", "grasp"), ("Chair", "sit"), ("Knife", "stab")])
def test_render_is_deterministic_with_touching_boxes_inside_the_image(name, affordance):
    results = []
    for _ in range(2):
        rng = np.random.default_rng(5)
        obj = make_object(name, rng)
        results.append(render_interaction(obj, affordance, rng))
    (img_a, sub_a, obj_a), (img_b, sub_b, obj_b) = results
    assert np.array_equal(np.asarray(img_a), np.asarray(img_b)) and sub_a == sub_b and obj_a == obj_b
    w, h = img_a.size
    assert SIDES[0] <= w <= SIDES[1] and SIDES[0] <= h <= SIDES[1] and img_a.mode == "RGB"
    for box in (sub_a, obj_a):
        assert 0 <= box[0] < box[2] <= w and 0 <= box[1] < box[3] <= h
    assert gap(sub_a, obj_a) <= 2.0


@pytest.mark.parametrize("name, affordance", [("Chair", "sit"), ("Mug", "grasp")])
def test_photo_like_render_keeps_geometry_and_boxes_and_changes_only_the_look(name, affordance):
    from iag.synth.images import _dress, _photo_wall

    plain = render_interaction(make_object(name, np.random.default_rng(5)), affordance, np.random.default_rng(5))
    photo = [render_interaction(make_object(name, np.random.default_rng(5)), affordance, np.random.default_rng(5), photo_like=True)
             for _ in range(2)]
    assert np.array_equal(np.asarray(photo[0][0]), np.asarray(photo[1][0])) and photo[0][1:] == photo[1][1:]  # seeded
    assert not np.array_equal(np.asarray(plain[0]), np.asarray(photo[0][0]))
    w, h = photo[0][0].size
    for box in photo[0][1:]:
        assert 0 <= box[0] < box[2] <= w and 0 <= box[1] < box[3] <= h
    assert gap(photo[0][1], photo[0][2]) <= 2.0
    # Dressed: skin within the tone range, clothes not forced to skin.
    from iag.synth.images import SKIN_TONES

    tones = np.array(SKIN_TONES)
    for seed in range(20):
        dress = _dress(np.random.default_rng(seed))
        assert np.all(np.array(dress["skin"]) >= tones.min(axis=0) - 1e-9) and np.all(np.array(dress["skin"]) <= tones.max(axis=0) + 1e-9)
        assert set(dress) == {"skin", "top", "sleeve", "bottoms", "shoes"}
    wall = _photo_wall(300, 200, np.random.default_rng(0))
    assert wall.size == (300, 200) and np.asarray(wall).std() > 5  # a photograph, not a flat colour


@pytest.mark.parametrize("name, affordance", [("Bag", "lift"), ("Chair", "sit")])
def test_textures_change_only_the_objects_colours(name, affordance):
    """A textured render is the untextured one (same scene, camera, boxes) with a photograph's grain on the object."""
    from iag.synth.images import _photo_texture

    def render(textures):
        return render_interaction(make_object(name, np.random.default_rng(7)), affordance, np.random.default_rng(7),
                                  photo_like=True, textures=textures)

    plain, textured = render(None), render(np.random.default_rng(1))
    assert plain[1:] == textured[1:]  # the boxes
    a, b = np.asarray(plain[0], dtype=np.int16), np.asarray(textured[0], dtype=np.int16)
    changed = np.abs(a - b).max(axis=2) > 0
    assert changed.sum() > 200  # the object's surface
    x1, y1, x2, y2 = textured[2]
    margin = 3  # the final half-pixel blur spreads an edge by a pixel or two
    outside = changed.copy()
    outside[max(0, int(y1) - margin) : int(y2) + margin, max(0, int(x1) - margin) : int(x2) + margin] = False
    assert not outside.any()
    # A texture: colours in range, varying over the surface, the same at the same place.
    texture = _photo_texture((0.6, 0.3, 0.2), np.random.default_rng(3))
    local = np.random.default_rng(4).random((5000, 3))
    colours = texture(local)
    assert colours.shape == (5000, 3) and colours.min() >= 0 and colours.max() <= 1
    assert colours.std(axis=0).max() > 0.02
    assert np.allclose(texture(local), colours)  # a fixed surface pattern, not noise


def test_a_body_joins_the_arm_at_its_shoulder_clear_of_the_object():
    from iag.synth.geometry import sample_surface
    from iag.synth.scenes import build_scene
    from iag.synth.subjects import figure, with_body

    obj = make_object("Bag", np.random.default_rng(0))
    scene = build_scene(obj, "lift", np.random.default_rng(0))
    assert len(scene.subject.shoulders) == 1  # one hand and its arm
    points = sample_surface(scene.obj, 300, np.random.default_rng(1)).points
    joined, body = with_body(scene.subject, points, np.random.default_rng(2), ground=scene.ground)
    assert joined.primitives[: len(scene.subject.primitives)] == scene.subject.primitives
    assert len(joined.primitives) == len(scene.subject.primitives) + len(body.primitives)
    # The torso (the body's first primitive) sits where a figure's torso sits for a shoulder at the arm's end:
    # 0.19 m beside it and 0.19 m below it (shoulders at 0.46 m up the spine, the torso's centre at 0.27 m).
    shoulder = scene.subject.shoulders[0]
    torso = np.asarray(body.primitives[0].translation)
    assert abs(np.linalg.norm(torso - shoulder) - np.hypot(0.19, 0.19)) < 1e-9
    assert abs((shoulder - torso)[1] - 0.19) < 1e-9
    assert np.linalg.norm(points - torso, axis=1).min() > 0.2  # clear of the bag
    # The arm on the hand's side is the hand's own: the body builds only the free arm (4 primitives fewer).
    both_arms = figure(body.frame[1], (1.0, 0.0, 0.0))
    assert len(body.primitives) == len(both_arms.primitives) - 4
    # Refused: a figure (no arm of its own to join), and a torso through the object.
    assert with_body(figure((0, 1, 0), (0, 0, 1)), points, np.random.default_rng(3), ground=None) is None
    # An object all around the shoulder, where every side's torso would stand.
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    around = shoulder + np.stack([0.19 * np.cos(angles), np.full(64, -0.19), 0.19 * np.sin(angles)], axis=1)
    assert with_body(scene.subject, around, np.random.default_rng(2), ground=scene.ground) is None


def _torso_shoulder(body, sign: float) -> np.ndarray:
    """Where a figure's shoulder on side ``sign`` is, from its torso (centre 0.27 m up the spine, shoulders at 0.46 m)."""
    torso = body.primitives[0]
    right, spine = torso.rotation[:, 0], torso.rotation[:, 1]
    return np.asarray(torso.translation) + spine * 0.19 + right * sign * 0.19


@pytest.mark.parametrize("name, affordance, hands", [("Mug", "grasp", 1), ("Vase", "wrapgrasp", 1), ("Bag", "open", 2)])
def test_where_the_arm_as_built_fits_no_torso_the_upper_arm_turns_to_a_leaning_one(name, affordance, hands):
    from iag.synth.geometry import sample_surface
    from iag.synth.scenes import build_scene
    from iag.synth.subjects import _torso_as_built, _place_body, with_body

    scene = build_scene(make_object(name, np.random.default_rng(0)), affordance, np.random.default_rng(0))
    subject = scene.subject
    assert len(subject.shoulders) == hands
    points = sample_surface(scene.obj, 300, np.random.default_rng(1)).points
    upright = _torso_as_built(subject, points.mean(axis=0), np.random.default_rng(2))
    assert upright is None or _place_body(subject, points, upright, np.random.default_rng(2), scene.ground) is None
    joined, body = with_body(subject, points, np.random.default_rng(2), ground=scene.ground)
    # Each upper arm (and nothing else of the hands and forearms) now runs from its elbow to a new shoulder,
    # an upper arm's length away, and that is where the torso's shoulder on its side is.
    n = len(subject.primitives)
    kept = [k for k in range(n) if k not in set(subject.upper_arms.tolist())]
    assert [joined.primitives[k] for k in kept] == [subject.primitives[k] for k in kept]
    assert joined.primitives[n:] == body.primitives
    for index, elbow, shoulder, sign in zip(subject.upper_arms, subject.elbows, joined.shoulders, subject.sides):
        limb = joined.primitives[int(index)]
        assert not np.allclose(shoulder, subject.shoulders[list(subject.upper_arms).index(index)])
        assert abs(np.linalg.norm(shoulder - elbow) - 0.29) < 1e-9
        assert np.allclose(limb.translation, elbow)
        assert np.allclose(np.asarray(limb.translation) + limb.rotation[:, 1] * limb.length, shoulder)
        assert np.allclose(_torso_shoulder(body, sign), shoulder)
    torso = np.asarray(body.primitives[0].translation)
    assert np.linalg.norm(points - torso, axis=1).min() > 0.2  # clear of the object
    spine = body.primitives[0].rotation[:, 1]
    assert 0.0 <= np.degrees(np.arccos(spine[1])) <= np.degrees(0.8) + 1e-9  # upright or leaning, never past 46 degrees
    assert (torso - spine * 0.27)[1] - scene.ground >= -0.3  # enough of the person above the table top


def test_a_person_who_hides_the_object_is_left_out_with_the_upper_arm_as_built(monkeypatch):
    from iag.synth import images
    from iag.synth.scenes import build_scene

    shots = []
    shoot = images._shoot
    monkeypatch.setattr(images, "_usable", lambda *a, **k: False)  # every view hides something: the fallback runs
    monkeypatch.setattr(images, "_shoot", lambda scene, items, *a: shots.append(items) or shoot(scene, items, *a))
    image, sub_box, obj_box = render_interaction(make_object("Mug", np.random.default_rng(0)), "grasp",
                                                 np.random.default_rng(0), photo_like=True, bodies=np.random.default_rng(2))
    plain = build_scene(make_object("Mug", np.random.default_rng(0)), "grasp", np.random.default_rng(0)).subject
    first, last = ([it for it in items if it.layer == images.SUBJECT] for items in (shots[0], shots[-1]))
    assert len(first) > len(plain.primitives) == len(last)  # a person was tried, then left out
    upper = last[int(plain.upper_arms[0])].primitive
    assert np.allclose(upper.translation + upper.rotation[:, 1] * upper.length, plain.shoulders[0])  # not the turned one
    assert not np.allclose(first[int(plain.upper_arms[0])].primitive.rotation, upper.rotation)


def test_a_two_handed_wrap_grasp_has_a_right_and_a_left_hand():
    from iag.synth.scenes import build_scene

    for seed in range(8):
        scene = build_scene(make_object("Bowl", np.random.default_rng(seed)), "wrapgrasp", np.random.default_rng(seed))
        if len(scene.subject.sides) == 2:
            assert sorted(scene.subject.sides.tolist()) == [-1.0, 1.0]


@pytest.mark.parametrize("name, affordance", [("Mug", "grasp"), ("Chair", "sit"), ("TrashCan", "open")])
def test_clutter_stands_on_the_ground_beside_the_object_and_clear_of_the_subject(name, affordance):
    from iag.synth.images import CLUTTER_COUNT, clutter
    from iag.synth.scenes import build_scene

    counts = []
    for seed in range(4):
        scene = build_scene(make_object(name, np.random.default_rng(seed)), affordance, np.random.default_rng(seed))
        objects = clutter(scene, name, np.random.default_rng(seed + 10))
        counts.append(len(objects))
        obj = sample_surface(scene.obj, 2000, np.random.default_rng(0)).points
        subject = sample_surface(scene.subject.primitives, 2000, np.random.default_rng(0)).points
        extent = max(0.4, 1.3 * float(np.ptp(obj, axis=0).max())) + 0.05
        for prims in objects:
            assert all(p.part != "subject" for p in prims)
            points = sample_surface(prims, 2000, np.random.default_rng(1)).points
            assert abs(points[:, 1].min() - scene.ground) < 0.01  # standing on the ground, not in it or above it
            assert float(np.ptp(points, axis=0).max()) <= extent
            # Footprints apart: no point of it within 2 cm of the object, seen from above.
            assert np.linalg.norm(obj[:, None, [0, 2]] - points[None, :, [0, 2]], axis=2).min() > 0.02
            assert np.linalg.norm(subject[:, None] - points[None], axis=2).min() > 0.03
    assert max(counts) >= 1 and all(0 <= c <= CLUTTER_COUNT[1] for c in counts)
    # An object held in the air has no ground to stand things on.
    held = build_scene(make_object("Knife", np.random.default_rng(0)), "grasp", np.random.default_rng(0))
    assert held.ground is None and clutter(held, "Knife", np.random.default_rng(0)) == []


def test_a_drawn_light_shades_by_its_direction_and_the_default_is_the_fixed_one():
    from iag.synth.images import LIGHT_ELEVATION, lighting
    from iag.synth.raster import OBJECT, RenderItem, look_at_camera, render_items

    # A flat board seen from above: lit from overhead it is brighter than lit from low on the horizon.
    board = Box(size=(1.0, 0.02, 1.0), rotation=np.eye(3), translation=np.zeros(3), part="body", material="main")
    camera = look_at_camera(np.zeros(3), 0.3, np.radians(70), 2.0, width=64, height=64,
                            frame_points=np.array([[-0.5, 0, -0.5], [0.5, 0, 0.5]]), fill=0.6)
    item = [RenderItem(board, OBJECT, (0.6, 0.6, 0.6))]

    def brightness(**light):
        rgb, layer = render_items(item, camera, np.random.default_rng(0), **light)
        return float(rgb[layer == OBJECT].mean())

    assert brightness() == brightness(light=(0.4, 0.8, 0.45), ambient=0.38, key=0.62)  # the fixed light
    overhead, low = brightness(light=(0, 1, 0)), brightness(light=(1, 0.05, 0))
    assert overhead > low + 0.2
    assert brightness(light=(0, 1, 0), ambient=0.2) < overhead
    for seed in range(20):
        drawn = lighting(np.random.default_rng(seed))
        direction = np.asarray(drawn["light"])
        assert abs(np.linalg.norm(direction) - 1) < 1e-9
        assert LIGHT_ELEVATION[0] - 1e-9 <= np.degrees(np.arcsin(direction[1])) <= LIGHT_ELEVATION[1] + 1e-9
        assert 0 < drawn["ambient"] < 1 and 0 < drawn["key"] < 1


def test_a_render_with_a_body_widens_the_subject_box_to_the_person():
    def render(bodies):
        return render_interaction(make_object("Bag", np.random.default_rng(11)), "lift", np.random.default_rng(11),
                                  photo_like=True, bodies=bodies)

    def area(box):
        return (box[2] - box[0]) * (box[3] - box[1])

    plain, with_body = render(None), render(np.random.default_rng(0))
    w, h = with_body[0].size
    assert 0 <= with_body[1][0] < with_body[1][2] <= w and 0 <= with_body[1][1] < with_body[1][3] <= h
    # The subject box covers the person, not just a hand and forearm: more of the picture than the object's.
    assert area(with_body[1]) / (w * h) > 1.5 * area(plain[1]) / (plain[0].size[0] * plain[0].size[1])
    assert gap(with_body[1], with_body[2]) <= 2.0  # still in contact


def test_whole_body_decides_how_often_the_whole_person_is_framed():
    """The share reuses the body stream's one draw: 0 never frames the whole person, 1 always does, and any share
    gives, render by render, the share-0 or the share-1 picture (0.35, the default, those of earlier versions)."""
    def render(seed, share):
        return render_interaction(make_object("Bag", np.random.default_rng(seed)), "lift", np.random.default_rng(seed),
                                  photo_like=True, bodies=np.random.default_rng(seed + 100), whole_body=share)

    def person_over_object(result):  # the subject box's height over the object box's
        return (result[1][3] - result[1][1]) / (result[2][3] - result[2][1])

    framed = 0
    for seed in range(4):
        near, whole, half, default = (render(seed, share) for share in (0.0, 1.0, 0.5, WHOLE_BODY_SHARE))
        for result in (half, default):
            assert any(np.array_equal(np.asarray(result[0]), np.asarray(r[0])) and result[1:] == r[1:] for r in (near, whole))
        if near[1] != whole[1]:
            # Framed whole, the head is in the picture and the person stands well over the bag.
            framed += whole[1][1] > 0 and person_over_object(whole) > 1.5 * person_over_object(near)
            assert gap(whole[1], whole[2]) <= 2.0
    assert framed == 4


def test_the_background_photos_are_bundled_with_their_licences():
    from iag.synth.images import _BACKGROUND_DIR, _background_photos

    photos = sorted(p.name for p in _BACKGROUND_DIR.glob("*.jpg"))
    licences = (_BACKGROUND_DIR / "LICENSES.md").read_text()
    assert len(photos) >= 8 and len(_background_photos()) == len(photos)
    for name in photos:
        assert f"| {name} |" in licences, name


def test_render_refuses_an_affordance_the_class_lacks():
    obj = make_object("Mug", np.random.default_rng(0))
    with pytest.raises(InputError, match="Mug does not afford 'sit'"):
        render_interaction(obj, "sit", np.random.default_rng(0))


def test_the_image_not_the_class_decides_where_the_subject_is():
    # Same mug, two affordances: the hand is on the handle side for grasp, above the opening for contain.
    rng = np.random.default_rng(3)
    obj = make_object("Mug", rng)
    _, sub_grasp, obj_grasp = render_interaction(obj, "grasp", np.random.default_rng(1))
    _, sub_contain, obj_contain = render_interaction(obj, "contain", np.random.default_rng(1))
    # Contain: the hand reaches in from above, so its box starts above the mug's top.
    assert sub_contain[1] < obj_contain[1]
    assert sub_grasp != sub_contain


# ------------------------------------------------------------------ writers


def test_point_file_text_has_22_compact_tokens_and_reads_back():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(NUM_POINTS, 3)) * 0.4
    labels = np.zeros((NUM_POINTS, len(AFFORDANCES)), dtype=np.float32)
    labels[:, AFFORDANCE_INDEX["grasp"]] = rng.random(NUM_POINTS)
    labels[:5, AFFORDANCE_INDEX["lift"]] = 1.0
    text = format_point_file("ab" * 16, "Bag", points, labels)
    lines = text.splitlines()
    assert len(lines) == NUM_POINTS
    for line in lines[:50]:
        tokens = line.split(" ")
        assert len(tokens) == 22 and tokens[:2] == ["ab" * 16, "Bag"]
        assert tokens[5 + AFFORDANCE_INDEX["contain"]] == "0"
    parsed = np.array([[float(t) for t in line.split()[2:]] for line in lines])
    assert np.allclose(parsed[:, :3], points, rtol=1e-5, atol=1e-6)
    assert np.allclose(parsed[:, 3:], labels, rtol=1e-3, atol=1e-4)
    cloud = read_piad_points((text.encode(), "Point_Train_Bag_1.txt"))
    assert cloud.object_class == "Bag" and cloud.labels.shape == (NUM_POINTS, 17)


def test_labelme_json_is_read_by_the_project_reader():
    text = labelme_json("Seen/Img/Test/Bag/lift/Img_Test_Bag_lift_3.jpg", "Seen/Box/Test/Bag/lift/Img_Test_Bag_lift_3.json",
                        (300, 260), (10.0, 20.0, 110.0, 200.0), (50.0, 120.0, 250.0, 255.0), "cd" * 16)
    doc = json.loads(text)
    assert doc["imagePath"] == "../../../../Img/Test/Bag/lift/Img_Test_Bag_lift_3.jpg"
    assert doc["imageData"] is None and doc["imageWidth"] == 300 and doc["imageHeight"] == 260
    assert [s["label"] for s in doc["shapes"]] == ["subject", "object"]
    assert all(s["shape_type"] == "rectangle" for s in doc["shapes"])
    boxes = read_labelme_boxes((text.encode(), "Img_Test_Bag_lift_3.json"))
    assert boxes.subject == (10.0, 20.0, 110.0, 200.0) and boxes.object == (50.0, 120.0, 250.0, 255.0)
    assert boxes.image_size == (300, 260)


@pytest.mark.parametrize("scale", ["tiny", "small", "full"])
def test_split_lists_follow_piad(scale):
    lists = plan_lists(scale)
    for setting, lines in lists.items():
        for name in LIST_NAMES:
            assert len(set(lines[name])) == len(lines[name]) or name.startswith("Point")
        assert len(lines["Img_Test"]) == len(lines["Box_Test"]) == len(lines["Point_Test"])
        assert len(lines["Img_Train"]) == len(lines["Box_Train"])
        for img, box, cloud in zip(lines["Img_Test"], lines["Box_Test"], lines["Point_Test"]):
            m_img, m_box, m_pt = IMG_RE.match(img), BOX_RE.match(box), POINT_RE.match(cloud)
            assert m_img and m_box and m_pt, (img, box, cloud)
            obj, aff = image_fields(img)
            assert m_img.group(1) == setting and m_img.group(3) == obj == m_img.group(6) and m_img.group(4) == aff
            assert Path(box).stem == Path(img).stem
            assert m_pt.group(3) == m_pt.group(5) == obj
            assert aff in OBJECT_AFFORDANCES[obj]
        train_classes = {image_fields(p)[0] for p in lines["Img_Train"]}
        cloud_classes = {POINT_RE.match(p).group(3) for p in lines["Point_Train"]}
        test_classes = {image_fields(p)[0] for p in lines["Img_Test"]}
        assert test_classes == set(OBJECTS)
        if setting == "Seen":
            assert train_classes == cloud_classes == set(OBJECTS)
        else:
            assert train_classes == cloud_classes == set(OBJECTS) - set(UNSEEN_TEST_OBJECTS)
    if scale == "small":
        images = sum(len(lines["Img_Train"]) + len(lines["Img_Test"]) for lines in lists.values())
        assert 1800 <= images <= 2300
        seen = lists["Seen"]
        per_class = {c: sum(1 for p in seen["Point_Train"] if f"/{c}/" in p) for c in OBJECTS}
        assert set(per_class.values()) == {12}
    if scale == "full":
        assert 6000 <= len(lists["Seen"]["Img_Train"]) + len(lists["Seen"]["Img_Test"]) <= 8000


def test_bad_scale_seed_and_existing_folder_are_refused(tmp_path):
    with pytest.raises(InputError, match="unknown scale 'huge'"):
        generate_dataset(tmp_path / "a", scale="huge")
    with pytest.raises(InputError, match="seed -1"):
        generate_dataset(tmp_path / "a", seed=-1)
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    with pytest.raises(OutputError, match="not empty"):
        generate_dataset(full, progress=False)
    assert (full / "keep.txt").read_text() == "mine"
    assert not (tmp_path / "a").exists()


def _stub_make(fail_after: int | None = None):
    """A stand-in for the item maker: writes placeholder files, optionally failing like a full disk."""
    calls = []

    def make(task):
        root, _, item, *_shares = task  # the shares of photo-like images and of each extra
        calls.append(item)
        if fail_after is not None and len(calls) > fail_after:
            raise OSError(errno.ENOSPC, "No space left on device")
        for paths in item.dests:
            for rel in paths:
                (Path(root) / rel).parent.mkdir(parents=True, exist_ok=True)
                (Path(root) / rel).write_text("x")
        return 0, 0

    return make


def test_a_failure_mid_write_leaves_no_dataset_behind(tmp_path, monkeypatch):
    monkeypatch.setattr(synth_dataset, "_make", _stub_make(fail_after=5))
    out = tmp_path / "data"
    with pytest.raises(OutputError, match="No space left"):
        generate_dataset(out, progress=False, workers=1)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    # With --overwrite the old dataset survives a failed replacement.
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(OutputError):
        generate_dataset(out, progress=False, workers=1, overwrite=True)
    assert (out / "old.txt").read_text() == "old"
    monkeypatch.setattr(synth_dataset, "_make", _stub_make())
    generate_dataset(out, progress=False, workers=1, overwrite=True)
    assert not (out / "old.txt").exists()
    config = json.loads((out / "synth_config.json").read_text())
    assert config["scale"] == "tiny" and config["seed"] == 0
    assert config["counts"]["Seen"]["test_pairs"] == len((out / "Seen" / "Img_Test.txt").read_text().splitlines())


def test_cli_prints_errors_without_traceback_and_exits_2(tmp_path, capsys):
    assert synth_main(["--out", str(tmp_path / "x"), "--scale", "huge"]) == 2
    err = capsys.readouterr().err
    assert "error: unknown scale 'huge'" in err and "Traceback" not in err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "f").write_text("1")
    assert synth_main(["--out", str(busy), "-q"]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--overwrite" in err and "Traceback" not in err
    assert synth_main(["--out", str(tmp_path / "y"), "--bodies", "0.5", "-q"]) == 2
    err = capsys.readouterr().err
    assert "bodies 0.5: applies to photo-like images only" in err and "Traceback" not in err
    assert not (tmp_path / "y").exists()


# ------------------------------------------------------------ generated tiny


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return generate_dataset(tmp_path_factory.mktemp("synth") / "tiny", scale="tiny", seed=0, progress=False)


def _lists(root: Path, setting: str) -> dict[str, list[str]]:
    return {name: (root / setting / f"{name}.txt").read_text().splitlines() for name in LIST_NAMES}


def test_tiny_tree_matches_its_lists_and_config(tiny):
    config = json.loads((tiny / "synth_config.json").read_text())
    assert config["scale"] == "tiny" and config["seed"] == 0 and config["num_points"] == NUM_POINTS
    assert config["generator_version"]
    listed = set()
    for setting in ("Seen", "Unseen"):
        lines = _lists(tiny, setting)
        assert lines == plan_lists("tiny")[setting]
        assert config["counts"][setting]["test_pairs"] == len(lines["Img_Test"])
        for name in LIST_NAMES:
            for rel in lines[name]:
                assert (tiny / rel).is_file(), rel
                listed.add(rel)
    on_disk = {p.relative_to(tiny).as_posix() for p in tiny.rglob("*") if p.is_file() and p.parent != tiny
               and p.parent.name not in ("Seen", "Unseen")}
    assert on_disk == listed
    seen_test = {image_fields(p)[0] for p in _lists(tiny, "Seen")["Img_Test"]}
    assert seen_test == set(OBJECTS)


def test_tiny_point_files_are_piad_clouds_with_the_class_labels(tiny):
    for path in sorted(tiny.glob("*/Point/*/*/*.txt")):
        lines = path.read_text().splitlines()
        assert len(lines) == NUM_POINTS
        rows = [line.split(" ") for line in lines]
        assert {len(r) for r in rows} == {22}
        assert len({r[0] for r in rows}) == 1 and re.fullmatch(r"[0-9a-f]{32}", rows[0][0])
        name = path.parent.name
        assert {r[1] for r in rows} == {name}
        values = np.array([[float(t) for t in r[2:]] for r in rows])
        xyz, labels = values[:, :3], values[:, 3:]
        radius = np.linalg.norm(xyz - xyz.mean(axis=0), axis=1)
        assert abs(radius.max() - 1.0) < 1e-3 and np.abs(xyz.mean(axis=0)).max() < 1e-3
        assert labels.min() >= 0 and labels.max() <= 1
        afforded = {AFFORDANCE_INDEX[a] for a in OBJECT_AFFORDANCES[name]}
        assert {k for k in range(17) if labels[:, k].any()} == afforded
        assert all(labels[:, k].max() == 1.0 for k in afforded)


def test_tiny_images_decode_and_boxes_fit_and_touch(tiny):
    boxes = sorted(tiny.glob("*/Box/*/*/*/*.json"))
    assert len(boxes) == 92
    for box_path in boxes:
        doc = json.loads(box_path.read_text())
        image_path = (box_path.parent / doc["imagePath"]).resolve()
        assert image_path.name == box_path.stem + ".jpg" and image_path.is_file()
        with Image.open(image_path) as im:
            im.load()
            assert im.format == "JPEG" and im.mode == "RGB"
            w, h = im.size
        assert SIDES[0] <= w <= SIDES[1] and SIDES[0] <= h <= SIDES[1]
        assert (doc["imageWidth"], doc["imageHeight"]) == (w, h)
        pair = read_labelme_boxes(box_path)
        for box in (pair.subject, pair.object):
            assert 0 <= box[0] < box[2] <= w and 0 <= box[1] < box[3] <= h
        assert gap(pair.subject, pair.object) <= 2.0, box_path


def test_tiny_test_pairs_match_by_class_but_never_by_instance(tiny):
    for setting in ("Seen", "Unseen"):
        lines = _lists(tiny, setting)
        for img, box, cloud in zip(lines["Img_Test"], lines["Box_Test"], lines["Point_Test"]):
            obj, _ = image_fields(img)
            parsed = read_piad_points(tiny / cloud)
            assert parsed.object_class == obj
            shown = json.loads((tiny / box).read_text())["synth"]["shape_id"]
            assert shown != parsed.shape_id


def test_tiny_loads_with_the_project_dataset_reader(tiny):
    data = pytest.importorskip("iag.data.piad_dataset")
    for setting in ("Seen", "Unseen"):
        test = data.PiadDataset(tiny, setting=setting, split="test")
        assert len(test) == len(_lists(tiny, setting)["Img_Test"])
        item = test[0]
        assert tuple(item["img"].shape) == (3, 224, 224) and item["points"].shape[-1] == NUM_POINTS


@pytest.mark.slow
def test_the_same_seed_gives_identical_files_in_one_process_or_two(tiny, tmp_path):
    again = generate_dataset(tmp_path / "again", scale="tiny", seed=0, progress=False, workers=1)

    def digest(root: Path) -> dict[str, str]:
        return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}

    assert digest(again) == digest(tiny)


@pytest.mark.slow
def test_a_photo_like_share_changes_only_that_share_of_images(tiny, tmp_path):
    photo = generate_dataset(tmp_path / "photo", scale="tiny", seed=0, progress=False, photo_like=0.5)

    def files(root: Path, pattern: str) -> dict[str, bytes]:
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob(pattern)}

    assert files(photo, "*.txt") == files(tiny, "*.txt")  # clouds and lists
    plain_images, photo_images = files(tiny, "*.jpg"), files(photo, "*.jpg")
    assert plain_images.keys() == photo_images.keys()
    changed = sum(photo_images[k] != v for k, v in plain_images.items())
    assert 0.3 < changed / len(plain_images) < 0.7  # about half, drawn per image; the rest byte-identical
    assert json.loads((photo / "synth_config.json").read_text())["photo_like"] == 0.5
    with pytest.raises(InputError, match="photo_like"):
        generate_dataset(tmp_path / "bad", scale="tiny", photo_like=1.5, progress=False)
    # Textures on every photo-like image: those images change, nothing else does, and no box moves.
    textured = generate_dataset(tmp_path / "textured", scale="tiny", seed=0, progress=False, photo_like=0.5, textured=1.0)
    textured_images = files(textured, "*.jpg")
    photo_like = {k for k, v in plain_images.items() if photo_images[k] != v}
    assert {k for k, v in photo_images.items() if textured_images[k] != v} == photo_like
    assert files(textured, "*.json") == {k: v for k, v in files(photo, "*.json").items() if k != "synth_config.json"} | {
        "synth_config.json": (textured / "synth_config.json").read_bytes()}
    assert json.loads((textured / "synth_config.json").read_text())["textured"] == 1.0
    with pytest.raises(InputError, match="textured"):
        generate_dataset(tmp_path / "bad", scale="tiny", textured=-0.1, progress=False)
    # Bodies, clutter and a drawn light likewise change only photo-like images, never the clouds or lists: bodies
    # those whose subject is hands, clutter those with a ground to stand on, a light every one.
    for option, bad_share, every_one in (("bodies", 2, False), ("clutter", 1.5, False), ("lighting", -0.5, True)):
        extra = generate_dataset(tmp_path / option, scale="tiny", seed=0, progress=False, photo_like=0.5, **{option: 1.0})
        extra_images = files(extra, "*.jpg")
        assert files(extra, "*.txt") == files(tiny, "*.txt")
        changed = {k for k, v in photo_images.items() if extra_images[k] != v}
        if every_one:
            assert changed == photo_like
        else:
            assert set() < changed <= photo_like
        assert json.loads((extra / "synth_config.json").read_text())[option] == 1.0
        with pytest.raises(InputError, match=option):
            generate_dataset(tmp_path / "bad", scale="tiny", progress=False, **{option: bad_share})
    for bad, message in ((dict(photo_like=0.5, bodies=0.5, whole_body=1.2), "whole_body 1.2: expected a share"),
                         (dict(photo_like=0.5, whole_body=0.6), "whole_body 0.6: frames the people that bodies adds")):
        with pytest.raises(InputError, match=message):
            generate_dataset(tmp_path / "bad", scale="tiny", progress=False, **bad)
    for option in ("textured", "bodies", "clutter", "lighting"):  # without photo-like images they would do nothing: said, not ignored
        with pytest.raises(InputError, match=f"{option} 0.5: applies to photo-like images only"):
            generate_dataset(tmp_path / "bad", scale="tiny", progress=False, **{option: 0.5})
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_comparison_script_trains_in_stages_and_tabulates(tiny, tmp_path):
    """benchmarks/synth_comparison.py end to end on tiny: two stages per method, the second from the
    first's best.pt, every stage evaluated, the tables and the plot written, finished runs reused."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "synth_comparison.py"
    out = tmp_path / "compare"
    cmd = [sys.executable, str(script), "--data", str(tiny), "--out", str(out), "--settings", "Seen",
           "--variants", "iag", "baseline", "--stages", "1:1e-3", "1:5e-4", "--seed", "3"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "comparison.json").read_text())
    assert summary["stages"] == [[1, 0.001], [1, 0.0005]] and summary["seed"] == 3
    assert [(r["variant"], r["stage"], r["epochs"]) for r in summary["all_stages"]] == [
        ("iag", 1, 1), ("baseline", 1, 1), ("iag", 2, 2), ("baseline", 2, 2)]
    assert [(r["variant"], r["epochs"]) for r in summary["rows"]] == [("iag", 2), ("baseline", 2)]
    for variant, flags in (("iag", (True, True)), ("baseline", (False, False))):
        second = json.loads((out / f"Seen_{variant}_stage2" / "train_config.json").read_text())
        assert second["init"] == str(out / f"Seen_{variant}" / "best.pt") and second["lr"] == 5e-4
        assert (second["use_jra"], second["use_arm"]) == flags and second["seed"] == 3
        # Each row is the stage's own test evaluation.
        for stage, folder in ((1, f"Seen_{variant}"), (2, f"Seen_{variant}_stage2")):
            overall = json.loads((out / folder / "test_results.json").read_text())["overall"]
            row = next(r for r in summary["all_stages"] if r["variant"] == variant and r["stage"] == stage)
            assert row["AUC"] == overall["AUC"] and row["aIOU"] == overall["aIOU"]
    text = (out / "comparison.md").read_text()
    assert "After 1 epoch:" in text and "After 2 epochs:" in text and "| Seen | Baseline |" in text
    assert Image.open(out / "comparison.png").size[0] > 400
    # A second call reuses every finished run: no training, the same table.
    stamp = (out / "Seen_iag_stage2" / "best.pt").stat().st_mtime_ns
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and (out / "Seen_iag_stage2" / "best.pt").stat().st_mtime_ns == stamp
    assert (out / "comparison.md").read_text() == text
