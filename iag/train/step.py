"""One optimisation step on a batch of image-cloud pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from iag.constants import OBJECT_INDEX
from iag.train.losses import iag_loss


def train_step(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Mapping[str, Any],
    *,
    loss_weights: Sequence[float] = (1.0, 0.3, 0.5),
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """One optimisation step on a training batch.

    The ``P`` clouds of each image are grounded in one forward pass of
    ``B * P`` pairs (the image and boxes repeated); the loss is the sum over
    the ``P`` pairs of the per-pair batch means, i.e. ``P`` times the mean
    over all pairs.

    Args:
        model: IAG (or its DDP wrapper) in train mode.
        optimizer: its optimizer.
        batch: collated items: ``img [B, 3, 224, 224]``, ``points [B, P, 3, N]``,
            ``labels [B, P, N]``, ``sub_box`` / ``obj_box [B, 4]``, ``affordance [B]``; optionally
            ``image_aspect [B]`` (absent: square photos; see :meth:`iag.network.model.IAG.classify_photo`).
        loss_weights: heatmap, CE and KL weights.
        device: where the batch goes.

    A model with an object gate also learns the cloud's class: the cross-entropy of its object head
    against ``batch["object_class"]`` over the batch's first clouds, added at weight 1.

    Returns:
        ``{"loss", "heatmap", "ce", "kl"}``, each summed over the P pairs, and ``"object"`` (the object
        head's cross-entropy) with an object gate.
    """
    b, p = batch["points"].shape[:2]
    non_blocking = torch.device(device).type == "cuda"

    def to(t: torch.Tensor) -> torch.Tensor:
        return t.to(device, non_blocking=non_blocking)

    img = to(batch["img"]).repeat_interleave(p, dim=0)
    points = to(batch["points"]).reshape(b * p, *batch["points"].shape[2:])
    labels = to(batch["labels"]).reshape(b * p, -1)
    sub_box = to(batch["sub_box"]).repeat_interleave(p, dim=0)
    obj_box = to(batch["obj_box"]).repeat_interleave(p, dim=0)
    aspect = batch.get("image_aspect")
    aspect = None if aspect is None else to(aspect).repeat_interleave(p, dim=0)
    affordance = to(batch["affordance"]).repeat_interleave(p, dim=0)
    output = model(img, points, sub_box, obj_box, aspect)
    pairs = b * p
    terms = iag_loss(output._replace(**{k: v[:pairs] for k, v in output._asdict().items() if v is not None}),
                     labels, affordance, tuple(loss_weights))
    total = terms.total * p
    object_ce = torch.zeros((), device=total.device)
    if output.object_logits is not None:
        # Every pair of an item shares its class; the object head reads the cloud alone, so the first clouds do.
        classes = torch.tensor([OBJECT_INDEX[name] for name in batch["object_class"]], device=total.device)
        object_ce = F.cross_entropy(output.object_logits[:pairs:p], classes)
        total = total + object_ce
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    values = torch.stack([total.detach(), terms.heatmap.detach() * p, terms.ce.detach() * p, terms.kl.detach() * p,
                          object_ce.detach()])
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(values)  # log the mean over processes
        values /= dist.get_world_size()
    loss, heatmap, ce, kl, object_value = values.tolist()
    logged = {"loss": loss, "heatmap": heatmap, "ce": ce, "kl": kl}
    if output.object_logits is not None:
        logged["object"] = object_value
    return logged
