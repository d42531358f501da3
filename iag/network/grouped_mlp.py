"""A set-abstraction level's grouped MLP in training mode, as one autograd function.

In training the grouped tensors of PointNet++ (``[B, S, K, C]``: centres x
neighbours x channels) are the network's largest by far; plain autograd keeps
every layer's input, its BatchNorm output and its ReLU output, and the backward
of ``amax`` over the neighbours builds a mask as large again. This function
computes the same thing,

    max_k ReLU(BN_L(W_L ... ReLU(BN_1(P[group] - Q)) ...)),

with batch-statistics BatchNorms, but keeps only the pre-BatchNorm inputs of
layers 2..L-1 and, for the max, where it was taken. The first layer's input is
a gather, made again when needed. The last layer's input (the widest) is never
kept (1.6 GB less peak in the published network's step): its backward pass reads
the layer below's ReLU(BN), which it computes anyway, and either makes the input
again as a product or, where that costs more, regroups its gradients so that the
input is not needed (:func:`_regroup_last`).

Both passes go over the rows a block of whole centre groups at a time, so that
nothing but a layer's pre-BatchNorm input is ever written out whole; the
gathered first-layer inputs, the ReLU outputs and the gradients of a block live
in a few block-sized buffers that stay in cache. A BatchNorm with batch
statistics needs sums over every row, so each layer is one pass:

- forward, layer l: a block's input from layer l-1 (kept) or from the
  gather, its ReLU(BN), the matrix product into layer l's input, the block's
  share of the batch statistics, and at the last layer the max over the
  neighbours (on the input, with the BatchNorm's sign: its output is never
  written).
- backward: the last BatchNorm in closed form (its output gradient is non-zero
  only at the max, so the gradient of its input x = z Wz^T is an affine map of x
  plus ``B x S x C`` values at the max); the last layer's weight and input
  gradients regrouped from that: products of z with itself (about its mean, so
  that no two large sums cancel: :class:`_CentredGram`) and with
  ``Wz^T diag(slope) W``, two over input x input channels instead of three over
  input x output channels (half the multiply-adds of the published network's last
  layers' backward), and weighted sums over the values at the max; then per layer,
  from the top, a pass that forms each
  block's input gradient from the per-channel sums of the pass before (a
  BatchNorm's backward is ``a g + b x + c`` per channel), the weight gradient,
  and the gradient below with its sums. A block's kept input and its gradient
  are let go as soon as the pass has read them, so the backward pass holds no
  more than the forward pass kept.

ReLU(BN) is one add-and-ReLU pass where every scale is positive (:class:`_ReluBn`),
and a hidden width that is not a multiple of 16 is computed padded with channels
that stay zero (:func:`_pad_channels`).

The kept inputs are lists of block tensors, each the output of one matrix
product (:func:`~iag.network.layers.row_product`: oneDNN's on a CPU, which
writes no given output).

The running statistics are updated as ``F.batch_norm`` updates them. The
biases of layers 2..L, which such a BatchNorm cancels, are left out of the
arithmetic; their gradient is exactly zero (plain autograd gives rounding noise
around zero). Per-channel sums are merged across blocks in float64.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from iag.network.layers import row_product, row_weight_gradient


# Values of the widest layer per block (4 MB of float32): the published network's grouped MLPs run
# fastest at about this size (8192 rows of 128 channels, 4096 of 256, 16 384 of 64). Blocks of 8192
# rows for all took 5% to 8% longer on sa2's second scale and 10% on sa1's first (docs/benchmarks.md).
_BLOCK_ELEMENTS = 1 << 20


def _block_rows(widest: int) -> int:
    """Rows (centre x neighbour pairs) per block when the widest layer has ``widest`` channels."""
    return max(1, _BLOCK_ELEMENTS // widest)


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
        ``[B, S, C_L]``. Its graph can be back-propagated once (the backward pass
        reuses the saved input as scratch).
    """
    if len(convs) != len(bns) - 1:
        raise ValueError(f"grouped_mlp_max: {len(bns)} BatchNorms need {len(bns) - 1} convolutions, got {len(convs)}")
    weights = [conv.weight.reshape(conv.weight.shape[0], -1) for conv in convs]
    biases = [conv.bias for conv in convs]
    gammas, betas = [bn.weight for bn in bns], [bn.bias for bn in bns]
    for layer in range(1, len(bns) - 1):
        _pad_channels(layer, weights, biases, gammas, betas)
    params: list[Tensor] = []
    for weight, bias in zip(weights, biases):
        params += [weight, bias]
    for gamma, beta in zip(gammas, betas):
        params += [gamma, beta]
    for bn in bns:
        if bn.num_batches_tracked is not None:
            bn.num_batches_tracked.add_(1)
    buffers = [(bn.running_mean, bn.running_var, 0.1 if bn.momentum is None else bn.momentum, bn.eps) for bn in bns]
    return _GroupedMlpMax.apply(per_point, per_centre, group, buffers, *params)


def _padded_width(channels: int) -> int:
    """A hidden layer's width as computed: wide ones rounded up to a multiple of 16 (one vector of floats).

    oneDNN's products run a width of 196 (the published sa2 and sa3) slower than one of 208: the
    published sa2's second scale takes 8% less time padded.
    """
    return channels if channels < 64 or channels % 16 == 0 else channels + (-channels) % 16


def _pad_channels(
    layer: int, weights: list[Tensor], biases: list[Tensor], gammas: list[Tensor], betas: list[Tensor]
) -> None:
    """Hidden layer ``layer`` widened to its padded width with channels that are zero throughout.

    Its weight and bias get zero rows, its BatchNorm a scale of one and a shift of zero (a channel
    that is always 0 stays 0 after ReLU(BN)), the next layer's weight zero columns; every gradient
    of the padding is zero and autograd drops it.
    """
    channels = gammas[layer].shape[0]
    extra = _padded_width(channels) - channels
    if extra == 0:
        return
    weight = weights[layer - 1]
    weights[layer - 1] = torch.cat([weight, weight.new_zeros(extra, weight.shape[1])])
    biases[layer - 1] = torch.cat([biases[layer - 1], biases[layer - 1].new_zeros(extra)])
    gammas[layer] = torch.cat([gammas[layer], gammas[layer].new_ones(extra)])
    betas[layer] = torch.cat([betas[layer], betas[layer].new_zeros(extra)])
    above = weights[layer]
    weights[layer] = torch.cat([above, above.new_zeros(above.shape[0], extra)], dim=1)


def _flat_index(group: Tensor, num_points: int) -> Tensor:
    """``group [B, S, K]`` as rows of the flattened ``[B * N, C]`` points, ``[B * S * K]``."""
    offset = torch.arange(group.shape[0], device=group.device).view(-1, 1, 1) * num_points
    return (group + offset).reshape(-1)


class _Blocks:
    """Blocks of whole centre groups over the ``[B * S * K, C]`` rows, with reused scratch buffers."""

    def __init__(self, groups: int, k: int, widths: Sequence[int], like: Tensor):
        self.k = k
        self.groups = groups
        self.per_block = max(1, _block_rows(max(widths)) // k)
        self._rows = min(groups, self.per_block) * k
        self._like = like
        self._buffers: dict[tuple[str, int], Tensor] = {}

    def __iter__(self) -> Iterator[tuple[slice, slice]]:
        """``(centre groups, their rows)`` of each block."""
        for first in range(0, self.groups, self.per_block):
            last = min(first + self.per_block, self.groups)
            yield slice(first, last), slice(first * self.k, last * self.k)

    def scratch(self, name: str, rows: slice, channels: int) -> Tensor:
        """A ``[rows, channels]`` buffer, the same memory for every block."""
        buffer = self._buffers.get((name, channels))
        if buffer is None:
            buffer = self._buffers[(name, channels)] = self._like.new_empty(self._rows, channels)
        return buffer[: rows.stop - rows.start]


class _Gather:
    """The first layer's pre-BatchNorm values ``P[group] - Q`` of a block of rows."""

    def __init__(self, per_point: Tensor, per_centre: Tensor, rows: Tensor, k: int):
        self.points = per_point.reshape(-1, per_point.shape[-1])
        self.centres = per_centre.reshape(-1, per_centre.shape[-1])
        self.rows = rows
        self.k = k

    def __call__(self, groups: slice, rows: slice, out: Tensor) -> Tensor:
        torch.index_select(self.points, 0, self.rows[rows], out=out)
        out.view(-1, self.k, out.shape[1]).sub_(self.centres[groups].unsqueeze(1))
        return out


class _Moments:
    """Batch mean and 1/sqrt(var + eps) of rows seen a block at a time, as a training BatchNorm has them.

    Each block's mean and variance come from ``batch_norm_update_stats`` (they only read the
    block); the blocks' are merged in float64.
    """

    def __init__(self, eps: float):
        self.eps = eps
        self.parts: list[tuple[Tensor, Tensor, int]] = []

    def add(self, block: Tensor) -> None:
        mean, var = torch.batch_norm_update_stats(block, None, None, 0.0)
        self.parts.append((mean.double(), var.double(), block.shape[0]))

    def finish(self, dtype: torch.dtype, running_mean, running_var, momentum: float, shift: Tensor | None):
        """``(mean, invstd)``, and the running statistics moved; ``shift`` (a cancelled bias) moves the running mean too."""
        means = torch.stack([p[0] for p in self.parts])
        variances = torch.stack([p[1] for p in self.parts])
        counts = torch.tensor([p[2] for p in self.parts], dtype=torch.float64, device=means.device)[:, None]
        rows = int(counts.sum())
        mean = (counts * means).sum(0) / rows
        var = (counts * (variances + (means - mean) ** 2)).sum(0).div(rows).clamp_min(0.0)
        if running_mean is not None:
            # A padded layer's statistics (see _pad_channels) are longer than its buffers.
            channels = running_mean.shape[0]
            moved = mean if shift is None else mean + shift.detach().double()
            running_mean.mul_(1 - momentum).add_(moved[:channels].to(running_mean.dtype), alpha=momentum)
            unbiased = var[:channels] * rows / max(rows - 1, 1)
            running_var.mul_(1 - momentum).add_(unbiased.to(running_var.dtype), alpha=momentum)
        return mean.to(dtype), torch.rsqrt(var + self.eps).to(dtype)


class _Sums:
    """Per-channel ``sum(g)`` and ``sum(g * x̂)`` of a BatchNorm's output gradient, a block at a time.

    Both come from one read of ``g`` and ``x`` (``native_batch_norm_backward`` with only its weight
    and bias gradients asked for: 1.4 to 2.6 times as fast as a product and two sums); the blocks'
    are merged in float64.
    """

    def __init__(self, mean: Tensor, invstd: Tensor):
        self.mean, self.invstd = mean, invstd
        self.g: Tensor | None = None
        self.gx: Tensor | None = None

    def add(self, grad: Tensor, x: Tensor) -> None:
        _, gx, g = torch.ops.aten.native_batch_norm_backward(
            grad, x, None, None, None, self.mean, self.invstd, True, 0.0, [False, True, True])
        g, gx = g.double(), gx.double()
        self.g, self.gx = (g, gx) if self.g is None else (self.g + g, self.gx + gx)


class _ReluBn:
    """ReLU(BN(x)) of a layer's input with the batch's statistics, as ``z`` times a per-channel ``column_scale``.

    Where every channel's scale ``s = gamma invstd`` is positive (BatchNorm scales start at 1),
    ``ReLU(s x + b) = s ReLU(x + b / s)``: ``z`` is one fused add-and-ReLU pass (1.3 to 1.9 times
    as fast as a product-sum and a ReLU) and ``s`` goes into the weights of the product that
    reads ``z`` and into that product's weight gradient. Elsewhere ``z`` is ReLU(BN(x)) itself
    and ``column_scale`` is None. ``z > 0`` where ReLU(BN(x)) is.
    """

    def __init__(self, mean: Tensor, invstd: Tensor, gamma: Tensor, beta: Tensor):
        self.scale = gamma * invstd
        shift = beta - mean * self.scale
        self.column_scale = self.scale if bool((self.scale > 0).all()) else None
        # What is added before the ReLU: b / s to x where fused, else b to s x.
        self.offset = shift if self.column_scale is None else shift / self.scale

    def __call__(self, x: Tensor, *, out: Tensor) -> Tensor:
        """``z`` of ``x``, into ``out``."""
        if self.column_scale is not None:
            return torch.ops.aten._add_relu.out(x, self.offset, out=out)
        return torch.addcmul(self.offset, x, self.scale, out=out).relu_()

    def weight(self, weight: Tensor) -> Tensor:
        """``weight [N, C]`` of a product over ReLU(BN(x)), as the weight of the same product over ``z``."""
        return weight if self.column_scale is None else weight * self.column_scale

    def weight_gradient(self, grad_weight: Tensor) -> Tensor:
        """A product's weight gradient taken over ``z``, as the gradient of its weight over ReLU(BN(x))."""
        return grad_weight if self.column_scale is None else grad_weight.mul_(self.column_scale)


# The last layer's backward is regrouped (see the module's docstring) where its three products cost more than the
# two that replace them and the sums over the values at the max (C_out / K a row, each C_in wide), at this many of a
# product's multiply-adds a value: an indexed add and a weighted-bag sum a value take about a hundred times a
# multiply-add's time in oneDNN's products. On the published network's shapes (backward passes in turn, median of 9
# pairs) that picks every one that was faster regrouped: sa1's second and third scales and sa2's two (0.94 to 0.96
# of the time), and none that was slower: sa1's first (1.25) and sa3's two (1.32, 1.34: a K of 16 or 32 puts 8 to
# 16 values at the max in a row).
_SPARSE_COST = 100


def _regroup_last(c_in: int, c_out: int, k: int) -> bool:
    """Whether the last layer's backward (input ``c_in``, output ``c_out`` channels, ``k`` neighbours) is regrouped."""
    return 3 * c_in * c_out > 2 * c_in * c_in + _SPARSE_COST * c_in * c_out / k


class _CentredGram:
    """``(sum (z - m)(z - m)^T, sum z)`` over the rows of blocks ``z``, ``m`` the mean of all of them, in float64.

    Each block's product is taken about the block's own mean (so a large mean cancels nothing) and the
    blocks' are merged exactly about the overall mean.
    """

    def __init__(self):
        self.parts: list[tuple[Tensor, Tensor, Tensor, int]] = []

    def add(self, z: Tensor, scratch: Tensor) -> None:
        """One block ``z [n, C]``; ``scratch`` (as large) is written."""
        total = z.sum(0).double()  # (a sum that converts to float64 as it goes is ten times slower)
        centre = (total / z.shape[0]).to(z.dtype)
        centred = torch.sub(z, centre, out=scratch)
        self.parts.append((row_weight_gradient(centred, centred).double(), centre.double(), total, z.shape[0]))

    def finish(self) -> tuple[Tensor, Tensor]:
        z_sum = torch.stack([part[2] for part in self.parts]).sum(0)
        rows = sum(part[3] for part in self.parts)
        mean = z_sum / rows
        gram = torch.zeros_like(self.parts[0][0])
        for block_gram, centre, total, n in self.parts:
            # (z - mean) = (z - centre) + (centre - mean); the block's rows sum to total - n centre about its centre.
            off, residue = centre - mean, total - n * centre
            gram += block_gram + torch.outer(residue, off) + torch.outer(off, residue) + n * torch.outer(off, off)
        return gram, z_sum


def _input_gradient_map(grad_beta: Tensor, grad_gamma: Tensor, gamma: Tensor, mean: Tensor, invstd: Tensor, rows: int):
    """``(scale, slope, offset)``: a training BatchNorm's input gradient is ``scale g + slope x + offset`` per channel.

    From d/dx = gamma invstd (g - mean(g) - x̂ mean(g x̂)), with ``grad_beta = sum(g)`` and
    ``grad_gamma = sum(g x̂)``.
    """
    scale = gamma * invstd
    slope = -scale * invstd * grad_gamma / rows
    offset = -scale * grad_beta / rows - slope * mean
    return scale, slope, offset


class _GroupedMlpMax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, per_point, per_centre, group, buffers, *params):  # noqa: D102
        layers = len(buffers)
        weights = params[: 2 * (layers - 1)]
        norms = params[2 * (layers - 1):]
        batch, centres, k = group.shape
        groups = batch * centres
        rows = _flat_index(group, per_point.shape[1])
        gather = _Gather(per_point, per_centre, rows, k)
        widths = [per_point.shape[-1]] + [w.shape[0] for w in weights[0::2]]
        blocks = _Blocks(groups, k, widths, per_point)
        stats: list[tuple[Tensor, Tensor]] = []
        # The inputs of layers 1 .. L-2, a block at a time: layer 0's is a gather, made again by the backward
        # pass, and layer L-1's a product, which the backward pass makes again or does without.
        kept: list[list[Tensor]] = []
        for layer in range(layers):
            gamma = norms[2 * layer]
            running_mean, running_var, momentum, eps = buffers[layer]
            moments = _Moments(eps)
            last = layer == layers - 1
            if last:
                x_top = per_point.new_empty(groups, widths[layer])
                where = torch.empty(groups, widths[layer], dtype=torch.long, device=per_point.device)
                negative = gamma < 0
                negative = negative if bool(negative.any()) else None
            if layer > 0:
                activation = _ReluBn(*stats[layer - 1], norms[2 * layer - 2], norms[2 * layer - 1])
                weight = activation.weight(weights[2 * layer - 2])
            inputs: list[Tensor] = []
            for index, (group_slice, row_slice) in enumerate(blocks):
                if layer == 0:
                    x = gather(group_slice, row_slice, blocks.scratch("x0", row_slice, widths[0]))
                else:
                    if layer == 1:
                        x_below = gather(group_slice, row_slice, blocks.scratch("x0", row_slice, widths[0]))
                    else:
                        x_below = kept[-1][index]
                    z = activation(x_below, out=blocks.scratch("y", row_slice, widths[layer - 1]))
                    x = row_product(z, weight)
                    if not last:  # the last layer's input is never kept (see the module's docstring)
                        inputs.append(x)
                moments.add(x)
                if last:
                    _max_into(x.view(-1, k, widths[layer]), x_top[group_slice], where[group_slice], negative)
            # A batch-statistics BatchNorm cancels the convolution's bias exactly: it only moves the
            # running mean, and its gradient is zero.
            stats.append(moments.finish(per_point.dtype, running_mean, running_var, momentum,
                                        weights[2 * layer - 1] if layer > 0 else None))
            if 0 < layer < layers - 1:
                kept.append(inputs)
        mean, invstd = stats[-1]
        gamma, beta = norms[-2], norms[-1]
        top = torch.addcmul(beta - mean * gamma * invstd, x_top, gamma * invstd)
        out = top.relu()
        ctx.layers, ctx.shape = layers, (batch, centres, k)
        # The blocks stay off the saved tensors, so that the backward pass can let each go once read.
        ctx.kept = kept
        ctx.save_for_backward(per_point, per_centre, rows, where, top, x_top, *(t for s in stats for t in s), *params)
        return out.view(batch, centres, -1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):  # noqa: D102
        if ctx.kept is None:
            raise RuntimeError("grouped_mlp_max: its graph can be back-propagated only once "
                               "(the backward pass lets the kept inputs go as it reads them)")
        kept, ctx.kept = ctx.kept, None
        layers = ctx.layers
        saved = ctx.saved_tensors
        per_point, per_centre, rows, where, top, x_top = saved[:6]
        flat_stats = saved[6 : 6 + 2 * layers]
        stats = [(flat_stats[2 * i], flat_stats[2 * i + 1]) for i in range(layers)]
        params = saved[6 + 2 * layers:]
        weights = params[: 2 * (layers - 1)]
        norms = params[2 * (layers - 1):]
        batch, centres, k = ctx.shape
        groups, total = batch * centres, batch * centres * k
        widths = [per_point.shape[-1]] + [w.shape[0] for w in weights[0::2]]
        gather = _Gather(per_point, per_centre, rows, k)
        blocks = _Blocks(groups, k, widths, grad_out)
        grads_w: list[Tensor | None] = [None] * len(weights)
        grads_n: list[Tensor | None] = [None] * len(norms)

        # The last BatchNorm: its output gradient lives only at the max (and where the ReLU passed it).
        channels = widths[-1]
        mean, invstd = stats[-1]
        g_top = (grad_out.reshape(groups, channels) * (top > 0))
        grad_beta = g_top.sum(0)
        grad_gamma = (g_top * ((x_top - mean) * invstd)).sum(0)
        grads_n[-2], grads_n[-1] = grad_gamma, grad_beta
        scale, slope, offset = _input_gradient_map(grad_beta, grad_gamma, norms[-2], mean, invstd, total)
        at_max = g_top * scale
        # The row of its block each max sits in, and (for a one-layer MLP, whose input gradient is made whole)
        # its flat position in the block's [rows, C] buffer: a scatter into a flat view runs faster than one
        # along the neighbour axis.
        first_row = (torch.arange(groups, device=where.device) % blocks.per_block).mul_(k).view(groups, 1)
        max_rows = where.add(first_row)
        at_rows = max_rows * channels + torch.arange(channels, device=where.device)

        def affine_part(layer: int, x: Tensor, row_slice: slice) -> Tensor:
            """``slope x + offset`` of a block's input ``x``: the part of its gradient that does not read ``g``."""
            _, l_slope, l_offset = maps[layer]
            return torch.addcmul(l_offset, x, l_slope, out=blocks.scratch("grad_x", row_slice, widths[layer]))

        def input_gradient(layer: int, affine: Tensor, g: Tensor | None, group_slice: slice) -> Tensor:
            """A block's gradient of layer ``layer``'s input: its :func:`affine_part` plus ``scale g``, in place.

            ``g`` is the block's BatchNorm output gradient; at the last layer it is non-zero at the max only.
            """
            if layer == layers - 1:
                affine.view(-1).scatter_add_(0, at_rows[group_slice].view(-1), at_max[group_slice].view(-1))
                return affine
            return affine.addcmul_(g, maps[layer][0])

        maps: dict[int, tuple[Tensor, Tensor, Tensor]] = {layers - 1: (scale, slope, offset)}
        grad_here: list[Tensor] | None = None  # per block, the gradient of layer l's BatchNorm output (l < L - 1)
        for layer in range(layers - 1, 0, -1):
            weight = weights[2 * layer - 2]
            weight_t = weight.t().contiguous()
            b_mean, b_invstd = stats[layer - 1]
            activation = _ReluBn(b_mean, b_invstd, norms[2 * layer - 2], norms[2 * layer - 1])
            here = None if layer == layers - 1 else kept[layer - 1]
            regrouped = here is None and _regroup_last(weight.shape[1], weight.shape[0], k)
            if here is None:
                # The last layer: its input gradient is slope x + offset + S, with x = z Wz^T and S the gradient
                # at the max (one entry per group and channel).
                _, slope_here, offset_here = maps[layer]
                sloped = activation.weight(weight) * slope_here[:, None]  # diag(slope) Wz
            if regrouped:
                # Its two products regrouped so that neither it nor x is made:
                #   grad Wz = diag(slope) Wz (z^T z) + offset (sum z)^T + S^T z,
                #   g       = z (Wz^T diag(slope) W) + offset W + S W,
                # two products over C_in x C_in channels instead of three over C_in x C_out, and S's terms
                # sums over its entries.
                through, through_bias = weight_t @ sloped, offset_here @ weight
                gram = _CentredGram()
            grad_weight = torch.zeros_like(weight)
            sums = _Sums(b_mean, b_invstd)
            grad_below: list[Tensor] = []
            for index, (group_slice, row_slice) in enumerate(blocks):
                if layer > 1:
                    x_below = kept[layer - 2][index]
                else:
                    x_below = gather(group_slice, row_slice, blocks.scratch("x0", row_slice, widths[0]))
                z = activation(x_below, out=blocks.scratch("y", row_slice, widths[layer - 1]))
                if here is None and not regrouped:
                    # x is made again, and only for slope x + offset: one product with the slope in its weight
                    # and the offset as its bias gives that, no pass over x.
                    grad_x = input_gradient(layer, row_product(z, sloped, offset_here), None, group_slice)
                    grad_weight += row_weight_gradient(grad_x, z)
                    g = row_product(grad_x, weight_t)
                elif regrouped:
                    gram.add(z, blocks.scratch("z_centred", row_slice, z.shape[1]))
                    g = row_product(z, through, through_bias)
                    at, rows_at = at_max[group_slice], max_rows[group_slice]
                    g.index_add_(0, rows_at.reshape(-1), (at[:, :, None] * weight).view(-1, weight.shape[1]))
                    bags = torch.arange(0, rows_at.numel(), rows_at.shape[0], device=rows_at.device)
                    grad_weight += F.embedding_bag(rows_at.t().reshape(-1), z, bags, mode="sum",
                                                   per_sample_weights=at.t().reshape(-1))
                else:  # the layers below the last have a kept input and the gradient of the pass before
                    grad_x = input_gradient(layer, affine_part(layer, here[index], row_slice), grad_here[index],
                                            group_slice)
                    here[index] = grad_here[index] = None  # read: let go
                    grad_weight += row_weight_gradient(grad_x, z)
                    g = row_product(grad_x, weight_t)
                # Below: through the ReLU.
                torch.ops.aten.threshold_backward.grad_input(g, z, 0, grad_input=g)
                sums.add(g, x_below)
                grad_below.append(g)
            if regrouped:
                # slope x + offset = slope Wz (z - mean z) + shift, shift = -scale mean(g) (the BatchNorm's mean of
                # x is Wz mean z): the sum over the rows of its product with z is slope Wz C + shift (sum z)^T,
                # C the centred second moment of z; made so, no two large sums cancel.
                centred, z_sum = gram.finish()
                shift = -scale * grad_beta / total
                grad_weight += (sloped.double() @ centred + torch.outer(shift.double(), z_sum)).to(weight.dtype)
            grads_w[2 * layer - 2] = activation.weight_gradient(grad_weight)
            grads_w[2 * layer - 1] = torch.zeros_like(weights[2 * layer - 1])
            gamma = norms[2 * layer - 2]
            b_grad_beta, b_grad_gamma = sums.g.to(gamma.dtype), sums.gx.to(gamma.dtype)
            grads_n[2 * layer - 2], grads_n[2 * layer - 1] = b_grad_gamma, b_grad_beta
            maps[layer - 1] = _input_gradient_map(b_grad_beta, b_grad_gamma, gamma, b_mean, b_invstd, total)
            grad_here = grad_below

        # The first layer's input gradient, scattered back to the points and the centres.
        grad_point = grad_out.new_zeros(per_point.shape[0] * per_point.shape[1], widths[0])
        grad_centre = grad_out.new_empty(groups, widths[0])
        for index, (group_slice, row_slice) in enumerate(blocks):
            x0 = gather(group_slice, row_slice, blocks.scratch("x0", row_slice, widths[0]))
            grad_x = input_gradient(0, affine_part(0, x0, row_slice), None if grad_here is None else grad_here[index],
                                    group_slice)
            if grad_here is not None:
                grad_here[index] = None
            grad_point.index_add_(0, rows[row_slice], grad_x)
            torch.sum(grad_x.view(-1, k, widths[0]), dim=1, out=grad_centre[group_slice])
        grad_centre = grad_centre.neg_().view_as(per_centre)
        return (grad_point.view_as(per_point), grad_centre, None, None, *grads_w, *grads_n)


def _max_into(block: Tensor, values: Tensor, where: Tensor, negative: Tensor | None) -> None:
    """Max over the neighbours of ``block [n, K, C]`` into ``values`` / ``where`` ``[n, C]``; min where ``negative``.

    The max of a BatchNorm's output is taken on its input: an increasing map per channel
    where gamma >= 0, a decreasing one elsewhere.
    """
    high, high_where = _max_over_neighbours(block)
    if negative is None:
        values.copy_(high)
        where.copy_(high_where)
        return
    low, low_where = _max_over_neighbours(-block)
    values.copy_(torch.where(negative, -low, high))
    where.copy_(torch.where(negative, low_where, high_where))


def _max_over_neighbours(block: Tensor) -> tuple[Tensor, Tensor]:
    """``(max, argmax)`` over axis 1 of ``block [n, K, C]``, each ``[n, C]``.

    As a max pooling of the ``[n, C, K, 1]`` channels-last image the rows already are: PyTorch's
    pooling runs vectorised across the channels, ``torch.max(dim=1)`` with indices does not (eleven
    times the time on the published network's blocks).
    """
    n, k, c = block.shape
    image = block.view(n, k, 1, c).permute(0, 3, 1, 2)
    high, index = F.max_pool2d(image, (k, 1), return_indices=True)
    return high.reshape(n, c), index.reshape(n, c)
