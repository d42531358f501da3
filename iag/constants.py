"""The one place that names PIAD's affordances, objects and splits.

Orders matter: the 17 affordances index the label columns of point files,
the logits and the heatmap channels of the published checkpoints.
"""

from __future__ import annotations

AFFORDANCES: tuple[str, ...] = (
    "grasp", "contain", "lift", "open", "lay", "sit", "support", "wrapgrasp",
    "pour", "move", "display", "push", "listen", "wear", "press", "cut", "stab",
)

OBJECTS: tuple[str, ...] = (
    "Vase", "Display", "Bed", "Microwave", "Door", "Earphone", "Bottle", "Bowl",
    "Laptop", "Clock", "Scissors", "Mug", "Faucet", "StorageFurniture", "Bag",
    "Chair", "Dishwasher", "Refrigerator", "Table", "Hat", "Keyboard", "Knife",
    "TrashCan",
)

# The affordances each object class affords (paper, supplement Tab. B.1).
OBJECT_AFFORDANCES: dict[str, tuple[str, ...]] = {
    "Vase": ("wrapgrasp", "contain"),
    "Display": ("display",),
    "Bed": ("lay", "sit"),
    "Microwave": ("contain", "open"),
    "Door": ("push", "open"),
    "Earphone": ("listen", "grasp"),
    "Bottle": ("wrapgrasp", "contain", "open", "pour"),
    "Bowl": ("wrapgrasp", "contain", "pour"),
    "Laptop": ("display", "press"),
    "Clock": ("display",),
    "Scissors": ("cut", "stab", "grasp"),
    "Mug": ("wrapgrasp", "contain", "grasp", "pour"),
    "Faucet": ("open", "grasp"),
    "StorageFurniture": ("contain", "open"),
    "Bag": ("contain", "open", "grasp", "lift"),
    "Chair": ("sit", "move"),
    "Dishwasher": ("contain", "open"),
    "Refrigerator": ("contain", "open"),
    "Table": ("move", "support"),
    "Hat": ("wear", "grasp"),
    "Keyboard": ("press",),
    "Knife": ("cut", "stab", "grasp"),
    "TrashCan": ("contain", "open", "pour"),
}

# Classes that only the Unseen partition's test set holds (supplement B.2).
UNSEEN_TEST_OBJECTS: tuple[str, ...] = (
    "Bed", "Dishwasher", "Microwave", "Scissors", "Vase", "Laptop",
)

SETTINGS: tuple[str, ...] = ("Seen", "Unseen")

NUM_POINTS = 2048  # points per cloud the published network was trained on
IMAGE_SIZE = 224  # side of the square network input image
BODY_FEATURES = 65  # length of the body feature (iag.data.keypoints.body_feature) the body head reads
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

AFFORDANCE_INDEX: dict[str, int] = {name: i for i, name in enumerate(AFFORDANCES)}
OBJECT_INDEX: dict[str, int] = {name: i for i, name in enumerate(OBJECTS)}
