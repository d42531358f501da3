"""A light index of a PIAD-format dataset: which images, boxes and clouds there are.

The explorer must show its page within seconds even for the full PIAD, so it
does not build :class:`iag.data.piad_dataset.PiadDataset` (which reads and checks every
file up front). It reads the split lists (or, without lists, the PIAD file
names) once, resolves their lines to files, and leaves every image, box file
and cloud to be read when a user picks it.

Layout (PIAD's and SynthPIAD's)::

    ROOT/Seen/Img_Test.txt  Box_Test.txt  Point_Test.txt   (and the _Train ones)
    ROOT/Seen/Img/Test/Bag/lift/Img_Test_Bag_lift_1.jpg
    ROOT/Seen/Box/Test/Bag/lift/Img_Test_Bag_lift_1.json
    ROOT/Seen/Point/Test/Bag/Point_Test_Bag_1.txt

Line k of the three test lists is one pair; the catalog keeps that cloud as
the image's :attr:`ImageItem.paired_cloud`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from iag.constants import AFFORDANCES, OBJECTS, SETTINGS
from iag.data.piad_files import cloud_class_in_file, cloud_name_class, find_setting_dir, parse_image_name
from iag.errors import DatasetError, IagError, InputError

__all__ = ["ImageItem", "CloudItem", "DatasetCatalog", "LIST_SPLITS", "ALL"]

log = logging.getLogger(__name__)

LIST_SPLITS: tuple[str, ...] = ("Test", "Train")
ALL = "all"  # the filter value that keeps everything
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp")


@dataclass(frozen=True)
class ImageItem:
    """One interaction image of the dataset (not read yet)."""

    path: Path
    box_path: Path | None  # its LabelMe JSON; None when none was found
    split: str  # "Test" or "Train"
    object_class: str
    affordance: str
    paired_cloud: Path | None  # the test list's cloud on the same line; None for training images

    @property
    def name(self) -> str:
        return self.path.stem


@dataclass(frozen=True)
class CloudItem:
    """One point file of the dataset (not read yet)."""

    path: Path
    split: str
    object_class: str

    @property
    def name(self) -> str:
        return self.path.stem


class DatasetCatalog:
    """The images and clouds of one setting (Seen or Unseen) of a PIAD tree.

    Build it with :meth:`scan`. Filtering is by split, object class and
    affordance, each :data:`ALL` to keep everything.
    """

    def __init__(self, root: Path, setting: str, images: Sequence[ImageItem], clouds: Sequence[CloudItem], skipped: int = 0):
        self.root = Path(root)
        self.setting = setting
        self.images: tuple[ImageItem, ...] = tuple(images)
        self.clouds: tuple[CloudItem, ...] = tuple(clouds)
        self.skipped = skipped
        self._image_by_name = {item.name: item for item in self.images}
        self._cloud_by_path = {item.path: item for item in self.clouds}

    # ------------------------------------------------------------------ building

    @classmethod
    def scan(cls, root: str | Path, setting: str = "Seen") -> DatasetCatalog:
        """Index ``root`` (the folder holding ``Seen/`` and ``Unseen/``, or a setting folder).

        Raises:
            InputError: an unknown setting.
            DatasetError: no such folder, or no image or no cloud found in it.
        """
        if setting not in SETTINGS:
            raise InputError(f"setting: {setting!r}, expected one of {', '.join(SETTINGS)}")
        root = Path(root).expanduser()
        setting_dir = find_setting_dir(root, setting)
        images: list[ImageItem] = []
        clouds: list[CloudItem] = []
        skipped = 0
        for split in LIST_SPLITS:
            lists = {kind: setting_dir / f"{kind}_{split}.txt" for kind in ("Img", "Box", "Point")}
            if all(path.is_file() for path in lists.values()):
                found, found_clouds, bad = _from_lists(root, setting, setting_dir, split, lists)
            else:
                found, found_clouds, bad = _from_names(setting_dir, split)
            images.extend(found)
            clouds.extend(found_clouds)
            skipped += bad
        if not images:
            raise DatasetError(
                setting_dir,
                "no PIAD images found (expected Img_Test.txt / Img_Train.txt lists "
                "or Img_<Split>_<Object>_<affordance>_<n>.jpg files)",
            )
        if not clouds:
            raise DatasetError(
                setting_dir,
                "no PIAD point files found (expected Point_Test.txt / Point_Train.txt lists "
                "or Point_<Split>_<Object>_<n>.txt files)",
            )
        if skipped:
            log.warning("%s: %d list line(s) or file(s) left out of the index", setting_dir, skipped)
        log.info("indexed %s: %d images, %d clouds", setting_dir, len(images), len(clouds))
        return cls(root, setting, images, clouds, skipped)

    # ------------------------------------------------------------------ queries

    def object_classes(self, split: str = ALL) -> tuple[str, ...]:
        """Classes with at least one image in ``split``, in :data:`OBJECTS` order."""
        present = {item.object_class for item in self.images if split in (ALL, item.split)}
        return tuple(name for name in OBJECTS if name in present)

    def affordances(self, split: str = ALL, object_class: str = ALL) -> tuple[str, ...]:
        """Affordances with at least one image in ``split`` of ``object_class``, in :data:`AFFORDANCES` order."""
        present = {
            item.affordance
            for item in self.images
            if split in (ALL, item.split) and object_class in (ALL, item.object_class)
        }
        return tuple(name for name in AFFORDANCES if name in present)

    def filter_images(self, split: str = ALL, object_class: str = ALL, affordance: str = ALL) -> list[ImageItem]:
        """The images matching all three filters, in index order."""
        return [
            item
            for item in self.images
            if split in (ALL, item.split)
            and object_class in (ALL, item.object_class)
            and affordance in (ALL, item.affordance)
        ]

    def clouds_for(self, object_class: str = ALL, split: str = ALL) -> list[CloudItem]:
        """The clouds of ``object_class`` in ``split``, in index order."""
        return [c for c in self.clouds if object_class in (ALL, c.object_class) and split in (ALL, c.split)]

    def image(self, name: str) -> ImageItem:
        """The image of this file stem; :class:`InputError` when there is none."""
        try:
            return self._image_by_name[name]
        except KeyError:
            raise InputError(f"image {name!r}: not in the dataset index of {self.root}") from None

    def cloud(self, path: Path) -> CloudItem:
        """The indexed cloud at ``path``; :class:`InputError` when it is not in the index."""
        try:
            return self._cloud_by_path[Path(path)]
        except KeyError:
            raise InputError(f"cloud {path}: not in the dataset index of {self.root}") from None

    def default_cloud(self, image: ImageItem) -> CloudItem | None:
        """The cloud to show with ``image``: its test pair, else the first cloud of its class."""
        if image.paired_cloud is not None and image.paired_cloud in self._cloud_by_path:
            return self._cloud_by_path[image.paired_cloud]
        same_split = self.clouds_for(image.object_class, image.split)
        if same_split:
            return same_split[0]
        any_split = self.clouds_for(image.object_class)
        return any_split[0] if any_split else None


# ---------------------------------------------------------------------- helpers


def _cloud_item(path: Path, split: str) -> CloudItem | None:
    name = cloud_name_class(path)
    if name is None:
        try:
            name = cloud_class_in_file(path)
        except OSError:
            return None
    return None if name is None else CloudItem(path, split, name)


def _is_file(path: Path) -> bool:
    """``path.is_file()``, but False where the system refuses the name (e.g. longer than it allows)."""
    try:
        return path.is_file()
    except OSError:
        return False


def _read_lines(list_file: Path) -> list[str]:
    try:
        text = list_file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(list_file, f"cannot be read as a UTF-8 text file ({exc})") from None
    return [line.strip() for line in text.splitlines() if line.strip()]


def _resolver(root: Path, setting: str, setting_dir: Path, list_file: Path):
    """A function from a list line to its file, or None; tries the bases PiadDataset tries."""
    bases: list[Path] = []
    for base in (root, root.parent, setting_dir.parent, setting_dir.parent.parent, list_file.parent):
        if base not in bases:
            bases.append(base)

    def resolve(line: str) -> Path | None:
        line_path = Path(line.replace("\\", "/"))
        if line_path.is_absolute():
            return line_path if _is_file(line_path) else None
        for base in bases:
            candidate = base / line_path
            if _is_file(candidate):
                bases.remove(base)
                bases.insert(0, base)  # the next lines most likely resolve the same way
                return candidate
        parts = line_path.parts
        if setting in parts:
            # A renamed dataset folder: 'Data/Seen/Img/...' read from the folder above Seen/.
            tail = parts[parts.index(setting) :]
            for candidate in (setting_dir.parent / Path(*tail), setting_dir / Path(*tail[1:]) if len(tail) > 1 else None):
                if candidate is not None and _is_file(candidate):
                    return candidate
        return None

    return resolve


def _from_lists(
    root: Path, setting: str, setting_dir: Path, split: str, lists: dict[str, Path]
) -> tuple[list[ImageItem], list[CloudItem], int]:
    lines = {kind: _read_lines(path) for kind, path in lists.items()}
    resolved = {kind: [_resolver(root, setting, setting_dir, lists[kind])(line) for line in lines[kind]] for kind in lists}
    skipped = 0
    clouds: dict[Path, CloudItem] = {}
    for path in resolved["Point"]:
        if path is None:
            skipped += 1
            continue
        if path not in clouds:
            item = _cloud_item(path, split)
            if item is None:
                skipped += 1
            else:
                clouds[path] = item
    images: list[ImageItem] = []
    paired = split == "Test" and len(resolved["Img"]) == len(resolved["Point"])
    for k, path in enumerate(resolved["Img"]):
        if path is None:
            skipped += 1
            continue
        try:
            object_class, affordance = parse_image_name(path)
        except IagError:
            skipped += 1
            continue
        box = resolved["Box"][k] if k < len(resolved["Box"]) else None
        if box is None or box.stem != path.stem:
            beside = path.with_suffix(".json")
            box = beside if beside.is_file() else None
        cloud = resolved["Point"][k] if paired else None
        if cloud is not None and (cloud not in clouds or clouds[cloud].object_class != object_class):
            cloud = None
        images.append(ImageItem(path, box, split, object_class, affordance, cloud))
    return images, list(clouds.values()), skipped


def _from_names(setting_dir: Path, split: str) -> tuple[list[ImageItem], list[CloudItem], int]:
    """Images and clouds found by their PIAD file names (a tree without split lists)."""
    image_paths: list[Path] = []
    jsons: dict[str, Path] = {}
    cloud_paths: list[Path] = []
    for path in sorted(setting_dir.rglob(f"*_{split}_*")):
        if not path.is_file():
            continue
        suffix = path.suffix.lower()
        if path.name.startswith(f"Img_{split}_"):
            if suffix in IMAGE_SUFFIXES:
                image_paths.append(path)
            elif suffix == ".json":
                jsons.setdefault(path.stem, path)
        elif path.name.startswith(f"Point_{split}_") and suffix == ".txt":
            cloud_paths.append(path)
    skipped = 0
    clouds = []
    for path in cloud_paths:
        item = _cloud_item(path, split)
        if item is None:
            skipped += 1
        else:
            clouds.append(item)
    by_class: dict[str, list[Path]] = {}
    for item in clouds:
        by_class.setdefault(item.object_class, []).append(item.path)
    images = []
    seen: dict[str, int] = {}
    for path in image_paths:
        try:
            object_class, affordance = parse_image_name(path)
        except IagError:
            skipped += 1
            continue
        paired = None
        pool = by_class.get(object_class)
        if split == "Test" and pool:
            # A bare tree has no pairs: the i-th test image of a class goes with its (i mod n)-th cloud.
            paired = pool[seen.get(object_class, 0) % len(pool)]
        seen[object_class] = seen.get(object_class, 0) + 1
        images.append(ImageItem(path, jsons.get(path.stem), split, object_class, affordance, paired))
    return images, clouds, skipped
