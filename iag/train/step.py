"""One optimisation step on a batch of image-cloud pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from iag.losses import iag_loss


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
            ``labels [B, P, N]``, ``sub_box`` / ``obj_box [B, 4]``, ``affordance [B]``.
        loss_weights: heatmap, CE and KL weights.
        device: where the batch goes.

    Returns:
        ``{"loss", "heatmap", "ce", "kl"}``, each summed over the P pairs.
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
    affordance = to(batch["affordance"]).repeat_interleave(p, dim=0)
    output = model(img, points, sub_box, obj_box)
    terms = iag_loss(output, labels, affordance, tuple(loss_weights))
    total = terms.total * p
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    values = torch.stack([total.detach(), terms.heatmap.detach() * p, terms.ce.detach() * p, terms.kl.detach() * p])
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(values)  # log the mean over processes
        values /= dist.get_world_size()
    loss, heatmap, ce, kl = values.tolist()
    return {"loss": loss, "heatmap": heatmap, "ce": ce, "kl": kl}
