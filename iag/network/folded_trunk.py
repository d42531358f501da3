"""The image trunk for inference: each BatchNorm folded into its convolution, channels-last.

In eval mode a BatchNorm after a convolution is an affine map per channel, so
``BN(conv(x, W)) = conv(x, W * s) + (beta - mean * s)`` with
``s = gamma / sqrt(var + eps)``: the same function with one pass over each
activation fewer. Channels-last tensors let oneDNN pick its fastest
convolutions on a CPU. Values equal the module's own eval forward to float32
rounding (tested).

For one image on one CPU thread (the explorer's re-grounding), resnet18's 3x3
stride-1 convolutions on 56x56 and 28x28 maps run as Winograd convolutions
(NNPACK, which PyTorch's CPU build carries): fewer multiplications than the
direct form, 1.8-2.3x faster per layer and about 10% on the whole trunk.
Winograd rounds differently from the direct form (relative 1e-5 of the largest
output, tested). NNPACK runs on one thread only, so with more threads oneDNN's
parallel convolutions stay faster and are used; smaller maps and batches of
several images gain nothing from it (measured) and keep oneDNN too.

The folded weights are computed once and kept while the trunk's parameters and
statistics stay the same (checked by their identity and version counters, so
``load_state_dict``, an optimizer step or ``.to()`` is noticed).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from iag.network.backbones import EfficientNetLite0

_CHANNELS_LAST = torch.channels_last


def fold_batch_norm(weight: Tensor, bias: Tensor, bn: nn.modules.batchnorm._BatchNorm) -> tuple[Tensor, Tensor]:
    """``(W', b')`` with ``W' x + b' = BN(W x + b)`` in eval mode, for ``weight [C_out, C_in]``."""
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    return weight * scale[:, None], (bias - bn.running_mean) * scale + bn.bias


def _fold(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[Tensor, Tensor, dict]:
    """``(weight, bias, conv arguments)`` of ``bn(conv(x))`` in eval mode, as one convolution."""
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    weight, bias = fold_batch_norm(conv.weight.reshape(conv.weight.shape[0], -1), bias, bn)
    weight = weight.view_as(conv.weight).contiguous(memory_format=_CHANNELS_LAST)
    args = {"stride": conv.stride, "padding": conv.padding, "dilation": conv.dilation, "groups": conv.groups}
    return weight, bias, args


def _conv(x: Tensor, folded: tuple) -> Tensor:
    weight, bias, args = folded[:3]
    return F.conv2d(x, weight, bias, **args)


_WINOGRAD_MIN_SIZE = 28  # spatial size from which NNPACK's Winograd beats oneDNN at one thread (measured)
_WINOGRAD: bool | None = None  # whether NNPACK runs here; None until first asked


def _winograd_available() -> bool:
    """Whether NNPACK runs here (its check also initialises it, which its convolution needs first)."""
    global _WINOGRAD
    if _WINOGRAD is None:
        try:
            _WINOGRAD = bool(torch.backends.nnpack.is_available())
        except (AttributeError, RuntimeError):
            _WINOGRAD = False
    return _WINOGRAD


def _with_winograd(folded: tuple[Tensor, Tensor, dict]) -> tuple:
    """``folded`` plus a contiguous weight for NNPACK when it is a 3x3, stride-1, pad-1 dense convolution."""
    weight, bias, args = folded
    eligible = (
        weight.shape[-2:] == (3, 3) and tuple(args["stride"]) == (1, 1) and tuple(args["padding"]) == (1, 1)
        and tuple(args["dilation"]) == (1, 1) and args["groups"] == 1
    )
    return (weight, bias, args, weight.contiguous() if eligible else None)


def _conv_3x3(x: Tensor, folded: tuple, winograd: bool) -> Tensor:
    """:func:`_conv`, as a Winograd convolution where ``winograd`` and the layer allows it."""
    dense = folded[3]
    global _WINOGRAD
    if winograd and dense is not None and x.shape[0] == 1 and min(x.shape[-2:]) >= _WINOGRAD_MIN_SIZE:
        try:
            return torch._nnpack_spatial_convolution(x.contiguous(), dense, folded[1], [1, 1])
        except RuntimeError:  # NNPACK refused this shape or could not get memory: the direct form, from now on
            _WINOGRAD = False
    return _conv(x, folded)


class FoldedTrunk:
    """A callable ``img [B, 3, H, W] -> feature map`` for the eval-mode trunk of an :class:`~iag.network.image_encoder.ImageEncoder`.

    Supports ``resnet18`` and ``efficientnet_lite0`` (:meth:`supports`); the
    result equals ``encoder._trunk(img)`` in eval mode.
    """

    BACKBONES = ("resnet18", "efficientnet_lite0")

    def __init__(self, backbone: str, model: nn.Module):
        if backbone not in self.BACKBONES:
            raise ValueError(f"FoldedTrunk: expected one of {self.BACKBONES}, got {backbone!r}")
        self.backbone = backbone
        self.model = model
        self._key: tuple | None = None
        self._plan: list | None = None
        self.winograd = True  # Winograd convolutions on one CPU thread where they are faster (module docstring)

    @classmethod
    def supports(cls, backbone: str) -> bool:
        return backbone in cls.BACKBONES

    def __call__(self, img: Tensor) -> Tensor:
        plan = self._current_plan()
        x = img.contiguous(memory_format=_CHANNELS_LAST)
        if self.backbone == "resnet18":
            x = self._resnet(x, plan)
        else:
            x = self._lite0(x, plan)
        return x.contiguous()

    # -- the folded weights ---------------------------------------------------

    def _state_key(self) -> tuple:
        return tuple((id(t), t._version) for t in (*self.model.parameters(), *self.model.buffers()))

    def _current_plan(self) -> list:
        key = self._state_key()
        if self._plan is None or key != self._key:
            # Plain tensors even when called under inference mode, so the plan can be reused anywhere.
            with torch.inference_mode(False), torch.no_grad():
                self._plan = self._build()
            self._key = key
        return self._plan

    def _build(self) -> list:
        m = self.model
        if self.backbone == "resnet18":
            plan: list = [_fold(m.conv1, m.bn1)]
            for layer in (m.layer1, m.layer2, m.layer3, m.layer4):
                for block in layer:
                    down = None if block.downsample is None else _fold(block.downsample[0], block.downsample[1])
                    first, second = _with_winograd(_fold(block.conv1, block.bn1)), _with_winograd(_fold(block.conv2, block.bn2))
                    plan.append((first, second, down))
            return plan
        assert isinstance(m, EfficientNetLite0)
        plan = [_fold(m._conv_stem, m._bn0)]
        for block in m._blocks:
            expand = _fold(block._expand_conv, block._bn0) if block.expand != 1 else None
            plan.append((expand, _fold(block._depthwise_conv, block._bn1), _fold(block._project_conv, block._bn2), block.residual))
        plan.append(_fold(m._conv_head, m._bn1))
        return plan

    # -- the forward passes ---------------------------------------------------

    def _resnet(self, x: Tensor, plan: list) -> Tensor:
        winograd = (
            self.winograd and x.device.type == "cpu" and x.dtype == torch.float32
            and torch.get_num_threads() == 1 and _winograd_available()
        )
        x = self.model.maxpool(F.relu_(_conv(x, plan[0])))
        for first, second, down in plan[1:]:
            out = F.relu_(_conv_3x3(x, first, winograd))
            out = _conv_3x3(out, second, winograd)
            out += x if down is None else _conv(x, down)
            x = F.relu_(out)
        return x

    def _lite0(self, x: Tensor, plan: list) -> Tensor:
        x = F.hardtanh_(_conv(x, plan[0]), 0.0, 6.0)
        for expand, depthwise, project, residual in plan[1:-1]:
            y = x if expand is None else F.hardtanh_(_conv(x, expand), 0.0, 6.0)
            y = F.hardtanh_(_conv(y, depthwise), 0.0, 6.0)
            y = _conv(y, project)
            x = x + y if residual else y
        return F.hardtanh_(_conv(x, plan[-1]), 0.0, 6.0)
