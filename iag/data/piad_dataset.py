"""PIAD as a PyTorch dataset: split lists or bare file trees, train / val / test.

On disk (the authors' layout, and SynthPIAD's)::

    ROOT/Seen/Img_Train.txt  Box_Train.txt  Point_Train.txt  (and the _Test ones)
    ROOT/Seen/Img/Train/Bag/lift/Img_Train_Bag_lift_12.jpg
    ROOT/Seen/Box/Train/Bag/lift/Img_Train_Bag_lift_12.json   (LabelMe rectangles)
    ROOT/Seen/Point/Train/Bag/Point_Train_Bag_7.txt           (SHAPE_ID CLASS x y z a_1..a_17)
    ROOT/Unseen/...

``root`` may be the folder holding ``Seen/`` and ``Unseen/`` or a setting
folder itself. A list line is a path: absolute, or relative to the root, its
parent, the folder above the setting folder, that folder's parent or the
list's own folder (the authors' lines read ``Data/Seen/...``); a line whose
path contains the setting folder's name is also tried from there on, so a
renamed ``Data`` folder still resolves. A root without lists is scanned for
PIAD file names (``Img_{Split}_{Object}_{affordance}_{n}.jpg``, the JSON of
the same stem, ``Point_{Split}_{Object}_{n}.txt``) and the lists are built
from them.

Splits:

- ``"test"``: line k of the Img, Box and Point test lists is one pair. An
  image and a cloud of different classes, or a box file whose name is not
  the image's, is an error: pairs are never silently wrong.
- ``"train"``: the training images except a held-out validation part; each
  image is paired with ``pairs_per_image`` random clouds of its class, drawn
  again every epoch (:meth:`PiadDataset.set_epoch`), with the authors'
  augmentation (a random crop keeping both boxes whole, resized to 224).
- ``"val"``: the held-out ``val_fraction`` of the training images (chosen
  from the list lines with ``seed``), each with one fixed cloud and no
  augmentation, so model selection never looks at the test set.

Every file is read and checked when the dataset is built (point files stay
in memory, parsed, for this instance only): a bad sample raises a
:class:`~iag.errors.DatasetError` naming the file and line, or with
``skip_bad=True`` is logged as a warning, left out and counted
(:attr:`PiadDataset.skipped`). Lists of different lengths are always an error.
"""

from __future__ import annotations

import logging
import re
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from iag.data.augment import photometric_jitter
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, BODY_FEATURES, NUM_POINTS, OBJECTS, SETTINGS
from iag.data.corrupt import corrupt, corruption_rng, labels_after, parse_corruption
from iag.data.augment import mirror_with_boxes, random_crop_keeping_boxes, zoom_out_with_boxes
from iag.errors import DatasetError, FileFormatError, InputError
from iag.data.io import (
    BoxPair,
    boxes_to_network,
    check_boxes,
    image_to_tensor,
    load_image,
    normalize_cloud,
    read_labelme_boxes,
    read_piad_points,
    resample_cloud,
)
from iag.data.keypoints import BodyReading, KeypointFile, body_feature
from iag.data.piad_files import cloud_name_class, find_setting_dir, parse_image_name

__all__ = ["PiadDataset"]

log = logging.getLogger(__name__)


SPLITS = ("train", "val", "test")
LIST_KINDS = ("Img", "Box", "Point")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
# Seed streams derived from ``seed`` (kept apart so they never coincide).
_STREAM_VAL_SPLIT, _STREAM_VAL_PAIRING, _STREAM_TRAIN = 1, 2, 3


def _is_file(path: Path) -> bool:
    """``path.is_file()``, but False where the system refuses the name (e.g. longer than it allows)."""
    try:
        return path.is_file()
    except OSError:
        return False


@dataclass(frozen=True)
class _Entry:
    """One line of a split list, resolved to a file."""

    path: Path
    list_file: Path | None  # None when the list was built from file names
    line: int | None

    def where(self) -> str:
        if self.list_file is None:
            return "found by its name"
        return f"listed in {self.list_file}, line {self.line}"


@dataclass(frozen=True)
class _Cloud:
    """A parsed point file: PIAD-normalised points and its non-zero label columns."""

    points: np.ndarray  # [2048, 3] float32, PIAD-normalised
    columns: tuple[int, ...]  # affordance indices with a non-zero label somewhere
    values: np.ndarray  # [2048, len(columns)] float32
    object_class: str

    def label(self, affordance: int) -> np.ndarray:
        """``[2048]`` soft labels of one affordance (zeros when the cloud has none)."""
        if affordance in self.columns:
            return self.values[:, self.columns.index(affordance)]
        return np.zeros(self.points.shape[0], dtype=np.float32)


@dataclass(frozen=True)
class _Image:
    """A checked image with its boxes in the image's own pixels."""

    entry: _Entry
    box_path: Path
    object_class: str
    affordance: str
    boxes: BoxPair  # clipped into the image, image_size = (width, height)
    list_index: int  # 0-based position among the non-blank lines of the image list


class PiadDataset(Dataset):
    """PIAD image / point-cloud pairs for training, validation and testing.

    Args:
        root: the folder holding ``Seen/`` and ``Unseen/``, or a setting folder.
        setting: ``"Seen"`` or ``"Unseen"``.
        split: ``"train"``, ``"val"`` (held out of the training lists) or ``"test"``.
        pairs_per_image: clouds per image in ``"train"`` (P); 1 otherwise.
        augment: random crop keeping both boxes (``"train"`` only).
        photometric: strength of the photo-like colour, blur, noise and JPEG
            augmentation of :func:`iag.data.augment.photometric_jitter` (``"train"``
            only; 0, the published recipe, is off).
        flip: probability of mirroring a ``"train"`` image and its boxes.
        zoom_out: probability of a looser crop (:func:`zoom_out_with_boxes`).
        val_fraction: share of the training images held out for ``"val"``.
        seed: seeds the validation split, its pairing and the per-epoch
            pairing and crops of ``"train"``.
        skip_bad: warn about and leave out bad samples instead of raising.
        corruption: ``"KIND[:LEVEL]"`` or ``(kind, level)`` applied to every
            cloud (see :mod:`iag.data.corrupt`), seeded per sample with
            ``corruption_seed``; labels follow the points.

    Items are dicts (see :func:`collate`):
        ``img [3, 224, 224]`` ImageNet-normalised; ``points [P, 3, 2048]``
        PIAD-normalised; ``labels [P, 2048]`` the column of the image's
        affordance; ``point_index [P, 2048]`` long, the original point of each
        point (``0..2047`` without corruption; ``-1`` at points a corruption
        added, label 0; ``M`` instead of 2048 where it drops or adds points); ``sub_box [4]`` / ``obj_box
        [4]`` ``x1, y1, x2, y2`` in 224-pixel coordinates (subject zeros when
        absent); ``image_aspect`` float, width / height of the image (after its
        crop) that ``img`` was squashed from; ``affordance`` long; and metadata ``index``, ``image_path``,
        ``box_path``, ``cloud_paths`` (P strings), ``object_class``,
        ``affordance_name``; with ``body``, ``body [BODY_FEATURES]``, the image's body feature
        (:func:`iag.data.keypoints.body_feature`, after any augmentation), NaN where no person or hand was found
        or the keypoint models cannot run here (:attr:`body_problem` says why).

    Raises:
        InputError: a bad argument.
        DatasetError: a missing or malformed file, list or pairing (unless
            ``skip_bad`` and the problem is one sample's).
    """

    def __init__(
        self,
        root: str | Path,
        setting: str = "Seen",
        split: str = "train",
        *,
        pairs_per_image: int = 2,
        augment: bool = True,
        photometric: float = 0.0,
        flip: float = 0.0,
        zoom_out: float = 0.0,
        val_fraction: float = 0.1,
        seed: int = 0,
        skip_bad: bool = False,
        corruption: str | tuple[str, float] | None = None,
        corruption_seed: int = 0,
        body: bool = False,
    ):
        if setting not in SETTINGS:
            raise InputError(f"setting: {setting!r}, expected one of {', '.join(SETTINGS)}")
        if split not in SPLITS:
            raise InputError(f"split: {split!r}, expected one of {', '.join(SPLITS)}")
        if isinstance(pairs_per_image, bool) or not isinstance(pairs_per_image, int) or pairs_per_image < 1:
            raise InputError(f"pairs_per_image: {pairs_per_image!r}, expected an int >= 1")
        if not (isinstance(val_fraction, (int, float)) and 0.0 <= val_fraction < 1.0):
            raise InputError(f"val_fraction: {val_fraction!r}, expected a number in [0, 1)")
        if split == "val" and val_fraction == 0:
            raise InputError("val_fraction: 0 leaves no validation images; use a value in (0, 1) for split='val'")
        if isinstance(corruption, str):
            corruption = parse_corruption(corruption)
        elif corruption is not None:
            if not (isinstance(corruption, (tuple, list)) and len(corruption) == 2):
                raise InputError(f"corruption: {corruption!r}, expected 'KIND[:LEVEL]' or (kind, level)")
            kind, level = corruption
            corruption = parse_corruption(f"{kind}:{level}")  # validates kind and level
        self.root = Path(root).expanduser()
        self.setting = setting
        self.split = split
        self.pairs_per_image = pairs_per_image if split == "train" else 1
        self.augment = bool(augment) and split == "train"
        if not (isinstance(photometric, (int, float)) and 0.0 <= photometric <= 2.0):
            raise InputError(f"photometric: {photometric!r}, expected a strength in [0, 2]")
        self.photometric = float(photometric) if split == "train" else 0.0
        for name, chance in (("flip", flip), ("zoom_out", zoom_out)):
            if not (isinstance(chance, (int, float)) and 0.0 <= chance <= 1.0):
                raise InputError(f"{name}: {chance!r}, expected a probability in [0, 1]")
        self.flip = float(flip) if split == "train" else 0.0
        self.zoom_out = float(zoom_out) if split == "train" else 0.0
        self.val_fraction = float(val_fraction)
        self.seed = int(seed)
        self.skip_bad = bool(skip_bad)
        self.corruption = corruption
        self.corruption_seed = int(corruption_seed)
        self.body = bool(body)
        self._body = BodyReading(f"{self.root}: images", KeypointFile.near(self.root) if self.body else None)
        self.epoch = 0
        self._problems: list[str] = []
        self._clouds: dict[Path, _Cloud] = {}  # the per-instance cache of parsed point files

        started = time.perf_counter()
        self.setting_dir = self._find_setting_dir()
        list_split = "Test" if split == "test" else "Train"
        images, boxes, points = self._read_lists(list_split)
        if split == "test":
            self._build_test(images, boxes, points)
        else:
            self._build_train(images, boxes, points)
        if self._problems:
            log.warning("%s %s/%s: skipped %d bad sample(s)", self.root, setting, split, len(self._problems))
        if not self._items:
            skipped = f" ({len(self._problems)} bad sample(s) skipped)" if self._problems else ""
            raise DatasetError(self.setting_dir, f"no usable {split} samples{skipped}")
        log.info(
            "PIAD %s/%s: %d items from %s in %.1f s", setting, split, len(self), self.setting_dir, time.perf_counter() - started
        )

    # ------------------------------------------------------------ public

    def __len__(self) -> int:
        return len(self._items)

    @property
    def skipped(self) -> int:
        """How many bad samples (images, clouds or test pairs) were left out."""
        return len(self._problems)

    @property
    def problems(self) -> list[str]:
        """The message of every sample left out, in the order found."""
        return list(self._problems)

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose pairing and crops ``"train"`` items use.

        Call it before iterating a DataLoader over the epoch (workers copy the
        dataset when the iterator starts, so with ``persistent_workers=True``
        they keep the epoch they started with).
        """
        self.epoch = int(epoch)

    def stats(self) -> dict[str, Any]:
        """Counts: items, distinct clouds, images per object / affordance, clouds per object."""
        images = Counter(item[0].object_class for item in self._items)
        affordances = Counter(item[0].affordance for item in self._items)
        if self.split == "train":
            clouds = {name: len(paths) for name, paths in self._pool.items()}
        else:
            clouds = Counter(self._clouds[p].object_class for p in {path for _, paths in self._items for path in paths})
        return {
            "setting": self.setting,
            "split": self.split,
            "items": len(self._items),
            "clouds": int(sum(clouds.values())),
            "skipped": self.skipped,
            "images_per_object": {name: images[name] for name in OBJECTS if images[name]},
            "images_per_affordance": {name: affordances[name] for name in AFFORDANCES if affordances[name]},
            "clouds_per_object": {name: int(clouds[name]) for name in OBJECTS if clouds.get(name)},
        }

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self._items):
            raise IndexError(f"index {index} out of range for {len(self._items)} items")
        image_info, _ = self._items[index]
        rng = np.random.default_rng([self.seed, _STREAM_TRAIN, self.epoch, index])
        cloud_paths = self._cloud_paths(index, rng)

        try:
            image = load_image(image_info.entry.path)
        except FileFormatError as exc:
            raise DatasetError(image_info.entry.path, f"{exc.problem} ({image_info.entry.where()})") from None
        boxes = image_info.boxes
        as_read = image
        if self.augment:
            image, boxes = random_crop_keeping_boxes(image, boxes, rng)
        if self.photometric > 0:
            image = photometric_jitter(image, rng, self.photometric)
        if self.flip > 0 and rng.random() < self.flip:
            image, boxes = mirror_with_boxes(image, boxes)
        if self.zoom_out > 0 and rng.random() < self.zoom_out:
            image, boxes = zoom_out_with_boxes(image, boxes, rng)
        sub_box, obj_box = boxes_to_network(boxes, image.size)
        # An image changed by augmentation is read anew; one as in its file may be in the dataset's keypoint file.
        body = {"body": self._body_feature(image, boxes, image_info.entry.path if image is as_read else None)} if self.body else {}

        affordance = AFFORDANCE_INDEX[image_info.affordance]
        clouds = self._cloud_tensors(index, cloud_paths, affordance)
        return {
            "img": image_to_tensor(image),
            **clouds,
            "sub_box": sub_box,
            "obj_box": obj_box,
            "image_aspect": torch.tensor(image.width / image.height, dtype=torch.float32),
            "affordance": torch.tensor(affordance, dtype=torch.long),
            "index": index,
            "image_path": str(image_info.entry.path),
            "box_path": str(image_info.box_path),
            "cloud_paths": [str(p) for p in cloud_paths],
            "object_class": image_info.object_class,
            "affordance_name": image_info.affordance,
            **body,
        }

    @property
    def body_problem(self) -> str | None:
        """Why the images are read without the body (``body`` asked and the keypoint models cannot run), or None."""
        return self._body.problem

    def _body_feature(self, image, boxes, path: Path | None) -> torch.Tensor:
        keypoints = self._body.read(image, path)
        feature = None if keypoints is None else body_feature(keypoints, boxes.subject, boxes.object)
        if feature is None:
            return torch.full((BODY_FEATURES,), float("nan"))
        return torch.from_numpy(feature)

    def item_clouds(self, index: int) -> dict[str, torch.Tensor]:
        """Only the clouds of item ``index``, as ``__getitem__`` gives them (its image is not read).

        Returns:
            ``points [P, 3, M]``, ``labels [P, M]``, ``point_index [P, M]``
            (``-1`` at points a corruption added, whose label is 0); ``M`` is
            2048 unless the corruption drops or adds points.
        """
        if not 0 <= index < len(self._items):
            raise IndexError(f"index {index} out of range for {len(self._items)} items")
        rng = np.random.default_rng([self.seed, _STREAM_TRAIN, self.epoch, index])
        affordance = AFFORDANCE_INDEX[self._items[index][0].affordance]
        return self._cloud_tensors(index, self._cloud_paths(index, rng), affordance)

    def _cloud_paths(self, index: int, rng: np.random.Generator) -> list[Path]:
        """The clouds of item ``index``: drawn from the class's pool for "train" (the first use of ``rng``)."""
        image_info, fixed_clouds = self._items[index]
        if self.split != "train":
            return list(fixed_clouds)
        pool = self._pool[image_info.object_class]
        chosen = rng.choice(len(pool), size=self.pairs_per_image, replace=len(pool) < self.pairs_per_image)
        return [pool[i] for i in chosen]

    def _cloud_tensors(self, index: int, cloud_paths: list[Path], affordance: int) -> dict[str, torch.Tensor]:
        points, labels, point_index = [], [], []
        for j, path in enumerate(cloud_paths):
            cloud = self._clouds[path]
            xyz, label, order = cloud.points, cloud.label(affordance), np.arange(cloud.points.shape[0])
            if self.corruption is not None:
                kind, level = self.corruption
                xyz, order = corrupt(xyz, kind, level, corruption_rng(self.corruption_seed, index * self.pairs_per_image + j))
                xyz, _, _ = normalize_cloud(xyz)  # the network expects a PIAD-normalised cloud
                label = labels_after(label, order)  # dropped points leave, added ones are 0
            points.append(torch.from_numpy(np.ascontiguousarray(xyz, dtype=np.float32).T))
            labels.append(torch.from_numpy(np.ascontiguousarray(label, dtype=np.float32)))
            point_index.append(torch.from_numpy(np.asarray(order, dtype=np.int64)))
        return {"points": torch.stack(points), "labels": torch.stack(labels), "point_index": torch.stack(point_index)}

    # ------------------------------------------------------------ problems

    def _bad(self, error: DatasetError) -> None:
        """Raise, or with ``skip_bad`` warn and count."""
        if not self.skip_bad:
            raise error
        self._problems.append(str(error))
        log.warning("skipping bad sample: %s", error)

    # ------------------------------------------------------------ finding files

    def _find_setting_dir(self) -> Path:
        return find_setting_dir(self.root, self.setting)

    def _bases(self, list_file: Path) -> list[Path]:
        candidates = [
            self.root,
            self.root.parent,
            self.setting_dir.parent,
            self.setting_dir.parent.parent,
            list_file.parent,
        ]
        bases: list[Path] = []
        for base in candidates:
            if base not in bases:
                bases.append(base)
        return bases

    def _read_lists(self, list_split: str) -> tuple[list, list, list]:
        """Entries of the Img, Box and Point lists (or built from names): a list per kind.

        Each element is an :class:`_Entry`, or a :class:`DatasetError` for a
        line that does not resolve (kept in place so line k stays line k).
        """
        files = {kind: self.setting_dir / f"{kind}_{list_split}.txt" for kind in LIST_KINDS}
        present = [kind for kind, path in files.items() if path.is_file()]
        if not present:
            log.info("%s: no %s lists, building them from PIAD file names", self.setting_dir, list_split)
            return self._lists_from_names(list_split)
        missing = [str(files[kind]) for kind in LIST_KINDS if kind not in present]
        if missing:
            raise DatasetError(missing[0], f"missing split list (found {', '.join(files[k].name for k in present)} beside it)")
        return tuple(self._read_list(files[kind]) for kind in LIST_KINDS)

    def _read_list(self, list_file: Path) -> list:
        try:
            text = list_file.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise DatasetError(list_file, f"cannot be read as a UTF-8 text file ({exc})") from None
        bases = self._bases(list_file)
        entries: list = []
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line:
                continue
            path, tried = self._resolve(line, bases)
            if path is None:
                shown = ", ".join(str(p) for p in tried[:6])
                entries.append(DatasetError(list_file, f"{line!r}: no such file (tried {shown})", line=number))
                continue
            entries.append(_Entry(path=path, list_file=list_file, line=number))
        return entries

    def _resolve(self, line: str, bases: list[Path]) -> tuple[Path | None, list[Path]]:
        """The file a list line names, and the candidates tried; the base that worked moves first."""
        line_path = Path(line.replace("\\", "/"))
        if line_path.is_absolute():
            return (line_path if _is_file(line_path) else None), [line_path]
        candidates = [base / line_path for base in bases]
        for base, candidate in zip(bases, candidates):
            if _is_file(candidate):
                bases.remove(base)
                bases.insert(0, base)  # the next lines most likely resolve the same way
                return candidate, [candidate]
        parts = line_path.parts
        if self.setting in parts:
            # A renamed dataset folder: 'Data/Seen/Img/...' read from the folder above Seen/.
            tail = Path(*parts[parts.index(self.setting):])
            candidates.append(self.setting_dir.parent / tail)
            if self.setting_dir.name != self.setting:
                candidates.append(self.setting_dir / Path(*parts[parts.index(self.setting) + 1:]))
        tried: list[Path] = []
        for candidate in candidates:
            if candidate in tried:
                continue
            tried.append(candidate)
            if _is_file(candidate):
                return candidate, tried
        return None, tried

    def _lists_from_names(self, list_split: str) -> tuple[list, list, list]:
        """Build Img / Box / Point lists from the PIAD names found under the setting folder."""
        folder = self.setting_dir
        image_pattern = re.compile(rf"^Img_{list_split}_.+_.+_[^_]+$")
        point_pattern = re.compile(rf"^Point_{list_split}_.+_[^_]+$")
        images, jsons, points = [], {}, []
        for path in sorted(folder.rglob("*")):
            if not path.is_file():
                continue
            suffix = path.suffix.lower()
            if suffix in IMAGE_SUFFIXES and image_pattern.match(path.stem):
                images.append(path)
            elif suffix == ".json" and image_pattern.match(path.stem):
                if path.stem in jsons:
                    raise DatasetError(path, f"a second box file of this name (the first: {jsons[path.stem]})")
                jsons[path.stem] = path
            elif suffix == ".txt" and point_pattern.match(path.stem):
                points.append(path)
        if not images:
            raise DatasetError(folder, f"no split lists and no PIAD images Img_{list_split}_<Object>_<affordance>_<n>.jpg under it")
        if not points:
            raise DatasetError(folder, f"no split lists and no PIAD point files Point_{list_split}_<Object>_<n>.txt under it")

        def order(path: Path):
            fields = path.stem.split("_")
            number = int(fields[-1]) if fields[-1].isdigit() else -1
            return (fields[2:-1], number, str(path))

        images.sort(key=order)
        points.sort(key=order)
        image_entries: list = [_Entry(p, None, None) for p in images]
        box_entries: list = []
        for path in images:
            box = jsons.get(path.stem)
            if box is None:
                box_entries.append(DatasetError(path, f"no box file {path.stem}.json under {folder}"))
            else:
                box_entries.append(_Entry(box, None, None))
        if list_split == "Train":
            return image_entries, box_entries, [_Entry(p, None, None) for p in points]
        # Test pairs: the i-th test image of a class with the (i mod n)-th test cloud of that class.
        by_class: dict[str, list[Path]] = {}
        for path in points:
            by_class.setdefault(cloud_name_class(path) or "", []).append(path)
        seen: Counter = Counter()
        point_entries: list = []
        for path in images:
            fields = path.stem.split("_")
            name = fields[-3] if len(fields) >= 3 else ""
            pool = by_class.get(name)
            if not pool:
                point_entries.append(DatasetError(path, f"no test point file Point_{list_split}_{name}_<n>.txt to pair with"))
            else:
                point_entries.append(_Entry(pool[seen[name] % len(pool)], None, None))
            seen[name] += 1
        return image_entries, box_entries, point_entries

    # ------------------------------------------------------------ checking files

    def _check_image(self, image_entry, box_entry, list_index: int) -> _Image | None:
        """The checked image of one Img / Box line pair, or None after a skipped problem."""
        for entry in (image_entry, box_entry):
            if isinstance(entry, DatasetError):
                self._bad(entry)
                return None
        where = image_entry.where()
        try:
            object_class, affordance = parse_image_name(image_entry.path)
        except DatasetError as exc:
            self._bad(DatasetError(exc.path, f"{exc.problem} ({where})"))
            return None
        if box_entry.path.stem != image_entry.path.stem:
            self._bad(
                DatasetError(
                    box_entry.path,
                    f"box file does not belong to image {image_entry.path.name} (expected {image_entry.path.stem}.json; {box_entry.where()})",
                )
            )
            return None
        try:
            image = load_image(image_entry.path)
            size = image.size
        except FileFormatError as exc:
            self._bad(DatasetError(exc.path, f"{exc.problem} ({where})", line=exc.line))
            return None
        try:
            boxes = check_boxes(read_labelme_boxes(box_entry.path), size, name=f"boxes of {image_entry.path.name}")
        except FileFormatError as exc:
            self._bad(DatasetError(exc.path, f"{exc.problem} ({box_entry.where()})", line=exc.line))
            return None
        except InputError as exc:
            self._bad(DatasetError(box_entry.path, f"{exc} ({box_entry.where()})"))
            return None
        return _Image(image_entry, box_entry.path, object_class, affordance, boxes, list_index)

    def _load_cloud(self, entry) -> _Cloud | None:
        """Parse (once per instance) and check one point file; None after a skipped problem."""
        if isinstance(entry, DatasetError):
            self._bad(entry)
            return None
        if entry.path in self._clouds:
            return self._clouds[entry.path]
        try:
            piad = read_piad_points(entry.path)
        except FileFormatError as exc:
            self._bad(DatasetError(exc.path, f"{exc.problem} ({entry.where()})", line=exc.line))
            return None
        named = cloud_name_class(entry.path)
        if named is not None and named != piad.object_class:
            self._bad(DatasetError(entry.path, f"file name says {named} but the points are labelled {piad.object_class} ({entry.where()})"))
            return None
        try:
            points, _, _ = normalize_cloud(piad.points)
        except InputError as exc:
            self._bad(DatasetError(entry.path, f"{exc} ({entry.where()})"))
            return None
        labels = piad.labels
        if points.shape[0] != NUM_POINTS:
            # The network takes 2048 points; labels follow the resampled points.
            points, index = resample_cloud(points, NUM_POINTS)
            labels = labels[index]
        columns = tuple(int(k) for k in np.flatnonzero(np.abs(labels).max(axis=0) > 0))
        cloud = _Cloud(
            points=np.ascontiguousarray(points, dtype=np.float32),
            columns=columns,
            values=np.ascontiguousarray(labels[:, list(columns)], dtype=np.float32),
            object_class=piad.object_class,
        )
        self._clouds[entry.path] = cloud
        return cloud

    # ------------------------------------------------------------ building

    def _build_test(self, images: list, boxes: list, points: list) -> None:
        lengths = {kind: len(entries) for kind, entries in zip(LIST_KINDS, (images, boxes, points))}
        if len(set(lengths.values())) != 1:
            shown = ", ".join(f"{kind}_Test: {n}" for kind, n in lengths.items())
            raise DatasetError(self.setting_dir, f"test lists differ in length ({shown} lines); line k of each must form one pair")
        self._items: list[tuple[_Image, tuple[Path, ...]]] = []
        for k, (image_entry, box_entry, point_entry) in enumerate(zip(images, boxes, points)):
            info = self._check_image(image_entry, box_entry, k)
            if info is None:
                continue
            cloud = self._load_cloud(point_entry)
            if cloud is None:
                continue
            if cloud.object_class != info.object_class:
                self._bad(
                    DatasetError(
                        point_entry.path,
                        f"a {cloud.object_class} cloud paired with {info.object_class} image {info.entry.path.name} "
                        f"({point_entry.where()}); line k of the Img, Box and Point lists must be one pair",
                    )
                )
                continue
            self._items.append((info, (point_entry.path,)))
        self._pool = {}

    def _build_train(self, images: list, boxes: list, points: list) -> None:
        if len(images) != len(boxes):
            raise DatasetError(
                self.setting_dir,
                f"Img_Train and Box_Train differ in length ({len(images)} and {len(boxes)} lines); line k of each is one image",
            )
        held_out = self._validation_lines(len(images))
        wanted = held_out if self.split == "val" else set(range(len(images))) - held_out
        checked = [self._check_image(images[k], boxes[k], k) for k in sorted(wanted)]
        checked = [info for info in checked if info is not None]

        # The cloud pool per class: every training cloud that parses.
        pool: dict[str, list[Path]] = {}
        for entry in points:
            cloud = self._load_cloud(entry)
            if cloud is not None:
                pool.setdefault(cloud.object_class, []).append(entry.path)
        self._pool = pool

        self._items = []
        for info in checked:
            candidates = pool.get(info.object_class)
            if not candidates:
                self._bad(DatasetError(info.entry.path, f"no training point cloud of class {info.object_class} to pair with ({info.entry.where()})"))
                continue
            if self.split == "val":
                rng = np.random.default_rng([self.seed, _STREAM_VAL_PAIRING, info.list_index])
                fixed = (candidates[int(rng.integers(len(candidates)))],)
            else:
                fixed = ()
            self._items.append((info, fixed))
        if self.split == "val":
            # Only the paired clouds are needed; drop the rest from this instance's cache.
            keep = {path for _, paths in self._items for path in paths}
            self._clouds = {path: cloud for path, cloud in self._clouds.items() if path in keep}

    def _validation_lines(self, count: int) -> set[int]:
        """The image-list lines held out for validation: fixed by ``seed`` and the list length."""
        if self.val_fraction <= 0 or count < 2:
            return set()
        n_val = min(max(int(round(self.val_fraction * count)), 1), count - 1)
        rng = np.random.default_rng([self.seed, _STREAM_VAL_SPLIT])
        return {int(i) for i in rng.permutation(count)[:n_val]}
