"""The dataset's clouds or images a study runs on, chosen by set (same class, other classes, test images).
"""

from __future__ import annotations

import logging


from iag.constants import OBJECTS
from iag.errors import InputError

from explorer.catalog import ALL, CloudItem, DatasetCatalog, ImageItem
from explorer.studies.layout import MAX_CELLS

__all__ = ["CLOUD_SETS", "IMAGE_SETS", "choose_clouds", "choose_images", "shortfall_note"]

log = logging.getLogger(__name__)


CLOUD_SETS: tuple[str, ...] = ("same class", "other classes", "chosen by hand")


IMAGE_SETS: tuple[str, ...] = ("test images of the class", "all images of the class", "chosen by hand")


def _test_first(catalog: DatasetCatalog, object_class: str) -> list[CloudItem]:
    return catalog.clouds_for(object_class, "Test") + [c for c in catalog.clouds_for(object_class) if c.split != "Test"]


def choose_clouds(
    catalog: DatasetCatalog, how: str, object_class: str | None, count: int, *, first: CloudItem | None = None
) -> list[CloudItem]:
    """Clouds of the dataset index for a one-image study, in a fixed order.

    ``"same class"``: clouds of ``object_class``, ``first`` (e.g. the image's
    test pair) first, then test clouds, then the others. ``"other classes"``:
    clouds of every other class, the classes taking turns in :data:`OBJECTS`
    order (one of each before a second of any), test clouds first within a class.

    Raises:
        InputError: an unknown set, no class to start from, or no cloud found.
    """
    if how not in CLOUD_SETS[:2]:
        raise InputError(f"clouds: {how!r}, expected one of {', '.join(CLOUD_SETS[:2])}")
    if object_class is None:
        raise InputError("clouds: the image's object class is unknown (an upload); choose the clouds by hand")
    count = max(1, min(int(count), MAX_CELLS))
    if how == "same class":
        pool = _test_first(catalog, object_class)
        if first is not None and first.object_class == object_class:
            pool = [first] + [c for c in pool if c.path != first.path]
        chosen = pool[:count]
    else:
        queues = {name: _test_first(catalog, name) for name in OBJECTS if name != object_class}
        queues = {name: queue for name, queue in queues.items() if queue}
        chosen = []
        while len(chosen) < count and any(queues.values()):
            for queue in queues.values():
                if queue and len(chosen) < count:
                    chosen.append(queue.pop(0))
    if not chosen:
        wanted = f"class {object_class}" if how == "same class" else "another class"
        raise InputError(f"clouds: the dataset has no cloud of {wanted}")
    return chosen


def shortfall_note(found: int, asked: int, noun: str, which: str) -> str:
    """Why a study has fewer items than asked for ('' when it has them all), e.g. ``3 clouds, not 12: the dataset
    has only 3 clouds of class Chair`` for ``noun="clouds", which="of class Chair"``."""
    asked = max(1, min(int(asked), MAX_CELLS))
    if found >= asked:
        return ""
    return f"{found} {noun}, not {asked}: the dataset has only {found} {noun} {which}"


def choose_images(catalog: DatasetCatalog, how: str, object_class: str | None, count: int) -> list[ImageItem]:
    """Images of the dataset index for a one-cloud study: the test (or all) images of ``object_class``, index order.

    Raises:
        InputError: an unknown set, no class, or no image found.
    """
    if how not in IMAGE_SETS[:2]:
        raise InputError(f"images: {how!r}, expected one of {', '.join(IMAGE_SETS[:2])}")
    if object_class is None:
        raise InputError("images: the cloud's object class is unknown; choose the images by hand")
    split = "Test" if how == IMAGE_SETS[0] else ALL
    found = catalog.filter_images(split, object_class)
    if not found:
        raise InputError(f"images: the dataset has no {'test ' if split == 'Test' else ''}image of class {object_class}")
    return found[: max(1, min(int(count), MAX_CELLS))]
