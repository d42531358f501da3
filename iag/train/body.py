"""Fitting the body head (:class:`iag.network.body_head.BodyHead`) on SynthPIAD renders.

The network's training never sees the body feature; the body head is fitted afterwards, apart, on the
features :func:`iag.data.keypoints.body_feature` reads from training renders, to name each render's
affordance among what its object affords (the class given, as the gate gives it at inference).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from iag.affordances import affordance_table
from iag.constants import AFFORDANCES, BODY_FEATURES, OBJECTS
from iag.data.io import load_image, read_labelme_boxes
from iag.data.keypoints import body_feature, keypoint_reader
from iag.errors import DatasetError, InputError
from iag.network.body_head import BODY_HIDDEN, BodyHead

__all__ = ["fit_body_head", "within_class_logits", "collect_body_examples", "BodyExamples"]

log = logging.getLogger(__name__)


def within_class_logits(logits: Tensor, objects: Tensor, affords: Tensor) -> Tensor:
    """``logits [B, 17]`` with every affordance the object class ``objects [B]`` (indices into OBJECTS) does not
    afford set to -1e4 (``affords``: :func:`iag.affordances.affordance_table` as a tensor): their softmax is the
    answer when the class is known."""
    return logits.masked_fill(~affords[objects], -1e4)


def fit_body_head(features: np.ndarray, objects: Sequence[str], affordances: Sequence[str], *, hidden: int = BODY_HIDDEN,
                  epochs: int = 400, lr: float = 3e-3, weight_decay: float = 1e-2, seed: int = 0) -> BodyHead:
    """A :class:`BodyHead` fitted to name ``affordances`` among what ``objects`` afford from ``features [N, F]``.

    Full-batch AdamW (the sets are a few thousand renders), cross-entropy within each object's affordances;
    ``mean`` / ``std`` are the features' own. Deterministic for a given ``seed``.
    """
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[1] != BODY_FEATURES or len(features) < 2:
        raise InputError(f"features: expected [N >= 2, {BODY_FEATURES}], got {list(features.shape)}")
    if not len(objects) == len(affordances) == len(features):
        raise InputError(f"objects, affordances: expected {len(features)} each, got {len(objects)} and {len(affordances)}")
    unknown = sorted(set(objects) - set(OBJECTS)) + sorted(set(affordances) - set(AFFORDANCES))
    if unknown:
        raise InputError(f"objects / affordances: unknown names {unknown}")
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    x = torch.from_numpy(features)
    obj = torch.tensor([OBJECTS.index(o) for o in objects])
    aff = torch.tensor([AFFORDANCES.index(a) for a in affordances])
    affords = torch.from_numpy(affordance_table())
    head = BodyHead(hidden=hidden)
    head.mean.copy_(x.mean(dim=0))
    head.std.copy_(x.std(dim=0).clamp(min=1e-3))
    optimiser = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=weight_decay)
    head.train()
    for epoch in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        loss = torch.nn.functional.cross_entropy(within_class_logits(head(x[order]), obj[order], affords), aff[order])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if epoch % 100 == 0 or epoch == epochs - 1:
            log.info("body head: step %d/%d, loss %.4f", epoch + 1, epochs, loss.item())
    return head.eval()


class BodyExamples(NamedTuple):
    """Body features of training renders where a person or a hand was found."""

    features: np.ndarray  # [N, BODY_FEATURES] float32
    objects: list[str]
    affordances: list[str]
    images: int  # renders read, found or not


def collect_body_examples(roots: Sequence[str | Path], *, progress: bool = True) -> BodyExamples:
    """Read the keypoints of every training image (``<root>/<Seen|Unseen>/Img/Train/<Object>/<affordance>/*.jpg``,
    LabelMe boxes under ``Box/``) of each SynthPIAD root and keep the body features of those that show a body.

    Raises:
        DatasetError: a root without training images, or an image without its box file.
        BodyModelError: the keypoint models cannot run here.
    """
    reader = keypoint_reader()
    files: list[tuple[Path, Path, str, str]] = []
    for root in map(Path, roots):
        found = sorted(root.glob("*/Img/Train/*/*/*.jpg"))
        if not found:
            raise DatasetError(root, "no training images (expected <setting>/Img/Train/<Object>/<affordance>/*.jpg)")
        for path in found:
            parts = path.relative_to(root).parts  # setting, Img, Train, Object, affordance, name
            box = root.joinpath(parts[0], "Box", *parts[2:-1], path.stem + ".json")
            if not box.exists():
                raise DatasetError(path, f"no box file beside it (expected {box})")
            files.append((path, box, parts[3], parts[4]))
    features, objects, affordances = [], [], []
    for path, box, obj, aff in tqdm(files, desc="body keypoints", unit="image", disable=not progress):
        boxes = read_labelme_boxes(box)
        feature = body_feature(reader.read(load_image(path)), boxes.subject, boxes.object)
        if feature is not None:
            features.append(feature)
            objects.append(obj)
            affordances.append(aff)
    log.info("body keypoints: a body in %d of %d training images", len(features), len(files))
    stacked = np.stack(features) if features else np.zeros((0, BODY_FEATURES), dtype=np.float32)
    return BodyExamples(stacked, objects, affordances, len(files))
