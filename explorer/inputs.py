"""The explorer's inputs as read, model independent: an interaction image and a point cloud.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from iag.data.io import BoxPair


@dataclass(frozen=True)
class ImageData:
    """An interaction image, with its network tensor made once."""

    name: str
    image: Image.Image  # RGB
    tensor: torch.Tensor  # [3, 224, 224] ImageNet-normalised
    source: str  # "dataset" or "upload"
    affordance: str | None = None  # known for dataset images (from the file name)
    object_class: str | None = None
    boxes: BoxPair | None = None  # the dataset's own boxes, checked against the image
    path: Path | None = None  # the dataset's image file
    # The image's pose and hand keypoints once read ([] until then; ExplorerContext.keypoints).
    body: list = field(default_factory=list, compare=False, repr=False)

    @property
    def size(self) -> tuple[int, int]:
        return (int(self.image.width), int(self.image.height))


@dataclass(frozen=True)
class CloudData:
    """A point cloud as read (model independent); ``key`` names it in the caches."""

    key: Hashable
    name: str
    points: np.ndarray  # [N, 3] float32 as in the file
    labels: np.ndarray | None  # [N, 17] float32 soft ground truth (PIAD point files only)
    object_class: str | None
    source: str  # "dataset" or "upload"

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])


ORIENTED = "oriented"  # first field of an oriented cloud's key (explorer.orientation)


def source_key(cloud: CloudData | None) -> Hashable | None:
    """The key of the cloud as read: an oriented cloud's source key, any other cloud's own."""
    if cloud is None:
        return None
    key = cloud.key
    if isinstance(key, tuple) and len(key) == 4 and key[0] == ORIENTED:
        return key[1]
    return key
