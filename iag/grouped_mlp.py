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


def _relu_bn(x: Tensor, mean: Tensor, invstd: Tensor, gamma: Tensor, beta: Tensor, *, out: Tensor | None = None) -> Tensor:
    """ReLU(BN(x)) with given batch statistics (the backward pass's recomputation), into ``out`` if given."""
    scale = gamma * invstd
    return torch.addcmul(beta - mean * scale, x, scale, out=out).relu_()


def _batch_norm_into(x: Tensor, gamma: Tensor, beta: Tensor, running_mean, running_var, momentum: float, eps: float):
    """``torch.native_batch_norm`` in training mode, writing over ``x`` (fresh memory costs page faults)."""
    mean, invstd = x.new_empty(x.shape[-1]), x.new_empty(x.shape[-1])
    return torch.ops.aten.native_batch_norm.out(x, gamma, beta, running_mean, running_var, True, momentum, eps,
                                                out=x, save_mean=mean, save_invstd=invstd)


def _batch_statistics(x: Tensor, running_mean, running_var, momentum: float, eps: float, shift: Tensor | None):
    """Batch mean and 1/sqrt(var + eps) of ``x [M, C]``, and the running statistics moved, as BatchNorm would.

    A block of rows at a time through ``native_batch_norm`` into one small scratch tensor (nothing of
    the size of ``x`` is written), the blocks' figures merged in float64. ``shift`` is a bias the
    statistics leave out but the running mean includes.
    """
    rows, channels = x.shape
    block = min(rows, _BLOCK_ROWS)
    scratch = x.new_empty(block, channels)
    part_mean, part_invstd = x.new_empty(channels), x.new_empty(channels)
    means, variances, counts = [], [], []
    for first in range(0, rows, block):
        part = x[first : first + block]
        torch.ops.aten.native_batch_norm.out(part, None, None, None, None, True, 0.0, eps,
                                             out=scratch[: part.shape[0]], save_mean=part_mean, save_invstd=part_invstd)
        means.append(part_mean.to(torch.float64, copy=True))  # (a copy: the next block writes over part_mean)
        variances.append(part_invstd.to(torch.float64).pow(-2) - eps)
        counts.append(part.shape[0])
    weight = torch.tensor(counts, dtype=torch.float64, device=x.device)[:, None] / rows
    mean = (weight * torch.stack(means)).sum(0)
    var = (weight * (torch.stack(variances) + (torch.stack(means) - mean) ** 2)).sum(0).clamp_min(0.0)
    if running_mean is not None:
        moved = mean if shift is None else mean + shift.double()
        running_mean.mul_(1 - momentum).add_(moved.to(running_mean.dtype), alpha=momentum)
        unbiased = var * rows / max(rows - 1, 1)
        running_var.mul_(1 - momentum).add_(unbiased.to(running_var.dtype), alpha=momentum)
    return mean.to(x.dtype), torch.rsqrt(var + eps).to(x.dtype)


def _batch_norm_backward_into(grad: Tensor, x: Tensor, gamma: Tensor, mean: Tensor, invstd: Tensor, eps: float):
    """``(grad_input, grad_gamma, grad_beta)`` of a training-mode BatchNorm, the first written over ``grad``."""
    return torch.ops.aten.native_batch_norm_backward.out(
        grad, x, gamma, None, None, mean, invstd, True, eps, [True, True, True],
        out0=grad, out1=gamma.new_empty(gamma.shape), out2=gamma.new_empty(gamma.shape),
    )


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
            if layer < layers - 1:  # in place: this input is recomputed in the backward pass
                y, mean, invstd = _batch_norm_into(x, gamma, beta, running_mean, running_var, momentum, eps)
                if layer > 0 and running_mean is not None:
                    running_mean.add_(bias.detach(), alpha=momentum)
                stats.append((mean, invstd))
                y = y.relu_()
            else:
                mean, invstd = _batch_statistics(x, running_mean, running_var, momentum, eps,
                                                 bias.detach() if layer > 0 else None)
                stats.append((mean, invstd))
        # The max of the last BatchNorm's output, taken on its input (an increasing map per channel where
        # gamma >= 0, a decreasing one elsewhere): the output itself is never written out whole.
        grouped = x.view(batch, centres, k, -1)
        x_top, where = grouped.max(dim=2)
        negative = gamma < 0
        if bool(negative.any()):
            low, low_where = grouped.min(dim=2)
            x_top, where = torch.where(negative, low, x_top), torch.where(negative, low_where, where)
        del grouped, x
        top = torch.addcmul(beta - mean * gamma * invstd, x_top, gamma * invstd)
        out = top.relu()
        ctx.layers = layers
        ctx.eps = [b[3] for b in buffers]
        ctx.shape = (batch, centres, k)
        ctx.points = per_point.shape[1]
        ctx.save_for_backward(per_point, per_centre, rows, where, top, x_top, *kept, *(t for s in stats for t in s), *params)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):  # noqa: D102
        layers = ctx.layers
        saved = ctx.saved_tensors
        per_point, per_centre, rows, where, top, x_top = saved[:6]
        extra = 1 if layers > 1 else 0
        kept = list(saved[6 : 6 + extra])
        flat_stats = saved[6 + extra : 6 + extra + 2 * layers]
        stats = [(flat_stats[2 * i], flat_stats[2 * i + 1]) for i in range(layers)]
        params = saved[6 + extra + 2 * layers:]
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
                if layer == upto:
                    return x, _relu_bn(x, l_mean, l_invstd, norms[2 * layer], norms[2 * layer + 1])
                y = _relu_bn(x, l_mean, l_invstd, norms[2 * layer], norms[2 * layer + 1], out=x)  # x is not needed again
                x = y @ weights[2 * layer].t()
            raise AssertionError("unreachable")

        # The last BatchNorm: its output gradient lives only at the max (and where the ReLU passed it).
        gamma = norms[-2]
        mean, invstd = stats[-1]
        g_top = grad_out * (top > 0)  # [B, S, C]
        last_input = kept[-1] if layers > 1 else _first_pre(per_point, per_centre, rows, ctx.shape)
        channels = last_input.shape[-1]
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
            grad_x, grad_gamma, grad_beta = _batch_norm_backward_into(grad_z, below, b_gamma, b_mean, b_invstd, ctx.eps[layers - 2])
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
            grad_x, grad_gamma, grad_beta = _batch_norm_backward_into(grad_z, below, b_gamma, b_mean, b_invstd, ctx.eps[layer - 1])
            del grad_z, below
            grads_n[2 * (layer - 1)], grads_n[2 * (layer - 1) + 1] = grad_gamma, grad_beta

        grad_point = torch.zeros(per_point.shape[0] * ctx.points, grad_x.shape[-1], dtype=grad_x.dtype, device=grad_x.device)
        grad_point.index_add_(0, rows, grad_x)
        grad_centre = grad_x.view(batch, centres, k, -1).sum(dim=2).neg_()
        return (grad_point.view_as(per_point), grad_centre, None, None, *grads_w, *grads_n)
