"""Training losses of IAG: heatmap focal + dice, affordance cross-entropy, KL.

Formulas as the published training used them (PIAD reference, "Losses"):

- focal (``alpha = 0.25``, ``gamma = 2``), averaged over batch and points:
  ``-(1 - alpha) p^2 (1 - t) log(1 - p + 1e-6) - alpha (1 - p)^2 t log(p + 1e-6)``
- dice, averaged over the batch: ``1.5 - dice_pos - dice_neg`` with
  ``dice_pos = (sum p t + 1e-6) / (sum (p + t) + 1e-6)`` and
  ``dice_neg = (sum (1-p)(1-t) + 1e-6) / (sum (2 - p - t) + 1e-6)`` (sums over points)
- ``KL(softmax(flatten(F_ia)) || softmax(flatten(I_align)))`` per sample, batch mean
- total ``= 1.0 * heatmap + 0.3 * CE + 0.5 * KL``

In training each image is paired with several clouds; the caller sums the
:func:`iag_loss` totals of those pairs before the backward pass.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from iag.errors import InputError

FOCAL_ALPHA = 0.25
FOCAL_GAMMA = 2
LOG_EPS = 1e-6  # inside the focal logs, as the published training
DICE_EPS = 1e-6
DEFAULT_WEIGHTS = (1.0, 0.3, 0.5)  # heatmap, CE, KL


class LossTerms(NamedTuple):
    """Weighted total and its unweighted parts, each a scalar tensor."""

    total: torch.Tensor
    heatmap: torch.Tensor
    ce: torch.Tensor
    kl: torch.Tensor


def _check_heatmaps(p: torch.Tensor, t: torch.Tensor) -> None:
    if p.dim() != 2 or p.shape != t.shape:
        raise InputError(f"heatmap loss: prediction and target must both be [B, N], got {list(p.shape)} and {list(t.shape)}")


def focal_loss(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Focal term, mean over batch and points.

    Args:
        p: ``[B, N]`` predicted heatmap in (0, 1).
        t: ``[B, N]`` soft ground truth in [0, 1].

    Returns:
        Scalar tensor.
    """
    _check_heatmaps(p, t)
    negative = -(1 - FOCAL_ALPHA) * p.pow(FOCAL_GAMMA) * (1 - t) * torch.log(1 - p + LOG_EPS)
    positive = -FOCAL_ALPHA * (1 - p).pow(FOCAL_GAMMA) * t * torch.log(p + LOG_EPS)
    return (negative + positive).mean()


def dice_loss(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Dice term ``1.5 - dice_pos - dice_neg``, mean over the batch.

    Args:
        p: ``[B, N]`` predicted heatmap in (0, 1).
        t: ``[B, N]`` soft ground truth in [0, 1].

    Returns:
        Scalar tensor.
    """
    _check_heatmaps(p, t)
    dice_pos = ((p * t).sum(1) + DICE_EPS) / ((p + t).sum(1) + DICE_EPS)
    dice_neg = (((1 - p) * (1 - t)).sum(1) + DICE_EPS) / ((2 - p - t).sum(1) + DICE_EPS)
    return (1.5 - dice_pos - dice_neg).mean()


def heatmap_loss(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Focal plus dice loss of a predicted heatmap.

    Args:
        p: ``[B, N]`` predicted heatmap in (0, 1).
        t: ``[B, N]`` soft ground truth in [0, 1].

    Returns:
        Scalar tensor ``focal_loss(p, t) + dice_loss(p, t)``.
    """
    return focal_loss(p, t) + dice_loss(p, t)


def kl_loss(f_ia: torch.Tensor, i_align: torch.Tensor) -> torch.Tensor:
    """``KL(softmax(flatten(F_ia)) || softmax(flatten(I_align)))``, batch mean.

    Each sample's ``C x 16`` values form one distribution. Computed from
    log-softmaxes, so large features do not overflow.

    Args:
        f_ia: ``[B, C, 16]`` ARM output, image part (``F_ia``).
        i_align: ``[B, C, 16]`` JRA output, image part (``I_align``).

    Returns:
        Scalar tensor.
    """
    if f_ia.dim() < 2 or f_ia.shape != i_align.shape:
        raise InputError(f"kl loss: f_ia and i_align must have the same shape [B, C, 16], got {list(f_ia.shape)} and {list(i_align.shape)}")
    batch = f_ia.shape[0]
    log_p = F.log_softmax(f_ia.reshape(batch, -1), dim=-1)
    log_q = F.log_softmax(i_align.reshape(batch, -1), dim=-1)
    return (log_p.exp() * (log_p - log_q)).sum(-1).mean()


def iag_loss(
    output,
    target_heatmap: torch.Tensor,
    affordance_index: torch.Tensor,
    weights: tuple[float, float, float] = DEFAULT_WEIGHTS,
) -> LossTerms:
    """The weighted training loss of one batch of (image, cloud) pairs.

    Args:
        output: the model's output (``IAGOutput``) with ``heatmap [B, N]``,
            ``logits [B, 17]``, ``f_ia [B, C, 16]`` and ``i_align [B, C, 16]``.
        target_heatmap: ``[B, N]`` soft ground truth of the image's affordance.
        affordance_index: ``[B]`` long, the image's affordance index.
        weights: weights of the heatmap, CE and KL terms.

    Returns:
        :class:`LossTerms` ``(total, heatmap, ce, kl)``; the parts unweighted.
    """
    if len(weights) != 3:
        raise InputError(f"weights: expected (heatmap, ce, kl), got {weights!r}")
    logits = output.logits
    affordance_index = torch.as_tensor(affordance_index, device=logits.device).long().reshape(-1)
    if logits.dim() != 2 or affordance_index.shape[0] != logits.shape[0]:
        raise InputError(f"affordance_index: expected one index per row of logits {list(logits.shape)}, got {affordance_index.shape[0]}")
    if affordance_index.numel() and (affordance_index.min() < 0 or affordance_index.max() >= logits.shape[1]):
        raise InputError(f"affordance_index: values must lie in [0, {logits.shape[1] - 1}]")
    heatmap = heatmap_loss(output.heatmap, target_heatmap.to(output.heatmap.dtype))
    ce = F.cross_entropy(logits, affordance_index)
    kl = kl_loss(output.f_ia, output.i_align)
    w_heatmap, w_ce, w_kl = weights
    total = w_heatmap * heatmap + w_ce * ce + w_kl * kl
    return LossTerms(total=total, heatmap=heatmap, ce=ce, kl=kl)
