"""A set-abstraction level's grouped MLP in training mode, as one autograd function.

In training the grouped tensors of PointNet++ (``[B, S, K, C]``: centres x
neighbours x channels) are the network's largest by far; plain autograd keeps
every layer's input, its BatchNorm output and its ReLU output, and the backward
of ``amax`` over the neighbours builds a mask as large again. This function
computes the same thing,

    max_k ReLU(BN_L(W_L ... ReLU(BN_1(P[group] - Q)) ...)),

with batch-statistics BatchNorms, but keeps only the last layer's
pre-BatchNorm input and, for the max, where it was taken. The backward pass
recomputes the layers before the last from ``P`` (a gather, the ReLUs and the
matrix products but the last), and takes the last BatchNorm's backward in closed form:
its output gradient is non-zero only at the max, so the dense gradient is an
affine function of the layer's input plus a scatter of ``B x S x C`` values.
The running statistics are updated as ``F.batch_norm`` updates them. The
biases of layers 2..L, which such a BatchNorm cancels, are left out of the
arithmetic; their gradient is exactly zero (plain autograd gives rounding
noise around zero).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable


# Rows (centre x neighbour pairs) per block of the backward pass's last two layers.
_BLOCK_ROWS = 1 << 15


def grouped_mlp_max(
    per_point: Tensor,
    per_centre: Tensor,
    group: Tensor,
    convs: Sequence[nn.Module],
    bns: Sequence[nn.modules.batchnorm._BatchNorm],
) -> Tensor:
    """``max_k`` of the shared MLP over each centre's neighbours, training mode.

    Args:
        per_point: ``[B, N, C1]`` first-layer contribution of each point.
        per_centre: ``[B, S, C1]`` first-layer contribution of each centre, subtracted
            (the first layer's bias included, with its sign).
        group: ``[B, S, K]`` neighbour indices into the N points.
        convs: the 1x1 convolutions of layers 2..L (``len(bns) - 1`` of them).
        bns: the L BatchNorms, in training mode; their running statistics are updated.

    Returns:
        ``[B, S, C_L]``.
    """
    if len(convs) != len(bns) - 1:
        raise ValueError(f"grouped_mlp_max: {len(bns)} BatchNorms need {len(bns) - 1} convolutions, got {len(convs)}")
    params: list[Tensor] = []
    for conv in convs:
        params += [conv.weight.reshape(conv.weight.shape[0], -1), conv.bias]
    for bn in bns:
        params += [bn.weight, bn.bias]
        if bn.num_batches_tracked is not None:
            bn.num_batches_tracked.add_(1)
    buffers = [(bn.running_mean, bn.running_var, 0.1 if bn.momentum is None else bn.momentum, bn.eps) for bn in bns]
    return _GroupedMlpMax.apply(per_point, per_centre, group, buffers, *params)


def _flat_index(group: Tensor, num_points: int) -> Tensor:
    """``group [B, S, K]`` as rows of the flattened ``[B * N, C]`` points, ``[B * S * K]``."""
    offset = torch.arange(group.shape[0], device=group.device).view(-1, 1, 1) * num_points
    return (group + offset).reshape(-1)


def _first_pre(per_point: Tensor, per_centre: Tensor, rows: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """The first layer's pre-BatchNorm values ``P[group] - Q``, ``[B * S * K, C1]``."""
    batch, centres, k = shape
    channels = per_point.shape[-1]
    picked = per_point.reshape(-1, channels).index_select(0, rows).view(batch, centres, k, channels)
    return picked.sub_(per_centre.unsqueeze(2)).view(-1, channels)


def _relu_bn(x: Tensor, mean: Tensor, invstd: Tensor, gamma: Tensor, beta: Tensor) -> Tensor:
    """ReLU(BN(x)) with given batch statistics (the backward pass's recomputation)."""
    scale = gamma * invstd
    return torch.addcmul(beta - mean * scale, x, scale).relu_()


class _GroupedMlpMax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, per_point, per_centre, group, buffers, *params):  # noqa: D102
        layers = len(buffers)
        weights = params[: 2 * (layers - 1)]
        norms = params[2 * (layers - 1):]
        batch, centres, k = group.shape
        rows = _flat_index(group, per_point.shape[1])
        x = _first_pre(per_point, per_centre, rows, (batch, centres, k))
        stats: list[tuple[Tensor, Tensor]] = []
        kept: list[Tensor] = []
        for layer in range(layers):
            gamma, beta = norms[2 * layer], norms[2 * layer + 1]
            running_mean, running_var, momentum, eps = buffers[layer]
            if layer > 0:
                # A batch-statistics BatchNorm cancels the convolution's bias exactly: it only
                # moves the running mean (below), and its gradient is zero.
                weight, bias = weights[2 * (layer - 1)], weights[2 * (layer - 1) + 1]
                x = y @ weight.t()
                if layer == layers - 1:
                    kept.append(x)  # the rest are recomputed in the backward pass
            y, mean, invstd = torch.native_batch_norm(x, gamma, beta, running_mean, running_var, True, momentum, eps)
            if layer > 0 and running_mean is not None:
                running_mean.add_(bias.detach(), alpha=momentum)
            stats.append((mean, invstd))
            if layer < layers - 1:
                y = y.relu_()
        # ReLU and max commute: the max of the last BatchNorm's output, then ReLU.
        top, where = y.view(batch, centres, k, -1).max(dim=2)
        del y
        out = top.relu()
        ctx.layers = layers
        ctx.eps = [b[3] for b in buffers]
        ctx.shape = (batch, centres, k)
        ctx.points = per_point.shape[1]
        ctx.save_for_backward(per_point, per_centre, rows, where, top, *kept, *(t for s in stats for t in s), *params)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):  # noqa: D102
        layers = ctx.layers
        saved = ctx.saved_tensors
        per_point, per_centre, rows, where, top = saved[:5]
        extra = 1 if layers > 1 else 0
        kept = list(saved[5 : 5 + extra])
        flat_stats = saved[5 + extra : 5 + extra + 2 * layers]
        stats = [(flat_stats[2 * i], flat_stats[2 * i + 1]) for i in range(layers)]
        params = saved[5 + extra + 2 * layers:]
        weights = params[: 2 * (layers - 1)]
        norms = params[2 * (layers - 1):]
        batch, centres, k = ctx.shape
        rows_total = batch * centres * k
        grads_w: list[Tensor | None] = [None] * len(weights)
        grads_n: list[Tensor | None] = [None] * len(norms)

        def recompute(upto: int, *, relu: bool = True) -> tuple[Tensor, Tensor | None]:
            """The input of layer ``upto`` (0-based), and its ReLU output when ``relu``, from the points."""
            x = _first_pre(per_point, per_centre, rows, ctx.shape)
            for layer in range(upto + 1):
                l_mean, l_invstd = stats[layer]
                if layer == upto and not relu:
                    return x, None
                y = _relu_bn(x, l_mean, l_invstd, norms[2 * layer], norms[2 * layer + 1])
                if layer == upto:
                    return x, y
                x = y @ weights[2 * layer].t()
            raise AssertionError("unreachable")

        # The last BatchNorm: its output gradient lives only at the max (and where the ReLU passed it).
        gamma = norms[-2]
        mean, invstd = stats[-1]
        g_top = grad_out * (top > 0)  # [B, S, C]
        last_input = kept[-1] if layers > 1 else _first_pre(per_point, per_centre, rows, ctx.shape)
        channels = last_input.shape[-1]
        x_top = last_input.view(batch, centres, k, channels).gather(2, where.unsqueeze(2)).squeeze(2)
        x_hat_top = (x_top - mean) * invstd
        grad_beta = g_top.sum(dim=(0, 1))
        grad_gamma = (g_top * x_hat_top).sum(dim=(0, 1))
        grads_n[-2], grads_n[-1] = grad_gamma, grad_beta
        scale = gamma * invstd
        # d/dx = scale * (g - mean(g) - x̂ mean(g x̂)), with g sparse: an affine map of x, plus g at the max.
        slope = -scale * invstd * grad_gamma / rows_total
        offset = -scale * grad_beta / rows_total - slope * mean
        at_max = (g_top * scale).reshape(batch * centres, 1, channels)
        where_flat = where.reshape(batch * centres, 1, channels)

        def last_gradient(groups: slice) -> Tensor:
            """The last layer's input gradient for the rows of centre groups ``groups``, ``[n * K, C_L]``."""
            part = torch.addcmul(offset, last_input[groups.start * k : groups.stop * k], slope)
            part.view(-1, k, channels).scatter_add_(1, where_flat[groups], at_max[groups])
            return part

        if layers == 1:
            grad_x = last_gradient(slice(0, batch * centres))
        else:
            # The last two layers a block of centres at a time: the last layer's input gradient and
            # the ReLU output below it never exist whole, only the product that flows on.
            below, _ = recompute(layers - 2, relu=False)
            b_mean, b_invstd = stats[layers - 2]
            b_gamma, b_beta = norms[2 * (layers - 2)], norms[2 * (layers - 2) + 1]
            weight = weights[-2]
            grad_weight = torch.zeros_like(weight)
            grad_z = torch.empty_like(below)
            block = max(1, _BLOCK_ROWS // k)
            for first in range(0, batch * centres, block):
                groups = slice(first, min(first + block, batch * centres))
                rows_of = slice(groups.start * k, groups.stop * k)
                part = last_gradient(groups)
                y = _relu_bn(below[rows_of], b_mean, b_invstd, b_gamma, b_beta)
                grad_weight.addmm_(part.t(), y)
                out = grad_z[rows_of]
                torch.mm(part, weight, out=out)
                torch.ops.aten.threshold_backward.grad_input(out, y, 0, grad_input=out)
            del part, y
            grads_w[-2], grads_w[-1] = grad_weight, torch.zeros_like(weights[-1])
            grad_x, grad_gamma, grad_beta = torch.ops.aten.native_batch_norm_backward(
                grad_z, below, b_gamma, None, None, b_mean, b_invstd, True, ctx.eps[layers - 2], [True, True, True]
            )
            del grad_z, below
            grads_n[2 * (layers - 2)], grads_n[2 * (layers - 2) + 1] = grad_gamma, grad_beta
        del last_input

        for layer in range(layers - 2, 0, -1):
            weight = weights[2 * (layer - 1)]
            below, y = recompute(layer - 1)
            b_mean, b_invstd = stats[layer - 1]
            b_gamma = norms[2 * (layer - 1)]
            grads_w[2 * (layer - 1)] = grad_x.t() @ y
            grads_w[2 * (layer - 1) + 1] = torch.zeros_like(weights[2 * (layer - 1) + 1])
            grad_y = grad_x @ weight
            del grad_x
            # ReLU's backward in place: the gradient is kept where the output is positive.
            grad_z = torch.ops.aten.threshold_backward.grad_input(grad_y, y, 0, grad_input=grad_y)
            del grad_y, y
            grad_x, grad_gamma, grad_beta = torch.ops.aten.native_batch_norm_backward(
                grad_z, below, b_gamma, None, None, b_mean, b_invstd, True, ctx.eps[layer - 1], [True, True, True]
            )
            del grad_z, below
            grads_n[2 * (layer - 1)], grads_n[2 * (layer - 1) + 1] = grad_gamma, grad_beta

        grad_point = torch.zeros(per_point.shape[0] * ctx.points, grad_x.shape[-1], dtype=grad_x.dtype, device=grad_x.device)
        grad_point.index_add_(0, rows, grad_x)
        grad_centre = grad_x.view(batch, centres, k, -1).sum(dim=2).neg_()
        return (grad_point.view_as(per_point), grad_centre, None, None, *grads_w, *grads_n)
