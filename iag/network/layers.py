"""Shared MLP layers with BatchNorm, channels last: the kernels the point branch and the decoder run.

In eval mode each BatchNorm is folded into the layer before it, and a matrix product over many
rows runs as a oneDNN 1x1 convolution.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from iag.network.folded_trunk import fold_batch_norm


def layer_weights(conv: nn.Module, bn: nn.modules.batchnorm._BatchNorm, fold: bool) -> tuple[Tensor, Tensor]:
    """``(W [Cout, Cin], b [Cout])`` of a 1x1 conv, with ``bn`` folded in when ``fold``."""
    weight = conv.weight.reshape(conv.weight.shape[0], -1)
    bias = conv.bias
    if not fold:
        return weight, bias
    if torch.is_grad_enabled():
        return fold_batch_norm(weight, bias, bn)
    # Inference: fold once and keep it on the conv while its tensors are unchanged (identity and version).
    tensors = (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
    key = tuple((id(t), t._version) for t in tensors)
    kept = getattr(conv, "_iag_folded", None)
    if kept is None or kept[0] != key:
        with torch.inference_mode(False), torch.no_grad():
            kept = (key, *fold_batch_norm(weight, bias, bn))
        conv._iag_folded = kept
    return kept[1], kept[2]


def _batch_norm_last(x: Tensor, bn: nn.modules.batchnorm._BatchNorm) -> Tensor:
    """Training-mode BatchNorm over every dimension but the last (the channels)."""
    shape = x.shape
    if bn.training and bn.track_running_stats:
        bn.num_batches_tracked.add_(1)
    out = F.batch_norm(
        x.reshape(-1, shape[-1]), bn.running_mean, bn.running_var, bn.weight, bn.bias,
        True, bn.momentum if bn.momentum is not None else 0.1, bn.eps,
    )
    return out.reshape(shape)


def finish_layer(pre: Tensor, bn: nn.modules.batchnorm._BatchNorm, folded: bool) -> Tensor:
    """ReLU(BN(pre)) where ``pre`` already holds the layer's affine output."""
    if not folded:
        pre = _batch_norm_last(pre, bn)
    return F.relu(pre, inplace=True) if not pre.requires_grad else F.relu(pre)


def affine(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``x @ weight.T + bias`` over the last axis of ``x [..., Cin]``, as one matrix product."""
    flat = x.reshape(-1, x.shape[-1])
    if _as_pointwise_conv(flat):
        out = pointwise_conv_rows(flat, weight, bias)
    else:
        out = flat @ weight.t() if bias is None else torch.addmm(bias, flat, weight.t())
    return out.view(*x.shape[:-1], weight.shape[0])


# Rows from which inference runs a matrix product as a oneDNN 1x1 convolution.
_POINTWISE_CONV_ROWS = 256


def _as_pointwise_conv(flat: Tensor) -> bool:
    """Whether :func:`pointwise_conv_rows` should run this product (inference, CPU, several threads).

    At one thread PyTorch runs a batch-1 1x1 convolution as its own GEMM, not oneDNN's: no gain there.
    """
    return (flat.device.type == "cpu" and flat.dtype == torch.float32 and not torch.is_grad_enabled()
            and flat.shape[0] >= _POINTWISE_CONV_ROWS and flat.is_contiguous() and torch.get_num_threads() > 1
            and torch.backends.mkldnn.is_available())


def pointwise_conv_rows(flat: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``flat [M, Cin] @ weight.T + bias`` as a 1x1 convolution over ``M`` channels-last pixels.

    The same arithmetic as the matrix product; on a CPU oneDNN's 1x1 convolution runs these
    narrow products (64 to 512 channels, thousands of rows) 15 to 50% faster than MKL's
    GEMM at two threads. The rows are viewed as the pixels
    of a ``[1, Cin, 1, M]`` channels-last image, and the output, channels-last too, is the
    ``[M, Cout]`` result without a copy.
    """
    rows, channels = flat.shape
    image = flat.view(1, 1, rows, channels).permute(0, 3, 1, 2)
    out = F.conv2d(image, weight.reshape(weight.shape[0], channels, 1, 1), bias)
    return out.permute(0, 2, 3, 1).reshape(rows, weight.shape[0])


def mlp_rest(x: Tensor, convs: Sequence[nn.Module], bns: Sequence[nn.Module], folded: bool) -> Tensor:
    """Apply the layers after the first: each Conv(1x1) -> BN -> ReLU, channels last."""
    for conv, bn in zip(convs, bns):
        weight, bias = layer_weights(conv, bn, folded)
        x = finish_layer(affine(x, weight, bias), bn, folded)
    return x


def conv_bn_relu_last(seq: nn.Sequential, x: Tensor) -> Tensor:
    """``seq`` (Conv1d 1x1 -> BatchNorm1d -> ReLU, repeated) on ``x [B, L, C]``, channels last, BN folded.

    The eval-mode shortcut for :class:`JointRegionAlignment` and
    :class:`AffordanceRevealedModule`: one matrix product per layer instead of
    a convolution and a separate normalisation pass.
    """
    layers = list(seq)
    return mlp_rest(x, layers[0::3], layers[1::3], folded=True)


def mlp_rest_max(x: Tensor, convs: Sequence[nn.Module], bns: Sequence[nn.Module], folded: bool) -> Tensor:
    """:func:`mlp_rest` then the max over the neighbour axis 2 of ``x [B, S, K, C]``.

    With BatchNorm folded, max_k ReLU(W x_k + b) = ReLU(max_k (W x_k) + b): the
    last layer's bias and ReLU then run on ``[B, S, C]`` instead of ``[B, S, K, C]``.
    """
    if not folded or not convs:
        return mlp_rest(x, convs, bns, folded).amax(dim=2)
    x = mlp_rest(x, convs[:-1], bns[:-1], folded)
    weight, bias = layer_weights(convs[-1], bns[-1], folded)
    return F.relu(affine(x, weight, None).amax(dim=2) + bias)
