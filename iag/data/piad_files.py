"""PIAD's file names and folder layout, read in one place.

PIAD names its files ``Img_{Split}_{Object}_{affordance}_{n}.jpg`` (the
LabelMe box file has the same stem, ``.json``) and
``Point_{Split}_{Object}_{n}.txt``, under a ``Seen/`` or ``Unseen/`` setting
folder. The dataset loader (:mod:`iag.data`), the studies
(:mod:`iag.evaluation.studies`) and the explorer's dataset index all read names and
folders through here.
"""

from __future__ import annotations

from pathlib import Path

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECTS, SETTINGS
from iag.errors import DatasetError

__all__ = ["parse_image_name", "image_affordance", "cloud_name_class", "cloud_class_in_file", "find_setting_dir"]


def parse_image_name(path: str | Path) -> tuple[str, str]:
    """``(object_class, affordance)`` from a PIAD image (or box) file name.

    ``Img_Test_Bag_lift_1.jpg`` -> ``("Bag", "lift")``: the object is the
    third-from-last ``_`` field of the stem, the affordance the second-from-last.

    Raises:
        DatasetError: too few fields, or a name outside the 23 objects / 17 affordances.
    """
    stem = Path(path).stem
    fields = stem.split("_")
    if len(fields) < 3:
        raise DatasetError(path, "file name does not follow PIAD's Img_{Split}_{Object}_{affordance}_{n} pattern")
    object_class, affordance = fields[-3], fields[-2]
    if object_class not in OBJECTS:
        raise DatasetError(path, f"unknown object class {object_class!r} in the file name, expected one of {', '.join(OBJECTS)}")
    if affordance not in AFFORDANCE_INDEX:
        raise DatasetError(path, f"unknown affordance {affordance!r} in the file name, expected one of {', '.join(AFFORDANCES)}")
    return object_class, affordance


def image_affordance(path: str | Path) -> str | None:
    """The affordance of a PIAD image name (``Img_Test_Bag_lift_1.jpg`` -> ``lift``), else None."""
    try:
        return parse_image_name(path)[1]
    except DatasetError:
        return None


def cloud_name_class(path: str | Path) -> str | None:
    """The class a point file's name states (``Point_Train_Bag_7.txt`` -> ``"Bag"``), else None."""
    fields = Path(path).stem.split("_")
    if len(fields) >= 3 and fields[-2] in OBJECTS:
        return fields[-2]
    return None


def cloud_class_in_file(path: str | Path) -> str | None:
    """The CLASS token of a PIAD point file's first non-blank line (reads that line only), else None.

    Raises:
        OSError: the file cannot be read (callers decide whether that is an error).
    """
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            tokens = line.split()
            if tokens:
                return tokens[1] if len(tokens) > 1 and tokens[1] in OBJECTS else None
    return None


def find_setting_dir(root: Path, setting: str) -> Path:
    """The folder of ``setting`` ("Seen" or "Unseen"): ``root/setting``, or ``root`` itself when it is one.

    Raises:
        DatasetError: ``root`` is missing, is the other setting's folder, or holds only the other setting.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "no such folder, expected a PIAD root (holding Seen/ and Unseen/) or a setting folder")
    if (root / setting).is_dir():
        return root / setting
    if root.name in SETTINGS and root.name != setting:
        raise DatasetError(root, f"is the {root.name} folder, but setting {setting!r} was asked for")
    others = [name for name in SETTINGS if name != setting and (root / name).is_dir()]
    if others and root.name != setting:
        raise DatasetError(root, f"has {others[0]}/ but no {setting}/ folder")
    return root
