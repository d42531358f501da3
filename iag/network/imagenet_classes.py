"""Which ImageNet-1k classes stand for which PIAD object class.

An image trunk's ImageNet classifier, read on the object box of a photograph, says what the photo shows;
:data:`IMAGENET_CLASSES` sums its 1000 classes into PIAD's 23 (:data:`iag.constants.OBJECTS`). The table
was written from the two lists of names alone: a PIAD class takes the ImageNet classes that name that kind
of object. Earphone and Scissors have none in ImageNet-1k; a Faucet is read from "washbasin" (ImageNet's
sinks show their taps). Every other ImageNet class (people, clothes, rooms, ...) says nothing about the
object and is spread evenly over the 23 (:func:`photo_class_matrix`).
"""

from __future__ import annotations

import numpy as np

from iag.constants import OBJECTS

__all__ = ["IMAGENET_CLASSES", "NUM_IMAGENET_CLASSES", "photo_class_matrix"]

NUM_IMAGENET_CLASSES = 1000

# PIAD class -> (ImageNet-1k index, its name in torchvision's category list), in OBJECTS order.
IMAGENET_CLASSES: dict[str, tuple[tuple[int, str], ...]] = {
    "Vase": ((883, "vase"),),
    "Display": ((664, "monitor"), (782, "screen"), (851, "television"), (527, "desktop computer")),
    "Bed": ((564, "four-poster"), (520, "crib"), (516, "cradle"), (750, "quilt")),
    "Microwave": ((651, "microwave"),),
    "Door": ((799, "sliding door"), (789, "shoji")),
    "Earphone": (),
    "Bottle": ((440, "beer bottle"), (907, "wine bottle"), (898, "water bottle"), (737, "pop bottle"),
               (720, "pill bottle"), (899, "water jug"), (901, "whiskey jug")),
    "Bowl": ((659, "mixing bowl"), (809, "soup bowl")),
    "Laptop": ((620, "laptop"), (681, "notebook")),
    "Clock": ((409, "analog clock"), (892, "wall clock"), (530, "digital clock")),
    "Scissors": (),
    "Mug": ((504, "coffee mug"), (968, "cup")),
    "Faucet": ((896, "washbasin"),),
    "StorageFurniture": ((493, "chiffonier"), (495, "china cabinet"), (894, "wardrobe"), (453, "bookcase"),
                         (553, "file"), (648, "medicine chest"), (492, "chest")),
    "Bag": ((414, "backpack"), (748, "purse"), (636, "mailbag"), (728, "plastic bag")),
    "Chair": ((423, "barber chair"), (559, "folding chair"), (765, "rocking chair"), (857, "throne")),
    "Dishwasher": ((534, "dishwasher"),),
    "Refrigerator": ((760, "refrigerator"),),
    "Table": ((532, "dining table"), (526, "desk")),
    "Hat": ((515, "cowboy hat"), (808, "sombrero"), (452, "bonnet"), (667, "mortarboard")),
    "Keyboard": ((508, "computer keyboard"), (878, "typewriter keyboard"), (810, "space bar")),
    "Knife": ((499, "cleaver"), (623, "letter opener")),
    "TrashCan": ((412, "ashcan"),),
}


def photo_class_matrix() -> np.ndarray:
    """``[1000, 23]`` float32: ImageNet probabilities ``q [B, 1000] @ M`` give PIAD class probabilities.

    Row ``s`` is one-hot on the PIAD class that ImageNet class ``s`` names, or ``1/23`` everywhere for a
    class that names none of them, so each row sums to 1 and ``q @ M`` is a distribution over the 23.
    """
    matrix = np.full((NUM_IMAGENET_CLASSES, len(OBJECTS)), 1.0 / len(OBJECTS), dtype=np.float32)
    for column, name in enumerate(OBJECTS):
        for index, _ in IMAGENET_CLASSES[name]:
            matrix[index] = 0.0
            matrix[index, column] = 1.0
    return matrix
