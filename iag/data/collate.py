"""Batches of PIAD items: tensors stacked, metadata kept as lists."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from iag.errors import InputError

__all__ = ["collate", "TENSOR_KEYS", "METADATA_KEYS"]

# Items: tensors that collate stacks, and metadata it keeps as lists.
TENSOR_KEYS = ("img", "points", "labels", "point_index", "sub_box", "obj_box", "image_aspect", "affordance", "body")
METADATA_KEYS = ("index", "image_path", "box_path", "cloud_paths", "object_class", "affordance_name")


def collate(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """DataLoader collate: tensors stacked (``points [B, P, 3, 2048]`` ...), metadata as lists."""
    if not items:
        raise InputError("collate: empty batch")
    batch: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        batch[key] = torch.stack(values) if key in TENSOR_KEYS else values
    return batch
