"""Shared MLP layers with BatchNorm, channels last: the kernels the point branch and the decoder run.

In eval mode each BatchNorm is folded into the layer before it. Every matrix product over rows is
one :func:`row_product` (oneDNN's inner product on a CPU).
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
    """``x @ weight.T + bias`` over the last axis of ``x [..., Cin]``, as one :func:`row_product`."""
    out = row_product(x.reshape(-1, x.shape[-1]), weight, bias)
    return out.view(*x.shape[:-1], weight.shape[0])


class RowLinear(nn.Linear):
    """``nn.Linear`` (the same parameters and state-dict keys) whose product is one :func:`row_product`.

    ``nn.Linear`` runs MKL's product, at half oneDNN's speed on this project's AMD machines
    (docs/benchmarks.md).
    """

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        return affine(x, self.weight, self.bias)


def row_product(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``x [M, K] @ weight.T + bias`` (``weight [N, K]``, ``bias [N]`` or None): a new ``[M, N]`` tensor.

    The products of the point branch and the decoder: thousands of rows, 3 to 768 channels. On a
    CPU in float32 they run as oneDNN's inner product, whose kernels use the CPU's widest vectors;
    the BLAS behind ``torch.mm`` (MKL) runs its AVX2 code on AMD processors, half the speed of
    oneDNN's on one with AVX-512 (docs/benchmarks.md). Elsewhere (CUDA, float64) it is
    ``torch.addmm``. Differentiable: the input gradient is a row product too, the weight gradient
    :func:`row_weight_gradient`.
    """
    if not _onednn(x):
        return x @ weight.t() if bias is None else torch.addmm(bias, x, weight.t())
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (x, weight, bias)):
        return _RowProduct.apply(x, weight, bias)
    return _onednn_product(x, weight, bias)


def row_weight_gradient(grad: Tensor, x: Tensor) -> Tensor:
    """``grad.T @ x`` ``[N, K]`` of ``grad [M, N]`` and ``x [M, K]``: the weight gradient of a :func:`row_product`.

    A sum over the rows, which oneDNN's inner product cannot take from row-major operands without
    transposing them; on a CPU in float32 it is oneDNN's weight gradient of the 1x1 convolution over
    the rows as the pixels of a channels-last image, ``_IMAGE_WIDTH`` pixels a line (no copy; the
    rows left over, fewer than a line, as a second image). On the grouped MLPs' shapes that measured
    1.4 to 2 times as fast as MKL's product, and ten times on narrow ``x`` (K = 3 or 6); the rows as
    one column of pixels were 1.15 to 1.5 times slower than as lines of 128 on 96 channels and more
    (docs/benchmarks.md). Elsewhere ``torch.mm``.
    """
    if not _onednn(x):
        return grad.t() @ x
    grad, x = grad.contiguous(), x.contiguous()
    weight = x.new_empty(grad.shape[1], x.shape[1], 1, 1)  # only its shape is read
    rows = x.shape[0]
    whole = rows - rows % _IMAGE_WIDTH
    total = None
    for part, width in ((slice(0, whole), _IMAGE_WIDTH), (slice(whole, rows), 1)):
        if part.stop > part.start:
            _, grad_weight, _ = torch.ops.aten.convolution_backward(
                _as_pixels(grad[part], width), _as_pixels(x[part], width), weight, None,
                [1, 1], [0, 0], [1, 1], False, [0, 0], 1, [False, True, False])
            total = grad_weight if total is None else total.add_(grad_weight)
    return total.view(grad.shape[1], x.shape[1])


# Pixels a line when rows are seen as an image (row_weight_gradient).
_IMAGE_WIDTH = 128


def _as_pixels(rows: Tensor, width: int) -> Tensor:
    """Contiguous ``rows [M, C]`` as a ``[1, C, M / width, width]`` channels-last image (a view)."""
    return rows.view(1, rows.shape[0] // width, width, rows.shape[1]).permute(0, 3, 1, 2)


def _onednn(x: Tensor) -> bool:
    return (x.shape[0] > 0 and x.device.type == "cpu" and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and torch.backends.mkldnn.enabled)


def _onednn_product(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    return torch.ops.mkldnn._linear_pointwise(x.contiguous(), weight.contiguous(), bias, "none", [], "")


class _RowProduct(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias):  # noqa: D102
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return _onednn_product(x, weight, bias)

    @staticmethod
    def backward(ctx, grad):  # noqa: D102
        x, weight = ctx.saved_tensors
        grad = grad.contiguous()
        grad_x = _onednn_product(grad, weight.t(), None) if ctx.needs_input_grad[0] else None
        grad_weight = row_weight_gradient(grad, x) if ctx.needs_input_grad[1] else None
        grad_bias = grad.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return grad_x, grad_weight, grad_bias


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
