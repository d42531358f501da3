"""What trains when only the heads do, and what the affordance head reads while it trains.

The network's modules compute; these decide, for a training run, which of them learn:
:func:`set_head_only` freezes every weight but the named heads', and :func:`run_at_inference_except`
keeps every other module as at inference (batch-norm statistics kept, no MixStyle) whenever the model trains,
so the heatmaps cannot change. :func:`attach_head_image_swap` has the affordance head read, now and then, the
image half of another pair, so that it learns to classify from the point half, which the heatmap reads too.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from iag.errors import InputError
from iag.network.model import IAG

__all__ = ["set_head_only", "run_at_inference_except", "attach_head_image_swap", "swap_rows"]


def set_head_only(model: IAG, heads: tuple[str, ...] = ("decoder.cls_head",)) -> None:
    """Train ``heads`` alone (the affordance head, ``decoder.cls_head``, and/or the object head,
    ``object_head``): every other weight frozen and, if the model is training, every other module put as at
    inference (:func:`run_at_inference_except`; the training loop does it again after each ``train()``)."""
    for head in heads:
        try:
            model.get_submodule(head)
        except AttributeError:
            raise InputError(f"head_only: the model has no {head} (an object head needs object_gate)") from None
    for name, parameter in model.named_parameters():
        parameter.requires_grad_(name.startswith(tuple(f"{head}." for head in heads)))
    if model.training:
        run_at_inference_except(model, heads)


def run_at_inference_except(model: IAG, heads: tuple[str, ...]) -> None:
    """In a training model, every module but ``heads`` (and what they hold) put in eval mode."""
    for module in model.children():
        module.eval()
    for name in heads:
        model.get_submodule(name).train()


def swap_rows(x: Tensor, p: float) -> Tensor:
    """``x [B, C]`` with each row, with probability ``p``, replaced by the row a random permutation
    gives it (detached: no gradient flows back into the row it came from)."""
    chosen = torch.rand(x.shape[0], device=x.device) < p
    permuted = x[torch.randperm(x.shape[0], device=x.device)].detach()
    return torch.where(chosen[:, None], permuted, x)


def attach_head_image_swap(model: IAG, p: float) -> RemovableHandle:
    """While the affordance head trains, each pair's image half ``g_i`` of its input ``concat(g_p, g_i)`` is,
    with probability ``p``, another pair's of the batch (:func:`swap_rows`); at inference it never is.
    Returns the hook's handle (``handle.remove()`` takes it off)."""
    head = model.decoder.cls_head

    def swap_image_half(module: nn.Module, args: tuple[Tensor]) -> tuple[Tensor] | None:
        if not module.training:
            return None
        (x,) = args
        c = x.shape[1] // 2
        return (torch.cat([x[:, :c], swap_rows(x[:, c:], p)], dim=1),)

    return head.register_forward_pre_hook(swap_image_half)
