"""Write a SynthPIAD dataset: PIAD's folder layout, file formats and split lists.

Layout (paths in the lists are relative to the dataset folder)::

    DIR/synth_config.json
    DIR/Seen/Img_Train.txt  Box_Train.txt  Point_Train.txt  Img_Test.txt  Box_Test.txt  Point_Test.txt
    DIR/Seen/Img/Train/Bag/lift/Img_Train_Bag_lift_3.jpg
    DIR/Seen/Box/Train/Bag/lift/Img_Train_Bag_lift_3.json     (LabelMe: subject and object rectangles)
    DIR/Seen/Point/Train/Bag/Point_Train_Bag_5.txt            (2048 lines: SHAPE_ID CLASS x y z a_1..a_17)
    DIR/Unseen/...

Splits. Every class has training images, test images, training clouds and
test clouds, each an independent random instance. *Seen*: all of them.
*Unseen*: the training part without the classes of
:data:`iag.constants.UNSEEN_TEST_OBJECTS`; its test part holds Seen's test
pairs plus, for those classes, their training images paired with their
training clouds (which Unseen's training never sees). Line k of a test
list's Img, Box and Point files is one pair (image and cloud of one class,
never one instance); training images are paired with random clouds of their
class by the reader, so Point_Train.txt has its own length.

Everything follows from ``seed``: each image and cloud draws from its own
random stream, keyed by what it is, so files do not depend on the order
(or the number of processes) they are made in.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import multiprocessing
import os
import time
import types
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from iag.atomic import atomic_directory
from iag.constants import AFFORDANCES, NUM_POINTS, OBJECT_AFFORDANCES, OBJECTS, SETTINGS, UNSEEN_TEST_OBJECTS
from iag.errors import InputError
from iag.synth.images import WHOLE_BODY_SHARE, render_interaction
from iag.synth.labels import LABEL_WIDTH, affordance_labels
from iag.synth.objects import make_object

__all__ = ["ScaleConfig", "SCALES", "GENERATOR_VERSION", "generate_dataset", "plan_lists", "format_point_file", "labelme_json"]

log = logging.getLogger(__name__)

GENERATOR_VERSION = "1.1"  # 1.1: bodies in more poses, two-handed grasps with a right hand, clutter, lighting
_PHOTO_STREAM = 0x9E0
# The extras of photo-like images: option -> (the key of its own random stream, render_interaction's keyword).
_EXTRAS = {
    "textured": (0x7E7, "textures"),
    "bodies": (0xB0D, "bodies"),
    "clutter": (0xC1A, "clutters"),
    "lighting": (0x119, "lights"),
}

JPEG_QUALITY = 90
_KIND_TRAIN_IMAGE, _KIND_TEST_IMAGE, _KIND_TRAIN_CLOUD, _KIND_TEST_CLOUD = 0, 1, 2, 3


@dataclasses.dataclass(frozen=True)
class _Looks:
    """How a dataset's images look: the photo-like share, each extra's share of those, the whole-body framing."""

    photo_like: float
    extras: dict[str, float]
    whole_body: float


@dataclasses.dataclass(frozen=True)
class ScaleConfig:
    """How many files a scale makes, per class (the same numbers in Seen and Unseen).

    A class gets ``max(min_per_class, per_affordance * len(its affordances))``
    training images and test pairs, its affordances taken in turn.
    """

    name: str
    train_images_per_affordance: int
    test_pairs_per_affordance: int
    min_per_class: int
    train_clouds_per_class: int
    test_clouds_per_class: int

    def train_images(self, class_name: str) -> int:
        return max(self.min_per_class, self.train_images_per_affordance * len(OBJECT_AFFORDANCES[class_name]))

    def test_pairs(self, class_name: str) -> int:
        return max(self.min_per_class, self.test_pairs_per_affordance * len(OBJECT_AFFORDANCES[class_name]))


SCALES = types.MappingProxyType({
    # One training image, one test pair and one cloud of each kind per class: for tests.
    "tiny": ScaleConfig("tiny", 0, 0, 1, 1, 1),
    # About 2,000 images over both settings (1,060 distinct renders).
    "small": ScaleConfig("small", 16, 4, 1, 12, 4),
    # About PIAD's size: ~7,000 images per setting.
    "full": ScaleConfig("full", 105, 27, 1, 160, 50),
})


@dataclasses.dataclass(frozen=True)
class _Item:
    """One image (with its box file) or one cloud, and every place it is written to.

    ``dests`` holds, per destination, the file path(s) relative to the
    dataset folder: ``(image, box)`` for an image, ``(cloud,)`` for a cloud.
    """

    kind: int
    class_name: str
    affordance: str | None
    key: tuple[int, ...]
    dests: tuple[tuple[str, ...], ...]


def _image_paths(setting: str, split: str, class_name: str, affordance: str, n: int) -> tuple[str, str]:
    stem = f"Img_{split}_{class_name}_{affordance}_{n}"
    return (f"{setting}/Img/{split}/{class_name}/{affordance}/{stem}.jpg", f"{setting}/Box/{split}/{class_name}/{affordance}/{stem}.json")


def _cloud_path(setting: str, split: str, class_name: str, n: int) -> str:
    return f"{setting}/Point/{split}/{class_name}/Point_{split}_{class_name}_{n}.txt"


def plan_lists(scale: str) -> dict[str, dict[str, list[str]]]:
    """The split lists a scale produces, without generating anything.

    Returns ``{setting: {"Img_Train": [...], "Box_Train": [...], "Point_Train": [...],
    "Img_Test": [...], "Box_Test": [...], "Point_Test": [...]}}``, paths
    relative to the dataset folder, exactly as :func:`generate_dataset`
    writes them.

    Raises:
        InputError: unknown scale.
    """
    return _plan(_scale_config(scale))[1]


def _scale_config(scale: str) -> ScaleConfig:
    if scale not in SCALES:
        raise InputError(f"unknown scale {scale!r}, expected one of {', '.join(SCALES)}")
    return SCALES[scale]


def _plan(scale: ScaleConfig) -> tuple[list[_Item], dict[str, dict[str, list[str]]]]:
    """Every file to make, and the lines of each setting's six split lists."""
    # What exists, per class: (kind, class index, j) keys and image affordances.
    train_imgs, test_imgs, train_clouds, test_clouds = {}, {}, {}, {}
    for ci, cls in enumerate(OBJECTS):
        affs = OBJECT_AFFORDANCES[cls]
        train_imgs[cls] = [(affs[(ci + j + 1) % len(affs)], (_KIND_TRAIN_IMAGE, ci, j)) for j in range(scale.train_images(cls))]
        test_imgs[cls] = [(affs[(ci + j) % len(affs)], (_KIND_TEST_IMAGE, ci, j)) for j in range(scale.test_pairs(cls))]
        train_clouds[cls] = [(_KIND_TRAIN_CLOUD, ci, j) for j in range(scale.train_clouds_per_class)]
        test_clouds[cls] = [(_KIND_TEST_CLOUD, ci, j) for j in range(scale.test_clouds_per_class)]

    dests: dict[tuple[int, ...], list[tuple[str, ...]]] = {}
    meta: dict[tuple[int, ...], tuple[int, str, str | None]] = {}
    lists: dict[str, dict[str, list[str]]] = {}
    for setting in SETTINGS:
        seen = setting == "Seen"
        lines = {name: [] for name in ("Img_Train", "Box_Train", "Point_Train", "Img_Test", "Box_Test", "Point_Test")}
        counter = {"img_train": 0, "img_test": 0, "cloud_train": 0, "cloud_test": 0}
        cloud_names: dict[tuple[int, ...], str] = {}

        def add_image(split: str, cls: str, aff: str, key: tuple[int, ...]) -> None:
            counter[f"img_{split.lower()}"] += 1
            img, box = _image_paths(setting, split, cls, aff, counter[f"img_{split.lower()}"])
            dests.setdefault(key, []).append((img, box))
            meta[key] = (key[0], cls, aff)
            lines[f"Img_{split}"].append(img)
            lines[f"Box_{split}"].append(box)

        def add_cloud(split: str, cls: str, key: tuple[int, ...]) -> str:
            if key not in cloud_names:
                counter[f"cloud_{split.lower()}"] += 1
                path = _cloud_path(setting, split, cls, counter[f"cloud_{split.lower()}"])
                cloud_names[key] = path
                dests.setdefault(key, []).append((path,))
                meta[key] = (key[0], cls, None)
            return cloud_names[key]

        for cls in OBJECTS:
            if seen or cls not in UNSEEN_TEST_OBJECTS:
                for aff, key in train_imgs[cls]:
                    add_image("Train", cls, aff, key)
                for key in train_clouds[cls]:
                    lines["Point_Train"].append(add_cloud("Train", cls, key))
        for cls in OBJECTS:
            pool = list(test_clouds[cls])
            pairs = list(test_imgs[cls])
            if not seen and cls in UNSEEN_TEST_OBJECTS:
                # Unseen only tests these classes: their training part joins the test part.
                pool += train_clouds[cls]
                pairs += train_imgs[cls]
            for k, (aff, key) in enumerate(pairs):
                add_image("Test", cls, aff, key)
                # Seen's pairs keep their clouds; the extra ones take the extra clouds first.
                slot = k % len(test_clouds[cls]) if k < len(test_imgs[cls]) else (len(test_clouds[cls]) + k - len(test_imgs[cls])) % len(pool)
                lines["Point_Test"].append(add_cloud("Test", cls, pool[slot]))
        lists[setting] = lines

    items = [_Item(meta[key][0], meta[key][1], meta[key][2], key, tuple(d)) for key, d in dests.items()]
    return items, lists


# ------------------------------------------------------------------ writers


def _fmt(value: float, digits: int) -> str:
    text = f"{value:.{digits}g}"
    return "0" if text in ("0", "-0") else text


def format_point_file(shape_id: str, class_name: str, points: np.ndarray, labels: np.ndarray) -> str:
    """PIAD point-file text: one ``SHAPE_ID CLASS x y z a_1..a_17`` line per point.

    ``points [N, 3]`` with 6 significant digits, ``labels [N, 17]`` with 4;
    zeros are written as ``0`` to keep files small.
    """
    rows = []
    head = f"{shape_id} {class_name} "
    for p, row in zip(points.tolist(), labels.tolist()):
        xyz = " ".join(_fmt(v, 6) for v in p)
        lab = " ".join("0" if v == 0.0 else _fmt(v, 4) for v in row)
        rows.append(f"{head}{xyz} {lab}")
    return "\n".join(rows) + "\n"


def labelme_json(image_rel: str, box_rel: str, size: tuple[int, int], subject: Sequence[float], obj: Sequence[float],
                 shape_id: str | None = None) -> str:
    """A LabelMe annotation with ``subject`` and ``object`` rectangles (``x1, y1, x2, y2`` pixels).

    ``imagePath`` is the image relative to the box file, as LabelMe writes
    it. ``shape_id``, when given, records which generated instance the
    image shows (under ``"synth"``, a key LabelMe readers ignore).
    """

    def shape(label: str, b: Sequence[float]) -> dict:
        return {"label": label, "line_color": None, "fill_color": None,
                "points": [[float(b[0]), float(b[1])], [float(b[2]), float(b[3])]], "shape_type": "rectangle", "flags": {}}

    width, height = size
    doc = {
        "version": "3.16.7",
        "flags": {},
        "shapes": [shape("subject", subject), shape("object", obj)],
        "lineColor": [0, 255, 0, 128],
        "fillColor": [255, 0, 0, 128],
        "imagePath": os.path.relpath(image_rel, os.path.dirname(box_rel)).replace(os.sep, "/"),
        "imageData": None,
        "imageHeight": int(height),
        "imageWidth": int(width),
    }
    if shape_id is not None:
        doc["synth"] = {"shape_id": shape_id, "generator_version": GENERATOR_VERSION}
    return json.dumps(doc, indent=2) + "\n"


def _normalise(points: np.ndarray) -> np.ndarray:
    """PIAD normalisation: centred on the mean, largest distance 1."""
    centred = points - points.mean(axis=0)
    return centred / np.linalg.norm(centred, axis=1).max()


def _make(task: tuple[str, int, _Item, _Looks]) -> tuple[int, int]:
    """Generate one item and write it to all its destinations under ``root``."""
    root, seed, item, looks = task
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=item.key))
    obj = make_object(item.class_name, rng)
    base = Path(root)
    if item.kind in (_KIND_TRAIN_IMAGE, _KIND_TEST_IMAGE):
        # Its own stream decides the look, so that plain renders are those of a plain dataset.
        photo_like = looks.photo_like > 0 and np.random.default_rng([seed, *item.key, _PHOTO_STREAM]).random() < looks.photo_like
        streams = {keyword: _stream_if(photo_like, looks.extras[name], [seed, *item.key, key])
                   for name, (key, keyword) in _EXTRAS.items()}
        image, subject, box = render_interaction(obj, item.affordance, rng, photo_like=photo_like, whole_body=looks.whole_body,
                                                 **streams)
        buffer = io.BytesIO()
        image.save(buffer, format="JPEG", quality=JPEG_QUALITY)
        data = buffer.getvalue()
        for img_rel, box_rel in item.dests:
            (base / img_rel).parent.mkdir(parents=True, exist_ok=True)
            (base / img_rel).write_bytes(data)
            (base / box_rel).parent.mkdir(parents=True, exist_ok=True)
            (base / box_rel).write_text(labelme_json(img_rel, box_rel, image.size, subject, box, obj.shape_id))
        return len(item.dests), 0
    text = format_point_file(obj.shape_id, item.class_name, _normalise(obj.points), affordance_labels(obj))
    for (rel,) in item.dests:
        (base / rel).parent.mkdir(parents=True, exist_ok=True)
        (base / rel).write_text(text)
    return 0, len(item.dests)


def _stream_if(photo_like: bool, share: float, key: list[int]) -> np.random.Generator | None:
    """A photo-like image's own random stream for one extra of :data:`_EXTRAS`, with probability ``share``."""
    if not photo_like or share <= 0:
        return None
    stream = np.random.default_rng(key)
    return stream if stream.random() < share else None


def _pool_context():
    # The work is numpy and PIL only; forking spares every worker re-importing the package (and torch).
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def generate_dataset(out: str | Path, scale: str = "tiny", seed: int = 0, overwrite: bool = False, progress: bool = True,
                     *, workers: int | None = None, photo_like: float = 0.0, textured: float = 0.0,
                     bodies: float = 0.0, clutter: float = 0.0, lighting: float = 0.0,
                     whole_body: float | None = None) -> Path:
    """Generate SynthPIAD into the folder ``out`` and return its path.

    Args:
        out: the dataset folder; it must not exist or be empty, unless
            ``overwrite`` (the old one is replaced only once the new one is
            complete).
        scale: ``"tiny"``, ``"small"`` or ``"full"`` (:data:`SCALES`).
        seed: any non-negative integer; the same seed gives identical files.
        progress: show a progress bar.
        workers: processes to use (default: up to 2, the cores there are).
        photo_like: the share (0 to 1) of images rendered closer to photographs
            (skin tones, clothes, photographic backgrounds; see
            :func:`~iag.synth.images.render_interaction`), drawn per image. The
            other images, the clouds and the lists are those of a dataset with 0,
            the files of earlier versions for the same seed.
        textured: the share (0 to 1) of the photo-like images whose object's
            painted parts wear the grain of a bundled photograph, drawn per
            image from its own stream: with 0, the files of a dataset made
            without it.
        bodies: likewise, the share of the photo-like images whose subject,
            when it is hands and arms only, gets the rest of a person behind it,
            upright or leaning (the subject box grows to cover it).
        clutter: likewise, the share of the photo-like images with one to
            three other objects standing beside the object
            (:func:`~iag.synth.images.clutter`).
        lighting: likewise, the share of the photo-like images lit from a
            random side, harder or softer (:func:`~iag.synth.images.lighting`).
        whole_body: the share (0 to 1) of the images given a person by
            ``bodies`` that frame the whole person, not only the part of them
            around the hands. ``None`` is
            :data:`~iag.synth.images.WHOLE_BODY_SHARE`, the files of a dataset
            made without it; it needs ``bodies`` above 0.

    The dataset is built in a temporary folder beside ``out`` and renamed at
    the end: a crash or a full disk leaves no partial dataset behind.

    Raises:
        InputError: unknown scale, or a seed that is not a non-negative integer.
        OutputError: ``out`` exists and is not an empty folder (without
            ``overwrite``), or cannot be written.
    """
    config = _scale_config(scale)
    extras = (("textured", textured), ("bodies", bodies), ("clutter", clutter), ("lighting", lighting))
    framing = () if whole_body is None else (("whole_body", whole_body),)
    for name, share in (("photo_like", photo_like), *extras, *framing):
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0.0 <= share <= 1.0:
            raise InputError(f"{name} {share!r}: expected a share between 0 and 1")
    for name, share in extras:
        if share > 0 and photo_like == 0:
            raise InputError(f"{name} {share!r}: applies to photo-like images only; give photo_like a share above 0 too")
    if whole_body is not None and bodies == 0:
        raise InputError(f"whole_body {whole_body!r}: frames the people that bodies adds; give bodies a share above 0 too")
    whole_body = WHOLE_BODY_SHARE if whole_body is None else float(whole_body)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed {seed!r}: expected a non-negative integer")
    out = Path(out)
    items, lists = _plan(config)
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    workers = max(1, min(int(workers), len(items)))
    started = time.monotonic()
    with atomic_directory(out, overwrite=overwrite) as tmp:
        looks = _Looks(float(photo_like), {name: float(share) for name, share in extras}, whole_body)
        tasks = [(str(tmp), int(seed), item, looks) for item in items]
        bar = tqdm(total=len(tasks), desc=f"SynthPIAD {scale}", unit="item", disable=not progress)
        try:
            if workers == 1 or len(tasks) < 16:
                for task in tasks:
                    _make(task)
                    bar.update()
            else:
                with _pool_context().Pool(workers) as pool:
                    for _ in pool.imap_unordered(_make, tasks, chunksize=2):
                        bar.update()
        finally:
            bar.close()
        counts = {}
        for setting, lines in lists.items():
            for name, entries in lines.items():
                (tmp / setting / f"{name}.txt").write_text("".join(f"{e}\n" for e in entries))
            counts[setting] = {
                "train_images": len(lines["Img_Train"]), "train_clouds": len(lines["Point_Train"]),
                "test_pairs": len(lines["Img_Test"]), "test_clouds": len(set(lines["Point_Test"])),
            }
        summary = {
            "generator": "iag.synth",
            "generator_version": GENERATOR_VERSION,
            "scale": scale,
            "seed": int(seed),
            "photo_like": looks.photo_like,
            **looks.extras,
            "whole_body": looks.whole_body,
            "scale_config": dataclasses.asdict(config),
            "num_points": NUM_POINTS,
            "affordances": list(AFFORDANCES),
            "label_width": LABEL_WIDTH,
            "counts": counts,
            "distinct_renders": sum(1 for i in items if i.kind in (_KIND_TRAIN_IMAGE, _KIND_TEST_IMAGE)),
            "distinct_clouds": sum(1 for i in items if i.kind in (_KIND_TRAIN_CLOUD, _KIND_TEST_CLOUD)),
        }
        (tmp / "synth_config.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("wrote %s (%s, seed %d) in %.1f s", out, scale, seed, time.monotonic() - started)
    return out
