"""What a study is asked for (the request types) and what it shows (:class:`Study`, its copies :class:`ShownCell`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np

from iag.data.io import BoxPair
from iag.evaluation.studies import StudyCell

from explorer.catalog import CloudItem
from explorer.inputs import CloudData, ImageData


@dataclass(frozen=True)
class ShownCell:
    """One copy of a cloud in a study's grid."""

    name: str  # the cloud's, image's, model's or condition's name
    title: str  # the label above the copy
    caption: str  # the label below: predicted top-1, SIM
    points: np.ndarray  # [N, 3] float32 as drawn, about the copy's centre (PIAD-normalised)
    values: np.ndarray  # [N] float32 in [0, 1]: what the colours show
    shows: str  # "prediction", "ground truth" or "error"
    cell: StudyCell | None  # the grounding behind a prediction; None for a ground-truth copy
    image: ImageData | None = None  # this copy's own interaction image (one cloud, many images)
    boxes: BoxPair | None = None  # and its boxes


@dataclass(frozen=True)
class Study:
    """A computed study, as the scene and the exports show it."""

    kind: str  # "one image, many clouds", "one cloud, many images", "robustness", "models" or "pair"
    title: str
    model: str  # the model that grounded it ("" for a comparison of models)
    cells: tuple[ShownCell, ...]
    lead: ImageData | None  # the one interaction image of the study, shown left of the grid
    lead_boxes: BoxPair | None
    seconds: float  # server time: reading files, encoding new clouds, grounding
    ground_seconds: float  # of which the batched forward passes
    request: object = None

    @property
    def thumbnails(self) -> bool:
        return any(c.image is not None for c in self.cells)


@dataclass(frozen=True)
class ManyClouds:
    """One image (the current one) against these clouds."""

    clouds: tuple[CloudItem | CloudData, ...]
    how: str = "chosen by hand"


@dataclass(frozen=True)
class ManyImages:
    """The current cloud through these images, each with its boxes (None: the image's own, else the whole image)."""

    images: tuple[tuple[ImageData, BoxPair | None], ...]
    how: str = "chosen by hand"


@dataclass(frozen=True)
class Corruptions:
    """The current pair with the cloud corrupted: one level, or a tuple of levels, per kind (None: each kind's default)."""

    kinds: tuple[str, ...]
    levels: tuple[float | tuple[float, ...], ...] | None = None
    seed: int = 0


@dataclass(frozen=True)
class AllModels:
    """Every model of the context on the current pair."""


StudyRequest = Union[ManyClouds, ManyImages, Corruptions, AllModels]
